"""Rendering a fitted field at camera poses, and the image metrics (PSNR, SSIM, detail ratio)."""

from __future__ import annotations

import functools

import numpy as np
import torch
import torch.nn.functional as F

from tubenerf_flow.camera import Camera
from tubenerf_flow.nerf.field import Field, NerfError
from tubenerf_flow.nerf.march import MarchSettings, render_rays
from tubenerf_flow.nerf.rays import camera_directions, world_rays


@functools.lru_cache(maxsize=16)
def _directions(camera: Camera, device: str) -> torch.Tensor:
    return camera_directions(camera, device)


RENDER_T_MIN = 0.1
"""Rendering stops a ray at this transmittance, checked at the end of each window: the 10 % left
would mostly fall on the same surface (its cost in PSNR: ``benchmarks/NOTES.md``)."""


def settings_of(field: Field, t_min: float = RENDER_T_MIN) -> MarchSettings:
    """The sampling a field was trained with, for rendering: jumps land within 2 samples of the
    first occupied cell (up to 12 jumps), then windows of the field's size."""
    return MarchSettings(step_m=field.step_m, window=field.window, t_min=t_min, min_jump=2, max_jumps=12)


def _as_poses(poses, device: torch.device) -> torch.Tensor:
    pt = torch.as_tensor(np.asarray(poses, dtype=np.float32) if not torch.is_tensor(poses) else poses)
    if pt.ndim == 2:
        pt = pt.unsqueeze(0)
    if pt.ndim != 3 or pt.shape[1:] != (4, 4):
        raise NerfError(f"poses must be (B, 4, 4) camera-to-world matrices, got shape {tuple(pt.shape)}")
    return pt.to(device=device, dtype=torch.float32)


@torch.no_grad()
def render_float(field: Field, poses, camera: Camera, chunk_rays: int = 1 << 17) -> torch.Tensor:
    """Colours (B, H, W, 3) in [0, 1] of the field seen from poses (B, 4, 4) T_IC (OpenCV camera)."""
    dev = field.table.device
    pt = _as_poses(poses, dev)
    dirs_c = _directions(camera, str(dev))
    settings = settings_of(field)
    blocks = field.blocks()
    p = dirs_c.shape[0]
    per_chunk = max(1, chunk_rays // p)
    out = []
    for b in range(0, pt.shape[0], per_chunk):
        rays = world_rays(dirs_c, pt[b:b + per_chunk])
        out.append(render_rays(field, rays, settings, blocks=blocks).view(-1, camera.height, camera.width, 3))
    return torch.cat(out)


def render(field: Field, poses, camera: Camera, chunk_rays: int = 1 << 17, supersample: int = 1) -> np.ndarray:
    """Images (B, H, W, 3) uint8 of the field at camera-to-world poses (B, 4, 4) in the robot frame.

    ``camera`` fixes the resolution and the distortion (e.g. ``camera.scaled(128, 96)``); the
    render lines up pixel for pixel with a frame taken by that camera. ``supersample`` = s renders
    at s times that resolution and area-averages down. Deterministic; rays are processed
    ``chunk_rays`` at a time to bound memory. No poses give an empty (0, H, W, 3) stack.
    """
    h, w, s = camera.height, camera.width, int(supersample)
    if len(poses) == 0:
        return np.zeros((0, h, w, 3), np.uint8)
    rgb = render_float(field, poses, camera if s == 1 else camera.scaled(w * s, h * s), chunk_rays)
    imgs = (rgb.clamp(0, 1) * 255 + 0.5).to(torch.uint8).cpu().numpy()
    if s > 1:
        imgs = imgs.reshape(len(imgs), h, s, w, s, 3).mean(axis=(2, 4)).round().astype(np.uint8)
    return imgs


def _to_float(img) -> torch.Tensor:
    t = torch.as_tensor(np.asarray(img)) if not torch.is_tensor(img) else img
    if t.dtype == torch.uint8:
        return t.float() / 255.0
    return t.float()


def psnr(a, b) -> float:
    """Peak signal-to-noise ratio (dB) of two images or stacks (..., H, W, 3): uint8 or [0, 1] float."""
    ta, tb = _to_float(a), _to_float(b)
    if ta.shape != tb.shape:
        raise NerfError(f"psnr needs equal shapes, got {tuple(ta.shape)} and {tuple(tb.shape)}")
    mse = float(((ta - tb) ** 2).mean())
    return float("inf") if mse == 0 else float(-10 * np.log10(mse))


@functools.lru_cache(maxsize=4)
def _gauss_window(size: int, sigma: float) -> torch.Tensor:
    x = torch.arange(size, dtype=torch.float32) - (size - 1) / 2
    g = torch.exp(-x * x / (2 * sigma * sigma))
    g = g / g.sum()
    return g[:, None] * g[None, :]


def ssim(a, b, window: int = 11, sigma: float = 1.5) -> float:
    """Mean SSIM (Wang et al. 2004) of images (H, W, 3) or stacks (B, H, W, 3), uint8 or [0, 1].

    Gaussian window ``window`` x ``window`` (sigma 1.5), C1 = 0.01^2, C2 = 0.03^2, per channel,
    valid convolution (no padding), averaged over pixels, channels and images.
    """
    ta, tb = _to_float(a), _to_float(b)
    if ta.shape != tb.shape:
        raise NerfError(f"ssim needs equal shapes, got {tuple(ta.shape)} and {tuple(tb.shape)}")
    if ta.ndim == 3:
        ta, tb = ta[None], tb[None]
    if min(ta.shape[1:3]) < window:
        raise NerfError(f"ssim needs images of at least {window} px, got {tuple(ta.shape[1:3])}")
    x, y = ta.permute(0, 3, 1, 2), tb.permute(0, 3, 1, 2)
    c = x.shape[1]
    k = _gauss_window(window, sigma).to(x)[None, None].expand(c, 1, window, window)
    conv = functools.partial(F.conv2d, weight=k, groups=c)
    mx, my = conv(x), conv(y)
    sxx = conv(x * x) - mx * mx
    syy = conv(y * y) - my * my
    sxy = conv(x * y) - mx * my
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    return float(s.mean())


def gradient_energy(img) -> float:
    """Mean gradient magnitude |∇I| of the grey level of images (H, W, 3) or stacks (B, H, W, 3), uint8 or
    [0, 1] (forward differences, in grey levels per pixel): the image's fine detail."""
    t = _to_float(img).mean(-1)
    dx, dy = t[..., :-1, 1:] - t[..., :-1, :-1], t[..., 1:, :-1] - t[..., :-1, :-1]
    return float(torch.sqrt(dx * dx + dy * dy).mean())


def detail_ratio(pred, truth) -> float:
    """gradient_energy(pred) / gradient_energy(truth): 1 keeps the truth's detail, a field that
    smooths it away scores below (the truth blurred by 2 px: 0.21 in the built-in room at 128×96). Noise
    raises it, which SSIM and PSNR catch."""
    if np.shape(pred) != np.shape(truth):
        raise NerfError(f"detail_ratio needs equal shapes, got {tuple(np.shape(pred))} and {tuple(np.shape(truth))}")
    return gradient_energy(pred) / max(gradient_energy(truth), 1e-12)


def blurred(images: np.ndarray, sigma_px: float) -> np.ndarray:
    """Images (N, H, W, 3) uint8 blurred by a Gaussian of ``sigma_px`` (the reference a field must beat)."""
    import cv2

    return np.stack([cv2.GaussianBlur(im, (0, 0), sigma_px, borderType=cv2.BORDER_REFLECT) for im in images]) \
        if len(images) else images
