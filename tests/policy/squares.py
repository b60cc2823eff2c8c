"""A synthetic, learnable visuomotor task written in the real training-set format.

Each image is dark noise with one bright 8x8 square; the square's pixel position encodes the
planar position (px, py) in [-1, 1] m. The action depends on that position (only visible in
the image) and on o_other, so a student must read both inputs to beat a constant predictor.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from tubenerf_flow.policy.dataset import ShardWriter

HW = (48, 64)
HORIZON = 5
SQUARE = 8


def square_samples(n: int, rng: np.random.Generator, hw: tuple[int, int] = HW, horizon: int = HORIZON) -> dict:
    """n samples of the square task: images (n,H,W,3) uint8 and labels in raw units."""
    h, w = hw
    pxy = rng.uniform(-1.0, 1.0, size=(n, 2))
    cols = np.round((pxy[:, 0] + 1) / 2 * (w - SQUARE)).astype(int)
    rows = np.round((pxy[:, 1] + 1) / 2 * (h - SQUARE)).astype(int)
    images = rng.integers(0, 60, size=(n, h, w, 3), dtype=np.uint8)
    for i in range(n):
        images[i, rows[i]:rows[i] + SQUARE, cols[i]:cols[i] + SQUARE] = (250, 220, 90)
    # the realized position is the quantized one the image shows
    pxy = np.stack([cols / (w - SQUARE) * 2 - 1, rows / (h - SQUARE) * 2 - 1], axis=1)
    o_other = rng.normal(0.0, [0.2, 0.5, 0.5, 0.2, 0.1, 0.1], size=(n, 6))
    x_des = np.zeros((n, horizon, 8))
    x_des[:, :, 0] = np.linspace(0.0, 0.5, horizon)[None] + rng.normal(0, 0.3, size=(n, 1))
    x_des[:, :, 2] = 1.0
    u = np.stack([-0.3 * pxy[:, 1], 0.3 * pxy[:, 0] - 0.2 * x_des[:, 0, 0], 2.0 * o_other[:, 0]], axis=1)
    x = np.zeros((n, 8))
    x[:, :2] = pxy
    x[:, 2:] = o_other
    return {"images": images, "o_other": o_other, "x_des": x_des, "u": u, "x": x}


def write_square_set(folder: Path, n: int, shard_size: int, seed: int = 0, batch: int = 64,
                     hw: tuple[int, int] = HW) -> Path:
    """A training set of n square-task samples, one demonstration step per sample."""
    rng = np.random.default_rng(seed)
    with ShardWriter(folder, shard_size, hw, HORIZON, meta={"task": "square"}) as wr:
        for start in range(0, n, batch):
            b = min(batch, n - start)
            s = square_samples(b, rng, hw)
            wr.add(**s, source=rng.integers(0, 3, size=b).astype(np.uint8),
                   step=np.arange(start, start + b), demo=0)
    return folder


