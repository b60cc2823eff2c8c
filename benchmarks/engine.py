"""Engine overhead, in real processes, with .pyc files written: the 9-stage toy pipeline
(tests/flow/toy) and the real project's tiny profile.

Medians over --repeats runs, printed beside `python -c pass` measured in the same rounds:

* toy: a first (cold) run, a no-op rerun, a rerun after changing a param of stage 5 (e),
  `status`, and `--help`;
* tiny: a no-op `run train --profile tiny` and `status --profile tiny` on a store where
  everything up to train is built, and `status --profile tiny` on a new (empty) store: with the
  user's cache of parsed sources warm, and, the baseline, with an empty one (every project file
  parsed, as before that cache existed). The store is built first if it is not (several minutes,
  once): by default in ``<temp dir>/tubenerf-flow-engine-bench``, kept for the next
  invocation; ``--store DIR`` picks another.

Targets: no-op run <= 0.10 s, status <= 0.10 s, --help <= 0.15 s. For scale: DVC 0.8 s,
Snakemake 0.5-0.7 s for the same toy no-op.

    python benchmarks/engine.py [--repeats 7] [--store DIR] [--only toy|tiny] [--json]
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
TOY = REPO / "tests" / "flow" / "toy"
TARGETS = {"toy_noop_run": 0.10, "toy_status": 0.10, "help": 0.15, "tiny_noop_run": 0.10, "tiny_status": 0.10}
CLI = [sys.executable, "-m", "tubenerf_flow.cli"]


def timed(cmd: list[str], env: dict) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=REPO)
    return time.perf_counter() - t0


def toy_round(rows: dict[str, list[float]], env: dict, rep: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        proj, store = Path(tmp) / "proj", Path(tmp) / "store"
        shutil.copytree(TOY, proj, ignore=shutil.ignore_patterns("__pycache__"))
        sel = ["--project", str(proj), "--store", str(store)]
        rows["toy_first_run"].append(timed(CLI + ["run", "i", *sel], env))
        rows["toy_noop_run"].append(timed(CLI + ["run", "i", *sel], env))
        rows["toy_param_change_run"].append(timed(CLI + ["run", "i", "-s", f"e.n={rep + 2}", *sel], env))
        rows["toy_status"].append(timed(CLI + ["status", *sel], env))
        rows["help"].append(timed(CLI + ["--help"], env))


def tiny_store(store: Path, env: dict) -> None:
    """Build everything up to train on the tiny profile, unless it is built already."""
    sel = ["--profile", "tiny", "--store", str(store)]
    st = subprocess.run(CLI + ["status", "train", "--json", *sel], capture_output=True, text=True, env=env, cwd=REPO)
    if st.returncode != 0:
        sys.exit(f"error: status on {store} failed: {st.stderr.strip()}")
    if all(json.loads(line)["state"] == "fresh" for line in st.stdout.splitlines()):
        return
    print(f"building the tiny store in {store} (several minutes, once) ...", file=sys.stderr, flush=True)
    r = subprocess.run(CLI + ["run", "train", *sel], env=env, cwd=REPO)
    if r.returncode != 0:
        sys.exit(f"error: building the tiny store in {store} failed (exit {r.returncode})")


def tiny_round(rows: dict[str, list[float]], env: dict, store: Path) -> None:
    sel = ["--profile", "tiny", "--store", str(store)]
    rows["tiny_noop_run"].append(timed(CLI + ["run", "train", *sel], env))
    rows["tiny_status"].append(timed(CLI + ["status", *sel], env))
    with tempfile.TemporaryDirectory() as tmp:
        new = CLI + ["status", "--profile", "tiny", "--store", str(Path(tmp) / "new-store")]
        rows["tiny_status_new_store_no_user_cache"].append(timed(new, {**env, "TUBENERF_CACHE_DIR": tmp}))
        rows["tiny_status_new_store"].append(timed(new, env))


def report(rows: dict[str, list[float]], repeats: int, as_json: bool) -> None:
    base = statistics.median(rows["python_c_pass"])
    result: dict = {}
    print(f"{'measure':<22} {'median s':>9} {'min s':>7} {'max s':>7} {'x python -c pass':>17} {'target':>8}")
    for k, v in rows.items():
        if not v:
            continue
        med = statistics.median(v)
        target = TARGETS.get(k)
        ok = "" if target is None else ("ok" if med <= target else "MISSED")
        print(f"{k:<22} {med:9.3f} {min(v):7.3f} {max(v):7.3f} {med / base:17.1f} "
              f"{(f'<={target}' if target else ''):>8} {ok}")
        result[k] = {"median_s": round(med, 4), "min_s": round(min(v), 4), "max_s": round(max(v), 4),
                     "ratio_to_python": round(med / base, 2), "target_s": target}
    result["repeats"] = repeats
    if rows.get("tiny_status_new_store"):
        cold, warm = (statistics.median(rows[k]) for k in ("tiny_status_new_store_no_user_cache", "tiny_status_new_store"))
        print(f"a new store's status: {warm:.3f} s with the user's cache of parsed sources, {cold:.3f} s without "
              f"(the baseline): {cold / warm:.2f}x")
    if as_json:
        print(json.dumps(result))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=7, help="runs per measure (the median is reported)")
    ap.add_argument("--store", type=Path, default=Path(tempfile.gettempdir()) / "tubenerf-flow-engine-bench",
                    help="store for the tiny measures (built there first if needed)")
    ap.add_argument("--only", choices=["toy", "tiny"], help="measure one of the two pipelines")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])])
    env["TUBENERF_CACHE_DIR"] = str(args.store.resolve().parent / "tubenerf-flow-engine-bench-cache")  # the user's cache, its own
    names = ["python_c_pass", "toy_first_run", "toy_noop_run", "toy_param_change_run", "toy_status", "help",
             "tiny_noop_run", "tiny_status", "tiny_status_new_store_no_user_cache", "tiny_status_new_store"]
    rows: dict[str, list[float]] = {k: [] for k in names}
    if args.only != "toy":
        tiny_store(args.store.resolve(), env)
        tiny_round({k: [] for k in names}, env, args.store.resolve())  # writes the .pyc files and caches
    for rep in range(args.repeats):
        rows["python_c_pass"].append(timed([sys.executable, "-c", "pass"], env))
        if args.only != "tiny":
            toy_round(rows, env, rep)
        if args.only != "toy":
            tiny_round(rows, env, args.store.resolve())
    report(rows, args.repeats, args.json)


if __name__ == "__main__":
    import recording
    sys.exit(recording.record("engine", main))
