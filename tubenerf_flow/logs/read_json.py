"""The Foxglove JSON reader: a contract file's JSON messages, decoded topic by topic into a
:class:`~tubenerf_flow.logs.accept.Scan`, every problem collected (one broken topic hides none of the
others); ``accept`` judges the scan. Each ``parse_*`` function takes one decoded JSON message and
raises :class:`MessageFieldError` naming the field when it does not follow its schema
(``foxglove.py`` holds the schemas and writes these messages).
"""

from __future__ import annotations

import base64
import binascii
import json
import math
from typing import Any, Callable

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding

from tubenerf_flow.camera import Camera
from tubenerf_flow.frames import NU, NX
from tubenerf_flow.logs.accept import Scan, moved
from tubenerf_flow.logs.container import Container
from tubenerf_flow.logs.contract import (BODY_FRAME, CAMERA_FRAME, FIX_CONTRACT, FOXGLOVE, FOXGLOVE_TOPICS,
                                         PIXEL_CENTRE_OFFSET, REQUIRED_TOPICS, TOPIC_CALIBRATION, TOPIC_EST_POSE,
                                         TOPIC_EXPERT, TOPIC_GT_POSE, TOPIC_IMAGE, TOPIC_SCHEMAS, TOPIC_TF, WORLD_FRAME,
                                         DemoReadConfig, Ros2Mapping, json_or_none)
from tubenerf_flow.logs.demo_log import JPEG_SOI, jpeg_size
from tubenerf_flow.logs.foxglove import NS_PER_S, pose_matrix


def scan(c: Container, config: DemoReadConfig, mapping: Ros2Mapping | None = None) -> Scan:
    """Every contract topic of a Foxglove JSON container decoded (``mapping`` is the ROS 2 profile's: unused)."""
    s = Scan(FOXGLOVE, FOXGLOVE_TOPICS)

    def load(topic: str, parse: Callable[[dict], Any]) -> list[Any] | None:
        required = topic in REQUIRED_TOPICS or (topic == TOPIC_GT_POSE and config.require_ground_truth)
        msgs = _topic_messages(s, c, topic, required)
        return None if msgs is None else _parse_all(s, topic, msgs, parse)

    images = load(TOPIC_IMAGE, parse_compressed_image)
    if images:
        _images(s, images)
    calibs = load(TOPIC_CALIBRATION, parse_camera_calibration)
    if calibs:
        _calibration(s, calibs)
    tfs = load(TOPIC_TF, parse_frame_transform)
    if tfs:
        _extrinsic(s, tfs)
    est = load(TOPIC_EST_POSE, parse_pose_in_frame)
    if est and _in_world(s, TOPIC_EST_POSE, est):
        s.est_ns, s.est_T_IB = [t for t, _, _ in est], np.stack([T for _, _, T in est])
        s.est_velocity = "x_hat of the expert steps"
    gt = load(TOPIC_GT_POSE, parse_pose_in_frame)
    if gt and _in_world(s, TOPIC_GT_POSE, gt):
        s.gt_ns, s.gt_T_IB = [t for t, _, _ in gt], np.stack([T for _, _, T in gt])
    steps = load(TOPIC_EXPERT, parse_expert_step)
    if steps:
        _steps(s, steps)
    return s


def _topic_messages(s: Scan, c: Container, topic: str, required: bool) -> list[tuple[int, dict]] | None:
    """(log time ns, decoded JSON) of every message on ``topic``, in log-time order; None on a problem
    (and [] for an optional topic that is not there)."""
    expected = TOPIC_SCHEMAS[topic]
    fix = f"publish {expected} as JSON (schema encoding jsonschema, the schema embedded) on {topic}; {FIX_CONTRACT}"
    channels = [ch for ch in c.channels.values() if ch.topic == topic]
    for ch in channels:
        schema = c.schemas.get(ch.schema_id)
        if schema is None or schema.name != expected:
            found = "no schema" if schema is None else f"schema '{schema.name}'"
            return s.add(topic, f"has {found}, expected '{expected}'", fix)
        if schema.encoding != SchemaEncoding.JSONSchema or ch.message_encoding != MessageEncoding.JSON:
            return s.add(topic, f"is encoded as '{ch.message_encoding}' with a '{schema.encoding}' schema, "
                                f"expected 'json' with a 'jsonschema' schema", fix)
        if not isinstance(json_or_none(schema.data), dict):
            return s.add(topic, f"schema '{schema.name}' embeds no JSON Schema (its data is "
                                f"{'empty' if not schema.data else 'not a JSON object'})", fix)
    records = sorted((m for ch in channels for m in c.messages.pop(ch.id, [])), key=lambda m: m.log_time)  # pop: free as we go
    if not records:
        return s.add(topic, "is missing" if not channels else "has no messages", fix) if required else []
    out = []
    for i, m in enumerate(records):
        try:
            msg = json.loads(m.data)
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            return s.add(topic, f"message {i} (log time {m.log_time / 1e9:.6f} s) is not JSON ({e})", fix)
        if not isinstance(msg, dict):
            return s.add(topic, f"message {i} is a JSON {type(msg).__name__}, expected an object", fix)
        out.append((m.log_time, msg))
    return out


def _parse_all(s: Scan, topic: str, msgs: list[tuple[int, dict]], parse: Callable[[dict], Any]) -> list[Any] | None:
    out = []
    for i, (log_ns, msg) in enumerate(msgs):
        try:
            out.append(parse(msg))
        except MessageFieldError as e:
            return s.add(topic, f"message {i} (log time {log_ns / 1e9:.6f} s): {e}",
                         f"follow the {TOPIC_SCHEMAS[topic]} schema; {FIX_CONTRACT}")
    return out


def _images(s: Scan, images: list[tuple[int, str, bytes, str]]) -> None:
    for i, (t_ns, frame_id, data, fmt) in enumerate(images):
        where = f"message {i} (t = {t_ns / 1e9:.6f} s)"
        if frame_id != CAMERA_FRAME:
            return s.add(TOPIC_IMAGE, f"{where} has frame_id '{frame_id}', expected '{CAMERA_FRAME}'",
                         f"name the camera frame '{CAMERA_FRAME}' on {TOPIC_IMAGE}, {TOPIC_CALIBRATION} and {TOPIC_TF}")
        if fmt.lower() not in ("jpeg", "jpg"):
            return s.add(TOPIC_IMAGE, f"{where} has format '{fmt}', expected 'jpeg'", "re-encode the images as JPEG")
        if not data.startswith(JPEG_SOI):
            return s.add(TOPIC_IMAGE, f"{where} says jpeg but its data has no JPEG start marker",
                         "log the encoded JPEG bytes, base64 in 'data'")
    s.image_ns, s.images_jpeg = [t for t, _, _, _ in images], [data for _, _, data, _ in images]
    s.image_kind, s.image_frame, s.image_size = TOPIC_SCHEMAS[TOPIC_IMAGE], CAMERA_FRAME, jpeg_size(s.images_jpeg[0])


def _calibration(s: Scan, calibs: list[tuple[int, str, Camera]]) -> None:
    for i, (_, frame_id, cam) in enumerate(calibs):
        if frame_id != CAMERA_FRAME:
            return s.add(TOPIC_CALIBRATION, f"message {i} has frame_id '{frame_id}', expected '{CAMERA_FRAME}'",
                         f"name the camera frame '{CAMERA_FRAME}'")
        if cam != calibs[0][2]:
            return s.add(TOPIC_CALIBRATION, f"message {i} differs from message 0: the calibration changes mid-flight",
                         "log one fixed calibration (repeating the same message is fine)")
    s.camera, s.distortion_model, s.camera_frame = calibs[0][2], "plumb_bob", CAMERA_FRAME


def _extrinsic(s: Scan, tfs: list[tuple[int, str, str, np.ndarray]]) -> None:
    """T_BC from the base_link -> camera transforms on /tf (others, such as world -> base_link, are ignored)."""
    T = [t for _, parent, child, t in tfs if (parent, child) == (BODY_FRAME, CAMERA_FRAME)]
    if not T:
        pairs = sorted({f"{p}->{c}" for _, p, c, _ in tfs})
        return s.add(TOPIC_TF, f"has no {BODY_FRAME}->{CAMERA_FRAME} transform (found {', '.join(pairs)})",
                     f"log the camera extrinsic as a FrameTransform with parent '{BODY_FRAME}', child '{CAMERA_FRAME}'")
    worst = moved(T)
    if worst is not None:
        return s.add(TOPIC_TF, f"the {BODY_FRAME}->{CAMERA_FRAME} transform changes mid-flight (by up to {worst:.3g})",
                     "log one static camera extrinsic")
    s.tf_chain, s.T_BC = [BODY_FRAME, CAMERA_FRAME], T[0]


def _in_world(s: Scan, topic: str, poses: list[tuple[int, str, np.ndarray]]) -> bool:
    for i, (_, frame_id, _) in enumerate(poses):
        if frame_id != WORLD_FRAME:
            s.add(topic, f"message {i} has frame_id '{frame_id}', expected '{WORLD_FRAME}'",
                  f"log body poses in the world frame '{WORLD_FRAME}' (z up)")
            return False
    return True


def _steps(s: Scan, steps: list[dict[str, Any]]) -> None:
    rows = {st["x_des"].shape[0] for st in steps}
    if len(rows) != 1:
        return s.add(TOPIC_EXPERT, f"x_des has {sorted(rows)} rows across steps: the horizon N must not change",
                     "log N+1 reference rows at every step")
    out: dict[str, np.ndarray | None] = {k: np.stack([st[k] for st in steps]) for k in ("o_bar", "u", "u_bar", "x_bar", "x_des", "x_hat")}
    for name, what in (("x_true", "on every step (simulation) or on none (real robot)"),
                       ("solve_ms", "on every step or on none")):
        present = [st[name] is not None for st in steps]
        if any(present) and not all(present):
            return s.add(TOPIC_EXPERT, f"{name} is set on {sum(present)} of {len(steps)} steps", f"log {name} {what}")
        out[name] = np.array([st[name] for st in steps], dtype=float) if all(present) else None
    s.step_ns, s.steps = [st["t_ns"] for st in steps], out


class MessageFieldError(ValueError):
    """One message does not follow its schema: ``field`` (dotted path) and what is wrong."""

    def __init__(self, field_name: str, problem: str):
        self.field = field_name
        self.problem = problem
        super().__init__(f"field '{field_name}' {problem}")


# --- message parsers -----------------------------------------------------------------------
def parse_time_ns(msg: dict, key: str = "timestamp") -> int:
    """Foxglove time at ``msg[key]`` -> integer nanoseconds."""
    t = _get(msg, key, dict)
    sec, nsec = _get(t, "sec", int, key), _get(t, "nsec", int, key)
    if sec < 0 or not 0 <= nsec < NS_PER_S:
        raise MessageFieldError(key, f"is {{sec: {sec}, nsec: {nsec}}}: need sec ≥ 0 and 0 ≤ nsec < 1e9")
    return sec * NS_PER_S + nsec


def parse_compressed_image(msg: dict) -> tuple[int, str, bytes, str]:
    """-> (time ns, frame_id, encoded bytes, format)."""
    t_ns = parse_time_ns(msg)
    frame_id = _get(msg, "frame_id", str)
    fmt = _get(msg, "format", str)
    data = _get(msg, "data", str)
    try:
        raw = base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError) as e:
        raise MessageFieldError("data", f"is not base64 ({e})") from e
    return t_ns, frame_id, raw, fmt


def parse_camera_calibration(msg: dict) -> tuple[int, str, Camera]:
    """-> (time ns, frame_id, Camera). Accepts plumb_bob with 4 or 5 coefficients (k3 must be 0)."""
    t_ns = parse_time_ns(msg)
    frame_id = _get(msg, "frame_id", str)
    width, height = _get(msg, "width", int), _get(msg, "height", int)
    if width <= 0 or height <= 0:
        raise MessageFieldError("width", f"and height are {width}x{height}: both must be positive")
    model = _get(msg, "distortion_model", str)
    d = _numbers(msg, "D", None)
    if model not in ("plumb_bob", "") or (model == "" and any(d)):
        raise MessageFieldError("distortion_model", f"is '{model}': the OPENCV model needs 'plumb_bob' (k1, k2, p1, p2, k3 = 0)")
    if len(d) not in (0, 4, 5):
        raise MessageFieldError("D", f"has {len(d)} coefficients: plumb_bob takes 5 (k1, k2, p1, p2, k3)")
    if len(d) == 5 and d[4] != 0.0:
        raise MessageFieldError("D", f"has k3 = {d[4]!r}: the OPENCV model has no k3; recalibrate with k3 fixed to 0")
    dist = tuple(d[:4]) if d else (0.0, 0.0, 0.0, 0.0)
    k = _numbers(msg, "K", 9)
    if k[1] != 0.0 or k[3] != 0.0 or k[6:] != [0.0, 0.0, 1.0]:
        raise MessageFieldError("K", f"is {k}: expected [fx, 0, cx, 0, fy, cy, 0, 0, 1] (no skew)")
    if k[0] <= 0 or k[4] <= 0:
        raise MessageFieldError("K", f"has fx = {k[0]!r}, fy = {k[4]!r}: focal lengths must be positive")
    cam = Camera(width, height, k[0], k[4], k[2] + PIXEL_CENTRE_OFFSET, k[5] + PIXEL_CENTRE_OFFSET, dist)
    return t_ns, frame_id, cam


def parse_frame_transform(msg: dict) -> tuple[int, str, str, np.ndarray]:
    """-> (time ns, parent, child, T_parent_child (4, 4))."""
    t_ns = parse_time_ns(msg)
    parent, child = _get(msg, "parent_frame_id", str), _get(msg, "child_frame_id", str)
    T = _pose_matrix(_get(msg, "translation", dict), _get(msg, "rotation", dict), "translation", "rotation")
    return t_ns, parent, child, T


def parse_pose_in_frame(msg: dict) -> tuple[int, str, np.ndarray]:
    """-> (time ns, frame_id, T_frame_body (4, 4))."""
    t_ns = parse_time_ns(msg)
    frame_id = _get(msg, "frame_id", str)
    pose = _get(msg, "pose", dict)
    T = _pose_matrix(_get(pose, "position", dict, "pose"), _get(pose, "orientation", dict, "pose"),
                     "pose.position", "pose.orientation")
    return t_ns, frame_id, T


def parse_expert_step(msg: dict) -> dict[str, Any]:
    """-> {"t_ns", "o_bar" (8,), "u" (3,), "u_bar" (3,), "x_bar" (8,), "x_des" (N+1, 8), "x_hat" (8,),
    "x_true" (8,) or None, "solve_ms" (float, or None where absent or null)}."""
    out: dict[str, Any] = {"t_ns": parse_time_ns(msg)}
    for name, n in (("o_bar", NX), ("u", NU), ("u_bar", NU), ("x_bar", NX), ("x_hat", NX)):
        out[name] = np.array(_numbers(msg, name, n))
    rows = _get(msg, "x_des", list)
    if not rows:
        raise MessageFieldError("x_des", "is empty: it needs the N+1 reference rows")
    out["x_des"] = np.array([_numbers({"row": r}, "row", NX, f"x_des[{i}]") for i, r in enumerate(rows)])
    out["x_true"] = None if msg.get("x_true") is None else np.array(_numbers(msg, "x_true", NX))
    out["solve_ms"] = None if msg.get("solve_ms") is None else _number(msg["solve_ms"], "solve_ms")
    return out


def _pose_matrix(p: dict, q: dict, p_name: str, q_name: str) -> np.ndarray:
    xyz = [_number(p.get(a), f"{p_name}.{a}") for a in "xyz"]
    try:
        return pose_matrix(xyz, [_number(q.get(a), f"{q_name}.{a}") for a in "xyzw"])
    except ValueError as e:
        raise MessageFieldError(q_name, str(e)) from None


def _get(d: dict, key: str, kind: type, parent: str = "") -> Any:
    name = f"{parent}.{key}" if parent else key
    if not isinstance(d, dict) or key not in d:
        raise MessageFieldError(name, "is missing")
    v = d[key]
    if kind is int and (isinstance(v, bool) or not isinstance(v, int)):
        raise MessageFieldError(name, f"is {v!r}, expected an integer")
    if kind is not int and not isinstance(v, kind):
        raise MessageFieldError(name, f"is a {type(v).__name__}, expected a {kind.__name__}")
    return v


def _number(v: Any, name: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise MessageFieldError(name, "is missing" if v is None else f"is {v!r}, expected a number")
    if not math.isfinite(v):
        raise MessageFieldError(name, f"is {v!r}, expected a finite number")
    return float(v)


def _numbers(msg: dict, key: str, n: int | None, name: str | None = None) -> list[float]:
    name = name or key
    if key not in msg:
        raise MessageFieldError(name, "is missing")
    v = msg[key]
    if not isinstance(v, list):
        raise MessageFieldError(name, f"is a {type(v).__name__}, expected a list of numbers")
    if n is not None and len(v) != n:
        raise MessageFieldError(name, f"has {len(v)} values, expected {n}")
    return [_number(x, f"{name}[{i}]") for i, x in enumerate(v)]
