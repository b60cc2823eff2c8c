import numpy as np
import pytest

from tubenerf_flow.control.errors import InfeasibleMPCError
from tubenerf_flow.control.expert import Expert
from tubenerf_flow.control.rtmpc import MPCConfig, RTMPC, CvxpyRTMPC, ancillary, saturate
from tubenerf_flow.control.simulate import rollout, sample_wind_ms2
from tubenerf_flow.control.trajectories import extend_reference, reference

N = 30


@pytest.fixture(scope="module")
def ref(design):
    return extend_reference(reference("T1", x_bar=design.x_bar), N)


def random_instances(design, ref, rng, n, spread=2.0):
    """Feasible (t, x̂) pairs: x̂ near the reference, inside X̄ ⊕ S_init."""
    out = []
    for _ in range(n):
        t = int(rng.integers(0, ref.shape[0] - N - 1))
        x_hat = ref[t] + rng.uniform(-1.0, 1.0, 8) * np.maximum(design.s_init.hi, 0.05) * spread
        x_hat = np.clip(x_hat, design.x_bar.lo + design.s_init.lo, design.x_bar.hi + design.s_init.hi)
        out.append((t, x_hat))
    return out


def rel(a, b):
    """Relative difference with ‖b‖ floored at 0.01 (rad, m/s²): ū*_0 is ~1e-5 near hover."""
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-2))


def test_osqp_agrees_with_cvxpy_oracle_on_random_instances(design, ref, rng):
    """Same QP as the oracle: random x̂ near the faces of X̄ ⊕ S_init make many constraints active
    (OSQP then needs ~150 iterations), so this solves to 1e-8; the default tolerances are checked
    in closed loop below and by benchmarks/expert.py."""
    osqp_mpc = RTMPC(design, MPCConfig(horizon=N, eps_abs=1e-8, eps_rel=1e-8, max_iter=20000))
    oracle = CvxpyRTMPC(design, N, parametric=True, solver="CLARABEL")
    compared = 0
    for t, x_hat in random_instances(design, ref, rng, 14):
        window = ref[t : t + N + 1]
        try:
            b = oracle.solve(x_hat, window, step=t)
        except InfeasibleMPCError:  # some random starts cannot brake in time: OSQP must agree
            with pytest.raises(InfeasibleMPCError):
                osqp_mpc.solve(x_hat, window, step=t)
            continue
        a = osqp_mpc.solve(x_hat, window, step=t)
        compared += 1
        assert rel(a.u_bar[0], b.u_bar[0]) < 1e-3
        assert np.abs(a.u_bar[0] - b.u_bar[0]).max() < 1e-4
        u_a = ancillary(design, a.u_bar[0], a.x_bar[0], x_hat)
        u_b = ancillary(design, b.u_bar[0], b.x_bar[0], x_hat)
        assert rel(u_a, u_b) < 1e-4
    assert compared >= 10


def test_default_tolerances_agree_with_the_oracle_in_closed_loop(design, ref, rng):
    """The expert's own warm-started solves along T1 (noise and a constant wind) stay within
    1e-3 relative of CVXPY/Clarabel on ū*_0, in a few dozen iterations."""
    expert = Expert(design, ref)
    oracle = CvxpyRTMPC(design, N, parametric=True)
    worst, iters = 0.0, []
    solve = expert.mpc.solve

    def checked(x_hat, window, step=0):
        sol = solve(x_hat, window, step)
        nonlocal worst
        worst = max(worst, rel(sol.u_bar[0], oracle.solve(x_hat, window).u_bar[0]))
        iters.append(sol.iterations)
        return sol

    expert.mpc.solve = checked
    wind = sample_wind_ms2(rng, 60, mode="constant")
    rollout(expert, ref[0] + rng.uniform(-0.1, 0.1, 8), rng, wind_ms2=wind, n_steps=60)
    assert worst < 1e-3
    assert np.mean(iters) < 40


def test_rebuilt_and_dpp_cvxpy_agree(design, ref, rng):
    (t, x_hat), = random_instances(design, ref, rng, 1, spread=0.5)
    a = CvxpyRTMPC(design, N, parametric=False).solve(x_hat, ref[t : t + N + 1])
    b = CvxpyRTMPC(design, N, parametric=True).solve(x_hat, ref[t : t + N + 1])
    c = CvxpyRTMPC(design, N, parametric=False, per_step=True, solver="OSQP").solve(x_hat, ref[t : t + N + 1])
    np.testing.assert_allclose(a.u_bar, b.u_bar, atol=1e-6)
    np.testing.assert_allclose(c.u_bar, a.u_bar, atol=1e-5)


def test_solution_satisfies_the_qp_constraints(design, ref, rng):
    mpc = RTMPC(design)
    for t, x_hat in random_instances(design, ref, rng, 5, spread=0.5):
        sol = mpc.solve(x_hat, ref[t : t + N + 1], step=t)
        assert sol.x_bar.shape == (N + 1, 8) and sol.u_bar.shape == (N, 3)
        pred = sol.x_bar[:-1] @ design.a.T + sol.u_bar @ design.b.T
        np.testing.assert_allclose(sol.x_bar[1:], pred, atol=1e-4)
        assert design.x_bar.contains(sol.x_bar, tol=1e-4).all()
        assert design.u_bar.contains(sol.u_bar, tol=1e-4).all()
        # x̂ ∈ x̄_0 ⊕ S_init
        assert design.s_init.contains(x_hat - sol.x_bar[0], tol=1e-4)


def test_tracking_without_noise_converges_to_a_hover_reference(design):
    hover = np.zeros(8)
    hover[2] = 1.6
    mpc = RTMPC(design)
    x = hover + np.r_[0.5, -0.4, 0.2, 0, 0, 0, 0, 0]
    for t in range(60):
        sol = mpc.solve(x, np.repeat(hover[None], N + 1, axis=0), step=t)
        x = design.a @ x + design.b @ ancillary(design, sol.u_bar[0], sol.x_bar[0], x)
    np.testing.assert_allclose(x, hover, atol=0.05)


def test_infeasible_start_raises_typed_error_naming_step_and_bound(design, ref):
    mpc = RTMPC(design)
    x_hat = ref[42].copy()
    x_hat[2] = design.x_bar.hi[2] + design.s_init.hi[2] + 0.5  # far above the tightened ceiling
    with pytest.raises(InfeasibleMPCError) as info:
        mpc.solve(x_hat, ref[42 : 42 + N + 1], step=42)
    err = info.value
    assert err.step == 42 and "pz" in err.binding
    assert "step 42" in str(err) and "pz" in str(err) and "X̄ ⊕ S_init" in str(err)
    # the solver keeps working after the failure
    sol = mpc.solve(ref[43], ref[43 : 43 + N + 1], step=43)
    assert np.all(np.isfinite(sol.u_bar))


def test_infeasible_dynamics_names_a_bound_from_the_certificate(design):
    """x̂ inside X̄ ⊕ S_init but moving at the speed limit toward the wall: the plan must leave X̄."""
    mpc = RTMPC(design)
    x_hat = np.zeros(8)
    x_hat[0] = design.x_bar.hi[0] + design.s_init.hi[0] - 1e-3
    x_hat[2] = 1.6
    x_hat[3] = design.x_bar.hi[3] + design.s_init.hi[3] - 1e-3
    with pytest.raises(InfeasibleMPCError) as info:
        mpc.solve(x_hat, np.repeat(x_hat[None], N + 1, axis=0), step=7)
    assert info.value.step == 7 and "step 7" in str(info.value)
    assert "px" in info.value.binding or "vx" in info.value.binding


def test_ancillary_saturation_keeps_any_batch_in_u(design, rng):
    x_hat = rng.uniform(-5, 5, size=(500, 8))
    x_bar = rng.uniform(-5, 5, size=(500, 8))
    u_bar = rng.uniform(-1, 1, size=(500, 3))
    u = ancillary(design, u_bar, x_bar, x_hat)
    assert u.shape == (500, 3) and design.u.contains(u).all()
    raw = u_bar + (x_hat - x_bar) @ design.k.T
    inside = design.u.contains(raw)
    np.testing.assert_allclose(u[inside], raw[inside])  # unsaturated actions are the ancillary law
    np.testing.assert_allclose(saturate(design.u, np.array([[9.0, -9.0, 99.0]])), [design.u.hi[:1].tolist() + [design.u.lo[1], design.u.hi[2]]])


def test_window_shape_is_checked(design):
    with pytest.raises(ValueError, match=r"\(31, 8\)"):
        RTMPC(design).solve(np.zeros(8), np.zeros((10, 8)))
