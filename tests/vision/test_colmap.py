"""COLMAP on the textured fixture: registration, accuracy, outputs, the outcome floors (each on a
model it must pass and one it must refuse), the retry at first_octave -1, and failure modes."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pybullet as p
import pycolmap
import pytest

from tubenerf_flow.camera import Camera
from tubenerf_flow.vision.align import align_poses, ate_rmse_m, rotation_rmse_deg
from tubenerf_flow.vision.colmap import (SUPPORTED_MODELS, ColmapError, ColmapInputError, ColmapOptions,
                                         camera_from_colmap, colmap_params_from_camera, floor_failures,
                                         load_result, reconstruct)
from tubenerf_flow.vision.texture import KEYPOINT_WARNING

AT_MINUS_1 = ColmapOptions(first_octave=-1)
"""These 320x240 frames want SIFT on the frames upsampled 2x (the default 0 suits 640x480)."""


class StageOptions(ColmapOptions):
    """As the colmap stage's Params: messages name ``colmap.<key>``."""

    fix_prefix = "colmap."


@pytest.fixture(scope="module")
def result(textured_frames, tmp_path_factory):
    """One reconstruction without an intrinsics prior (starts from f = 1.2 x 320 = 384 px)."""
    return reconstruct(textured_frames.images, tmp_path_factory.mktemp("colmap"), None, AT_MINUS_1)


def test_fixture_renders_the_camera_it_claims(scene):
    """A red marker lands where Camera.project puts it (pixel centres at +0.5), to 0.2 px."""
    cam = Camera(160, 120, 130.0, 130.0, 83.0, 57.0)
    client = p.connect(p.DIRECT)
    try:
        point = np.array([0.3, -0.2, 0.1])
        vis = p.createVisualShape(p.GEOM_SPHERE, radius=0.06, rgbaColor=[1, 0, 0, 1], physicsClientId=client)
        p.createMultiBody(0, baseVisualShapeIndex=vis, basePosition=point.tolist(), physicsClientId=client)
        T_wc = scene.look_at(np.array([1.5, 0.4, 1.2]), np.array([0.0, 0.0, 0.0]))
        img = scene.render(client, cam, T_wc).astype(int)
    finally:
        p.disconnect(physicsClientId=client)
    mask = (img[..., 0] > 150) & (img[..., 1] < 80) & (img[..., 2] < 80)
    rows, cols = np.nonzero(mask)
    measured = np.array([cols.mean() + 0.5, rows.mean() + 0.5])
    T_cw = np.linalg.inv(T_wc)
    expected = cam.project(T_cw[:3, :3] @ point + T_cw[:3, 3])
    assert np.abs(measured - expected).max() < 0.2, (measured, expected)


def test_registers_the_frames_with_subpixel_reprojection(result, textured_frames):
    n = len(textured_frames.images)
    assert result.total == n
    assert len(result.registered) >= 0.9 * n
    assert 0.0 < result.reprojection_px < 1.0
    assert len(result.points_xyz) > 500 and result.points_rgb.dtype == np.uint8
    assert set(result.timings_s) == {"extraction", "matching", "mapping"}


def test_poses_match_the_truth_after_sim3(result, textured_frames):
    idx, T = result.poses_array()
    truth = textured_frames.T_wc[idx]
    fit, aligned = align_poses(T, truth)
    path_m = float(np.sum(np.linalg.norm(np.diff(textured_frames.T_wc[:, :3, 3], axis=0), axis=1)))
    assert ate_rmse_m(aligned, truth) < 0.005 * path_m     # measured ~0.03 % of the path
    assert rotation_rmse_deg(aligned, truth) < 1.0         # measured ~0.2 deg
    assert fit.inliers.mean() > 0.9


def test_focal_length_recovered_without_prior(result, textured_frames):
    true = textured_frames.camera
    assert abs(result.camera.fx / true.fx - 1) < 0.03
    assert abs(result.camera.fy / true.fy - 1) < 0.03
    assert (result.camera.cx, result.camera.cy) == (true.cx, true.cy)   # principal point not refined
    assert max(abs(d) for d in result.camera.dist) < 0.05


def test_writes_a_standard_sparse_model_and_json(result):
    work = result.workdir
    for name in ("cameras.bin", "images.bin", "points3D.bin"):
        assert (work / "sparse" / "0" / name).is_file()
    rec = pycolmap.Reconstruction(str(work / "sparse" / "0"))
    assert rec.num_reg_images() == len(result.registered)
    loaded = load_result(work)
    assert loaded.camera == result.camera
    assert loaded.registered == result.registered
    for i in result.registered:
        np.testing.assert_allclose(loaded.T_wc[i], result.T_wc[i], atol=1e-12)
    np.testing.assert_array_equal(loaded.points_xyz, result.points_xyz)
    assert loaded.image_files[5] == "images/000005.png" and (work / loaded.image_files[5]).is_file()
    # The JSON pose is the inverse of COLMAP's cam_from_world for the same image.
    image = next(im for im in rec.images.values() if im.name == "000005.png")
    cam_from_world = np.eye(4)
    cam_from_world[:3] = np.asarray(image.cam_from_world().matrix())
    np.testing.assert_allclose(loaded.T_wc[5] @ cam_from_world, np.eye(4), atol=1e-9)


def test_rerun_agrees_within_tolerance(result, textured_frames, tmp_path):
    """Fixed seeds: a second run registers the same frames, and its camera and poses differ from the
    first run's by much less than the first run's own error against the truth. COLMAP's matching and
    bundle adjustment run on several threads, so reruns are not bit-identical: the bound is relative to
    the accuracy that matters, not a fixed figure (0.05 deg fixed failed once at 0.053 deg, CI of 362c7f7)."""
    again = reconstruct(textured_frames.images, tmp_path, None, AT_MINUS_1)
    assert again.registered == result.registered
    # self-calibrated from 24 frames: reruns differed by up to 0.16 % in fx; the truth is within 3 %
    assert abs(again.camera.fx / result.camera.fx - 1) < 5e-3
    idx, T1 = result.poses_array()
    _, T2 = again.poses_array()
    _, vs_truth = align_poses(T1, textured_frames.T_wc[idx])
    truth_deg = rotation_rmse_deg(vs_truth, textured_frames.T_wc[idx])   # measured ~0.2 deg
    fit, aligned = align_poses(T2, T1)
    extent = np.linalg.norm(np.ptp(T1[:, :3, 3], axis=0))
    assert ate_rmse_m(aligned, T1) < 1e-3 * extent
    assert rotation_rmse_deg(aligned, T1) < 0.5 * truth_deg, (rotation_rmse_deg(aligned, T1), truth_deg)


def test_each_floor_passes_the_model_and_refuses_it_above_its_figure(result):
    """The fixture's model (24 of 24 frames, 0.26 px, about 2,900 points seen by 7.5 frames each) passes
    the default floors; each floor set just past its figure refuses it, naming the figure and the option."""
    rec = pycolmap.Reconstruction(str(result.workdir / "sparse" / "0"))
    n, reproj, points = result.total, rec.compute_mean_reprojection_error(), rec.num_points3D()
    track = rec.compute_mean_track_length()
    assert floor_failures(rec, n, 1000.0, ColmapOptions()) == []
    assert floor_failures(rec, n, 10.0, ColmapOptions()) == []  # few keypoints: no floor by default
    refused = {"min_registered_ratio": (dict(), 2 * n, 1000.0, f"{n} of {2 * n} frames registered"),
               "max_reproj_px": (dict(max_reproj_px=0.9 * reproj), n, 1000.0, f"reprojection error {reproj:.2f} px"),
               "min_points": (dict(min_points=points + 1), n, 1000.0, f"{points} 3D points"),
               "min_track_length": (dict(min_track_length=1.1 * track), n, 1000.0, f"track length {track:.2f}"),
               "min_median_keypoints": (dict(min_median_keypoints=300), n, 299.0, "median 299 SIFT keypoints")}
    for option, (kw, total, kps, figure) in refused.items():
        got = floor_failures(rec, total, kps, StageOptions(**kw))
        assert len(got) == 1 and figure in got[0] and f"floor colmap.{option} = " in got[0], (option, got)
    assert floor_failures(None, n, 1000.0, ColmapOptions()) == [f"0 of {n} frames registered (0%), below the floor "
                                                                 "min_registered_ratio = 0.9"]


def test_a_low_keypoint_count_is_a_warning_when_the_model_holds(textured_frames, tmp_path):
    """128 SIFT features a frame: about 210 in the median frame, yet 12 of 12 frames register at 0.4 px.
    That passes (a warning says so); the optional keypoint floor refuses the same frames."""
    opts = ColmapOptions(first_octave=0, max_features=128, min_points=200, threads=1)
    res = reconstruct(textured_frames.images[::2], tmp_path / "a", None, opts)
    assert len(res.registered) == 12 and res.reprojection_px < 1.0 and res.median_keypoints < KEYPOINT_WARNING
    assert not res.retried and res.first_octave_used == 0
    assert len(res.warnings) == 1 and "too little texture" in res.warnings[0] and "first_octave=-1" in res.warnings[0]
    assert load_result(res.workdir).warnings == res.warnings
    with pytest.raises(ColmapError, match="below the floor min_median_keypoints = 300"):
        reconstruct(textured_frames.images[::2], tmp_path / "b", None, replace(opts, min_median_keypoints=300))


def test_a_thin_model_at_first_octave_0_is_retried_at_minus_1(textured_frames, tmp_path):
    """12 frames give about 630 points at first_octave 0 and 1,500 at -1: with min_points = 1000 the
    first attempt fails and the retry passes. With one thread the retry writes the same bytes as a
    direct run at -1 (the same inputs, the same output), and no file holds a timing; without the
    retry the error names the figure, the floor and the setting that fixes it."""
    frames = textured_frames.images[::2]
    opts = StageOptions(first_octave=0, min_points=1000, threads=1)
    retried = reconstruct(frames, tmp_path / "retried", None, opts)
    direct = reconstruct(frames, tmp_path / "direct", None, replace(opts, first_octave=-1))
    assert retried.retried and retried.first_octave_used == -1 and not direct.retried
    assert len(retried.points_xyz) >= 1000 and set(retried.timings_s) == {"extraction", "matching", "mapping",
                                                                           "first_attempt"}
    assert "first_octave = 0" in retried.warnings[-1] and "below the floor colmap.min_points = 1000" in retried.warnings[-1]
    a, b = (json.loads((r.workdir / "colmap.json").read_text()) for r in (retried, direct))
    assert "timings_s" not in a and {k for k in a if a[k] != b[k]} == {"retried", "warnings"}
    for rel in ("points3d.npz", "sparse/0/cameras.bin", "sparse/0/images.bin", "sparse/0/points3D.bin"):
        assert (retried.workdir / rel).read_bytes() == (direct.workdir / rel).read_bytes(), rel
    with pytest.raises(ColmapError) as err:
        reconstruct(frames, tmp_path / "refused", None, replace(opts, retry_first_octave=False))
    msg = str(err.value)
    assert msg.startswith("COLMAP registered 12 of 12 frames: a reconstruction below its floors.")
    assert "3D points, below the floor colmap.min_points = 1000" in msg and "-s colmap.first_octave=-1" in msg


def test_prior_from_image_paths_is_kept_when_not_refined(textured_frames, tmp_path):
    """Paths as input; with the prior and focal refinement off, COLMAP keeps the prior focal."""
    paths = []
    for i, img in enumerate(textured_frames.images[:14]):
        paths.append(tmp_path / f"shot_{i}.png")
        cv2.imwrite(str(paths[-1]), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    prior = Camera(320, 240, *np.float64([250.0, 250.0, 160.0, 120.0]))  # NumPy scalars, as computed intrinsics are
    res = reconstruct(paths, tmp_path / "work", prior,
                      replace(AT_MINUS_1, camera_model="PINHOLE", refine_intrinsics=False, keep_database=True))
    assert len(res.registered) >= 13
    assert (res.camera.fx, res.camera.fy) == (250.0, 250.0)
    db = pycolmap.Database.open(tmp_path / "work" / "database.db")
    try:
        assert db.read_all_cameras()[0].has_prior_focal_length
    finally:
        db.close()


def test_textureless_scene_raises_with_counts(flat_frames, tmp_path):
    with pytest.raises(ColmapError) as err:
        reconstruct(flat_frames.images, tmp_path, None, AT_MINUS_1)
    e = err.value
    assert e.total == 10 and e.registered < 9
    assert f"registered {e.registered} of 10 frames" in str(e)
    assert "min_registered_ratio" in e.failures[0] and "too little texture" in e.causes[0]


def test_bad_inputs_raise_typed_errors(textured_frames, tmp_path):
    with pytest.raises(ValueError, match="vocab"):
        ColmapOptions(loop_detection=True)
    with pytest.raises(ValueError, match="'FISHEYE'"):
        ColmapOptions(camera_model="FISHEYE")
    with pytest.raises(ValueError, match="first_octave"):
        ColmapOptions(first_octave=-2)
    with pytest.raises(ValueError, match="ba_global_ratio"):
        ColmapOptions(ba_global_ratio=1.0)
    with pytest.raises(ValueError, match="ba_global_iterations"):
        ColmapOptions(ba_global_iterations=0)
    with pytest.raises(ValueError, match=r"first_octave must be in \[-1, 0\], got 1"):
        ColmapOptions(first_octave=1)
    with pytest.raises(ColmapInputError, match="scaled"):
        reconstruct(textured_frames.images[:3], tmp_path, Camera.from_fov(640, 480, 90.0))
    with pytest.raises(ColmapInputError, match="uint8"):
        reconstruct([np.zeros((4, 4, 3), np.float32)] * 2, tmp_path)
    with pytest.raises(ColmapInputError, match="missing"):
        reconstruct([tmp_path / "nope.png"] * 2, tmp_path)


@pytest.mark.parametrize("model", SUPPORTED_MODELS)
def test_camera_conversion_round_trips(model):
    cam = Camera(320, 240, 250.0, 250.0, 161.0, 119.5, (0.01, -0.002, 0.0, 0.0))
    if model == "OPENCV":
        cam = Camera(320, 240, 251.0, 249.0, 161.0, 119.5, (0.01, -0.002, 1e-4, -2e-4))
    back = camera_from_colmap(model, colmap_params_from_camera(cam, model), 320, 240)
    pinhole = model in ("SIMPLE_PINHOLE", "PINHOLE")
    keep = {"SIMPLE_RADIAL": 1, "RADIAL": 2, "OPENCV": 4}.get(model, 0)
    expected_dist = tuple(cam.dist[:keep]) + (0.0,) * (4 - keep)
    assert back.dist == (expected_dist if not pinhole else (0.0,) * 4)
    assert (back.fx, back.fy, back.cx, back.cy) == (cam.fx, cam.fy, cam.cx, cam.cy)
    # and COLMAP itself projects through the params the same way our Camera does
    colmap_cam = pycolmap.Camera.create_from_model_name(1, model, 250.0, 320, 240)
    colmap_cam.params = colmap_params_from_camera(back, model)
    pts = np.array([[0.1, -0.05, 1.0], [-0.3, 0.2, 2.0]])
    np.testing.assert_allclose(colmap_cam.img_from_cam(pts), back.project(pts), atol=1e-9)
