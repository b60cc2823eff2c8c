import numpy as np
import pytest
import scipy.integrate

from tubenerf_flow.control.model import MultirotorModel
from tubenerf_flow.frames import GRAVITY_MS2


def test_zoh_matches_integrated_continuous_dynamics():
    m = MultirotorModel()
    a_c, b_c = m.continuous()
    a, b = m.discrete()
    x0 = np.array([0.1, -0.2, 1.0, 0.5, -0.3, 0.2, 0.05, -0.1])
    u = np.array([0.1, -0.05, 0.7])
    sol = scipy.integrate.solve_ivp(lambda t, x: a_c @ x + b_c @ u, (0, m.ts_s), x0, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(a @ x0 + b @ u, sol.y[:, -1], atol=1e-8)


def test_sign_conventions_and_first_order_attitude():
    m = MultirotorModel(tau_roll_s=0.2, k_roll=1.0)
    a_c, b_c = m.continuous()
    x = np.zeros(8)
    x[7] = 0.1  # pitch > 0 turns the nose down (FLU, R = Rz Ry Rx): thrust tilts toward +x
    assert (a_c @ x)[3] == pytest.approx(GRAVITY_MS2 * 0.1)
    x[:] = 0.0
    x[6] = 0.1  # roll > 0 accelerates toward -y
    assert (a_c @ x)[4] == pytest.approx(-GRAVITY_MS2 * 0.1)
    # a step roll command reaches 1 - e^-1 of its gain after one time constant
    a, b = MultirotorModel(ts_s=0.2).discrete()
    assert (b @ np.array([1.0, 0.0, 0.0]))[6] == pytest.approx(1 - np.exp(-1.0))
    # hover is an equilibrium
    a, b = m.discrete()
    np.testing.assert_allclose(a @ np.r_[1.0, 2.0, 1.5, np.zeros(5)] + b @ np.zeros(3), np.r_[1.0, 2.0, 1.5, np.zeros(5)])


def test_disturbance_matrix_is_zoh_of_an_acceleration():
    m = MultirotorModel(drag_xyz_per_s=(0.0, 0.0, 0.0))
    g = m.disturbance_matrix()
    # constant acceleration over Ts from rest: dv = a Ts, dp = a Ts^2 / 2
    np.testing.assert_allclose(g @ np.array([0.0, 0.0, 2.0]), [0, 0, 0.01, 0, 0, 0.2, 0, 0], atol=1e-12)


def test_invalid_parameters_are_refused_with_the_value():
    with pytest.raises(ValueError, match="tau_roll_s.*-0.1"):
        MultirotorModel(tau_roll_s=-0.1)
    with pytest.raises(ValueError, match="drag_xyz_per_s"):
        MultirotorModel(drag_xyz_per_s=(0.1, -1.0, 0.0))


def test_model_json_round_trip():
    m = MultirotorModel(mass_kg=2.0, drag_xyz_per_s=(0.1, 0.2, 0.3))
    assert MultirotorModel.from_json(m.to_json()) == m
