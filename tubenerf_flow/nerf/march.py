"""Ray marching with empty-space skipping: sphere tracing through the occupancy distance field,
then short windows of equally spaced samples of which only the occupied ones are evaluated.

Each ray alternates two moves until it leaves the box (or, when rendering, until its
transmittance T drops below ``t_min``: early ray termination):

1. *jump*: skip the samples within the free distance ``(d(p) - sqrt(3)) * dist_cell_m`` read
   from the Euclidean distance transform of the occupancy grid (d in cells between cell
   centres, so sqrt(3) covers the point's and the occupied cell's extent);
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

from tubenerf_flow.nerf.field import SQRT3, CellBlocks, Field, ray_box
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
    t_min: float = 1e-3
    """Rendering stops a ray when its transmittance falls below this (early termination)."""
    max_samples: int = 256
    """Training: at most this many sample slots per ray (windows x window)."""


@dataclass
class _RayCells:
    """Per-ray affine maps from t to continuous cell coordinates: u(t) = a + t b, (R, 3) each."""

    a_occ: torch.Tensor
    b_occ: torch.Tensor
    a_dist: torch.Tensor
    b_dist: torch.Tensor

    @classmethod
    def of(cls, field: Field, rays: Rays) -> "_RayCells":
        o = rays.origins - field.lo
        return cls(o / field.occ_cell_m, rays.dirs / field.occ_cell_m,
                   o / field.dist_cell_m, rays.dirs / field.dist_cell_m)


def jump(field: Field, cells: _RayCells, t0: torch.Tensor, k: torch.Tensor, t_end: torch.Tensor,
         idx: torch.Tensor, s: MarchSettings) -> None:
    """Advance the sample counters k (R,) in place for the rays idx: (A,) across free space.

    Sample j of ray r sits at t0[r] + j * step_m (t0 holds the ray's offset), so a jump of n
    samples keeps every ray on its own sample grid: a render with jumps evaluates exactly the
    samples a plain march through the occupancy grid would. A ray stops at an occupied distance
    cell, where the guaranteed-free run is shorter than half a window (the window's own occupancy
    checks are then as cheap as more jumps), past t_end, or after ``max_jumps`` iterations.
    """
    min_jump = 0.5 * s.window
    for _ in range(s.max_jumps):
        if idx.numel() == 0:
            break
        ti = t0[idx] + k[idx] * s.step_m
        u = torch.addcmul(cells.a_dist[idx], ti.unsqueeze(-1), cells.b_dist[idx])
        flat = (u.long() * field.dist_strides).sum(-1)
        free_m = (field.dist_padded[flat] - SQRT3) * field.dist_cell_m
        n = torch.floor(free_m / s.step_m)
        go = n >= min_jump
        k[idx] = k[idx] + torch.where(go, n, torch.zeros_like(n))
        idx = idx[go & (ti + n * s.step_m < t_end[idx])]


def _window_cells(field: Field, cells: _RayCells, idx: torch.Tensor, t0: torch.Tensor, k: torch.Tensor,
                  t_end: torch.Tensor, offsets: torch.Tensor, s: MarchSettings):
    """Window samples of rays idx: ts (A, K), cell coordinates u (A, K, 3), their integer part
    (A, K, 3), flat padded cell index (A, K) and the inside mask (A, K)."""
    ts = (t0[idx] + k[idx] * s.step_m).unsqueeze(-1) + offsets * s.step_m
    te = t_end[idx].unsqueeze(-1)
    tc = torch.minimum(ts, te)  # keeps every point in the closed box: truncation finds its cell
    u = torch.addcmul(cells.a_occ[idx].unsqueeze(1), tc.unsqueeze(-1), cells.b_occ[idx].unsqueeze(1))
    ui = u.long()
    return ts, u, ui, (ui * field.occ_strides).sum(-1), ts < te


def _window(field: Field, cells: _RayCells, idx: torch.Tensor, t0: torch.Tensor, k: torch.Tensor,
            t_end: torch.Tensor, offsets: torch.Tensor, s: MarchSettings) -> tuple[torch.Tensor, torch.Tensor]:
    """The next window of rays idx: distances ts (A, K) and the occupied-and-inside mask (A, K)."""
    ts, _, _, flat, inside = _window_cells(field, cells, idx, t0, k, t_end, offsets, s)
    return ts, field.occ_padded[flat] & inside


def _alive(t0: torch.Tensor, k: torch.Tensor, t_end: torch.Tensor, idx: torch.Tensor, step_m: float) -> torch.Tensor:
    return idx[t0[idx] + k[idx] * step_m < t_end[idx]]


@torch.no_grad()
def render_rays(field: Field, rays: Rays, s: MarchSettings,
                on_weights: Callable[[torch.Tensor, torch.Tensor], None] | None = None,
                blocks: CellBlocks | None = None) -> torch.Tensor:
    """Colour (R, 3) in [0, 1] of R rays; deterministic (samples at the middle of each step).

    ``on_weights(points (S, 3), weights (S,))`` sees the compositing weight T_i alpha_i of every
    evaluated sample (used to rebuild the occupancy grid from training rays). ``blocks`` (from
    :meth:`Field.blocks`, current for this field) switches to the cached corner values: same
    result up to float rounding, fewer gathers.
    """
    n = rays.origins.shape[0]
    dev = rays.origins.device
    t_near, t_end = ray_box(rays, field.lo, field.hi, s.near_m)
    t0 = t_near + 0.5 * s.step_m
    cells = _RayCells.of(field, rays)
    k = torch.zeros(n, device=dev)
    trans = torch.ones(n, device=dev)
    rgb = torch.zeros(n, 3, device=dev)
    offsets = torch.arange(s.window, device=dev, dtype=torch.float32)
    idx = torch.nonzero(t0 < t_end).squeeze(-1)
    while idx.numel():
        jump(field, cells, t0, k, t_end, idx, s)
        idx = _alive(t0, k, t_end, idx, s.step_m)
        if idx.numel() == 0:
            break
        if blocks is None:
            ts, occ = _window(field, cells, idx, t0, k, t_end, offsets, s)
        else:  # cells are voxels: the occupancy lookup also finds the corner values
            ts, u, ui, flat, inside = _window_cells(field, cells, idx, t0, k, t_end, offsets, s)
            brow = blocks.cell_row[flat]
            occ = (brow >= 0) & inside
        a, j = occ.nonzero(as_tuple=True)
        sd = torch.zeros_like(ts)
        if a.numel():
            r = idx[a]
            if blocks is None or on_weights is not None:
                pts = torch.addcmul(rays.origins[r], ts[a, j].unsqueeze(-1), rays.dirs[r])
            if blocks is None:
                sigma, c = field.sigma_rgb(pts)
            else:
                frac = (u[a, j] - ui[a, j]).clamp(0.0, 1.0)
                sigma, c = field.activate(field.raw_in_cells(blocks, brow[a, j].long(), frac))
            sd[a, j] = sigma * s.step_m
            cum = torch.cumsum(sd, dim=1)
            w = trans[idx][a] * torch.exp(-(cum[a, j] - sd[a, j])) * (1 - torch.exp(-sd[a, j]))
            rgb.index_add_(0, r, w.unsqueeze(-1) * c)
            if on_weights is not None:
                on_weights(pts, w)
            trans[idx] = trans[idx] * torch.exp(-cum[:, -1])
        k[idx] = k[idx] + s.window
        idx = _alive(t0, k, t_end, idx[trans[idx] > s.t_min], s.step_m)
    return rgb + trans.unsqueeze(-1) * field.background(rays.dirs)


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

    ``jitter`` (R,) in [0, 1) shifts each ray's sample grid (stratified sampling).
    """
    n = rays.origins.shape[0]
    dev = rays.origins.device
    t_near, t_end = ray_box(rays, field.lo, field.hi, s.near_m)
    t0 = t_near + jitter * s.step_m
    cells = _RayCells.of(field, rays)
    k = torch.zeros(n, device=dev)
    offsets = torch.arange(s.window, device=dev, dtype=torch.float32)
    n_rounds = max(1, s.max_samples // s.window)
    idx = torch.nonzero(t0 < t_end).squeeze(-1)
    rays_l, ts_l = [], []
    for _ in range(n_rounds):
        jump(field, cells, t0, k, t_end, idx, s)
        idx = _alive(t0, k, t_end, idx, s.step_m)
        if idx.numel() == 0:
            break
        ts, occ = _window(field, cells, idx, t0, k, t_end, offsets, s)
        a, j = occ.nonzero(as_tuple=True)
        rays_l.append(idx[a])
        ts_l.append(ts[a, j])
        k[idx] = k[idx] + s.window
        idx = _alive(t0, k, t_end, idx, s.step_m)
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
    return (excl - excl[first]).to(x.dtype)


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
    pts = rays.origins[smp.ray] + smp.t.unsqueeze(-1) * rays.dirs[smp.ray]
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
