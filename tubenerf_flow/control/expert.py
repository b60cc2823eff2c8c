"""The expert π_θ*: output-feedback RTMPC (eq. ofrtmpc), ancillary controller
(eq. ancillary_controller) and state observer (eq. estimator), stepped at Ts."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tubenerf_flow.control.rtmpc import MPCConfig, RTMPC, ancillary
from tubenerf_flow.control.tube import TubeDesign
from tubenerf_flow.frames import NX


@dataclass(frozen=True)
class ExpertStep:
    """What the expert did at step t (everything the demo log and data augmentation need)."""

    u: np.ndarray
    """u_t (3,), applied input: ū*_t + K (x̂_t − x̄*_t) saturated to U."""
    u_bar: np.ndarray
    """ū*_t = ū*_{0|t} (3,), the safe reference input."""
    x_bar: np.ndarray
    """x̄*_t = x̄*_{0|t} (8,), the tube centre: x_t ∈ x̄*_t ⊕ Z."""
    x_des_horizon: np.ndarray
    """X^des_t (N+1, 8), the reference window the QP tracked (the student's input)."""
    x_hat: np.ndarray
    """x̂_t (8,), the estimate used at step t (before ō_t is fused)."""
    solve_ms: float
    """OSQP wall time of this step's QP (ms)."""


class Expert:
    """Closed-loop expert on a reference x_des (T+N+1, 8) (see trajectories.extend_reference)."""

    def __init__(self, design: TubeDesign, x_des: np.ndarray, config: MPCConfig = MPCConfig()):
        x_des = np.asarray(x_des, dtype=float)
        n = config.horizon
        if x_des.ndim != 2 or x_des.shape[1] != NX or x_des.shape[0] < n + 1:
            raise ValueError(
                f"x_des must be (T+N+1, {NX}) with N={n}, got {x_des.shape}; extend it with trajectories.extend_reference"
            )
        self.design, self.x_des, self.n = design, x_des, n
        self.mpc = RTMPC(design, config)
        self._x_hat: np.ndarray | None = None

    @property
    def n_steps(self) -> int:
        """T for x_des (T+N+1, 8): the episode length; act() accepts t = 0 … T."""
        return self.x_des.shape[0] - self.n - 1

    @property
    def x_hat(self) -> np.ndarray:
        """The current estimate x̂_t (8,)."""
        if self._x_hat is None:
            raise RuntimeError("Expert.reset(x_hat0) must be called before act()")
        return self._x_hat.copy()

    def reset(self, x_hat0: np.ndarray) -> None:
        """Start an episode from estimate x̂_0 (8,) (e.g. the first measurement)."""
        x_hat0 = np.asarray(x_hat0, dtype=float)
        if x_hat0.shape != (NX,):
            raise ValueError(f"x_hat0 must be ({NX},), got {x_hat0.shape}")
        self._x_hat = x_hat0.copy()
        self.mpc.reset()

    def act(self, t: int, o_bar: np.ndarray) -> ExpertStep:
        """Step t: solve the QP around x̂_t, apply eq. ancillary_controller, fuse ō_t (8,).

        Then x̂_{t+1} = A x̂_t + B u_t + L (ō_t − C x̂_t) (eq. estimator).
        Raises :class:`~tubenerf_flow.control.errors.InfeasibleMPCError` if the QP has no solution.
        """
        if not 0 <= t <= self.n_steps:
            raise IndexError(f"step t={t} is outside the reference: 0 <= t <= {self.n_steps}")
        x_hat = self.x_hat
        window = self.x_des[t : t + self.n + 1]
        sol = self.mpc.solve(x_hat, window, step=t)
        d = self.design
        u = ancillary(d, sol.u_bar[0], sol.x_bar[0], x_hat)
        o_bar = np.asarray(o_bar, dtype=float)
        self._x_hat = d.a @ x_hat + d.b @ u + d.l @ (o_bar - d.c @ x_hat)
        return ExpertStep(u=u, u_bar=sol.u_bar[0].copy(), x_bar=sol.x_bar[0].copy(), x_des_horizon=window.copy(),
                          x_hat=x_hat, solve_ms=sol.solve_ms)
