"""Image-space randomization: the paper's "robustification to visual changes" (Sec. IV-B).

"To accommodate changes in brightness and environment, we apply several transformations to
both real and synthetic images. These include solarization, adjustments in sharpness,
brightness, and gamma, along with the application of Gaussian noise, Gaussian blur, and
erasing patches of pixels using a rectangular mask." Each transform here fires per image
with its own probability and draws its strength from a range (:class:`RandomizeConfig`),
in the paper's order.

Implementation choice, measured once on a batch of 256 images 96x128 (2 CPU threads on a
shared machine, default probabilities, best of 5 runs):

* kornia.augmentation, ``AugmentationSequential`` of the seven Random* modules: 0.63 s
  (median 1.2 s); its draws come from torch's *global* generator, so reproducing a batch
  means seeding global state, against rule 8 (handles are passed explicitly).
* batched torch with kornia's functional kernels (``kornia.enhance.sharpness``,
  ``kornia.filters.gaussian_blur2d``) and draws from an explicit generator: 0.53 s.
* OpenCV on uint8, one image at a time: 0.057 s in a first sketch, 0.043 s as written
  here. Point operations (solarize, brightness, gamma) are 256-entry lookup tables,
  sharpness and blur are ``filter2D``/``GaussianBlur``.

OpenCV is used: ten times faster on the CPU where training data is built, no float copy of
the batch, and every random draw comes from the ``numpy.random.Generator`` handed in, so
the same generator state gives identical output bytes (OpenCV filters are deterministic).
Each point operation rounds to uint8, as it would on a camera; the difference from a
float pipeline is below one grey level per step.
"""

from __future__ import annotations

import numpy as np

from tubenerf_flow.vision.randomize_config import TRANSFORMS, RandomizeConfig  # noqa: F401 - also imported from here


def _lut_apply(image: np.ndarray, lut: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.LUT(image, np.clip(np.round(lut), 0, 255).astype(np.uint8))


_LEVELS = np.arange(256, dtype=np.float64)
_SMOOTH_3X3 = np.array([[1, 1, 1], [1, 5, 1], [1, 1, 1]], np.float32) / 13.0  # PIL ImageFilter.SMOOTH


def solarize(image: np.ndarray, threshold: float) -> np.ndarray:
    """Invert the pixels at or above ``threshold`` (fraction of full scale): (H, W, 3) uint8."""
    return _lut_apply(image, np.where(_LEVELS / 255.0 >= threshold, 255.0 - _LEVELS, _LEVELS))


def sharpness(image: np.ndarray, factor: float) -> np.ndarray:
    """PIL ``ImageEnhance.Sharpness``: blend with a 3x3 smoothed copy (0 smooth, 1 same, 2 sharper).

    As in PIL, the one-pixel border is not smoothed.
    """
    import cv2

    smooth = cv2.filter2D(image, -1, _SMOOTH_3X3, borderType=cv2.BORDER_REPLICATE)
    smooth[0, :], smooth[-1, :], smooth[:, 0], smooth[:, -1] = image[0, :], image[-1, :], image[:, 0], image[:, -1]
    return cv2.addWeighted(image, factor, smooth, 1.0 - factor, 0.0)


def brightness(image: np.ndarray, factor: float) -> np.ndarray:
    """Multiply intensities by ``factor`` (saturating): (H, W, 3) uint8."""
    return _lut_apply(image, _LEVELS * factor)


def gamma(image: np.ndarray, gamma_: float) -> np.ndarray:
    """x -> x ** gamma on intensities in [0, 1]: (H, W, 3) uint8."""
    return _lut_apply(image, 255.0 * (_LEVELS / 255.0) ** gamma_)


def gaussian_noise(image: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    """Add N(0, std^2) noise, std a fraction of full scale: (H, W, 3) uint8."""
    noise = rng.standard_normal(image.shape, dtype=np.float32) * np.float32(255.0 * std)
    return np.clip(np.rint(image + noise), 0, 255).astype(np.uint8)


def gaussian_blur(image: np.ndarray, sigma_px: float, kernel_px: int) -> np.ndarray:
    """Gaussian blur with standard deviation ``sigma_px`` and a kernel_px x kernel_px window."""
    import cv2

    return cv2.GaussianBlur(image, (kernel_px, kernel_px), sigma_px, borderType=cv2.BORDER_REFLECT_101)


def erase(image: np.ndarray, top: int, left: int, height: int, width: int, colour: np.ndarray) -> np.ndarray:
    """Fill the rectangle [top, top+height) x [left, left+width) with ``colour`` (3,) uint8."""
    out = image.copy()
    out[top:top + height, left:left + width] = colour
    return out


def _erase_boxes(cfg: RandomizeConfig, rng: np.random.Generator, b: int, h: int, w: int) -> np.ndarray:
    """(b, 4) int rectangles (top, left, height, width) with the configured area and aspect."""
    area = rng.uniform(*cfg.erase_area, b) * h * w
    aspect = np.exp(rng.uniform(np.log(cfg.erase_aspect[0]), np.log(cfg.erase_aspect[1]), b))
    rh = np.clip(np.round(np.sqrt(area * aspect)), 1, h).astype(int)
    rw = np.clip(np.round(np.sqrt(area / aspect)), 1, w).astype(int)
    top = (rng.random(b) * (h - rh + 1)).astype(int)
    left = (rng.random(b) * (w - rw + 1)).astype(int)
    return np.stack([top, left, rh, rw], axis=1)


def randomize_images(images: np.ndarray, config: RandomizeConfig, rng: np.random.Generator) -> np.ndarray:
    """Apply the randomizations to a batch (B, H, W, 3) uint8 -> (B, H, W, 3) uint8.

    For each image and each transform in :data:`TRANSFORMS` order, the transform fires with
    its ``*_p`` and draws its strength from its range. All draws come from ``rng``; the
    parameter table is drawn for the whole batch first, so an image's parameters do not
    depend on which transforms fired on the others.
    """
    if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != np.uint8:
        raise ValueError(f"randomize_images wants (B, H, W, 3) uint8, got {images.shape} {images.dtype}")
    b, h, w, _ = images.shape
    probs = np.array([getattr(config, f"{t}_p") for t in TRANSFORMS])
    fire = rng.random((b, len(TRANSFORMS))) < probs
    thr = rng.uniform(*config.solarize_threshold, b)
    sharp = rng.uniform(*config.sharpness_factor, b)
    bright = rng.uniform(*config.brightness_factor, b)
    gam = rng.uniform(*config.gamma, b)
    std = rng.uniform(*config.noise_std, b)
    sigma = rng.uniform(*config.blur_sigma_px, b)
    boxes = _erase_boxes(config, rng, b, h, w)
    colours = rng.integers(0, 256, (b, 3)).astype(np.uint8)
    noise_seeds = rng.integers(0, 2**63, b)
    out = np.empty_like(images)
    for n in range(b):
        im = images[n]
        f = fire[n]
        if f[0]:
            im = solarize(im, thr[n])
        if f[1]:
            im = sharpness(im, sharp[n])
        if f[2]:
            im = brightness(im, bright[n])
        if f[3]:
            im = gamma(im, gam[n])
        if f[4]:
            im = gaussian_noise(im, std[n], np.random.default_rng(noise_seeds[n]))
        if f[5]:
            im = gaussian_blur(im, sigma[n], config.blur_kernel_px)
        if f[6]:
            im = erase(im, *boxes[n], colours[n])
        out[n] = im
    return out
