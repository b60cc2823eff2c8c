"""The radiance field: a sparse voxel grid of density and colour, an occupancy grid, a background.

Representation (in the spirit of DirectVoxGO and Plenoxels, in plain PyTorch):

* Features live on the vertices of a regular grid of voxel size ``voxel_m`` spanning the scene
  box. Only the vertices near occupied space are *allocated*: a dense int32 ``index`` maps a
  vertex to a row of the parameter ``table`` (R, 4); row 0 is a frozen "empty" row. Each row
  holds [raw density, 3 colour logits] fused, so one gather serves both (the cost of
  ``grid_sample`` grows with the channel count; a row gather costs the same for 1 or 4).
* Trilinear interpolation of the raw values, then the activations (post-activation, which
  keeps surfaces sharp inside a voxel):

      sigma(x) = softplus(raw(x) + shift) / v0        (density, 1/m)
      c(x)     = sigmoid(rgb_logits(x))               (colour in [0, 1])

  ``v0`` is a length fixed for the life of the field (the finest level's sample step), so a raw
  value means the same density at every level of the coarse-to-fine schedule (no rescaling at
  upsampling), and softplus(raw + shift) is the optical thickness of one fine step.
* Volume rendering (Mildenhall et al., eq. 3), with sample spacing delta_i:

      alpha_i = 1 - exp(-sigma_i delta_i),   T_i = exp(-sum_{j<i} sigma_j delta_j),
      C(r) = sum_i T_i alpha_i c_i + T_N c_bg(d)

  where ``c_bg`` is a learned low-resolution environment colour per direction, seen by rays
  that leave the box.
* An occupancy grid of cells (``occ_cell_m``) marks where samples are worth evaluating, and its
  chessboard distance transform lets a ray jump across free space (sphere tracing) before a short
  window of samples is taken; only the occupied samples of a window are evaluated. A point in a
  cell k cells (L-infinity, between centres) from the nearest occupied cell is at least
  (k - 1) cells from any point of it along that axis, hence in Euclidean distance too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.ndimage as ndi
import torch
import torch.nn.functional as F
from torch import nn

from tubenerf_flow.nerf.config import NerfError
from tubenerf_flow.nerf.rays import Rays

DIST_MAX = 255
"""Distances are stored in cells as uint8, clipped here (a longer free run takes more jumps)."""
N_CHANNELS = 4  # raw density + RGB logits


@dataclass(frozen=True)
class SceneBox:
    """Axis-aligned box of the reconstructed volume in the robot world frame, m."""

    lo: tuple[float, float, float]
    """Minimum corner (x, y, z), m."""
    hi: tuple[float, float, float]
    """Maximum corner (x, y, z), m."""

    def __post_init__(self) -> None:
        if len(self.lo) != 3 or len(self.hi) != 3:
            raise NerfError(f"SceneBox needs 3-vectors, got lo={self.lo!r} hi={self.hi!r}")
        if not all(h > l for l, h in zip(self.lo, self.hi)):
            raise NerfError(f"SceneBox.hi must exceed lo on every axis, got lo={self.lo!r} hi={self.hi!r}")

    @property
    def size_m(self) -> np.ndarray:
        """(3,) edge lengths, m."""
        return np.asarray(self.hi) - np.asarray(self.lo)

    def to_json(self) -> dict:
        return {"lo": list(self.lo), "hi": list(self.hi)}

    @classmethod
    def from_json(cls, d: dict) -> "SceneBox":
        return cls(tuple(float(v) for v in d["lo"]), tuple(float(v) for v in d["hi"]))


def scene_box(cam_centres: np.ndarray, points: np.ndarray | None, margin_m: float = 0.2,
              quantile: float = 0.005) -> SceneBox:
    """The box to reconstruct: camera centres (N, 3) and sparse points (M, 3), plus a margin.

    With points (e.g. COLMAP's sparse model in the robot frame), the box spans the cameras and
    the [quantile, 1 - quantile] range of the points on each axis (a few stray triangulations
    must not blow up the grid), grown by ``margin_m``. Without points it spans the cameras grown
    by ``margin_m``, so pass a margin that reaches the floor and walls (e.g. the flight height).
    """
    c = np.asarray(cam_centres, dtype=float).reshape(-1, 3)
    if len(c) == 0:
        raise NerfError("scene_box needs at least one camera centre, got an empty array")
    if margin_m < 0:
        raise NerfError(f"scene_box margin_m must be >= 0, got {margin_m!r}")
    lo, hi = c.min(0), c.max(0)
    if points is not None and len(points):
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        lo = np.minimum(lo, np.quantile(pts, quantile, axis=0))
        hi = np.maximum(hi, np.quantile(pts, 1 - quantile, axis=0))
    lo, hi = lo - margin_m, hi + margin_m
    hi = np.maximum(hi, lo + 1e-3)
    return SceneBox(tuple(float(v) for v in lo), tuple(float(v) for v in hi))


def ray_box(rays: Rays, lo: torch.Tensor, hi: torch.Tensor, near_m: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Slab intersection of R rays with the box: (t_near (R,), t_far (R,)), t in metres.

    Rays that miss the box get t_far <= t_near. ``near_m`` clips the start (camera near plane).
    """
    inv = 1.0 / torch.where(rays.dirs.abs() < 1e-9, torch.full_like(rays.dirs, 1e-9), rays.dirs)
    t0 = (lo - rays.origins) * inv
    t1 = (hi - rays.origins) * inv
    t_near = torch.minimum(t0, t1).amax(-1).clamp(min=near_m)
    t_far = torch.maximum(t0, t1).amin(-1)
    return t_near, t_far


class GradSink:
    """A table's gradient kept across optimizer steps.

    Training adds each step's gradient row by row (the corners its samples read, the TV pairs)
    instead of autograd allocating a dense gradient of the whole table and scattering into it in
    2-D every step (``benchmarks/NOTES.md``). The optimizer still sees a dense gradient (zero in
    untouched rows).
    """

    def __init__(self, table: torch.Tensor):
        self.grad = torch.zeros_like(table)

    def add(self, rows: torch.Tensor, values: torch.Tensor) -> None:
        """grad[rows] += values: (K, C) for rows: (K,) (repeated rows accumulate)."""
        c = values.shape[1]
        flat = (rows.unsqueeze(1) * c + torch.arange(c, device=rows.device)).reshape(-1)
        self.grad.view(-1).index_add_(0, flat, values.reshape(-1))  # 1-D: faster than index_add_ of rows

    def clear(self) -> None:
        """Zero the gradient: a step writes 8 corner rows a sample, many times the table's rows, so one
        memset is cheaper than refilling the rows it wrote."""
        self.grad.zero_()


class _GatherTrilinear(torch.autograd.Function):
    """out (S, C) = sum_k w[s, k] table[rows[s, k]]; backward scatters into a dense gradient, or
    into ``sink`` (then the table gets no autograd gradient)."""

    @staticmethod
    def forward(ctx, table: torch.Tensor, rows: torch.Tensor, weights: torch.Tensor,
                sink: GradSink | None) -> torch.Tensor:
        s = rows.shape[0]
        f = table.index_select(0, rows.reshape(-1)).view(s, 8, table.shape[1])
        ctx.save_for_backward(rows, weights)
        ctx.n_rows, ctx.sink = table.shape[0], sink
        return torch.bmm(weights.unsqueeze(1), f).squeeze(1)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        rows, weights = ctx.saved_tensors
        contrib = (weights.unsqueeze(-1) * grad_out.unsqueeze(1)).reshape(-1, grad_out.shape[1])
        if ctx.sink is not None:
            ctx.sink.add(rows.reshape(-1), contrib)
            return None, None, None, None
        grad = torch.zeros(ctx.n_rows, grad_out.shape[1], dtype=grad_out.dtype, device=grad_out.device)
        grad.index_add_(0, rows.reshape(-1), contrib)
        return grad, None, None, None


@dataclass(frozen=True)
class CellBlocks:
    """Render cache of :meth:`Field.blocks`."""

    cell_row: torch.Tensor
    """(prod(occ_shape + 1),) int32 block of each occupancy cell (padded grid), -1 where empty."""
    values: torch.Tensor
    """(C, 8, 4) raw values at the 8 corners of each occupied cell, corner order (dx, dy, dz)."""


def _corner_weights(frac: torch.Tensor) -> torch.Tensor:
    """Trilinear weights (S, 8) of fractional positions frac: (S, 3), corner order (dx, dy, dz) x-major."""
    fx, fy, fz = frac.unbind(-1)
    gx, gy, gz = 1 - fx, 1 - fy, 1 - fz
    wxy = torch.stack([gx * gy, gx * fy, fx * gy, fx * fy], dim=-1)
    wz = torch.stack([gz, fz], dim=-1)
    return (wxy.unsqueeze(-1) * wz.unsqueeze(1)).reshape(-1, 8)


def _strides(shape: list[int], device: torch.device) -> torch.Tensor:
    """Row-major strides (3,) int64 of a 3-D grid."""
    return torch.tensor([shape[1] * shape[2], shape[2], 1], dtype=torch.int64, device=device)


class Field(nn.Module):
    """Sparse-voxel radiance field over a :class:`SceneBox` (see the module docstring).

    Build one with :meth:`dense` (every vertex allocated, the first level) or
    :meth:`upsampled` (the next level of the coarse-to-fine schedule).
    """

    def __init__(self, box: SceneBox, voxel_m: float, v0_m: float, density_shift: float,
                 occ_cell_m: float, vertices: torch.Tensor, table: torch.Tensor,
                 env_hw: tuple[int, int] = (8, 16), step_m: float | None = None, window: int = 16,
                 dist_factor: int = 1):
        super().__init__()
        self.box = box
        self.voxel_m = float(voxel_m)
        self.v0_m = float(v0_m)
        self.density_shift = float(density_shift)
        size = box.size_m
        self.vert_shape = tuple(int(math.ceil(s / voxel_m - 1e-6)) + 1 for s in size)
        self._blocks: CellBlocks | None = None
        self._blocks_stamp: tuple = ()
        self.fit_report: dict = {}
        """Filled by :func:`tubenerf_flow.nerf.train.fit`: per level steps, seconds, samples per ray..."""
        self.grad_sink: GradSink | None = None
        """Set while training: where :meth:`raw` sends the table's gradient (see GradSink)."""
        self.step_m = 0.5 * self.voxel_m if step_m is None else float(step_m)
        self.window = int(window)
        if vertices.numel() + 1 != table.shape[0]:
            raise NerfError(f"{vertices.numel()} allocated vertices need {vertices.numel() + 1} table rows, "
                            f"got {table.shape[0]}")
        dev = table.device
        self.register_buffer("lo", torch.tensor(box.lo, dtype=torch.float32, device=dev))
        self.register_buffer("hi", torch.tensor(box.hi, dtype=torch.float32, device=dev))
        self.register_buffer("vertices", vertices.to(device=dev, dtype=torch.int64))
        self.register_buffer("index", torch.zeros(0, dtype=torch.int32, device=dev), persistent=False)
        self.rebuild_index()
        self.table = nn.Parameter(table.float())
        self.env = nn.Parameter(torch.zeros(1, 3, *env_hw, device=dev))
        self._set_occupancy_geometry(occ_cell_m, dist_factor)
        self.register_buffer("occupancy", torch.ones(self.occ_shape, dtype=torch.bool, device=dev))
        self.register_buffer("distance", torch.zeros(self.dist_shape, dtype=torch.uint8, device=dev),
                             persistent=False)
        for name in ("occ_padded", "dist_padded", "occ_strides", "dist_strides"):
            self.register_buffer(name, torch.zeros(0, device=dev), persistent=False)
        self.set_occupancy(self.occupancy.clone())
        ny, nz = self.vert_shape[1], self.vert_shape[2]
        self.register_buffer("vert_max", torch.tensor([n - 1.0001 for n in self.vert_shape], dtype=torch.float32,
                                                      device=dev), persistent=False)
        offsets = [dx * ny * nz + dy * nz + dz for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)]
        self.register_buffer("corner_offsets", torch.tensor(offsets, dtype=torch.int64, device=table.device),
                             persistent=False)

    def _set_occupancy_geometry(self, occ_cell_m: float, dist_factor: int) -> None:
        dev = self.table.device
        self.occ_cell_m = float(occ_cell_m)
        self.dist_factor = int(dist_factor)
        self.dist_cell_m = self.occ_cell_m * self.dist_factor
        self.occ_shape = tuple(max(1, int(math.ceil(s / occ_cell_m - 1e-6))) for s in self.box.size_m)
        self.dist_shape = tuple(int(math.ceil(n / self.dist_factor)) for n in self.occ_shape)
        self.register_buffer("occ_max", torch.tensor([n - 1 for n in self.occ_shape], dtype=torch.float32,
                                                     device=dev), persistent=False)

    def _apply(self, fn, recurse=True):  # .to(device) / .half(): the render cache is rebuilt on use
        self._blocks = None
        return super()._apply(fn, recurse)

    # --- construction -----------------------------------------------------------------------
    @staticmethod
    def shift_for_alpha(alpha_init: float, step_m: float, v0_m: float) -> float:
        """``shift`` such that a raw density of 0 gives opacity ``alpha_init`` over ``step_m``."""
        s = -math.log1p(-alpha_init) * v0_m / step_m
        return float(math.log(math.expm1(s)))

    @classmethod
    def dense(cls, box: SceneBox, voxel_m: float, occ_cell_m: float, alpha_init: float, step_m: float,
              device: str | torch.device = "cpu", env_hw: tuple[int, int] = (8, 16),
              v0_m: float | None = None) -> "Field":
        """Every vertex allocated, raw values 0 (grey, opacity ``alpha_init`` per ``step_m``).

        ``v0_m`` (default ``step_m``) is the density unit: softplus(raw + shift) is the optical
        thickness of a path of length v0_m. Pass the finest level's sample step, so that a
        surface opaque within one fine step needs raw values of a few units, not tens (Adam
        moves a raw value by about the learning rate per step).
        """
        shape = [int(math.ceil(s / voxel_m - 1e-6)) + 1 for s in box.size_m]
        n = math.prod(shape)
        vertices = torch.arange(n, dtype=torch.int64, device=device)
        table = torch.zeros(n + 1, N_CHANNELS, device=device)
        v0_m = step_m if v0_m is None else float(v0_m)
        shift = cls.shift_for_alpha(alpha_init, step_m, v0_m)
        field = cls(box, voxel_m, v0_m, shift, occ_cell_m, vertices, table, env_hw, step_m)
        field.reset_empty_row()
        return field

    @torch.no_grad()
    def upsampled(self, voxel_m: float, occ_cell_m: float | None = None,
                  dist_cell_m: float | None = None) -> "Field":
        """The next level: vertices at ``voxel_m`` allocated near occupied cells, values resampled.

        A vertex is allocated when the occupancy cell containing it, dilated by one cell, is
        occupied; its raw values are this field's trilinear interpolation there. The occupancy
        grid moves to ``occ_cell_m`` cells (children inherit their parent's state) and its
        distance transform to cells of about ``dist_cell_m`` (default: the occupancy cells).
        """
        occ_cell_m = self.occ_cell_m if occ_cell_m is None else occ_cell_m
        dist_factor = 1 if dist_cell_m is None else max(1, int(round(dist_cell_m / occ_cell_m)))
        dev = self.table.device
        shape = [int(math.ceil(s / voxel_m - 1e-6)) + 1 for s in self.box.size_m]
        occ = self.occupancy
        if occ_cell_m != self.occ_cell_m:
            occ = self._resampled_occupancy(occ_cell_m)
        dil = F.max_pool3d(occ[None, None].float(), 3, 1, 1)[0, 0] > 0
        occ_shape = dil.shape
        axes = [torch.arange(n, device=dev, dtype=torch.float32) * voxel_m for n in shape]
        cells = [torch.clamp((a / occ_cell_m).long(), 0, m - 1) for a, m in zip(axes, occ_shape)]
        keep = dil[cells[0][:, None, None], cells[1][None, :, None], cells[2][None, None, :]].reshape(-1)
        vertices = torch.nonzero(keep).squeeze(-1)
        n_rows = vertices.numel()
        table = torch.zeros(n_rows + 1, N_CHANNELS, device=dev)
        ny, nz = shape[1], shape[2]
        for s in range(0, n_rows, 1 << 18):
            v = vertices[s:s + (1 << 18)]
            ijk = torch.stack([v // (ny * nz), (v // nz) % ny, v % nz], -1).float()
            table[1 + s:1 + s + v.numel()] = self.raw(ijk * voxel_m + self.lo)
        step_m = self.step_m * voxel_m / self.voxel_m
        field = Field(self.box, voxel_m, self.v0_m, self.density_shift, occ_cell_m, vertices, table,
                      tuple(self.env.shape[2:]), step_m, self.window, dist_factor)
        field.env.data.copy_(self.env.data)
        field.set_occupancy(occ)
        field.reset_empty_row()
        return field.to(dev)

    def _resampled_occupancy(self, occ_cell_m: float) -> torch.Tensor:
        shape = [max(1, int(math.ceil(s / occ_cell_m - 1e-6))) for s in self.box.size_m]
        dev = self.occupancy.device
        centres = [(torch.arange(n, device=dev, dtype=torch.float32) + 0.5) * occ_cell_m for n in shape]
        idx = [torch.clamp((c / self.occ_cell_m).long(), 0, m - 1) for c, m in zip(centres, self.occ_shape)]
        return self.occupancy[idx[0][:, None, None], idx[1][None, :, None], idx[2][None, None, :]]

    @torch.no_grad()
    def rebuild_index(self) -> None:
        """Dense vertex -> row map (int32, 0 = unallocated) from the sorted allocated ``vertices``."""
        n = math.prod(self.vert_shape)
        if self.vertices.numel() and int(self.vertices[-1]) >= n:
            raise NerfError(f"allocated vertex {int(self.vertices[-1])} outside a grid of {n} vertices")
        index = torch.zeros(n, dtype=torch.int32, device=self.vertices.device)
        index[self.vertices] = torch.arange(1, self.vertices.numel() + 1, dtype=torch.int32,
                                            device=self.vertices.device)
        self.index = index

    @torch.no_grad()
    def reset_empty_row(self) -> None:
        """Row 0 stands for unallocated vertices: no density (raw -1e3 ~ sigma 0), grey."""
        self.table[0] = 0.0
        self.table[0, 0] = -1e3

    @torch.no_grad()
    def set_occupancy(self, occ: torch.Tensor) -> None:
        """Replace the occupancy grid (bool, occ_shape) and recompute its distance transform.

        The distance grid has cells ``dist_factor`` times larger (an occupied coarse cell is one
        holding any occupied cell), so a fine occupancy for rendering keeps a small distance grid.
        """
        if tuple(occ.shape) != self.occ_shape:
            raise NerfError(f"occupancy shape {tuple(occ.shape)} != {self.occ_shape}")
        self.occupancy.copy_(occ)
        if self.dist_factor > 1:
            f = self.dist_factor
            occ = F.max_pool3d(occ[None, None].float(), f, f, ceil_mode=True)[0, 0] > 0
        free = (~occ).cpu().numpy()
        if free.all():
            dist = np.full(free.shape, DIST_MAX, dtype=np.uint8)
        else:  # exact chessboard distance in cells (two passes: about 5x faster than the Euclidean one)
            dist = np.minimum(ndi.distance_transform_cdt(free, metric="chessboard"), DIST_MAX).astype(np.uint8)
        self.distance.copy_(torch.from_numpy(dist))
        # Copies padded by one cell on the high side of each axis, so that a point anywhere in the
        # closed box maps to a cell by truncation alone (no clamping in the marching loops).
        self.occ_padded = F.pad(self.occupancy, (0, 1, 0, 1, 0, 1)).reshape(-1)
        self.dist_padded = F.pad(self.distance, (0, 1, 0, 1, 0, 1)).reshape(-1)
        self.occ_strides = _strides([n + 1 for n in self.occ_shape], self.occupancy.device)
        self.dist_strides = _strides([n + 1 for n in self.dist_shape], self.occupancy.device)

    @torch.no_grad()
    def refine_occupancy(self, factor: int) -> None:
        """Split every occupancy cell into factor^3 children that inherit its state; the distance
        grid keeps its cell size (``dist_factor`` grows by ``factor``)."""
        if factor < 1:
            raise NerfError(f"refine_occupancy factor must be >= 1, got {factor!r}")
        old = self.occupancy
        old_cell = self.occ_cell_m
        self._set_occupancy_geometry(old_cell / factor, self.dist_factor * factor)
        dev = old.device
        idx = [torch.clamp(torch.arange(n, device=dev) // factor, max=m - 1) for n, m in zip(self.occ_shape, old.shape)]
        self.occupancy = old[idx[0][:, None, None], idx[1][None, :, None], idx[2][None, None, :]].contiguous()
        self._new_distance_grid()

    @torch.no_grad()
    def set_distance_cell(self, dist_cell_m: float) -> None:
        """Measure jump distances in cells of about ``dist_cell_m`` (a whole number of occupancy
        cells, at least one): finer cells let rays land closer to surfaces, for a larger grid."""
        factor = max(1, int(round(dist_cell_m / self.occ_cell_m)))
        if factor == self.dist_factor:
            return
        self._set_occupancy_geometry(self.occ_cell_m, factor)
        self._new_distance_grid()

    def _new_distance_grid(self) -> None:
        """Allocate the distance grid of the current geometry and compute it from the occupancy."""
        self.distance = torch.zeros(self.dist_shape, dtype=torch.uint8, device=self.occupancy.device)
        self.set_occupancy(self.occupancy.clone())

    # --- queries ----------------------------------------------------------------------------
    def _rows_weights(self, pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        u = torch.minimum(((pts - self.lo) / self.voxel_m).clamp(min=0.0), self.vert_max)
        _, ny, nz = self.vert_shape
        i0 = u.floor()
        w = _corner_weights(u - i0)
        i0 = i0.long()
        base = (i0[:, 0] * ny + i0[:, 1]) * nz + i0[:, 2]
        rows = self.index.index_select(0, (base.unsqueeze(1) + self.corner_offsets).view(-1)).view(-1, 8).long()
        return rows, w

    def raw(self, pts: torch.Tensor) -> torch.Tensor:
        """Interpolated raw values (S, 4) at world points pts: (S, 3)."""
        rows, w = self._rows_weights(pts)
        return _GatherTrilinear.apply(self.table, rows, w, self.grad_sink)

    def sigma_rgb(self, pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Density sigma (S,) in 1/m and colour (S, 3) in [0, 1] at pts: (S, 3)."""
        return self.activate(self.raw(pts))

    def background(self, dirs: torch.Tensor) -> torch.Tensor:
        """Environment colour (R, 3) seen along unit directions dirs: (R, 3) leaving the box."""
        az = torch.atan2(dirs[:, 1], dirs[:, 0]) / math.pi
        el = torch.asin(dirs[:, 2].clamp(-1, 1)) / (math.pi / 2)
        grid = torch.stack([az, -el], -1).view(1, -1, 1, 2)
        c = F.grid_sample(self.env, grid, mode="bilinear", padding_mode="border", align_corners=True)
        return torch.sigmoid(c[0, :, :, 0].T)

    def cell_of(self, pts: torch.Tensor) -> torch.Tensor:
        """Flat occupancy-cell index (...,) of world points (..., 3) (clamped into the grid)."""
        c = torch.minimum(((pts - self.lo) / self.occ_cell_m).clamp(min=0.0), self.occ_max).long()
        _, oy, oz = self.occ_shape
        return (c[..., 0] * oy + c[..., 1]) * oz + c[..., 2]

    @torch.no_grad()
    def blocks(self) -> "CellBlocks | None":
        """The render cache: the 8 corner rows of every occupied cell stored together.

        Available when occupancy cells are the voxels (the finest level): a window sample's
        occupancy lookup then also yields its corner values in one contiguous gather. Rebuilt
        when the table or the occupancy changed since (tracked by tensor versions).
        """
        if abs(self.occ_cell_m - self.voxel_m) > 1e-9:
            return None
        stamp = (self.table._version, self.occupancy._version, id(self.table), id(self.occupancy))
        if self._blocks is not None and self._blocks_stamp == stamp:
            return self._blocks
        occ = self.occupancy
        cells = torch.nonzero(occ.reshape(-1)).squeeze(-1)
        oy, oz = occ.shape[1], occ.shape[2]
        i, j, k = cells // (oy * oz), (cells // oz) % oy, cells % oz
        _, ny, nz = self.vert_shape
        base = (i * ny + j) * nz + k
        rows = self.index[base.unsqueeze(1) + self.corner_offsets].long()
        values = self.table.detach()[rows]  # (C, 8, 4)
        cell_row = torch.full([n + 1 for n in occ.shape], -1, dtype=torch.int32, device=occ.device)
        cell_row[i, j, k] = torch.arange(cells.numel(), dtype=torch.int32, device=occ.device)
        self._blocks = CellBlocks(cell_row.reshape(-1), values.contiguous())
        self._blocks_stamp = stamp
        return self._blocks

    def raw_in_cells(self, blocks: "CellBlocks", rows: torch.Tensor, frac: torch.Tensor) -> torch.Tensor:
        """Raw values (S, 4) at fractional positions frac: (S, 3) inside block rows: (S,) (no grad)."""
        v = blocks.values.index_select(0, rows).view(-1, 2, 2, 2, N_CHANNELS)  # [dx][dy][dz]
        fx, fy, fz = frac[:, 0], frac[:, 1], frac[:, 2]
        # outermost axis first: each lerp then reads contiguous runs (2.5x faster than z first)
        v = torch.lerp(v[:, 0], v[:, 1], fx.view(-1, 1, 1, 1))
        v = torch.lerp(v[:, 0], v[:, 1], fy.view(-1, 1, 1))
        return torch.lerp(v[:, 0], v[:, 1], fz.view(-1, 1))

    def activate(self, raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(sigma (S,) 1/m, colour (S, 3)) of raw values (S, 4)."""
        return F.softplus(raw[:, 0] + self.density_shift) / self.v0_m, torch.sigmoid(raw[:, 1:])

    @property
    def n_rows(self) -> int:
        """Allocated vertices (excluding the empty row)."""
        return self.table.shape[0] - 1

    def meta(self) -> dict:
        """What :meth:`from_meta` needs to rebuild an empty field of the same shapes (JSON)."""
        return {"box": self.box.to_json(), "voxel_m": self.voxel_m, "v0_m": self.v0_m,
                "density_shift": self.density_shift, "occ_cell_m": self.occ_cell_m,
                "n_rows": self.n_rows, "env_hw": list(self.env.shape[2:]), "step_m": self.step_m,
                "window": self.window, "dist_factor": self.dist_factor}

    @classmethod
    def from_meta(cls, meta: dict, device: str | torch.device = "cpu") -> "Field":
        """An empty field of the shapes in ``meta``; fill it with ``load_state_dict`` then
        :meth:`after_load`."""
        box = SceneBox.from_json(meta["box"])
        n = int(meta["n_rows"])
        vertices = torch.arange(n, dtype=torch.int64, device=device)
        table = torch.zeros(n + 1, N_CHANNELS, device=device)
        return cls(box, meta["voxel_m"], meta["v0_m"], meta["density_shift"], meta["occ_cell_m"], vertices,
                   table, tuple(meta["env_hw"]), meta["step_m"], meta["window"], meta["dist_factor"])

    def after_load(self) -> None:
        """Rebuild the derived buffers (vertex index, distance field) after ``load_state_dict``."""
        self.rebuild_index()
        self.set_occupancy(self.occupancy.clone())
