"""Foxglove JSON schemas and the JSON messages of the demonstration contract.

The four ``foxglove.*`` schemas below are the public JSON Schema definitions of the Foxglove
message schemas (github.com/foxglove/schemas, ``schemas/jsonschema``), written out here so that
every channel embeds its schema and the file opens in Foxglove without a schema registry.
``tubenerf.ExpertStep`` is this project's own schema for the expert's 10 Hz record.

Encoding rules (Foxglove JSON): times are ``{"sec", "nsec"}`` objects, bytes are base64 strings,
quaternions are ``{x, y, z, w}``. A ``FrameTransform`` from parent P to child C carries the pose of
C in P, i.e. ``T_PC``. Camera intrinsics in ``CameraCalibration.K`` follow ROS/OpenCV, where the
centre of the top-left pixel is (0, 0); :class:`tubenerf_flow.camera.Camera` puts it at
(0.5, 0.5) (COLMAP), so ``K.cx = camera.cx − 0.5`` and ``K.cy = camera.cy − 0.5``.

The quaternions are converted here, not by ``scipy.spatial.transform.Rotation``: scipy's
``as_quat`` and ``as_matrix`` agree with these to 3e-16, but bit for bit on only about a third and a
tenth of random rotations, and every ``demo.mcap`` written before must read to the same arrays (and
the same flight write the same bytes). The JSON reader (``read_json``) parses these messages back.
"""

from __future__ import annotations

import base64
import json

import numpy as np

from tubenerf_flow.camera import Camera
from tubenerf_flow.frames import INPUT_NAMES, NU, NX, STATE_NAMES
from tubenerf_flow.logs.contract import PIXEL_CENTRE_OFFSET, QUATERNION_NORM_TOL

NS_PER_S = 1_000_000_000


# --- schemas -------------------------------------------------------------------------------
def _time_schema(description: str) -> dict:
    return {
        "type": "object",
        "title": "time",
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
        },
        "description": description,
    }


def _vector3_schema(description: str) -> dict:
    return {
        "title": "foxglove.Vector3",
        "description": description,
        "type": "object",
        "properties": {axis: {"type": "number", "description": f"{axis} coordinate length"} for axis in "xyz"},
    }


def _quaternion_schema(description: str) -> dict:
    return {
        "title": "foxglove.Quaternion",
        "description": description,
        "type": "object",
        "properties": {axis: {"type": "number", "description": f"{axis} value"} for axis in "xyzw"},
    }


def _numbers_schema(n: int, description: str) -> dict:
    return {"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n, "description": description}


COMPRESSED_IMAGE_SCHEMA: dict = {
    "title": "foxglove.CompressedImage",
    "description": "A compressed image",
    "type": "object",
    "properties": {
        "timestamp": _time_schema("Timestamp of image"),
        "frame_id": {
            "type": "string",
            "description": "Frame of reference for the image. The origin of the frame is the optical center of the camera. "
            "+x points to the right in the image, +y points down, and +z points into the plane of the image.",
        },
        "data": {"type": "string", "contentEncoding": "base64", "description": "Compressed image data"},
        "format": {"type": "string", "description": "Image format\n\nSupported values: `webp`, `jpeg`, `png`"},
    },
}

CAMERA_CALIBRATION_SCHEMA: dict = {
    "title": "foxglove.CameraCalibration",
    "description": "Camera calibration parameters",
    "type": "object",
    "properties": {
        "timestamp": _time_schema("Timestamp of calibration data"),
        "frame_id": {
            "type": "string",
            "description": "Frame of reference for the camera. The origin of the frame is the optical center of the camera. "
            "+x points to the right in the image, +y points down, and +z points into the plane of the image.",
        },
        "width": {"type": "integer", "minimum": 0, "description": "Image width"},
        "height": {"type": "integer", "minimum": 0, "description": "Image height"},
        "distortion_model": {
            "type": "string",
            "description": "Name of distortion model\n\nSupported parameters: `plumb_bob` (k1, k2, p1, p2, k3) and "
            "`rational_polynomial` (k1, k2, p1, p2, k3, k4, k5, k6), as in OpenCV's pinhole camera model.",
        },
        "D": {"type": "array", "items": {"type": "number"}, "description": "Distortion parameters"},
        "K": _numbers_schema(9, "Intrinsic camera matrix (3x3 row-major matrix) for the raw (distorted) image: "
                            "[fx 0 cx; 0 fy cy; 0 0 1]"),
        "R": _numbers_schema(9, "Rectification matrix (stereo cameras only, 3x3 row-major matrix)"),
        "P": _numbers_schema(12, "Projection/camera matrix (3x4 row-major matrix) of the rectified image: "
                             "[fx' 0 cx' Tx; 0 fy' cy' Ty; 0 0 1 0]"),
    },
}

FRAME_TRANSFORM_SCHEMA: dict = {
    "title": "foxglove.FrameTransform",
    "description": "A transform between two reference frames in 3D space",
    "type": "object",
    "properties": {
        "timestamp": _time_schema("Timestamp of transform"),
        "parent_frame_id": {"type": "string", "description": "Name of the parent frame"},
        "child_frame_id": {"type": "string", "description": "Name of the child frame"},
        "translation": _vector3_schema("Translation component of the transform"),
        "rotation": _quaternion_schema("Rotation component of the transform"),
    },
}

POSE_IN_FRAME_SCHEMA: dict = {
    "title": "foxglove.PoseInFrame",
    "description": "A timestamped pose for an object or reference frame in 3D space",
    "type": "object",
    "properties": {
        "timestamp": _time_schema("Timestamp of pose"),
        "frame_id": {"type": "string", "description": "Frame of reference for pose position and orientation"},
        "pose": {
            "title": "foxglove.Pose",
            "description": "Pose in 3D space",
            "type": "object",
            "properties": {
                "position": _vector3_schema("Point denoting position in 3D space"),
                "orientation": _quaternion_schema("Quaternion denoting orientation in 3D space"),
            },
        },
    },
}

_STATE_DOC = (f"state layout [{', '.join(STATE_NAMES)}]: position m and velocity m/s in the world frame "
              "(z up), roll and pitch rad (R = Rz(0) Ry(pitch) Rx(roll), body FLU)")
_INPUT_DOC = (f"input layout [{', '.join(INPUT_NAMES)}]: roll and pitch commands rad, thrust m/s^2 "
              "(mass-normalized collective thrust minus g, 0 at hover)")


EXPERT_STEP_SCHEMA: dict = {
    "title": "tubenerf.ExpertStep",
    "description": "One step t of the output-feedback RTMPC expert (Tube-NeRF demonstration), at the MPC rate (10 Hz).",
    "type": "object",
    "properties": {
        "timestamp": _time_schema("Time of the step (the measurement o_bar was taken)"),
        "step": {"type": "integer", "minimum": 0, "description": "Index t of the step in the demonstration"},
        "o_bar": _numbers_schema(NX, "Expert measurement o_bar_t = C x_t + v_t (C = I): " + _STATE_DOC),
        "u": _numbers_schema(NU, "Applied input u_t = u_bar*_t + K (x_hat_t - x_bar*_t) (ancillary controller): " + _INPUT_DOC),
        "u_bar": _numbers_schema(NU, "Safe nominal input u_bar*_t = u_bar*_{0|t} of the RTMPC: " + _INPUT_DOC),
        "x_bar": _numbers_schema(NX, "Safe nominal state x_bar*_t = x_bar*_{0|t} of the RTMPC: " + _STATE_DOC),
        "x_des": {
            "type": "array",
            "items": _numbers_schema(NX, _STATE_DOC),
            "minItems": 1,
            "description": "Reference X^des_t = {x^des_{0|t}, ..., x^des_{N|t}}: N+1 rows, " + _STATE_DOC,
        },
        "x_hat": _numbers_schema(NX, "Estimated state x_hat_t of the observer: " + _STATE_DOC),
        "x_true": {
            "type": ["array", "null"],
            "items": {"type": "number"},
            "minItems": NX,
            "maxItems": NX,
            "description": "True state x_t (simulation only; absent or null on a real robot): " + _STATE_DOC,
        },
        "solve_ms": {"type": ["number", "null"], "minimum": 0,
                     "description": "Wall-clock time of the RTMPC solve, ms (optional: absent or null where not logged)"},
    },
    "required": ["timestamp", "o_bar", "u", "u_bar", "x_bar", "x_des", "x_hat"],
}

SCHEMAS: dict[str, dict] = {
    s["title"]: s
    for s in (COMPRESSED_IMAGE_SCHEMA, CAMERA_CALIBRATION_SCHEMA, FRAME_TRANSFORM_SCHEMA, POSE_IN_FRAME_SCHEMA, EXPERT_STEP_SCHEMA)
}
"""Schema name -> JSON Schema, for the five schemas of the contract."""


def schema_bytes(name: str) -> bytes:
    """The JSON Schema of ``name`` as the bytes embedded in an MCAP Schema record."""
    return json.dumps(SCHEMAS[name], indent=1).encode()


def encode_message(msg: dict) -> bytes:
    """A JSON message as MCAP message data (compact; NaN and inf refused, as JSON has none)."""
    return json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()


# --- rotations -----------------------------------------------------------------------------
def quat_xyzw_from_rot(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) in Foxglove's (x, y, z, w) order, w ≥ 0.

    Shepperd's method: of the four algebraically equal formulas, use the one whose divisor
    (2·|w|, 2·|x|, 2·|y| or 2·|z|) is largest, so the result stays accurate near 180°.
    """
    R = np.asarray(R, dtype=float)
    r = {(i, j): R[..., i, j] for i in range(3) for j in range(3)}
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    # 4w² = 1 + tr, 4x² = 1 + 2 r00 − tr, 4y² = 1 + 2 r11 − tr, 4z² = 1 + 2 r22 − tr
    pivots = np.stack([tr, 2 * r[0, 0] - tr, 2 * r[1, 1] - tr, 2 * r[2, 2] - tr], axis=-1)
    case = np.argmax(pivots, axis=-1)
    s = 2.0 * np.sqrt(1.0 + np.take_along_axis(pivots, case[..., None], -1)[..., 0])  # 4·|pivot component| ≥ 1
    cands = np.stack([
        np.stack([s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s], -1),
        np.stack([(r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s], -1),
        np.stack([(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s], -1),
        np.stack([(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4], -1),
    ], axis=-2)
    wxyz = np.take_along_axis(cands, case[..., None, None], axis=-2)[..., 0, :]
    wxyz = wxyz * np.where(wxyz[..., :1] < 0, -1.0, 1.0)
    wxyz = wxyz / np.linalg.norm(wxyz, axis=-1, keepdims=True)
    return np.concatenate([wxyz[..., 1:], wxyz[..., :1]], axis=-1)


def rot_from_quat_xyzw(q: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) in (x, y, z, w) order -> rotation matrices (..., 3, 3); normalizes first."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], axis=-2)


def pose_matrix(xyz: list[float], q_xyzw: list[float]) -> np.ndarray:
    """(4, 4) pose from a translation and an (x, y, z, w) quaternion; ValueError (its norm) unless
    the quaternion is a unit one within :data:`QUATERNION_NORM_TOL`."""
    quat = np.asarray(q_xyzw, dtype=float)
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
        raise ValueError(f"has norm {norm:.6g}: a rotation needs a unit quaternion (x, y, z, w)")
    T = np.eye(4)
    T[:3, :3] = rot_from_quat_xyzw(quat)
    T[:3, 3] = xyz
    return T


# --- message builders ----------------------------------------------------------------------
def time_json(t_ns: int) -> dict:
    """Integer nanoseconds -> Foxglove time ``{"sec", "nsec"}``."""
    sec, nsec = divmod(int(t_ns), NS_PER_S)
    return {"sec": sec, "nsec": nsec}


def compressed_image_msg(t_ns: int, jpeg: bytes, frame_id: str) -> dict:
    return {"timestamp": time_json(t_ns), "frame_id": frame_id, "data": base64.b64encode(jpeg).decode("ascii"), "format": "jpeg"}


def camera_calibration_msg(t_ns: int, camera: Camera, frame_id: str) -> dict:
    """OPENCV (k1, k2, p1, p2) is ``plumb_bob`` with k3 = 0; K and P in the ROS pixel convention."""
    cx, cy = camera.cx - PIXEL_CENTRE_OFFSET, camera.cy - PIXEL_CENTRE_OFFSET
    k = [camera.fx, 0.0, cx, 0.0, camera.fy, cy, 0.0, 0.0, 1.0]
    return {
        "timestamp": time_json(t_ns),
        "frame_id": frame_id,
        "width": int(camera.width),
        "height": int(camera.height),
        "distortion_model": "plumb_bob",
        "D": [float(d) for d in camera.dist] + [0.0],
        "K": [float(v) for v in k],
        "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "P": [camera.fx, 0.0, cx, 0.0, 0.0, camera.fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    }


def frame_transform_msg(t_ns: int, parent: str, child: str, T_parent_child: np.ndarray) -> dict:
    """The pose of ``child`` in ``parent`` (4, 4) as a FrameTransform."""
    return {
        "timestamp": time_json(t_ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": _vector3_json(T_parent_child[:3, 3]),
        "rotation": _quaternion_json(T_parent_child[:3, :3]),
    }


def pose_in_frame_msg(t_ns: int, frame_id: str, T_frame_body: np.ndarray) -> dict:
    """The pose of the body in ``frame_id`` (4, 4) as a PoseInFrame."""
    return {
        "timestamp": time_json(t_ns),
        "frame_id": frame_id,
        "pose": {"position": _vector3_json(T_frame_body[:3, 3]), "orientation": _quaternion_json(T_frame_body[:3, :3])},
    }


def expert_step_msg(t_ns: int, step: int, o_bar: np.ndarray, u: np.ndarray, u_bar: np.ndarray, x_bar: np.ndarray,
                    x_des: np.ndarray, x_hat: np.ndarray, x_true: np.ndarray | None, solve_ms: float | None) -> dict:
    """One ``tubenerf.ExpertStep``: rows (8,) or (3,), x_des (N+1, 8); x_true None off simulation;
    solve_ms None leaves the field out."""
    msg = {
        "timestamp": time_json(t_ns),
        "step": int(step),
        "o_bar": np.asarray(o_bar, dtype=float).tolist(),
        "u": np.asarray(u, dtype=float).tolist(),
        "u_bar": np.asarray(u_bar, dtype=float).tolist(),
        "x_bar": np.asarray(x_bar, dtype=float).tolist(),
        "x_des": np.asarray(x_des, dtype=float).tolist(),
        "x_hat": np.asarray(x_hat, dtype=float).tolist(),
        "x_true": None if x_true is None else np.asarray(x_true, dtype=float).tolist(),
    }
    if solve_ms is not None:
        msg["solve_ms"] = float(solve_ms)
    return msg


def _vector3_json(p: np.ndarray) -> dict:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def _quaternion_json(R: np.ndarray) -> dict:
    q = quat_xyzw_from_rot(R)
    return {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}
