"""NeRF benchmark: the sparse voxel field against a plain dense grid_sample field, same data, same time.

    python benchmarks/nerf.py [--minutes 10] [--frames 100] [--train-width 128] [--threads 2] [--device cpu] [--json]

Data: the built-in world (``tubenerf_flow.world``): the T1 figure-eight at 640x480 (the paper's
mapping resolution) with the true camera (90 deg HFOV, k1 = -0.05) and the nominal 45-degree
extrinsic; every 8th frame is held out. The scene box comes from the camera centres and
"sparse points" unprojected from PyBullet's depth buffer on a coarse pixel grid of each
training frame (what COLMAP's sparse model gives the pipeline).

Reported for both fields, trained for the same wall time in this process:
held-out PSNR at 128x96 (frames area-averaged from 640x480) and at the training resolution,
SSIM at 128x96, PSNR at poses sampled within +-0.3 m / +-0.1 rad of the path (the views the
augmentation asks for), train seconds, render images/s at 128x96 (best of 3 passes over the
held-out poses), model MB.

The tube's ground truth is made as the held-out frames are: world renders at 640x480
area-averaged to 128x96 (a sensor integrates over its pixel). ``psnr_tube_direct_128_db``
compares with the world rendered at 128x96 instead (2x supersampled, as the evaluation's world
camera renders); that truth keeps aliased texture which the area average removes (the two truths
are 27.6 dB apart), so it reads about 1.4 dB lower.

Timings depend on the load of the machine: rerun the baseline in the same process, never
compare across runs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pybullet as p
import torch
import torch.nn.functional as F
from torch import nn

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tubenerf_flow.camera import Camera  # noqa: E402
from tubenerf_flow.control.trajectories import reference  # noqa: E402
from tubenerf_flow.frames import T_IB, camera_extrinsic, perturb_pose  # noqa: E402
from tubenerf_flow.nerf.field import SceneBox, ray_box, scene_box  # noqa: E402
from tubenerf_flow.nerf.io import save  # noqa: E402
from tubenerf_flow.nerf.rays import Rays, camera_directions, world_rays  # noqa: E402
from tubenerf_flow.nerf.render import detail_ratio, psnr, render, ssim  # noqa: E402
from tubenerf_flow.nerf.train import NerfConfig, fit, prepare_data  # noqa: E402
from tubenerf_flow.world.renderer import (GL_FROM_CV, RenderSettings, default_camera,  # noqa: E402
                                        opengl_projection, render as world_render)
from tubenerf_flow.world.scene import SceneConfig, build_scene  # noqa: E402


# --- data ------------------------------------------------------------------------------------
def flight_states(n_frames: int) -> np.ndarray:
    """States (n_frames, 8) evenly spaced in time along T1 (the expert tracks it within cm)."""
    x_des = reference("T1")
    idx = np.linspace(0, len(x_des) - 1, n_frames).round().astype(int)
    return x_des[idx]


def depth_points(client: int, camera: Camera, T_IC: np.ndarray, grid_w: int = 32) -> np.ndarray:
    """World points (M, 3) seen by a coarse pinhole grid from T_IC (PyBullet depth buffer)."""
    cam = Camera.from_fov(grid_w, grid_w * 3 // 4, 2 * math.degrees(math.atan(camera.width / (2 * camera.fx))))
    near, far = 0.03, 80.0
    view = GL_FROM_CV @ np.linalg.inv(T_IC)
    proj = opengl_projection(cam, near, far)
    _, _, _, depth, _ = p.getCameraImage(cam.width, cam.height, viewMatrix=view.T.reshape(-1).tolist(),
                                         projectionMatrix=proj.T.reshape(-1).tolist(),
                                         renderer=p.ER_TINY_RENDERER, physicsClientId=client)
    zb = np.asarray(depth, dtype=float).reshape(cam.height, cam.width)
    z = far * near / (far - (far - near) * zb)  # OpenGL depth buffer -> metric depth along the axis
    keep = zb < 0.9999
    rays = cam.unproject(cam.pixel_centers())  # unit-z, pinhole (distortion does not matter here)
    pts_c = rays[keep] * z[keep][:, None]
    return (T_IC[:3, :3] @ pts_c.T).T + T_IC[:3, 3]


def tube_poses(states: np.ndarray, t_bc: np.ndarray, rng: np.random.Generator, n: int) -> np.ndarray:
    """T_IC (n, 4, 4) at path states moved by U(+-0.3 m) and rotated by U(+-0.1 rad) per axis."""
    out = []
    for i in rng.integers(0, len(states), n):
        t_ib = perturb_pose(T_IB(states[i]), rng.uniform(-0.1, 0.1, 3), np.zeros(3))
        t_ib[:3, 3] += rng.uniform(-0.3, 0.3, 3)
        out.append(t_ib @ t_bc)
    return np.stack(out)


def area(images: np.ndarray, cam: Camera) -> np.ndarray:
    return np.stack([cv2.resize(im, (cam.width, cam.height), interpolation=cv2.INTER_AREA) for im in images])


def capture(poses, hold, states, t_bc, cam: Camera, small: Camera, n_tube: int):
    """World renders: mapping frames (N, 480, 640, 3), sparse points, tube poses, their frames at
    ``cam`` area-averaged to ``small`` and their frames rendered at ``small``."""
    client = p.connect(p.DIRECT)
    try:
        build_scene(client, SceneConfig())
        t = time.perf_counter()
        settings = RenderSettings()
        images = np.stack([world_render(client, cam, T, settings) for T in poses])
        capture_s = time.perf_counter() - t
        points = np.concatenate([depth_points(client, cam, T) for T in poses[~hold]])
        tube_T = tube_poses(states, t_bc, np.random.default_rng(0), n_tube)
        tube_gt = area(np.stack([world_render(client, cam, T, settings) for T in tube_T]), small)
        tube_direct = np.stack([world_render(client, small, T, settings) for T in tube_T])
    finally:
        p.disconnect(client)
    return images, points, tube_T, tube_gt, tube_direct, capture_s


# --- the baseline: a plain dense grid sampled with grid_sample ------------------------------------
class DenseGrid(nn.Module):
    """Density + RGB on one dense grid, uniform samples on every ray, no skipping, one level."""

    def __init__(self, box: SceneBox, voxel_m: float, n_samples: int):
        super().__init__()
        self.register_buffer("lo", torch.tensor(box.lo, dtype=torch.float32))
        self.register_buffer("hi", torch.tensor(box.hi, dtype=torch.float32))
        shape = [int(math.ceil(s / voxel_m)) + 1 for s in box.size_m]
        self.grid = nn.Parameter(torch.zeros(1, 4, *shape[::-1]))  # (1, C, Z, Y, X) for grid_sample
        self.n_samples = n_samples
        self.shift = math.log(math.expm1(1e-3))

    def colour(self, rays: Rays, jitter: torch.Tensor) -> torch.Tensor:
        t0, t1 = ray_box(rays, self.lo, self.hi, 0.05)
        t1 = torch.maximum(t1, t0 + 1e-3)
        u = (torch.arange(self.n_samples, device=t0.device) + jitter[:, None]) / self.n_samples
        ts = t0[:, None] + (t1 - t0)[:, None] * u
        delta = ((t1 - t0) / self.n_samples)[:, None]
        pts = rays.origins[:, None] + ts[..., None] * rays.dirs[:, None]
        g = ((pts - self.lo) / (self.hi - self.lo)) * 2 - 1
        raw = F.grid_sample(self.grid, g.view(1, -1, 1, 1, 3), align_corners=True).view(4, *ts.shape)
        sigma = F.softplus(raw[0] + self.shift) / 0.05
        rgb = torch.sigmoid(raw[1:]).permute(1, 2, 0)
        sd = sigma * delta
        w = torch.exp(-(torch.cumsum(sd, 1) - sd)) * (1 - torch.exp(-sd))
        return (w[..., None] * rgb).sum(1) + torch.exp(-sd.sum(1))[:, None]  # white background

    @torch.no_grad()
    def render(self, poses: np.ndarray, camera: Camera, chunk: int = 8192) -> np.ndarray:
        dev = self.grid.device
        dirs = camera_directions(camera, str(dev))
        out = []
        for pose in poses:
            rays = world_rays(dirs, torch.as_tensor(pose[None], dtype=torch.float32, device=dev))
            cols = [self.colour(Rays(rays.origins[i:i + chunk], rays.dirs[i:i + chunk]),
                                torch.full((min(chunk, len(dirs) - i),), 0.5, device=dev))
                    for i in range(0, len(dirs), chunk)]
            out.append(torch.cat(cols).view(camera.height, camera.width, 3))
        return (torch.stack(out).clamp(0, 1) * 255 + 0.5).to(torch.uint8).cpu().numpy()


def train_dense(images, poses, cam, box, train_width, seconds, voxel_m=0.064, n_samples=192, batch=1024,
                lr=0.1, seed=0, device: str = "cpu") -> tuple[DenseGrid, int]:
    data = prepare_data(images, poses, cam, train_width, device)
    model = DenseGrid(box, voxel_m, n_samples).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=lr, betas=(0.9, 0.99), fused=True)
    gen = torch.Generator().manual_seed(seed)
    end, steps = time.monotonic() + seconds, 0
    while time.monotonic() < end:
        idx = torch.randint(0, len(data.colors), (batch,), generator=gen).to(device)
        rgb = model.colour(Rays(data.rays.origins[idx], data.rays.dirs[idx]),
                           torch.rand(batch, generator=gen).to(device))
        loss = ((rgb - data.colors[idx]) ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        steps += 1
    return model, steps


# --- evaluation ------------------------------------------------------------------------------------
def evaluate(render_fn, hold_poses, gt_small, gt_train, small, train_cam, tube_T, tube_gt, tube_direct) -> dict:
    render_fn(hold_poses[:1], small)  # warm caches
    best_s = math.inf
    for _ in range(3):  # best of 3 passes: the machine's other load only ever slows a pass down
        t = time.perf_counter()
        pred_small = render_fn(hold_poses, small)
        best_s = min(best_s, time.perf_counter() - t)
    fps = len(hold_poses) / best_s
    pred_train = render_fn(hold_poses, train_cam)
    pred_tube = render_fn(tube_T, small)
    return {"psnr_holdout_128_db": round(psnr(pred_small, gt_small), 2),
            "psnr_holdout_train_res_db": round(psnr(pred_train, gt_train), 2),
            "ssim_holdout_128": round(ssim(pred_small, gt_small), 4),
            "detail_ratio_holdout_128": round(detail_ratio(pred_small, gt_small), 4),
            "psnr_tube_128_db": round(psnr(pred_tube, tube_gt), 2),
            "psnr_tube_direct_128_db": round(psnr(pred_tube, tube_direct), 2),
            "render_images_per_s_128": round(fps, 1)}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="training wall time of each field")
    ap.add_argument("--frames", type=int, default=100, help="mapping frames along T1 (every 8th held out)")
    ap.add_argument("--train-width", type=int, default=128, help="training resolution (px wide)")
    ap.add_argument("--tube-views", type=int, default=32, help="poses sampled around the path")
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    ap.add_argument("--device", default="cpu", help="torch device of both fields, e.g. cuda (the issue's GPU "
                                                  "target: --device cuda --minutes 2)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the dense grid_sample baseline")
    ap.add_argument("--data-cache", default="", help="npz file to keep the captured flight in between runs")
    ap.add_argument("--json", action="store_true", help="print the results as one JSON line last")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    budget_s = 60.0 * args.minutes

    cam = default_camera(640, 480)
    small = cam.scaled(128, 96)
    train_cam = cam.scaled(args.train_width, args.train_width * 3 // 4)
    t_bc = camera_extrinsic(45.0)
    states = flight_states(args.frames)
    poses = np.stack([T_IB(x) @ t_bc for x in states])
    hold = np.arange(len(poses)) % 8 == 4
    cache = Path(args.data_cache) if args.data_cache else None
    if cache is not None and cache.is_file():
        d = np.load(cache)
        if "tube_direct" not in d or len(d["images"]) != len(poses) or len(d["tube_T"]) != args.tube_views:
            raise SystemExit(f"{cache} holds another flight or an older capture: delete it, or pass matching "
                             f"--frames/--tube-views")
        images, points, tube_T, tube_gt, tube_direct = (d[k] for k in ("images", "points", "tube_T", "tube_gt",
                                                                       "tube_direct"))
        capture_s = float(d["capture_s"])
    else:
        images, points, tube_T, tube_gt, tube_direct, capture_s = capture(poses, hold, states, t_bc, cam, small,
                                                                          args.tube_views)
        if cache is not None:
            np.savez(cache, images=images, points=points, tube_T=tube_T, tube_gt=tube_gt, tube_direct=tube_direct,
                     capture_s=capture_s)
    box = scene_box(poses[:, :3, 3], points, margin_m=0.2)
    gt_small, gt_train = area(images[hold], small), area(images[hold], train_cam)
    results: dict = {"frames": len(poses), "held_out": int(hold.sum()), "capture_s_640": round(capture_s, 1),
                     "box_lo": [round(v, 2) for v in box.lo], "box_hi": [round(v, 2) for v in box.hi],
                     "threads": args.threads, "device": args.device, "train_width": args.train_width}

    cfg = NerfConfig(train_width=args.train_width, steps=(300, 1200, 12000))
    t = time.perf_counter()
    field = fit(images[~hold], poses[~hold], cam, box, cfg, device=args.device, time_budget_s=budget_s)
    ours = {"train_s": round(time.perf_counter() - t, 1), "steps": field.fit_report["steps"],
            "samples_per_ray": [round(v, 1) for v in field.fit_report["samples_per_ray"]],
            "occupancy": round(field.fit_report["render_occupancy"], 4), "rows": field.n_rows}
    ours.update(evaluate(lambda T, c: render(field, T, c), poses[hold], gt_small, gt_train, small, train_cam,
                         tube_T, tube_gt, tube_direct))
    with tempfile.TemporaryDirectory() as tmp:
        save(field, tmp, cam, cfg)
        ours["model_mb"] = round(sum(f.stat().st_size for f in Path(tmp).iterdir()) / 1e6, 2)
    results["sparse_voxel"] = ours

    if not args.no_baseline:
        t = time.perf_counter()
        dense, steps = train_dense(images[~hold], poses[~hold], cam, box, args.train_width, ours["train_s"],
                                   device=args.device)
        base = {"train_s": round(time.perf_counter() - t, 1), "steps": steps}
        base.update(evaluate(dense.render, poses[hold], gt_small, gt_train, small, train_cam, tube_T, tube_gt,
                             tube_direct))
        base["model_mb"] = round(dense.grid.numel() * 4 / 1e6, 2)
        results["dense_grid_sample"] = base

    keys = ["psnr_holdout_128_db", "psnr_holdout_train_res_db", "ssim_holdout_128", "detail_ratio_holdout_128",
            "psnr_tube_128_db", "psnr_tube_direct_128_db", "train_s", "render_images_per_s_128", "model_mb"]
    print(f"world T1: {results['frames']} frames 640x480 ({results['held_out']} held out), box {results['box_lo']}"
          f" .. {results['box_hi']}, train width {args.train_width}, {args.threads} threads, device {args.device}")
    print(f"{'metric':28s} {'sparse voxel':>14s} {'dense grid':>12s} {'ratio':>8s}")
    for k in keys:
        a = results["sparse_voxel"].get(k)
        b = results.get("dense_grid_sample", {}).get(k)
        ratio = f"{a / b:8.2f}" if isinstance(b, (int, float)) and b else ""
        print(f"{k:28s} {a!s:>14s} {b!s:>12s} {ratio}")
    print(f"sparse voxel: steps {ours['steps']}, samples/ray {ours['samples_per_ray']}, "
          f"occupied {ours['occupancy']:.2%} of the box, {ours['rows']} vertices")
    if args.json:
        print(json.dumps(results))
    return results


if __name__ == "__main__":
    import recording
    recording.record("nerf", main)
