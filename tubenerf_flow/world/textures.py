"""Procedural, non-repetitive textures for the indoor scene, generated in numpy from a seed.

Structure-from-motion needs dense, distinctive texture at every scale the camera sees, so each
texture stacks: multi-octave value noise through a random colour palette, random filled shapes
(discs, rotated rectangles, polygons, strokes), high-contrast patches (checkers, stripes),
text-like marks drawn with OpenCV's built-in Hershey fonts, and a fine grain. Every value is
kept in [8, 245] so a rendered pixel is never the pure white of PyBullet's empty background.
"""

from __future__ import annotations

import string

import cv2
import numpy as np

LO, HI = 8, 245
"""Texture values stay in [LO, HI] (uint8)."""

_FONTS = (cv2.FONT_HERSHEY_SIMPLEX, cv2.FONT_HERSHEY_DUPLEX, cv2.FONT_HERSHEY_COMPLEX,
          cv2.FONT_HERSHEY_TRIPLEX, cv2.FONT_HERSHEY_PLAIN, cv2.FONT_HERSHEY_SCRIPT_SIMPLEX)
_CHARS = string.ascii_uppercase + string.digits + "#%&+=<>"


def value_noise(rng: np.random.Generator, size_px: int, octaves: int = 6, base_cells: int = 3,
                persistence: float = 0.6) -> np.ndarray:
    """Multi-octave value noise (size_px, size_px) float32 in [0, 1]: octave k is a random
    (base_cells 2^k)² grid upsampled bicubically, with amplitude persistence^k. The octaves are
    summed at half resolution (their finest cells still span >= 2 px there) and upsampled once."""
    half = max(size_px // 2, 8)
    acc = np.zeros((half, half), dtype=np.float32)
    amp, total = 1.0, 0.0
    for k in range(octaves):
        cells = min(base_cells * 2**k, half // 2)
        grid = rng.random((cells + 1, cells + 1), dtype=np.float32)
        acc += amp * cv2.resize(grid, (half, half), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= persistence
    acc = cv2.resize(acc / total, (size_px, size_px), interpolation=cv2.INTER_LINEAR)
    lo, hi = float(acc.min()), float(acc.max())
    return (acc - lo) / max(hi - lo, 1e-6)


def _palette(rng: np.random.Generator, n: int = 4) -> np.ndarray:
    """n random colours (n, 3) float32 in [0, 255], spread in brightness."""
    cols = rng.uniform(0, 255, size=(n, 3)).astype(np.float32)
    order = np.argsort(cols.sum(1))
    cols = cols[order]
    cols[0] *= 0.35  # one dark and one light anchor give contrast
    cols[-1] = 255 - 0.35 * (255 - cols[-1])
    return cols


def _colourize(noise: np.ndarray, palette: np.ndarray) -> np.ndarray:
    """Map noise (H, W) in [0, 1] through a piecewise-linear palette (n, 3) -> (H, W, 3)
    float32, by a 256-entry lookup table."""
    stops = np.linspace(0.0, 1.0, len(palette))
    levels = np.linspace(0.0, 1.0, 256)
    lut = np.stack([np.interp(levels, stops, palette[:, c]) for c in range(3)], axis=1).astype(np.float32)
    return np.take(lut, (noise * 255.0).astype(np.uint8), axis=0)  # the same values as lut[...], 5x sooner


def _colour(rng: np.random.Generator) -> tuple[int, int, int]:
    if rng.random() < 0.35:  # high-contrast black or white-ish
        v = int(rng.choice([LO, HI]))
        return (v, v, v)
    return tuple(int(v) for v in rng.integers(LO, HI + 1, size=3))


def _shapes(img: np.ndarray, rng: np.random.Generator, n: int) -> None:
    s = img.shape[0]
    for _ in range(n):
        kind = rng.integers(4)
        col = _colour(rng)
        r = int(s * rng.uniform(0.01, 0.09))
        c = tuple(int(v) for v in rng.integers(0, s, size=2))
        if kind == 0:
            cv2.circle(img, c, r, col, -1 if rng.random() < 0.7 else max(1, r // 5), cv2.LINE_AA)
        elif kind == 1:
            box = cv2.boxPoints(((float(c[0]), float(c[1])), (float(2 * r), float(r * rng.uniform(0.3, 2))),
                                 float(rng.uniform(0, 180))))
            cv2.fillPoly(img, [box.astype(np.int32)], col, cv2.LINE_AA)
        elif kind == 2:
            k = int(rng.integers(3, 8))
            ang = np.sort(rng.uniform(0, 2 * np.pi, k))
            rad = r * rng.uniform(0.4, 1.3, k)
            pts = np.stack([c[0] + rad * np.cos(ang), c[1] + rad * np.sin(ang)], 1).astype(np.int32)
            cv2.fillPoly(img, [pts], col, cv2.LINE_AA)
        else:
            d = tuple(int(v) for v in rng.integers(0, s, size=2))
            cv2.line(img, c, d, col, max(1, int(s * rng.uniform(0.002, 0.012))), cv2.LINE_AA)


def _patches(img: np.ndarray, rng: np.random.Generator, n: int) -> None:
    """Checkerboards and stripes in random small windows."""
    s = img.shape[0]
    for _ in range(n):
        w, h = (int(v) for v in rng.integers(s // 16, s // 5, size=2))
        x, y = (int(v) for v in rng.integers(0, s - max(w, h), size=2))
        cell = int(rng.integers(2, max(3, min(w, h) // 3)))
        yy, xx = np.mgrid[0:h, 0:w]
        if rng.random() < 0.5:
            on = ((xx // cell + yy // cell) % 2).astype(bool)
        else:
            a = rng.uniform(0, np.pi)
            on = ((np.cos(a) * xx + np.sin(a) * yy) // cell % 2).astype(bool)
        c0, c1 = np.array(_colour(rng), np.uint8), np.array(_colour(rng), np.uint8)
        if np.abs(c0.astype(int) - c1.astype(int)).sum() < 150:
            c0, c1 = np.array([LO] * 3, np.uint8), np.array([HI] * 3, np.uint8)
        img[y:y + h, x:x + w] = np.where(on[..., None], c0, c1)


def _text(img: np.ndarray, rng: np.random.Generator, n: int) -> None:
    s = img.shape[0]
    for _ in range(n):
        txt = "".join(rng.choice(list(_CHARS), size=int(rng.integers(2, 9))))
        font = int(rng.choice(_FONTS))
        scale = s / 512 * rng.uniform(0.5, 2.5)
        org = (int(rng.integers(0, int(s * 0.8))), int(rng.integers(int(s * 0.08), s)))
        cv2.putText(img, txt, org, font, scale, _colour(rng), max(1, int(round(scale * rng.uniform(1, 3)))),
                    cv2.LINE_AA)


def procedural_texture(rng: np.random.Generator, size_px: int = 256, detail: float = 1.0) -> np.ndarray:
    """A square RGB texture (size_px, size_px, 3) uint8 in [LO, HI]; ``detail`` scales the
    number of shapes, patches and marks."""
    img = _colourize(value_noise(rng, size_px), _palette(rng))
    # a second, finer noise layer modulates brightness so no region is flat
    img *= (0.75 + 0.5 * value_noise(rng, size_px, octaves=3, base_cells=24))[..., None]
    img = np.clip(img, LO, HI).astype(np.uint8)
    _shapes(img, rng, int(40 * detail))
    _patches(img, rng, int(4 * detail))
    _text(img, rng, int(14 * detail))
    grain = rng.integers(-10, 11, size=img.shape[:2], dtype=np.int16)[..., None]
    return np.clip(img.astype(np.int16) + grain, LO, HI).astype(np.uint8)


def flat_colour(rng: np.random.Generator) -> tuple[float, float, float]:
    """A random matte RGB colour in [0.15, 0.85] for the textureless scene."""
    return tuple(float(v) for v in rng.uniform(0.15, 0.85, size=3))
