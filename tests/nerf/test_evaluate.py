"""The held-out evaluation the nerf stage reports (tubenerf_flow.nerf.evaluate)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tubenerf_flow.nerf.evaluate import evaluate_holdout, holdout_mask, side_by_side

pytestmark = pytest.mark.xdist_group("tests/nerf: tiny_field")  # the field is fitted once, on one worker


def test_holdout_mask_takes_every_kth_frame_from_the_middle():
    m = holdout_mask(20, 8)
    assert np.flatnonzero(m).tolist() == [4, 12]


def test_evaluate_holdout_scores_the_held_out_frames_at_128x96(flight, tiny_field, tmp_path):
    f = flight
    ev = evaluate_holdout(tiny_field, f.images[f.test], f.poses[f.test], f.camera, 64)
    assert ev.truth.shape == ev.pred.shape == (int(f.test.sum()), 96, 128, 3)
    m = ev.metrics
    assert set(m) == {"psnr_holdout_db", "psnr_holdout_train_res_db", "ssim_holdout", "detail_ratio_holdout",
                      "ssim_holdout_blur2px", "detail_ratio_holdout_blur2px", "render_fps", "render_fps_64x48",
                      "render_cache_s"}
    assert m["psnr_holdout_db"] > 12 and m["render_fps_64x48"] > m["render_fps"] > 0 and 0 < m["ssim_holdout"] <= 1
    assert 0 < m["detail_ratio_holdout_blur2px"] < 1 and 0 < m["ssim_holdout_blur2px"] < 1 and m["detail_ratio_holdout"] > 0
    side_by_side(tmp_path / "p.png", ev.truth[:2], ev.pred[:2])
    assert cv2.imread(str(tmp_path / "p.png")).shape == (192, 256, 3)
    side_by_side(tmp_path / "none.png", ev.truth[:0], ev.pred[:0])
    assert not (tmp_path / "none.png").exists()


def test_level_seconds_split_the_fit_at_each_levels_last_step():
    from tubenerf_flow.nerf.evaluate import level_seconds

    stamps = [(50, 1.0), (300, 3.0), (350, 3.5), (900, 9.0)]
    assert level_seconds(stamps, [300, 600, 100], 0.0, 10.0) == [3.0, 6.0, 1.0]
    assert level_seconds([], [10], 2.0, 5.0) == [3.0]
