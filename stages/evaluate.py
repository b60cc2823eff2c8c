"""Fly the trained student in closed loop in the world (its camera is the "real" one) under
``noise`` and ``noise+wind``, beside the expert on the same episodes (paper Sec. VI-A): success
rate, episode length, expert gap and RMSE per method and environment, with a report.
"""

from __future__ import annotations

from dataclasses import dataclass

from tubenerf_flow.flow import Artifact, Context

VERSIONS = ("torch", "numpy", "pybullet", "osqp")
USES_DEVICE = True


@dataclass(frozen=True)
class Params:
    episodes: int = 10
    """Episodes per environment (each from its own x0, noise and wind draws)."""
    steps: int = 300
    """Control steps per episode (300 = the whole 30 s trajectory)."""
    envs: tuple[str, ...] = ("noise", "noise+wind")
    """Environments: "noise" (sensing noise) and "noise+wind" (plus a constant force from W_T)."""
    wind_weight_frac: tuple[float, ...] = (0.10, 0.19)
    """W_T: wind force range as fractions of the weight (paper: 10–19 %)."""
    noise_scale: float = 1.0
    """Sensing noise as a multiple of the paper's σ."""
    seed: int = 1000
    """Seed of the episodes (kept apart from the demonstration's seeds)."""
    untrained_baseline: bool = False
    """Also fly an untrained student of the same architecture (a sanity floor for the tests)."""

    def __post_init__(self):
        bad = [e for e in self.envs if e not in ("noise", "noise+wind")]
        if bad or not self.envs:
            raise ValueError(f"envs must be a non-empty subset of ('noise', 'noise+wind'), got {list(self.envs)}")
        if self.episodes < 1 or self.steps < 1:
            raise ValueError(f"episodes and steps must be >= 1, got {self.episodes}, {self.steps}")
        if len(self.wind_weight_frac) != 2 or not 0 <= self.wind_weight_frac[0] <= self.wind_weight_frac[1] < 1:
            raise ValueError(f"wind_weight_frac must be [lo, hi] with 0 <= lo <= hi < 1, got {list(self.wind_weight_frac)}")


def _setup(job: dict):
    """Once per worker: the world (PyBullet client, room) and the student."""
    import torch

    from tubenerf_flow.control.tube import TubeDesign
    from tubenerf_flow.policy.controller import StudentController
    from tubenerf_flow.policy.net import load_student
    from tubenerf_flow.sim import WorldSpec, open_world

    torch.set_num_threads(1)
    spec = WorldSpec.from_json(job["world"])
    ctx = open_world(spec)
    sim = ctx.__enter__()
    trained = load_student(job["student"])
    policy = StudentController(trained, job["device"])
    untrained = None
    if job["untrained"]:
        from tubenerf_flow.policy.net import untrained_like

        untrained = StudentController(untrained_like(trained), job["device"])
    return {"sim": sim, "policy": policy, "untrained": untrained, "design": TubeDesign.from_json(job["design"]),
            "ctx": ctx}


def _episode(state: dict, ep: dict) -> dict:
    import numpy as np

    from tubenerf_flow.evaluation import stage_cost, student_controller
    from tubenerf_flow.sim import fly_expert
    from tubenerf_flow.world.rollout import fly

    sim, design = state["sim"], state["design"]
    x_des = np.array(ep["x_des"])
    wind = None if ep["wind_force_n"] is None else np.array(ep["wind_force_n"])
    cam = sim.spec.policy_camera()
    ctl = student_controller(state["policy"], x_des, len(x_des) - ep["steps"] - 1)
    r = fly(sim.world, ctl, x_des, ep["steps"], np.random.default_rng(ep["seed"]), noise_scale=ep["noise_scale"],
            wind_force_n=wind, render_fn=sim.renderer(cam), T_BC=sim.spec.T_BC, state_lo=design.x.lo,
            state_hi=design.x.hi, camera=cam)
    e = fly_expert(sim, design, x_des, ep["steps"], np.random.default_rng(ep["seed"]), ep["noise_scale"], wind)
    n = min(r.episode_length, e.episode_length)
    j_s = stage_cost(r.xs[:n + 1], r.us[:n], x_des, design.q, design.r)
    j_e = stage_cost(e.xs[:n + 1], e.us[:n], x_des, design.q, design.r)
    extra = {}
    if state["untrained"] is not None:
        ctl0 = student_controller(state["untrained"], x_des, len(x_des) - ep["steps"] - 1)
        r0 = fly(sim.world, ctl0, x_des, ep["steps"], np.random.default_rng(ep["seed"]), noise_scale=ep["noise_scale"],
                 wind_force_n=wind, render_fn=sim.renderer(cam), T_BC=sim.spec.T_BC, state_lo=design.x.lo,
                 state_hi=design.x.hi, camera=cam)
        extra["untrained_episode_length"] = int(r0.episode_length)
        extra["untrained_rmse_m"] = r0.position_rmse_m(x_des).tolist()
    return {**extra, "env": ep["env"], "seed": ep["seed"], "success": bool(r.success), "episode_length": int(r.episode_length),
            "expert_success": bool(e.success), "expert_episode_length": int(e.episode_length),
            "expert_gap": (j_s - j_e) / j_e if n > 0 and j_e > 0 else float("nan"),
            "rmse_m": r.position_rmse_m(x_des).tolist(), "expert_rmse_m": e.position_rmse_m(x_des).tolist(),
            "xy": r.xs[:, :2].tolist(), "expert_xy": e.xs[:, :2].tolist(),
            "violation": r.violation.message if r.violation else ""}


def run(ctx: Context, params: Params, train: Artifact, tube: Artifact, demo: Artifact, task: Artifact) -> None:
    import numpy as np

    from tubenerf_flow.evaluation import summarize
    from tubenerf_flow.flow import StageError
    from tubenerf_flow.logs.mcap_io import builtin_world, read_demo_mcap
    from tubenerf_flow.sim import task_reference
    from tubenerf_flow.control.tube import TubeDesign
    from tubenerf_flow.world.disturbances import sample_wind_force_n

    world = builtin_world(read_demo_mcap(demo.path / "demo.mcap"))
    if world is None:
        raise StageError("evaluate flies the built-in world, but this demo is a user's flight without one; "
                         "evaluate your policy on the robot (the ONNX export is in the train artifact)")
    design = TubeDesign.from_json(tube.json("tube.json"))
    trajectory = task.json("task.json")["trajectory"]
    x_des = task_reference(design, trajectory, steps=params.steps)
    weight_n = 1.3 * 9.81
    rng = np.random.default_rng(params.seed)
    eps = []
    for env in params.envs:
        for k in range(params.episodes):
            wind = sample_wind_force_n(rng, weight_n, tuple(params.wind_weight_frac)) if env == "noise+wind" else None
            eps.append({"env": env, "seed": int(params.seed + 1000 * (env == "noise+wind") + k), "steps": params.steps,
                        "x_des": x_des.tolist(), "noise_scale": params.noise_scale,
                        "wind_force_n": None if wind is None else wind.tolist()})
    job = {"world": world, "student": str(train.path / "student.pt"), "design": tube.json("tube.json"),
           "device": ctx.device, "untrained": params.untrained_baseline}
    rows = ctx.executor.map(_episode, eps, setup=_setup, setup_args=(job,))
    results = [dict(summarize(rows, env, params.steps), method=train.metrics.get("method", "?"),
                    n_samples=train.metrics.get("n_samples"), trajectory=trajectory,
                    task_source=task.metrics.get("source")) for env in params.envs]
    ctx.write_json("episodes.json", rows)
    ctx.write_json("results.json", results)
    _report(ctx.out, results, rows, x_des, design)
    ctx.metrics["results"] = results


def _report(out, results, rows, x_des, design) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    envs = [r["env"] for r in results]
    fig, axes = plt.subplots(1, len(envs), figsize=(6 * len(envs), 4), squeeze=False)
    for ax, env in zip(axes[0], envs):
        ax.plot(x_des[:, 0], x_des[:, 1], "k--", lw=1, label="reference")
        for i, r in enumerate([r for r in rows if r["env"] == env]):
            xy = np.array(r["xy"])
            ax.plot(xy[:, 0], xy[:, 1], color="tab:green" if r["success"] else "tab:red", lw=0.8,
                    label="student" if i == 0 else None)
        ax.add_patch(plt.Rectangle(design.x.lo[:2], *(design.x.hi[:2] - design.x.lo[:2]), fill=False, color="gray"))
        ax.set(title=f"{env}: top view", xlabel="x (m)", ylabel="y (m)", aspect="equal")
        ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "rollouts.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
    ax[0].bar(envs, [r["success_rate"] * 100 for r in results], color="tab:blue")
    ax[0].set(ylabel="success rate (%)", ylim=(0, 105))
    ax[1].bar(envs, [r["episode_length_mean"] for r in results], color="tab:orange")
    ax[1].set(ylabel="mean episode length (steps)", ylim=(0, results[0]["steps"] * 1.05))
    fig.tight_layout()
    fig.savefig(out / "bars.png", dpi=110)
    plt.close(fig)
    lines = ["# Closed-loop evaluation", "", *_table(results), "", "![rollouts](rollouts.png)", "",
             "![success and episode length](bars.png)", ""]
    (out / "report.md").write_text("\n".join(lines))


def _table(results: list[dict], label: str = "") -> list[str]:
    """Markdown rows of the results (with a leading variant column when ``label`` is given)."""
    cols = ["method", "N_samples", "task", "env", "success", "episode length", "expert gap", "RMSE x/y/z (m)",
            "expert success"]
    cols = ["variant"] * bool(label) + cols
    lines = ["| " + " | ".join(cols) + " |", "|---" * len(cols) + "|"]
    for r in results:
        lines.append((f"| {label} " if label else "") +
                     f"| {r['method']} | {r.get('n_samples', '?')} | {r.get('trajectory', '?')} | {r['env']} | "
                     f"{100 * r['success_rate']:.0f} % | "
                     f"{r['episode_length_mean']:.0f} | {100 * r['expert_gap']:.1f} % | "
                     f"{' / '.join(f'{v:.2f}' for v in r['rmse_m'])} | {100 * r['expert_success_rate']:.0f} % |")
    return lines


def sweep_report(variants: list[tuple[str, Artifact]]) -> str:
    """One report of a sweep: every variant's results in one table (``run evaluate -s k=a,b``)."""
    lines = ["# Closed-loop evaluation of a sweep", ""]
    for i, (label, art) in enumerate(variants):
        rows = _table(art.metrics["results"], label or "(base)")
        lines += rows if i == 0 else rows[2:]
    lines += ["", "Per-variant reports, rollouts and plots:", ""]
    lines += [f"- {label or '(base)'}: {art.path / 'report.md'}" for label, art in variants]
    return "\n".join(lines) + "\n"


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
