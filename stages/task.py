"""The task demonstration τ̄ the student imitates (paper Sec. VI-A, "a new trajectory").

By default it is the demo's own flight: the expert's logged steps, with the logged frame nearest
each step at the policy resolution. ``-s task.trajectory=circle`` (T2) trains for a trajectory
nobody flew: the expert flies it in the NeRF-camera simulator (PyBullet dynamics, NeRF images),
and realdb then finds few or no real views along it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from tubenerf_flow.flow import Artifact, Context
from tubenerf_flow.flow.ranges import Range
from tubenerf_flow.timing import EPISODE_STEPS

VERSIONS = ("numpy", "opencv-python-headless", "torch", "pybullet", "osqp")
USES_DEVICE = True


@dataclass(frozen=True)
class Params:
    trajectory: Literal["demo", "lemniscate", "circle"] = "demo"
    """"demo": the demonstration's own flight; "lemniscate" (T1) or "circle" (T2): the expert
    flies that trajectory in the NeRF-camera simulator."""
    image_width: Annotated[int, Range(16, 640, step=4)] = 128
    """Width of the policy images (px, 4:3); the paper's student sees 128×96."""
    steps: Annotated[int, Range(10, EPISODE_STEPS)] = EPISODE_STEPS
    """Control steps of a simulated task (300 = the whole 30 s trajectory)."""
    noise_scale: Annotated[float, Range(0)] = 1.0
    """Sensing noise of a simulated task, as a multiple of the paper's σ (the source domain)."""
    seed: Annotated[int, Range(0)] = 0
    """Seed of a simulated task's x0 and sensing noise."""


def inputs(params: Params) -> list[str]:
    """The NeRF is needed only to fly a trajectory the demo did not."""
    return ["demo", "tube"] if params.trajectory == "demo" else ["demo", "tube", "nerf"]


def run(ctx: Context, params: Params, demo: Artifact, tube: Artifact, nerf: Artifact | None = None) -> None:
    import numpy as np

    from tubenerf_flow.npz import save_npz
    from tubenerf_flow.control.tube import TubeDesign
    from tubenerf_flow.imitation.augment import policy_images
    from tubenerf_flow.logs.mcap_io import read_demo_mcap

    design = TubeDesign.from_json(tube.json("tube.json"))
    log = read_demo_mcap(demo.path / "demo.mcap")
    if nerf is None:
        arrays = dict(images=policy_images(log, params.image_width), x_hat=log.x_hat, o_bar=log.o_bar, u=log.u,
                      x_des=log.x_des, x_bar=log.x_bar, u_bar=log.u_bar)
        name, source = log.meta.get("trajectory"), "demo"
    else:
        arrays = _fly(ctx, params, design, log, nerf)
        name, source = params.trajectory, "nerf-sim"
    arrays = {k: v.astype(np.float32) if k != "images" else v for k, v in arrays.items()}
    save_npz(ctx.out / "task.npz", T_BC=log.T_BC, **arrays)
    ctx.write_json("task.json", {"trajectory": name, "source": source, "steps": int(len(arrays["u"]))})
    ref = arrays["x_des"][:, 0, :3]
    ctx.metrics.update(trajectory=name, source=source, steps=int(len(arrays["u"])),
                       rmse_m=[round(float(v), 4) for v in np.sqrt(np.mean((arrays["x_hat"][:, :3] - ref) ** 2, axis=0))])


def _fly(ctx: Context, params: Params, design, log, nerf: Artifact) -> dict:
    """The expert flies ``params.trajectory`` in the NeRF-camera simulator; its labelled steps."""
    import torch

    from tubenerf_flow.control.errors import ControlError
    from tubenerf_flow.flow import StageError
    from tubenerf_flow.imitation.collect import TaskFlightError, fly_task

    torch.set_num_threads(2)
    ctx.log.info("flying %s for %d steps in the NeRF-camera simulator", params.trajectory, params.steps)
    try:
        d = fly_task(nerf.path, ctx.device, design, log.T_BC, params.trajectory, params.steps, params.image_width,
                     params.noise_scale, params.seed)
    except (ControlError, TaskFlightError) as e:
        raise StageError(f"task.trajectory={params.trajectory}: {e}") from None
    return {k: getattr(d, k) for k in ("images", "x_hat", "o_bar", "u", "x_des", "x_bar", "u_bar")}


def view(rec, art: Artifact) -> list:
    """The task's reference, its x̄* and x̂, and the policy image at every step."""
    import numpy as np
    import rerun as rr
    import rerun.blueprint as rrb

    from tubenerf_flow.logs.rerun_view import log_rgb

    d = np.load(art.path / "task.npz")
    rec.log("task/world/reference", rr.LineStrips3D([d["x_des"][:, 0, :3]], colors=[[120, 120, 120]]), static=True)
    for t in range(len(d["u"])):
        rec.set_time("step", sequence=t)
        rec.log("task/world/x_bar", rr.Points3D(d["x_bar"][t, :3], radii=0.05, colors=[[255, 160, 0]]))
        rec.log("task/world/x_hat", rr.Points3D(d["x_hat"][t, :3], radii=0.04, colors=[[200, 0, 200]]))
        log_rgb(rec, "task/camera/image", d["images"][t])
    return [rrb.Horizontal(rrb.Spatial3DView(origin="task/world", name=f"task: {art.metrics.get('trajectory')}"),
                           rrb.Spatial2DView(origin="task/camera", name=f"policy image ({art.metrics.get('source')})"),
                           name="task")]
