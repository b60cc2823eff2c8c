"""Engine overhead on the 9-stage toy pipeline (tests/flow/toy), in real processes.

Medians over --repeats runs of: a first (cold) run, a no-op rerun, a rerun after changing
a param of stage 5 (e), `status`, and `--help`, printed beside `python -c pass` measured
in the same run. Targets on a 2-core machine: no-op <= 0.10 s, status <= 0.10 s,
--help <= 0.15 s. For scale: DVC 0.8 s, Snakemake 0.5-0.7 s for the same no-op.

    python benchmarks/engine.py [--repeats 7] [--json]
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
TARGETS = {"noop_run": 0.10, "status": 0.10, "help": 0.15}


def timed(cmd: list[str], env: dict) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    env = dict(os.environ, PYTHONPATH=str(REPO))
    rows: dict[str, list[float]] = {k: [] for k in ("python_c_pass", "first_run", "noop_run", "param_change_run", "status", "help")}
    for rep in range(args.repeats):
        with tempfile.TemporaryDirectory() as tmp:
            proj, store = Path(tmp) / "proj", Path(tmp) / "store"
            shutil.copytree(TOY, proj, ignore=shutil.ignore_patterns("__pycache__"))
            cli = [sys.executable, "-m", "tubenerf_flow.cli"]
            sel = ["--project", str(proj), "--store", str(store)]
            rows["python_c_pass"].append(timed([sys.executable, "-c", "pass"], env))
            rows["first_run"].append(timed(cli + ["run", "i", *sel], env))
            rows["noop_run"].append(timed(cli + ["run", "i", *sel], env))
            rows["param_change_run"].append(timed(cli + ["run", "i", "-s", f"e.n={rep + 2}", *sel], env))
            rows["status"].append(timed(cli + ["status", *sel], env))
            rows["help"].append(timed(cli + ["--help"], env))
    base = statistics.median(rows["python_c_pass"])
    result = {}
    print(f"{'measure':<18} {'median s':>9} {'min s':>7} {'max s':>7} {'x python -c pass':>17} {'target':>8}")
    for k, v in rows.items():
        med = statistics.median(v)
        target = TARGETS.get(k)
        ok = "" if target is None else ("ok" if med <= target else "MISSED")
        print(f"{k:<18} {med:9.3f} {min(v):7.3f} {max(v):7.3f} {med / base:17.1f} {(f'<={target}' if target else ''):>8} {ok}")
        result[k] = {"median_s": round(med, 4), "min_s": round(min(v), 4), "max_s": round(max(v), 4),
                     "ratio_to_python": round(med / base, 2), "target_s": target}
    result["repeats"] = args.repeats
    if args.json:
        print(json.dumps(result))


if __name__ == "__main__":
    main()
