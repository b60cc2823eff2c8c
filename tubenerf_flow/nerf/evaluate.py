"""Evaluating a fitted field: held-out frames, views inside the tube, the render speed.

- :func:`holdout_mask` every k-th frame held out;
- :func:`evaluate_holdout` PSNR / SSIM / detail ratio of the held-out frames at 128×96 (beside what the
  truth blurred by 2 px scores, the reference a field must beat), PSNR at the training resolution, and the render speed at each policy resolution (held-out views per second, after the
  one-time render cache): ``render_fps`` at 128×96, ``render_fps_64x48`` at 64×48;
- :func:`side_by_side` a PNG of real | rendered rows.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tubenerf_flow.camera import Camera
from tubenerf_flow.nerf.field import Field
from tubenerf_flow.nerf.render import blurred, detail_ratio, psnr, render, ssim

EVAL_WH = (128, 96)
"""The paper profile's policy resolution: held-out and tube metrics are taken there."""
FPS_WH = ((128, 96), (64, 48))
"""``render_fps`` is timed at each resolution a student reads: 128×96 (the paper profile; the metric
``render_fps``) and 64×48 (the quick profile's ``task.image_width = 64``; ``render_fps_64x48``)."""
BLUR_REF_PX = 2.0
"""The reference blur: the held-out truth blurred by a Gaussian of this sigma (px at 128×96) is scored
too (``ssim_holdout_blur2px``, ``detail_ratio_holdout_blur2px``): a field no better than it is not good."""
FPS_PASSES = 3
"""``render_fps`` is the best of this many passes over the held-out poses (another process on the
machine only ever slows a pass down), as ``benchmarks/nerf.py`` times it."""


def level_seconds(stamps: list[tuple[int, float]], ran: list[int], t0: float, t_end: float) -> list[float]:
    """Wall seconds of each level, from the progress stamps (every ``progress_every`` steps)."""
    ends = [next((t for s, t in stamps if s >= b), t_end) for b in np.cumsum(ran)[:-1]] + [t_end]
    return [round(b - a, 1) for a, b in zip([t0, *ends[:-1]], ends)]


def holdout_mask(n: int, every: int) -> np.ndarray:
    """(n,) bool: frame i is held out when i % every == every // 2."""
    return np.arange(n) % every == every // 2


def resized(camera: Camera, images: np.ndarray) -> np.ndarray:
    """Images (N, H, W, 3) area-averaged to ``camera``'s resolution (a sensor integrates over its pixel)."""
    import cv2

    if len(images) == 0:
        return np.zeros((0, camera.height, camera.width, 3), np.uint8)
    return np.stack([cv2.resize(im, (camera.width, camera.height), interpolation=cv2.INTER_AREA) for im in images])


@dataclass
class Holdout:
    """What :func:`evaluate_holdout` measured."""

    metrics: dict
    """psnr_holdout_db, psnr_holdout_train_res_db, ssim_holdout, detail_ratio_holdout, the same two of the
    truth blurred by 2 px (ssim_holdout_blur2px, detail_ratio_holdout_blur2px), render_fps, render_cache_s."""
    truth: np.ndarray
    """(N, 96, 128, 3) held-out frames at 128×96."""
    pred: np.ndarray
    """(N, 96, 128, 3) the field's renders at their poses."""


def evaluate_holdout(field: Field, images: np.ndarray, poses: np.ndarray, camera: Camera,
                     train_width: int) -> Holdout:
    """Score the field on held-out frames images: (N, H, W, 3) taken at poses: (N, 4, 4) T_IC by
    ``camera`` (full resolution), at 128×96 and at ``train_width`` px wide."""
    small = camera.scaled(*EVAL_WH)
    train_cam = camera.scaled(train_width, camera.height * train_width // camera.width)
    gt_small, gt_train = resized(small, images), resized(train_cam, images)
    t = time.perf_counter()
    render(field, poses[:1], small)  # builds the render cache (corner values per occupied cell) once
    cache_s = time.perf_counter() - t
    fps, pred_small = {}, None
    for wh in FPS_WH:
        fps[fps_metric(*wh)], pred = render_fps(field, poses, camera.scaled(*wh))
        if wh == EVAL_WH:
            pred_small = pred
    pred_train = render(field, poses, train_cam)
    metrics = {"psnr_holdout_db": round(psnr(pred_small, gt_small), 3),
               "psnr_holdout_train_res_db": round(psnr(pred_train, gt_train), 3),
               **detail_metrics(pred_small, gt_small),
               **fps, "render_cache_s": round(cache_s, 2)}
    return Holdout(metrics, gt_small, pred_small)


def detail_metrics(pred: np.ndarray, truth: np.ndarray) -> dict:
    """SSIM and detail ratio of renders pred against truth (N, H, W, 3), and of the truth blurred by
    BLUR_REF_PX against itself (the figures a field must beat)."""
    ref = blurred(truth, BLUR_REF_PX)
    return {"ssim_holdout": round(ssim(pred, truth), 4), "detail_ratio_holdout": round(detail_ratio(pred, truth), 4),
            "ssim_holdout_blur2px": round(ssim(ref, truth), 4),
            "detail_ratio_holdout_blur2px": round(detail_ratio(ref, truth), 4)}


def fps_metric(width: int, height: int) -> str:
    """The name of the render-speed metric at width x height: ``render_fps`` at 128×96, else
    ``render_fps_<w>x<h>``."""
    return "render_fps" if (width, height) == EVAL_WH else f"render_fps_{width}x{height}"


def render_fps(field: Field, poses: np.ndarray, camera: Camera) -> tuple[float, np.ndarray]:
    """(images per second, the images) of ``field`` rendering poses (N, 4, 4) through ``camera``:
    the best of FPS_PASSES passes, rounded to 0.01."""
    best, imgs = np.inf, None
    for _ in range(FPS_PASSES):
        t = time.perf_counter()
        imgs = render(field, poses, camera)
        best = min(best, time.perf_counter() - t)
    return round(len(poses) / best, 2), imgs


def side_by_side(path: str | Path, real: np.ndarray, pred: np.ndarray) -> None:
    """Write rows of real | rendered images (RGB uint8) as a PNG (nothing when there are none)."""
    import cv2

    if len(real) == 0:
        return
    rows = [np.concatenate([r, p], axis=1) for r, p in zip(real, pred)]
    cv2.imwrite(str(path), np.concatenate(rows, axis=0)[..., ::-1])
