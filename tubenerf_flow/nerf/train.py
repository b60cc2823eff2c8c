"""Fitting the radiance field to posed frames: coarse-to-fine, occupancy-skipped, regularized.

Schedule (DirectVoxGO's coarse-to-fine with Plenoxels-style sparse allocation):

1. a dense grid at ``voxel_m[0]`` with every occupancy cell open;
2. every ``occ_every`` steps and at the end of each level, the occupancy grid is rebuilt from
   the training rays themselves: a cell stays open only if some training ray gives one of its
   samples a compositing weight T_i alpha_i above ``occ_threshold`` (this removes free space,
   floaters that no ray needs, and everything hidden behind surfaces);
3. the next level allocates vertices at ``voxel_m[l]`` only near open cells and starts from the
   trilinear resampling of the previous one.

Loss per batch of rays r with pixel colour C_gt(r):

    L = mean_r |C(r) - C_gt(r)|^2 + w_dist L_dist + w_tv_sigma TV(raw sigma) + w_tv_rgb TV(rgb logits)
        + w_sparsity mean_i alpha_i + w_opacity mean_r T_N(r)

with mip-NeRF 360's distortion loss L_dist (compact weights: surface-first rendering works),
the transmittance T_N left at the box exit (the box encloses the room: rays end on a surface
instead of mixing fog with the background),
and the total variation TV over a random subset of allocated vertices and their +x, +y, +z
neighbours.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field as dc_field
from typing import Callable

import cv2
import numpy as np
import torch

from tubenerf_flow.camera import Camera
from tubenerf_flow.nerf.config import NerfConfig
from tubenerf_flow.nerf.field import Field, GradSink, NerfError, SceneBox
from tubenerf_flow.nerf.march import (MarchSettings, composite_samples, distortion_loss, render_rays,
                                      train_samples)
from tubenerf_flow.nerf.rays import Rays, camera_directions, world_rays

ProgressFn = Callable[[int, int, float], None]
EARLY_LEVEL_SHARE = 0.15
"""Under a time budget, level l < last must end by (l + 1) * 15 % of it; the last level gets the rest."""


@dataclass
class TrainData:
    """Every training pixel as a ray with its colour, on the training device."""

    rays: Rays
    """N*H*W rays, frame-major then row-major."""
    colors: torch.Tensor
    """(N*H*W, 3) pixel colours in [0, 1]."""
    camera: Camera
    """The camera at the training resolution."""
    n_frames: int
    """N."""


def prepare_data(images: np.ndarray, c2w: np.ndarray, camera: Camera, train_width: int | None,
                 device: str | torch.device) -> TrainData:
    """Resize (area filter) the frames to the training resolution and cast every pixel's ray."""
    images = np.asarray(images)
    c2w = np.asarray(c2w, dtype=np.float64)
    if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != np.uint8:
        raise NerfError(f"images must be (N, H, W, 3) uint8, got {images.shape} {images.dtype}")
    if c2w.shape != (images.shape[0], 4, 4):
        raise NerfError(f"c2w must be ({images.shape[0]}, 4, 4) camera-to-world poses, got {c2w.shape}")
    if images.shape[1:3] != (camera.height, camera.width):
        raise NerfError(f"images are {images.shape[2]}x{images.shape[1]} but the camera is "
                        f"{camera.width}x{camera.height}: pass the camera the frames were taken with")
    if train_width is not None and train_width != camera.width:
        h = int(round(camera.height * train_width / camera.width))
        images = np.stack([cv2.resize(im, (train_width, h), interpolation=cv2.INTER_AREA) for im in images])
        camera = camera.scaled(train_width, h)
    dirs_c = camera_directions(camera, device)
    rays = world_rays(dirs_c, torch.as_tensor(c2w, dtype=torch.float32, device=device))
    colors = torch.as_tensor(images, device=device).reshape(-1, 3).float() / 255.0
    return TrainData(rays, colors, camera, images.shape[0])


def _subset(rays: Rays, idx: torch.Tensor) -> Rays:
    return Rays(rays.origins.index_select(0, idx), rays.dirs.index_select(0, idx))


@torch.no_grad()
def add_tv_grad_(field: Field, sink: GradSink, gen: torch.Generator, n: int, weight_density: float,
                 weight_color: float) -> float:
    """Total variation over ``n`` random vertices and their +x/+y/+z neighbours, its gradient
    added to ``sink`` (closed form: no autograd graph, one scatter).

    TV = sum_axes [w_sigma mean (d raw_sigma)^2 + w_rgb mean_{pairs, channels} (d rgb_logit)^2]
    over allocated neighbour pairs; returns its value.
    """
    dev = field.table.device
    rows = torch.randint(1, field.n_rows + 1, (min(n, field.n_rows),), generator=gen, device="cpu").to(dev)
    v = field.vertices.index_select(0, rows - 1)
    nx, ny, nz = field.vert_shape
    coords = (v // (ny * nz), (v // nz) % ny, v % nz)
    table = field.table.detach()
    f0 = table.index_select(0, rows)
    scale = torch.tensor([weight_density] + [weight_color / 3] * 3, device=dev)
    value, idx_l, grad_l = 0.0, [], []
    for c, st, sz in zip(coords, (ny * nz, nz, 1), (nx, ny, nz)):
        nb = field.index.index_select(0, (v + st).clamp(max=field.index.numel() - 1)).long()
        ok = (c < sz - 1) & (nb > 0)
        diff = (table.index_select(0, nb) - f0) * ok.unsqueeze(-1)
        w = scale / ok.sum().clamp(min=1)
        value += float((diff * diff * w).sum())
        g = 2 * diff * w
        idx_l += [nb, rows]
        grad_l += [g, -g]
    sink.add(torch.cat(idx_l), torch.cat(grad_l))
    return value


@torch.no_grad()
def rebuild_occupancy(field: Field, data: TrainData, config: NerfConfig, stride: int | None = None,
                      chunk_rays: int = 1 << 16) -> float:
    """Keep the cells where a training ray puts weight >= occ_threshold; returns the open fraction.

    The rays are those of every ``stride``-th pixel (default ``config.occ_sweep_stride``) of
    every training frame, rendered without jitter.
    """
    cam = data.camera
    s = config.occ_sweep_stride if stride is None else stride
    sub = torch.zeros(cam.height, cam.width, dtype=torch.bool)
    sub[s // 2::s, s // 2::s] = True
    pix = torch.nonzero(sub.reshape(-1)).squeeze(-1)
    idx = (torch.arange(data.n_frames)[:, None] * (cam.height * cam.width) + pix[None]).reshape(-1)
    idx = idx.to(field.table.device)
    maxw = torch.zeros(field.occupancy.numel(), device=field.table.device)
    settings = MarchSettings(step_m=field.step_m, window=field.window, near_m=config.near_m, t_min=1e-4)

    def on_weights(pts: torch.Tensor, w: torch.Tensor) -> None:
        maxw.scatter_reduce_(0, field.cell_of(pts), w, reduce="amax")

    for b in range(0, idx.numel(), chunk_rays):
        render_rays(field, _subset(data.rays, idx[b:b + chunk_rays]), settings, on_weights)
    occ = (maxw.view(field.occ_shape) >= config.occ_threshold) & field.occupancy
    if occ.any():
        field.set_occupancy(occ)
    return float(field.occupancy.float().mean())


@dataclass
class _Level:
    index: int
    steps: int
    deadline: float


def _train_level(field: Field, data: TrainData, config: NerfConfig, level: _Level, gen: torch.Generator,
                 step0: int, total: int, progress: ProgressFn | None) -> tuple[int, float, float]:
    """Optimize one level; returns (steps done, last photometric loss, mean samples per ray)."""
    opt = torch.optim.Adam([{"params": [field.table], "lr": config.lr},
                            {"params": [field.env], "lr": config.lr_env}],
                           betas=(0.9, 0.99), eps=1e-15, fused=True)
    base_lrs = [config.lr, config.lr_env]
    settings = MarchSettings(step_m=field.step_m, window=field.window, near_m=config.near_m,
                             max_samples=config.max_train_samples)
    n_rays = data.colors.shape[0]
    dev = field.table.device
    loss_v, done, n_samples = float("nan"), 0, 0
    t_level = time.monotonic()
    sink = field.grad_sink = GradSink(field.table.detach())  # the table's gradient, written row by row
    for it in range(level.steps):
        now = time.monotonic()
        if now > level.deadline:
            break
        # anneal by steps, or by time when a budget cuts the level short
        frac = max(it / max(1, level.steps), (now - t_level) / max(1e-9, level.deadline - t_level))
        decay = config.lr_decay ** min(1.0, frac)
        for g, lr in zip(opt.param_groups, base_lrs):
            g["lr"] = lr * decay
        idx = torch.randint(0, n_rays, (config.batch_rays,), generator=gen).to(dev)
        jitter = torch.rand(config.batch_rays, generator=gen).to(dev)
        rays = _subset(data.rays, idx)
        smp = train_samples(field, rays, settings, jitter)
        n_samples += smp.ray.numel()
        comp = composite_samples(field, rays, smp, field.step_m)
        loss = ((comp.rgb - data.colors.index_select(0, idx)) ** 2).mean()
        loss_v = float(loss.detach())
        if config.weight_distortion > 0:
            loss = loss + config.weight_distortion * distortion_loss(comp.weights, smp.t, smp.first,
                                                                     config.batch_rays, field.step_m)
        if config.weight_sparsity > 0 and comp.sigma.numel():
            loss = loss + config.weight_sparsity * (1 - torch.exp(-comp.sigma * field.step_m)).mean()
        if config.weight_opacity > 0:
            loss = loss + config.weight_opacity * comp.trans_out.mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if config.weight_tv_density > 0 or config.weight_tv_color > 0:
            add_tv_grad_(field, sink, gen, config.tv_vertices, config.weight_tv_density, config.weight_tv_color)
        field.table.grad = sink.grad
        opt.step()
        sink.clear()
        field.reset_empty_row()
        done = it + 1
        if progress is not None and (step0 + done) % config.progress_every == 0:
            progress(step0 + done, total, loss_v)
        every = config.occ_every_first if level.index == 0 and config.occ_every_first else config.occ_every
        if done % every == 0 and done < level.steps:
            rebuild_occupancy(field, data, config)
    field.grad_sink = None
    return done, loss_v, n_samples / max(1, done * config.batch_rays)


def _check_allocation(field: Field, voxel_m: float, config: NerfConfig) -> None:
    """Refuse a level that would allocate more than ``config.max_vertices`` vertices."""
    est = float(field.occupancy.float().mean()) * float(np.prod(field.box.size_m)) / voxel_m ** 3
    if est > config.max_vertices:
        raise NerfError(
            f"level with voxel_m={voxel_m} would allocate about {est:.3g} vertices (> max_vertices="
            f"{config.max_vertices}): {float(field.occupancy.float().mean()):.1%} of the box is still open; "
            "train the coarser levels longer (steps), shrink the scene box, or use a larger voxel_m")


def fit(images: np.ndarray, c2w: np.ndarray, camera: Camera, box: SceneBox, config: NerfConfig = NerfConfig(),
        device: str | torch.device = "cpu", time_budget_s: float | None = None,
        progress: ProgressFn | None = None) -> Field:
    """Fit a field to frames images: (N, H, W, 3) uint8 taken at c2w: (N, 4, 4) T_IC (OpenCV camera,
    robot world frame) by ``camera`` (with its distortion), inside ``box``.

    The work is ``config.steps`` per level: on CPU the fit is bit-identical for a seed, however
    loaded the machine. ``time_budget_s`` (opt-in, for benchmarks that compare fields at equal
    time) caps the wall time of the optimization instead (the coarse levels may use up to 15 % of
    it each, the last level the rest, and learning rates anneal over the time a level gets; a
    level left without time is skipped; the final occupancy pass comes on top): the result then
    depends on the machine's load. ``field.fit_report`` says what ran: ``steps`` and ``voxel_m``
    per level reached. ``progress(step, total, loss)`` is called every ``config.progress_every`` steps.
    """
    t_start = time.monotonic()
    gen = torch.Generator().manual_seed(config.seed)
    data = prepare_data(images, c2w, camera, config.train_width, device)
    v0 = config.voxel_m[0]
    field = Field.dense(box, v0, config.occ_cell_m, config.alpha_init, config.step_ratio * v0, device,
                        config.env_hw, v0_m=config.step_ratio * config.voxel_m[-1])
    field.window = config.window
    total = sum(config.steps)
    budget = math.inf if time_budget_s is None else float(time_budget_s)
    step0 = 0
    report: dict[str, list] = {k: [] for k in ("voxel_m", "steps", "seconds", "loss", "samples_per_ray",
                                               "occupancy", "rows")}
    for li, (vox, steps) in enumerate(zip(config.voxel_m, config.steps)):
        t_level = time.monotonic()
        last = li == len(config.steps) - 1
        deadline = t_start + (budget if last else budget * EARLY_LEVEL_SHARE * (li + 1))
        if li > 0 and t_level >= deadline:
            break  # out of time: stay at the current level rather than upsample an untrained one
        if li > 0:
            _check_allocation(field, vox, config)
            field = field.upsampled(vox, min(config.occ_cell_m, vox), dist_cell_m=config.occ_cell_m)
            rebuild_occupancy(field, data, config)  # prune the children cells the coarse field leaves empty
        level = _Level(li, steps, deadline)
        done, loss, spr = _train_level(field, data, config, level, gen, step0, total, progress)
        step0 += done
        occ = rebuild_occupancy(field, data, config)
        for k, v in zip(report, (vox, done, time.monotonic() - t_level, loss, spr, occ, field.n_rows)):
            report[k].append(v)
    t_bake = time.monotonic()
    if config.render_occ_factor > 1:
        field.refine_occupancy(config.render_occ_factor)
    rebuild_occupancy(field, data, config, stride=1)
    field.set_distance_cell(field.voxel_m)  # rendered rays jump in voxels, not occ_cell_m (one transform)
    report["bake_seconds"] = time.monotonic() - t_bake
    report["render_occupancy"] = float(field.occupancy.float().mean())
    field.fit_report = report
    return field
