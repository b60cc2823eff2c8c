"""Output-feedback tube: gains K, P, L, the error set S by Monte Carlo, and the tightened X̄, Ū.

Paper Sec. IV-A ("Tube and robust constraints") and Sec. V ("Output Feedback RTMPC and observer"):

    ξ_t = [ξ_est; ξ_ctrl] = [x_t − x̂_t; x̂_t − x̄*_t]                                (eq. error)
    ξ_{t+1} = A_ξ ξ_t + δ_t,  A_ξ = [[A − L C, 0], [L C, A + B K]],
    δ_t ∈ 𝔻 = [[I, −L], [0, L]] [W̄; V]                                            (eq. autonomous_system)
    Z = [I I] S,   X̄ = X ⊖ Z,   Ū = U ⊖ [0 K] S                                     (eq. tube)

S is the outer axis-aligned bounding box of Monte-Carlo trajectories of ξ (the paper's
"Computing S"). By default (``initial_set="s_ctrl"``) the sets are the paper's: the initial
constraint of eq. ofrtmpc is x̂_t ∈ x̄_0 ⊕ [0 I] S and Z = [I I] S = S_est ⊕ S_ctrl, so
x − x̄*_0 = ξ_est + (x̂ − x̄*_0) lies in Z whenever ξ_est ∈ S_est, wherever the QP puts x̄*_0 in
x̂ ⊖ S_ctrl; and the estimates the QP accepts are X̄ ⊕ S_ctrl = X ⊖ S_est. One image departs from
a literal reading:

* [0 K] S, the ancillary correction K (x̂ − x̄*), is the bounding box of the samples of K ξ_ctrl
  (``input_tightening="samples"``), not the box K S_ctrl of the linear map: that box adds the
  extremes of the position, velocity and tilt errors as if they occurred together and leaves no
  tilt for the nominal (measured with the defaults: |K| S_ctrl = 0.89 rad of the 0.7 rad tilt
  limit; the samples reach 0.48–0.52 rad, leaving Ū = ±0.18–0.22 rad). The applied input is
  saturated to U in any case (:func:`tubenerf_flow.control.rtmpc.ancillary`).

``initial_set="z_minus_s_est"`` is the alternative of an earlier design: Z is the bounding box
of the samples of ξ_est + ξ_ctrl (0.80 m in x, y instead of 1.95 m: the two errors are strongly
anti-correlated), S_init = Z ⊖ [I 0] S grown to contain 0, and Z = [I 0] S ⊕ S_init, which keeps
x − x̄*_0 ∈ Z by construction (:func:`consistent_initial_set`). It pins x̄*_0 to within 0.18 m of
x̂ in position, so the initial constraint is active at almost every step (OSQP needs 30–38
iterations instead of 15) and the nominal jumps with the sensing noise; the estimates the QP
accepts are X ⊖ S_est, as with the default.

The process-noise prior W̄ is a force of ``w_bar_weight_frac`` × weight in a uniformly random
direction on the sphere (the bounding box of a linear system driven by a ball is reached by
sequences on its boundary). ``w_hold_steps_mean`` = 1 draws a new direction every step, as the
paper samples instances of the uncertainty; a larger value holds each direction for a geometric
number of steps and so models persistent wind, at the cost of a much larger tube (measured with
the default gains and each direction held for the whole 100 steps: Z = 2.7 m in x, y, X̄ too
narrow for T1 (x ∈ [−3.46, 3.48]) and Ū = ±0.13–0.16 rad of tilt). The default keeps the paper's
i.i.d. sampling and gives the room to the constant wind through X instead (:class:`TubeConfig`).
V is uniform in its box, independently at every step.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg

from tubenerf_flow.control.errors import ControlError, EmptySetError, UnstableDesignError
from tubenerf_flow.control.model import MultirotorModel
from tubenerf_flow.control.sets import Box
from tubenerf_flow.frames import INPUT_NAMES, NU, NX, STATE_NAMES, random_directions

V_3SIGMA_PAPER = (0.6, 0.6, 0.4, 0.2, 0.2, 0.2, 0.05, 0.05)


def _positive(name: str, value: float) -> None:
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"TubeConfig.{name} must be positive and finite, got {value!r}")


@dataclass(frozen=True)
class TubeConfig:
    """Everything the tube design reads: model, constraint sets, uncertainty priors, weights.

    The flight space X is a 12.4 m × 10 m box centred on the origin in x, y
    (x ∈ [−6.2, 6.2], y ∈ [−5, 5]) with z ∈ [0.3, 4.5] m above the floor, inside the
    world's 22 m × 18 m × 6 m room (:class:`tubenerf_flow.world.scene.SceneConfig` keeps tall
    objects out of it). It is this large because a proportional ancillary controller with the
    paper's noise cannot hold a constant wind of 19 % of the weight closer than about 1.3 m
    (0.19 g / K_px with K_px = 0.27 rad/m, plus the tilt feedback and the observer's velocity bias,
    measured 0.85 m in z): the references (T1 reaches x = ±3.5 m, T2 y = ±2 m, both at 2.4 m)
    need that much room beyond the 0.62 m (0.42 m in z) of [I 0] S that x̂ must keep from every
    face (X̄ ⊕ [0 I] S = X ⊖ [I 0] S). The earlier design (X = [−5, 5] × [−3, 3] × [0.3, 3], K_px =
    0.20 rad/m) became infeasible in 8 of 20 constant-wind episodes of T1 and of T2 (linear model).
    """

    model: MultirotorModel = field(default_factory=MultirotorModel)
    """Hover-linearized multirotor (A, B at Ts)."""
    flight_lo_m: tuple[float, float, float] = (-6.2, -5.0, 0.3)
    """Lower corner of the flight-space box X_p (m, world frame)."""
    flight_hi_m: tuple[float, float, float] = (6.2, 5.0, 4.5)
    """Upper corner of the flight-space box X_p (m, world frame)."""
    vel_max_ms: tuple[float, float, float] = (4.5, 4.5, 2.0)
    """Velocity limits |v_i| <= vel_max (m/s)."""
    tilt_max_rad: float = 0.7
    """State limit |roll|, |pitch| <= tilt_max (rad); 40°, below the 48° at which 1.5 g still holds altitude."""
    tilt_cmd_max_rad: float = 0.7
    """Input limit |roll_cmd|, |pitch_cmd| <= tilt_cmd_max (rad)."""
    thrust_range_ms2: tuple[float, float] = (-4.9, 4.9)
    """Input limits of thrust − g (m/s²): 0.5 g to 1.5 g collective (mav_sim max_thrust_per_g 1.5)."""
    w_bar_weight_frac: float = 0.2
    """W̄: disturbance force magnitude as a fraction of the weight used for the tube (paper: 20 %)."""
    w_hold_steps_mean: float = 1.0
    """Mean number of steps a sampled W̄ direction is held (geometric) in the Monte Carlo; 1 = i.i.d."""
    v_3sigma: tuple[float, ...] = V_3SIGMA_PAPER
    """V: half-widths 3σ of the measurement noise on [px, py, pz, vx, vy, vz, roll, pitch]."""
    q_diag: tuple[float, ...] = (4.0, 4.0, 8.0, 1.0, 1.0, 1.0, 5.0, 5.0)
    """Diagonal of the state weight Q (eq. ofrtmpc). x, y: q/r = 0.1 gives K_px = 0.27 rad/m; the
    noise image K ξ_ctrl (0.6 m 3σ in x̂) then takes 0.5 of the 0.7 rad of tilt, and the offset in a
    constant 19 % wind is 1.3 m (K_px · offset ≈ 0.4 rad for every q/r: stiffer leaves no Ū, softer
    drifts further; q/r = 0.05 drifts 1.65 m and lags T1 by 0.21 m in y). Roll, pitch: 5 makes the
    nominal follow the reference tilts despite ‖ū‖_R (T1 RMSE y 0.21 → 0.16 m on the model) and
    hardly changes K. z: 8 keeps K ξ_ctrl on thrust (noise 0.4 m 3σ) inside the ±4.9 m/s² of U."""
    r_diag: tuple[float, ...] = (40.0, 40.0, 1.0)
    """Diagonal of the input weight R (eq. ofrtmpc)."""
    observer_pole_rad_s: float = 30.0
    """Continuous-time observer poles (rad/s); A − L C gets all eigenvalues at exp(−pole Ts)."""
    initial_set: str = "s_ctrl"
    """S_init of the initial constraint x̂ ∈ x̄_0 ⊕ S_init: "s_ctrl" ([0 I]S, the paper's) or
    "z_minus_s_est" (Z ⊖ [I 0]S, keeps x − x̄* in Z by construction; see the module doc)."""
    input_tightening: str = "samples"
    """How [0 K] S of Ū = U ⊖ [0 K] S is taken: "samples" (bounding box of K ξ_ctrl over the Monte
    Carlo) or "box" (the outer box of K S_init, the linear map of the box)."""
    mc_trajectories: int = 5000
    """Monte-Carlo trajectories of eq. error."""
    mc_steps: int = 100
    """Steps per Monte-Carlo trajectory."""
    seed: int = 0
    """Seed of the Monte-Carlo generator."""

    def __post_init__(self) -> None:
        lo, hi = np.array(self.flight_lo_m, float), np.array(self.flight_hi_m, float)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(lo >= hi):
            raise ValueError(f"TubeConfig flight box needs lo < hi per axis, got lo={self.flight_lo_m} hi={self.flight_hi_m}")
        if len(self.vel_max_ms) != 3 or min(self.vel_max_ms) <= 0:
            raise ValueError(f"TubeConfig.vel_max_ms must be three positive numbers, got {self.vel_max_ms!r}")
        for name in ("tilt_max_rad", "tilt_cmd_max_rad", "w_hold_steps_mean", "observer_pole_rad_s"):
            _positive(name, getattr(self, name))
        if not (self.thrust_range_ms2[0] < 0.0 < self.thrust_range_ms2[1]):
            raise ValueError(f"TubeConfig.thrust_range_ms2 must contain hover (0), got {self.thrust_range_ms2!r}")
        if not 0.0 <= self.w_bar_weight_frac < 1.0:
            raise ValueError(f"TubeConfig.w_bar_weight_frac must be in [0, 1), got {self.w_bar_weight_frac!r}")
        if len(self.v_3sigma) != NX or min(self.v_3sigma) < 0:
            raise ValueError(f"TubeConfig.v_3sigma must be {NX} non-negative numbers, got {self.v_3sigma!r}")
        if len(self.q_diag) != NX or min(self.q_diag) <= 0:
            raise ValueError(f"TubeConfig.q_diag must be {NX} positive numbers, got {self.q_diag!r}")
        if len(self.r_diag) != NU or min(self.r_diag) <= 0:
            raise ValueError(f"TubeConfig.r_diag must be {NU} positive numbers, got {self.r_diag!r}")
        if self.initial_set not in ("z_minus_s_est", "s_ctrl"):
            raise ValueError(f'TubeConfig.initial_set must be "z_minus_s_est" or "s_ctrl", got {self.initial_set!r}')
        if self.input_tightening not in ("samples", "box"):
            raise ValueError(f'TubeConfig.input_tightening must be "samples" or "box", got {self.input_tightening!r}')
        if self.mc_trajectories < 10 or self.mc_steps < 10:
            raise ValueError(
                f"TubeConfig needs mc_trajectories >= 10 and mc_steps >= 10, got {self.mc_trajectories}, {self.mc_steps}"
            )

    def state_box(self) -> Box:
        """X: flight space, velocity and tilt limits, (8,)."""
        v, t = np.array(self.vel_max_ms), self.tilt_max_rad
        return Box(np.r_[self.flight_lo_m, -v, -t, -t], np.r_[self.flight_hi_m, v, t, t])

    def input_box(self) -> Box:
        """U: tilt-command and thrust limits, (3,)."""
        t = self.tilt_cmd_max_rad
        return Box([-t, -t, self.thrust_range_ms2[0]], [t, t, self.thrust_range_ms2[1]])

    def noise_box(self) -> Box:
        """V: ‖v‖∞ <= 3σ per component, (8,)."""
        return Box.symmetric(np.array(self.v_3sigma))

    def w_bar_accel_ms2(self) -> float:
        """Magnitude of W̄ as an acceleration (m/s²)."""
        return self.w_bar_weight_frac * self.model.gravity_ms2

    def to_json(self) -> dict:
        d: dict[str, Any] = {}
        for name, value in self.__dict__.items():
            d[name] = self.model.to_json() if name == "model" else (list(value) if isinstance(value, tuple) else value)
        return d

    @classmethod
    def from_json(cls, d: dict) -> "TubeConfig":
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k != "model"}
        return cls(model=MultirotorModel.from_json(d["model"]), **kw)


def lqr(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Infinite-horizon discrete LQR: (K (nu, nx), P (nx, nx)) with u = K x, A + B K Schur.

    P solves the discrete algebraic Riccati equation; K = −(R + Bᵀ P B)⁻¹ Bᵀ P A.
    """
    p = scipy.linalg.solve_discrete_are(a, b, q, r)
    k = -np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
    rho = spectral_radius(a + b @ k)
    if rho >= 1.0:
        raise UnstableDesignError(f"A + B K has spectral radius {rho:.4f} >= 1; check Q, R (q_diag, r_diag)")
    return k, 0.5 * (p + p.T)


def observer_gain(a: np.ndarray, c: np.ndarray, pole_rad_s: float, ts_s: float) -> np.ndarray:
    """Observer gain L (nx, no) of eq. estimator by pole placement.

    All eigenvalues of A − L C are placed at z = exp(−pole_rad_s · Ts) (the paper's 30 rad/s),
    by placing the poles of (Aᵀ, Cᵀ) and transposing.
    """
    import scipy.signal  # here, not above: 0.55 s of every process that only reads a design (most stages)

    z = float(np.exp(-pole_rad_s * ts_s))
    poles = np.full(a.shape[0], z)
    l_gain = scipy.signal.place_poles(a.T, c.T, poles).gain_matrix.T
    rho = spectral_radius(a - l_gain @ c)
    if rho >= 1.0:
        raise UnstableDesignError(
            f"A − L C has spectral radius {rho:.4f} >= 1 (poles at {pole_rad_s} rad/s); "
            "check observer_pole_rad_s and the measurement matrix C"
        )
    return l_gain


def spectral_radius(m: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(m))))


def error_dynamics(a: np.ndarray, b: np.ndarray, c: np.ndarray, k: np.ndarray, l_gain: np.ndarray) -> np.ndarray:
    """A_ξ (2nx, 2nx) = [[A − L C, 0], [L C, A + B K]] (eq. autonomous_system)."""
    nx = a.shape[0]
    a_xi = np.zeros((2 * nx, 2 * nx))
    a_xi[:nx, :nx] = a - l_gain @ c
    a_xi[nx:, :nx] = l_gain @ c
    a_xi[nx:, nx:] = a + b @ k
    return a_xi


def sample_wind_accel(
    rng: np.random.Generator, n_traj: int, n_steps: int, accel_ms2: float, hold_steps_mean: float
) -> np.ndarray:
    """Disturbance accelerations (n_traj, n_steps, 3) of magnitude ``accel_ms2``.

    Each trajectory draws a uniform random direction and re-draws it at every step with
    probability 1 / hold_steps_mean (piecewise-constant wind with geometric hold times).
    """
    out = np.empty((n_traj, n_steps, 3))
    cur = random_directions(rng, n_traj)
    p_switch = min(1.0, 1.0 / hold_steps_mean)
    for t in range(n_steps):
        switch = rng.random(n_traj) < p_switch
        if switch.any():
            cur[switch] = random_directions(rng, int(switch.sum()))
        out[:, t] = cur
    return out * accel_ms2


@dataclass(frozen=True)
class TubeSamples:
    """Monte-Carlo result: the boxes and how many samples made them."""

    s: Box
    """Outer box of ξ = [ξ_est; ξ_ctrl] over all trajectories and steps, (16,)."""
    z: Box
    """Outer box of ξ_est + ξ_ctrl = x − x̄* over the same samples, (8,)."""
    k_ctrl: Box
    """Outer box of the ancillary correction K ξ_ctrl over the same samples, (3,)."""
    n_samples: int
    """Number of ξ samples (trajectories × steps)."""


def monte_carlo_tube(
    a_xi: np.ndarray,
    g: np.ndarray,
    l_gain: np.ndarray,
    w_accel_ms2: float,
    w_hold_steps_mean: float,
    v_box: Box,
    n_traj: int,
    n_steps: int,
    rng: np.random.Generator,
    k: np.ndarray | None = None,
) -> TubeSamples:
    """Simulate eq. error from ξ_0 = 0 with δ_t = [w_t − L v_t; L v_t], w_t = G a_w.

    a_xi: (16, 16); g: (8, 3) disturbance map; l_gain: (8, 8); k: (3, 8) ancillary gain whose
    image K ξ_ctrl is boxed too (None: that box is left at the point 0).
    Vectorized over trajectories; only running minima and maxima are kept (the wind sequences,
    n_traj × n_steps × 3, are drawn up front).
    """
    nx = g.shape[0]
    winds = sample_wind_accel(rng, n_traj, n_steps, w_accel_ms2, w_hold_steps_mean)
    xi = np.zeros((n_traj, 2 * nx))
    lo = np.zeros(2 * nx)
    hi = np.zeros(2 * nx)
    zlo = np.zeros(nx)
    zhi = np.zeros(nx)
    nu = 0 if k is None else k.shape[0]
    klo, khi = np.zeros(nu), np.zeros(nu)
    a_xi_t = a_xi.T
    for t in range(n_steps):
        v = rng.uniform(v_box.lo, v_box.hi, size=(n_traj, nx))
        lv = v @ l_gain.T
        delta = np.concatenate([winds[:, t] @ g.T - lv, lv], axis=1)
        xi = xi @ a_xi_t + delta
        np.minimum(lo, xi.min(axis=0), out=lo)
        np.maximum(hi, xi.max(axis=0), out=hi)
        tot = xi[:, :nx] + xi[:, nx:]
        np.minimum(zlo, tot.min(axis=0), out=zlo)
        np.maximum(zhi, tot.max(axis=0), out=zhi)
        if k is not None:
            kx = xi[:, nx:] @ k.T
            np.minimum(klo, kx.min(axis=0), out=klo)
            np.maximum(khi, kx.max(axis=0), out=khi)
    return TubeSamples(s=Box(lo, hi), z=Box(zlo, zhi), k_ctrl=Box(klo, khi), n_samples=n_traj * n_steps)


_ARRAYS = ("a", "b", "c", "g", "k", "l", "p", "q", "r")
_BOXES = ("s", "z", "s_init", "x", "x_bar", "u", "u_bar", "x_bar_n", "v")


@dataclass(frozen=True, eq=False, repr=False)
class TubeDesign:
    """The designed expert: model matrices, gains, tube and constraint sets (plain JSON I/O)."""

    a: np.ndarray
    """A (8, 8), discrete dynamics at ts_s."""
    b: np.ndarray
    """B (8, 3)."""
    c: np.ndarray
    """C (8, 8), measurement matrix of eq. obs_model (identity)."""
    g: np.ndarray
    """G (8, 3), map of a disturbance acceleration (m/s²) into the state over one step."""
    k: np.ndarray
    """K (3, 8), ancillary LQR gain, u = ū + K (x̂ − x̄) (eq. ancillary_controller)."""
    l: np.ndarray
    """L (8, 8), observer gain of eq. estimator."""
    p: np.ndarray
    """P (8, 8), terminal weight (discrete Riccati solution)."""
    q: np.ndarray
    """Q (8, 8), state weight."""
    r: np.ndarray
    """R (3, 3), input weight."""
    s: Box
    """S, box of ξ = [ξ_est; ξ_ctrl] (16,)."""
    z: Box
    """Z, tube cross-section (8,): box of samples of ξ_est + ξ_ctrl; x_t ∈ x̄*_t ⊕ Z."""
    s_init: Box
    """S_init (8,): x̂_t ∈ x̄_0 ⊕ S_init is the initial constraint of eq. ofrtmpc (see module doc)."""
    x: Box
    """X, state constraints (8,)."""
    x_bar: Box
    """X̄ = X ⊖ Z (8,)."""
    u: Box
    """U, input constraints (3,)."""
    u_bar: Box
    """Ū = U ⊖ [0 K] S (3,): the box of K ξ_ctrl samples, or K S_init (``input_tightening``)."""
    x_bar_n: Box
    """X̄_N, terminal set of eq. ofrtmpc (here X̄)."""
    v: Box
    """V, sensing-noise bounds 3σ (8,) used for the tube."""
    w_bar_accel_ms2: float
    """|W̄| as an acceleration (m/s²) used for the tube."""
    ts_s: float
    """Sampling time (s)."""
    n_samples: int
    """Monte-Carlo samples behind S and Z."""
    config: dict = field(default_factory=dict)
    """The TubeConfig that produced this design, as plain JSON."""

    @property
    def s_est(self) -> Box:
        """[I 0] S: box of the estimation error x − x̂ (8,)."""
        return self.s.select(slice(0, NX))

    @property
    def s_ctrl(self) -> Box:
        """[0 I] S: Monte-Carlo box of the control error x̂ − x̄* (8,)."""
        return self.s.select(slice(NX, 2 * NX))

    def noise_sigma(self) -> np.ndarray:
        """σ of the Gaussian sensing noise (8,): V half-width / 3 (the paper's 3σ bounds)."""
        return self.v.half_width / 3.0

    def to_json(self) -> dict:
        d: dict[str, Any] = {name: getattr(self, name).tolist() for name in _ARRAYS}
        d.update({name: getattr(self, name).to_json() for name in _BOXES})
        d.update(ts_s=self.ts_s, w_bar_accel_ms2=self.w_bar_accel_ms2, n_samples=self.n_samples, config=self.config)
        d["state_names"], d["input_names"] = list(STATE_NAMES), list(INPUT_NAMES)
        return d

    @classmethod
    def from_json(cls, d: dict) -> "TubeDesign":
        missing = [n for n in (*_ARRAYS, *_BOXES, "ts_s", "w_bar_accel_ms2") if n not in d]
        if missing:
            raise ControlError(f"TubeDesign JSON lacks {missing}; regenerate it with TubeDesign.to_json()")
        kw: dict[str, Any] = {n: np.array(d[n], dtype=float) for n in _ARRAYS}
        kw.update({n: Box.from_json(d[n]) for n in _BOXES})
        return cls(ts_s=float(d["ts_s"]), w_bar_accel_ms2=float(d["w_bar_accel_ms2"]), n_samples=int(d.get("n_samples", 0)), config=d.get("config", {}), **kw)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TubeDesign):
            return NotImplemented
        return (
            all(np.array_equal(getattr(self, n), getattr(other, n)) for n in _ARRAYS)
            and all(getattr(self, n) == getattr(other, n) for n in _BOXES)
            and self.ts_s == other.ts_s
            and self.w_bar_accel_ms2 == other.w_bar_accel_ms2
            and self.n_samples == other.n_samples
            and self.config == other.config
        )

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"TubeDesign(Z.hi={np.round(self.z.hi, 3).tolist()}, X̄={self.x_bar!r}, Ū={self.u_bar!r}, n_samples={self.n_samples})"


def _check_nonempty(name: str, tightened: Box, original: Box, by: Box, names: tuple[str, ...]) -> None:
    bad = np.flatnonzero(tightened.lo > tightened.hi)
    if bad.size:
        i = int(bad[0])
        raise EmptySetError(
            f"{name} is empty along {names[i]}: the constraint [{original.lo[i]:.3f}, {original.hi[i]:.3f}] "
            f"is narrower than the tube [{by.lo[i]:.3f}, {by.hi[i]:.3f}]; widen the constraint or reduce "
            "the uncertainty (w_bar_weight_frac, v_3sigma) or retune Q, R"
        )


def consistent_initial_set(z_samples: Box, s_est: Box) -> tuple[Box, Box]:
    """(S_init, Z) with S_init = Z_samples ⊖ S_est grown to contain 0, and Z = S_est ⊕ S_init.

    Then x − x̄*_0 = ξ_est + (x̂ − x̄*_0) ∈ S_est ⊕ S_init = Z for any x̄*_0 the QP picks, and
    Z ⊇ Z_samples. Growing to 0 matters where the estimation error is wider than the sampled
    total error (small W̄): x̄*_0 = x̂ must stay admissible.
    """
    lo = np.minimum(z_samples.lo - s_est.lo, 0.0)
    hi = np.maximum(z_samples.hi - s_est.hi, 0.0)
    s_init = Box(lo, hi)
    return s_init, s_est.minkowski(s_init)


def design_tube(cfg: TubeConfig) -> TubeDesign:
    """K, P by LQR; L by pole placement; S, Z by Monte Carlo; X̄ = X ⊖ Z, Ū = U ⊖ [0 K] S (eq. tube).

    Raises :class:`EmptySetError` if X̄, Ū or S_init is empty and :class:`UnstableDesignError`
    if A + B K or A − L C is not Schur stable.
    """
    a, b = cfg.model.discrete()
    g = cfg.model.disturbance_matrix()
    c = np.eye(NX)
    q, r = np.diag(cfg.q_diag), np.diag(cfg.r_diag)
    k, p = lqr(a, b, q, r)
    l_gain = observer_gain(a, c, cfg.observer_pole_rad_s, cfg.model.ts_s)
    samples = monte_carlo_tube(
        error_dynamics(a, b, c, k, l_gain), g, l_gain, cfg.w_bar_accel_ms2(), cfg.w_hold_steps_mean,
        cfg.noise_box(), cfg.mc_trajectories, cfg.mc_steps, np.random.default_rng(cfg.seed), k=k,
    )
    s_est, s_ctrl = samples.s.select(slice(0, NX)), samples.s.select(slice(NX, 2 * NX))
    if cfg.initial_set == "z_minus_s_est":
        s_init, z = consistent_initial_set(samples.z, s_est)
    else:  # the paper: x̂ ∈ x̄_0 ⊕ [0 I] S and Z = [I I] S = S_est ⊕ S_ctrl
        s_init, z = s_ctrl, s_est.minkowski(s_ctrl)
    x_box, u_box = cfg.state_box(), cfg.input_box()
    x_bar = x_box.pontryagin(z)
    k_s = samples.k_ctrl if cfg.input_tightening == "samples" else s_init.linear_map(k)
    u_bar = u_box.pontryagin(k_s)
    _check_nonempty("X̄ = X ⊖ Z", x_bar, x_box, z, STATE_NAMES)
    _check_nonempty("Ū = U ⊖ [0 K] S", u_bar, u_box, k_s, INPUT_NAMES)
    return TubeDesign(
        a=a, b=b, c=c, g=g, k=k, l=l_gain, p=p, q=q, r=r,
        s=samples.s, z=z, s_init=s_init, x=x_box, x_bar=x_bar, u=u_box, u_bar=u_bar, x_bar_n=x_bar,
        v=cfg.noise_box(), w_bar_accel_ms2=cfg.w_bar_accel_ms2(), ts_s=cfg.model.ts_s,
        n_samples=samples.n_samples, config=cfg.to_json(),
    )
