"""The RTMPC expert on the linear closed loop: tube design, QP solve times, solver agreement.

One 300-step closed loop (the hover-linearized model, sensing noise v ~ N(0, σ) with the
paper's 3σ, wind redrawn every step at 10–19 % of the weight by default) is driven by the
OSQP expert (c). At every step the same QP (same x̂_t, same reference window) is also solved by
CVXPY rebuilt from scratch (a) and by CVXPY with DPP parameters (b). Prints mean, sd, min and
max ms of each, the ratios (a)/(c) and (b)/(c), and the largest relative difference of the first
input ū*_0 (and of the applied ancillary input u_t) of (c) against (a) over all steps (‖u‖
floored at 0.01 in the denominator) and the largest absolute difference, beside the
closed loop's tracking RMSE and tube containment. (c) is timed in a first pass by itself and
again interleaved with (a) and (b), whose calls evict its caches; the ratios use the first pass.
The paper reports 30.3 ms for CVXPY/OSQP.

    python benchmarks/expert.py [--steps 300] [--trajectory T1] [--wind iid|none] [--json]

``main()`` runs a list of sections, each ``section(args, ctx) -> dict`` returning its results;
add a section (e.g. the PyBullet robustness table) by appending it to ``SECTIONS``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tubenerf_flow.control.expert import Expert, ExpertStep  # noqa: E402
from tubenerf_flow.control.rtmpc import CvxpyRTMPC, MPCConfig, ancillary  # noqa: E402
from tubenerf_flow.control.simulate import rollout, sample_wind_ms2  # noqa: E402
from tubenerf_flow.control.trajectories import extend_reference, reference  # noqa: E402
from tubenerf_flow.control.tube import TubeConfig, design_tube  # noqa: E402

Section = Callable[[argparse.Namespace, dict], dict]
REL_FLOOR = 1e-2
"""Floor of ‖u‖ in relative differences (rad, m/s²): near hover ‖ū*_0‖ falls to 1e-5 and a
1e-6 absolute difference would read as a large relative one."""


def stats_ms(xs: list[float]) -> dict:
    a = np.asarray(xs)
    return {"mean": float(a.mean()), "sd": float(a.std()), "median": float(np.median(a)), "min": float(a.min()),
            "max": float(a.max()), "n": int(a.size)}


def tube_section(args: argparse.Namespace, ctx: dict) -> dict:
    """Design the tube (Monte Carlo) and report its size."""
    cfg = TubeConfig(mc_trajectories=args.mc_trajectories, seed=args.seed)
    t0 = time.perf_counter()
    design = design_tube(cfg)
    ctx["design"] = design
    return {
        "design_s": time.perf_counter() - t0,
        "mc_samples": design.n_samples,
        "z_half_width": design.z.half_width.round(4).tolist(),
        "x_bar": design.x_bar.to_json(),
        "u_bar": design.u_bar.to_json(),
    }


def timing_section(args: argparse.Namespace, ctx: dict) -> dict:
    """Closed loop with (c) OSQP; (a) CVXPY rebuilt and (b) CVXPY DPP solve each step's QP too."""
    design = ctx["design"]
    n = MPCConfig().horizon
    ref = reference(args.trajectory, x_bar=design.x_bar)
    steps = min(args.steps, ref.shape[0] - 1)
    x_des = extend_reference(ref, n)
    rebuilt = CvxpyRTMPC(design, n, parametric=False, solver=args.cvxpy_solver)
    dpp = CvxpyRTMPC(design, n, parametric=True, solver=args.cvxpy_solver)
    ms: dict[str, list[float]] = {"a_cvxpy_rebuilt": [], "b_cvxpy_dpp": [], "c_osqp": []}
    rel_ubar, rel_u, abs_ubar = [], [], []

    def compare(t: int, x_next: np.ndarray, step: ExpertStep) -> None:
        ms["c_osqp"].append(step.solve_ms)
        sol_a = rebuilt.solve(step.x_hat, step.x_des_horizon, step=t)
        sol_b = dpp.solve(step.x_hat, step.x_des_horizon, step=t)
        ms["a_cvxpy_rebuilt"].append(sol_a.solve_ms)
        ms["b_cvxpy_dpp"].append(sol_b.solve_ms)
        d_ubar = step.u_bar - sol_a.u_bar[0]
        abs_ubar.append(float(np.abs(d_ubar).max()))
        rel_ubar.append(float(np.linalg.norm(d_ubar) / max(np.linalg.norm(sol_a.u_bar[0]), REL_FLOOR)))
        u_a = ancillary(design, sol_a.u_bar[0], sol_a.x_bar[0], step.x_hat)
        rel_u.append(float(np.linalg.norm(step.u - u_a) / max(np.linalg.norm(u_a), REL_FLOOR)))

    def closed_loop(on_step: Callable | None):
        rng = np.random.default_rng(args.seed)
        wind = None if args.wind == "none" else sample_wind_ms2(rng, steps, frac_range=(0.10, 0.19), mode="iid")
        x0 = ref[0] + rng.uniform(-0.1, 0.1, 8)
        return rollout(Expert(design, x_des), x0, rng, wind_ms2=wind, n_steps=steps, on_step=on_step)

    alone = closed_loop(None)  # OSQP by itself: caches stay warm between steps
    log = closed_loop(compare)  # the same loop (same seed, deterministic OSQP), all three solvers per step
    err = log.x[:-1, :3] - ref[:steps, :3]
    timing = {k: stats_ms(v) for k, v in ms.items()}
    timing["c_osqp_interleaved"] = timing.pop("c_osqp")
    timing["c_osqp"] = stats_ms(list(alone.solve_ms))
    c = timing["c_osqp"]["mean"]
    return {
        "steps": steps,
        "trajectory": args.trajectory,
        "wind": args.wind,
        "cvxpy_solver": args.cvxpy_solver,
        "ms": timing,
        "ratio_a_over_c": timing["a_cvxpy_rebuilt"]["mean"] / c,
        "ratio_b_over_c": timing["b_cvxpy_dpp"]["mean"] / c,
        "max_rel_diff_u_bar0_c_vs_a": max(rel_ubar),
        "max_rel_diff_u_c_vs_a": max(rel_u),
        "max_abs_diff_u_bar0_c_vs_a": max(abs_ubar),
        "rel_floor": REL_FLOOR,
        "rmse_pos_m": float(np.sqrt(np.mean(np.sum(err**2, axis=1)))),
        "in_tube_frac": float(np.mean(design.z.contains(log.x[:-1] - log.x_bar))),
        "in_x_frac": float(np.mean(design.x.contains(log.x))),
        "load_avg_1min": os.getloadavg()[0],
    }


# Sections run in order; each adds one entry to the JSON report. The world engineer appends
# ``robustness`` (the PyBullet robustness table: success and RMSE per environment) here.
SECTIONS: list[tuple[str, Section]] = [("tube", tube_section), ("timing", timing_section)]


def print_report(report: dict) -> None:
    tube, tim = report["tube"], report["timing"]
    print(f"tube: {tube['mc_samples']} Monte-Carlo samples in {tube['design_s']:.2f} s; "
          f"Z half-widths {tube['z_half_width']}")
    print(f"closed loop: {tim['trajectory']}, {tim['steps']} steps, wind {tim['wind']}, CVXPY solver {tim['cvxpy_solver']}, "
          f"load average {tim['load_avg_1min']:.1f}")
    print(f"{'solver':<20}{'mean ms':>10}{'sd':>9}{'median':>9}{'min':>9}{'max':>9}")
    for name, s in tim["ms"].items():
        print(f"{name:<20}{s['mean']:>10.3f}{s['sd']:>9.3f}{s['median']:>9.3f}{s['min']:>9.3f}{s['max']:>9.3f}")
    print(f"ratio (a)/(c) = {tim['ratio_a_over_c']:.1f}, (b)/(c) = {tim['ratio_b_over_c']:.1f}")
    print(f"max relative difference (c) vs (a), ‖u‖ floored at {tim['rel_floor']}: u_bar*_0 "
          f"{tim['max_rel_diff_u_bar0_c_vs_a']:.2e}, applied u {tim['max_rel_diff_u_c_vs_a']:.2e}; "
          f"max absolute u_bar*_0 difference {tim['max_abs_diff_u_bar0_c_vs_a']:.2e}")
    print(f"tracking RMSE {tim['rmse_pos_m']:.3f} m, x in x̄* ⊕ Z at {100 * tim['in_tube_frac']:.2f} % of steps, "
          f"x in X at {100 * tim['in_x_frac']:.2f} %")
    for name, value in report.items():
        if name not in ("tube", "timing"):
            print(f"{name}: {json.dumps(value)}")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=300, help="closed-loop steps (at most the reference length)")
    ap.add_argument("--trajectory", default="T1", choices=["T1", "T2"])
    ap.add_argument("--wind", default="iid", choices=["iid", "none"], help="10–19 %% of the weight, redrawn each step")
    ap.add_argument("--cvxpy-solver", default="CLARABEL", help="solver behind (a) and (b), e.g. CLARABEL or OSQP")
    ap.add_argument("--mc-trajectories", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print the report as one JSON object on the last line")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    ctx: dict = {}
    report = {name: section(args, ctx) for name, section in SECTIONS}
    print_report(report)
    if args.json:
        print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
