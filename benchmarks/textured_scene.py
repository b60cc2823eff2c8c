"""A tiny procedurally textured PyBullet scene with a known camera, for COLMAP checks.

A stand-in for ``tubenerf_flow.world`` used by ``tests/vision`` and ``benchmarks/colmap.py``:
a large textured floor, a few textured boxes, and an OpenCV camera flown along a smooth arc
looking 45 degrees down at the boxes, rendered with TinyRenderer at known intrinsics.

PyBullet's matrices are OpenGL: the view matrix maps world points to a camera looking down
-z with y up, the projection maps that camera to clip space, both passed column-major.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pybullet as p

from tubenerf_flow.camera import Camera

# OpenCV camera (x right, y down, z forward) -> OpenGL camera (x right, y up, z backward).
CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class SceneSpec:
    """What the scene holds."""

    textured: bool = True
    """High-frequency random textures (True) or flat colours that SIFT cannot match (False)."""
    n_boxes: int = 6
    """Boxes scattered around the origin."""
    floor_half_m: float = 4.0
    """Half side of the square floor, m."""
    tile_m: float = 1.0
    """Side of one floor tile, m (each tile has its own texture; TinyRenderer also
    mis-rasterizes a single huge floor quad)."""
    texture_px: int = 256
    """Side of each square texture image, px."""
    seed: int = 0
    """Seed of box placement, colours and textures."""

    def __post_init__(self) -> None:
        if self.n_boxes < 0:
            raise ValueError(f"SceneSpec.n_boxes must be >= 0, got {self.n_boxes!r}")
        if self.floor_half_m <= 0:
            raise ValueError(f"SceneSpec.floor_half_m must be > 0, got {self.floor_half_m!r}")
        if not 0 < self.tile_m <= 2 * self.floor_half_m:
            raise ValueError(f"SceneSpec.tile_m must be in (0, 2*floor_half_m], got {self.tile_m!r}")
        if self.texture_px < 16:
            raise ValueError(f"SceneSpec.texture_px must be >= 16, got {self.texture_px!r}")


def random_texture(rng: np.random.Generator, side_px: int) -> np.ndarray:
    """A multi-scale random colour texture (side_px, side_px, 3) uint8.

    Noise at several octaves (upsampled bicubically) plus random filled discs, so that
    SIFT finds blobs at every scale the camera sees and nearest-neighbour texture lookup
    in TinyRenderer does not alias into flicker.
    """
    img = np.zeros((side_px, side_px, 3), np.float32)
    for cells, weight in ((4, 0.35), (16, 0.35), (64, 0.3)):
        coarse = rng.random((cells, cells, 3), dtype=np.float32)
        img += weight * cv2.resize(coarse, (side_px, side_px), interpolation=cv2.INTER_CUBIC)
    img = np.clip(img, 0.0, 1.0)
    out = (img * 255).astype(np.uint8)
    for _ in range(side_px // 8):
        centre = tuple(int(c) for c in rng.integers(0, side_px, 2))
        radius = int(rng.integers(2, max(3, side_px // 24)))
        colour = tuple(int(c) for c in rng.integers(0, 256, 3))
        cv2.circle(out, centre, radius, colour, thickness=-1)
    return out


def build_scene(client: int, spec: SceneSpec, texture_dir: Path) -> None:
    """Load the floor and boxes into the PyBullet client (textures written as PNGs in texture_dir)."""
    rng = np.random.default_rng(spec.seed)
    texture_dir.mkdir(parents=True, exist_ok=True)

    floor_colour = [0.6, 0.5, 0.4, 1.0]

    def add_box(half_extents: tuple[float, float, float], position: tuple[float, float, float], name: str) -> None:
        colour = floor_colour if name.startswith("tile") else [*rng.uniform(0.2, 0.9, 3), 1.0]
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half_extents, rgbaColor=colour,
                                  physicsClientId=client)
        body = p.createMultiBody(baseMass=0.0, baseVisualShapeIndex=vis, basePosition=position,
                                 physicsClientId=client)
        if spec.textured:
            png = texture_dir / f"{name}.png"
            cv2.imwrite(str(png), cv2.cvtColor(random_texture(rng, spec.texture_px), cv2.COLOR_RGB2BGR))
            tex = p.loadTexture(str(png), physicsClientId=client)
            p.changeVisualShape(body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1],
                                physicsClientId=client)

    n_tiles = int(np.ceil(2 * spec.floor_half_m / spec.tile_m))
    for i in range(n_tiles):
        for j in range(n_tiles):
            centre = (-spec.floor_half_m + (i + 0.5) * spec.tile_m, -spec.floor_half_m + (j + 0.5) * spec.tile_m)
            add_box((spec.tile_m / 2, spec.tile_m / 2, 0.01), (*centre, -0.01), f"tile{i}_{j}")
    for i in range(spec.n_boxes):
        angle = 2 * np.pi * i / max(spec.n_boxes, 1) + rng.uniform(-0.3, 0.3)
        radius = rng.uniform(0.3, 1.2)
        half = tuple(float(h) for h in rng.uniform(0.1, 0.3, 3))
        add_box(half, (radius * np.cos(angle), radius * np.sin(angle), half[2]), f"box{i}")


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """OpenCV camera-to-world pose T_WC (4, 4) at eye (3,) looking at target (3,), world z up."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    t = np.eye(4)
    t[:3, :3] = np.stack([x, y, z], axis=1)
    t[:3, 3] = eye
    return t


def arc_poses(n: int, radius_m: float = 2.2, height_m: float = 1.8, arc_deg: float = 100.0) -> np.ndarray:
    """T_WC (n, 4, 4): a smooth arc about the origin, 45 degrees down, with a gentle height wave."""
    phis = np.deg2rad(np.linspace(-arc_deg / 2, arc_deg / 2, n))
    poses = []
    for k, phi in enumerate(phis):
        h = height_m + 0.15 * np.sin(2 * np.pi * k / max(n - 1, 1))
        eye = np.array([radius_m * np.cos(phi), radius_m * np.sin(phi), h])
        target = np.array([0.3 * np.cos(phi), 0.3 * np.sin(phi), 0.0])
        poses.append(look_at(eye, target))
    return np.stack(poses)


def gl_projection(camera: Camera, near_m: float = 0.05, far_m: float = 30.0) -> list[float]:
    """OpenGL projection (column-major 16 floats) of a pinhole camera with pixel centres at +0.5.

    u = fx x/z + cx maps to NDC x = 2u/W - 1 and row v (from the top) to NDC y = 1 - 2v/H.
    TinyRenderer samples pixel i at NDC (2i/W - 1), its corner rather than its centre
    (measured: spheres land half a pixel right and up), so the principal point handed to
    it is shifted by half a pixel to put pixel centres at +0.5.
    """
    w, h = camera.width, camera.height
    cx, cy = camera.cx - 0.5, camera.cy + 0.5
    proj = np.array([
        [2 * camera.fx / w, 0.0, 1 - 2 * cx / w, 0.0],
        [0.0, 2 * camera.fy / h, 2 * cy / h - 1, 0.0],
        [0.0, 0.0, -(far_m + near_m) / (far_m - near_m), -2 * far_m * near_m / (far_m - near_m)],
        [0.0, 0.0, -1.0, 0.0],
    ])
    return proj.T.reshape(-1).tolist()


def gl_view(T_wc: np.ndarray) -> list[float]:
    """OpenGL view matrix (column-major 16 floats) of an OpenCV camera-to-world pose T_WC (4, 4)."""
    view = np.linalg.inv(T_wc @ CV_TO_GL)
    return view.T.reshape(-1).tolist()


def render(client: int, camera: Camera, T_wc: np.ndarray) -> np.ndarray:
    """TinyRenderer RGB image (H, W, 3) uint8 from an OpenCV pose T_WC (4, 4). Distortion is ignored."""
    _, _, rgba, _, _ = p.getCameraImage(camera.width, camera.height, viewMatrix=gl_view(T_wc),
                                        projectionMatrix=gl_projection(camera), shadow=0,
                                        lightDirection=[0.3, 0.2, 1.0],
                                        renderer=p.ER_TINY_RENDERER, physicsClientId=client)
    return np.asarray(rgba, np.uint8).reshape(camera.height, camera.width, 4)[..., :3].copy()


def render_arc(n_frames: int, camera: Camera, spec: SceneSpec, texture_dir: Path,
               arc_deg: float = 100.0) -> tuple[list[np.ndarray], np.ndarray]:
    """Build the scene in a fresh DIRECT client and render it along :func:`arc_poses`.

    Returns the images, a list of (H, W, 3) uint8, and their true poses T_WC (n_frames, 4, 4).
    """
    client = p.connect(p.DIRECT)
    try:
        build_scene(client, spec, texture_dir)
        poses = arc_poses(n_frames, arc_deg=arc_deg)
        images = [render(client, camera, t) for t in poses]
    finally:
        p.disconnect(physicsClientId=client)
    return images, poses
