"""The onboard camera: projection conventions, markers, distortion, no background, speed."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from tubenerf_flow.camera import Camera
from tubenerf_flow.frames import T_IB, camera_extrinsic
from tubenerf_flow.world.renderer import (RenderSettings, default_camera, opengl_projection, opengl_view,
                                        render, render_batch, render_with_mask)
from tubenerf_flow.world.errors import RenderError

FLIGHT_LO = np.array([-6.2, -5.0, 0.3])
FLIGHT_HI = np.array([6.2, 5.0, 4.5])


def _T_IC(x: np.ndarray) -> np.ndarray:
    return T_IB(x) @ camera_extrinsic(45.0)


def test_gl_matrices_reproduce_camera_project():
    """Pure maths: clip -> NDC -> pixels equals Camera.project for an off-centre pinhole."""
    cam = Camera(200, 150, 110.0, 95.0, 93.3, 81.7)
    T_IC = _T_IC(np.array([0.3, -0.2, 1.4, 0, 0, 0, 0.1, -0.2]))
    rng = np.random.default_rng(0)
    pts_c = np.c_[rng.uniform(-1, 1, (20, 2)), rng.uniform(1, 5, 20)]
    pts_w = pts_c @ T_IC[:3, :3].T + T_IC[:3, 3]
    clip = (opengl_projection(cam, 0.05, 50.0) @ opengl_view(T_IC) @ np.c_[pts_w, np.ones(20)].T).T
    ndc = clip[:, :3] / clip[:, 3:]
    uv = np.c_[(ndc[:, 0] + 1) * cam.width / 2, (1 - ndc[:, 1]) * cam.height / 2]
    assert np.allclose(uv, cam.project(pts_c), atol=1e-9)
    assert np.all(np.abs(ndc[:, 2]) < 1)


def _marker_centroids(cid: int, cam: Camera, T_IC: np.ndarray, uvs: np.ndarray, depth_m: float,
                      radius_px: float = 4.0, settings: RenderSettings = RenderSettings()) -> np.ndarray:
    """Put a small sphere on the ray of each target pixel and find it in the rendered image:
    the centroid of the pixels it changed, weighted by how much (partial pixels count less)."""
    base = render(cid, cam, T_IC, settings).astype(int)
    out = []
    for uv in uvs:
        pc = cam.unproject(uv) * depth_m
        pw = T_IC[:3, :3] @ pc + T_IC[:3, 3]
        radius_m = radius_px * depth_m / cam.fx
        vs = p.createVisualShape(p.GEOM_SPHERE, radius=radius_m, rgbaColor=[1, 0, 0, 1], physicsClientId=cid)
        body = p.createMultiBody(0, -1, vs, pw.tolist(), physicsClientId=cid)
        img = render(cid, cam, T_IC, settings).astype(int)
        p.removeBody(body, physicsClientId=cid)
        diff = np.abs(img - base).sum(-1).astype(float)
        near = np.zeros_like(diff, dtype=bool)
        u0, v0 = int(uv[0]), int(uv[1])
        r = int(radius_px) + 3
        near[max(v0 - r, 0):v0 + r + 1, max(u0 - r, 0):u0 + r + 1] = True
        w = np.where(near & (diff > 30), diff, 0.0)
        vv, uu = np.mgrid[0:diff.shape[0], 0:diff.shape[1]]
        assert w.sum() > 0, f"marker at {uv} not found"
        out.append([((uu + 0.5) * w).sum() / w.sum(), ((vv + 0.5) * w).sum() / w.sum()])
    return np.array(out)


@pytest.mark.parametrize("supersample", [1, 2])
def test_marker_lands_where_camera_project_says_off_centre_pinhole(scene_client, supersample):
    cid, _ = scene_client
    cam = Camera(320, 240, 170.0, 175.0, 171.4, 110.6)
    T_IC = _T_IC(np.array([0.0, 0.5, 1.5, 0, 0, 0, 0.1, -0.1]))
    uvs = np.array([[160.0, 120.0], [40.0, 30.0], [290.0, 200.0], [60.0, 215.0], [300.0, 25.0]])
    err = _marker_centroids(cid, cam, T_IC, uvs, 1.0, settings=RenderSettings(supersample=supersample)) - uvs
    assert np.max(np.abs(err)) < 0.4, err


def test_supersampled_policy_image_keeps_the_geometry(scene_client):
    """By default images are rendered 2× and area-averaged; markers still land on Camera.project."""
    cid, _ = scene_client
    cam = default_camera().scaled(128, 96)
    assert RenderSettings().supersample == 2
    T_IC = _T_IC(np.array([1.0, -0.5, 1.3, 0, 0, 0, 0.0, 0.1]))
    uvs = np.array([[64.0, 48.0], [20.3, 15.7], [110.6, 80.2], [100.0, 20.0]])
    err = _marker_centroids(cid, cam, T_IC, uvs, 1.0, radius_px=2.5) - uvs
    assert np.max(np.abs(err)) < 0.35, err


def test_distorted_image_matches_camera_project_with_distortion(scene_client):
    cid, _ = scene_client
    cam = Camera(320, 240, 160.0, 160.0, 163.2, 118.1, (-0.08, 0.01, 0.002, -0.001))
    T_IC = _T_IC(np.array([-1.0, 0.0, 1.8, 0, 0, 0, -0.05, 0.05]))
    uvs = np.array([[160.0, 120.0], [25.0, 22.0], [297.0, 216.0], [30.0, 210.0], [290.0, 30.0]])
    seen = _marker_centroids(cid, cam, T_IC, uvs, 1.2)
    assert np.max(np.abs(seen - uvs)) < 0.5, seen - uvs
    # the test has power: ignoring distortion would put the corner markers pixels away
    pinhole = Camera(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)
    undistorted = pinhole.project(cam.unproject(uvs))
    assert np.max(np.abs(undistorted - uvs)) > 4.0


def test_views_from_the_flight_space_never_see_background(scene_client):
    cid, _ = scene_client
    cam = default_camera().scaled(128, 96)
    rng = np.random.default_rng(7)
    corners = [np.r_[FLIGHT_LO[0], FLIGHT_HI[1], FLIGHT_HI[2]], np.r_[FLIGHT_HI[0], FLIGHT_LO[1], FLIGHT_LO[2]],
               np.r_[FLIGHT_HI], np.r_[FLIGHT_LO]]
    positions = corners + [rng.uniform(FLIGHT_LO, FLIGHT_HI) for _ in range(10)]
    for i, pos in enumerate(positions):
        tilt = rng.uniform(-0.7, 0.7, 2) if i >= len(corners) else np.array([0.7, -0.7]) * (-1) ** i
        # supersample 1: the mask then covers every rendered pixel
        rgb, mask = render_with_mask(cid, cam, _T_IC(np.r_[pos, 0, 0, 0, tilt]), RenderSettings(supersample=1))
        # a single-pixel seam between two walls is tolerated at the extreme floor-level corners;
        # a floor that ends (background filling part of the view) is not
        assert np.mean(mask < 0) <= 1e-3, f"background seen from {pos} tilt {tilt}: {np.mean(mask < 0):.2%}"
        assert np.mean(np.all(rgb == 255, axis=-1)) <= 1e-3, f"pure white pixels from {pos}"


def test_render_batch_and_default_cameras(scene_client):
    cid, _ = scene_client
    cam = default_camera()
    assert (cam.width, cam.height, cam.dist[0]) == (640, 480, -0.05)
    assert np.rad2deg(2 * np.arctan(cam.width / 2 / cam.fx)) == pytest.approx(90.0)
    small = cam.scaled(128, 96)
    poses = np.stack([_T_IC(np.array([x, 0.0, 1.5, 0, 0, 0, 0, 0])) for x in (-2.0, 0.0, 2.0)])
    imgs = render_batch(cid, small, poses)
    assert imgs.shape == (3, 96, 128, 3) and imgs.dtype == np.uint8
    assert np.array_equal(imgs[1], render(cid, small, poses[1]))
    assert not np.array_equal(imgs[0], imgs[2])


def test_bad_inputs_raise_render_error(client):
    cam = default_camera().scaled(64, 48)
    with pytest.raises(RenderError, match="4, 4"):
        render(client, cam, np.eye(3))
    with pytest.raises(RenderError, match="B, 4, 4"):
        render_batch(client, cam, np.eye(4))
    dead = p.connect(p.DIRECT)
    p.disconnect(dead)
    with pytest.raises(RenderError, match="connected"):
        render(dead, cam, np.eye(4))
