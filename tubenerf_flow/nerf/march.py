"""Ray marching with empty-space skipping: sphere tracing through the occupancy distance field,
then short windows of equally spaced samples of which only the occupied ones are evaluated.

Each ray alternates two moves until it leaves the box (or, when rendering, until its
transmittance T drops below ``t_min``: early ray termination):

1. *jump*: skip the samples within the free distance ``(d(p) - 1) * dist_cell_m`` read from the
   chessboard distance transform of the occupancy grid (d in cells between cell centres; the
   1 covers half of the point's cell and half of the occupied one);
2. *window*: take the next ``window`` samples of the ray's grid t0 + j * step_m (t0 = entry
   point + offset: 0.5 step when rendering, a random jitter in training), evaluate the field
   only where the sample's cell is occupied, and composite them (the module docstring of
   :mod:`tubenerf_flow.nerf.field` has the equations).

Transmittance is the exponential of an exclusive cumulative sum of sigma * delta (stable, and
differentiable through ``cumsum``), never a product of (1 - alpha).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

from tubenerf_flow.nerf.field import CellBlocks, Field, ray_box
from tubenerf_flow.nerf.rays import Rays


@dataclass(frozen=True)
class MarchSettings:
    """How rays are sampled."""

    step_m: float
    """Spacing of samples along a ray, m (about half a voxel)."""
    window: int = 16
    """Samples taken after each jump."""
    near_m: float = 0.05
    """Samples start this far from the camera, m."""
    max_jumps: int = 8
    """Jump iterations before each window; a ray not yet at an occupied cell then takes its window
    where it is (its samples are checked for occupancy anyway), so this only trades jump
    iterations for windows on rays that graze surfaces."""
    min_jump: float | None = None
    """A ray stops jumping where the guaranteed-free run is shorter than this many samples
    (default: half a window)."""
    t_min: float = 1e-3
    """Rendering stops a ray when its transmittance falls below this (early termination)."""
    max_samples: int = 256
    """Training: at most this many sample slots per ray (windows x window)."""


def _flat_index(ui: torch.Tensor, sy: int, sz: int) -> torch.Tensor:
    """Row-major flat index ui[..., 0] sy + ui[..., 1] sz + ui[..., 2] of int32 cells (..., 3), summed in
    place into one temporary (3x faster than the expression, which allocates per operator)."""
    flat = ui[..., 0] * sy
    flat.add_(ui[..., 1], alpha=sz)
    return flat.add_(ui[..., 2])


def _skip_free(field: Field, t: torch.Tensor, a_dist: torch.Tensor, b_dist: torch.Tensor, t_end: torch.Tensor,
               s: MarchSettings) -> torch.Tensor:
    """Samples (A,) to skip from the sample at t: (A,) through free space (the *jump*).

    a_dist, b_dist: (A, 3) map t to distance-grid cell coordinates, u(t) = a + t b. A whole
    number of sample steps is skipped, so every ray stays on its own sample grid and a render
    with jumps evaluates exactly the samples a plain march through the occupancy grid would.
    A ray stops jumping at an occupied distance cell, where the guaranteed-free run is shorter
    than ``s.min_jump`` samples (the window's own occupancy checks are then cheaper than jumps),
    past t_end, or after ``max_jumps`` iterations.
    """
    skip = torch.zeros_like(t)
    min_jump = 0.5 * s.window if s.min_jump is None else s.min_jump
    sub = torch.arange(t.numel(), device=t.device)
    dy, dz = int(field.dist_strides[0]), int(field.dist_strides[1])
    ti, ai, bi = t, a_dist, b_dist
    for _ in range(s.max_jumps):
        flat = _flat_index(torch.addcmul(ai, ti.unsqueeze(-1), bi).to(torch.int32), dy, dz)
        free_m = (field.dist_padded.index_select(0, flat).float() - 1.0) * field.dist_cell_m
        n = torch.floor(free_m / s.step_m)
        go = n >= min_jump
        ti = ti + torch.where(go, n, torch.zeros_like(n)) * s.step_m
        skip.index_add_(0, sub, torch.where(go, n, torch.zeros_like(n)))
        keep = torch.nonzero(go & (ti < t_end.index_select(0, sub))).squeeze(-1)
        if keep.numel() == 0:
            break
        sub, ti = sub.index_select(0, keep), ti.index_select(0, keep)
        ai, bi = ai.index_select(0, keep), bi.index_select(0, keep)
    return skip


EVAL_CHUNK = 1 << 16
"""Samples a render evaluates at a time: the corner values gathered for a chunk (8 MB) are still in
cache when they are interpolated and activated."""


def _evaluate(n: int, fn: Callable[[slice], tuple[torch.Tensor, torch.Tensor]]) -> tuple[torch.Tensor, torch.Tensor]:
    """(sigma (n,), colour (n, 3)) of n samples, from ``fn(k)`` on slices k of at most EVAL_CHUNK."""
    if n <= EVAL_CHUNK:
        return fn(slice(0, n))
    parts = [fn(slice(i, i + EVAL_CHUNK)) for i in range(0, n, EVAL_CHUNK)]
    return torch.cat([q[0] for q in parts]), torch.cat([q[1] for q in parts])


@torch.no_grad()
def render_rays(field: Field, rays: Rays, s: MarchSettings,
                on_weights: Callable[[torch.Tensor, torch.Tensor], None] | None = None,
                blocks: CellBlocks | None = None) -> torch.Tensor:
    """Colour (R, 3) in [0, 1] of R rays; deterministic (samples at the middle of each step).

    ``on_weights(points (S, 3), weights (S,))`` sees the compositing weight T_i alpha_i of every
    evaluated sample (used to rebuild the occupancy grid from training rays). ``blocks`` (from
    :meth:`Field.blocks`, current for this field) switches to the cached corner values: same
    result up to float rounding, fewer gathers. The state of the rays still marching is kept
    compacted (one gather per array when rays finish), not re-gathered every step.
    """
    n = rays.origins.shape[0]
    dev = rays.origins.device
    t_near, t_far = ray_box(rays, field.lo, field.hi, s.near_m)
    rgb = torch.zeros(n, 3, device=dev)
    trans_all = torch.ones(n, device=dev)
    offsets = torch.arange(s.window, device=dev, dtype=torch.float32) * s.step_m
    ids = torch.nonzero(t_near + 0.5 * s.step_m < t_far).squeeze(-1)
    o = rays.origins.index_select(0, ids) - field.lo
    d = rays.dirs.index_select(0, ids)
    state = [t_near.index_select(0, ids) + 0.5 * s.step_m,  # t of the next sample
             t_far.index_select(0, ids), o / field.occ_cell_m, d / field.occ_cell_m,
             o / field.dist_cell_m, d / field.dist_cell_m, torch.ones(ids.numel(), device=dev)]
    sy, sz = int(field.occ_strides[0]), int(field.occ_strides[1])
    while ids.numel():
        t, te, ao, bo, ad, bd, trans = state
        t = t + _skip_free(field, t, ad, bd, te, s) * s.step_m
        ts = t.unsqueeze(-1) + offsets
        inside = ts < te.unsqueeze(-1)
        u = torch.addcmul(ao.unsqueeze(1), torch.minimum(ts, te.unsqueeze(-1)).unsqueeze(-1), bo.unsqueeze(1))
        flat = _flat_index(u.to(torch.int32), sy, sz).view(-1)  # u >= 0 in the closed box: truncation is the floor
        occ = field.occ_padded.index_select(0, flat) & inside.view(-1)
        sel = torch.nonzero(occ).squeeze(-1)  # flat (ray, slot) of the samples to evaluate
        if sel.numel():
            a = sel // s.window
            t_sel = ts.view(-1).index_select(0, sel)
            if blocks is None or on_weights is not None:
                r = ids.index_select(0, a)
                pts = torch.addcmul(rays.origins.index_select(0, r), t_sel.unsqueeze(-1), rays.dirs.index_select(0, r))
            if blocks is None:
                sigma, c = _evaluate(sel.numel(), lambda k: field.sigma_rgb(pts[k]))
            else:
                u_flat = u.view(-1, 3)

                def in_cells(k: slice) -> tuple[torch.Tensor, torch.Tensor]:
                    frac = torch.frac(u_flat.index_select(0, sel[k])).clamp_(0.0, 1.0)  # u >= 0: frac = u - ui
                    rows = blocks.cell_row.index_select(0, flat.index_select(0, sel[k])).long()
                    return field.activate(field.raw_in_cells(blocks, rows, frac))
                sigma, c = _evaluate(sel.numel(), in_cells)
            sd_sel = sigma * s.step_m
            sd = torch.zeros(ts.numel(), device=dev).index_put_((sel,), sd_sel).view_as(ts)
            cum = torch.cumsum(sd, dim=1)
            w = trans.index_select(0, a) * torch.exp(-(cum.view(-1).index_select(0, sel) - sd_sel)) \
                * (1 - torch.exp(-sd_sel))
            rgb.index_add_(0, ids.index_select(0, a), w.unsqueeze(-1) * c)
            if on_weights is not None:
                on_weights(pts, w)
            trans = trans * torch.exp(-cum[:, -1])
            trans_all.index_copy_(0, ids, trans)
        t = t + s.window * s.step_m
        keep = torch.nonzero((trans > s.t_min) & (t < te)).squeeze(-1)
        ids = ids.index_select(0, keep)
        state = [x.index_select(0, keep) for x in (t, te, ao, bo, ad, bd, trans)]
    return rgb + trans_all.unsqueeze(-1) * field.background(rays.dirs)


@dataclass
class Samples:
    """Training samples of R rays, packed ray-major (each ray's samples contiguous, t increasing)."""

    ray: torch.Tensor
    """(S,) ray of each sample, non-decreasing."""
    t: torch.Tensor
    """(S,) distance along the ray, m."""
    first: torch.Tensor
    """(S,) index of the first sample of the same ray."""


@torch.no_grad()
def train_samples(field: Field, rays: Rays, s: MarchSettings, jitter: torch.Tensor) -> Samples:
    """Occupied samples of R rays for a training step (no density evaluation, no termination).

    ``jitter`` (R,) in [0, 1) shifts each ray's sample grid (stratified sampling). At most
    ``s.max_samples // s.window`` windows per ray.
    """
    dev = rays.origins.device
    t_near, t_far = ray_box(rays, field.lo, field.hi, s.near_m)
    t_start = t_near + jitter * s.step_m
    offsets = torch.arange(s.window, device=dev, dtype=torch.float32) * s.step_m
    ids = torch.nonzero(t_start < t_far).squeeze(-1)
    o = rays.origins.index_select(0, ids) - field.lo
    d = rays.dirs.index_select(0, ids)
    state = [t_start.index_select(0, ids), t_far.index_select(0, ids), o / field.occ_cell_m, d / field.occ_cell_m,
             o / field.dist_cell_m, d / field.dist_cell_m]
    sy, sz = int(field.occ_strides[0]), int(field.occ_strides[1])
    rays_l, ts_l = [], []
    for _ in range(max(1, s.max_samples // s.window)):
        if ids.numel() == 0:
            break
        t, te, ao, bo, ad, bd = state
        t = t + _skip_free(field, t, ad, bd, te, s) * s.step_m
        ts = t.unsqueeze(-1) + offsets
        u = torch.addcmul(ao.unsqueeze(1), torch.minimum(ts, te.unsqueeze(-1)).unsqueeze(-1), bo.unsqueeze(1))
        flat = _flat_index(u.to(torch.int32), sy, sz).view(-1)
        occ = field.occ_padded.index_select(0, flat) & (ts < te.unsqueeze(-1)).view(-1)
        sel = torch.nonzero(occ).squeeze(-1)
        rays_l.append(ids.index_select(0, sel // s.window))
        ts_l.append(ts.view(-1).index_select(0, sel))
        t = t + s.window * s.step_m
        keep = torch.nonzero(t < te).squeeze(-1)
        ids = ids.index_select(0, keep)
        state = [x.index_select(0, keep) for x in (t, te, ao, bo, ad, bd)]
    if not rays_l:
        e = torch.zeros(0, dtype=torch.long, device=dev)
        return Samples(e, torch.zeros(0, device=dev), e)
    ray, ts = torch.cat(rays_l), torch.cat(ts_l)
    # Rounds are appended in order, and within a round samples are ray-major with t increasing:
    # a stable sort by ray gives ray-major order with t increasing along each ray.
    ray, order = torch.sort(ray, stable=True)
    return Samples(ray, ts[order], segment_first(ray))


def segment_first(ray: torch.Tensor) -> torch.Tensor:
    """(S,) index of the first element of each element's run in a non-decreasing ray: (S,)."""
    if ray.numel() == 0:
        return ray.clone()
    pos = torch.arange(ray.numel(), device=ray.device)
    starts = torch.ones_like(ray, dtype=torch.bool)
    starts[1:] = ray[1:] != ray[:-1]
    return torch.cummax(torch.where(starts, pos, torch.zeros_like(pos)), dim=0).values


def exclusive_segment_cumsum(x: torch.Tensor, first: torch.Tensor) -> torch.Tensor:
    """sum_{j < i, same segment} x_j for packed segments x: (S,) (float64 accumulation)."""
    cs = torch.cumsum(x.double(), dim=0)
    excl = cs - x.double()
    return (excl - excl.index_select(0, first)).to(x.dtype)


@dataclass
class Composite:
    """Differentiable composite of a training batch."""

    rgb: torch.Tensor
    """(R, 3) rendered colour."""
    weights: torch.Tensor
    """(S,) T_i alpha_i of each sample."""
    sigma: torch.Tensor
    """(S,) density of each sample, 1/m."""
    colors: torch.Tensor
    """(S, 3) colour of each sample."""
    points: torch.Tensor
    """(S, 3) sample positions, m."""
    trans_out: torch.Tensor
    """(R,) transmittance left when the ray leaves the box (the background's share)."""


def composite_samples(field: Field, rays: Rays, smp: Samples, step_m: float) -> Composite:
    """Evaluate the field at the samples and composite them, with gradients (eq. 3)."""
    n = rays.origins.shape[0]
    dev = rays.origins.device
    pts = rays.origins.index_select(0, smp.ray) + smp.t.unsqueeze(-1) * rays.dirs.index_select(0, smp.ray)
    sigma, colors = field.sigma_rgb(pts)
    sd = sigma * step_m
    trans_in = torch.exp(-exclusive_segment_cumsum(sd, smp.first))
    w = trans_in * (1 - torch.exp(-sd))
    rgb = torch.zeros(n, 3, device=dev).index_add(0, smp.ray, w.unsqueeze(-1) * colors)
    tau = torch.zeros(n, device=dev).index_add(0, smp.ray, sd)
    trans_out = torch.exp(-tau)
    rgb = rgb + trans_out.unsqueeze(-1) * field.background(rays.dirs)
    return Composite(rgb, w, sigma, colors, pts, trans_out)


def distortion_loss(w: torch.Tensor, t: torch.Tensor, first: torch.Tensor, n_rays: int,
                    step_m: float) -> torch.Tensor:
    """Mip-NeRF 360's distortion loss, summed per ray and averaged over n_rays.

    For packed samples (weights w: (S,), distances t: (S,) increasing within each ray segment),
    L = sum_{i,j} w_i w_j |t_i - t_j| + 1/3 sum_i w_i^2 delta, computed in O(S) with segment
    cumulative sums (DirectVoxGO v2): sum_{i,j} = 2 sum_i w_i (t_i W_{<i} - S_{<i}) with
    W_{<i} = sum_{j<i} w_j and S_{<i} = sum_{j<i} w_j t_j. Distances in metres (loss per metre).
    """
    w_before = exclusive_segment_cumsum(w, first)
    wt_before = exclusive_segment_cumsum(w * t, first)
    inter = 2 * (w * (t * w_before - wt_before)).sum()
    intra = (w * w).sum() * step_m / 3
    return (inter + intra) / max(1, n_rays)
