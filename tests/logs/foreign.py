"""A demonstration MCAP written the way a user's own logger would: straight with the ``mcap``
library, messages built here as plain dicts (quaternions by scipy), not by tubenerf's writer.

Hooks let a test break the file in one precise way (drop a topic, swap a schema, edit a message).
"""

from __future__ import annotations

import base64
import json
from pathlib import Path
from typing import Callable

import numpy as np
from mcap.writer import CompressionType, Writer
from scipy.spatial.transform import Rotation

from tubenerf_flow.logs.demo_log import DemoLog
from tubenerf_flow.logs.foxglove import SCHEMAS

Mutate = Callable[[str, int, dict], "dict | bytes | None"]


def _stamp(t_s: float) -> dict:
    ns = int(round(t_s * 1e9))
    return {"sec": ns // 10**9, "nsec": ns % 10**9}


def _pose(T: np.ndarray) -> tuple[dict, dict]:
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()  # scalar-last, as Foxglove
    q = np.array([x, y, z, w], dtype=np.float32).astype(float)  # a float32 logger: |q| = 1 ± 1e-7
    return ({"x": T[0, 3], "y": T[1, 3], "z": T[2, 3]}, {"x": q[0], "y": q[1], "z": q[2], "w": q[3]})


def foreign_messages(log: DemoLog) -> list[tuple[float, str, dict]]:
    """(time s, topic, message) of one flight, in an order no player would use (grouped by topic)."""
    cam = log.camera
    out: list[tuple[float, str, dict]] = []
    for t, b in zip(log.image_t_s, log.images_jpeg):
        out.append((t, "/camera/image", {"timestamp": _stamp(t), "frame_id": "camera",
                                         "data": base64.b64encode(b).decode(), "format": "jpeg"}))
    t0 = float(log.image_t_s[0])
    k = [cam.fx, 0, cam.cx - 0.5, 0, cam.fy, cam.cy - 0.5, 0, 0, 1]
    out.append((t0, "/camera/calibration", {
        "timestamp": _stamp(t0), "frame_id": "camera", "width": cam.width, "height": cam.height,
        "distortion_model": "plumb_bob", "D": [*cam.dist, 0.0], "K": k, "R": [1, 0, 0, 0, 1, 0, 0, 0, 1],
        "P": [k[0], 0, k[2], 0, 0, k[4], k[5], 0, 0, 0, 1, 0]}))
    trans, rot = _pose(log.T_BC)
    out.append((t0, "/tf", {"timestamp": _stamp(t0), "parent_frame_id": "base_link", "child_frame_id": "camera",
                            "translation": trans, "rotation": rot}))
    # a real /tf carries other transforms too; the reader must pick base_link -> camera
    out.append((t0, "/tf", {"timestamp": _stamp(t0), "parent_frame_id": "base_link", "child_frame_id": "imu",
                            "translation": {"x": 0, "y": 0, "z": 0.01}, "rotation": {"x": 0, "y": 0, "z": 0, "w": 1}}))
    for topic, ts, Ts in (("/estimator/pose", log.est_t_s, log.est_T_IB), ("/ground_truth/pose", log.gt_t_s, log.gt_T_IB)):
        if ts is None:
            continue
        for t, T in zip(ts, Ts):
            p, q = _pose(T)
            out.append((t, topic, {"timestamp": _stamp(t), "frame_id": "world", "pose": {"position": p, "orientation": q}}))
    for i, t in enumerate(log.step_t_s):
        msg = {"timestamp": _stamp(t), "o_bar": log.o_bar[i].tolist(), "u": log.u[i].tolist(),
               "u_bar": log.u_bar[i].tolist(), "x_bar": log.x_bar[i].tolist(), "x_des": log.x_des[i].tolist(),
               "x_hat": log.x_hat[i].tolist()}
        if log.solve_ms is not None:
            msg["solve_ms"] = float(log.solve_ms[i])
        out.append((t, "/expert/step", msg))
    out.append((t0, "/imu", {"accel": [0, 0, 9.81]}))  # a topic outside the contract
    return out


def write_foreign(path: Path, log: DemoLog, *, drop: tuple[str, ...] = (), schemas: dict[str, tuple[str, str]] | None = None,
                  mutate: Mutate | None = None, chunking: bool = True, data_crcs: bool = False, crcs: bool = True,
                  compression: CompressionType = CompressionType.ZSTD, metadata: dict[str, str] | None = None,
                  schema_data: dict[str, bytes] | None = None, library: str = "a-users-logger/0.1") -> Path:
    """schemas: topic -> (schema name, schema encoding) to override; schema_data: topic -> the bytes
    embedded as its schema; mutate(topic, index, msg) returns the message to write (a dict, raw bytes,
    or None to drop it). crcs, data_crcs: the mcap Writer's enable_crcs (chunks, summary; on by
    default) and enable_data_crcs (the data section; off by default)."""
    schemas, schema_data = schemas or {}, schema_data or {}
    with open(path, "wb") as f:
        w = Writer(f, compression=compression, use_chunking=chunking, enable_crcs=crcs, enable_data_crcs=data_crcs)
        w.start(profile="", library=library)
        ids: dict[str, int] = {}
        counts: dict[str, int] = {}
        for t, topic, msg in foreign_messages(log):
            if topic in drop:
                continue
            if topic not in ids:
                default = {"/camera/image": "foxglove.CompressedImage", "/camera/calibration": "foxglove.CameraCalibration",
                           "/tf": "foxglove.FrameTransform", "/estimator/pose": "foxglove.PoseInFrame",
                           "/ground_truth/pose": "foxglove.PoseInFrame", "/expert/step": "tubenerf.ExpertStep"}.get(topic)
                name, enc = schemas.get(topic, (default or "", "jsonschema" if default else ""))
                data = schema_data.get(topic, json.dumps(SCHEMAS[name]).encode() if name in SCHEMAS else b"")
                sid = w.register_schema(name, enc, data) if name else 0
                ids[topic] = w.register_channel(topic, "json", sid)
            i = counts.get(topic, 0)
            counts[topic] = i + 1
            out = mutate(topic, i, msg) if mutate else msg
            if out is None:
                continue
            data = out if isinstance(out, bytes) else json.dumps(out).encode()
            ns = int(round(t * 1e9))
            w.add_message(ids[topic], log_time=ns, publish_time=ns, data=data)
        if metadata is not None:
            w.add_metadata("tubenerf", metadata)
        w.finish()
    return path


def jpeg(width: int, height: int, seed: int = 0) -> bytes:
    """A textured JPEG of the given size, encoded here with OpenCV."""
    import cv2

    rng = np.random.default_rng(seed)
    bgr = cv2.resize(rng.integers(0, 256, (6, 8, 3), dtype=np.uint8), (width, height), interpolation=cv2.INTER_LINEAR)
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return buf.tobytes()
