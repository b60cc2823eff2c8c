"""Local process pool against Ray, on the two fan-outs of the pipeline: render shards and
evaluation rollouts, timed in the real stages (same inputs, forced rebuild), beside each other.

Ray costs a start (seconds) and little per task; the pool costs a spawn per stage. Ray pays off
when the work outgrows one machine (a cluster joined with `address=`), not on 2 local cores.

    python benchmarks/executors.py [--profile tiny] [--store DIR] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from render import cli  # noqa: E402  (the same CLI helper)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profile", default="tiny")
    ap.add_argument("--store", default=None, help="default: a fresh folder under /tmp… built once")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    store = args.store or str(Path(os.environ.get("TMPDIR", "/tmp")) / f"tubenerf-bench-{args.profile}")
    sel = ["--profile", args.profile]
    r = cli("run", "evaluate", *sel, store=store)
    if r.returncode:
        sys.exit(f"building the {args.profile} pipeline failed:\n{r.stderr[-2000:]}")
    rows = []
    for stage, unit in (("render", "n_synthetic"), ("evaluate", None)):
        for ex in ("serial", "local", "ray"):
            t0 = time.perf_counter()
            r = cli("run", stage, *sel, "--force", stage, "--executor", ex, store=store)
            wall = time.perf_counter() - t0
            if r.returncode:
                sys.exit(f"{stage} with --executor {ex} failed:\n{r.stderr[-2000:]}")
            m = json.loads(cli("show", stage, "--json", *sel, store=store).stdout)
            items = m["metrics"][unit] if unit else sum(x["episodes"] for x in m["metrics"]["results"]) * 2
            rows.append({"stage": stage, "executor": ex, "wall_s": round(wall, 2), "items": items,
                         "items_per_s": round(items / wall, 2), "digest": m["output_digest"][:16]})
    print(f"{'stage':<9} {'executor':<8} {'wall s':>7} {'items':>6} {'items/s':>8} {'vs serial':>9}  digest")
    for row in rows:
        base = next(b for b in rows if b["stage"] == row["stage"] and b["executor"] == "serial")
        print(f"{row['stage']:<9} {row['executor']:<8} {row['wall_s']:7.1f} {row['items']:6d} {row['items_per_s']:8.2f} "
              f"{base['wall_s'] / row['wall_s']:9.2f}  {row['digest']}")
    print(f"items: synthetic images (render), rollouts of student and expert (evaluate); "
          f"load average {os.getloadavg()[0]:.1f}")
    if args.json:
        print(json.dumps({"profile": args.profile, "rows": rows}))


if __name__ == "__main__":
    import recording
    sys.exit(recording.record("executors", main))
