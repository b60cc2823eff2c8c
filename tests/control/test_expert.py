import numpy as np
import pytest

from tubenerf_flow.control.errors import InfeasibleMPCError
from tubenerf_flow.control.expert import Expert
from tubenerf_flow.control.simulate import rollout, sample_wind_ms2
from tubenerf_flow.control.trajectories import extend_reference, reference

N = 30


@pytest.mark.parametrize("name", ["T1", "T2"])
def test_true_state_stays_in_the_tube_under_bounded_uncertainty(design, name):
    """Linear closed loop, w ≤ 20 % of the weight (redrawn each step), v ~ N(0, σ) clipped to V:
    x_t ∈ x̄*_t ⊕ Z at ≥ 99.9 % of the steps, and x_t ∈ X at all of them."""
    ref = reference(name, x_bar=design.x_bar)
    inside, in_x = [], []
    for seed in range(3):
        rng = np.random.default_rng(seed)
        expert = Expert(design, extend_reference(ref, N))
        wind = sample_wind_ms2(rng, 300, frac_range=(0.0, 0.2), mode="iid")
        log = rollout(expert, ref[0] + rng.uniform(-0.1, 0.1, 8), rng, wind_ms2=wind, clip_noise_to_v=True)
        inside.append(design.z.contains(log.x[:-1] - log.x_bar))
        in_x.append(design.x.contains(log.x))
        rmse_m = np.sqrt(np.mean(np.sum((log.x[:-1, :3] - ref[:300, :3]) ** 2, axis=1)))
        assert rmse_m < 0.6
    assert np.mean(inside) >= 0.999
    assert np.all(in_x)


def test_act_applies_ancillary_law_and_advances_the_observer(design, rng):
    ref = extend_reference(reference("T1", x_bar=design.x_bar), N)
    expert = Expert(design, ref)
    x_hat0 = ref[0] + 0.05
    expert.reset(x_hat0)
    o_bar = ref[0] + rng.normal(0, 0.1, 8)
    step = expert.act(0, o_bar)
    np.testing.assert_array_equal(step.x_hat, x_hat0)
    np.testing.assert_array_equal(step.x_des_horizon, ref[: N + 1])
    expected_u = design.u.clip(step.u_bar + design.k @ (x_hat0 - step.x_bar))
    np.testing.assert_allclose(step.u, expected_u)
    # eq. estimator: x̂_1 = A x̂_0 + B u_0 + L (ō_0 − C x̂_0)
    x_hat1 = design.a @ x_hat0 + design.b @ step.u + design.l @ (o_bar - design.c @ x_hat0)
    np.testing.assert_allclose(expert.x_hat, x_hat1)
    assert step.solve_ms > 0 and step.x_bar.shape == (8,) and step.u.shape == (3,)


def test_start_outside_the_flight_space_raises_with_the_step(design):
    ref = extend_reference(reference("T2", x_bar=design.x_bar), N)
    expert = Expert(design, ref)
    x_hat = ref[0].copy()
    x_hat[2] = 4.4  # X ⊖ [I 0] S ends at 4.5 − 0.42 m
    expert.reset(x_hat)
    with pytest.raises(InfeasibleMPCError, match=r"step 0: x̂ pz=4.400 m is outside"):
        expert.act(0, x_hat)


def test_reference_must_cover_the_horizon(design):
    with pytest.raises(ValueError, match="extend_reference"):
        Expert(design, np.zeros((10, 8)))
    expert = Expert(design, extend_reference(reference("T1"), N))
    assert expert.n_steps == 300
    with pytest.raises(RuntimeError, match="reset"):
        expert.act(0, np.zeros(8))


@pytest.mark.parametrize("name", ["T1", "T2"])
def test_expert_survives_a_constant_wind_at_the_top_of_the_target_range(design, name):
    """Sensing noise and a constant force of 19 % of the weight along each axis direction (the
    worst case of W_T for the flight-space faces): 300 steps, no infeasible QP, x_t ∈ X, and the
    true state stays in the tube x̄*_t ⊕ Z although the wind never changes direction."""
    ref = reference(name, x_bar=design.x_bar)
    for k, direction in enumerate(np.vstack([np.eye(3), -np.eye(3)])):
        rng = np.random.default_rng(100 + k)
        wind = np.repeat((0.19 * 9.81 * direction)[None], 300, axis=0)
        log = rollout(Expert(design, extend_reference(ref, N)), ref[0] + rng.uniform(-0.1, 0.1, 8), rng, wind_ms2=wind)
        assert design.x.contains(log.x).all()
        assert design.z.contains(log.x[:-1] - log.x_bar).mean() >= 0.99
