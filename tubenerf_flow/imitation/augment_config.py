"""What tube-guided augmentation draws (:class:`AugmentConfig`), apart from the code that draws it
(``imitation/augment.py``): the render stage's ``Params`` extends it, and loading a stage must not
import numpy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from tubenerf_flow.flow.ranges import Range, check_ranges


@dataclass(frozen=True)
class AugmentConfig:
    """Tube-guided augmentation settings (the render stage's, applied to every collected rollout)."""

    n_samples: Annotated[int, Range(0)] = 100
    """N_samples per step, real and synthetic together (Tube-NeRF-50 / -100 in the paper)."""
    eps_bar: Annotated[float, Range(0, 1, "(]")] = 0.2
    """ε̄: at most this fraction of a step's samples are real views."""
    rot_sigma_deg: Annotated[float, Range(0)] = 1.0
    """Spread of the extrinsic's rotation perturbation (deg, Gaussian per axis)."""
    trans_sigma_m: Annotated[float, Range(0)] = 0.01
    """Spread of the extrinsic's translation perturbation (m, Gaussian per axis)."""

    def __post_init__(self) -> None:
        check_ranges(self)
