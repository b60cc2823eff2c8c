"""Write a :class:`DemoLog` as ``demo.mcap`` and read one back, strictly.

The file is the contract between the ``demo`` stage and a user who brings a real flight
(``CONTRACT.md`` beside this module): JSON messages with embedded JSON Schemas, Foxglove
schemas wherever one exists, so the same file opens in Foxglove.

Reading is strict: every byte the file protects with a CRC is checked, and every way a
file can be wrong (truncated, bit-flipped, wrong schema, missing topic or field, times out
of order, too short) ends in one :class:`DemoLogError` that names the file, the topic and
the fix. Why not ``mcap.reader.make_reader(f, validate_crcs=True)``: on a seekable file that
gives a ``SeekingReader``, which (mcap 1.6) checks chunk CRCs only, never the data-section or
summary CRC, and whose fallback for files without a chunk index reads with CRCs off. Here one
linear pass of ``mcap.stream_reader.StreamReader(validate_crcs=True)`` checks the chunk CRCs
and the data-section CRC, and :func:`_check_summary_crc` checks the summary CRC.
"""

from __future__ import annotations

import heapq
import json
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Callable, Iterable, Iterator

import numpy as np
import zstandard
from mcap.exceptions import McapError, UnsupportedCompressionError
from mcap.records import Channel, DataEnd, Footer, Message, Metadata, Schema, Statistics
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from tubenerf_flow.camera import Camera
from tubenerf_flow.frames import INPUT_NAMES, STATE_NAMES
from tubenerf_flow.logs import foxglove as fx
from tubenerf_flow.logs.demo_log import JPEG_SOI, DemoLog, DemoLogValidationError, decode_jpeg

CONTRACT_VERSION = "1.0"
"""Major.minor of the file contract; a reader accepts any minor of its own major."""
CONTRACT_DOC = "README 'Bring your own flight'"
METADATA_NAME = "tubenerf"

WORLD_FRAME, BODY_FRAME, CAMERA_FRAME = "world", "base_link", "camera"

TOPIC_IMAGE = "/camera/image"
TOPIC_CALIBRATION = "/camera/calibration"
TOPIC_TF = "/tf"
TOPIC_EST_POSE = "/estimator/pose"
TOPIC_GT_POSE = "/ground_truth/pose"
TOPIC_EXPERT = "/expert/step"

TOPIC_SCHEMAS: dict[str, str] = {
    TOPIC_IMAGE: "foxglove.CompressedImage",
    TOPIC_CALIBRATION: "foxglove.CameraCalibration",
    TOPIC_TF: "foxglove.FrameTransform",
    TOPIC_EST_POSE: "foxglove.PoseInFrame",
    TOPIC_GT_POSE: "foxglove.PoseInFrame",
    TOPIC_EXPERT: "tubenerf.ExpertStep",
}
"""Every topic of the contract and its schema name."""
REQUIRED_TOPICS = (TOPIC_IMAGE, TOPIC_CALIBRATION, TOPIC_TF, TOPIC_EST_POSE, TOPIC_EXPERT)

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
_MAGIC_LEN = 8
_FOOTER_RECORD_LEN = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, summary_crc
_FIX_CORRUPT = "re-copy the file, or re-record the flight if the source is damaged too"
_FIX_CONTRACT = f"the file must follow the contract in {CONTRACT_DOC}"


class DemoLogError(Exception):
    """A demonstration MCAP that cannot be used: which file, which topic, what is wrong, what to do.

    ``topic`` is None where the problem is the whole file (truncated, corrupt, unreadable).
    """

    def __init__(self, path: str | os.PathLike, topic: str | None, problem: str, fix: str):
        self.path, self.topic, self.problem, self.fix = str(path), topic, problem, fix
        where = f"topic {topic}: " if topic else ""
        super().__init__(f"{self.path}: {where}{problem}: {fix}")


@dataclass(frozen=True)
class DemoReadConfig:
    """How much a demonstration must hold to be accepted."""

    min_images: int = 10
    """Fewest camera images accepted (COLMAP and the NeRF need views)."""
    min_steps: int = 10
    """Fewest expert steps accepted."""
    step_dt_s: float | None = None
    """Expected expert period, s (the tube's T_s, 0.1 in the paper); None skips the check."""
    step_dt_rel_tol: float = 0.1
    """Largest accepted relative difference between the median step period and ``step_dt_s``."""
    require_ground_truth: bool = False
    """Refuse a file without /ground_truth/pose (a simulated flight must have it)."""

    def __post_init__(self) -> None:
        if self.min_images < 1:
            raise ValueError(f"DemoReadConfig.min_images={self.min_images!r}: need at least 1")
        if self.min_steps < 2:
            raise ValueError(f"DemoReadConfig.min_steps={self.min_steps!r}: need at least 2 (one step has no period)")
        if self.step_dt_s is not None and not self.step_dt_s > 0:
            raise ValueError(f"DemoReadConfig.step_dt_s={self.step_dt_s!r}: must be > 0 s or None")
        if not 0 < self.step_dt_rel_tol < 1:
            raise ValueError(f"DemoReadConfig.step_dt_rel_tol={self.step_dt_rel_tol!r}: must lie in (0, 1)")


# === writing =================================================================================
def write_demo_mcap(path: str | os.PathLike, log: DemoLog, *, compression: str = "zstd",
                    calibration_period_s: float | None = 1.0, chunk_size_bytes: int = 1 << 20) -> Path:
    """Write ``log`` to ``path`` (atomically: a hidden partial file renamed into place).

    compression: "zstd" (Foxglove's default), "lz4" or "none". calibration_period_s: repeat
    /camera/calibration this often over the image span so a player that seeks finds it
    (None: once). Raises DemoLogValidationError if the log is inconsistent.
    """
    if compression not in _COMPRESSION:
        raise ValueError(f"write_demo_mcap: compression={compression!r}, expected one of {sorted(_COMPRESSION)}")
    if calibration_period_s is not None and not calibration_period_s > 0:
        raise ValueError(f"write_demo_mcap: calibration_period_s={calibration_period_s!r}, expected > 0 or None")
    log.validate()
    streams = _message_streams(log, calibration_period_s)
    path = Path(path)
    tmp = path.with_name(f".{path.name}.partial")
    try:
        with open(tmp, "wb") as f:
            writer = Writer(f, chunk_size=chunk_size_bytes, compression=_COMPRESSION[compression], enable_data_crcs=True)
            writer.start(library=f"tubenerf_flow.logs.mcap_io contract {CONTRACT_VERSION}; {LIBRARY_IDENTIFIER}")
            channel_ids = _register_channels(writer, log.has_ground_truth)
            sequence = dict.fromkeys(channel_ids, 0)
            for t_ns, topic, msg in heapq.merge(*streams, key=lambda m: m[0]):
                writer.add_message(channel_ids[topic], log_time=t_ns, publish_time=t_ns,
                                   data=fx.encode_message(msg), sequence=sequence[topic])
                sequence[topic] += 1
            writer.add_metadata(METADATA_NAME, _metadata_record(log))
            writer.finish()
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def time_ns(name: str, t_s: np.ndarray) -> np.ndarray:
    """Seconds (n,) -> integer nanoseconds (n,), refusing times that collide at 1 ns."""
    t_ns = np.rint(np.asarray(t_s, dtype=float) * 1e9).astype(np.int64)
    if np.any(np.diff(t_ns) <= 0):
        raise DemoLogValidationError(name, "has two times closer than 1 ns: MCAP stores integer nanoseconds")
    return t_ns


def time_s(t_ns: Iterable[int]) -> np.ndarray:
    """Integer nanoseconds (n,) -> seconds (n,) float64 (exact inverse of :func:`time_ns` on the ns grid)."""
    return np.asarray(list(t_ns), dtype=np.int64) / 1e9


def _register_channels(writer: Writer, with_ground_truth: bool) -> dict[str, int]:
    schema_ids: dict[str, int] = {}
    channel_ids: dict[str, int] = {}
    for topic, schema in TOPIC_SCHEMAS.items():
        if topic == TOPIC_GT_POSE and not with_ground_truth:
            continue
        if schema not in schema_ids:
            schema_ids[schema] = writer.register_schema(schema, SchemaEncoding.JSONSchema, fx.schema_bytes(schema))
        channel_ids[topic] = writer.register_channel(topic, MessageEncoding.JSON, schema_ids[schema])
    return channel_ids


_Stream = Iterator[tuple[int, str, dict]]


def _message_streams(log: DemoLog, calibration_period_s: float | None) -> list[_Stream]:
    """One time-ordered (t_ns, topic, message) stream per topic; static ones first so they win ties."""
    img_ns = time_ns("image_t_s", log.image_t_s)
    est_ns = time_ns("est_t_s", log.est_t_s)
    step_ns = time_ns("step_t_s", log.step_t_s)
    t0_ns = int(min(img_ns[0], est_ns[0], step_ns[0]))
    if calibration_period_s is None:
        calib_ns = np.array([t0_ns])
    else:
        n = int((img_ns[-1] - t0_ns) // round(calibration_period_s * 1e9)) + 1
        calib_ns = t0_ns + np.arange(n, dtype=np.int64) * round(calibration_period_s * 1e9)
    streams: list[_Stream] = [
        ((int(t), TOPIC_CALIBRATION, fx.camera_calibration_msg(int(t), log.camera, CAMERA_FRAME)) for t in calib_ns),
        iter([(t0_ns, TOPIC_TF, fx.frame_transform_msg(t0_ns, BODY_FRAME, CAMERA_FRAME, log.T_BC))]),
        # world -> base_link from the estimator, so Foxglove's 3D panel shows the camera flying
        ((int(t), TOPIC_TF, fx.frame_transform_msg(int(t), WORLD_FRAME, BODY_FRAME, T)) for t, T in zip(est_ns, log.est_T_IB)),
        ((int(t), TOPIC_IMAGE, fx.compressed_image_msg(int(t), b, CAMERA_FRAME)) for t, b in zip(img_ns, log.images_jpeg)),
        ((int(t), TOPIC_EST_POSE, fx.pose_in_frame_msg(int(t), WORLD_FRAME, T)) for t, T in zip(est_ns, log.est_T_IB)),
        (_expert_step(log, int(t), i) for i, t in enumerate(step_ns)),
    ]
    if log.has_ground_truth:
        gt_ns = time_ns("gt_t_s", log.gt_t_s)
        streams.append(((int(t), TOPIC_GT_POSE, fx.pose_in_frame_msg(int(t), WORLD_FRAME, T)) for t, T in zip(gt_ns, log.gt_T_IB)))
    return streams


def _expert_step(log: DemoLog, t_ns: int, i: int) -> tuple[int, str, dict]:
    x_true = None if log.x_true is None else log.x_true[i]
    msg = fx.expert_step_msg(t_ns, i, log.o_bar[i], log.u[i], log.u_bar[i], log.x_bar[i], log.x_des[i],
                             log.x_hat[i], x_true, log.solve_ms[i])
    return t_ns, TOPIC_EXPERT, msg


def _metadata_record(log: DemoLog) -> dict[str, str]:
    return {
        "contract_version": CONTRACT_VERSION,
        "meta": json.dumps(log.meta, sort_keys=True, allow_nan=False),
        "state_layout": json.dumps(list(STATE_NAMES)),
        "input_layout": json.dumps(list(INPUT_NAMES)),
        "o_bar_layout": json.dumps(list(STATE_NAMES)),
        "frames": json.dumps({"world": WORLD_FRAME, "body": BODY_FRAME, "camera": CAMERA_FRAME}),
    }


# === reading: the container ==================================================================
@dataclass
class _Container:
    """Records of one MCAP file after a CRC-checked linear pass."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: dict[int, list[Message]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    statistics: Statistics | None = None
    footer: Footer | None = None
    end_offset: int = 0


_CORRUPT_ERRORS: tuple[type[BaseException], ...] = (
    McapError,  # EndOfFile, InvalidMagic, RecordLengthLimitExceeded, ...
    struct.error,  # a record cut short inside a fixed-size field
    UnicodeDecodeError,  # a string field that is not UTF-8
    zstandard.ZstdError,
    RuntimeError,  # lz4.frame: "LZ4F_decompress failed ..."
    MemoryError,  # a corrupt size field asking for an absurd buffer
    OverflowError,
)


def _read_container(path: Path) -> _Container:
    try:
        f = open(path, "rb")
    except FileNotFoundError:
        raise DemoLogError(path, None, "no such file", "pass the path of an existing .mcap (-s demo.source=PATH.mcap)") from None
    except OSError as e:
        raise DemoLogError(path, None, f"cannot be opened ({e.strerror or e})", "check the path and its permissions") from e
    with f:
        try:
            c = _scan_records(f, path)
            _check_summary_crc(f, c)
        except CRCValidationError as e:
            raise DemoLogError(path, None, f"corrupt MCAP ({e})", _FIX_CORRUPT) from e
        except UnsupportedCompressionError as e:
            raise DemoLogError(path, None, f"cannot decompress ({e})",
                               "install the mcap package's own dependencies: pip install lz4 zstandard") from e
        except _CORRUPT_ERRORS as e:
            raise DemoLogError(path, None, f"truncated or corrupt MCAP ({type(e).__name__}: {e})", _FIX_CORRUPT) from e
    if c.statistics is not None:
        n_read = sum(len(v) for v in c.messages.values())
        if c.statistics.message_count != n_read:
            raise DemoLogError(path, None, f"corrupt MCAP (its statistics count {c.statistics.message_count} messages, "
                                           f"the data section holds {n_read})", _FIX_CORRUPT)
    return c


def _scan_records(f: IO[bytes], path: Path) -> _Container:
    """One pass over every record; chunk and data-section CRCs are checked by StreamReader."""
    size = os.fstat(f.fileno()).st_size
    c = _Container()
    in_data = True
    for record in StreamReader(f, validate_crcs=True, record_size_limit=size).records:
        if isinstance(record, DataEnd):
            in_data = False
        elif isinstance(record, Schema) and in_data:
            c.schemas[record.id] = record
        elif isinstance(record, Channel) and in_data:
            c.channels[record.id] = record
        elif isinstance(record, Message):
            if record.channel_id not in c.channels:
                raise McapError(f"message on channel id {record.channel_id}, which no channel record declares")
            c.messages.setdefault(record.channel_id, []).append(record)
        elif isinstance(record, Metadata):
            c.metadata[record.name] = record.metadata
        elif isinstance(record, Statistics):
            c.statistics = record
        elif isinstance(record, Footer):
            c.footer = record
    if in_data:  # the spec requires DataEnd; without it the data-section CRC was never checked
        raise McapError("no DataEnd record before the footer")
    c.end_offset = f.tell()
    return c


def _check_summary_crc(f: IO[bytes], c: _Container) -> None:
    """The footer's CRC covers the summary section and the footer up to the CRC field."""
    footer = c.footer
    if footer is None or footer.summary_crc == 0:
        return
    footer_start = c.end_offset - _MAGIC_LEN - _FOOTER_RECORD_LEN
    start = footer.summary_start or footer_start
    end = c.end_offset - _MAGIC_LEN - 4
    if not 0 < start <= footer_start:
        raise McapError(f"footer points the summary at offset {start}, outside the file")
    f.seek(start)
    crc, left = 0, end - start
    while left > 0:
        block = f.read(min(left, 1 << 20))
        if not block:
            raise McapError("file ends inside the summary section")
        crc, left = zlib.crc32(block, crc), left - len(block)
    if crc != footer.summary_crc:
        raise CRCValidationError(expected=footer.summary_crc, actual=crc, record=footer)


# === reading: the contract ===================================================================
def read_demo_mcap(path: str | os.PathLike, config: DemoReadConfig = DemoReadConfig(), ros2_mapping=None) -> DemoLog:
    """Import a demonstration MCAP following the contract (``CONTRACT.md``) as a :class:`DemoLog`.

    A ROS 2 recording (rosbag2) is read by ``logs.ros2`` with ``ros2_mapping`` (a ``Ros2Mapping``).
    Raises DemoLogError, and nothing else, for any file that is unreadable, corrupt or off contract.
    """
    path = Path(path)
    c = _read_container(path)
    from tubenerf_flow.logs import ros2  # the ROS 2 profile: ros2msg schemas, cdr messages

    if ros2.is_ros2_container(list(c.channels.values()), c.schemas):
        return ros2.read_ros2_demo(path, c, config, ros2_mapping)

    def load(topic: str, parse: Callable[[dict], Any]) -> list[Any]:
        required = topic in REQUIRED_TOPICS or (topic == TOPIC_GT_POSE and config.require_ground_truth)
        return _parse_all(path, topic, _topic_messages(c, path, topic, required), parse)

    images = load(TOPIC_IMAGE, fx.parse_compressed_image)
    image_ns = _increasing(path, TOPIC_IMAGE, [t for t, _, _ in images])
    jpegs = _check_images(path, images)
    camera = _single_calibration(path, load(TOPIC_CALIBRATION, fx.parse_camera_calibration))
    T_BC = _extrinsic(path, load(TOPIC_TF, fx.parse_frame_transform))
    est_ns, est_T = _poses(path, TOPIC_EST_POSE, load(TOPIC_EST_POSE, fx.parse_pose_in_frame))
    gt = load(TOPIC_GT_POSE, fx.parse_pose_in_frame)
    gt_ns, gt_T = _poses(path, TOPIC_GT_POSE, gt) if gt else (None, None)
    steps = load(TOPIC_EXPERT, fx.parse_expert_step)
    step_ns = _increasing(path, TOPIC_EXPERT, [s["t_ns"] for s in steps])
    arrays = _step_arrays(path, steps)

    _check_counts(path, config, len(jpegs), len(steps), step_ns)
    _check_image_size(path, jpegs[0], camera)
    log = DemoLog(
        camera=camera, T_BC=T_BC, image_t_s=time_s(image_ns), images_jpeg=jpegs,
        est_t_s=time_s(est_ns), est_T_IB=est_T, step_t_s=time_s(step_ns), **arrays,
        gt_t_s=None if gt_ns is None else time_s(gt_ns), gt_T_IB=gt_T, meta=_read_metadata(path, c),
    )
    try:
        log.validate()
    except DemoLogValidationError as e:
        raise DemoLogError(path, _FIELD_TOPIC.get(e.field), f"inconsistent content ({e})", _FIX_CONTRACT) from e
    return log


_FIELD_TOPIC = {"T_BC": TOPIC_TF, "image_t_s": TOPIC_IMAGE, "images_jpeg": TOPIC_IMAGE, "est_t_s": TOPIC_EST_POSE,
                "est_T_IB": TOPIC_EST_POSE, "gt_t_s": TOPIC_GT_POSE, "gt_T_IB": TOPIC_GT_POSE}


def _topic_messages(c: _Container, path: Path, topic: str, required: bool) -> list[tuple[int, dict]]:
    """(log time ns, decoded JSON) of every message on ``topic``, in log-time order."""
    expected = TOPIC_SCHEMAS[topic]
    fix = f"publish {expected} as JSON (schema encoding jsonschema) on {topic}; {_FIX_CONTRACT}"
    channels = [ch for ch in c.channels.values() if ch.topic == topic]
    for ch in channels:
        schema = c.schemas.get(ch.schema_id)
        if schema is None or schema.name != expected:
            found = "no schema" if schema is None else f"schema '{schema.name}'"
            raise DemoLogError(path, topic, f"has {found}, expected '{expected}'", fix)
        if schema.encoding != SchemaEncoding.JSONSchema or ch.message_encoding != MessageEncoding.JSON:
            raise DemoLogError(path, topic, f"is encoded as '{ch.message_encoding}' with a '{schema.encoding}' schema, "
                                            f"expected 'json' with a 'jsonschema' schema", fix)
    records = sorted((m for ch in channels for m in c.messages.pop(ch.id, [])), key=lambda m: m.log_time)  # pop: free as we go
    if not records:
        if required:
            problem = "is missing" if not channels else "has no messages"
            raise DemoLogError(path, topic, problem, fix)
        return []
    out = []
    for i, m in enumerate(records):
        try:
            msg = json.loads(m.data)
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise DemoLogError(path, topic, f"message {i} (log time {m.log_time / 1e9:.6f} s) is not JSON ({e})", fix) from e
        if not isinstance(msg, dict):
            raise DemoLogError(path, topic, f"message {i} is a JSON {type(msg).__name__}, expected an object", fix)
        out.append((m.log_time, msg))
    return out


def _parse_all(path: Path, topic: str, msgs: list[tuple[int, dict]], parse: Callable[[dict], Any]) -> list[Any]:
    out = []
    for i, (log_ns, msg) in enumerate(msgs):
        try:
            out.append(parse(msg))
        except fx.MessageFieldError as e:
            raise DemoLogError(path, topic, f"message {i} (log time {log_ns / 1e9:.6f} s): {e}",
                               f"follow the {TOPIC_SCHEMAS[topic]} schema; {_FIX_CONTRACT}") from e
    return out


def _increasing(path: Path, topic: str, t_ns: list[int]) -> list[int]:
    for i in range(1, len(t_ns)):
        if t_ns[i] <= t_ns[i - 1]:
            raise DemoLogError(path, topic, f"timestamps do not strictly increase in log-time order: message {i - 1} at "
                                            f"{t_ns[i - 1] / 1e9:.9f} s, message {i} at {t_ns[i] / 1e9:.9f} s",
                               "log each message once, with log time and header timestamp from one clock")
    return t_ns


def _check_images(path: Path, images: list[tuple[int, bytes, str]]) -> list[bytes]:
    for i, (_, data, fmt) in enumerate(images):
        if fmt.lower() not in ("jpeg", "jpg"):
            raise DemoLogError(path, TOPIC_IMAGE, f"message {i} has format '{fmt}', expected 'jpeg'",
                               "re-encode the images as JPEG")
        if not data.startswith(JPEG_SOI):
            raise DemoLogError(path, TOPIC_IMAGE, f"message {i} says jpeg but its data has no JPEG start marker",
                               "log the encoded JPEG bytes, base64 in 'data'")
    return [data for _, data, _ in images]


def _check_image_size(path: Path, jpeg: bytes, camera: Camera) -> None:
    try:
        h, w = decode_jpeg(jpeg).shape[:2]
    except ValueError as e:
        raise DemoLogError(path, TOPIC_IMAGE, "message 0 does not decode as JPEG", "log valid JPEG bytes") from e
    if (w, h) != (camera.width, camera.height):
        raise DemoLogError(path, TOPIC_IMAGE, f"images are {w}x{h} but {TOPIC_CALIBRATION} says {camera.width}x{camera.height}",
                           "log the calibration of the images as logged (rescale K if the images were resized)")


def _single_calibration(path: Path, calibs: list[tuple[int, str, Camera]]) -> Camera:
    for i, (_, frame_id, cam) in enumerate(calibs):
        if frame_id != CAMERA_FRAME:
            raise DemoLogError(path, TOPIC_CALIBRATION, f"message {i} has frame_id '{frame_id}', expected '{CAMERA_FRAME}'",
                               f"name the camera frame '{CAMERA_FRAME}'")
        if cam != calibs[0][2]:
            raise DemoLogError(path, TOPIC_CALIBRATION, f"message {i} differs from message 0: the calibration changes mid-flight",
                               "log one fixed calibration (repeating the same message is fine)")
    return calibs[0][2]


def _extrinsic(path: Path, tfs: list[tuple[int, str, str, np.ndarray]]) -> np.ndarray:
    """T_BC from the base_link -> camera transforms on /tf (others, such as world -> base_link, are ignored)."""
    T = [t for _, parent, child, t in tfs if (parent, child) == (BODY_FRAME, CAMERA_FRAME)]
    if not T:
        pairs = sorted({f"{p}->{c}" for _, p, c, _ in tfs})
        raise DemoLogError(path, TOPIC_TF, f"has no {BODY_FRAME}->{CAMERA_FRAME} transform (found {', '.join(pairs)})",
                           f"log the camera extrinsic as a FrameTransform with parent '{BODY_FRAME}', child '{CAMERA_FRAME}'")
    worst = max(float(np.abs(t - T[0]).max()) for t in T)
    if worst > 1e-9:
        raise DemoLogError(path, TOPIC_TF, f"the {BODY_FRAME}->{CAMERA_FRAME} transform changes mid-flight (by up to {worst:.3g})",
                           "log one static camera extrinsic")
    return T[0]


def _poses(path: Path, topic: str, poses: list[tuple[int, str, np.ndarray]]) -> tuple[list[int], np.ndarray]:
    for i, (_, frame_id, _) in enumerate(poses):
        if frame_id != WORLD_FRAME:
            raise DemoLogError(path, topic, f"message {i} has frame_id '{frame_id}', expected '{WORLD_FRAME}'",
                               f"log body poses in the world frame '{WORLD_FRAME}' (z up)")
    t_ns = _increasing(path, topic, [t for t, _, _ in poses])
    return t_ns, np.stack([T for _, _, T in poses])


def _step_arrays(path: Path, steps: list[dict[str, Any]]) -> dict[str, np.ndarray | None]:
    rows = {s["x_des"].shape[0] for s in steps}
    if len(rows) != 1:
        raise DemoLogError(path, TOPIC_EXPERT, f"x_des has {sorted(rows)} rows across steps: the horizon N must not change",
                           "log N+1 reference rows at every step")
    with_truth = [s["x_true"] is not None for s in steps]
    if any(with_truth) and not all(with_truth):
        raise DemoLogError(path, TOPIC_EXPERT, f"x_true is set on {sum(with_truth)} of {len(steps)} steps",
                           "log x_true on every step (simulation) or on none (real robot)")
    out: dict[str, np.ndarray | None] = {k: np.stack([s[k] for s in steps]) for k in ("o_bar", "u", "u_bar", "x_bar", "x_des", "x_hat")}
    out["solve_ms"] = np.array([s["solve_ms"] for s in steps])
    out["x_true"] = np.stack([s["x_true"] for s in steps]) if all(with_truth) else None
    return out


def _check_counts(path: Path, config: DemoReadConfig, n_images: int, n_steps: int, step_ns: list[int]) -> None:
    if n_images < config.min_images:
        raise DemoLogError(path, TOPIC_IMAGE, f"has {n_images} images, fewer than the minimum {config.min_images}",
                           "record a longer flight, or lower DemoReadConfig.min_images")
    if n_steps < config.min_steps:
        raise DemoLogError(path, TOPIC_EXPERT, f"has {n_steps} steps, fewer than the minimum {config.min_steps}",
                           "record a longer flight, or lower DemoReadConfig.min_steps")
    if config.step_dt_s is not None:
        dt_s = float(np.median(np.diff(step_ns))) / 1e9
        if abs(dt_s - config.step_dt_s) > config.step_dt_rel_tol * config.step_dt_s:
            raise DemoLogError(path, TOPIC_EXPERT, f"steps come every {dt_s:.4g} s (median) but the expert runs every "
                                                   f"{config.step_dt_s:.4g} s", "log one message per MPC step")


def _read_metadata(path: Path, c: _Container) -> dict[str, Any]:
    """``meta`` from the optional 'tubenerf' metadata record, after checking its version and layouts."""
    md = c.metadata.get(METADATA_NAME)
    if md is None:
        return {}
    fix = f"write the '{METADATA_NAME}' metadata record as in {CONTRACT_DOC}, or leave it out"
    version = md.get("contract_version", "")
    if version.split(".")[0] != CONTRACT_VERSION.split(".")[0]:
        raise DemoLogError(path, None, f"metadata '{METADATA_NAME}' has contract_version '{version}', this reader reads "
                                       f"{CONTRACT_VERSION.split('.')[0]}.x", fix)
    for key, names in (("state_layout", STATE_NAMES), ("input_layout", INPUT_NAMES), ("o_bar_layout", STATE_NAMES)):
        if key in md and _json_or_none(md[key]) != list(names):
            raise DemoLogError(path, None, f"metadata '{METADATA_NAME}' has {key} {md[key]}, expected {list(names)}",
                               "reorder the logged vectors to the layouts of tubenerf_flow.frames")
    meta = _json_or_none(md.get("meta", "{}"))
    if not isinstance(meta, dict):
        raise DemoLogError(path, None, f"metadata '{METADATA_NAME}' key 'meta' is not a JSON object", fix)
    return meta


def _json_or_none(s: str) -> Any:
    try:
        return json.loads(s)
    except json.JSONDecodeError:
        return None
