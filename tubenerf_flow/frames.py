"""Frames, state layout and poses shared by every domain package.

World frame I: z up (gravity along -z), x forward, y left. Yaw is held at 0, as in the
hover-linearized model of Kamel et al. (the paper's robot model), so the yaw-fixed frame
Ī equals I.

Body frame B: FLU (x forward, y left, z up). Camera frame C: OpenCV (x right, y down,
z along the optical axis). All poses are 4x4 homogeneous matrices ``T_AB`` mapping points
in frame B to frame A (so ``T_IC = T_IB @ T_BC`` is camera-to-world).

State x (n_x = 8): [px, py, pz, vx, vy, vz, roll, pitch] in m, m/s, rad.
Input u (n_u = 3): [roll_cmd_rad, pitch_cmd_rad, thrust_ms2], with thrust the
mass-normalized collective thrust *minus g* (0 at hover).
Linearized: ax = g*pitch, ay = -g*roll, az = thrust (rotation R = Rz(yaw) Ry(pitch) Rx(roll)).
"""

from __future__ import annotations

import numpy as np

GRAVITY_MS2 = 9.81
NX, NU = 8, 3
POS, VEL, TILT = slice(0, 3), slice(3, 6), slice(6, 8)
STATE_NAMES = ("px", "py", "pz", "vx", "vy", "vz", "roll", "pitch")
INPUT_NAMES = ("roll_cmd", "pitch_cmd", "thrust")
# o_other = S C x: [p_z, v, roll, pitch] (the paper's student input besides the image)
O_OTHER_IDX = (2, 3, 4, 5, 6, 7)


def rot_rpy(roll: float, pitch: float, yaw: float = 0.0) -> np.ndarray:
    """R_IB = Rz(yaw) Ry(pitch) Rx(roll), shape (3, 3)."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def rpy_from_rot(r: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rot_rpy`: (roll, pitch, yaw) of a rotation matrix."""
    pitch = float(np.arcsin(np.clip(-r[2, 0], -1.0, 1.0)))
    roll = float(np.arctan2(r[2, 1], r[2, 2]))
    yaw = float(np.arctan2(r[1, 0], r[0, 0]))
    return roll, pitch, yaw


def T_IB(x: np.ndarray) -> np.ndarray:
    """Body-to-world pose (4, 4) of a state x (8,) (yaw 0)."""
    t = np.eye(4)
    t[:3, :3] = rot_rpy(x[6], x[7])
    t[:3, 3] = x[:3]
    return t


def T_IB_batch(xs: np.ndarray) -> np.ndarray:
    """Body-to-world poses (B, 4, 4) of states xs (B, 8)."""
    return np.stack([T_IB(x) for x in np.asarray(xs, dtype=float)])


def camera_extrinsic(tilt_down_deg: float = 45.0, offset_m=(0.08, 0.0, 0.0)) -> np.ndarray:
    """Nominal T_BC (4, 4): an OpenCV camera looking along body +x, tilted down.

    With zero tilt the optical axis (C z) is body +x, C x is body -y (right) and C y is
    body -z (down). The tilt rotates the camera about its own x axis so the optical
    axis points ``tilt_down_deg`` below the horizon.
    """
    base = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    a = np.deg2rad(tilt_down_deg)
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), np.sin(a)], [0.0, -np.sin(a), np.cos(a)]])
    t = np.eye(4)
    t[:3, :3] = base @ tilt
    t[:3, 3] = offset_m
    return t


def perturb_pose(t: np.ndarray, rot_rad: np.ndarray, trans_m: np.ndarray) -> np.ndarray:
    """T @ exp(rot) with a translation offset: a small perturbation of an extrinsic."""
    th = float(np.linalg.norm(rot_rad))
    k = np.zeros((3, 3))
    if th > 1e-12:
        ax = np.asarray(rot_rad) / th
        kx = np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]])
        k = np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx
    else:
        k = np.eye(3)
    d = np.eye(4)
    d[:3, :3] = k
    d[:3, 3] = trans_m
    return t @ d


def random_directions(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) unit vectors uniform on the sphere (normalized Gaussian draws): the direction of every
    wind sampler (W_T in the world, the tube's Monte Carlo, the model-level rollouts)."""
    d = rng.standard_normal((n, 3))
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
