"""The built-in world as one unit: scene, multirotor, cameras, and the expert flying in it.

Joins :mod:`tubenerf_flow.control` and :mod:`tubenerf_flow.world` for the stages that fly
(demo, the task demonstration, DAgger, evaluation). A :class:`WorldSpec` is plain JSON and
travels with the demo artifact, so every later stage rebuilds exactly the same world.
"""

from __future__ import annotations

import contextlib
from dataclasses import asdict, dataclass
from typing import Iterator

import numpy as np

from tubenerf_flow.camera import Camera
from tubenerf_flow.frames import camera_extrinsic
from tubenerf_flow.timing import HORIZON, TS_S


SCENES = ("glyphs", "office")
"""The built-in rooms, by name."""


@dataclass(frozen=True)
class WorldSpec:
    scene_seed: int = 0
    """Seed of the procedural room (geometry and textures)."""
    textured: bool = True
    """False gives the same room in flat colours (structure from motion must fail on it)."""
    hfov_deg: float = 90.0
    """Horizontal field of view of the onboard camera."""
    k1: float = -0.05
    """Radial distortion of the onboard camera (OpenCV k1)."""
    tilt_deg: float = 45.0
    """Camera tilt below the horizon."""
    map_width: int = 640
    """Mapping-frame width (px); the height follows 4:3."""
    policy_width: int = 128
    """Policy-image width (px); the height follows 4:3."""
    scene: str = "glyphs"
    """The room: "glyphs" (:mod:`tubenerf_flow.world.scene`, textured edge to edge) or "office"
    (:mod:`tubenerf_flow.world.office`: painted walls, a plank floor, furniture)."""

    def __post_init__(self) -> None:
        from tubenerf_flow.world.errors import WorldConfigError

        if self.scene not in SCENES:
            raise WorldConfigError(f"WorldSpec.scene must be one of {', '.join(SCENES)}, got {self.scene!r}")
        if self.scene != "glyphs" and not self.textured:
            raise WorldConfigError(f"WorldSpec: textured=False is the glyph room's (its flat-colour twin); "
                                   f"the {self.scene} room has no such twin")

    def mapping_camera(self) -> Camera:
        from tubenerf_flow.world.renderer import default_camera

        return default_camera(self.map_width, self.map_width * 3 // 4, self.hfov_deg, (self.k1, 0.0, 0.0, 0.0))

    def policy_camera(self) -> Camera:
        return self.mapping_camera().scaled(self.policy_width, self.policy_width * 3 // 4)

    @property
    def T_BC(self) -> np.ndarray:
        return camera_extrinsic(self.tilt_deg)

    def to_json(self) -> dict:
        """The spec as plain JSON; ``scene`` only where it is not the glyph room, so that room's JSON (in
        every demo artifact written before the field existed) is unchanged."""
        d = asdict(self)
        if d["scene"] == "glyphs":
            del d["scene"]
        return d

    @classmethod
    def from_json(cls, d: dict) -> "WorldSpec":
        return cls(**d)


@dataclass
class SimWorld:
    spec: WorldSpec
    client: int | None
    """The PyBullet client of the room, which the cameras render (None: no room)."""
    world: object
    """The multirotor, in a client of its own (``world.client``): a physics step then walks one body
    instead of the room's 237, and leaves the controller's caches alone (issue 20)."""
    scene: object

    def renderer(self, camera: Camera):
        """``render_fn(T_IC) -> (H, W, 3) uint8`` through the world's camera."""
        from tubenerf_flow.world.errors import WorldConfigError
        from tubenerf_flow.world.renderer import pybullet_render_fn

        if self.client is None:
            raise WorldConfigError("this world was opened without its room (open_world(..., room=False)): nothing to render")
        return pybullet_render_fn(self.client, camera)


@contextlib.contextmanager
def open_scene(spec: WorldSpec) -> Iterator[tuple[int, object]]:
    """A PyBullet DIRECT client with the room only, ``(client, scene)``; disconnected on exit."""
    import pybullet as p

    from tubenerf_flow.world.scene import SceneConfig, build_scene

    client = p.connect(p.DIRECT)
    try:
        if spec.scene == "office":
            from tubenerf_flow.world.office import OfficeConfig, build_office

            yield client, build_office(client, OfficeConfig(seed=spec.scene_seed))
        else:
            yield client, build_scene(client, SceneConfig(seed=spec.scene_seed, textured=spec.textured))
    finally:
        p.disconnect(client)


@contextlib.contextmanager
def open_world(spec: WorldSpec, room: bool = True) -> Iterator[SimWorld]:
    """The room (:func:`open_scene`) and the multirotor in a second DIRECT client; both disconnected on exit.
    The vehicle has no collision or visual shape, so the room never acted on it: the two clients fly
    exactly as one did. ``room=False``: the multirotor only (``client`` and ``scene`` None), for a
    flight that renders nothing."""
    import pybullet as p

    from tubenerf_flow.world.multirotor import World
    from tubenerf_flow.world.params import MultirotorParams

    with open_scene(spec) if room else contextlib.nullcontext((None, None)) as (client, scene):
        physics = p.connect(p.DIRECT)
        try:
            yield SimWorld(spec, client, World(MultirotorParams(), physics), scene)
        finally:
            p.disconnect(physics)


def task_reference(design, trajectory: str, horizon: int = HORIZON, steps: int | None = None) -> np.ndarray:
    """The reference x_des (T+N+1, 8) for a named trajectory, checked inside X̄ (raises
    ``ReferenceOutsideError`` otherwise), optionally cut to ``steps`` control steps."""
    from tubenerf_flow.control.trajectories import extend_reference, reference

    x_des = reference(trajectory, design.x_bar)
    if steps is not None:
        x_des = x_des[: steps + 1]
    return extend_reference(x_des, horizon)


def fly_expert(sim: SimWorld, design, x_des: np.ndarray, steps: int, rng: np.random.Generator,
               noise_scale: float = 1.0, wind_force_n: np.ndarray | None = None, mapping_per_step: int = 0,
               render: bool = True):
    """The output-feedback RTMPC expert flying ``steps`` steps in the world; returns the Rollout.

    Mapping frames (``mapping_per_step`` per 0.1 s step, 3 = 30 Hz) are rendered at the
    mapping resolution; ``render=False`` records only their poses and times (the caller renders
    them after the flight). An infeasible QP or a state outside X ends the episode (recorded).
    """
    from tubenerf_flow.control.errors import InfeasibleMPCError
    from tubenerf_flow.control.expert import Expert
    from tubenerf_flow.world.rollout import expert_controller, fly

    cam = sim.spec.mapping_camera()
    return fly(sim.world, expert_controller(Expert(design, x_des)), x_des, steps, rng, noise_scale=noise_scale,
               wind_force_n=wind_force_n, T_BC=sim.spec.T_BC, state_lo=design.x.lo, state_hi=design.x.hi,
               mapping_fn=sim.renderer(cam) if mapping_per_step and render else None,
               mapping_per_step=max(1, mapping_per_step), mapping_camera=cam, stop_on=(InfeasibleMPCError,),
               mapping_poses_only=bool(mapping_per_step) and not render)


def _grid(t) -> np.ndarray:
    """Times (s) on the log's nanosecond grid."""
    return np.round(np.asarray(t, dtype=float) * 1e9) / 1e9


def step_times(n: int) -> np.ndarray:
    """The log's times of n control steps, 0 … (n − 1) Ts (s)."""
    return _grid(np.arange(n) * TS_S)


def logged_frames(rollout) -> np.ndarray:
    """(M,) bool: the mapping frames a demonstration logs, those within the span of its poses,
    0 … (L − 1) Ts (a frame after the last step would have no pose)."""
    t, img_t = step_times(rollout.episode_length), _grid(rollout.mapping_t_s)
    if not len(t):
        return np.zeros(img_t.shape, bool)
    return (img_t >= t[0]) & (img_t <= t[-1])


def demo_log(rollout, spec: WorldSpec, meta: dict, jpeg_quality: int = 95, images_jpeg: list[bytes] | None = None):
    """The paper's demonstration τ̄ of an expert Rollout as a :class:`DemoLog` (times on the ns grid),
    with the :func:`logged_frames` as images: ``images_jpeg`` where they were rendered after the flight,
    else the Rollout's own mapping images encoded at ``jpeg_quality``."""
    from tubenerf_flow.frames import T_IB
    from tubenerf_flow.logs.demo_log import DemoLog, encode_jpeg

    n = rollout.episode_length
    steps = rollout.infos[:n]
    step_t = step_times(n)
    x_hat = np.array([s.x_hat for s in steps]).reshape(-1, 8)
    keep = logged_frames(rollout)
    if images_jpeg is None:
        images = rollout.mapping_images if rollout.mapping_images is not None else np.zeros((0, 1, 1, 3), np.uint8)
        images_jpeg = [encode_jpeg(im, jpeg_quality) for im in images[keep]]
    if len(images_jpeg) != int(keep.sum()):
        raise ValueError(f"demo_log: {len(images_jpeg)} images for the {int(keep.sum())} logged mapping frames")
    return DemoLog(
        camera=spec.mapping_camera(), T_BC=spec.T_BC,
        image_t_s=_grid(rollout.mapping_t_s)[keep], images_jpeg=list(images_jpeg),
        est_t_s=step_t, est_T_IB=np.array([T_IB(x) for x in x_hat]).reshape(-1, 4, 4),
        gt_t_s=step_t, gt_T_IB=rollout.T_IBs[:n],
        step_t_s=step_t, o_bar=rollout.o_bars[:n], u=rollout.us[:n],
        u_bar=np.array([s.u_bar for s in steps]).reshape(-1, 3), x_bar=np.array([s.x_bar for s in steps]).reshape(-1, 8),
        x_des=np.array([s.x_des_horizon for s in steps]), x_hat=x_hat, x_true=rollout.xs[:n],
        solve_ms=np.array([s.solve_ms for s in steps]), meta=meta,
    )
