"""Hover-linearized multirotor model (the paper's eq. linearized_dynamics).

The model is the one of Kamel et al. 2017, "Linear vs nonlinear MPC for trajectory tracking
applied to rotary wing MAVs", with yaw held at 0 (see :mod:`tubenerf_flow.frames`):

    p_dot     = v
    v_dot     = [g * pitch, -g * roll, thrust] - diag(drag) v
    roll_dot  = (k_roll  * roll_cmd  - roll)  / tau_roll
    pitch_dot = (k_pitch * pitch_cmd - pitch) / tau_pitch

with x = [px, py, pz, vx, vy, vz, roll, pitch] (n_x = 8) and
u = [roll_cmd, pitch_cmd, thrust] (n_u = 3), thrust being the mass-normalized collective
thrust minus g (m/s², 0 at hover). The attitude loop is a first-order response; the world
simulator tunes its attitude controller to the same time constants.

Defaults follow the authors' simulator (andretag/mav_sim, hexacopter ``HX14``: mass 1.3 kg,
linear drag 0.1 N/(m/s), i.e. 0.077 1/s once mass-normalized) and a 0.2 s attitude time
constant with unit gain, in the range identified by Kamel et al. for a hexacopter.

    x_{t+1} = A x_t + B u_t                      (zero-order hold at Ts = 0.1 s)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from tubenerf_flow.frames import GRAVITY_MS2, NU, NX
from tubenerf_flow.timing import TS_S


@dataclass(frozen=True)
class MultirotorModel:
    """Parameters of the hover-linearized multirotor (Kamel et al. 2017)."""

    mass_kg: float = 1.3
    """Vehicle mass (kg); used to express forces (wind, W̄) as accelerations."""
    tau_roll_s: float = 0.2
    """Time constant of the first-order roll response to roll_cmd (s)."""
    tau_pitch_s: float = 0.2
    """Time constant of the first-order pitch response to pitch_cmd (s)."""
    k_roll: float = 1.0
    """Steady-state gain roll / roll_cmd (-)."""
    k_pitch: float = 1.0
    """Steady-state gain pitch / pitch_cmd (-)."""
    drag_xyz_per_s: tuple[float, float, float] = (0.077, 0.077, 0.0)
    """Mass-normalized linear drag per world axis (1/s): a_drag = -drag * v."""
    gravity_ms2: float = GRAVITY_MS2
    """Gravity (m/s²)."""
    ts_s: float = TS_S
    """Sampling time of the MPC and estimator (s), the paper's 10 Hz."""

    def __post_init__(self) -> None:
        for name in ("mass_kg", "tau_roll_s", "tau_pitch_s", "k_roll", "k_pitch", "gravity_ms2", "ts_s"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0.0:
                raise ValueError(f"MultirotorModel.{name} must be a positive finite number, got {value!r}")
        if len(self.drag_xyz_per_s) != 3 or any(d < 0.0 or not np.isfinite(d) for d in self.drag_xyz_per_s):
            raise ValueError(
                f"MultirotorModel.drag_xyz_per_s must be three non-negative numbers, got {self.drag_xyz_per_s!r}"
            )

    @property
    def weight_n(self) -> float:
        """Weight m g (N)."""
        return self.mass_kg * self.gravity_ms2

    def continuous(self) -> tuple[np.ndarray, np.ndarray]:
        """Continuous-time (A_c (8, 8), B_c (8, 3)) of x_dot = A_c x + B_c u."""
        a = np.zeros((NX, NX))
        b = np.zeros((NX, NU))
        a[0:3, 3:6] = np.eye(3)
        a[3:6, 3:6] = -np.diag(self.drag_xyz_per_s)
        a[3, 7] = self.gravity_ms2  # ax = g * pitch
        a[4, 6] = -self.gravity_ms2  # ay = -g * roll
        b[5, 2] = 1.0  # az = thrust
        a[6, 6] = -1.0 / self.tau_roll_s
        a[7, 7] = -1.0 / self.tau_pitch_s
        b[6, 0] = self.k_roll / self.tau_roll_s
        b[7, 1] = self.k_pitch / self.tau_pitch_s
        return a, b

    def discrete(self) -> tuple[np.ndarray, np.ndarray]:
        """Zero-order-hold (A (8, 8), B (8, 3)) at ``ts_s``: expm([[A_c, B_c], [0, 0]] Ts)."""
        a_c, b_c = self.continuous()
        m = np.zeros((NX + NU, NX + NU))
        m[:NX, :NX] = a_c
        m[:NX, NX:] = b_c
        e = scipy.linalg.expm(m * self.ts_s)
        return e[:NX, :NX].copy(), e[:NX, NX:].copy()

    def disturbance_matrix(self) -> np.ndarray:
        """G (8, 3): zero-order-hold map of a constant disturbance acceleration a_w (m/s², world
        frame, on v) over one step, so that x_{t+1} = A x_t + B u_t + G a_w (w_t = G a_w in
        eq. linearized_dynamics). An external force f_n gives a_w = f_n / mass_kg."""
        a_c, _ = self.continuous()
        e_v = np.zeros((NX, 3))
        e_v[3:6, :] = np.eye(3)
        m = np.zeros((NX + 3, NX + 3))
        m[:NX, :NX] = a_c
        m[:NX, NX:] = e_v
        return scipy.linalg.expm(m * self.ts_s)[:NX, NX:].copy()

    def to_json(self) -> dict:
        """Plain-JSON fields."""
        return {f: (list(v) if isinstance(v, tuple) else v) for f, v in self.__dict__.items()}

    @classmethod
    def from_json(cls, d: dict) -> "MultirotorModel":
        d = dict(d)
        d["drag_xyz_per_s"] = tuple(d["drag_xyz_per_s"])
        return cls(**d)
