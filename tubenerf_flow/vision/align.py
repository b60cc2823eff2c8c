"""Sim(3) alignment of COLMAP's frame to the robot's world frame, pose metrics, transforms.json.

The paper's Section V-A (iii): "the scale and homogeneous transformation aligning the
reference frame used by COLMAP with the reference frame used by the robot's state
estimator are determined via the trajectory alignment tool EVO". EVO's ``--align
--correct_scale`` is the closed-form Umeyama (1991) least-squares similarity between
corresponding positions; here it is written out, plus RANSAC so that a few badly
registered frames or estimator glitches do not bend the fit.

Pose convention: ``T_wc`` is camera-to-world (4, 4) with OpenCV camera axes
(x right, y down, z forward), as in :mod:`tubenerf_flow.frames`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from tubenerf_flow.camera import Camera

# OpenCV camera axes -> OpenGL camera axes (x right, y up, z backward): flip y and z.
CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


class AlignmentError(ValueError):
    """Too few or degenerate correspondences to fit a Sim(3)."""


@dataclass(frozen=True)
class Sim3:
    """A similarity x -> s R x + t (here: COLMAP world -> robot world)."""

    s: float
    """Scale (robot metres per COLMAP unit)."""
    R: np.ndarray
    """Rotation (3, 3)."""
    t: np.ndarray
    """Translation (3,), in the destination frame."""

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous matrix [[s R, t], [0, 1]]."""
        m = np.eye(4)
        m[:3, :3] = self.s * self.R
        m[:3, 3] = self.t
        return m

    def apply(self, pts: np.ndarray) -> np.ndarray:
        """Points (..., 3) -> s R p + t (..., 3)."""
        return self.s * np.asarray(pts) @ self.R.T + self.t

    def inverse(self) -> "Sim3":
        return Sim3(1.0 / self.s, self.R.T, -(self.R.T @ self.t) / self.s)

    def to_json(self) -> dict:
        return {"s": float(self.s), "R": self.R.tolist(), "t": self.t.tolist()}

    @classmethod
    def from_json(cls, d: dict) -> "Sim3":
        return cls(float(d["s"]), np.array(d["R"], dtype=float), np.array(d["t"], dtype=float))


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity dst ≈ s R src + t (Umeyama 1991, eqs. 40-42).

    src, dst: (N, 3) corresponding points, N >= 3 and not collinear.
    Returns (s, R (3, 3) with det +1, t (3,)); s = 1 when ``with_scale`` is False.
    """
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise AlignmentError(f"umeyama needs two (N, 3) arrays with N >= 3, got {src.shape} and {dst.shape}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    var_s = float(np.mean(np.sum(xs * xs, axis=1)))            # sigma_x^2
    cov = xd.T @ xs / len(src)                                  # Sigma_xy
    u, d, vt = np.linalg.svd(cov)
    if d[1] < 1e-12 * max(d[0], 1e-300) or var_s < 1e-24:
        raise AlignmentError("umeyama: the points are collinear or coincident; the rotation is undetermined")
    S = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        S[2, 2] = -1.0                                          # reflection -> rotation
    R = u @ S @ vt                                              # eq. 40
    s = float(np.trace(np.diag(d) @ S) / var_s) if with_scale else 1.0   # eq. 42
    t = mu_d - s * R @ mu_s                                     # eq. 41
    return s, R, t


@dataclass(frozen=True)
class RobustSim3:
    """A RANSAC Sim(3) fit: the transform refit on its inliers, and per-point diagnostics."""

    sim3: Sim3
    inliers: np.ndarray
    """(N,) bool, residual below the threshold."""
    residuals_m: np.ndarray
    """(N,) |s R src + t - dst| of the final fit, destination units (m)."""
    threshold_m: float
    """Inlier threshold used, destination units."""


def align_sim3_robust(src: np.ndarray, dst: np.ndarray, threshold_m: float | None = None,
                      iterations: int = 300, rng: np.random.Generator | None = None,
                      min_inlier_ratio: float = 0.5, with_scale: bool = True,
                      min_threshold_fraction: float = 0.01) -> RobustSim3:
    """RANSAC over minimal 3-point Umeyama fits, then least-squares refits on the inliers.

    src, dst: (N, 3) corresponding positions (e.g. COLMAP camera centres, estimator positions).
    threshold_m: inlier distance in dst units; None picks 3 x 1.4826 x the median residual
        of the best least-median hypothesis (a MAD scale estimate), but at least
        ``min_threshold_fraction`` of the dst extent: outliers are gross misregistrations,
        and a frame a few millimetres worse than the median is not one.
    rng: random generator for the samples (default: seeded with 0, so the fit is deterministic).
    Raises AlignmentError when fewer than ``min_inlier_ratio`` of the points are inliers.
    """
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    n = len(src)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or n < 3:
        raise AlignmentError(f"align_sim3_robust needs two (N, 3) arrays with N >= 3, got {src.shape}, {dst.shape}")
    rng = np.random.default_rng(0) if rng is None else rng
    extent = float(np.linalg.norm(dst.max(0) - dst.min(0)))

    def residuals(fit: tuple[float, np.ndarray, np.ndarray]) -> np.ndarray:
        s, R, t = fit
        return np.linalg.norm(s * src @ R.T + t - dst, axis=1)

    best_fit, best_score = None, np.inf
    for _ in range(iterations):
        idx = rng.choice(n, 3, replace=False)
        try:
            fit = umeyama(src[idx], dst[idx], with_scale)
        except AlignmentError:
            continue
        r = residuals(fit)
        # MSAC score; without a threshold, least median of squares (tolerates < 50 % outliers).
        score = float(np.median(r)) if threshold_m is None else float(np.sum(np.minimum(r, threshold_m) ** 2))
        if score < best_score:
            best_fit, best_score = fit, score
    if best_fit is None:
        best_fit = umeyama(src, dst, with_scale)
    thr = threshold_m if threshold_m is not None else max(3 * 1.4826 * float(np.median(residuals(best_fit))),
                                                           min_threshold_fraction * extent, 1e-12)
    inliers = residuals(best_fit) < thr
    for _ in range(5):                                          # refit on inliers until stable
        if inliers.sum() < 3:
            break
        fit = umeyama(src[inliers], dst[inliers], with_scale)
        new = residuals(fit) < thr
        best_fit = fit
        if np.array_equal(new, inliers):
            break
        inliers = new
    if inliers.sum() < max(3, min_inlier_ratio * n):
        raise AlignmentError(f"Sim(3) RANSAC found {int(inliers.sum())} inliers of {n} at threshold {thr:.3g}; "
                             "check that both pose lists refer to the same frames, or raise threshold_m")
    s, R, t = best_fit
    return RobustSim3(Sim3(s, R, t), inliers, residuals(best_fit), float(thr))


def apply_sim3_to_poses(sim3: Sim3, T_wc: np.ndarray) -> np.ndarray:
    """Camera-to-world poses (N, 4, 4) in the source frame -> rigid poses in the destination frame.

    Rotation R_wc -> R R_wc, centre c -> s R c + t; the scale moves the centres only, so the
    result stays a rigid pose (orthonormal rotation) in the robot frame.
    """
    T_wc = np.asarray(T_wc, float)
    out = np.array(T_wc, copy=True)
    out[..., :3, :3] = sim3.R @ T_wc[..., :3, :3]
    out[..., :3, 3] = sim3.apply(T_wc[..., :3, 3])
    return out


def ate_rmse_m(T_est: np.ndarray, T_ref: np.ndarray) -> float:
    """Absolute trajectory error: RMSE of camera-centre distances (N, 4, 4) vs (N, 4, 4), m."""
    d = np.asarray(T_est)[..., :3, 3] - np.asarray(T_ref)[..., :3, 3]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=-1))))


def rotation_errors_deg(T_est: np.ndarray, T_ref: np.ndarray) -> np.ndarray:
    """Geodesic angle of R_ref^T R_est per pose (N,), degrees."""
    rel = np.swapaxes(np.asarray(T_ref)[..., :3, :3], -1, -2) @ np.asarray(T_est)[..., :3, :3]
    cos = np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    return np.rad2deg(np.arccos(cos))


def rotation_rmse_deg(T_est: np.ndarray, T_ref: np.ndarray) -> float:
    """RMSE of the per-pose rotation angle between two pose sets (N, 4, 4), degrees."""
    return float(np.sqrt(np.mean(rotation_errors_deg(T_est, T_ref) ** 2)))


def align_poses(T_src: np.ndarray, T_dst: np.ndarray, **robust_kwargs) -> tuple[RobustSim3, np.ndarray]:
    """Fit a robust Sim(3) between the camera centres of two pose sets (N, 4, 4) and apply it.

    Returns (fit, T_src mapped into the destination frame (N, 4, 4)).
    """
    fit = align_sim3_robust(np.asarray(T_src)[:, :3, 3], np.asarray(T_dst)[:, :3, 3], **robust_kwargs)
    return fit, apply_sim3_to_poses(fit.sim3, T_src)


def refine_with_trajectory(T_src: np.ndarray, t_src_s: np.ndarray, T_dst_dense: np.ndarray,
                           t_dst_s: np.ndarray) -> Sim3:
    """A Sim(3) from inlier poses that also uses what a robot estimator measures well.

    A state estimator's *attitude* is precise (an IMU) while its *position* is noisy (here a
    0.6 m 3σ visual fix), so the rotation is the chordal mean of R_dst R_srcᵀ over the frames
    (T_src (N,4,4) at t_src_s, T_dst_dense interpolated at those times), and scale and
    translation are least squares between the source camera centres, cubic-spline interpolated
    in time, and *every* estimator sample T_dst_dense (K,4,4) at t_dst_s inside the source span.
    Using all K ≫ N position samples averages the estimator noise down by √K.
    """
    from scipy.interpolate import CubicSpline

    order = np.argsort(t_src_s)
    ts, Ts = np.asarray(t_src_s)[order], np.asarray(T_src)[order]
    at_src = interp_poses(t_dst_s, T_dst_dense, ts)
    m = sum(d[:3, :3] @ c[:3, :3].T for d, c in zip(at_src, Ts))
    u, _, vt = np.linalg.svd(m)
    r = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    inside = (t_dst_s >= ts[0]) & (t_dst_s <= ts[-1])
    q = (r @ CubicSpline(ts, Ts[:, :3, 3])(np.asarray(t_dst_s)[inside]).T).T
    p = np.asarray(T_dst_dense)[inside, :3, 3]
    qc, pc = q - q.mean(0), p - p.mean(0)
    scale = float(np.sum(qc * pc) / np.sum(qc * qc))
    if not np.isfinite(scale) or scale <= 0:
        raise AlignmentError(f"trajectory refinement gave scale {scale}: the source span holds too few samples")
    return Sim3(scale, r, p.mean(0) - scale * q.mean(0))


def interp_poses(t_s: np.ndarray, T: np.ndarray, query_s: np.ndarray) -> np.ndarray:
    """Poses (K,4,4) at t_s sampled at query_s: positions linear, rotations slerp."""
    from scipy.spatial.transform import Rotation, Slerp

    q = np.clip(query_s, t_s[0], t_s[-1])
    out = np.tile(np.eye(4), (len(q), 1, 1))
    out[:, :3, :3] = Slerp(t_s, Rotation.from_matrix(np.asarray(T)[:, :3, :3]))(q).as_matrix()
    for k in range(3):
        out[:, k, 3] = np.interp(q, t_s, np.asarray(T)[:, k, 3])
    return out


def write_transforms_json(path: str | os.PathLike, camera: Camera, T_wc: np.ndarray,
                          file_paths: Sequence[str], extra: dict | None = None) -> dict:
    """Write a nerfstudio / instant-ngp ``transforms.json`` and return its content.

    T_wc: (N, 4, 4) camera-to-world poses with OpenCV camera axes; file_paths: N image paths,
    relative to the JSON's folder. Those tools expect OpenGL camera axes (x right, y up,
    z backward, the camera looks down -z), so each matrix is written as
    ``T_wc @ diag(1, -1, -1, 1)``: the world frame is unchanged (here the robot's, z up),
    and the camera's y and z columns are negated. Intrinsics are the OPENCV model with
    pixel centres at +0.5 (cx = w / 2 is the image centre), which is nerfstudio's convention.
    ``extra`` adds top-level keys (e.g. ``aabb_scale`` for instant-ngp).
    """
    T_wc = np.asarray(T_wc, float)
    if len(T_wc) != len(file_paths):
        raise ValueError(f"write_transforms_json: {len(T_wc)} poses but {len(file_paths)} file paths")
    k1, k2, p1, p2 = camera.dist
    content = {
        "camera_model": "OPENCV",
        "fl_x": camera.fx, "fl_y": camera.fy, "cx": camera.cx, "cy": camera.cy,
        "w": camera.width, "h": camera.height, "k1": k1, "k2": k2, "p1": p1, "p2": p2,
        "frames": [{"file_path": str(fp), "transform_matrix": (t @ CV_TO_GL).tolist()}
                   for fp, t in zip(file_paths, T_wc)],
        **(extra or {}),
    }
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(content, indent=1))
    os.replace(tmp, path)
    return content


def read_transforms_json(path: str | os.PathLike) -> tuple[Camera, np.ndarray, list[str]]:
    """Inverse of :func:`write_transforms_json`: (camera, T_wc (N, 4, 4) OpenCV axes, file paths)."""
    d = json.loads(Path(path).read_text())
    cam = Camera(int(d["w"]), int(d["h"]), float(d["fl_x"]), float(d["fl_y"]), float(d["cx"]), float(d["cy"]),
                 (float(d.get("k1", 0)), float(d.get("k2", 0)), float(d.get("p1", 0)), float(d.get("p2", 0))))
    T = np.array([f["transform_matrix"] for f in d["frames"]], dtype=float).reshape(-1, 4, 4) @ CV_TO_GL
    return cam, T, [f["file_path"] for f in d["frames"]]
