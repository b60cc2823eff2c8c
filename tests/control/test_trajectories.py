import numpy as np
import pytest

from tubenerf_flow.control.errors import ReferenceOutsideError
from tubenerf_flow.control.trajectories import check_inside, circle, extend_reference, lemniscate, reference
from tubenerf_flow.frames import GRAVITY_MS2


@pytest.mark.parametrize("name, peak", [("T1", 3.15), ("T2", 2.0)])
def test_reference_lies_in_x_bar_and_has_the_stated_peak_speed(design, name, peak):
    x = reference(name, x_bar=design.x_bar)
    assert x.shape == (301, 8)
    assert design.x_bar.contains(x).all()
    speed = np.linalg.norm(x[:, 3:6], axis=1)
    assert speed.max() == pytest.approx(peak, rel=1e-3)


@pytest.mark.parametrize("fn", [lemniscate, circle])
def test_states_are_mutually_consistent_and_start_and_end_in_hover(fn):
    x = fn(ts_s=0.01, duration_s=30.0)  # fine sampling for finite differences
    dt = 0.01
    vel_fd = np.gradient(x[:, :3], dt, axis=0)
    acc_fd = np.gradient(x[:, 3:6], dt, axis=0)
    np.testing.assert_allclose(vel_fd[1:-1], x[1:-1, 3:6], atol=2e-3)
    np.testing.assert_allclose(acc_fd[1:-1, 0] / GRAVITY_MS2, x[1:-1, 7], atol=2e-3)  # pitch = ax / g
    np.testing.assert_allclose(-acc_fd[1:-1, 1] / GRAVITY_MS2, x[1:-1, 6], atol=2e-3)  # roll = -ay / g
    np.testing.assert_allclose(x[0, 3:], 0.0, atol=1e-12)
    np.testing.assert_allclose(x[-1, 3:], 0.0, atol=1e-9)


def test_parameters_move_and_scale_the_path():
    a = lemniscate(centre_xy_m=(1.0, -0.5), height_m=2.0, half_size_xy_m=(2.0, 0.5), peak_speed_ms=1.5)
    assert a[:, 0].max() == pytest.approx(3.0, abs=1e-3) and a[:, 0].min() == pytest.approx(-1.0, abs=1e-3)
    np.testing.assert_allclose(a[:, 2], 2.0)
    assert np.linalg.norm(a[:, 3:6], axis=1).max() == pytest.approx(1.5, rel=1e-3)
    c = circle(radius_m=1.0, centre_xy_m=(0.5, 0.5))
    np.testing.assert_allclose(np.hypot(c[:, 0] - 0.5, c[:, 1] - 0.5), 1.0, atol=1e-9)


def test_reference_outside_x_bar_names_the_first_step(design):
    x = reference("T1", half_size_xy_m=(6.0, 0.9))  # wider than the room
    with pytest.raises(ReferenceOutsideError, match=r"reference step \d+: px") as info:
        check_inside(x, design.x_bar)
    t = info.value.step
    assert design.x_bar.contains(x[:t]).all() and not design.x_bar.contains(x[t])


def test_extend_reference_holds_the_last_state_and_unknown_names_are_refused():
    x = reference("T2")
    ext = extend_reference(x, 30)
    assert ext.shape == (331, 8)
    np.testing.assert_array_equal(ext[-30:], np.repeat(x[-1:], 30, axis=0))
    with pytest.raises(ValueError, match="T1"):
        reference("T3")
