"""The product's own figure: the default profile run cold, as a user's `make train` then `make evaluate`.

Runs ``tubenerf-flow run train`` into an empty temporary store (or ``--store DIR``, kept), then
``run evaluate`` on the same store, each as the CLI a user types, and prints:

* every stage's seconds beside its budget (issue 20), and the total of ``run train``;
* the accuracy floors each stage reports (COLMAP registered and reprojection px, the aligned cameras
  against the truth, the NeRF's held-out PSNR and its own ``render_fps``, the demo's MPC ms);
* the evaluation table (per environment: success, expert success, gap, episode length), and the table
  ``run evaluate`` itself prints (every variant of a sweep: ``-s evaluate.camera=world,nerf`` gives both
  cameras and their difference);
* for the machine's speed, `python -c pass` and the reference SqueezeNet 1.1 of
  ``benchmarks/policy.py`` (ONNX Runtime, 2 threads, batch 1), timed in the same process before the run.

Options pass through: ``-s demo.scene_seed=1`` runs another room, ``-s task.trajectory=circle`` T2
(on a kept ``--store`` only the stages below ``task`` rerun). ``--no-cold`` reuses what the store has
(the stage seconds are then those of the stages that ran). Run it alone on the machine.

    python benchmarks/pipeline.py [--store DIR] [--profile quick] [-s stage.key=value]... [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

BUDGET_S = {"tube": None, "demo": 45, "colmap": 60, "align": None, "nerf": 180, "task": None, "realdb": None, "render": 90,
            "randomize": None, "train": 150, "evaluate": 120}
TRAIN_BUDGET_S = 600
# (stage, metric, comparison, target, what it says)
FLOORS = [("demo", "mpc_ms_mean", "<=", 0.25, "MPC solve ms, mean over the flight"),
          ("colmap", "registered_frac", ">=", 0.95, "registered / chosen frames"),
          ("colmap", "reproj_px", "<=", 0.5, "mean reprojection error px"),
          ("align", "ate_gt_rmse_m", "<=", 0.01, "aligned cameras against the truth, RMSE m"),
          ("nerf", "psnr_holdout_db", ">=", 26.0, "held-out PSNR dB at 128x96"),
          ("nerf", "render_fps", ">=", 50.0, "the stage's own field, images/s at the policy resolution")]
CLI = [sys.executable, "-m", "tubenerf_flow.cli"]


def python_c_pass_s(repeats: int = 5) -> float:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "pass"], check=True)
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def reference_squeezenet_ms() -> float:
    """benchmarks/policy.py's reference SqueezeNet 1.1 (torchvision's shape) through ONNX Runtime, batch 1."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("policy_bench", REPO / "benchmarks" / "policy.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    with tempfile.TemporaryDirectory() as tmp:
        run = bench.reference_session(bench.NETS["squeezenet_128x96"], Path(tmp))
        return bench.timed_ms(run, calls=300, warmup=30)["median_ms"]


def cli(args: list[str], env: dict) -> tuple[int, list[dict], float, str]:
    t0 = time.perf_counter()
    p = subprocess.run(CLI + args, capture_output=True, text=True, env=env, cwd=REPO)
    events = [json.loads(line) for line in p.stdout.splitlines() if line.startswith("{")]
    return p.returncode, events, time.perf_counter() - t0, p.stderr


def show(stage: str, sel: list[str], env: dict) -> dict:
    """The stage's manifest; of a sweep's variants (``-s evaluate.camera=world,nerf``: one JSON line
    each), the first."""
    p = subprocess.run(CLI + ["show", stage, "--json", *sel], capture_output=True, text=True, env=env, cwd=REPO)
    lines = [x for x in p.stdout.splitlines() if x.startswith("{")] if p.returncode == 0 else []
    return json.loads(lines[0]) if lines else {}


def fps_metric(policy_width: int | None) -> str:
    """The nerf metric that times the student's resolution (task.image_width, 4:3)."""
    from tubenerf_flow.nerf.evaluate import fps_metric as named

    w = policy_width or 128
    return named(w, w * 3 // 4)


def floor_rows(metrics: dict[str, dict], policy_width: int | None = None) -> list[dict]:
    rows = []
    for stage, name, op, target, what in FLOORS:
        m = metrics.get(stage, {})
        if name == "render_fps":
            name = fps_metric(policy_width)
            what = f"{what} ({name.removeprefix('render_fps_') if name != 'render_fps' else '128x96'})"
        value = m.get(name)
        if name == "registered_frac" and "registered" in m and m.get("frames"):
            value = round(m["registered"] / m["frames"], 4)
        ok = None if value is None else (value <= target if op == "<=" else value >= target)
        rows.append({"stage": stage, "metric": name, "value": value, "target": f"{op} {target:g}", "ok": ok,
                     "what": what})
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", type=Path, help="keep the store here (default: a temporary folder, removed)")
    ap.add_argument("--profile", default=None, help="profile (default: pipeline.toml's default_profile)")
    ap.add_argument("-s", dest="sets", action="append", default=[], metavar="stage.key=value")
    ap.add_argument("--no-cold", action="store_true", help="reuse what --store holds (no cold start)")
    ap.add_argument("--json", action="store_true", help="also print the whole result as one JSON line")
    args = ap.parse_args()

    speed = {"python_c_pass_s": round(python_c_pass_s(), 4), "squeezenet11_ref_onnx_ms": round(reference_squeezenet_ms(), 4)}
    tmp = None
    store = args.store or Path(tmp := tempfile.mkdtemp(prefix="tubenerf-pipeline-bench-"))
    if args.store and not args.no_cold and store.exists() and any(store.iterdir()):
        sys.exit(f"{store} is not empty: a cold run needs an empty store (or pass --no-cold)")
    sel = ["--store", str(store), *(["--profile", args.profile] if args.profile else []),
           *[x for s in args.sets for x in ("-s", s)]]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    try:
        rc_train, ev_train, wall_train, err_train = cli(["run", "train", "--json", *sel], env)
        rc_eval, ev_eval, wall_eval, err_eval = cli(["run", "evaluate", "--json", *sel], env) if rc_train == 0 else (None, [], 0.0, "")
        events = {e["stage"]: e for e in ev_train if "status" in e}  # what `run train` ran, then evaluate's own
        events.update({e["stage"]: e for e in ev_eval if "status" in e and e["stage"] not in events})
        shown = {s: show(s, sel, env) for s in BUDGET_S}
        metrics = {s: d.get("metrics", {}) for s, d in shown.items()}
        policy_width = shown["task"].get("params", {}).get("image_width")
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)

    print(f"machine: python -c pass {speed['python_c_pass_s']:.3f} s; reference SqueezeNet 1.1 (ONNX Runtime, "
          f"2 threads, 128x96) {speed['squeezenet11_ref_onnx_ms']:.3f} ms (issue 20's machine: 0.5 ms)")
    print(f"selection: {' '.join(sel[2:]) or '(defaults)'}")
    print(f"\n{'stage':<10} {'status':<8} {'seconds':>8} {'budget':>7}  ok")
    for stage, budget in BUDGET_S.items():
        e = events.get(stage, {})
        sec = e.get("seconds")
        ok = "" if budget is None or sec is None or e.get("status") != "ran" else ("ok" if sec <= budget else "OVER")
        print(f"{stage:<10} {e.get('status', '-'):<8} {'' if sec is None else f'{sec:8.1f}':>8} "
              f"{'' if budget is None else budget:>7}  {ok}")
    print(f"{'run train':<10} {'rc ' + str(rc_train):<8} {wall_train:8.1f} {TRAIN_BUDGET_S:>7}  "
          f"{'ok' if rc_train == 0 and wall_train <= TRAIN_BUDGET_S else 'OVER' if rc_train == 0 else 'FAILED'}")
    print(f"{'run eval':<10} {'rc ' + str(rc_eval):<8} {wall_eval:8.1f} {BUDGET_S['evaluate']:>7}")
    for name, rc, err in (("train", rc_train, err_train), ("evaluate", rc_eval, err_eval)):
        if rc not in (0, None):
            print(f"\nrun {name} failed (exit {rc}):\n{err.strip()[-2000:]}")

    floors = floor_rows(metrics, policy_width)
    print(f"\n{'floor':<26} {'value':>9} {'target':>8}  ok   what")
    for r in floors:
        ok = "-" if r["ok"] is None else ("ok" if r["ok"] else "MISS")
        print(f"{r['stage'] + '.' + r['metric']:<26} {'' if r['value'] is None else r['value']:>9} {r['target']:>8}  "
              f"{ok:<4} {r['what']}")
    if fps_metric(policy_width) != "render_fps" and "render_fps" in metrics.get("nerf", {}):
        print(f"{'(nerf.render_fps':<26} {metrics['nerf']['render_fps']:>9} {'':>8}  {'':<4} the same at 128x96, the paper "
              "profile's policy resolution)")

    results = metrics.get("evaluate", {}).get("results", [])
    if results:
        first = results[0]
        print(f"\nevaluation: {first.get('method')} (N_samples {first.get('n_samples')}), trajectory "
              f"{first.get('trajectory')}, {first.get('episodes')} episodes per environment, {first.get('steps')} steps")
        print(f"{'env':<12} {'success':>8} {'expert':>7} {'gap':>7} {'length':>7}  rmse_m (x, y, z)")
        for r in results:
            print(f"{r['env']:<12} {r['success_rate']:8.0%} {r['expert_success_rate']:7.0%} {r['expert_gap']:7.1%} "
                  f"{r['episode_length_mean']:7.1f}  {r['rmse_m']}")
    summary = next((e for e in ev_eval if e.get("status") == "summary"), None)
    if summary:  # run evaluate's own table: every variant (a sweep such as -s evaluate.camera=world,nerf) and camera
        from tubenerf_flow.cli import format_table

        print("\nrun evaluate's results table:")
        print("\n".join(format_table(summary["rows"])))
    if args.json:
        print(json.dumps({"speed": speed, "selection": sel[2:], "rc": [rc_train, rc_eval], "train_wall_s": wall_train,
                          "evaluate_wall_s": wall_eval, "stages": events, "floors": floors, "results": results,
                          "summary": (summary or {}).get("rows", [])}))
    return 0 if rc_train == 0 and rc_eval == 0 else 1


if __name__ == "__main__":
    import recording
    sys.exit(recording.record("pipeline", main))
