"""Camera rays in torch, through the OPENCV radial-tangential model of :mod:`tubenerf_flow.camera`.

A NeRF render must line up pixel for pixel with the real frame, so rays are cast through the
same distortion model COLMAP estimated (k1, k2, p1, p2), with the COLMAP pixel convention:
the centre of pixel (row i, column j) is (u, v) = (j + 0.5, i + 0.5).

Distortion (normalized image plane, undistorted (x, y) -> distorted (x_d, y_d)), r^2 = x^2 + y^2:

    x_d = x (1 + k1 r^2 + k2 r^4) + 2 p1 x y + p2 (r^2 + 2 x^2)
    y_d = y (1 + k1 r^2 + k2 r^4) + p1 (r^2 + 2 y^2) + 2 p2 x y

Unprojection inverts it by Newton's method on the 2x2 system (as accurate as the float64
arithmetic allows, also for the strong barrel distortion of a wide lens).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from tubenerf_flow.camera import Camera


class UndistortionError(ValueError):
    """The distortion model cannot be inverted at some pixels (the lens model folds over)."""


def distort(xn: torch.Tensor, dist: tuple[float, float, float, float]) -> torch.Tensor:
    """Undistorted normalized points xn: (..., 2) -> distorted normalized points (..., 2)."""
    k1, k2, p1, p2 = dist
    x, y = xn[..., 0], xn[..., 1]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return torch.stack([xd, yd], dim=-1)


def undistort(xd: torch.Tensor, dist: tuple[float, float, float, float], iters: int = 12,
              tol: float = 1e-12) -> torch.Tensor:
    """Distorted normalized points xd: (..., 2) -> undistorted (..., 2), by Newton's method.

    Raises :class:`UndistortionError` when the residual stays above ``sqrt(tol)``: the
    distortion polynomial is not invertible there (check k1, k2 against the image size).
    """
    if not any(dist):
        return xd.clone()
    k1, k2, p1, p2 = dist
    xy = xd.clone()
    for _ in range(iters):
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2
        dradial = 2 * k1 + 4 * k2 * r2  # d(radial)/d(r2) * 2
        res = distort(xy, dist) - xd
        # Jacobian of distort at (x, y).
        j00 = radial + x * dradial * x + 2 * p1 * y + 6 * p2 * x
        j01 = x * dradial * y + 2 * p1 * x + 2 * p2 * y
        j10 = y * dradial * x + 2 * p1 * x + 2 * p2 * y
        j11 = radial + y * dradial * y + 6 * p1 * y + 2 * p2 * x
        det = j00 * j11 - j01 * j10
        dx = (j11 * res[..., 0] - j01 * res[..., 1]) / det
        dy = (-j10 * res[..., 0] + j00 * res[..., 1]) / det
        xy = torch.stack([x - dx, y - dy], dim=-1)
        if float(res.abs().max()) < tol:
            break
    worst = float((distort(xy, dist) - xd).abs().max())
    if not worst < tol ** 0.5:
        raise UndistortionError(
            f"undistortion did not converge (residual {worst:.3g}) for dist={dist}: the lens model "
            "folds over inside the image; refit the camera or crop the image")
    return xy


def project(camera: Camera, pts_c: torch.Tensor) -> torch.Tensor:
    """Points in the OpenCV camera frame pts_c: (..., 3) -> pixels (..., 2) (centres at +0.5)."""
    xn = pts_c[..., :2] / pts_c[..., 2:3]
    xd = distort(xn, camera.dist)
    return torch.stack([camera.fx * xd[..., 0] + camera.cx, camera.fy * xd[..., 1] + camera.cy], dim=-1)


def unproject(camera: Camera, uv: torch.Tensor) -> torch.Tensor:
    """Pixels uv: (..., 2) -> unit-z ray directions (..., 3) in the OpenCV camera frame."""
    xd = torch.stack([(uv[..., 0] - camera.cx) / camera.fx, (uv[..., 1] - camera.cy) / camera.fy], dim=-1)
    xn = undistort(xd, camera.dist)
    return torch.cat([xn, torch.ones_like(xn[..., :1])], dim=-1)


def pixel_centers(camera: Camera, dtype: torch.dtype = torch.float64,
                  device: str | torch.device = "cpu") -> torch.Tensor:
    """(H, W, 2) pixel-centre coordinates (u, v) = (column + 0.5, row + 0.5)."""
    v, u = torch.meshgrid(torch.arange(camera.height, dtype=dtype, device=device) + 0.5,
                          torch.arange(camera.width, dtype=dtype, device=device) + 0.5, indexing="ij")
    return torch.stack([u, v], dim=-1)


def camera_directions(camera: Camera, device: str | torch.device = "cpu") -> torch.Tensor:
    """Unit-length ray directions (H*W, 3) in the camera frame, row-major pixel order, float32.

    Computed in float64 (the Newton undistortion) and rounded once.
    """
    d = unproject(camera, pixel_centers(camera)).reshape(-1, 3)
    d = d / d.norm(dim=-1, keepdim=True)
    return d.to(device=device, dtype=torch.float32)


@dataclass(frozen=True)
class Rays:
    """A flat batch of R rays in the world (robot) frame."""

    origins: torch.Tensor
    """(R, 3) camera centres, m."""
    dirs: torch.Tensor
    """(R, 3) unit directions."""


def world_rays(dirs_c: torch.Tensor, c2w: torch.Tensor) -> Rays:
    """Rays of every pixel of B cameras.

    dirs_c: (P, 3) unit directions in the camera frame (from :func:`camera_directions`);
    c2w: (B, 4, 4) camera-to-world poses T_IC (OpenCV camera). Returns B*P rays, pose-major.

    A ray's direction does not depend on B: each is three products summed in one order, where an
    einsum (a batched GEMM) rounds by the GEMM's blocking, which changes with B and the CPU (with
    AVX-512, one camera's rays differed by 1 ulp between a batch of 3 and one alone), so a frame
    rendered alone would not equal the same frame in a batch.
    """
    rot = c2w[:, :3, :3].to(dirs_c)
    d = (rot[:, None, :, :] * dirs_c[None, :, None, :]).sum(-1).reshape(-1, 3)
    o = c2w[:, None, :3, 3].to(dirs_c).expand(-1, dirs_c.shape[0], -1).reshape(-1, 3)
    return Rays(o.contiguous(), d.contiguous())
