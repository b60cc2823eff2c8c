"""Fitting and rendering the small room: quality, alignment, skipping, determinism, save/load."""

import numpy as np
import pytest
import torch

from tubenerf_flow.frames import perturb_pose
from tubenerf_flow.nerf.io import load, load_camera, load_config, save
from tubenerf_flow.nerf.field import ray_box
from tubenerf_flow.nerf import march
from tubenerf_flow.nerf.march import render_rays
from tubenerf_flow.nerf.rays import camera_directions, world_rays
from tubenerf_flow.nerf.render import psnr, render, settings_of
from tubenerf_flow.nerf.train import NerfConfig, fit

from .conftest import TINY

pytestmark = pytest.mark.xdist_group("tests/nerf: tiny_field")  # the field is fitted once, on one worker


def test_tiny_fit_reaches_18_db_on_held_out_frames(flight, tiny_field):
    pred = render(tiny_field, flight.poses[flight.test], flight.camera)
    assert pred.shape == (int(flight.test.sum()), 48, 64, 3) and pred.dtype == np.uint8
    assert psnr(pred, flight.images[flight.test]) >= 18.0
    report = tiny_field.fit_report
    assert report["steps"] == list(TINY.steps)
    # empty-space skipping is real: most of the box is closed, few samples per ray are evaluated
    assert report["occupancy"][-1] < 0.25


def test_render_lines_up_with_the_frame_better_than_a_pose_10_cm_away(flight, tiny_field):
    idx = np.flatnonzero(~flight.test)[::4]
    good, moved = [], []
    for i in idx:
        t = flight.poses[i]
        shifted = perturb_pose(t, np.zeros(3), np.array([0.1, 0.0, 0.0]))  # 10 cm along camera x
        pair = render(tiny_field, np.stack([t, shifted]), flight.camera)
        good.append(psnr(pair[0], flight.images[i]))
        moved.append(psnr(pair[1], flight.images[i]))
    assert np.mean(good) > np.mean(moved) + 1.0


def test_jumps_skip_only_empty_samples_and_few_samples_are_evaluated(flight, tiny_field):
    f = tiny_field
    rays = world_rays(camera_directions(flight.camera), torch.as_tensor(flight.poses[flight.test][:2]).float())
    settings = settings_of(f, t_min=1e-4)  # rays end where T < t_min: windows differ, so end late
    counted = []
    fast = render_rays(f, rays, settings, on_weights=lambda p, w: counted.append(len(w)))
    dist = f.dist_padded.clone()
    try:
        f.dist_padded.zero_()  # no free distance anywhere: march every sample, checking occupancy
        plain = render_rays(f, rays, settings)
    finally:
        f.dist_padded.copy_(dist)
    assert (fast - plain).abs().max() < 2e-3
    blocks = f.blocks()  # the render cache: corner values stored per occupied cell
    assert blocks is not None and blocks.values.shape == (int(f.occupancy.sum()), 8, 4)
    cached = render_rays(f, rays, settings, blocks=blocks)
    assert (cached - fast).abs().max() < 1e-4
    t0, t1 = ray_box(rays, f.lo, f.hi, settings.near_m)
    steps_through_box = float(((t1 - t0).clamp(min=0) / settings.step_m).mean())
    evaluated = sum(counted) / len(fast)
    # TV 5e-4 thickens the tiny field's 10 cm surfaces: 13.1 of 59.6 samples (22 %; 1e-4: under 20 %)
    assert evaluated < 0.25 * steps_through_box, (evaluated, steps_through_box)


def test_samples_evaluated_in_chunks_give_the_one_pass_colours(flight, tiny_field, monkeypatch):
    rays = world_rays(camera_directions(flight.camera), torch.as_tensor(flight.poses[:3]).float())
    settings = settings_of(tiny_field)
    blocks = tiny_field.blocks()
    whole = [render_rays(tiny_field, rays, settings), render_rays(tiny_field, rays, settings, blocks=blocks)]
    monkeypatch.setattr(march, "EVAL_CHUNK", 97)  # every window of the tiny field spans many chunks
    chunked = [render_rays(tiny_field, rays, settings), render_rays(tiny_field, rays, settings, blocks=blocks)]
    for a, b in zip(whole, chunked):
        assert (a - b).abs().max() < 1e-5


def test_render_is_deterministic_and_batch_independent(flight, tiny_field):
    poses = flight.poses[:3]
    a = render(tiny_field, poses, flight.camera)
    b = render(tiny_field, poses, flight.camera, chunk_rays=1000)
    c = render(tiny_field, poses[1], flight.camera)
    assert np.array_equal(a, b) and np.array_equal(a[1:2], c)


def test_render_at_another_resolution(flight, tiny_field):
    cam = flight.camera.scaled(32, 24)
    pred = render(tiny_field, flight.poses[:1], cam)
    assert pred.shape == (1, 24, 32, 3)


def test_save_load_round_trip_renders_identical_pixels(flight, tiny_field, tmp_path):
    save(tiny_field, tmp_path / "nerf", flight.camera, TINY)
    loaded = load(tmp_path / "nerf")
    assert load_camera(tmp_path / "nerf") == flight.camera and load_config(tmp_path / "nerf") == TINY
    poses = flight.poses[flight.test][:2]
    assert np.array_equal(render(loaded, poses, flight.camera), render(tiny_field, poses, flight.camera))
    state = torch.load(tmp_path / "nerf" / "field.pt", weights_only=True)
    assert set(state) >= {"table", "vertices", "occupancy", "env"}


def test_fit_is_deterministic_for_a_seed(flight):
    f = flight
    cfg = NerfConfig(voxel_m=(0.25,), steps=(15,), batch_rays=512, train_width=32, seed=3)
    a = fit(f.images[:8], f.poses[:8], f.camera, f.box, cfg)
    b = fit(f.images[:8], f.poses[:8], f.camera, f.box, cfg)
    c = fit(f.images[:8], f.poses[:8], f.camera, f.box, NerfConfig(**{**cfg.__dict__, "seed": 4}))
    assert torch.equal(a.table, b.table) and torch.equal(a.occupancy, b.occupancy)
    assert not torch.equal(a.table, c.table)


def test_progress_callback_sees_every_step_block(flight):
    f = flight
    seen = []
    cfg = NerfConfig(voxel_m=(0.25,), steps=(20,), batch_rays=256, train_width=32, progress_every=5)
    fit(f.images[:4], f.poses[:4], f.camera, f.box, cfg, progress=lambda s, n, l: seen.append((s, n, l)))
    assert [s for s, _, _ in seen] == [5, 10, 15, 20] and all(n == 20 and l > 0 for _, n, l in seen)
