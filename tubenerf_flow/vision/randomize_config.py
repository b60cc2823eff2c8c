"""What the image randomizations draw from (:class:`RandomizeConfig`), apart from the code that
applies them (``vision/randomize.py``): a stage's ``Params`` extends it, and loading a stage
must not import numpy or OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Annotated

from tubenerf_flow.flow.ranges import Range, check_ranges

TRANSFORMS = ("solarize", "sharpness", "brightness", "gamma", "noise", "blur", "erase")
"""Order of application (the paper's order)."""
RANGES = ("solarize_threshold", "sharpness_factor", "brightness_factor", "gamma", "noise_std", "blur_sigma_px",
          "erase_area", "erase_aspect")
"""The settings drawn uniformly from [low, high]."""


@dataclass(frozen=True)
class RandomizeConfig:
    """Probability and strength range of each image randomization (intensities in [0, 1])."""

    solarize_p: Annotated[float, Range(0, 1)] = 0.1
    """Probability of solarizing an image (pixels at or above a threshold are inverted)."""
    solarize_threshold: Annotated[tuple[float, float], Range(0, 1, n=2)] = (0.6, 1.0)
    """Range of the solarization threshold, fraction of full scale."""
    sharpness_p: Annotated[float, Range(0, 1)] = 0.3
    """Probability of a sharpness change."""
    sharpness_factor: Annotated[tuple[float, float], Range(0, 10, n=2)] = (0.0, 2.0)
    """Range of the PIL-style sharpness factor: 0 smooths (3x3), 1 keeps, 2 sharpens."""
    brightness_p: Annotated[float, Range(0, 1)] = 0.5
    """Probability of a brightness change."""
    brightness_factor: Annotated[tuple[float, float], Range(0, 10, n=2)] = (0.6, 1.4)
    """Range of the multiplicative brightness factor."""
    gamma_p: Annotated[float, Range(0, 1)] = 0.3
    """Probability of a gamma change (x -> x ** gamma)."""
    gamma: Annotated[tuple[float, float], Range(1e-3, 10, n=2)] = (0.7, 1.5)
    """Range of gamma."""
    noise_p: Annotated[float, Range(0, 1)] = 0.3
    """Probability of additive Gaussian noise."""
    noise_std: Annotated[tuple[float, float], Range(0, 1, n=2)] = (0.01, 0.06)
    """Range of the noise standard deviation, fraction of full scale."""
    blur_p: Annotated[float, Range(0, 1)] = 0.2
    """Probability of a Gaussian blur."""
    blur_sigma_px: Annotated[tuple[float, float], Range(1e-3, 100, n=2)] = (0.3, 1.5)
    """Range of the blur standard deviation, px (same along x and y)."""
    blur_kernel_px: Annotated[int, Range(3, step=2)] = 7
    """Side of the blur kernel, px (odd)."""
    erase_p: Annotated[float, Range(0, 1)] = 0.3
    """Probability of erasing one rectangle (filled with a random solid colour)."""
    erase_area: Annotated[tuple[float, float], Range(0, 1, n=2)] = (0.02, 0.15)
    """Range of the erased area, fraction of the image."""
    erase_aspect: Annotated[tuple[float, float], Range(1e-3, 1e3, n=2)] = (0.3, 3.3)
    """Range of the erased rectangle's height / width (sampled log-uniformly)."""

    def __post_init__(self) -> None:
        check_ranges(self)
        for name in RANGES:
            lo, hi = value = getattr(self, name)
            if lo > hi:
                raise ValueError(f"RandomizeConfig.{name} must be (low, high) with low <= high, got {value!r}")

    @classmethod
    def off(cls) -> "RandomizeConfig":
        """Every probability zero: the identity."""
        return cls(**{f.name: 0.0 for f in fields(cls) if f.name.endswith("_p")})
