"""Closed-loop flight in the world, shared by the demo, DAgger and evaluation stages.

:func:`fly` runs any controller ``controller(t, o_bar, image) -> (u, info)`` (the RTMPC expert,
a student policy, or a mix) at 10 Hz in a :class:`~tubenerf_flow.world.multirotor.World`:

    x_0 ~ x^des_0 + Uniform(-0.1, 0.1)^8          (unless x0 is given)
    for t = 0 … steps-1:
        ō_t = x_t + v_t, v_t ~ N(0, σ²)            (paper's measurement model, scaled)
        I_t = render_fn(T_IB(t) T_BC)             (only where an image is due)
        u_t, info_t = controller(t, ō_t, I_t)
        hold u_t for Ts under the wind force      (x_{t+1})
        stop if x_{t+1} leaves [state_lo, state_hi]

``render_fn(T_IC) -> image`` is any renderer: the PyBullet camera
(:func:`tubenerf_flow.world.renderer.pybullet_render_fn`) or a NeRF (the NeRF-camera simulator).
A second renderer, ``mapping_fn``, can capture ``mapping_per_step`` frames per control step
(3 gives 30 Hz mapping images at 640×480 while the controller runs at 10 Hz).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from tubenerf_flow.camera import Camera
from tubenerf_flow.frames import NU, NX, STATE_NAMES, camera_extrinsic
from tubenerf_flow.world.disturbances import SensingNoise, sample_initial_state
from tubenerf_flow.world.errors import WorldConfigError
from tubenerf_flow.world.multirotor import World

Controller = Callable[[int, np.ndarray, "np.ndarray | None"], tuple[np.ndarray, Any]]
"""``controller(t, o_bar (8,), image (H, W, 3) uint8 or None) -> (u (3,), info)``."""
RenderFn = Callable[[np.ndarray], np.ndarray]
"""``render_fn(T_IC (4, 4)) -> image (H, W, 3) uint8``."""


@dataclass(frozen=True)
class Violation:
    """Why an episode ended early."""

    step: int
    """For ``"state"``: index k of the first state x_k outside the box (0 is the initial
    state). For an exception: the control step t whose controller call raised."""
    reason: str
    """``"state"`` (left the state box) or the name of the controller exception caught."""
    state_index: int | None = None
    """Index of the first state outside the box (None for an exception)."""
    value: float | None = None
    """Its value."""
    message: str = ""
    """Human-readable summary."""


@dataclass
class Rollout:
    """Everything one flight recorded. L = ``episode_length`` control steps were completed."""

    xs: np.ndarray
    """True states x_0 … x_L, (L+1, 8)."""
    T_IBs: np.ndarray
    """True body poses (with the residual yaw) at the same instants, (L+1, 4, 4)."""
    t_s: np.ndarray
    """Times of xs (s), (L+1,)."""
    o_bars: np.ndarray
    """Noisy measurements ō_0 … ō_{L'-1} handed to the controller, (L', 8); L' = L, or L + 1
    when the controller itself failed at step L."""
    us: np.ndarray
    """Inputs applied, (L, 3)."""
    infos: list
    """What the controller returned beside u, one per applied input."""
    controller_ms: np.ndarray
    """Wall time of each controller call (ms), (L,)."""
    image_steps: np.ndarray
    """Control steps at which an image was rendered, (K,)."""
    images: np.ndarray | None
    """Controller images (K, H, W, 3) uint8, None without render_fn."""
    T_ICs: np.ndarray
    """Camera poses of those images, (K, 4, 4)."""
    mapping_images: np.ndarray | None
    """Mapping frames (M, H, W, 3) uint8, None without mapping_fn."""
    mapping_T_ICs: np.ndarray
    """Their camera poses, (M, 4, 4)."""
    mapping_t_s: np.ndarray
    """Their times (s), (M,)."""
    x0: np.ndarray
    """Initial state (8,)."""
    wind_force_n: np.ndarray | None
    """Wind force used, (3,) or (steps, 3), world frame (N); None for no wind."""
    T_BC: np.ndarray
    """Camera extrinsic used for the images, (4, 4)."""
    camera: Camera | None
    """Intrinsics of the controller images, as given to :func:`fly` (for the log)."""
    mapping_camera: Camera | None
    """Intrinsics of the mapping frames, as given to :func:`fly` (for the log)."""
    steps: int
    """Steps requested."""
    episode_length: int
    """Control steps completed before the episode ended."""
    violation: Violation | None = None
    """Why it ended early; None when it completed all steps."""
    extras: dict = field(default_factory=dict)
    """Free slot for callers (e.g. the seed used)."""

    @property
    def success(self) -> bool:
        """True when every requested step was flown inside the state box."""
        return self.violation is None and self.episode_length == self.steps

    def position_rmse_m(self, x_des: np.ndarray) -> np.ndarray:
        """RMSE per axis (3,) of the true position x_1 … x_L against x^des_1 … x^des_L (m)."""
        n = self.episode_length
        if n == 0:
            return np.full(3, np.nan)
        err = self.xs[1:n + 1, :3] - np.asarray(x_des)[1:n + 1, :3]
        return np.sqrt(np.mean(err**2, axis=0))


def _check_box(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> int | None:
    bad = np.flatnonzero((x < lo) | (x > hi) | ~np.isfinite(x))
    return int(bad[0]) if bad.size else None


def _wind_at(wind: np.ndarray | None, t: int) -> np.ndarray | None:
    if wind is None:
        return None
    return wind if wind.ndim == 1 else wind[t]


def _validate(x_des: np.ndarray, steps: int, wind: np.ndarray | None, lo: np.ndarray, hi: np.ndarray,
              image_every: int, mapping_per_step: int, mapping_every: int, world: World) -> None:
    if x_des.ndim != 2 or x_des.shape[1] != NX or len(x_des) < steps + 1:
        raise WorldConfigError(f"x_des must have shape (>= steps + 1 = {steps + 1}, {NX}), got {x_des.shape}")
    if steps < 0:
        raise WorldConfigError(f"steps must be >= 0, got {steps!r}")
    if wind is not None and wind.shape not in ((3,), (steps, 3)):
        raise WorldConfigError(f"wind_force_n must have shape (3,) or (steps, 3) = ({steps}, 3), got {wind.shape}")
    if lo.shape != (NX,) or hi.shape != (NX,) or np.any(lo > hi):
        raise WorldConfigError(f"state_lo and state_hi must be ({NX},) with lo <= hi, got {lo!r} and {hi!r}")
    if image_every < 1 or mapping_every < 1:
        raise WorldConfigError(f"image_every and mapping_every must be >= 1, got {image_every!r}, {mapping_every!r}")
    ticks = world.params.ticks_per_control
    if mapping_per_step < 0 or (mapping_per_step and ticks % mapping_per_step):
        raise WorldConfigError(
            f"mapping_per_step ({mapping_per_step!r}) must divide the {ticks} attitude ticks of a control "
            f"step (attitude_hz / control_hz)")


def fly(world: World, controller: Controller, x_des: np.ndarray, steps: int, rng: np.random.Generator,
        noise_scale: float = 1.0, wind_force_n: np.ndarray | None = None, x0: np.ndarray | None = None,
        render_fn: RenderFn | None = None, T_BC: np.ndarray | None = None, image_every: int = 1,
        state_lo: np.ndarray | None = None, state_hi: np.ndarray | None = None,
        mapping_fn: RenderFn | None = None, mapping_per_step: int = 3, mapping_every: int = 1,
        stop_on: tuple[type[BaseException], ...] = (), noise: SensingNoise | None = None,
        camera: Camera | None = None, mapping_camera: Camera | None = None,
        mapping_poses_only: bool = False) -> Rollout:
    """Fly ``controller`` for ``steps`` control steps along x_des (≥ steps + 1, 8).

    rng draws x0 (when not given) and then the measurement noise, in that order.
    noise_scale multiplies the paper's σ (0: noise-free); ``noise`` overrides it entirely.
    wind_force_n: constant (3,) or per-step (steps, 3) world-frame force (N), None for none.
    T_BC: camera extrinsic (default ``camera_extrinsic(45)``); images at steps t with
    t % image_every == 0 are rendered from the true pose and passed to the controller (None
    at other steps). state_lo/state_hi: (8,) bounds whose violation ends the episode (default
    unbounded). mapping_fn: renderer of mapping frames, ``mapping_per_step`` per control step
    at the steps t with t % mapping_every == 0 (3 and 1: 30 Hz; 1 and 3: ~3.3 Hz, about 100
    frames over T1, what COLMAP needs). mapping_poses_only: record the poses and times of those
    frames but render none (no mapping_fn needed; ``mapping_images`` stays None): the caller renders
    them after the flight, so that no render runs between two controller calls.
    stop_on: controller exception types that end the episode (recorded) instead of propagating.
    camera, mapping_camera: the true intrinsics behind render_fn and mapping_fn, only recorded
    in the Rollout (the renderers already carry them).
    """
    x_des = np.asarray(x_des, dtype=float)
    wind = None if wind_force_n is None else np.asarray(wind_force_n, dtype=float)
    lo = np.full(NX, -np.inf) if state_lo is None else np.asarray(state_lo, dtype=float)
    hi = np.full(NX, np.inf) if state_hi is None else np.asarray(state_hi, dtype=float)
    mapping = mapping_fn is not None or mapping_poses_only
    _validate(x_des, steps, wind, lo, hi, image_every, mapping_per_step if mapping else 0, mapping_every, world)
    T_BC = camera_extrinsic(45.0) if T_BC is None else np.asarray(T_BC, dtype=float)
    noise = SensingNoise(scale=noise_scale) if noise is None else noise

    x0 = sample_initial_state(x_des[0], rng) if x0 is None else np.asarray(x0, dtype=float)
    world.reset(x0)
    xs, poses, times = [world.state()], [world.pose()], [world.t_s]
    o_bars, us, infos, ctl_ms = [], [], [], []
    img_steps, images, img_poses = [], [], []
    map_images, map_poses, map_times = [], [], []
    violation = None
    bad = _check_box(xs[0], lo, hi)
    if bad is not None:
        violation = Violation(0, "state", bad, float(xs[0][bad]),
                              f"x0 {STATE_NAMES[bad]} = {xs[0][bad]:.3f} outside [{lo[bad]:.3f}, {hi[bad]:.3f}]")
    ticks = world.params.ticks_per_control
    for t in range(steps if violation is None else 0):
        o_bar = noise.measure(xs[-1], rng)
        o_bars.append(o_bar)
        image = None
        if render_fn is not None and t % image_every == 0:
            T_IC = poses[-1] @ T_BC
            image = render_fn(T_IC)
            img_steps.append(t)
            images.append(image)
            img_poses.append(T_IC)
        start = time.perf_counter()
        try:
            u, info = controller(t, o_bar, image)
        except stop_on as exc:
            violation = Violation(t, type(exc).__name__, message=f"step {t}: {exc}")
            break
        ctl_ms.append(1e3 * (time.perf_counter() - start))
        u = np.asarray(u, dtype=float).reshape(-1)
        if u.shape != (NU,):
            raise WorldConfigError(f"controller returned u of shape {u.shape} at step {t}; it must be ({NU},)")
        us.append(u)
        infos.append(info)
        if mapping and mapping_per_step and t % mapping_every == 0:
            for k in range(mapping_per_step):
                T_IC = world.pose() @ T_BC
                if not mapping_poses_only:
                    map_images.append(mapping_fn(T_IC))
                map_poses.append(T_IC)
                map_times.append(world.t_s)
                world.advance(u, _wind_at(wind, t), ticks // mapping_per_step)
        else:
            world.step(u, _wind_at(wind, t))
        x = world.state()
        xs.append(x)
        poses.append(world.pose())
        times.append(world.t_s)
        bad = _check_box(x, lo, hi)
        if bad is not None:
            violation = Violation(t + 1, "state", bad, float(x[bad]),
                                  f"step {t + 1}: {STATE_NAMES[bad]} = {x[bad]:.3f} outside "
                                  f"[{lo[bad]:.3f}, {hi[bad]:.3f}]")
            break
    n = len(us)
    if violation is not None and violation.reason == "state" and n > 0:
        n -= 1  # the step that left the box does not count as completed
    return Rollout(
        xs=np.array(xs), T_IBs=np.array(poses), t_s=np.array(times), o_bars=np.array(o_bars).reshape(-1, NX),
        us=np.array(us).reshape(-1, NU), infos=infos, controller_ms=np.array(ctl_ms),
        image_steps=np.array(img_steps, dtype=int), images=np.array(images) if images else None,
        T_ICs=np.array(img_poses).reshape(-1, 4, 4),
        mapping_images=np.array(map_images) if map_images else None,
        mapping_T_ICs=np.array(map_poses).reshape(-1, 4, 4), mapping_t_s=np.array(map_times),
        x0=x0, wind_force_n=wind, T_BC=T_BC, camera=camera, mapping_camera=mapping_camera, steps=steps, episode_length=n, violation=violation)


def expert_controller(expert: Any) -> Controller:
    """Adapt the RTMPC expert (``control.expert.Expert``: ``reset(x_hat0)``, ``act(t, o_bar)``
    returning a step with ``.u``) to the ``controller(t, o_bar, image) -> (u, info)`` of
    :func:`fly`. The estimator starts from the first measurement, x̂_0 = ō_0; info is the
    expert's step (ExpertStep). The image is ignored: the expert localizes from ō."""

    def controller(t: int, o_bar: np.ndarray, image: np.ndarray | None) -> tuple[np.ndarray, Any]:
        if t == 0:
            expert.reset(o_bar)
        step = expert.act(t, o_bar)
        return step.u, step

    return controller
