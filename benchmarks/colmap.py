"""COLMAP on N rendered frames: seconds per phase, registration, intrinsics and pose accuracy.

Frames come from the world's procedural room (``tubenerf_flow.world.scene`` and
``tubenerf_flow.world.renderer``: 640x480, 90 deg HFOV, k1 = -0.05) along the reference T1 with
the onboard camera tilted 45 deg down, yaw 0, as in a demonstration flight; when
the world package is not importable, from ``benchmarks/textured_scene.py`` along an arc.
Prints extraction, matching and mapping seconds on this machine's cores, registered/total,
mean reprojection px, focal relative error and k1, and the ATE and rotation RMSE after a
robust Sim(3) to the true camera centres.

The true intrinsics are COLMAP's starting camera, as the colmap stage starts from the MCAP's
calibration; ``--no-prior`` starts from COLMAP's default guess (focal 1.2 max(W, H)) instead.

    python benchmarks/colmap.py [--frames 100] [--scene auto|world|fixture] [--no-prior] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "benchmarks")]

from tubenerf_flow.camera import Camera  # noqa: E402
from tubenerf_flow.frames import T_IB, camera_extrinsic  # noqa: E402
from tubenerf_flow.vision.align import align_poses, ate_rmse_m, rotation_rmse_deg  # noqa: E402
from tubenerf_flow.vision.colmap import ColmapOptions, reconstruct  # noqa: E402


def t1_states(n: int) -> np.ndarray:
    """States (n, 8) evenly spaced in time along the reference T1 the demonstration flies (figure-eight
    3.5 x 0.9 m at 2.4 m, up to 3.15 m/s: the expert tracks it within centimetres)."""
    from tubenerf_flow.control.trajectories import reference

    x_des = reference("T1")
    return x_des[np.linspace(0, len(x_des) - 1, n).round().astype(int)]


def world_frames(n: int) -> tuple[list[np.ndarray], np.ndarray, Camera, str]:
    import pybullet as p
    from tubenerf_flow.world.renderer import default_camera, render
    from tubenerf_flow.world.scene import SceneConfig, build_scene

    camera = default_camera()
    T_BC = camera_extrinsic(45.0)
    poses = np.stack([T_IB(x) @ T_BC for x in t1_states(n)])
    client = p.connect(p.DIRECT)
    try:
        build_scene(client, SceneConfig(seed=0))
        images = [render(client, camera, T) for T in poses]
    finally:
        p.disconnect(physicsClientId=client)
    return images, poses, camera, "world T1"


def fixture_frames(n: int, tmp: Path) -> tuple[list[np.ndarray], np.ndarray, Camera, str]:
    import textured_scene

    camera = Camera(640, 480, 520.0, 520.0, 320.0, 240.0)
    images, poses = textured_scene.render_arc(n, camera, textured_scene.SceneSpec(), tmp / "textures")
    return images, poses, camera, "fixture arc"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--scene", choices=("auto", "world", "fixture"), default="auto")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-prior", action="store_true", help="self-calibrate from COLMAP's default focal")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench_colmap_") as tmp_name:
        tmp = Path(tmp_name)
        t0 = time.perf_counter()
        scene = args.scene
        if scene == "auto":
            try:
                import tubenerf_flow.world.scene  # noqa: F401
                import tubenerf_flow.world.renderer  # noqa: F401
                scene = "world"
            except ImportError:
                scene = "fixture"
        images, truth, camera, label = world_frames(args.frames) if scene == "world" else fixture_frames(args.frames, tmp)
        render_s = time.perf_counter() - t0
        res = reconstruct(images, tmp / "colmap", None if args.no_prior else camera,
                          ColmapOptions(first_octave=-1, threads=args.threads))
        idx, T = res.poses_array()
        fit, aligned = align_poses(T, truth[idx])
        path_m = float(np.sum(np.linalg.norm(np.diff(truth[:, :3, 3], axis=0), axis=1)))
        out = {
            "scene": label, "frames": args.frames, "prior": not args.no_prior, "size": f"{camera.width}x{camera.height}",
            "threads": args.threads, "render_s": round(render_s, 2),
            **{f"{k}_s": round(v, 2) for k, v in res.timings_s.items()},
            "registered": len(res.registered), "total": res.total,
            "reprojection_px": round(res.reprojection_px, 3),
            "focal_rel_err": round(0.5 * (res.camera.fx + res.camera.fy) / (0.5 * (camera.fx + camera.fy)) - 1, 5),
            "k1_est": round(res.camera.dist[0], 4), "k1_true": camera.dist[0],
            "ate_m": round(ate_rmse_m(aligned, truth[idx]), 5), "path_m": round(path_m, 2),
            "rot_rmse_deg": round(rotation_rmse_deg(aligned, truth[idx]), 3),
            "sim3_inliers": int(fit.inliers.sum()), "points": len(res.points_xyz),
            "models": list(res.model_sizes),
        }
    for k, v in out.items():
        print(f"{k:>16}: {v}")
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    import recording
    sys.exit(recording.record("colmap", main))
