"""COLMAP on N rendered frames: seconds per phase, registration, intrinsics and pose accuracy.

Frames come from the world's procedural room (``tubenerf_flow.world.scene`` and
``tubenerf_flow.world.camera``: 640x480, 90 deg HFOV, k1 = -0.05) along a figure-eight at
1.5 m with the onboard camera tilted 45 deg down, yaw 0, as in a demonstration flight; when
the world package is not importable, from ``benchmarks/textured_scene.py`` along an arc.
Prints extraction, matching and mapping seconds on this machine's cores, registered/total,
mean reprojection px, focal relative error and k1, and the ATE and rotation RMSE after a
robust Sim(3) to the true camera centres.

    python benchmarks/colmap.py [--frames 100] [--scene auto|world|fixture] [--json]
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


def figure_eight_states(n: int, half_x_m: float = 3.0, half_y_m: float = 1.5, z_m: float = 1.5,
                        lap_s: float = 30.0) -> np.ndarray:
    """States xs (n, 8) of one lap of a lemniscate, tilted as the hover model needs for its accelerations."""
    t = np.linspace(0.0, lap_s, n, endpoint=False)
    w = 2 * np.pi / lap_s
    px, py = half_x_m * np.sin(w * t), half_y_m * np.sin(2 * w * t)
    vx, vy = half_x_m * w * np.cos(w * t), 2 * half_y_m * w * np.cos(2 * w * t)
    ax, ay = -half_x_m * w**2 * np.sin(w * t), -4 * half_y_m * w**2 * np.sin(2 * w * t)
    xs = np.zeros((n, 8))
    xs[:, 0], xs[:, 1], xs[:, 2], xs[:, 3], xs[:, 4] = px, py, z_m, vx, vy
    xs[:, 6], xs[:, 7] = -ay / 9.81, ax / 9.81          # roll, pitch (frames.py linearization)
    return xs


def world_frames(n: int) -> tuple[list[np.ndarray], np.ndarray, Camera, str]:
    import pybullet as p
    from tubenerf_flow.world.camera import default_camera, render
    from tubenerf_flow.world.scene import SceneConfig, build_scene

    camera = default_camera()
    T_BC = camera_extrinsic(45.0)
    poses = np.stack([T_IB(x) @ T_BC for x in figure_eight_states(n)])
    client = p.connect(p.DIRECT)
    try:
        build_scene(client, SceneConfig(seed=0))
        images = [render(client, camera, T) for T in poses]
    finally:
        p.disconnect(physicsClientId=client)
    return images, poses, camera, "world figure-eight"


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
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench_colmap_") as tmp_name:
        tmp = Path(tmp_name)
        t0 = time.perf_counter()
        scene = args.scene
        if scene == "auto":
            try:
                import tubenerf_flow.world.scene  # noqa: F401
                import tubenerf_flow.world.camera  # noqa: F401
                scene = "world"
            except ImportError:
                scene = "fixture"
        images, truth, camera, label = world_frames(args.frames) if scene == "world" else fixture_frames(args.frames, tmp)
        render_s = time.perf_counter() - t0
        res = reconstruct(images, tmp / "colmap", None, ColmapOptions(num_threads=args.threads))
        idx, T = res.poses_array()
        fit, aligned = align_poses(T, truth[idx])
        path_m = float(np.sum(np.linalg.norm(np.diff(truth[:, :3, 3], axis=0), axis=1)))
        out = {
            "scene": label, "frames": args.frames, "size": f"{camera.width}x{camera.height}",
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
    main()
