"""Flights side by side in the NeRF-camera simulator (``imitation/lockstep.py``) against one after the other.

The train stage's rounds fly the student (the score: 10 episodes per environment) and the
demonstrations (10 a round for the baselines) in the NeRF-camera simulator, one NeRF frame a step.
This flies K episodes of the profile's task both ways on the store's NeRF, in the same process:
the baseline one after the other (``sim.fly``, one frame a render call), then side by side
(``fly_lockstep``, the frames of every flight still flying in one call). The expert flies, with
its camera rendered as a BC demonstration's is, so both ways fly the same states whatever the
images: the states must be identical, and the images differ only by the render's rounding.

    python benchmarks/lockstep.py [--profile quick] [--store DIR] [--episodes 20] [--steps 100]

It builds what the flights need (tube, realdb, nerf) first if the store lacks it.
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
sys.path[:0] = [str(REPO), str(REPO / "benchmarks")]
import recording  # noqa: E402


def cli(*args: str, store: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO), TUBENERF_STORE=store)
    return subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", *args], capture_output=True, text=True,
                          cwd=REPO, env=env)


def folder(stage: str, sel: list[str], store: str) -> Path:
    r = cli("show", stage, "--json", *sel, store=store)
    if r.returncode:
        sys.exit(f"show {stage} failed:\n{r.stderr[-2000:]}")
    return Path(json.loads(r.stdout.splitlines()[0])["output_path"])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--store", default=str(REPO / "artifacts"))
    ap.add_argument("--episodes", type=int, default=20, help="K: the score flies 20 (10 per environment)")
    ap.add_argument("--steps", type=int, default=100)
    args = ap.parse_args()
    sel = ["--profile", args.profile]
    for stage in ("tube", "realdb", "nerf"):
        r = cli("run", stage, *sel, store=args.store)
        if r.returncode:
            sys.exit(f"building {stage} failed:\n{r.stderr[-2000:]}")

    import numpy as np
    import torch

    from tubenerf_flow.control.expert import Expert
    from tubenerf_flow.control.tube import TubeDesign
    from tubenerf_flow.imitation.lockstep import fly_lockstep
    from tubenerf_flow.imitation.nerf_sim import load_field, open_nerf_sim, reference_from_windows
    from tubenerf_flow.nerf.io import load_camera
    from tubenerf_flow.world.rollout import expert_controller

    torch.set_num_threads(os.cpu_count() or 1)
    nerf = folder("nerf", sel, args.store)
    db = np.load(folder("realdb", sel, args.store) / "realdb.npz")
    design = TubeDesign.from_json(json.loads((folder("tube", sel, args.store) / "tube.json").read_text()))
    x_des = reference_from_windows(db["x_des"])
    steps = min(args.steps, len(db["x_des"]))
    hw = db["images"].shape[1:3]

    def flight(k: int):
        return lambda sim: sim.fly(expert_controller(Expert(design, x_des)), x_des, steps,
                                   np.random.default_rng([7, k]), design)

    with open_nerf_sim(load_field(nerf, "cpu"), load_camera(nerf), db["T_BC"], hw) as sim:
        sim.render(np.eye(4))  # the first call sets the field up (blocks, directions): in neither timing
        t0 = time.perf_counter()
        one_by_one = [flight(k)(sim) for k in range(args.episodes)]
        serial_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        side = fly_lockstep(sim, [flight(k) for k in range(args.episodes)])
        lockstep_s = time.perf_counter() - t0
    frames = sum(len(r.images) for r in one_by_one)
    same_states = all(np.array_equal(a.xs, b.xs) for a, b in zip(one_by_one, side))
    diff = np.concatenate([np.abs(np.asarray(a.images, int) - np.asarray(b.images, int)).ravel()
                           for a, b in zip(one_by_one, side)])
    print(f"profile {args.profile}: {args.episodes} episodes x {steps} steps, {frames} frames {hw[1]}x{hw[0]}, "
          f"torch threads {torch.get_num_threads()}")
    print(f"{'way':<22} {'s':>8} {'ms/frame':>9} {'speedup':>8}")
    print(f"{'one after the other':<22} {serial_s:8.1f} {1e3 * serial_s / frames:9.1f} {1.0:8.2f}")
    print(f"{'side by side':<22} {lockstep_s:8.1f} {1e3 * lockstep_s / frames:9.1f} {serial_s / lockstep_s:8.2f}")
    print(f"identical states: {same_states}; pixels that differ: {np.mean(diff > 0):.5%} "
          f"(max {diff.max()} levels); load average {os.getloadavg()[0]:.2f}")
    return 0 if same_states else 1


if __name__ == "__main__":
    sys.exit(recording.record("lockstep", main))
