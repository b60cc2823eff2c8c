"""The onboard camera: PyBullet TinyRenderer images from an OpenCV camera pose and intrinsics.

``render(client, camera, T_IC)`` returns exactly the image that
:class:`tubenerf_flow.camera.Camera` describes: a world point X lands at pixel
``camera.project(T_CI X)`` (pixel centres at +0.5), including an off-centre principal point
and OpenCV radial-tangential distortion.

How: PyBullet's view matrix is OpenGL (camera looks down -z, y up) and column-major, so it is
V = diag(1, -1, -1, 1) T_IC⁻¹, flattened column by column. The projection is
built from fx, fy, cx, cy (not from a FOV) so the principal point can be anywhere. With
distortion, a pinhole image with the same focal lengths is rendered on a canvas wide enough to
hold every undistorted ray of the output pixels, then resampled with ``cv2.remap`` through
``Camera.unproject`` (the inverse of the distortion model that ``Camera.project`` applies).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import pybullet as p

from tubenerf_flow.camera import Camera
from tubenerf_flow.world.errors import RenderError, WorldConfigError

GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])
"""OpenCV camera frame (x right, y down, z forward) to OpenGL's (x right, y up, z backward)."""
TINY_RENDERER_SHIFT_PX = (-0.5, 0.5)
"""Principal-point shift (du, dv) that makes TinyRenderer's pixels centred at +0.5: it
samples pixel columns at integer u and rows at integer v counted from the bottom, so an
unshifted point at (u, v) appears half a pixel right of and above where ``Camera.project``
puts it (measured with a marker; ``tests/world/test_camera.py`` pins it)."""


def default_camera(width: int = 640, height: int = 480, hfov_deg: float = 90.0,
                   dist: tuple[float, float, float, float] = (-0.05, 0.0, 0.0, 0.0)) -> Camera:
    """The world's true onboard camera: 640×480 for mapping, wide 90° HFOV, mild barrel
    distortion k1 = -0.05. The policy camera is ``default_camera().scaled(128, 96)``."""
    return Camera.from_fov(width, height, hfov_deg, dist)


@dataclass(frozen=True)
class RenderSettings:
    """TinyRenderer options shared by every view of a scene."""

    near_m: float = 0.03
    """Near clipping plane (m)."""
    far_m: float = 80.0
    """Far clipping plane (m); must exceed the scene's diagonal."""
    light_direction: tuple[float, float, float] = (0.35, 0.25, 1.0)
    """Direction towards the (directional) light, world frame."""
    ambient: float = 0.62
    """Ambient light coefficient."""
    diffuse: float = 0.38
    """Diffuse light coefficient; ambient + diffuse <= 1 keeps textures below saturation."""
    margin_px: int = 2
    """Extra pixels around the undistortion canvas (bilinear sampling needs a neighbour)."""
    supersample: int = 2
    """Render at this integer multiple k of the resolution and area-average down. TinyRenderer
    samples textures nearest-neighbour without mipmaps, so distant texture aliases into
    view-dependent noise; a real sensor integrates over each pixel. Measured on 30 mapping
    frames of T1 at 640×480: with k = 1 COLMAP's self-calibration diverged (fx 729, fy 411 for
    a true 320) at 1.26 px reprojection; with k = 2 it found fx 320.3, fy 319.9, k1 -0.0505 at
    0.29 px. Costs about k² in render time."""

    def __post_init__(self) -> None:
        if not (0.0 < self.near_m < self.far_m) or not np.isfinite(self.far_m):
            raise WorldConfigError(f"RenderSettings needs 0 < near_m < far_m, got {self.near_m!r}, {self.far_m!r}")
        if self.ambient < 0 or self.diffuse < 0 or self.ambient + self.diffuse > 1.0 + 1e-9:
            raise WorldConfigError(
                f"RenderSettings needs ambient, diffuse >= 0 with a sum <= 1, got {self.ambient!r}, {self.diffuse!r}")
        if self.margin_px < 1:
            raise WorldConfigError(f"RenderSettings.margin_px must be >= 1, got {self.margin_px!r}")
        if not 1 <= self.supersample <= 8:
            raise WorldConfigError(f"RenderSettings.supersample must be in [1, 8], got {self.supersample!r}")


def opengl_view(T_IC: np.ndarray) -> np.ndarray:
    """OpenGL view matrix (4, 4), world -> GL camera, of an OpenCV camera-to-world pose T_IC."""
    T_IC = np.asarray(T_IC, dtype=float)
    if T_IC.shape != (4, 4) or not np.all(np.isfinite(T_IC)):
        raise RenderError(f"T_IC must be a finite (4, 4) pose, got shape {T_IC.shape}")
    return GL_FROM_CV @ np.linalg.inv(T_IC)


def opengl_projection(camera: Camera, near_m: float, far_m: float) -> np.ndarray:
    """OpenGL projection (4, 4) of a pinhole with fx, fy, cx, cy (pixels, centres at +0.5).

    NDC x = 2 u / W - 1 and NDC y = 1 - 2 v / H (row 0 at the top), with u = fx X/Z + cx,
    v = fy Y/Z + cy for an OpenCV point (X, Y, Z) = (x_gl, -y_gl, -z_gl).
    """
    w, h = camera.width, camera.height
    m = np.zeros((4, 4))
    m[0, 0] = 2.0 * camera.fx / w
    m[0, 2] = 1.0 - 2.0 * camera.cx / w
    m[1, 1] = 2.0 * camera.fy / h
    m[1, 2] = 2.0 * camera.cy / h - 1.0
    m[2, 2] = -(far_m + near_m) / (far_m - near_m)
    m[2, 3] = -2.0 * far_m * near_m / (far_m - near_m)
    m[3, 2] = -1.0
    return m


@dataclass(frozen=True)
class _Plan:
    """How to produce a camera's image: the pinhole to render and the remap into the output."""

    pinhole: Camera
    map_x: np.ndarray | None
    """(H, W) float32 source column for cv2.remap (integer-centred), None without distortion."""
    map_y: np.ndarray | None


@lru_cache(maxsize=16)
def _plan(camera: Camera, margin_px: int) -> _Plan:
    if not any(camera.dist):
        return _Plan(camera, None, None)
    xn = camera.unproject(camera.pixel_centers())[..., :2]  # (H, W, 2) undistorted normalized
    # every output pixel's bilinear footprint must land inside the canvas
    x0, x1 = float(xn[..., 0].min()), float(xn[..., 0].max())
    y0, y1 = float(xn[..., 1].min()), float(xn[..., 1].max())
    cx = -camera.fx * x0 + margin_px
    cy = -camera.fy * y0 + margin_px
    width = int(np.ceil(camera.fx * x1 + cx + margin_px))
    height = int(np.ceil(camera.fy * y1 + cy + margin_px))
    pinhole = Camera(width, height, camera.fx, camera.fy, cx, cy)
    map_x = (camera.fx * xn[..., 0] + cx - 0.5).astype(np.float32)
    map_y = (camera.fy * xn[..., 1] + cy - 0.5).astype(np.float32)
    return _Plan(pinhole, map_x, map_y)


def _render_pinhole(client: int, camera: Camera, T_IC: np.ndarray, settings: RenderSettings,
                    with_mask: bool) -> tuple[np.ndarray, np.ndarray | None]:
    view = opengl_view(T_IC)
    du, dv = TINY_RENDERER_SHIFT_PX
    shifted = Camera(camera.width, camera.height, camera.fx, camera.fy, camera.cx + du, camera.cy + dv)
    proj = opengl_projection(shifted, settings.near_m, settings.far_m)
    flags = 0 if with_mask else p.ER_NO_SEGMENTATION_MASK
    try:
        w, h, rgba, _, seg = p.getCameraImage(
            camera.width, camera.height, viewMatrix=view.T.reshape(-1).tolist(),
            projectionMatrix=proj.T.reshape(-1).tolist(), renderer=p.ER_TINY_RENDERER,
            lightDirection=list(settings.light_direction), lightAmbientCoeff=settings.ambient,
            lightDiffuseCoeff=settings.diffuse, lightSpecularCoeff=0.0, shadow=0, flags=flags,
            physicsClientId=client)
    except p.error as exc:  # a disconnected client, most often
        raise RenderError(f"PyBullet could not render on client {client!r}: {exc}; "
                          "is the client connected and the scene built?") from exc
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[..., :3]
    mask = np.asarray(seg, dtype=np.int32).reshape(h, w) if with_mask else None
    return rgb, mask


def _render_exact(client: int, camera: Camera, T_IC: np.ndarray, settings: RenderSettings,
                  with_mask: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """Image (and mask) of ``camera`` at its own resolution, distortion included."""
    plan = _plan(camera, settings.margin_px)
    rgb, mask = _render_pinhole(client, plan.pinhole, T_IC, settings, with_mask)
    if plan.map_x is None:
        return rgb, mask
    rgb = cv2.remap(rgb, plan.map_x, plan.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    if mask is not None:
        mask = cv2.remap(mask.astype(np.float32), plan.map_x, plan.map_y, cv2.INTER_NEAREST,
                         borderMode=cv2.BORDER_REPLICATE).astype(np.int32)
    return rgb, mask


def _render(client: int, camera: Camera, T_IC: np.ndarray, settings: RenderSettings,
            with_mask: bool) -> tuple[np.ndarray, np.ndarray | None]:
    k = settings.supersample
    if k == 1:
        return _render_exact(client, camera, T_IC, settings, with_mask)
    # Camera.scaled keeps the +0.5 pixel-centre convention, and an integer area average maps
    # block [k i, k (i + 1)) onto pixel i, so the result still follows Camera.project
    big, mask = _render_exact(client, camera.scaled(k * camera.width, k * camera.height), T_IC, settings, with_mask)
    rgb = cv2.resize(big, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
    if mask is not None:  # one sample per block (k // 2 past its corner), enough to find background
        mask = np.ascontiguousarray(mask[k // 2::k, k // 2::k])
    return rgb, mask


def render_with_mask(client: int, camera: Camera, T_IC: np.ndarray,
                     settings: RenderSettings = RenderSettings()) -> tuple[np.ndarray, np.ndarray]:
    """(rgb (H, W, 3) uint8, body id per pixel (H, W) int32, -1 where no body is seen)."""
    rgb, mask = _render(client, camera, T_IC, settings, with_mask=True)
    assert mask is not None
    return rgb, mask


def render(client: int, camera: Camera, T_IC: np.ndarray, settings: RenderSettings = RenderSettings()) -> np.ndarray:
    """The RGB image (H, W, 3) uint8 that ``camera`` at camera-to-world pose T_IC (4, 4,
    OpenCV axes) sees in the scene of ``client``."""
    return _render(client, camera, T_IC, settings, with_mask=False)[0]


def render_batch(client: int, camera: Camera, T_ICs: np.ndarray, settings: RenderSettings = RenderSettings()) -> np.ndarray:
    """Images (B, H, W, 3) uint8 of poses T_ICs (B, 4, 4)."""
    T_ICs = np.asarray(T_ICs, dtype=float)
    if T_ICs.ndim != 3 or T_ICs.shape[1:] != (4, 4):
        raise RenderError(f"T_ICs must have shape (B, 4, 4), got {T_ICs.shape}")
    out = np.empty((len(T_ICs), camera.height, camera.width, 3), dtype=np.uint8)
    for i, t in enumerate(T_ICs):
        out[i] = render(client, camera, t, settings)
    return out


def pybullet_render_fn(client: int, camera: Camera, settings: RenderSettings = RenderSettings()):
    """``render_fn(T_IC) -> (H, W, 3) uint8`` for :func:`tubenerf_flow.world.rollout.fly`;
    a NeRF renderer with the same signature replaces it in the NeRF-camera simulator."""

    def render_fn(T_IC: np.ndarray) -> np.ndarray:
        return render(client, camera, T_IC, settings)

    return render_fn
