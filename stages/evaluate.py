"""Fly the trained student in closed loop under ``noise`` and ``noise+wind``, beside the expert on
the same episodes (paper Sec. VI-A): success rate, episode length, expert gap and RMSE per method
and environment, with a report.

Two cameras give the student its images (``camera``):

- ``world``: the built-in world's own camera (the "real" one: PyBullet renders the room);
- ``nerf``: the paper's numerical study, PyBullet dynamics with the onboard images rendered from
  the fitted NeRF at the policy resolution. It needs no built-in world, so it is how a user's own
  flight is evaluated. The report says, per episode, the share of frames flown farther than
  ``far_m`` from every NeRF training view (where the simulator's images are extrapolated).

``auto`` (the default) is ``world`` on the built-in world and ``nerf`` on a user's flight (``demo.source``);
``-s evaluate.camera=world,nerf`` is a sweep whose table gives both and their difference.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from tubenerf_flow.flow import Artifact, Context
from tubenerf_flow.flow.ranges import Range
from tubenerf_flow.timing import EPISODE_STEPS
from tubenerf_flow.imitation.methods import ENVS, WIND_WEIGHT_FRAC, check_envs

VERSIONS = ("torch", "numpy", "pybullet", "osqp")
USES_DEVICE = True


@dataclass(frozen=True)
class Params:
    episodes: Annotated[int, Range(1)] = 10
    """Episodes per environment (each from its own x0, noise and wind draws)."""
    steps: Annotated[int, Range(1, EPISODE_STEPS)] = EPISODE_STEPS
    """Control steps per episode (300 = the whole 30 s trajectory)."""
    envs: tuple[str, ...] = ENVS
    """Environments: "noise" (sensing noise) and "noise+wind" (plus a constant force from W_T)."""
    wind_weight_frac: Annotated[tuple[float, ...], Range(0, 1, "[)", n=2)] = WIND_WEIGHT_FRAC
    """W_T: wind force range as fractions of the weight (paper: 10–19 %)."""
    noise_scale: Annotated[float, Range(0)] = 1.0
    """Sensing noise as a multiple of the paper's σ."""
    seed: Annotated[int, Range(0)] = 1000
    """Seed of the episodes (kept apart from the demonstration's seeds)."""
    untrained_baseline: bool = False
    """Also fly an untrained student of the same architecture (a sanity floor for the tests)."""
    camera: Literal["auto", "world", "nerf"] = "auto"
    """The student's images: "world" (the built-in world's camera), "nerf" (rendered from the fitted
    NeRF, the paper's numerical study; the only one for a user's flight), "auto" (world on the
    built-in world, nerf on a user's flight: demo.source set)."""
    far_m: Annotated[float, Range(0, ends="(]")] = 0.3
    """NeRF camera: a frame is "far" when its camera centre is farther than this from every NeRF
    training view; the report gives the share of far frames per episode."""
    nerf_supersample: Annotated[int, Range(1, 8)] = 1
    """NeRF camera: render at this multiple of the policy resolution and area-average down (as render.supersample)."""

    def __post_init__(self):
        check_envs(self.envs, "envs")
        if self.wind_weight_frac[0] > self.wind_weight_frac[1]:
            raise ValueError(f"wind_weight_frac must be [lo, hi] with lo <= hi, got {list(self.wind_weight_frac)}")


def camera(params: Params, selection: dict) -> str:
    """The camera a variant flies: ``auto`` is the NeRF's for a user's flight (``demo.source`` set)."""
    if params.camera != "auto":
        return params.camera
    return "nerf" if getattr(selection.get("demo"), "source", "") else "world"


def check(selection: dict) -> None:
    """The world camera needs the built-in world, which a user's flight does not have."""
    if camera(selection["evaluate"], selection) == "world" and selection["demo"].source:
        raise ValueError(f"evaluate.camera = world flies the built-in world's camera, but demo.source = "
                         f"{selection['demo'].source} is a user's flight without one: use -s evaluate.camera=nerf "
                         "(the default, auto, picks it for a user's flight)")


def inputs(params: Params, selection: dict) -> list[str]:
    """The NeRF (and the aligned training views) only where the student sees NeRF images."""
    base = ["train", "tube", "demo", "task"]
    return [*base, "nerf", "align"] if camera(params, selection) == "nerf" else base


def run(ctx: Context, params: Params, train: Artifact, tube: Artifact, demo: Artifact, task: Artifact,
        nerf: Artifact | None = None, align: Artifact | None = None) -> None:
    import numpy as np

    from tubenerf_flow.control.tube import TubeDesign
    from tubenerf_flow.flow import StageError
    from tubenerf_flow.imitation.evaluation import (EpisodeWorker, episode, evaluation_reference, plan_episodes,
                                                    summarize, training_views)
    from tubenerf_flow.imitation.plots import evaluation_report
    from tubenerf_flow.logs.mcap_io import builtin_world, read_demo_mcap

    log = read_demo_mcap(demo.path / "demo.mcap")
    world = builtin_world(log)
    camera = "nerf" if nerf is not None else "world"  # what inputs() chose
    if camera == "world" and world is None:
        raise StageError("evaluate.camera=world flies the built-in world's camera, but this demo is a user's flight "
                         "without one: use -s evaluate.camera=nerf")
    design = TubeDesign.from_json(tube.json("tube.json"))
    trajectory = task.json("task.json")["trajectory"]
    x_des, steps = evaluation_reference(design, trajectory, np.load(task.path / "task.npz")["x_des"], params.steps)
    eps = plan_episodes(params.envs, params.episodes, steps, x_des, params.noise_scale,
                        tuple(params.wind_weight_frac), params.seed)
    job = {"camera": camera, "world": world, "student": str(train.path / "student.pt"), "design": tube.json("tube.json"),
           "device": ctx.device, "untrained": params.untrained_baseline}
    if camera == "nerf":
        job.update(nerf=str(nerf.path), T_BC=log.T_BC.tolist(), supersample=params.nerf_supersample, far_m=params.far_m,
                   views_xyz=training_views(align.json("align.json"), nerf.params["holdout_every"]).tolist())
    ctx.log.info("%d episodes of %d steps in the %s camera", len(eps), steps, camera)
    rows = ctx.executor.map(episode, eps, setup=EpisodeWorker, setup_args=(job,))
    nerf_scores = {k: nerf.metrics[k] for k in ("psnr_holdout_db", "psnr_tube_db") if k in nerf.metrics} \
        if camera == "nerf" else {}
    results = [dict(summarize(rows, env, steps), camera=camera, method=train.metrics.get("method", "?"),
                    n_samples=train.metrics.get("n_samples"), trajectory=trajectory,
                    task_source=task.metrics.get("source"), **nerf_scores) for env in params.envs]
    ctx.write_json("episodes.json", rows)
    ctx.write_json("results.json", results)
    evaluation_report(ctx.out, results, rows, x_des, design)
    ctx.metrics["results"] = results


def summary(variants: list[tuple[str, Artifact]]) -> dict:
    """The results table a run prints: a row per variant and environment, and for a sweep over
    ``evaluate.camera`` the NeRF camera's difference from the world camera's."""
    from tubenerf_flow.imitation.plots import camera_differences, result_rows

    rows = [row for label, art in variants for row in result_rows(art.metrics["results"], label)]
    rows += camera_differences([(label, art.metrics["results"]) for label, art in variants])
    return {"rows": rows, "reports": [str(art.path / "report.md") for _, art in variants]}


def sweep_report(variants: list[tuple[str, Artifact]]) -> str:
    """One report of a sweep: every variant's results in one table (``run evaluate -s k=a,b``)."""
    from tubenerf_flow.imitation.plots import sweep_table

    return sweep_table([(label, art.metrics["results"], art.path) for label, art in variants])


def view(rec, art: Artifact) -> list:
    """The rollouts per environment (top view, student against expert) and the per-episode errors."""
    import numpy as np
    import rerun as rr
    import rerun.blueprint as rrb

    rows = art.json("episodes.json")
    for i, r in enumerate(rows):
        base = f"evaluate/{r['env'].replace('+', '_')}/episode{i:02d}"
        xy = np.array(r["xy"])
        rec.log(f"{base}/student", rr.LineStrips2D([xy], colors=[[0, 170, 0] if r["success"] else [220, 0, 0]]),
                static=True)
        rec.log(f"{base}/expert", rr.LineStrips2D([np.array(r["expert_xy"])], colors=[[120, 120, 120]]), static=True)
        rec.set_time("episode", sequence=i)
        rec.log(f"evaluate/errors/{r['env'].replace('+', '_')}/rmse_xy_m", rr.Scalars(float(np.hypot(*r["rmse_m"][:2]))))
    envs = sorted({r["env"].replace("+", "_") for r in rows})
    return [rrb.Horizontal(*[rrb.Spatial2DView(origin=f"evaluate/{e}", name=f"{e}: top view") for e in envs],
                           rrb.TimeSeriesView(origin="evaluate/errors", name="errors per episode"), name="evaluate")]
