"""DemoLog: validation, image helpers, nearest-time lookup."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tubenerf_flow.logs.demo_log import DemoLog, DemoLogValidationError, decode_jpeg, encode_jpeg, nearest_indices

from .synthetic import H, HORIZON, N_STEPS, W


def test_valid_log_passes(demo_log: DemoLog) -> None:
    demo_log.validate()
    assert demo_log.horizon == HORIZON and demo_log.n_steps == N_STEPS and demo_log.has_ground_truth


@pytest.mark.parametrize(
    ("field", "value", "needle"),
    [
        ("x_hat", lambda log: log.x_hat[:, :7], r"shape \(10, 7\), expected \(10, 8\)"),
        ("u", lambda log: log.u[:-1], r"shape \(9, 3\), expected \(10, 3\)"),
        ("x_des", lambda log: log.x_des[:, :, :6], r"expected \(10, \*, 8\)"),
        ("solve_ms", lambda log: np.arange(N_STEPS), "dtype int64, expected float"),
        ("o_bar", lambda log: np.where(np.arange(8) == 2, np.nan, log.o_bar), r"non-finite value at index \[0, 2\]"),
        ("step_t_s", lambda log: log.step_t_s[::-1].copy(), "does not strictly increase"),
        ("image_t_s", lambda log: log.image_t_s - 5.0, "starts at -"),
        ("images_jpeg", lambda log: log.images_jpeg[:-1], "holds 19 images but image_t_s has 20"),
        ("images_jpeg", lambda log: [b"PNG"] + log.images_jpeg[1:], "image 0 is not JPEG"),
        ("est_T_IB", lambda log: log.est_T_IB * np.array([2.0, 1, 1, 1])[None, None, :], "not proper orthonormal"),
        ("T_BC", lambda log: np.diag([1.0, 1.0, -1.0, 1.0]), "det = -1"),
        ("gt_T_IB", lambda log: None, "both be set"),
        ("x_true", lambda log: log.x_true[:3], r"shape \(3, 8\)"),
        ("meta", lambda log: {"rng": object()}, "not plain JSON"),
    ],
)
def test_validate_names_the_bad_field(demo_log: DemoLog, field: str, value, needle: str) -> None:
    bad = replace(demo_log, **{field: value(demo_log)})
    with pytest.raises(DemoLogValidationError, match=needle) as e:
        bad.validate()
    assert e.value.field == field


def test_nearest_indices() -> None:
    t = np.array([0.0, 1.0, 2.0, 4.0])
    np.testing.assert_array_equal(nearest_indices(t, np.array([-3.0, 0.4, 0.5, 0.6, 2.9, 3.1, 99.0])), [0, 0, 0, 1, 2, 3, 3])
    np.testing.assert_array_equal(nearest_indices(np.array([5.0]), np.array([0.0, 9.0])), [0, 0])
    with pytest.raises(ValueError):
        nearest_indices(np.array([]), np.array([1.0]))


def test_step_images_and_nearest_image(demo_log: DemoLog) -> None:
    idx = demo_log.step_image_indices()
    assert idx.shape == (N_STEPS,)
    gaps = np.abs(demo_log.image_t_s[idx] - demo_log.step_t_s)
    others = np.abs(demo_log.image_t_s[None, :] - demo_log.step_t_s[:, None]).min(axis=1)
    np.testing.assert_array_equal(gaps, others)
    i, rgb = demo_log.nearest_image(float(demo_log.image_t_s[7]) + 1e-3)
    assert i == 7 and rgb.shape == (H, W, 3) and rgb.dtype == np.uint8


def test_jpeg_helpers_keep_rgb_order() -> None:
    rgb = np.zeros((16, 24, 3), np.uint8)
    rgb[..., 0] = 220  # red
    back = decode_jpeg(encode_jpeg(rgb, quality=95))
    assert back.shape == rgb.shape
    assert back[..., 0].mean() > 200 and back[..., 2].mean() < 20
    with pytest.raises(ValueError, match="not a decodable image"):
        decode_jpeg(b"\xff\xd8 not really")
    with pytest.raises(ValueError, match="quality=0"):
        encode_jpeg(rgb, quality=0)
