"""How the radiance field is fitted (:class:`NerfConfig`), apart from the code that fits it
(``nerf/train.py``): the nerf stage's ``Params`` extends it, and loading a stage must not import
numpy or torch. The coarse-to-fine step schedule is written here once.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Annotated

from tubenerf_flow.flow.ranges import Range, check_ranges


class NerfError(ValueError):
    """Bad input to the NeRF library (shapes, box, configuration); the message names the fix."""


@dataclass(frozen=True)
class NerfConfig:
    """How the field is fitted: each range beside its field, the levels checked in ``__post_init__``."""

    voxel_m: Annotated[tuple[float, ...], Range(0, ends="(]")] = (0.128, 0.064, 0.032)
    """Voxel size of each coarse-to-fine level, m (decreasing)."""
    steps: Annotated[tuple[int, ...], Range(1)] = (300, 1200, 4000)
    """Optimizer steps of each level (same length as voxel_m)."""
    occ_cell_m: Annotated[float, Range(0, ends="(]")] = 0.064
    """Occupancy-grid cell size, m (empty-space skipping granularity); levels with smaller voxels
    use cells of their voxel size, and the distance grid for jumps keeps this cell size while
    training (the fitted field's distance grid has cells of its voxel size)."""
    step_ratio: Annotated[float, Range(0, ends="(]")] = 0.5
    """Sample spacing along a ray, in voxels of the current level."""
    window: Annotated[int, Range(1)] = 16
    """Samples per window after each jump through free space."""
    batch_rays: Annotated[int, Range(1)] = 4096
    """Rays per optimizer step."""
    lr: Annotated[float, Range(0, ends="(]")] = 0.5
    """Adam learning rate of the voxel values (raw density and colour logits)."""
    lr_env: Annotated[float, Range(0, ends="(]")] = 0.05
    """Adam learning rate of the background environment map."""
    lr_decay: Annotated[float, Range(0, ends="(]")] = 0.1
    """Learning rate at the end of a level, as a fraction of the start (exponential decay)."""
    alpha_init: Annotated[float, Range(0, 1, "()")] = 1e-4
    """Opacity of one sample step of the initial, empty field."""
    occ_threshold: Annotated[float, Range(0, 1, "[)")] = 0.01
    """A cell stays occupied if a training ray gives one of its samples at least this weight."""
    occ_every: Annotated[int, Range(1)] = 600
    """Rebuild the occupancy grid every this many steps (and at the end of each level)."""
    occ_every_first: Annotated[int, Range(0)] = 0
    """The same on the first level (0: ``occ_every``). Its dense grid evaluates every sample of a ray
    until it is pruned (about 95 a ray on the quick room, 40 when pruned every 100 steps): sooner pruning
    is faster, for a little PSNR (``benchmarks/NOTES.md``)."""
    occ_sweep_stride: Annotated[int, Range(1)] = 2
    """The rebuild renders every this-many-th pixel (in x and y) of the training frames."""
    weight_distortion: Annotated[float, Range(0)] = 1e-2
    """Weight of the distortion loss (per metre)."""
    weight_tv_density: Annotated[float, Range(0)] = 5e-4
    """Weight of the total variation of the raw density. On the NeRF benchmark (10 min), 5e-4 for
    both TV weights scored 25.48 dB held out and 24.22 dB in the tube where 1e-4 scored 25.05-25.13
    and 23.77-23.83 (two runs), for about 1.2x the samples per ray."""
    weight_tv_color: Annotated[float, Range(0)] = 5e-4
    """Weight of the total variation of the colour logits."""
    weight_sparsity: Annotated[float, Range(0)] = 1e-4
    """Weight of the mean sample opacity (pushes unneeded density to zero)."""
    weight_opacity: Annotated[float, Range(0)] = 1e-2
    """Weight of the mean transmittance left at the box exit: the box encloses the scene (a room
    seen from inside), so rays should end on a surface rather than mix fog with the background."""
    tv_vertices: Annotated[int, Range(1)] = 8192
    """Vertices drawn at random per step for the TV terms."""
    near_m: Annotated[float, Range(0, ends="(]")] = 0.05
    """Samples start this far from the camera, m."""
    max_train_samples: Annotated[int, Range(1)] = 256
    """Sample slots per training ray (a bound on the work of very long rays)."""
    train_width: Annotated[int | None, Range(16)] = 128
    """Training resolution (px wide, the frames' aspect; rays go through the camera's distortion); None
    trains on the images as given."""
    render_occ_factor: Annotated[int, Range(1)] = 1
    """The final occupancy grid (the one rendering skips with) has cells this many times finer
    than occ_cell_m, pruned by a last pass over every training pixel (1 keeps occ_cell_m)."""
    max_vertices: Annotated[int, Range(1)] = 20_000_000
    """Refuse a level that would allocate more vertices than this (memory: 16 bytes each plus
    optimizer state); the error says how to fix it."""
    env_hw: Annotated[tuple[int, int], Range(2, n=2)] = (8, 16)
    """Resolution (elevation, azimuth) of the learned background colour map."""
    seed: Annotated[int, Range(0)] = 0
    """Seed of ray batches and sample jitter (fits are bit-identical for a seed on CPU)."""
    progress_every: Annotated[int, Range(1)] = 50
    """Steps between calls of the progress callback."""

    def __post_init__(self) -> None:
        try:
            check_ranges(self)
        except ValueError as e:
            raise NerfError(str(e)) from None
        if not self.voxel_m or any(b > a for a, b in zip(self.voxel_m, self.voxel_m[1:])):
            raise NerfError(f"NerfConfig.voxel_m must decrease level by level, got {self.voxel_m!r}")
        if len(self.steps) != len(self.voxel_m):
            raise NerfError(f"NerfConfig.steps needs one count per level of voxel_m={self.voxel_m!r}, got {self.steps!r}")

    def to_json(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}

    def config(self) -> "NerfConfig":
        """The fitting settings alone, as a :class:`NerfConfig` (from a subclass such as the stage's Params)."""
        return NerfConfig(**{f.name: getattr(self, f.name) for f in fields(NerfConfig)})

    @classmethod
    def from_json(cls, d: dict) -> "NerfConfig":
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})
