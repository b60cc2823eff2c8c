"""ROS 2 messages as the contract's values, one message at a time (``read_ros2`` reads the bag):
images as JPEG, ``CameraInfo`` as the OPENCV :class:`Camera`, a TF tree's chain, poses as 4x4
matrices, and the estimator in the state layout. Each raises ValueError saying what is wrong.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tubenerf_flow.camera import Camera
from tubenerf_flow.frames import rpy_from_rot
from tubenerf_flow.logs.contract import PIXEL_CENTRE_OFFSET
from tubenerf_flow.logs.demo_log import JPEG_SOI, encode_jpeg
from tubenerf_flow.logs.foxglove import pose_matrix

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
REENCODE_JPEG_QUALITY = 95
"""JPEG quality of images that arrive raw or as png (jpeg images are kept as they are)."""
RAW_ENCODINGS = {"rgb8": 3, "bgr8": 3, "mono8": 1}
ZERO_HIGH_ORDER = {"plumb_bob": 5, "rational_polynomial": 8}
"""Accepted distortion models -> their number of coefficients; k3 (and k4..k6) must be 0."""


def stamp_ns(msg: Any) -> int:
    """A message's ``header.stamp`` in integer nanoseconds (ValueError where it is negative)."""
    s = msg.header.stamp
    if s.sec < 0:
        raise ValueError(f"header.stamp.sec is {s.sec}")
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def type_name(name: str) -> str:
    """``sensor_msgs/CompressedImage`` -> ``sensor_msgs/msg/CompressedImage`` (rosbag2 writes the long form)."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


# --- images --------------------------------------------------------------------------------------
def compressed_jpeg(msg: Any) -> tuple[bytes, tuple[int, int] | None]:
    """(JPEG bytes, size if known without decoding); png is decoded and re-encoded."""
    data = bytes(msg.data)
    if data.startswith(JPEG_SOI):
        return data, None
    if data.startswith(PNG_MAGIC):
        import cv2

        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError("its png data does not decode")
        return encode_jpeg(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), REENCODE_JPEG_QUALITY), (img.shape[1], img.shape[0])
    raise ValueError(f"format '{msg.format}' with data that is neither jpeg nor png")


def raw_jpeg(msg: Any) -> tuple[bytes, tuple[int, int]]:
    enc = msg.encoding
    if enc not in RAW_ENCODINGS:
        raise ValueError(f"encoding '{enc}' is not supported (accepted: {', '.join(RAW_ENCODINGS)})")
    ch, w, h, step = RAW_ENCODINGS[enc], int(msg.width), int(msg.height), int(msg.step)
    data = bytes(msg.data)
    if w <= 0 or h <= 0 or step < w * ch or len(data) < step * h:
        raise ValueError(f"{w}x{h} {enc} with step {step} needs {step * h} bytes, the message has {len(data)}")
    img = np.frombuffer(data, np.uint8, count=step * h).reshape(h, step)[:, : w * ch].reshape(h, w, ch)
    rgb = np.repeat(img, 3, axis=2) if ch == 1 else (img[:, :, ::-1] if enc == "bgr8" else img)
    return encode_jpeg(np.ascontiguousarray(rgb), REENCODE_JPEG_QUALITY), (w, h)


# --- calibration ---------------------------------------------------------------------------------
class CameraInfoError(ValueError):
    """A CameraInfo this project cannot use: ``problem`` and ``fix``."""

    def __init__(self, problem: str, fix: str = "publish the calibration of the images as logged"):
        self.problem, self.fix = problem, fix
        super().__init__(f"{problem}: {fix}")

_ACCEPTED_MODELS = "plumb_bob (k1, k2, p1, p2, k3 = 0) and rational_polynomial (k1, k2, p1, p2, k3..k6 = 0)"


def camera_from_info(msg: Any) -> Camera:
    """A ``sensor_msgs/msg/CameraInfo`` as the OPENCV :class:`Camera` (pixel centres at +0.5).

    Raises CameraInfoError naming the field, and for a distortion model that is not OPENCV: other
    models, or k3..k6 ≠ 0, would need a camera model the COLMAP and NeRF stages do not use.
    """
    model, d = msg.distortion_model, [float(v) for v in msg.d]
    recalibrate = f"recalibrate with the OPENCV model: {_ACCEPTED_MODELS}"
    if model == "" and not any(d):
        d = [0.0] * 5
    elif model not in ZERO_HIGH_ORDER:
        raise CameraInfoError(f"distortion_model '{model}' is not supported (accepted: {_ACCEPTED_MODELS})", recalibrate)
    elif len(d) != ZERO_HIGH_ORDER[model] and not (model == "plumb_bob" and len(d) == 4):
        raise CameraInfoError(f"{model} has {len(d)} coefficients in d, expected {ZERO_HIGH_ORDER[model]}")
    if any(d[4:]):
        raise CameraInfoError(f"{model} has k3..k6 = {d[4:]}: the OPENCV model has none", recalibrate + ", those fixed to 0")
    w, h = int(msg.width), int(msg.height)
    if w <= 0 or h <= 0:
        raise CameraInfoError(f"width and height are {w}x{h}: both must be positive")
    if max(int(msg.binning_x), 1) != 1 or max(int(msg.binning_y), 1) != 1:
        raise CameraInfoError(f"binning is {msg.binning_x}x{msg.binning_y}", "publish the calibration of the binned images instead")
    k = [float(v) for v in msg.k]
    if k[1] != 0.0 or k[3] != 0.0 or k[6:] != [0.0, 0.0, 1.0]:
        raise CameraInfoError(f"k is {k}: expected [fx, 0, cx, 0, fy, cy, 0, 0, 1] (no skew)")
    if k[0] <= 0 or k[4] <= 0:
        raise CameraInfoError(f"k has fx = {k[0]!r}, fy = {k[4]!r}: focal lengths must be positive")
    return Camera(w, h, k[0], k[4], k[2] + PIXEL_CENTRE_OFFSET, k[5] + PIXEL_CENTRE_OFFSET, tuple(d[:4]))

# --- TF and poses --------------------------------------------------------------------------------
def transform(t: Any, q: Any) -> np.ndarray:
    """A ROS translation and quaternion as a (4, 4) pose (ValueError unless the quaternion is a unit one)."""
    try:
        return pose_matrix([t.x, t.y, t.z], [q.x, q.y, q.z, q.w])
    except ValueError as e:
        raise ValueError(f"quaternion {e}") from None


def tf_parents(edges: dict[str, list[tuple[str, np.ndarray]]]) -> dict[str, str] | str:
    """child -> parent, or what breaks the tree."""
    parents: dict[str, str] = {}
    for child, seen in edges.items():
        names = {p for p, _ in seen}
        if len(names) > 1:
            return f"frame '{child}' has {len(names)} parents ({', '.join(sorted(names))}): TF needs a tree"
        parents[child] = names.pop()
    return parents


def tf_chain(parents: dict[str, str], body: str, cam: str) -> list[str] | str:
    """Frames from ``body`` to ``cam`` through their lowest common ancestor, or why there is no chain."""

    def up(frame: str) -> list[str]:
        path = [frame]
        while path[-1] in parents and parents[path[-1]] not in path:
            path.append(parents[path[-1]])
        return path

    up_cam, up_body = up(cam), up(body)
    common = next((f for f in up_body if f in up_cam), None)
    if common is None:
        return (f"no TF chain from '{body}' to the camera frame '{cam}': the camera's chain "
                f"{' <- '.join(up_cam)} ends without reaching '{body}' (whose chain is {' <- '.join(up_body)})")
    return up_body[: up_body.index(common) + 1] + up_cam[: up_cam.index(common)][::-1]


def estimator_states(T_IB: np.ndarray, v_body: np.ndarray | None = None, t_s: np.ndarray | None = None) -> np.ndarray:
    """Estimator poses (K, 4, 4) -> states (K, 8) [p, v, roll, pitch] in the contract's layout.

    p: the pose's translation. v in the world frame: from a body-frame velocity ``v_body`` (K, 3)
    (nav_msgs/Odometry's twist is in child_frame_id) as v = R_IB v_body, or, without it, by
    central differences of p over ``t_s`` (K,) (one-sided at the ends). roll and pitch: of
    R_IB = Rz(yaw) Ry(pitch) Rx(roll); the yaw is dropped (the contract holds it at 0).
    """
    p = T_IB[:, :3, 3]
    v = np.einsum("kij,kj->ki", T_IB[:, :3, :3], v_body) if v_body is not None else np.gradient(p, t_s, axis=0)
    rp = np.array([rpy_from_rot(T[:3, :3])[:2] for T in T_IB])
    return np.concatenate([p, v, rp], axis=1)


def estimator_yaw_rad(T_IB: np.ndarray) -> np.ndarray:
    """(K,) yaw of each estimator pose, rad (the contract expects about 0)."""
    return np.array([rpy_from_rot(T[:3, :3])[2] for T in T_IB])
