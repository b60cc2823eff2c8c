"""Wind W_T, sensing noise V_T and the initial state, as in the paper."""

from __future__ import annotations

import numpy as np
import pytest

from tubenerf_flow.world.disturbances import SensingNoise, sample_initial_state, sample_wind_force_n
from tubenerf_flow.world.errors import WorldConfigError


def test_wind_is_10_to_19_percent_of_the_weight_in_any_direction():
    rng = np.random.default_rng(0)
    weight = 1.3 * 9.81
    f = np.array([sample_wind_force_n(rng, weight) for _ in range(3000)])
    mag = np.linalg.norm(f, axis=1) / weight
    assert mag.min() >= 0.10 and mag.max() <= 0.19
    assert mag.min() < 0.102 and mag.max() > 0.188
    d = f / np.linalg.norm(f, axis=1, keepdims=True)
    assert np.all(np.abs(d.mean(0)) < 0.05)  # isotropic
    assert np.all(np.abs(np.mean(d**2, axis=0) - 1 / 3) < 0.03)
    assert np.array_equal(sample_wind_force_n(np.random.default_rng(1), weight),
                          sample_wind_force_n(np.random.default_rng(1), weight))


def test_noise_sigma_is_the_papers_and_scales():
    assert np.allclose(SensingNoise().sigma, [0.2, 0.2, 0.4 / 3, 0.2 / 3, 0.2 / 3, 0.2 / 3, 0.05 / 3, 0.05 / 3])
    x = np.arange(8.0)
    assert np.array_equal(SensingNoise(scale=0.0).measure(x, np.random.default_rng(0)), x)
    rng = np.random.default_rng(0)
    for scale in (1.0, 2.0):
        noise = SensingNoise(scale=scale)
        v = np.array([noise.measure(x, rng) - x for _ in range(4000)])
        assert np.allclose(v.std(0), noise.sigma, rtol=0.06)
        assert np.all(np.abs(v.mean(0)) < 4 * noise.sigma / np.sqrt(4000))


def test_initial_state_is_uniform_in_a_0_1_box():
    rng = np.random.default_rng(0)
    start = np.array([1.0, 2.0, 1.5, 0.5, 0.0, 0.0, 0.0, 0.1])
    xs = np.array([sample_initial_state(start, rng) for _ in range(2000)])
    assert np.all(np.abs(xs - start) <= 0.1) and np.all(np.abs(xs - start).max(0) > 0.098)


def test_bad_values_are_quoted():
    with pytest.raises(WorldConfigError, match="-1"):
        SensingNoise(scale=-1)
    with pytest.raises(WorldConfigError, match=r"\(0.3, 0.2\)"):
        sample_wind_force_n(np.random.default_rng(0), 10.0, (0.3, 0.2))
