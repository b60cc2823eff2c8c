"""The nerf stage's floors judge detail, not only PSNR: on real renders of the test room at 128×96,
the truth passes them and the truth blurred by 2 px is refused, naming each figure, floor and parameter."""

from __future__ import annotations

import numpy as np
import pytest

from tubenerf_flow.flow import QualityError
from tubenerf_flow.nerf.evaluate import detail_metrics
from tubenerf_flow.nerf.render import blurred, detail_ratio, gradient_energy, psnr
from tubenerf_flow.camera import Camera


@pytest.fixture(scope="module")
def truth(flight) -> np.ndarray:
    """(5, 96, 128, 3) the room from the held-out poses, at the resolution the stage scores."""
    cam = Camera.from_fov(128, 96, 90.0)
    return np.stack([flight.room.render(cam, T) for T in flight.poses[flight.test]])


def _metrics(pred: np.ndarray, truth: np.ndarray) -> dict:
    return {"psnr_holdout_db": psnr(pred, truth), **detail_metrics(pred, truth)}


def test_detail_ratio_is_one_for_the_truth_and_falls_with_blur(truth):
    assert detail_ratio(truth, truth) == 1.0 and gradient_energy(truth) > 0.02
    ratios = [detail_ratio(blurred(truth, s), truth) for s in (0.5, 1.0, 2.0)]
    assert 1.0 > ratios[0] > ratios[1] > ratios[2] > 0
    assert gradient_energy(np.full_like(truth, 128)) == 0.0
    m = detail_metrics(truth, truth)
    assert m["ssim_holdout"] == m["detail_ratio_holdout"] == 1.0
    assert m["detail_ratio_holdout_blur2px"] == round(ratios[2], 4) and m["ssim_holdout_blur2px"] < 0.85


def test_the_floors_pass_the_truth_and_refuse_it_blurred_by_2px(truth):
    from stages.nerf import Params, _check_floors

    _check_floors(_metrics(truth, truth), Params(), [10])  # passes: nothing raised
    _check_floors(_metrics(blurred(truth, 0.3), truth), Params(), [10])
    blur = _metrics(blurred(truth, 2.0), truth)
    with pytest.raises(QualityError) as e:
        _check_floors(blur, Params(), [10])
    msg = str(e.value)
    assert f"held-out SSIM {blur['ssim_holdout']:.3f} is below the floor nerf.min_ssim = 0.85" in msg
    assert f"keep {blur['detail_ratio_holdout']:.2f} of the held-out frames' detail" in msg
    assert "below the floor nerf.min_detail_ratio = 0.5" in msg and "blurred by 2 px score SSIM" in msg
    assert f"the field scores {blur['psnr_holdout_db']:.2f} dB" in msg  # the figures that passed are named too
    # the PSNR floor alone (20 dB) lets it through: it scores about 25 dB
    assert blur["psnr_holdout_db"] > Params().min_psnr_db
    _check_floors(blur, Params(min_ssim=0, min_detail_ratio=0), [10])
    with pytest.raises(QualityError, match="nerf.min_detail_ratio") as e:
        _check_floors(blur, Params(min_ssim=0), [10])
    assert "nerf.min_ssim" not in str(e.value)
