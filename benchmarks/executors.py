"""Local process pool against Ray, on the two fan-outs of the pipeline: render shards and
evaluation rollouts, timed in the real stages (same inputs, forced rebuild), beside each other.

Ray costs a start (seconds) and little per task; the pool costs a start per worker and map. Ray pays
off when the work outgrows one machine (a cluster joined with `address=`), not on 2 local cores. The
pool runs twice: its default workers, forks of a fork server preloaded with the stage's imports
(``local``), and ``[executor] start = "spawn"`` (``local-spawn``: each worker a new interpreter that
imports torch, cv2 and PyBullet again), from a copy of pipeline.toml that says so. The stage's CPU
seconds (its process and every child it reaped: the pool's workers, the fork server) are beside the
wall seconds; on 2 busy cores the CPU is what a pool's start costs.

    python benchmarks/executors.py [--profile tiny] [--store DIR] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from render import REPO, cli  # noqa: E402  (the same CLI helper)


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
    spawn = Path(tempfile.mkdtemp(prefix="tubenerf-bench-spawn-")) / "pipeline.toml"
    config = (REPO / "pipeline.toml").read_text()
    if "[executor]\n" not in config:
        sys.exit("pipeline.toml has no [executor] table to add start = \"spawn\" to")
    spawn.write_text(config.replace("[executor]\n", '[executor]\nstart = "spawn"\n', 1))
    runs = {"serial": ["--executor", "serial"], "local": ["--executor", "local"],
            "local-spawn": ["--executor", "local", "--config", str(spawn)], "ray": ["--executor", "ray"]}
    rows = []
    for stage, unit in (("render", "n_synthetic"), ("evaluate", None)):
        for ex, how in runs.items():
            t0 = time.perf_counter()
            r = cli("run", stage, *sel, "--force", stage, *how, store=store)
            wall = time.perf_counter() - t0
            if r.returncode:
                sys.exit(f"{stage} with {' '.join(how)} failed:\n{r.stderr[-2000:]}")
            m = json.loads(cli("show", stage, "--json", *sel, store=store).stdout)
            items = m["metrics"][unit] if unit else sum(x["episodes"] for x in m["metrics"]["results"]) * 2
            rows.append({"stage": stage, "executor": ex, "wall_s": round(wall, 2), "cpu_s": m.get("cpu_seconds"),
                         "items": items, "items_per_s": round(items / wall, 2), "digest": m["output_digest"][:16]})
    print(f"{'stage':<9} {'executor':<11} {'wall s':>7} {'CPU s':>7} {'items':>6} {'items/s':>8} {'vs serial':>9} "
          f"{'CPU vs spawn':>12}  digest")
    for row in rows:
        base = next(b for b in rows if b["stage"] == row["stage"] and b["executor"] == "serial")
        pool = next(b for b in rows if b["stage"] == row["stage"] and b["executor"] == "local-spawn")
        cpu_ratio = f"{row['cpu_s'] / pool['cpu_s']:.2f}" if row["cpu_s"] and pool["cpu_s"] else "-"
        print(f"{row['stage']:<9} {row['executor']:<11} {row['wall_s']:7.1f} {row['cpu_s'] or 0:7.1f} {row['items']:6d} "
              f"{row['items_per_s']:8.2f} {base['wall_s'] / row['wall_s']:9.2f} {cpu_ratio:>12}  {row['digest']}")
    print(f"items: synthetic images (render), rollouts of student and expert (evaluate); CPU s: the stage's process "
          f"and the children it reaped (Ray's workers are not its children); load average {os.getloadavg()[0]:.1f}")
    if args.json:
        print(json.dumps({"profile": args.profile, "rows": rows}))


if __name__ == "__main__":
    import recording
    sys.exit(recording.record("executors", main))
