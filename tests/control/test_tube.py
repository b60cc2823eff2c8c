import json

import numpy as np
import pytest

from tubenerf_flow.control.errors import EmptySetError, UnstableDesignError
from tubenerf_flow.control.sets import Box
from tubenerf_flow.control.tube import (
    TubeConfig,
    TubeDesign,
    design_tube,
    error_dynamics,
    monte_carlo_tube,
    observer_gain,
    spectral_radius,
)


def test_observer_poles_and_lqr_are_schur(design):
    ts = design.ts_s
    eig = np.linalg.eigvals(design.a - design.l @ design.c)
    np.testing.assert_allclose(np.abs(eig), np.exp(-30.0 * ts), atol=1e-6)
    assert spectral_radius(design.a + design.b @ design.k) < 1.0
    a_xi = error_dynamics(design.a, design.b, design.c, design.k, design.l)
    assert spectral_radius(a_xi) < 1.0


def test_observer_gain_refuses_unobservable_pair():
    a = np.eye(2)
    c = np.array([[1.0, 0.0]])  # second state is not observed and has a pole at 1
    with pytest.raises((UnstableDesignError, ValueError)):
        observer_gain(a, c, 30.0, 0.1)


def test_tube_sets_are_consistent(design):
    # the paper's sets: S_init = [0 I] S, Z = [I I] S = S_est ⊕ S_ctrl, X̄ ⊕ Z = X, Ū ⊂ U
    assert design.s_init == design.s_ctrl
    np.testing.assert_allclose(design.s_est.minkowski(design.s_ctrl).hi, design.z.hi)
    np.testing.assert_allclose(design.x_bar.minkowski(design.z).lo, design.x.lo)
    np.testing.assert_allclose(design.x_bar.minkowski(design.z).hi, design.x.hi)
    assert np.all(design.u_bar.lo >= design.u.lo) and np.all(design.u_bar.hi <= design.u.hi)
    # the feasible estimates X̄ ⊕ S_init are X ⊖ S_est: x̂ may come within [I 0] S of each face
    np.testing.assert_allclose(design.x_bar.minkowski(design.s_init).hi, design.x.hi - design.s_est.hi)
    # the paper's V: the estimation error box is at least the position noise bound
    assert np.all(design.s_est.hi[:2] >= 0.6 * 0.9)


def test_alternative_initial_set_keeps_the_tube_consistent():
    d = design_tube(TubeConfig(mc_trajectories=500, initial_set="z_minus_s_est", input_tightening="box"))
    # S_init ⊕ S_est = Z, so x − x̄* = ξ_est + (x̂ − x̄*) stays in Z; anti-correlation keeps Z small
    np.testing.assert_allclose(d.s_init.minkowski(d.s_est).hi, d.z.hi)
    box_sum = d.s_est.minkowski(d.s_ctrl)
    assert np.all(d.z.hi[:3] < box_sum.hi[:3] - 0.5)
    np.testing.assert_allclose(d.u.half_width - d.u_bar.half_width, d.s_init.linear_map(d.k).half_width)


def test_box_image_of_the_ancillary_correction_leaves_no_tilt():
    """|K| S_ctrl adds position, velocity and tilt extremes; the sample box of K ξ_ctrl does not."""
    with pytest.raises(EmptySetError, match="roll_cmd|pitch_cmd"):
        design_tube(TubeConfig(mc_trajectories=500, input_tightening="box"))


def test_monte_carlo_box_covers_fresh_samples(design):
    """ξ simulated independently (other seed, eq. error written out) stays in S at ≥ 99.9 % of samples."""
    rng = np.random.default_rng(99)
    a, b, c, k, l_gain, g = design.a, design.b, design.c, design.k, design.l, design.g
    n_traj, w_ms2 = 1000, design.w_bar_accel_ms2
    e_est = np.zeros((n_traj, 8))
    e_ctrl = np.zeros((n_traj, 8))
    inside, k_ctrl = [], []
    for _ in range(100):
        d = rng.standard_normal((n_traj, 3))
        w = (d / np.linalg.norm(d, axis=1, keepdims=True) * w_ms2) @ g.T
        v = rng.uniform(design.v.lo, design.v.hi, size=(n_traj, 8))
        e_est, e_ctrl = (
            e_est @ (a - l_gain @ c).T + w - v @ l_gain.T,
            e_est @ (l_gain @ c).T + e_ctrl @ (a + b @ k).T + v @ l_gain.T,
        )
        inside.append(design.s.contains(np.hstack([e_est, e_ctrl])))
        assert design.z.contains(e_est + e_ctrl).mean() >= 0.99
        k_ctrl.append(design.u.pontryagin(design.u_bar).contains(e_ctrl @ k.T))  # K ξ_ctrl ∈ U ⊖ Ū
    assert np.mean(inside) >= 0.999
    assert np.mean(k_ctrl) >= 0.999


def test_tube_grows_with_the_uncertainty():
    small = design_tube(TubeConfig(mc_trajectories=300, w_bar_weight_frac=0.05))
    large = design_tube(TubeConfig(mc_trajectories=300, w_bar_weight_frac=0.2))
    assert np.all(large.z.hi[3:6] > small.z.hi[3:6])


def test_design_json_round_trip_is_exact(design):
    text = json.dumps(design.to_json())
    back = TubeDesign.from_json(json.loads(text))
    assert back == design
    assert back.s_init == design.s_init and np.array_equal(back.k, design.k)


def test_empty_tightening_raises_a_typed_error_naming_the_axis():
    with pytest.raises(EmptySetError, match="pz"):
        design_tube(TubeConfig(mc_trajectories=200, flight_lo_m=(-6.0, -5.0, 1.0), flight_hi_m=(6.0, 5.0, 2.5)))


def test_config_validation_quotes_the_value():
    with pytest.raises(ValueError, match="0.0"):
        TubeConfig(tilt_max_rad=0.0)
    with pytest.raises(ValueError, match="initial_set"):
        TubeConfig(initial_set="nope")
    with pytest.raises(ValueError, match="input_tightening.*'hull'"):
        TubeConfig(input_tightening="hull")
