"""Every numeric stage parameter has a range, checked in its Params: a value just outside it is
refused by ``Params(...)`` with a message naming the field, and by the CLI at validation, before
any stage runs (exit 2, one line)."""

from __future__ import annotations

import os
import subprocess
import sys
import typing
from pathlib import Path

import pytest

from tubenerf_flow.flow.graph import discover

REPO = Path(__file__).resolve().parents[1]
SPECS = discover(REPO)

# stage.key -> values just outside its range (each end where there is an upper one). A new numeric
# parameter without a row here fails test_every_numeric_parameter_has_a_row.
OUTSIDE: dict[str, list] = {
    "tube.w_bar_weight_frac": [-0.01, 1.0],
    "tube.v_3sigma": [(0.6, 0.6, 0.4, 0.2, 0.2, 0.2, 0.05, -0.01), (0.6,) * 7],
    "tube.q_diag": [(4.0, 4.0, 8.0, 1.0, 1.0, 1.0, 5.0, -1.0), (1.0,) * 7],
    "tube.r_diag": [(40.0, 40.0, 0.0), (40.0, 40.0)],
    "tube.observer_pole_rad_s": [0.0, -30.0],
    "tube.flight_lo_m": [(6.2, -5.0, 0.3), (-6.2, -5.0)],
    "tube.flight_hi_m": [(6.2, 5.0, 0.3), (6.2, 5.0, 4.5, 1.0)],
    "tube.w_hold_steps_mean": [0.99],
    "tube.vel_max_ms": [(4.5, 4.5, 0.0), (4.5, 4.5)],
    "tube.tilt_max_rad": [0.0, 1.5],
    "tube.mc_trajectories": [9],
    "tube.mc_steps": [9],
    "tube.seed": [-1],
    "demo.steps": [9, 301],
    "demo.seed": [-1],
    "demo.noise_scale": [-0.01],
    "demo.wind_weight_frac": [-0.01, 1.0],
    "demo.image_hz": [0, 15, 110],
    "demo.image_width": [60, 1924, 642],
    "demo.jpeg_quality": [0, 101],
    "demo.scene_seed": [-1],
    "demo.min_images": [0],
    "demo.min_steps": [1],
    "demo.step_dt_rel_tol": [0.0, 1.0],
    "colmap.frames": [2],
    "colmap.overlap": [0],
    "colmap.max_features": [63],
    "colmap.first_octave": [-2, 1],
    "colmap.ba_global_ratio": [1.0, 10.01],
    "colmap.ba_global_iterations": [0],
    "colmap.init_min_tri_angle_deg": [0.0, 90.0],
    "colmap.min_registered_ratio": [0.0, 1.01],
    "colmap.min_median_keypoints": [-1],
    "colmap.max_reproj_px": [-0.01, 100.01],
    "colmap.min_points": [-1],
    "colmap.min_track_length": [-0.1, 1000.1],
    "colmap.threads": [0],
    "colmap.seed": [-1],
    "align.threshold_m": [-0.01],
    "align.iterations": [0],
    "align.seed": [-1],
    "align.max_ate_m": [-0.01],
    "align.min_inlier_ratio": [-0.01, 1.01],
    "nerf.voxel_m": [(0.128, 0.064, 0.0), (0.128, 0.064)],
    "nerf.steps": [(300, 1200, 0), (300, 1200)],
    "nerf.train_width": [15],
    "nerf.batch_rays": [0, -1],
    "nerf.occ_every_first": [-1],
    "nerf.time_budget_s": [-1.0],
    "nerf.holdout_every": [1],
    "nerf.box_margin_m": [-0.1],
    "nerf.tube_views": [-1],
    "nerf.threads": [0],
    "nerf.seed": [-1],
    "nerf.min_psnr_db": [-1.0],
    "nerf.min_ssim": [-0.01, 1.01],
    "nerf.min_detail_ratio": [-0.01, 2.01],
    "task.image_width": [12, 644, 130],
    "task.steps": [9, 301],
    "task.noise_scale": [-0.1],
    "task.seed": [-1],
    "realdb.seed": [-1],
    "render.n_samples": [-1],
    "render.eps_bar": [0.0, 1.01],
    "render.rot_sigma_deg": [-0.1],
    "render.trans_sigma_m": [-0.01],
    "render.supersample": [0, 9],
    "render.n_shards": [0],
    "render.seed": [-1],
    "randomize.solarize_p": [-0.1, 1.1],
    "randomize.solarize_threshold": [(0.6, 1.1), (0.7, 0.6)],
    "randomize.sharpness_p": [-0.1, 1.1],
    "randomize.sharpness_factor": [(-0.1, 2.0), (0.0, 10.5)],
    "randomize.brightness_p": [-0.1, 1.1],
    "randomize.brightness_factor": [(-0.1, 1.4), (0.6, 10.5)],
    "randomize.gamma_p": [-0.1, 1.1],
    "randomize.gamma": [(0.0, 1.5), (0.7, 10.5)],
    "randomize.noise_p": [-0.1, 1.1],
    "randomize.noise_std": [(-0.01, 0.06), (0.01, 1.1)],
    "randomize.blur_p": [-0.1, 1.1],
    "randomize.blur_sigma_px": [(0.0, 1.5), (0.3, 101.0)],
    "randomize.blur_kernel_px": [1, 8],
    "randomize.erase_p": [-0.1, 1.1],
    "randomize.erase_area": [(-0.1, 0.15), (0.02, 1.1)],
    "randomize.erase_aspect": [(0.0, 3.3), (0.3, 1001.0)],
    "randomize.seed": [-1],
    "train.rounds": [0],
    "train.demos_per_round": [0],
    "train.collect_steps": [-1, 301],
    "train.collect_noise_scale": [-0.1],
    "train.wind_weight_frac": [(-0.1, 0.19), (0.1, 1.0), (0.2, 0.1)],
    "train.score_episodes": [-1],
    "train.score_steps": [-1, 301],
    "train.horizon_stride": [0],
    "train.max_epochs": [0],
    "train.max_val_loss_ratio": [-0.1],
    "train.patience": [0],
    "train.lr": [0.0, 1.0],
    "train.batch_size": [0],
    "train.aux_weight": [-0.1],
    "train.val_every": [1],
    "train.threads": [0],
    "train.seed": [-1],
    "evaluate.episodes": [0],
    "evaluate.steps": [0, 301],
    "evaluate.wind_weight_frac": [(-0.1, 0.19), (0.1, 1.0), (0.2, 0.1)],
    "evaluate.noise_scale": [-0.1],
    "evaluate.seed": [-1],
    "evaluate.far_m": [0.0, -0.3],
    "evaluate.nerf_supersample": [0, 9],
}


def _numeric(t) -> bool:
    if t in (int, float):
        return True
    return typing.get_origin(t) is tuple and typing.get_args(t)[0] in (int, float)


NUMERIC = [f"{s.name}.{f.name}" for s in SPECS.values() for f in s.fields if _numeric(f.type)]
CASES = [(name, v) for name in NUMERIC for v in OUTSIDE.get(name, [])]


def test_every_numeric_parameter_has_a_row():
    assert [n for n in NUMERIC if n not in OUTSIDE] == []
    assert [n for n in OUTSIDE if n not in NUMERIC] == []  # no stale rows


def test_the_defaults_are_inside_every_range():
    for s in SPECS.values():
        s.params_cls()


@pytest.mark.parametrize("name, value", CASES, ids=[f"{n}={v}" for n, v in CASES])
def test_a_value_outside_the_range_is_refused_naming_the_field(name, value):
    stage, key = name.split(".")
    with pytest.raises(ValueError) as e:
        SPECS[stage].params_cls(**{key: value})
    assert key in str(e.value)


@pytest.mark.parametrize("override", ["nerf.batch_rays=-1", "demo.jpeg_quality=0", "tube.seed=-1",
                                      "nerf.box_margin_m=nan", "render.rot_sigma_deg=inf"])
def test_the_cli_refuses_it_at_validation_before_any_stage_runs(tmp_path, override):
    store = tmp_path / "store"
    p = subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", "run", "train", "--profile", "tiny",
                        "-s", override, "--project", str(REPO), "--store", str(store)],
                       capture_output=True, text=True, timeout=120, env=dict(os.environ, PYTHONPATH=str(REPO)))
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert p.returncode == 2 and len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    assert override.split("=")[0].split(".")[1] in lines[0]
    assert not store.exists()  # nothing ran: the store was not even created


def test_a_cuda_device_on_a_machine_without_one_is_refused_before_any_stage_runs(tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA: --device cuda is valid here")
    store = tmp_path / "store"
    p = subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", "run", "nerf", "--profile", "tiny", "--device", "cuda",
                        "--project", str(REPO), "--store", str(store)],
                       capture_output=True, text=True, timeout=120, env=dict(os.environ, PYTHONPATH=str(REPO)))
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert p.returncode == 2 and len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    assert "--device cuda" in lines[0] and "use --device cpu" in lines[0]
    assert not store.exists()
