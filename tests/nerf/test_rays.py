"""Camera rays through the OPENCV distortion model agree with OpenCV."""

import cv2
import numpy as np
import pytest
import torch

from tubenerf_flow.camera import Camera
from tubenerf_flow.nerf.rays import (UndistortionError, camera_directions, pixel_centers, project, unproject,
                                     world_rays)

CAMERA = Camera(640, 480, 330.0, 335.0, 322.5, 236.0, dist=(-0.08, 0.012, 0.0011, -0.0007))


def _cv2_project(camera: Camera, pts_c: np.ndarray) -> np.ndarray:
    """cv2.projectPoints in tubenerf's pixel convention (cv2 centres pixels on integers)."""
    k = camera.K.copy()
    k[0, 2] -= 0.5
    k[1, 2] -= 0.5
    uv, _ = cv2.projectPoints(pts_c.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k, np.asarray(camera.dist))
    return uv.reshape(-1, 2) + 0.5


def test_project_matches_cv2_project_points():
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-1.5, 1.5, 500), rng.uniform(-1.0, 1.0, 500), rng.uniform(1.0, 4.0, 500)])
    ours = project(CAMERA, torch.as_tensor(pts)).numpy()
    assert np.abs(ours - _cv2_project(CAMERA, pts)).max() < 1e-3


def test_unprojected_pixels_reproject_onto_themselves_through_cv2():
    uv = pixel_centers(CAMERA).reshape(-1, 2)[::97]
    dirs = unproject(CAMERA, uv)
    pts = (dirs * 2.5).numpy()  # any depth along the ray
    assert np.abs(_cv2_project(CAMERA, pts) - uv.numpy()).max() < 1e-3


def test_unit_directions_match_cv2_undistort_points():
    d = camera_directions(CAMERA).double()
    assert torch.allclose(d.norm(dim=-1), torch.ones(len(d), dtype=torch.float64), atol=1e-6)
    uv = pixel_centers(CAMERA).reshape(-1, 2).numpy()
    k = CAMERA.K.copy()
    k[0, 2] -= 0.5
    k[1, 2] -= 0.5
    xn = cv2.undistortPoints((uv - 0.5).reshape(-1, 1, 2), k, np.asarray(CAMERA.dist),
                             criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)).reshape(-1, 2)
    ours = (d[:, :2] / d[:, 2:]).numpy()
    # cv2's fixed-point iteration is the less accurate of the two; agree to 1e-3 px.
    assert np.abs((ours - xn) * CAMERA.fx).max() < 1e-3


def test_centre_pixel_looks_down_the_optical_axis_and_rows_go_down():
    cam = Camera(4, 2, 2.0, 2.0, 2.0, 1.0)
    d = camera_directions(cam).view(2, 4, 3)
    # pixel centres (1.5, 0.5) and (2.5, 1.5) straddle the principal point (2, 1) symmetrically
    assert torch.allclose(d[0, 1, :2], -d[1, 2, :2], atol=1e-7)
    assert d[0, 0, 1] < 0 < d[1, 0, 1] and d[0, 0, 0] < 0 < d[0, 3, 0]


def test_world_rays_rotate_and_translate():
    dirs = camera_directions(Camera(8, 6, 5.0, 5.0, 4.0, 3.0))
    t = torch.eye(4).repeat(2, 1, 1)
    t[1, :3, :3] = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    t[1, :3, 3] = torch.tensor([1.0, 2.0, 3.0])
    rays = world_rays(dirs, t)
    assert rays.origins.shape == (96, 3)
    assert torch.allclose(rays.origins[48], torch.tensor([1.0, 2.0, 3.0]))
    assert torch.allclose(rays.dirs[48:], dirs @ t[1, :3, :3].T, atol=1e-6)


def test_folding_distortion_is_refused():
    bad = Camera(640, 480, 150.0, 150.0, 320.0, 240.0, dist=(-0.9, 0.0, 0.0, 0.0))
    with pytest.raises(UndistortionError, match="folds over"):
        camera_directions(bad)
