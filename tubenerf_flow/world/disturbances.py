"""Uncertainties of the target environment T: wind W_T, sensing noise V_T, the initial state.

Paper, Sec. V ("Output Feedback RTMPC and observer") and VI-A:

* process uncertainty W_T: an external force of magnitude 10-19 % of the robot's weight in a
  random direction (the expert's tube assumes W̄_T = 20 %);
* sensing noise: ō_t = x_t + v_t, v_t ~ N(0, diag(σ)²) with 3σ_cam = [0.6, 0.6] m and
  3σ_other = [0.4, 0.2, 0.2, 0.2, 0.05, 0.05] (m, m/s, rad), so σ = 3σ / 3;
* initial state: x_0 ~ x^des_0 + Uniform(-0.1, 0.1)^8.

Every sampler takes the ``np.random.Generator`` it draws from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tubenerf_flow.frames import NX, random_directions
from tubenerf_flow.world.errors import WorldConfigError

SIGMA_3_CAM = (0.6, 0.6)
"""3σ of the camera's horizontal position (m), the paper's 3σ_cam."""
SIGMA_3_OTHER = (0.4, 0.2, 0.2, 0.2, 0.05, 0.05)
"""3σ of [p_z (m), v (m/s), roll, pitch (rad)], the paper's 3σ_other."""


@dataclass(frozen=True)
class SensingNoise:
    """Additive Gaussian measurement noise v ~ N(0, diag(scale σ)²) on the full state x (8,)."""

    scale: float = 1.0
    """Multiplier of the paper's σ: 0 is noise-free, 1 the paper's noise, 2 "high noise"."""
    sigma_3: tuple[float, ...] = SIGMA_3_CAM + SIGMA_3_OTHER
    """Per-state 3σ (8,) in m, m/s, rad, ordered as x = [px, py, pz, vx, vy, vz, roll, pitch]."""

    def __post_init__(self) -> None:
        if not np.isfinite(self.scale) or self.scale < 0.0:
            raise WorldConfigError(f"SensingNoise.scale must be a non-negative number, got {self.scale!r}")
        if len(self.sigma_3) != NX or any(not np.isfinite(s) or s < 0.0 for s in self.sigma_3):
            raise WorldConfigError(f"SensingNoise.sigma_3 must be {NX} non-negative numbers, got {self.sigma_3!r}")

    @property
    def sigma(self) -> np.ndarray:
        """Standard deviations (8,) after scaling."""
        return self.scale * np.asarray(self.sigma_3, dtype=float) / 3.0

    def measure(self, x: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """ō = x + v (8,) for a true state x (8,)."""
        x = np.asarray(x, dtype=float)
        if self.scale == 0.0:
            return x.copy()
        return x + rng.normal(0.0, 1.0, size=NX) * self.sigma


def sample_wind_force_n(rng: np.random.Generator, weight_n: float,
                        fraction_range: tuple[float, float] = (0.10, 0.19)) -> np.ndarray:
    """A constant wind force (3,) in N, world frame: |f| ~ U(fraction_range) · weight_n and a
    direction uniform on the sphere (the paper's W_T)."""
    lo, hi = fraction_range
    if not (0.0 <= lo <= hi) or not np.isfinite(hi):
        raise WorldConfigError(f"fraction_range must be 0 <= lo <= hi, got {fraction_range!r}")
    if not np.isfinite(weight_n) or weight_n <= 0.0:
        raise WorldConfigError(f"weight_n must be positive, got {weight_n!r}")
    direction = random_directions(rng, 1)[0]
    return rng.uniform(lo, hi) * weight_n * direction


def sample_initial_state(x_start: np.ndarray, rng: np.random.Generator, half_width: float = 0.1) -> np.ndarray:
    """x_0 = x_start + Uniform(-half_width, half_width)^8, x_start: (8,)."""
    x_start = np.asarray(x_start, dtype=float)
    if x_start.shape != (NX,):
        raise WorldConfigError(f"x_start must have shape ({NX},), got {x_start.shape}")
    if not np.isfinite(half_width) or half_width < 0.0:
        raise WorldConfigError(f"half_width must be non-negative, got {half_width!r}")
    return x_start + rng.uniform(-half_width, half_width, size=NX)
