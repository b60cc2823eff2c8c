"""Configuration of the simulated world: the multirotor's physics and its low-level loops.

Physical values follow the authors' public simulator (andretag/mav_sim, ``params/HX14.yaml``,
a 1.3 kg hexacopter): mass, inertia, linear and quadratic drag, the angular-rate drag and the
1.5 thrust-to-weight limit. Loop rates follow the same simulator (attitude loop ~100 Hz, MPC at
10 Hz), with physics at 240 Hz rather than 200 Hz so that one 0.1 s control step splits into
three equal 1/30 s slices (the 30 Hz mapping camera, see :mod:`tubenerf_flow.world.rollout`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from tubenerf_flow.frames import GRAVITY_MS2
from tubenerf_flow.timing import CONTROL_HZ
from tubenerf_flow.world.errors import WorldConfigError


def _positive(owner: str, name: str, value: float) -> None:
    if not np.isfinite(value) or value <= 0.0:
        raise WorldConfigError(f"{owner}.{name} must be a positive finite number, got {value!r}")


@dataclass(frozen=True)
class MultirotorParams:
    """The nonlinear multirotor flown in PyBullet and its cascaded attitude controller."""

    mass_kg: float = 1.3
    """Total mass (kg), mav_sim HX14."""
    inertia_kgm2: tuple[float, float, float] = (0.0082, 0.0082, 0.0126)
    """Diagonal body inertia (kg m²), mav_sim HX14."""
    gravity_ms2: float = GRAVITY_MS2
    """Gravity (m/s²); the same constant as the expert's model so hover is u_thrust = 0."""
    max_thrust_to_weight: float = 1.5
    """Largest collective thrust as a multiple of the weight (mav_sim ``max_thrust_per_g``)."""
    min_thrust_to_weight: float = 0.05
    """Smallest collective thrust as a multiple of the weight (propellers keep spinning)."""
    lin_drag_ns_per_m: float = 0.1
    """Linear drag coefficient c1 (N per m/s): f = -(c1 |v| + c2 |v|²) v/|v|, mav_sim."""
    quad_drag_ns2_per_m2: float = 0.01
    """Quadratic drag coefficient c2 (N per (m/s)²), mav_sim."""
    angular_drag_nms: float = 1e-5
    """Rotational drag (N m per rad/s) opposing the body rate, mav_sim ``angvel_drag``."""
    max_torque_nm: float = 1.5
    """Per-axis body torque limit (N m): 0.165 m arm times ~9 N of differential thrust."""
    physics_hz: int = 240
    """PyBullet step rate (Hz)."""
    attitude_hz: int = 120
    """Rate of the attitude loop (Hz); the torque is held between its ticks."""
    control_hz: int = CONTROL_HZ
    """Rate of the high-level input u (Hz); u is held for 1 / control_hz s (the paper's Ts)."""
    tau_roll_s: float = 0.2
    """Time constant of the first-order roll response that the attitude loop reproduces (s);
    must match ``control.model.MultirotorModel.tau_roll_s``."""
    tau_pitch_s: float = 0.2
    """Time constant of the first-order pitch response (s); matches the model's ``tau_pitch_s``."""
    k_roll: float = 1.0
    """Steady-state roll / roll_cmd gain; matches the model's ``k_roll``."""
    k_pitch: float = 1.0
    """Steady-state pitch / pitch_cmd gain; matches the model's ``k_pitch``."""
    attitude_pole_rad_s: float = 30.0
    """Double pole (rad/s) of the attitude-error dynamics. The loop tracks a first-order
    reference model θ_ref' = (k θ_cmd - θ_ref) / tau (the expert model's attitude dynamics) with
    its rate and acceleration as feedforward, so the error e = θ - θ_ref obeys
    e'' + 2 p e' + p² e = 0 and the roll/pitch step response is the model's, plus a transient
    that decays at p."""
    yaw_pole_rad_s: float = 20.0
    """Both closed-loop poles of the yaw loop (rad/s), holding yaw at 0."""
    max_tilt_cmd_rad: float = 0.75
    """Roll and pitch commands are clipped to ±this (rad) before the attitude loop."""
    tilt_compensation: bool = True
    """Divide the collective thrust by cos(roll) cos(pitch) of the current attitude, as a real
    low-level controller does, so that the vertical acceleration is u_thrust whatever the tilt
    (the hover-linearized model's a_z = thrust). False: thrust along body z is m (g + u_thrust)."""

    def __post_init__(self) -> None:
        owner = "MultirotorParams"
        for name in ("mass_kg", "gravity_ms2", "max_thrust_to_weight", "lin_drag_ns_per_m",
                     "max_torque_nm", "tau_roll_s", "tau_pitch_s", "k_roll", "k_pitch",
                     "attitude_pole_rad_s", "yaw_pole_rad_s", "max_tilt_cmd_rad"):
            _positive(owner, name, getattr(self, name))
        for name in ("quad_drag_ns2_per_m2", "angular_drag_nms", "min_thrust_to_weight"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0.0:
                raise WorldConfigError(f"{owner}.{name} must be a non-negative finite number, got {value!r}")
        if len(self.inertia_kgm2) != 3 or any(not np.isfinite(j) or j <= 0 for j in self.inertia_kgm2):
            raise WorldConfigError(f"{owner}.inertia_kgm2 must be three positive numbers, got {self.inertia_kgm2!r}")
        if self.min_thrust_to_weight >= 1.0 or self.max_thrust_to_weight <= 1.0:
            raise WorldConfigError(
                f"{owner} cannot hover: need min_thrust_to_weight < 1 < max_thrust_to_weight, got "
                f"{self.min_thrust_to_weight!r} and {self.max_thrust_to_weight!r}")
        if self.physics_hz % self.attitude_hz or self.attitude_hz % self.control_hz:
            raise WorldConfigError(
                f"{owner}: physics_hz ({self.physics_hz!r}) must be a multiple of attitude_hz "
                f"({self.attitude_hz!r}), itself a multiple of control_hz ({self.control_hz!r})")
        for tau in (self.tau_roll_s, self.tau_pitch_s):
            if tau * self.attitude_pole_rad_s < 3.0:
                raise WorldConfigError(
                    f"{owner}: the attitude loop must be faster than the model it follows; need "
                    f"attitude_pole_rad_s ({self.attitude_pole_rad_s!r}) >= 3 / tau ({3.0 / tau:.2f})")
        if self.attitude_pole_rad_s > 0.5 * self.attitude_hz or self.yaw_pole_rad_s > 0.5 * self.attitude_hz:
            raise WorldConfigError(
                f"{owner}: attitude_pole_rad_s ({self.attitude_pole_rad_s!r}) and yaw_pole_rad_s "
                f"({self.yaw_pole_rad_s!r}) are too fast for a {self.attitude_hz!r} Hz loop; keep them "
                "below attitude_hz / 2")

    @property
    def weight_n(self) -> float:
        """Weight m g (N)."""
        return self.mass_kg * self.gravity_ms2

    @property
    def ticks_per_control(self) -> int:
        """Attitude-loop ticks in one control step."""
        return self.attitude_hz // self.control_hz

    @property
    def physics_per_tick(self) -> int:
        """Physics steps in one attitude-loop tick."""
        return self.physics_hz // self.attitude_hz

    @property
    def control_dt_s(self) -> float:
        """Duration of one control step (s)."""
        return 1.0 / self.control_hz

    def attitude_gains(self) -> tuple[np.ndarray, np.ndarray]:
        """PD gains (k_R (3,) in N m/rad, k_ω (3,) in N m s/rad) of the attitude loop.

        Per axis i, J_i e'' = -k_R,i e - k_ω,i e' with a double pole at p:
        k_R = J p², k_ω = 2 J p; p = ``attitude_pole_rad_s`` for roll and pitch,
        ``yaw_pole_rad_s`` for yaw.
        """
        j = np.asarray(self.inertia_kgm2, dtype=float)
        pole = np.array([self.attitude_pole_rad_s, self.attitude_pole_rad_s, self.yaw_pole_rad_s])
        return j * pole**2, 2.0 * j * pole

    def to_json(self) -> dict:
        """Plain-JSON fields."""
        d = asdict(self)
        d["inertia_kgm2"] = list(self.inertia_kgm2)
        return d

    @classmethod
    def from_json(cls, d: dict) -> "MultirotorParams":
        d = dict(d)
        d["inertia_kgm2"] = tuple(d["inertia_kgm2"])
        return cls(**d)
