"""Write a :class:`DemoLog` as ``demo.mcap``, the contract's Foxglove JSON profile (README 'Bring
your own flight', ``CONTRACT.md`` beside this module): JSON messages with embedded JSON Schemas
(``foxglove.py``), so the same file opens in Foxglove; every CRC on.
"""

from __future__ import annotations

import heapq
import json
import os
from pathlib import Path
from typing import Iterator

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from tubenerf_flow.frames import INPUT_NAMES, STATE_NAMES
from tubenerf_flow.logs import foxglove as fx
from tubenerf_flow.logs.contract import (BODY_FRAME, BUILTIN_WRITER, CAMERA_FRAME, CONTRACT_VERSION, METADATA_NAME,
                                         TOPIC_CALIBRATION, TOPIC_EST_POSE, TOPIC_EXPERT, TOPIC_GT_POSE, TOPIC_IMAGE,
                                         TOPIC_SCHEMAS, TOPIC_TF, WORLD_FRAME)
from tubenerf_flow.logs.demo_log import DemoLog, time_ns

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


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
