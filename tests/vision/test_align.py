"""Umeyama / robust Sim(3), pose transport, metrics and transforms.json."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tubenerf_flow.camera import Camera
from tubenerf_flow.frames import rot_rpy
from tubenerf_flow.vision.align import (AlignmentError, Sim3, align_poses, align_sim3_robust,
                                        apply_sim3_to_poses, ate_rmse_m, read_transforms_json,
                                        rotation_rmse_deg, umeyama, write_transforms_json)

TRUE = Sim3(2.5, rot_rpy(0.4, -0.7, 2.0), np.array([1.0, -2.0, 0.5]))


def _random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    for k in range(n):
        T[k, :3, :3] = rot_rpy(*rng.uniform(-np.pi, np.pi, 3))
        T[k, :3, 3] = rng.uniform(-2, 2, 3)
    return T


def test_umeyama_recovers_exact_similarity():
    src = np.random.default_rng(0).normal(size=(10, 3))
    s, R, t = umeyama(src, TRUE.apply(src))
    assert s == pytest.approx(TRUE.s, rel=1e-12)
    np.testing.assert_allclose(R, TRUE.R, atol=1e-12)
    np.testing.assert_allclose(t, TRUE.t, atol=1e-12)


def test_umeyama_returns_a_rotation_for_mirrored_data():
    src = np.random.default_rng(1).normal(size=(8, 3))
    s, R, t = umeyama(src, src * np.array([1.0, 1.0, -1.0]))   # a reflection has no Sim(3)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_robust_fit_with_noise_and_20_percent_outliers():
    rng = np.random.default_rng(2)
    src = rng.uniform(-1, 1, (100, 3))
    dst = TRUE.apply(src) + rng.normal(scale=0.01, size=(100, 3))
    bad = rng.choice(100, 20, replace=False)
    dst[bad] += rng.uniform(1.0, 3.0, (20, 3)) * rng.choice([-1, 1], (20, 3))
    clean = np.setdiff1d(np.arange(100), bad)
    fit = align_sim3_robust(src, dst, threshold_m=0.05, rng=np.random.default_rng(0))
    s, R, t = umeyama(src, dst)                                # plain least squares is pulled off
    plain_err = np.linalg.norm(s * src[clean] @ R.T + t - dst[clean], axis=1).mean()
    assert plain_err > 5 * fit.residuals_m[clean].mean()
    assert fit.sim3.s == pytest.approx(TRUE.s, rel=0.005)
    angle = np.rad2deg(np.arccos(np.clip((np.trace(fit.sim3.R.T @ TRUE.R) - 1) / 2, -1, 1)))
    assert angle < 0.3
    np.testing.assert_allclose(fit.sim3.t, TRUE.t, atol=0.02)
    expected = np.ones(100, bool)
    expected[bad] = False
    np.testing.assert_array_equal(fit.inliers, expected)
    assert np.all(fit.residuals_m[bad] > 0.5)
    # the automatic (least-median, MAD) threshold finds the same inliers
    auto = align_sim3_robust(src, dst, rng=np.random.default_rng(0), min_threshold_fraction=0.0)
    np.testing.assert_array_equal(auto.inliers, expected)


def test_robust_fit_refuses_when_most_points_disagree():
    rng = np.random.default_rng(3)
    src = rng.normal(size=(20, 3))
    with pytest.raises(AlignmentError, match="inliers of 20"):
        align_sim3_robust(src, rng.normal(size=(20, 3)) * 5, threshold_m=0.01)


def test_degenerate_inputs_raise():
    line = np.outer(np.arange(5.0), [1.0, 2.0, 3.0])
    with pytest.raises(AlignmentError, match="collinear"):
        umeyama(line, line)
    with pytest.raises(AlignmentError, match="N >= 3"):
        umeyama(np.zeros((2, 3)), np.zeros((2, 3)))


def test_applied_poses_stay_rigid_and_scale_depths():
    rng = np.random.default_rng(4)
    T = _random_poses(rng, 6)
    out = apply_sim3_to_poses(TRUE, T)
    for m in out:
        np.testing.assert_allclose(m[:3, :3].T @ m[:3, :3], np.eye(3), atol=1e-12)
        assert np.linalg.det(m[:3, :3]) == pytest.approx(1.0)
        np.testing.assert_array_equal(m[3], [0, 0, 0, 1])
    np.testing.assert_allclose(out[:, :3, 3], TRUE.apply(T[:, :3, 3]), atol=1e-12)
    # a world point seen by camera k maps to the same ray, at s times the depth
    X = rng.normal(size=3)
    for k in range(6):
        p_src = np.linalg.inv(T[k]) @ np.append(X, 1)
        p_dst = np.linalg.inv(out[k]) @ np.append(TRUE.apply(X), 1)
        np.testing.assert_allclose(p_dst[:3], TRUE.s * p_src[:3], atol=1e-9)


def test_sim3_inverse_and_json():
    pts = np.random.default_rng(5).normal(size=(4, 3))
    np.testing.assert_allclose(TRUE.inverse().apply(TRUE.apply(pts)), pts, atol=1e-12)
    back = Sim3.from_json(json.loads(json.dumps(TRUE.to_json())))
    np.testing.assert_allclose(back.matrix, TRUE.matrix)


def test_metrics_measure_known_offsets():
    rng = np.random.default_rng(6)
    T = _random_poses(rng, 10)
    moved = T.copy()
    moved[:, :3, 3] += np.array([0.0, 0.3, 0.4])
    assert ate_rmse_m(moved, T) == pytest.approx(0.5)
    turned = T.copy()
    turned[:, :3, :3] = T[:, :3, :3] @ rot_rpy(np.deg2rad(2.0), 0.0)
    assert rotation_rmse_deg(turned, T) == pytest.approx(2.0, abs=1e-6)
    assert ate_rmse_m(turned, T) == 0.0


def test_align_poses_undoes_a_similarity():
    rng = np.random.default_rng(7)
    T = _random_poses(rng, 12)
    src = apply_sim3_to_poses(TRUE.inverse(), T)
    fit, aligned = align_poses(src, T)
    assert ate_rmse_m(aligned, T) < 1e-9 and rotation_rmse_deg(aligned, T) < 1e-5


def test_transforms_json_uses_opengl_axes(tmp_path):
    cam = Camera(128, 96, 100.0, 101.0, 64.0, 48.0, (0.01, -0.02, 0.001, 0.0))
    T = _random_poses(np.random.default_rng(8), 3)
    content = write_transforms_json(tmp_path / "transforms.json", cam, T, ["images/a.png", "images/b.png",
                                                                          "images/c.png"], {"aabb_scale": 4})
    d = json.loads((tmp_path / "transforms.json").read_text())
    assert d == json.loads(json.dumps(content))
    assert d["camera_model"] == "OPENCV" and d["aabb_scale"] == 4
    assert (d["fl_x"], d["fl_y"], d["cx"], d["cy"], d["w"], d["h"]) == (100.0, 101.0, 64.0, 48.0, 128, 96)
    assert (d["k1"], d["k2"], d["p1"], d["p2"]) == cam.dist
    gl = np.array(d["frames"][1]["transform_matrix"])
    np.testing.assert_allclose(-gl[:3, 2], T[1, :3, 2])    # OpenGL looks down -z = OpenCV +z
    np.testing.assert_allclose(gl[:3, 1], -T[1, :3, 1])    # OpenGL y up = OpenCV -y (down)
    np.testing.assert_allclose(gl[:3, 3], T[1, :3, 3])     # same centre, same world frame
    cam2, T2, paths = read_transforms_json(tmp_path / "transforms.json")
    assert cam2 == cam and paths[2] == "images/c.png"
    np.testing.assert_allclose(T2, T, atol=1e-12)
