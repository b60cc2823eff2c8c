"""Fly the trained student in closed loop in the world (its camera is the "real" one) under
``noise`` and ``noise+wind``, beside the expert on the same episodes (paper Sec. VI-A): success
rate, episode length, expert gap and RMSE per method and environment, with a report.
"""

from __future__ import annotations

from dataclasses import dataclass

from tubenerf_flow.flow import Artifact, Context
from tubenerf_flow.imitation.methods import ENVS, WIND_WEIGHT_FRAC, check_envs

VERSIONS = ("torch", "numpy", "pybullet", "osqp")
USES_DEVICE = True


@dataclass(frozen=True)
class Params:
    episodes: int = 10
    """Episodes per environment (each from its own x0, noise and wind draws)."""
    steps: int = 300
    """Control steps per episode (300 = the whole 30 s trajectory)."""
    envs: tuple[str, ...] = ENVS
    """Environments: "noise" (sensing noise) and "noise+wind" (plus a constant force from W_T)."""
    wind_weight_frac: tuple[float, ...] = WIND_WEIGHT_FRAC
    """W_T: wind force range as fractions of the weight (paper: 10–19 %)."""
    noise_scale: float = 1.0
    """Sensing noise as a multiple of the paper's σ."""
    seed: int = 1000
    """Seed of the episodes (kept apart from the demonstration's seeds)."""
    untrained_baseline: bool = False
    """Also fly an untrained student of the same architecture (a sanity floor for the tests)."""

    def __post_init__(self):
        check_envs(self.envs, "envs")
        if self.episodes < 1 or not 1 <= self.steps <= 300:
            raise ValueError(f"episodes >= 1 and steps in [1, 300] required, got {self.episodes}, {self.steps}")
        if self.noise_scale < 0 or self.seed < 0:
            raise ValueError(f"noise_scale and seed must be >= 0, got {self.noise_scale}, {self.seed}")
        if len(self.wind_weight_frac) != 2 or not 0 <= self.wind_weight_frac[0] <= self.wind_weight_frac[1] < 1:
            raise ValueError(f"wind_weight_frac must be [lo, hi] with 0 <= lo <= hi < 1, got {list(self.wind_weight_frac)}")


def run(ctx: Context, params: Params, train: Artifact, tube: Artifact, demo: Artifact, task: Artifact) -> None:
    from tubenerf_flow.control.tube import TubeDesign
    from tubenerf_flow.flow import StageError
    from tubenerf_flow.imitation.evaluation import EpisodeWorker, episode, plan_episodes, summarize
    from tubenerf_flow.imitation.plots import evaluation_report
    from tubenerf_flow.imitation.world_sim import task_reference
    from tubenerf_flow.logs.mcap_io import builtin_world, read_demo_mcap

    world = builtin_world(read_demo_mcap(demo.path / "demo.mcap"))
    if world is None:
        raise StageError("evaluate flies the built-in world, but this demo is a user's flight without one; "
                         "evaluate your policy on the robot (the ONNX export is in the train artifact)")
    design = TubeDesign.from_json(tube.json("tube.json"))
    trajectory = task.json("task.json")["trajectory"]
    x_des = task_reference(design, trajectory, steps=params.steps)
    eps = plan_episodes(params.envs, params.episodes, params.steps, x_des, params.noise_scale,
                        tuple(params.wind_weight_frac), params.seed)
    job = {"world": world, "student": str(train.path / "student.pt"), "design": tube.json("tube.json"),
           "device": ctx.device, "untrained": params.untrained_baseline}
    rows = ctx.executor.map(episode, eps, setup=EpisodeWorker, setup_args=(job,))
    results = [dict(summarize(rows, env, params.steps), method=train.metrics.get("method", "?"),
                    n_samples=train.metrics.get("n_samples"), trajectory=trajectory,
                    task_source=task.metrics.get("source")) for env in params.envs]
    ctx.write_json("episodes.json", rows)
    ctx.write_json("results.json", results)
    evaluation_report(ctx.out, results, rows, x_des, design)
    ctx.metrics["results"] = results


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
