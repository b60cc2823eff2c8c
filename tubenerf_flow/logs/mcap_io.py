"""Write a :class:`DemoLog` as ``demo.mcap`` and read one back, strictly.

The file is the contract between the ``demo`` stage and a user who brings a real flight
(``CONTRACT.md`` beside this module): JSON messages with embedded JSON Schemas, Foxglove
schemas wherever one exists, so the same file opens in Foxglove.

Reading is strict: every byte the file protects with a CRC is checked, and every way a
file can be wrong (truncated, bit-flipped, wrong schema, missing topic or field, times out
of order, too short) ends in one :class:`DemoLogError` that names the file, the topic and
the fix. What no CRC protects is reported (:class:`CrcCoverage`, :func:`crc_coverage`).

Reading is three steps: the container (:func:`_read_container`, CRC-checked, encoding-blind),
one reader per message encoding that builds a :class:`DemoLog` from it (``_READERS``: the one
dispatch point; JSON here), and :func:`accept_demo_log`, the checks every reader's log goes
through (shapes and times, every image's size, images outside the poses' span, minimums). Why not ``mcap.reader.make_reader(f, validate_crcs=True)``: on a seekable file that
gives a ``SeekingReader``, which (mcap 1.6) checks chunk CRCs only, never the data-section or
summary CRC, and whose fallback for files without a chunk index reads with CRCs off. Here one
linear pass of ``mcap.stream_reader.StreamReader(validate_crcs=True)`` checks the chunk CRCs
and the data-section CRC, and :func:`_check_summary_crc` checks the summary CRC.
"""

from __future__ import annotations

import heapq
import json
import os
import stat
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Callable, Iterator, Literal

import numpy as np
import zstandard
from mcap.exceptions import EndOfFile, McapError, UnsupportedCompressionError
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema, Statistics
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from tubenerf_flow.camera import Camera
from tubenerf_flow.frames import INPUT_NAMES, STATE_NAMES
from tubenerf_flow.logs import foxglove as fx
from tubenerf_flow.logs.demo_log import (JPEG_SOI, DemoLog, DemoLogValidationError, check_image_sizes, drop_images,
                                         images_outside_poses, pose_span_s)
from tubenerf_flow.logs.contract import (CONTRACT_DOC, CONTRACT_VERSION, METADATA_NAME, DemoLogError, json_or_none,
                                         read_metadata, time_ns, time_s)

BUILTIN_WRITER = "tubenerf_flow.logs.mcap_io"
"""How :func:`write_demo_mcap` starts the MCAP header's ``library``; :func:`builtin_world` trusts only it."""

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


@dataclass(frozen=True)
class DemoReadConfig:
    """How much a demonstration must hold to be accepted.

    The defaults accept any file that follows the contract, so that every stage can re-read a
    stored ``demo.mcap``; the ``demo`` stage passes its own limits (``-s demo.min_images=…``).
    """

    min_images: int = 1
    """Fewest camera images accepted (COLMAP and the NeRF need views), after dropping those outside the poses."""
    min_steps: int = 2
    """Fewest expert steps accepted."""
    step_dt_s: float | None = None
    """Expected expert period, s (the tube's T_s, 0.1 in the paper); None skips the check."""
    step_dt_rel_tol: float = 0.1
    """Largest accepted relative difference between the median step period and ``step_dt_s``."""
    require_ground_truth: bool = False
    """Refuse a file without /ground_truth/pose (a simulated flight must have it)."""
    images_outside_poses: Literal["drop", "refuse"] = "drop"
    """Images captured before the first or after the last pose (estimator, and ground truth where
    logged): "drop" them (counted in :class:`ImportReport`), or "refuse" the file."""
    fix_prefix: str = "DemoReadConfig."
    """How the fix names a limit: the demo stage sets "-s demo." so that messages name its parameters."""
    inspect_args: str = ""
    """What follows FILE in the ``tubenerf-flow inspect FILE`` a refusal points to, so that inspect judges
    the file with the same settings (the demo stage passes its ``-s demo.…`` import settings)."""

    def __post_init__(self) -> None:
        if self.min_images < 1:
            raise ValueError(f"DemoReadConfig.min_images={self.min_images!r}: need at least 1")
        if self.min_steps < 2:
            raise ValueError(f"DemoReadConfig.min_steps={self.min_steps!r}: need at least 2 (one step has no period)")
        if self.step_dt_s is not None and not self.step_dt_s > 0:
            raise ValueError(f"DemoReadConfig.step_dt_s={self.step_dt_s!r}: must be > 0 s or None")
        if not 0 < self.step_dt_rel_tol < 1:
            raise ValueError(f"DemoReadConfig.step_dt_rel_tol={self.step_dt_rel_tol!r}: must lie in (0, 1)")
        if self.images_outside_poses not in ("drop", "refuse"):
            raise ValueError(f"DemoReadConfig.images_outside_poses={self.images_outside_poses!r}: expected 'drop' or 'refuse'")


@dataclass(frozen=True)
class CrcCoverage:
    """Which CRCs one MCAP file carries (all were checked where present)."""

    chunks: int = 0
    """Chunk records in the data section."""
    chunks_without_crc: int = 0
    """Of those, chunks written with CRC 0 (not protected)."""
    messages_outside_chunks: int = 0
    """Messages written outside any chunk: only the data-section CRC protects them."""
    data_section_crc: bool = False
    """The DataEnd record carries a data-section CRC (covers the header, schemas, channels,
    metadata and every record of the data section)."""
    summary_crc: bool | None = None
    """The footer carries a summary CRC; None: the file has no summary section."""
    ros2: bool = False
    """The file is a ROS 2 recording (rosbag2): the note names rosbag2's writer options."""

    def unprotected(self) -> list[str]:
        """What the importer reads that no CRC protects, in words ([] if everything is)."""
        if self.data_section_crc:
            return []
        out = ["the header, schemas, channels and metadata records (no data-section CRC)"]
        if self.messages_outside_chunks:
            out.append(f"{self.messages_outside_chunks} messages written outside chunks")
        if self.chunks_without_crc:
            out.append(f"{self.chunks_without_crc} of {self.chunks} chunks (written with CRC 0)")
        return out

    def note(self, path: str | os.PathLike) -> str | None:
        """One line for a log where something is unprotected, else None."""
        parts = self.unprotected()
        if not parts:
            return None
        return f"{path}: accepted without CRC protection of {'; '.join(parts)}: a changed byte there goes unnoticed; {self.fix()}"

    def fix(self) -> str:
        """How to record with every CRC on, for the writer that made this kind of file."""
        if self.ros2:  # rosbag2's MCAP plugin sets noChunkCRC and leaves enableDataCRC off by default
            return ("record with CRCs on: ros2 bag record -s mcap --storage-config-file FILE.yaml, the YAML holding "
                    "'noChunkCRC: false' and 'enableDataCRC: true' (mcap_ros2's Python Writer has no data-section CRC)")
        return "record with CRCs on (Python: mcap.writer.Writer(..., enable_data_crcs=True); chunk and summary CRCs are on by default)"


@dataclass(frozen=True)
class ImportReport:
    """What :func:`read_demo_import` did beside refusing: for the importing stage's log and metrics."""

    crc: CrcCoverage
    images_dropped: int = 0
    """Images outside the poses' span that were dropped (:attr:`DemoReadConfig.images_outside_poses`)."""
    pose_span_s: tuple[float, float] = (0.0, 0.0)
    """(first, last) time with a pose on every pose track, s."""

    def notes(self, path: str | os.PathLike) -> list[str]:
        """One line per thing the user should know (unprotected bytes, dropped images)."""
        out = [n for n in (self.crc.note(path),) if n]
        if self.images_dropped:
            lo, hi = self.pose_span_s
            out.append(f"{path}: dropped {self.images_dropped} images captured outside the poses' span "
                       f"[{lo:.6f}, {hi:.6f}] s (no pose to give them); log poses that cover every image to keep them")
        return out


# === writing =================================================================================
def write_demo_mcap(path: str | os.PathLike, log: DemoLog, *, imported: bool = False, compression: str = "zstd",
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
            prefix = f"{BUILTIN_WRITER}.import" if imported else BUILTIN_WRITER  # an import is never the built-in world
            writer.start(library=f"{prefix} contract {CONTRACT_VERSION}; {LIBRARY_IDENTIFIER}")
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
    solve_ms = None if log.solve_ms is None else log.solve_ms[i]
    msg = fx.expert_step_msg(t_ns, i, log.o_bar[i], log.u[i], log.u_bar[i], log.x_bar[i], log.x_des[i],
                             log.x_hat[i], x_true, solve_ms)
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

    library: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: dict[int, list[Message]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    statistics: Statistics | None = None
    footer: Footer | None = None
    end_offset: int = 0
    crc: CrcCoverage = field(default_factory=CrcCoverage)


_CORRUPT_ERRORS: tuple[type[BaseException], ...] = (
    McapError,  # EndOfFile, InvalidMagic, RecordLengthLimitExceeded, ...
    struct.error,  # a record cut short inside a fixed-size field
    UnicodeDecodeError,  # a string field that is not UTF-8
    zstandard.ZstdError,
    RuntimeError,  # lz4.frame: "LZ4F_decompress failed ..."
    MemoryError,  # a corrupt size field asking for an absurd buffer
    OverflowError,
)


def crc_coverage(path: str | os.PathLike) -> CrcCoverage:
    """Which CRCs ``path`` carries, after checking all of them (DemoLogError if one fails or the
    file is unreadable). For tools that describe a file (``inspect``) without importing it."""
    return _read_container(Path(path)).crc


def _describe(e: BaseException) -> str:
    """``Type: message``; mcap's EndOfFile has no message, so say what it means."""
    text = str(e).strip()
    if not text:
        text = "the file ends inside a record" if isinstance(e, EndOfFile) else "no detail"
    return f"{type(e).__name__}: {text}"


MCAP_MAGIC = b"\x89MCAP0\r\n"


def _read_container(path: Path) -> _Container:
    try:
        mode = os.stat(path).st_mode
        if not stat.S_ISREG(mode):  # a folder, a FIFO (opening one would block), a device
            what = "a folder" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode) else "not a regular file"
            raise DemoLogError(path, None, f"cannot be opened ({what}, not a file)", "pass the path of an .mcap file")
        f = open(path, "rb")
    except FileNotFoundError:
        raise DemoLogError(path, None, "no such file", "pass the path of an existing .mcap (-s demo.source=PATH.mcap)") from None
    except OSError as e:
        raise DemoLogError(path, None, f"cannot be opened ({e.strerror or e})", "check the path and its permissions") from e
    with f:
        head = f.read(len(MCAP_MAGIC))
        if not MCAP_MAGIC.startswith(head) or not head:  # empty, a README, a ROS 1 bag: not an MCAP at all
            what = "is empty (0 bytes)" if not head else f"is not an MCAP file (it starts with {head!r}, not {MCAP_MAGIC!r})"
            raise DemoLogError(path, None, what, "pass an MCAP recording of the flight (ros2 bag record -s mcap, or "
                                                 "the contract's Foxglove JSON writer)")
        f.seek(0)
        try:
            c = _scan_records(f)
            _check_summary_crc(f, c)
        except CRCValidationError as e:
            raise DemoLogError(path, None, f"corrupt MCAP ({e})", _FIX_CORRUPT) from e
        except UnsupportedCompressionError as e:
            raise DemoLogError(path, None, f"cannot decompress ({e})",
                               "install the mcap package's own dependencies: pip install lz4 zstandard") from e
        except _CORRUPT_ERRORS as e:
            raise DemoLogError(path, None, f"truncated or corrupt MCAP ({_describe(e)})", _FIX_CORRUPT) from e
    if c.statistics is not None:
        n_read = sum(len(v) for v in c.messages.values())
        if c.statistics.message_count != n_read:
            raise DemoLogError(path, None, f"corrupt MCAP (its statistics count {c.statistics.message_count} messages, "
                                           f"the data section holds {n_read})", _FIX_CORRUPT)
    return c


def _scan_records(f: IO[bytes]) -> _Container:
    """One pass over every record; chunk and data-section CRCs are checked, and counted, here."""
    size = os.fstat(f.fileno()).st_size
    c = _Container()
    cov = {"chunks": 0, "chunks_without_crc": 0, "messages_outside_chunks": 0}
    data_crc, in_data = False, True
    for record in StreamReader(f, validate_crcs=True, emit_chunks=True, record_size_limit=size).records:
        if isinstance(record, Chunk):
            cov["chunks"] += 1
            cov["chunks_without_crc"] += record.uncompressed_crc == 0
            for inner in breakup_chunk(record, validate_crc=True):
                _take(c, inner, in_data)
            continue
        if isinstance(record, DataEnd):
            in_data, data_crc = False, record.data_section_crc != 0
        elif isinstance(record, Message):
            cov["messages_outside_chunks"] += 1
        _take(c, record, in_data)
    if in_data:  # the spec requires DataEnd; without it the data-section CRC was never checked
        raise McapError("no DataEnd record before the footer")
    c.end_offset = f.tell()
    has_summary = c.footer is not None and c.footer.summary_start != 0
    c.crc = CrcCoverage(**cov, data_section_crc=data_crc,
                        summary_crc=(c.footer.summary_crc != 0) if has_summary else None, ros2=_is_ros2(c))
    return c


def _take(c: _Container, record: Any, in_data: bool) -> None:
    if isinstance(record, Header):
        c.library = record.library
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
    return read_demo_import(path, config, ros2_mapping)[0]


def read_demo_import(path: str | os.PathLike, config: DemoReadConfig = DemoReadConfig(),
                     ros2_mapping=None) -> tuple[DemoLog, ImportReport]:
    """:func:`read_demo_mcap`, with the :class:`ImportReport` (CRC coverage, dropped images) for the log."""
    path = Path(path)
    c = _read_container(path)
    if _is_ros2(c):  # the ROS 2 profile: ros2msg schemas, cdr messages
        from tubenerf_flow.logs import ros2

        log = ros2.read_ros2_demo(path, c, config, ros2_mapping)
    else:
        log = _build_log(path, c, config)
    return accept_demo_log(path, log, config, c.crc)


def _is_ros2(c) -> bool:
    from tubenerf_flow.logs import ros2

    return ros2.is_ros2_container(list(c.channels.values()), c.schemas)


def builtin_world(log: DemoLog) -> dict | None:
    """The built-in world's spec (``WorldSpec`` JSON) of a flight flown in it, else None.

    Only a file written by :func:`write_demo_mcap` (MCAP header ``library`` starting with
    :data:`BUILTIN_WRITER`) says so, in ``meta["world"]``; in anyone else's file ``meta`` is
    free-form and its "world" key means nothing here.
    """
    world = log.meta.get("world")
    if not log.writer.startswith(BUILTIN_WRITER + " ") or not isinstance(world, dict):
        return None
    return world


def _json_log(path: Path, c: _Container, config: DemoReadConfig) -> DemoLog:
    """The contract's JSON encoding (Foxglove JSON schemas) as a DemoLog, before :func:`accept_demo_log`."""

    def load(topic: str, parse: Callable[[dict], Any]) -> list[Any]:
        required = topic in REQUIRED_TOPICS or (topic == TOPIC_GT_POSE and config.require_ground_truth)
        return _parse_all(path, topic, _topic_messages(c, path, topic, required), parse)

    images = load(TOPIC_IMAGE, fx.parse_compressed_image)
    image_ns = _increasing(path, TOPIC_IMAGE, [t for t, _, _, _ in images])
    jpegs = _check_images(path, images)
    camera = _single_calibration(path, load(TOPIC_CALIBRATION, fx.parse_camera_calibration))
    T_BC = _extrinsic(path, load(TOPIC_TF, fx.parse_frame_transform))
    est_ns, est_T = _poses(path, TOPIC_EST_POSE, load(TOPIC_EST_POSE, fx.parse_pose_in_frame))
    gt = load(TOPIC_GT_POSE, fx.parse_pose_in_frame)
    gt_ns, gt_T = _poses(path, TOPIC_GT_POSE, gt) if gt else (None, None)
    steps = load(TOPIC_EXPERT, fx.parse_expert_step)
    step_ns = _increasing(path, TOPIC_EXPERT, [s["t_ns"] for s in steps])
    return DemoLog(
        camera=camera, T_BC=T_BC, image_t_s=time_s(image_ns), images_jpeg=jpegs,
        est_t_s=time_s(est_ns), est_T_IB=est_T, step_t_s=time_s(step_ns), **_step_arrays(path, steps),
        gt_t_s=None if gt_ns is None else time_s(gt_ns), gt_T_IB=gt_T, meta=read_metadata(path, c.metadata), writer=c.library,
    )


_READERS: dict[str, Callable[[Path, _Container, DemoReadConfig], DemoLog]] = {MessageEncoding.JSON: _json_log}
"""Message encoding -> the reader that builds a DemoLog from the container: the one dispatch point."""


def _build_log(path: Path, c: _Container, config: DemoReadConfig) -> DemoLog:
    """Dispatch on the message encoding of the contract's channels (JSON where there is none or several:
    the JSON reader then names what is wrong, topic by topic)."""
    encodings = {ch.message_encoding for ch in c.channels.values() if ch.topic in TOPIC_SCHEMAS}
    encoding = encodings.pop() if len(encodings) == 1 else MessageEncoding.JSON
    return _READERS.get(encoding, _json_log)(path, c, config)


def accept_demo_log(path: str | os.PathLike, log: DemoLog, config: DemoReadConfig = DemoReadConfig(),
                    crc: CrcCoverage | None = None) -> tuple[DemoLog, ImportReport]:
    """The checks every reader runs on the DemoLog it built, whatever the file's encoding:
    shapes and strictly increasing times (:meth:`DemoLog.validate`), every image's size against
    the calibration, images outside the poses' span (dropped or refused, never given a clamped
    pose), the minimums and the expert period of ``config``. DemoLogError names what is wrong."""
    path = Path(path)
    try:
        log.validate()
        check_image_sizes(log)
    except DemoLogValidationError as e:
        fix = ("log the calibration of the images as logged, and every image at that size"
               if e.field == "images_jpeg" else _FIX_CONTRACT)
        raise DemoLogError(path, _FIELD_TOPIC.get(e.field), f"inconsistent content ({e.problem})", fix) from e
    outside = images_outside_poses(log)
    span = pose_span_s(log)
    if outside.any() and config.images_outside_poses == "refuse":
        raise DemoLogError(path, TOPIC_IMAGE, f"{int(outside.sum())} of {log.n_images} images lie outside the poses' "
                                              f"span [{span[0]:.6f}, {span[1]:.6f}] s, where they would get no pose",
                           f"log poses that cover every image, or set {config.fix_prefix}images_outside_poses=drop")
    log = drop_images(log, outside) if outside.any() else log
    _check_counts(path, config, log)
    return log, ImportReport(crc or CrcCoverage(), int(outside.sum()), span)


_FIELD_TOPIC = {"T_BC": TOPIC_TF, "image_t_s": TOPIC_IMAGE, "images_jpeg": TOPIC_IMAGE, "est_t_s": TOPIC_EST_POSE,
                "est_T_IB": TOPIC_EST_POSE, "gt_t_s": TOPIC_GT_POSE, "gt_T_IB": TOPIC_GT_POSE, "camera": TOPIC_CALIBRATION}


def _topic_messages(c: _Container, path: Path, topic: str, required: bool) -> list[tuple[int, dict]]:
    """(log time ns, decoded JSON) of every message on ``topic``, in log-time order."""
    expected = TOPIC_SCHEMAS[topic]
    fix = f"publish {expected} as JSON (schema encoding jsonschema, the schema embedded) on {topic}; {_FIX_CONTRACT}"
    channels = [ch for ch in c.channels.values() if ch.topic == topic]
    for ch in channels:
        schema = c.schemas.get(ch.schema_id)
        if schema is None or schema.name != expected:
            found = "no schema" if schema is None else f"schema '{schema.name}'"
            raise DemoLogError(path, topic, f"has {found}, expected '{expected}'", fix)
        if schema.encoding != SchemaEncoding.JSONSchema or ch.message_encoding != MessageEncoding.JSON:
            raise DemoLogError(path, topic, f"is encoded as '{ch.message_encoding}' with a '{schema.encoding}' schema, "
                                            f"expected 'json' with a 'jsonschema' schema", fix)
        if not isinstance(json_or_none(schema.data), dict):
            raise DemoLogError(path, topic, f"schema '{schema.name}' embeds no JSON Schema (its data is "
                                            f"{'empty' if not schema.data else 'not a JSON object'})", fix)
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


def _check_images(path: Path, images: list[tuple[int, str, bytes, str]]) -> list[bytes]:
    for i, (t_ns, frame_id, data, fmt) in enumerate(images):
        where = f"message {i} (t = {t_ns / 1e9:.6f} s)"
        if frame_id != CAMERA_FRAME:
            raise DemoLogError(path, TOPIC_IMAGE, f"{where} has frame_id '{frame_id}', expected '{CAMERA_FRAME}'",
                               f"name the camera frame '{CAMERA_FRAME}' on {TOPIC_IMAGE}, {TOPIC_CALIBRATION} and {TOPIC_TF}")
        if fmt.lower() not in ("jpeg", "jpg"):
            raise DemoLogError(path, TOPIC_IMAGE, f"{where} has format '{fmt}', expected 'jpeg'",
                               "re-encode the images as JPEG")
        if not data.startswith(JPEG_SOI):
            raise DemoLogError(path, TOPIC_IMAGE, f"{where} says jpeg but its data has no JPEG start marker",
                               "log the encoded JPEG bytes, base64 in 'data'")
    return [data for _, _, data, _ in images]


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
    out: dict[str, np.ndarray | None] = {k: np.stack([s[k] for s in steps]) for k in ("o_bar", "u", "u_bar", "x_bar", "x_des", "x_hat")}
    for name, what in (("x_true", "on every step (simulation) or on none (real robot)"),
                       ("solve_ms", "on every step or on none")):
        present = [s[name] is not None for s in steps]
        if any(present) and not all(present):
            raise DemoLogError(path, TOPIC_EXPERT, f"{name} is set on {sum(present)} of {len(steps)} steps", f"log {name} {what}")
        out[name] = np.array([s[name] for s in steps], dtype=float) if all(present) else None
    return out


def _check_counts(path: Path, config: DemoReadConfig, log: DemoLog) -> None:
    more = f"record a longer flight, or lower {config.fix_prefix}"
    if log.n_images < config.min_images:
        raise DemoLogError(path, TOPIC_IMAGE, f"has {log.n_images} images with a pose, fewer than the minimum "
                                              f"{config.min_images}", f"{more}min_images")
    if log.n_steps < config.min_steps:
        raise DemoLogError(path, TOPIC_EXPERT, f"has {log.n_steps} steps, fewer than the minimum {config.min_steps}",
                           f"{more}min_steps")
    if config.step_dt_s is not None:
        dt_s = float(np.median(np.diff(log.step_t_s)))
        if abs(dt_s - config.step_dt_s) > config.step_dt_rel_tol * config.step_dt_s:
            raise DemoLogError(path, TOPIC_EXPERT, f"steps come every {dt_s:.4g} s (median) but the expert runs every "
                                                   f"{config.step_dt_s:.4g} s (±{config.step_dt_rel_tol:.0%})",
                               f"log one message per MPC step, or widen {config.fix_prefix}step_dt_rel_tol")
