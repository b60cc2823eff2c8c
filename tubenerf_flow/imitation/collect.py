"""New demonstrations for the methods beyond one demonstration (paper Sec. VI-A, "Evaluation
details"): the expert flies (BC), or the student flies and the expert labels in shadow mode
(DAgger, β = 0), optionally under a wind force from W_T (domain randomization).

DAgger labels come from the expert in *shadow mode* (:func:`shadow_expert_controller`): it sees
the same measurements ō_t as the student; at each step it solves eq. ofrtmpc around its estimate
x̂_t and its label is u*_t = sat_U(ū*_t + K (x̂_t − x̄*_t)) (eq. ancillary_controller), while its
observer runs on the input actually applied (eq. estimator with u_t = π_θ(I_t, X^des_t, o_other,t)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tubenerf_flow.control.expert import Expert, ExpertStep
from tubenerf_flow.control.tube import TubeDesign
from tubenerf_flow.frames import O_OTHER_IDX
from tubenerf_flow.imitation.methods import WIND_WEIGHT_FRAC, ImitationError, Method
from tubenerf_flow.imitation.nerf_sim import NerfCameraSim
from tubenerf_flow.world.disturbances import sample_wind_force_n
from tubenerf_flow.world.rollout import Controller, Rollout, expert_controller


def student_controller(policy, x_des: np.ndarray) -> Controller:
    """``policy(image, X^des_t, o_other) -> u`` (a ``StudentController``) as a world controller on
    the reference x_des: at step t it sees the window x_des[t : t + N + 1] (its config's
    ``horizon_points``) and o_other of ō_t."""
    points = policy.config.horizon_points

    def controller(t: int, o_bar: np.ndarray, image: np.ndarray | None):
        return policy(image, x_des[t:t + points], np.asarray(o_bar)[list(O_OTHER_IDX)]), None

    return controller


def shadow_expert_controller(student: Controller, expert: Expert) -> Controller:
    """The student flies (DAgger's β = 0) while the expert labels every step in shadow mode.

    At step t the student gives u_t from (t, ō_t, I_t); the expert solves eq. ofrtmpc around
    its estimate x̂_t (x̂_0 = ō_0) and returns the :class:`ExpertStep` whose ``u`` is the label
    u*_t, then its observer takes the applied input: x̂_{t+1} = A x̂_t + B u_t + L (ō_t − C x̂_t).
    Each step calls ``expert.reset(x̂_t)`` before ``expert.act``, so a label is exactly
    ``Expert.act`` on (x̂_t, ō_t) from a cold QP start (a test replays it). The info returned
    beside u_t is that ExpertStep.
    """
    d = expert.design
    x_hat: list[np.ndarray] = []

    def controller(t: int, o_bar: np.ndarray, image: np.ndarray | None) -> tuple[np.ndarray, ExpertStep]:
        if t == 0:
            x_hat[:] = [np.asarray(o_bar, dtype=float).copy()]
        u, _ = student(t, o_bar, image)
        u = np.asarray(u, dtype=float)
        expert.reset(x_hat[0])
        label = expert.act(t, o_bar)
        x_hat[0] = d.a @ x_hat[0] + d.b @ u + d.l @ (np.asarray(o_bar, dtype=float) - d.c @ x_hat[0])
        return u, label

    return controller


@dataclass(frozen=True)
class CollectConfig:
    """How one demonstration (expert or DAgger rollout) is collected in the simulator."""

    steps: int
    """Control steps per rollout (the task length T of the demonstration, or fewer)."""
    noise_scale: float = 1.0
    """Sensing noise as a multiple of the paper's σ (the source domain's)."""
    wind_weight_frac: tuple[float, float] = WIND_WEIGHT_FRAC
    """W_T: range of the wind force magnitude as fractions of the weight (paper: 10–19 %)."""

    def __post_init__(self):
        if self.steps < 1:
            raise ImitationError(f"CollectConfig.steps={self.steps!r}: must be >= 1")
        if not np.isfinite(self.noise_scale) or self.noise_scale < 0:
            raise ImitationError(f"CollectConfig.noise_scale={self.noise_scale!r}: must be >= 0")
        lo, hi = self.wind_weight_frac
        if not 0 <= lo <= hi < 1:
            raise ImitationError(f"CollectConfig.wind_weight_frac={self.wind_weight_frac!r}: need 0 <= lo <= hi < 1")


def collect(sim: NerfCameraSim, design: TubeDesign, x_des: np.ndarray, method: Method, cfg: CollectConfig,
            seed: int | tuple[int, ...], student=None) -> Rollout:
    """One new demonstration for ``method``: the expert flies (BC) or the student flies and the
    expert labels (DAgger, ``student`` a ``StudentController``); under DR, a constant force from W_T.

    Generators are derived from ``seed``: ``[seed, 0]`` draws x0 and the sensing noise,
    ``[seed, 1]`` the wind, so a DR rollout and a no-wind one with the same seed share x0 and
    noise. The infos of the Rollout are the expert's :class:`ExpertStep` (the labels).
    """
    seq = [seed] if isinstance(seed, int) else list(seed)
    rng, rng_wind = np.random.default_rng([*seq, 0]), np.random.default_rng([*seq, 1])
    wind = sample_wind_force_n(rng_wind, sim.world.params.weight_n, tuple(cfg.wind_weight_frac)) if method.wind else None
    expert = Expert(design, x_des)
    if cfg.steps > expert.n_steps + 1:
        raise ImitationError(f"collect steps {cfg.steps} exceed the reference's {expert.n_steps + 1} steps")
    if method.student_flies:
        if student is None:
            raise ImitationError(f"method {method.name!r}: DAgger rounds need the current student policy")
        ctl = shadow_expert_controller(student_controller(student, x_des), expert)
    else:
        ctl = expert_controller(expert)
    r = sim.fly(ctl, x_des, cfg.steps, rng, design, cfg.noise_scale, wind)
    r.extras.update(seed=seq, method=method.name)
    return r


class TaskFlightError(ImitationError):
    """The expert could not fly a task trajectory in the simulator (it left X or its QP failed)."""


def fly_task(nerf_folder, device: str, design: TubeDesign, T_BC: np.ndarray, trajectory: str, steps: int,
             image_width: int, noise_scale: float, seed: int):
    """The task demonstration of a trajectory nobody flew: the expert flies ``trajectory`` for
    ``steps`` steps in the NeRF-camera simulator of the nerf artifact in ``nerf_folder``, with
    policy images ``image_width`` wide; returns its :class:`~tubenerf_flow.imitation.trainset.Demonstration`.
    Raises ``ControlError`` when the reference leaves X̄, :class:`TaskFlightError` when the flight fails."""
    from tubenerf_flow.imitation.methods import parse_method
    from tubenerf_flow.imitation.nerf_sim import load_field, open_nerf_sim
    from tubenerf_flow.imitation.trainset import Demonstration
    from tubenerf_flow.imitation.world_sim import task_reference
    from tubenerf_flow.nerf.io import load_camera

    x_des = task_reference(design, trajectory, steps=steps)
    camera = load_camera(nerf_folder)
    h = image_width * camera.height // camera.width
    with open_nerf_sim(load_field(nerf_folder, device), camera, T_BC, (h, image_width)) as sim:
        r = collect(sim, design, x_des, parse_method("bc"), CollectConfig(steps, noise_scale), seed)
    if r.violation is not None:
        raise TaskFlightError(f"the expert failed in the NeRF-camera simulator at {r.violation.message}; the "
                              "trajectory does not fit the tube (tube.*) or the flight space")
    return Demonstration.from_rollout(r)
