"""The pinhole camera with OpenCV radial-tangential distortion (COLMAP's OPENCV model).

One dataclass shared by the world (true intrinsics), COLMAP (estimated intrinsics), the
NeRF (rays through the distortion model) and the MCAP calibration channel.
Pixel centres are at integer + 0.5 in the OpenCV/COLMAP convention used here: the
centre of the top-left pixel is (0.5, 0.5) and ``cx = width / 2`` is the image centre.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace

import numpy as np


@dataclass(frozen=True)
class Camera:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    """OpenCV (k1, k2, p1, p2)."""
    model: str = field(default="OPENCV")

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float, dist=(0.0, 0.0, 0.0, 0.0)) -> "Camera":
        f = 0.5 * width / np.tan(np.deg2rad(hfov_deg) / 2)
        return cls(width, height, f, f, width / 2, height / 2, tuple(float(d) for d in dist))

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def vfov_deg(self) -> float:
        return float(np.rad2deg(2 * np.arctan(0.5 * self.height / self.fy)))

    def scaled(self, width: int, height: int) -> "Camera":
        """The same camera resampled to another resolution (distortion is unitless)."""
        sx, sy = width / self.width, height / self.height
        return replace(self, width=width, height=height, fx=self.fx * sx, fy=self.fy * sy,
                       cx=self.cx * sx, cy=self.cy * sy)

    def to_json(self) -> dict:
        d = asdict(self)
        d["dist"] = list(self.dist)
        return d

    @classmethod
    def from_json(cls, d: dict | str) -> "Camera":
        if isinstance(d, str):
            d = json.loads(d)
        d = dict(d)
        d["dist"] = tuple(float(v) for v in d.get("dist", (0, 0, 0, 0)))
        return cls(**d)

    # --- normalized-plane distortion ---------------------------------------------------
    def distort(self, xn: np.ndarray) -> np.ndarray:
        """Undistorted normalized points (..., 2) -> distorted normalized points."""
        k1, k2, p1, p2 = self.dist
        x, y = xn[..., 0], xn[..., 1]
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def undistort(self, xd: np.ndarray, iters: int = 20) -> np.ndarray:
        """Inverse of :meth:`distort` by fixed-point iteration (as cv2.undistortPoints)."""
        if not any(self.dist):
            return np.array(xd, dtype=float)
        k1, k2, p1, p2 = self.dist
        x, y = xd[..., 0].copy(), xd[..., 1].copy()
        for _ in range(iters):
            r2 = x * x + y * y
            radial = 1 + k1 * r2 + k2 * r2 * r2
            dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            x = (xd[..., 0] - dx) / radial
            y = (xd[..., 1] - dy) / radial
        return np.stack([x, y], axis=-1)

    # --- pixels <-> camera frame ---------------------------------------------------------
    def project(self, pts_c: np.ndarray) -> np.ndarray:
        """Points in the OpenCV camera frame (..., 3) -> pixels (..., 2)."""
        xn = pts_c[..., :2] / pts_c[..., 2:3]
        xd = self.distort(xn)
        return np.stack([self.fx * xd[..., 0] + self.cx, self.fy * xd[..., 1] + self.cy], axis=-1)

    def unproject(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) -> unit-z ray directions (..., 3) in the camera frame."""
        xd = np.stack([(uv[..., 0] - self.cx) / self.fx, (uv[..., 1] - self.cy) / self.fy], axis=-1)
        xn = self.undistort(xd)
        return np.concatenate([xn, np.ones_like(xn[..., :1])], axis=-1)

    def pixel_centers(self) -> np.ndarray:
        """(H, W, 2) pixel-centre coordinates."""
        u, v = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        return np.stack([u, v], axis=-1)
