"""One expert demonstration as an MCAP log: flown in the built-in world, or a user's own flight.

The output-feedback RTMPC expert and its observer fly the task in the source domain (sensing
noise, no wind by default) and log τ̄ = {(o_t, u_t, ū*_t, x̄*_t, X^des_t, x̂_t)} with the
onboard images (paper Sec. IV-B "Demonstration collection"). ``-s demo.source=FLIGHT.mcap``
imports a real flight instead (README, "Bring your own flight").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from tubenerf_flow.flow import Artifact, Context, InputFile
from tubenerf_flow.logs.contract import Ros2Mapping  # no numpy: loading a stage stays cheap
from tubenerf_flow.flow.ranges import Range
from tubenerf_flow.timing import EPISODE_STEPS

VERSIONS = ("numpy", "osqp", "pybullet", "opencv-python-headless", "mcap", "mcap-ros2-support", "zstandard")


@dataclass(frozen=True)
class Params(Ros2Mapping):
    """The ROS 2 topic and frame names of an imported flight (``ros_*``, defaulted and documented in
    ``tubenerf_flow.logs.contract.Ros2Mapping``), plus:"""

    source: InputFile = InputFile("")
    """A user's flight (MCAP following the README contract); empty: fly the built-in world."""
    trajectory: Literal["lemniscate", "circle"] = "lemniscate"
    """Trajectory flown: T1 (lemniscate, up to 3.15 m/s) or T2 (circle, up to 2 m/s), 30 s."""
    steps: Annotated[int, Range(10, EPISODE_STEPS)] = EPISODE_STEPS
    """Control steps flown at 10 Hz (300 = the whole 30 s trajectory)."""
    seed: Annotated[int, Range(0)] = 0
    """Seed of the initial state x0 ~ U(−0.1, 0.1)^8 and the sensing noise."""
    noise_scale: Annotated[float, Range(0)] = 0.05
    """Sensing noise of the demonstration's state estimator, as a multiple of the paper's σ (the
    source domain S, V_S ⊆ V_T). 0.05 (σ = 1 cm horizontally) is a motion-capture-grade estimator,
    as in the paper's real flight ("the expert localizes using a motion capture system"); the
    estimated states label the real images (realdb) and anchor the alignment, whose error is at
    least σ/√(steps) per axis. 1.0 flies the demonstration under the target's full noise."""
    wind_weight_frac: Annotated[float, Range(0, 1, "[)")] = 0.0
    """Constant wind force during the demonstration, as a fraction of the weight (0: none)."""
    image_hz: Annotated[int, Range(10, 100, step=10)] = 30
    """Onboard image rate (Hz, a multiple of the 10 Hz control rate; the paper logs about 30)."""
    image_width: Annotated[int, Range(64, 1920, step=4)] = 640
    """Mapping-frame width (px, 4:3)."""
    jpeg_quality: Annotated[int, Range(1, 100)] = 95
    """JPEG quality of the logged images."""
    scene_seed: Annotated[int, Range(0)] = 0
    """Seed of the procedural room."""
    textured: bool = True
    """False: the room in flat colours (COLMAP must then refuse it); the glyph room's only."""
    scene: Literal["glyphs", "office"] = "glyphs"
    """The built-in room: "glyphs" (random marks edge to edge, a best case for SIFT) or "office" (painted
    walls, a repeated plank floor, furniture and pictures from pybullet_data); both seeded by scene_seed."""
    min_images: Annotated[int, Range(1)] = 10
    """Importing a flight: fewest camera images accepted, counted after dropping those outside the poses."""
    min_steps: Annotated[int, Range(2)] = 10
    """Importing a flight: fewest expert steps accepted."""
    step_dt_rel_tol: Annotated[float, Range(0, 1, "()")] = 0.1
    """Importing a flight: largest relative difference between its median expert period and the tube's T_s."""
    images_outside_poses: Literal["drop", "refuse"] = "drop"
    """Importing a flight: images captured before the first or after the last pose (estimator, and
    ground truth where logged) are dropped (counted in the log and metrics), or refuse the file."""
    def __post_init__(self):
        if self.scene != "glyphs" and not self.textured:
            raise ValueError(f"textured=false is the glyph room's (its flat-colour twin); scene={self.scene} has none")


def run(ctx: Context, params: Params, tube: Artifact) -> None:
    import numpy as np

    from tubenerf_flow.control.tube import TubeDesign
    from tubenerf_flow.flow import StageError
    from tubenerf_flow.imitation.demonstration import (DemonstrationError, fly_demonstration, import_demonstration,
                                                       write_demonstration)
    from tubenerf_flow.imitation.world_sim import WorldSpec

    design = TubeDesign.from_json(tube.json("tube.json"))
    try:
        if params.source:
            log, report = import_demonstration(params.source, read_config(params, design.ts_s), ros2_mapping(params), ctx.log)
            ctx.metrics.update(images_dropped=report.images_dropped, crc_unprotected=report.crc.unprotected())
        else:
            spec = WorldSpec(scene_seed=params.scene_seed, textured=params.textured, map_width=params.image_width,
                             scene=params.scene)
            log = fly_demonstration(design, spec, params.trajectory, params.steps, params.seed, params.noise_scale,
                                    params.wind_weight_frac, params.image_hz // 10, params.jpeg_quality,
                                    ctx.executor, ctx.log)
    except DemonstrationError as e:
        raise StageError(str(e)) from None
    write_demonstration(ctx.out / "demo.mcap", log, imported=bool(params.source))
    ref = log.x_des[:, 0, :3]
    pos = log.x_true[:, :3] if log.x_true is not None else log.x_hat[:, :3]
    inside = design.x.contains(log.x_true) if log.x_true is not None else np.ones(log.n_steps, bool)
    ctx.metrics.update(
        rmse_m=[round(float(v), 4) for v in np.sqrt(np.mean((pos - ref) ** 2, axis=0))],
        violations=int(np.sum(~inside)), steps=int(log.n_steps), images=int(log.n_images),
        source="mcap" if params.source else "world",
    )
    if log.solve_ms is not None:
        ctx.metrics["mpc_ms_mean"] = round(float(np.mean(log.solve_ms)), 4)


IMPORT_LIMITS = ("min_images", "min_steps", "step_dt_rel_tol", "images_outside_poses")
"""The parameters that, with the ``ros_*`` names, decide whether an imported flight is accepted."""


def read_config(params: Params, step_dt_s: float):
    """How an imported flight is judged, from the parameters (``inspect`` judges it the same way)."""
    import shlex
    from dataclasses import fields

    from tubenerf_flow.logs.contract import DemoReadConfig

    keys = [*IMPORT_LIMITS, *(f.name for f in fields(Ros2Mapping))]
    changed = [k for k in keys if getattr(params, k) != getattr(Params, k)]  # what `inspect FILE` must be told
    return DemoReadConfig(**{k: getattr(params, k) for k in IMPORT_LIMITS}, step_dt_s=step_dt_s, fix_prefix="-s demo.",
                          inspect_args="".join(f" -s {shlex.quote(f'demo.{k}={getattr(params, k)}')}" for k in changed))


def preflight(params: Params, path: str | None = None):
    """Before any stage runs, an imported flight (``params.source``) gets the verdict ``inspect`` gives,
    from the same code with the same limits (``read_config``, ``ros2_mapping``): an unusable one is
    refused (``ValueError``: its first problem, as ``inspect`` words it). With ``path``
    (``tubenerf-flow inspect PATH``), that file's report is returned whatever it says."""
    target = path or params.source
    if not target:
        return None
    from tubenerf_flow.control.model import MultirotorModel
    from tubenerf_flow.logs.inspect import inspect_flight

    config = read_config(params, MultirotorModel.ts_s)
    report = inspect_flight(target, config, ros2_mapping(params))
    if path is None and not report.usable:
        import shlex

        more = len(report.problems) - 1
        extra = f" ({more} more: tubenerf-flow inspect {shlex.quote(target)}{config.inspect_args} lists them all)" if more else ""
        raise ValueError(f"demo.source = {target}: {report.problems[0].line()}{extra}")
    return report


def ros2_mapping(params: Params):
    """The topic and frame names of a ROS 2 flight: the ``ros_*`` parameters (also used by ``inspect``)."""
    from dataclasses import fields

    return Ros2Mapping(**{f.name: getattr(params, f.name) for f in fields(Ros2Mapping)})


def view(rec, art: Artifact) -> list:
    """Onboard images over time, the 3D trajectory against the reference, the tube boxes
    around x̄*, and the controller scalars, on the ``step`` timeline."""
    import numpy as np
    import rerun as rr
    import rerun.blueprint as rrb

    from tubenerf_flow.logs.mcap_io import builtin_world, read_demo_mcap
    from tubenerf_flow.logs.rerun_view import log_jpeg

    log = read_demo_mcap(art.path / "demo.mcap")
    z = np.array(log.meta["tube_z"]) if builtin_world(log) is not None and "tube_z" in log.meta else None
    rec.log("demo/world/reference", rr.LineStrips3D([log.x_des[:, 0, :3]], colors=[[120, 120, 120]]), static=True)
    truth = log.x_true if log.x_true is not None else log.x_hat
    rec.log("demo/world/flown", rr.LineStrips3D([truth[:, :3]], colors=[[0, 160, 255]]), static=True)
    step_img = log.step_image_indices()
    for t in range(log.n_steps):
        rec.set_time("step", sequence=t)
        log_jpeg(rec, "demo/camera/image", log.images_jpeg[step_img[t]])
        rec.log("demo/world/x_bar", rr.Points3D(log.x_bar[t, :3], radii=0.05, colors=[[255, 160, 0]]))
        rec.log("demo/world/x_hat", rr.Points3D(log.x_hat[t, :3], radii=0.04, colors=[[200, 0, 200]]))
        if z is not None:
            rec.log("demo/world/tube", rr.Boxes3D(centers=log.x_bar[t, :3] + (z[0, :3] + z[1, :3]) / 2,
                                                  half_sizes=(z[1, :3] - z[0, :3]) / 2, colors=[[255, 160, 0]]))
        for k, name in enumerate(("roll_cmd", "pitch_cmd", "thrust")):
            rec.log(f"demo/controller/u/{name}", rr.Scalars(float(log.u[t, k])))
        if log.solve_ms is not None:
            rec.log("demo/controller/solve_ms", rr.Scalars(float(log.solve_ms[t])))
    return [rrb.Horizontal(rrb.Spatial3DView(origin="demo/world", name="trajectory, x̄* and tube"),
                           rrb.Vertical(rrb.Spatial2DView(origin="demo/camera", name="onboard camera"),
                                        rrb.TimeSeriesView(origin="demo/controller", name="controller")),
                           name="demo")]
