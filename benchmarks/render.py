"""Render-stage throughput: the tube-guided NeRF renders of a profile, timed in the real stage.

Builds what render needs (cached after the first time), then forces render with the serial
executor (the baseline: one process) and with the local process pool, and prints wall seconds,
synthetic images per second and the ratio, read from the stage's own manifest.
Target: the quick profile's render stage in <= 5 minutes on 2 cores.

    python benchmarks/render.py [--profile quick] [--store DIR] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def cli(*args: str, store: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO), TUBENERF_STORE=store)
    return subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", *args], capture_output=True, text=True,
                          cwd=REPO, env=env)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--store", default=str(REPO / "artifacts"))
    ap.add_argument("--executors", default="serial,local")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    sel = ["--profile", args.profile]
    r = cli("run", "render", *sel, store=args.store)
    if r.returncode:
        sys.exit(f"building render's inputs failed:\n{r.stderr[-2000:]}")
    rows = {}
    for ex in args.executors.split(","):
        t0 = time.perf_counter()
        r = cli("run", "render", *sel, "--force", "render", "--executor", ex, store=args.store)
        wall = time.perf_counter() - t0
        if r.returncode:
            sys.exit(f"render with --executor {ex} failed:\n{r.stderr[-2000:]}")
        m = json.loads(cli("show", "render", "--json", *sel, store=args.store).stdout)
        rows[ex] = {"wall_s": round(wall, 2), "render_s": m["metrics"]["render_s"],
                    "images_per_s": m["metrics"]["images_per_s"], "n_synthetic": m["metrics"]["n_synthetic"],
                    "digest": m["output_digest"][:16]}
    base = rows[args.executors.split(",")[0]]
    print(f"{'executor':<8} {'stage wall s':>12} {'render s':>9} {'images/s':>9} {'synthetic':>10} {'speedup':>8}  digest")
    for ex, row in rows.items():
        print(f"{ex:<8} {row['wall_s']:12.1f} {row['render_s']:9.1f} {row['images_per_s']:9.1f} "
              f"{row['n_synthetic']:10d} {base['render_s'] / row['render_s']:8.2f}  {row['digest']}")
    same = len({row["digest"] for row in rows.values()}) == 1
    print(f"identical artifacts across executors: {same}; load average {os.getloadavg()[0]:.1f}")
    if args.json:
        print(json.dumps({"profile": args.profile, "rows": rows, "identical": same}))


if __name__ == "__main__":
    import recording
    sys.exit(recording.record("render", main))
