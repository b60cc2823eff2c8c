"""The RTMPC expert on the linear closed loop: tube design, QP solve times, solver agreement.

One 300-step closed loop (the hover-linearized model, sensing noise v ~ N(0, σ) with the
paper's 3σ, wind redrawn every step at 10–19 % of the weight by default) is driven by the
OSQP expert (c). At every step the same QP (same x̂_t, same reference window) is also solved by

- (a) CVXPY rebuilt from scratch every step, as the paper's 30.3 ms CVXPY/OSQP expert was, with the
  whole horizon as matrix expressions (``--cvxpy-solver``, Clarabel by default): the fastest rebuild
  we found, and the baseline of the ratio;
- (a′) the same rebuild with the cost and the constraints stated one horizon step at a time, as eq.
  ofrtmpc is written (and as the CVXPY MPC examples do), solved by OSQP as the paper's: CVXPY takes
  ~9× longer to canonicalize it, so it is printed for scale only;
- (b) CVXPY with DPP parameters (``--cvxpy-solver``).

Prints mean, sd, min and max ms of each, the ratios (a)/(c), (a′)/(c) and (b)/(c), and the largest
relative difference of the first
input ū*_0 (and of the applied ancillary input u_t) of (c) against (a) over all steps (‖u‖
floored at 0.01 in the denominator) and the largest absolute difference, beside the
closed loop's tracking RMSE and tube containment. (c) is timed in ``--repeats`` passes by itself
(the least disturbed pass, lowest mean, is reported as c_osqp and used for the ratios; every pass
is printed with its load) and again interleaved with (a) and (b), whose calls evict its caches.
The paper reports 30.3 ms for CVXPY/OSQP.

The robustness section flies the expert in the PyBullet world (``tubenerf_flow.imitation.world_sim``) on T1 and
T2, in the source domain (the paper's sensing noise) and in the target domain (noise and a
constant wind force of 10–19 % of the weight in a random direction, ``sample_wind_force_n``),
from x0 ~ x^des_0 + U(−0.1, 0.1)^8, ``--seeds`` seeds each (seed s draws the wind, then x0 and the
noise, from ``default_rng(1000 + s)``), and prints successes (no state outside X, no infeasible
QP for 300 steps), mean episode length and the position RMSE per axis (mean and worst seed).
The 1-minute load average is printed with every timing: the machine is shared.

    python benchmarks/expert.py [--steps 300] [--trajectory T1] [--wind iid|none] [--seeds 20]
                                [--no-robustness] [--json]

``main()`` runs a list of sections, each ``section(args, ctx) -> dict`` returning its results.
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
from tubenerf_flow.imitation.world_sim import WorldSpec, fly_expert, open_world, task_reference  # noqa: E402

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
        "load_avg_1min": os.getloadavg()[0],
        "mc_samples": design.n_samples,
        "q_diag": list(cfg.q_diag),
        "r_diag": list(cfg.r_diag),
        "k_px_rad_per_m": float(-design.k[1, 0]),
        "z_half_width": design.z.half_width.round(4).tolist(),
        "s_est_half_width": design.s_est.half_width.round(4).tolist(),
        "s_init": design.s_init.to_json(),
        "x": design.x.to_json(),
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
    per_step = CvxpyRTMPC(design, n, parametric=False, solver="OSQP", per_step=True)
    dpp = CvxpyRTMPC(design, n, parametric=True, solver=args.cvxpy_solver)
    ms: dict[str, list[float]] = {"a_cvxpy_rebuilt": [], "a2_cvxpy_per_step": [], "b_cvxpy_dpp": [], "c_osqp": []}
    rel_ubar, rel_u, abs_ubar = [], [], []

    def compare(t: int, x_next: np.ndarray, step: ExpertStep) -> None:
        ms["c_osqp"].append(step.solve_ms)
        sol_a = rebuilt.solve(step.x_hat, step.x_des_horizon, step=t)
        ms["a2_cvxpy_per_step"].append(per_step.solve(step.x_hat, step.x_des_horizon, step=t).solve_ms)
        sol_b = dpp.solve(step.x_hat, step.x_des_horizon, step=t)
        ms["a_cvxpy_rebuilt"].append(sol_a.solve_ms)
        ms["b_cvxpy_dpp"].append(sol_b.solve_ms)
        d_ubar = step.u_bar - sol_a.u_bar[0]
        abs_ubar.append(float(np.abs(d_ubar).max()))
        rel_ubar.append(float(np.linalg.norm(d_ubar) / max(np.linalg.norm(sol_a.u_bar[0]), REL_FLOOR)))
        u_a = ancillary(design, sol_a.u_bar[0], sol_a.x_bar[0], step.x_hat)
        rel_u.append(float(np.linalg.norm(step.u - u_a) / max(np.linalg.norm(u_a), REL_FLOOR)))

    def closed_loop(on_step: Callable | None, iters: list[int] | None = None):
        rng = np.random.default_rng(args.seed)
        wind = None if args.wind == "none" else sample_wind_ms2(rng, steps, frac_range=(0.10, 0.19), mode="iid")
        x0 = ref[0] + rng.uniform(-0.1, 0.1, 8)
        expert = Expert(design, x_des)
        if iters is not None:  # record OSQP's iterations without changing what is timed
            solve = expert.mpc.solve

            def solve_counted(*a, **kw):
                sol = solve(*a, **kw)
                iters.append(sol.iterations)
                return sol

            expert.mpc.solve = solve_counted
        return rollout(expert, x0, rng, wind_ms2=wind, n_steps=steps, on_step=on_step)

    # (c) by itself, ``repeats`` times (caches stay warm between steps): on a shared machine a pass
    # is preempted for ~4 ms at a few steps; the pass with the lowest mean is the least disturbed
    # (timeit's rule), all passes are reported.
    passes = []
    for _ in range(args.repeats):
        iters: list[int] = []
        load = os.getloadavg()[0]
        alone = closed_loop(None, iters)
        passes.append({"ms": list(alone.solve_ms), "iterations": iters, "load_avg_1min": load})
    best = min(passes, key=lambda p: float(np.mean(p["ms"])))
    expert_iterations = best["iterations"]
    log = closed_loop(compare)  # the same loop (same seed, deterministic OSQP), all three solvers per step
    err = log.x[:-1, :3] - ref[:steps, :3]
    timing = {k: stats_ms(v) for k, v in ms.items()}
    timing["c_osqp_interleaved"] = timing.pop("c_osqp")
    timing["c_osqp"] = stats_ms(best["ms"])
    c = timing["c_osqp"]["mean"]
    return {
        "steps": steps,
        "trajectory": args.trajectory,
        "wind": args.wind,
        "cvxpy_solver": args.cvxpy_solver,
        "ms": timing,
        "ratio_a_over_c": timing["a_cvxpy_rebuilt"]["mean"] / c,
        "ratio_a2_over_c": timing["a2_cvxpy_per_step"]["mean"] / c,
        "ratio_b_over_c": timing["b_cvxpy_dpp"]["mean"] / c,
        "max_rel_diff_u_bar0_c_vs_a": max(rel_ubar),
        "max_rel_diff_u_c_vs_a": max(rel_u),
        "max_abs_diff_u_bar0_c_vs_a": max(abs_ubar),
        "rel_floor": REL_FLOOR,
        "c_osqp_iterations_mean": float(np.mean(expert_iterations)),
        "c_osqp_iterations_max": int(np.max(expert_iterations)),
        "rmse_pos_m": float(np.sqrt(np.mean(np.sum(err**2, axis=1)))),
        "in_tube_frac": float(np.mean(design.z.contains(log.x[:-1] - log.x_bar))),
        "in_x_frac": float(np.mean(design.x.contains(log.x))),
        "c_osqp_passes": [{"mean_ms": float(np.mean(p["ms"])), "median_ms": float(np.median(p["ms"])),
                           "steps_over_2ms": int(np.sum(np.array(p["ms"]) > 2.0)), "load_avg_1min": p["load_avg_1min"]}
                          for p in passes],
        "load_avg_1min": os.getloadavg()[0],
    }


ENVIRONMENTS = (("T1", "noise"), ("T1", "noise+wind"), ("T2", "noise"), ("T2", "noise+wind"))


def robustness_section(args: argparse.Namespace, ctx: dict) -> dict:
    """The expert in the PyBullet world: successes, episode length, RMSE per axis, per environment."""
    from tubenerf_flow.world.disturbances import sample_wind_force_n
    from tubenerf_flow.world.params import MultirotorParams

    if args.no_robustness:
        return {}
    design = ctx["design"]
    weight_n = MultirotorParams().weight_n
    rows = []
    with open_world(WorldSpec()) as sim:
        for trajectory, env in ENVIRONMENTS:
            x_des = task_reference(design, trajectory)
            t0 = time.perf_counter()
            lengths, rmse, solve_ms, failures = [], [], [], []
            for seed in range(args.seeds):
                rng = np.random.default_rng(1000 + seed)
                wind = sample_wind_force_n(rng, weight_n) if env == "noise+wind" else None
                r = fly_expert(sim, design, x_des, 300, rng, wind_force_n=wind)
                lengths.append(r.episode_length)
                rmse.append(r.position_rmse_m(x_des))
                solve_ms.extend(s.solve_ms for s in r.infos)
                if not r.success:
                    failures.append(f"seed {seed}: {r.violation.message}")
            rmse_a = np.array(rmse)
            rows.append({
                "trajectory": trajectory, "environment": env, "seeds": args.seeds,
                "successes": args.seeds - len(failures), "episode_length_mean": float(np.mean(lengths)),
                "rmse_m_mean": np.nanmean(rmse_a, axis=0).round(4).tolist(),
                "rmse_m_worst": np.nanmax(rmse_a, axis=0).round(4).tolist(),
                "solve_ms_mean": float(np.mean(solve_ms)), "seconds": time.perf_counter() - t0,
                "load_avg_1min": os.getloadavg()[0], "failures": failures,
            })
    return {"rows": rows}


# Sections run in order; each adds one entry to the JSON report.
SECTIONS: list[tuple[str, Section]] = [("tube", tube_section), ("timing", timing_section),
                                       ("robustness", robustness_section)]


def print_report(report: dict) -> None:
    tube, tim = report["tube"], report["timing"]
    print(f"tube: {tube['mc_samples']} Monte-Carlo samples in {tube['design_s']:.2f} s (load average "
          f"{tube['load_avg_1min']:.1f}); Q {tube['q_diag']}, R {tube['r_diag']}, K_px {tube['k_px_rad_per_m']:.3f} rad/m")
    print(f"  Z half-widths {tube['z_half_width']}")
    print(f"  X  {tube['x']}\n  X̄  {tube['x_bar']}\n  Ū  {tube['u_bar']}")
    print(f"closed loop: {tim['trajectory']}, {tim['steps']} steps, wind {tim['wind']}, CVXPY solver of (a) and (b) "
          f"{tim['cvxpy_solver']}, "
          f"load average {tim['load_avg_1min']:.1f} at the end")
    for i, p in enumerate(tim["c_osqp_passes"]):
        print(f"  (c) pass {i}: mean {p['mean_ms']:.3f} ms, median {p['median_ms']:.3f} ms, {p['steps_over_2ms']} steps "
              f"over 2 ms (preempted), load average {p['load_avg_1min']:.1f}")
    print(f"{'solver':<20}{'mean ms':>10}{'sd':>9}{'median':>9}{'min':>9}{'max':>9}")
    for name, s in tim["ms"].items():
        print(f"{name:<20}{s['mean']:>10.3f}{s['sd']:>9.3f}{s['median']:>9.3f}{s['min']:>9.3f}{s['max']:>9.3f}")
    print(f"c_osqp is the pass with the lowest mean; its OSQP iterations: mean {tim['c_osqp_iterations_mean']:.1f}, "
          f"max {tim['c_osqp_iterations_max']}")
    print(f"ratio (a)/(c) = {tim['ratio_a_over_c']:.1f}, (a')/(c) = {tim['ratio_a2_over_c']:.1f}, "
          f"(b)/(c) = {tim['ratio_b_over_c']:.1f}  [(a) rebuilt, (b) DPP: {tim['cvxpy_solver']}; (a') rebuilt "
          f"per step: OSQP]")
    print(f"max relative difference (c) vs (a), ‖u‖ floored at {tim['rel_floor']}: u_bar*_0 "
          f"{tim['max_rel_diff_u_bar0_c_vs_a']:.2e}, applied u {tim['max_rel_diff_u_c_vs_a']:.2e}; "
          f"max absolute u_bar*_0 difference {tim['max_abs_diff_u_bar0_c_vs_a']:.2e}")
    print(f"tracking RMSE {tim['rmse_pos_m']:.3f} m, x in x̄* ⊕ Z at {100 * tim['in_tube_frac']:.2f} % of steps, "
          f"x in X at {100 * tim['in_x_frac']:.2f} %")
    rob = report.get("robustness", {})
    if rob.get("rows"):
        print("robustness in the PyBullet world (300 steps, x0 ~ x_des_0 + U(-0.1, 0.1)^8):")
        print(f"{'task':<5}{'environment':<13}{'success':>9}{'mean len':>10}   {'RMSE x, y, z (m), mean':<26}"
              f"{'worst seed':<24}{'QP ms':>7}{'load':>6}")
        for r in rob["rows"]:
            mean = ", ".join(f"{v:.3f}" for v in r["rmse_m_mean"])
            worst = ", ".join(f"{v:.3f}" for v in r["rmse_m_worst"])
            print(f"{r['trajectory']:<5}{r['environment']:<13}{r['successes']:>4}/{r['seeds']:<4}{r['episode_length_mean']:>10.1f}"
                  f"   {mean:<26}{worst:<24}{r['solve_ms_mean']:>7.3f}{r['load_avg_1min']:>6.1f}")
            for f in r["failures"]:
                print(f"    {f}")
    for name, value in report.items():
        if name not in ("tube", "timing", "robustness"):
            print(f"{name}: {json.dumps(value)}")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=300, help="closed-loop steps (at most the reference length)")
    ap.add_argument("--trajectory", default="T1", choices=["T1", "T2"])
    ap.add_argument("--wind", default="iid", choices=["iid", "none"], help="10–19 %% of the weight, redrawn each step")
    ap.add_argument("--cvxpy-solver", default="CLARABEL",
                    help="solver behind (a) and (b), e.g. CLARABEL or OSQP; (a') is OSQP")
    ap.add_argument("--mc-trajectories", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seeds", type=int, default=20, help="episodes per environment of the robustness table")
    ap.add_argument("--repeats", type=int, default=3, help="passes of (c) by itself; the lowest mean is reported")
    ap.add_argument("--no-robustness", action="store_true", help="skip the PyBullet robustness table")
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
    import recording
    sys.exit(recording.record("expert", main))
