"""A small procedurally textured PyBullet room, the NeRF tests' stand-in for the world.

12 m x 8 m x 3 m (x in [-6, 6], y in [-4, 4]): a tiled floor, four walls of panels, a few
boxes, all with multi-octave noise textures written as PNGs and loaded with ``p.loadTexture``.
Frames are rendered by TinyRenderer along a figure-eight at 1.5 m, camera looking along +x
tilted 45 degrees down (yaw 0, roll/pitch from the path's acceleration, as a multirotor flies).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pybullet as p

from tubenerf_flow.camera import Camera
from tubenerf_flow.frames import GRAVITY_MS2, T_IB, camera_extrinsic

CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])
ROOM_LO = (-6.0, -4.0, 0.0)
ROOM_HI = (6.0, 4.0, 3.0)


def noise_texture(rng: np.random.Generator, side_px: int) -> np.ndarray:
    """(side_px, side_px, 3) uint8: three octaves of colour noise plus random discs."""
    img = np.zeros((side_px, side_px, 3), np.float32)
    for cells, weight in ((3, 0.4), (12, 0.35), (48, 0.25)):
        img += weight * cv2.resize(rng.random((cells, cells, 3), dtype=np.float32), (side_px, side_px),
                                   interpolation=cv2.INTER_CUBIC)
    out = (np.clip(img, 0, 1) * 255).astype(np.uint8)
    for _ in range(side_px // 10):
        c = tuple(int(v) for v in rng.integers(0, side_px, 2))
        cv2.circle(out, c, int(rng.integers(3, side_px // 12)), tuple(int(v) for v in rng.integers(0, 256, 3)), -1)
    return out


@dataclass
class Room:
    """A built room in a PyBullet DIRECT client (the client id is the handle; call close())."""

    client: int

    def render(self, camera: Camera, T_IC: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 TinyRenderer image from an OpenCV camera-to-world pose (no distortion)."""
        w, h = camera.width, camera.height
        near, far = 0.05, 40.0
        # TinyRenderer samples pixel i at NDC 2i/W - 1 (its corner): shift the principal point half
        # a pixel so that pixel centres sit at +0.5 as in tubenerf_flow.camera.
        cx, cy = camera.cx - 0.5, camera.cy + 0.5
        proj = np.array([[2 * camera.fx / w, 0, 1 - 2 * cx / w, 0], [0, 2 * camera.fy / h, 2 * cy / h - 1, 0],
                         [0, 0, -(far + near) / (far - near), -2 * far * near / (far - near)], [0, 0, -1, 0]])
        view = np.linalg.inv(T_IC @ CV_TO_GL)
        _, _, rgba, _, _ = p.getCameraImage(w, h, viewMatrix=view.T.reshape(-1).tolist(),
                                            projectionMatrix=proj.T.reshape(-1).tolist(), shadow=0,
                                            lightDirection=[0.3, 0.2, 1.0], renderer=p.ER_TINY_RENDERER,
                                            physicsClientId=self.client)
        return np.asarray(rgba, np.uint8).reshape(h, w, 4)[..., :3].copy()

    def close(self) -> None:
        p.disconnect(physicsClientId=self.client)


def build_room(texture_dir: Path, seed: int = 0, texture_px: int = 128) -> Room:
    rng = np.random.default_rng(seed)
    client = p.connect(p.DIRECT)
    texture_dir.mkdir(parents=True, exist_ok=True)
    count = [0]

    def add_box(half, pos):
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
        body = p.createMultiBody(baseMass=0.0, baseVisualShapeIndex=vis, basePosition=pos, physicsClientId=client)
        png = texture_dir / f"tex{count[0]}.png"
        count[0] += 1
        cv2.imwrite(str(png), cv2.cvtColor(noise_texture(rng, texture_px), cv2.COLOR_RGB2BGR))
        tex = p.loadTexture(str(png), physicsClientId=client)
        p.changeVisualShape(body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=client)

    tile = 2.0
    for x in np.arange(ROOM_LO[0], ROOM_HI[0], tile):
        for y in np.arange(ROOM_LO[1], ROOM_HI[1], tile):
            add_box((tile / 2, tile / 2, 0.01), (x + tile / 2, y + tile / 2, -0.01))
    hz = (ROOM_HI[2] - ROOM_LO[2]) / 2
    for y in np.arange(ROOM_LO[1], ROOM_HI[1], tile):  # walls at x = +-6
        for x in (ROOM_LO[0] - 0.01, ROOM_HI[0] + 0.01):
            add_box((0.01, tile / 2, hz), (x, y + tile / 2, hz))
    for x in np.arange(ROOM_LO[0], ROOM_HI[0], tile):  # walls at y = +-4
        for y in (ROOM_LO[1] - 0.01, ROOM_HI[1] + 0.01):
            add_box((tile / 2, 0.01, hz), (x + tile / 2, y, hz))
    for _ in range(5):
        half = tuple(float(h) for h in rng.uniform(0.2, 0.5, 3))
        pos = (float(rng.uniform(0.5, 5.0)), float(rng.uniform(-3.0, 3.0)), half[2])
        add_box(half, pos)
    return Room(client)


def figure_eight_states(n: int, ax_m: float = 2.5, ay_m: float = 1.5, z_m: float = 1.5,
                        period_s: float = 20.0) -> np.ndarray:
    """States x (n, 8) along a lemniscate, roll/pitch from its acceleration (hover-linearized)."""
    w = 2 * np.pi / period_s
    ts = np.linspace(0, period_s, n, endpoint=False)
    px, py = ax_m * np.sin(w * ts), ay_m * np.sin(2 * w * ts)
    vx, vy = ax_m * w * np.cos(w * ts), 2 * ay_m * w * np.cos(2 * w * ts)
    acx, acy = -ax_m * w * w * np.sin(w * ts), -4 * ay_m * w * w * np.sin(2 * w * ts)
    xs = np.zeros((n, 8))
    xs[:, 0], xs[:, 1], xs[:, 2] = px, py, z_m
    xs[:, 3], xs[:, 4] = vx, vy
    xs[:, 6], xs[:, 7] = -acy / GRAVITY_MS2, acx / GRAVITY_MS2
    return xs


def camera_poses(xs: np.ndarray) -> np.ndarray:
    """T_IC (n, 4, 4) of the onboard camera (nominal 45-degree extrinsic) at states xs (n, 8)."""
    t_bc = camera_extrinsic(45.0)
    return np.stack([T_IB(x) @ t_bc for x in xs])


def room_points() -> np.ndarray:
    """(8, 3) corners of the room: the 'sparse points' that bound the scene box."""
    lo, hi = ROOM_LO, ROOM_HI
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
