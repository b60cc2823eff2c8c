"""Image randomization: shapes, reproducibility, and what each transform does."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tubenerf_flow.vision.randomize import RandomizeConfig, randomize_images


@pytest.fixture(scope="module")
def batch() -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.integers(30, 220, (16, 24, 32, 3)).astype(np.uint8)


def only(name: str, **ranges) -> RandomizeConfig:
    """Every transform off except ``name`` (always on), with the given ranges."""
    return replace(RandomizeConfig.off(), **{f"{name}_p": 1.0}, **ranges)


def test_keeps_shape_and_dtype_and_is_reproducible(batch):
    a = randomize_images(batch, RandomizeConfig(), np.random.default_rng(42))
    b = randomize_images(batch, RandomizeConfig(), np.random.default_rng(42))
    c = randomize_images(batch, RandomizeConfig(), np.random.default_rng(43))
    assert a.shape == batch.shape and a.dtype == np.uint8
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != c.tobytes()
    assert not np.array_equal(a, batch)
    assert np.array_equal(batch, np.random.default_rng(0).integers(30, 220, batch.shape).astype(np.uint8))


def test_off_is_identity(batch):
    assert np.array_equal(randomize_images(batch, RandomizeConfig.off(), np.random.default_rng(1)), batch)


def test_solarize_inverts_above_threshold(batch):
    out = randomize_images(batch, only("solarize", solarize_threshold=(0.5, 0.5)), np.random.default_rng(1))
    high = batch >= 128
    np.testing.assert_array_equal(out[high], 255 - batch[high])
    np.testing.assert_array_equal(out[~high], batch[~high])


def test_brightness_and_gamma_move_intensities_the_right_way(batch):
    brighter = randomize_images(batch, only("brightness", brightness_factor=(1.2, 1.3)), np.random.default_rng(1))
    assert np.all(brighter >= batch) and brighter.mean() > 1.15 * batch.mean()
    darker = randomize_images(batch, only("gamma", gamma=(1.5, 1.5)), np.random.default_rng(1))
    expected = np.round(255 * (batch / 255.0) ** 1.5)
    assert np.abs(darker - expected).max() <= 1


def test_sharpness_and_blur_change_high_frequencies(batch):
    def detail(x: np.ndarray) -> float:
        return float(np.abs(np.diff(x.astype(float), axis=2)).mean())
    sharp = randomize_images(batch, only("sharpness", sharpness_factor=(2.0, 2.0)), np.random.default_rng(1))
    smooth = randomize_images(batch, only("sharpness", sharpness_factor=(0.0, 0.0)), np.random.default_rng(1))
    blurred = randomize_images(batch, only("blur", blur_sigma_px=(1.5, 1.5)), np.random.default_rng(1))
    assert detail(sharp) > detail(batch) > detail(smooth)
    assert detail(blurred) < 0.6 * detail(batch)


def test_noise_has_the_requested_std(batch):
    flat = np.full((64, 32, 32, 3), 128, np.uint8)
    out = randomize_images(flat, only("noise", noise_std=(0.05, 0.05)), np.random.default_rng(1))
    assert (out.astype(float) - 128).std() == pytest.approx(0.05 * 255, rel=0.05)


def test_erase_fills_one_rectangle_with_one_colour(batch):
    cfg = only("erase", erase_area=(0.1, 0.1), erase_aspect=(1.0, 1.0))
    out = randomize_images(batch, cfg, np.random.default_rng(1))
    h, w = batch.shape[1:3]
    for img, orig in zip(out, batch):
        changed = np.any(img != orig, axis=-1)
        rows, cols = np.nonzero(changed)
        box = img[rows.min():rows.max() + 1, cols.min():cols.max() + 1]
        assert np.all(box == box[0, 0])                            # one solid colour
        assert abs(box.shape[0] * box.shape[1] / (h * w) - 0.1) < 0.03


def test_probabilities_are_respected():
    flat = np.full((400, 4, 4, 3), 100, np.uint8)
    cfg = replace(RandomizeConfig.off(), brightness_p=0.25, brightness_factor=(1.5, 1.5))
    out = randomize_images(flat, cfg, np.random.default_rng(3))
    fired = np.mean(out[:, 0, 0, 0] == 150)
    assert 0.18 < fired < 0.32


def test_config_validation_quotes_the_value():
    with pytest.raises(ValueError, match="1.5"):
        RandomizeConfig(noise_p=1.5)
    with pytest.raises(ValueError, match=r"\(1.2, 0.8\)"):
        RandomizeConfig(gamma=(1.2, 0.8))
    with pytest.raises(ValueError, match="blur_kernel_px.*4"):
        RandomizeConfig(blur_kernel_px=4)
    with pytest.raises(ValueError, match="uint8"):
        randomize_images(np.zeros((2, 8, 8, 3), np.float32), RandomizeConfig(), np.random.default_rng(0))
