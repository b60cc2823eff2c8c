"""What the image randomizations draw from (:class:`RandomizeConfig`), apart from the code that
applies them (``vision/randomize.py``): a stage's ``Params`` extends it, and loading a stage
must not import numpy or OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

TRANSFORMS = ("solarize", "sharpness", "brightness", "gamma", "noise", "blur", "erase")
"""Order of application (the paper's order)."""


def _check_range(name: str, lo_hi: tuple[float, float], lo: float, hi: float) -> None:
    a, b = lo_hi
    if not (lo <= a <= b <= hi):
        raise ValueError(f"RandomizeConfig.{name} must satisfy {lo} <= low <= high <= {hi}, got {lo_hi!r}")


@dataclass(frozen=True)
class RandomizeConfig:
    """Probability and strength range of each image randomization (intensities in [0, 1])."""

    solarize_p: float = 0.1
    """Probability of solarizing an image (pixels at or above a threshold are inverted)."""
    solarize_threshold: tuple[float, float] = (0.6, 1.0)
    """Range of the solarization threshold, fraction of full scale."""
    sharpness_p: float = 0.3
    """Probability of a sharpness change."""
    sharpness_factor: tuple[float, float] = (0.0, 2.0)
    """Range of the PIL-style sharpness factor: 0 smooths (3x3), 1 keeps, 2 sharpens."""
    brightness_p: float = 0.5
    """Probability of a brightness change."""
    brightness_factor: tuple[float, float] = (0.6, 1.4)
    """Range of the multiplicative brightness factor."""
    gamma_p: float = 0.3
    """Probability of a gamma change (x -> x ** gamma)."""
    gamma: tuple[float, float] = (0.7, 1.5)
    """Range of gamma."""
    noise_p: float = 0.3
    """Probability of additive Gaussian noise."""
    noise_std: tuple[float, float] = (0.01, 0.06)
    """Range of the noise standard deviation, fraction of full scale."""
    blur_p: float = 0.2
    """Probability of a Gaussian blur."""
    blur_sigma_px: tuple[float, float] = (0.3, 1.5)
    """Range of the blur standard deviation, px (same along x and y)."""
    blur_kernel_px: int = 7
    """Side of the blur kernel, px (odd)."""
    erase_p: float = 0.3
    """Probability of erasing one rectangle (filled with a random solid colour)."""
    erase_area: tuple[float, float] = (0.02, 0.15)
    """Range of the erased area, fraction of the image."""
    erase_aspect: tuple[float, float] = (0.3, 3.3)
    """Range of the erased rectangle's height / width (sampled log-uniformly)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name.endswith("_p"):
                v = getattr(self, f.name)
                if not 0.0 <= v <= 1.0:
                    raise ValueError(f"RandomizeConfig.{f.name} must be a probability in [0, 1], got {v!r}")
        _check_range("solarize_threshold", self.solarize_threshold, 0.0, 1.0)
        _check_range("sharpness_factor", self.sharpness_factor, 0.0, 10.0)
        _check_range("brightness_factor", self.brightness_factor, 0.0, 10.0)
        _check_range("gamma", self.gamma, 1e-3, 10.0)
        _check_range("noise_std", self.noise_std, 0.0, 1.0)
        _check_range("blur_sigma_px", self.blur_sigma_px, 1e-3, 100.0)
        _check_range("erase_area", self.erase_area, 0.0, 1.0)
        _check_range("erase_aspect", self.erase_aspect, 1e-3, 1e3)
        if self.blur_kernel_px < 3 or self.blur_kernel_px % 2 == 0:
            raise ValueError(f"RandomizeConfig.blur_kernel_px must be odd and >= 3, got {self.blur_kernel_px!r}")

    @classmethod
    def off(cls) -> "RandomizeConfig":
        """Every probability zero: the identity."""
        return cls(**{f.name: 0.0 for f in fields(cls) if f.name.endswith("_p")})
