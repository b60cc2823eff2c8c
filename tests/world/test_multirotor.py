"""The nonlinear multirotor: hover, attitude response against the expert's model, wind frame."""

from __future__ import annotations

import numpy as np
import pytest

from tubenerf_flow.control.model import MultirotorModel
from tubenerf_flow.world.errors import WorldConfigError, WorldStateError
from tubenerf_flow.world.multirotor import World
from tubenerf_flow.world.params import MultirotorParams



def hover_state(px: float = 0.0, py: float = 0.0, pz: float = 1.5) -> np.ndarray:
    return np.array([px, py, pz, 0.0, 0.0, 0.0, 0.0, 0.0])


def test_hover_holds_position_for_3_s(client):
    world = World(MultirotorParams(), client)
    x0 = hover_state(1.0, -0.5, 1.2)
    world.reset(x0)
    for _ in range(30):
        world.step(np.zeros(3))
        x = world.state()
        assert np.all(np.abs(x[:3] - x0[:3]) < 0.02), x
    assert world.t_s == pytest.approx(3.0)
    assert np.all(np.abs(x[3:]) < 0.02)
    assert abs(world.yaw_rad()) < 1e-3


def _tilt_response(world: World, roll_cmd: float, pitch_cmd: float, steps: int) -> np.ndarray:
    world.reset(hover_state())
    out = []
    for _ in range(steps):
        world.step(np.array([roll_cmd, pitch_cmd, 0.0]))
        out.append(world.state()[6:8])
    return np.array(out)


def _model_response(model: MultirotorModel, roll_cmd: float, pitch_cmd: float, steps: int) -> np.ndarray:
    a, b = model.discrete()
    x, out = hover_state(), []
    for _ in range(steps):
        x = a @ x + b @ np.array([roll_cmd, pitch_cmd, 0.0])
        out.append(x[6:8])
    return np.array(out)


@pytest.mark.parametrize("tau_s", [0.2, 0.35])
def test_attitude_step_matches_the_expert_model(client, tau_s):
    model = MultirotorModel(tau_roll_s=tau_s, tau_pitch_s=tau_s)
    world = World(MultirotorParams(tau_roll_s=tau_s, tau_pitch_s=tau_s), client)
    sim = _tilt_response(world, 0.25, -0.2, 15)
    ref = _model_response(model, 0.25, -0.2, 15)
    # within 3 % of the step at every 10 Hz sample, and settled at the commanded tilt
    assert np.max(np.abs(sim - ref)[:, 0]) < 0.03 * 0.25
    assert np.max(np.abs(sim - ref)[:, 1]) < 0.03 * 0.2
    # a model with another time constant is clearly distinguishable at this tolerance
    other = _model_response(MultirotorModel(tau_roll_s=1.5 * tau_s, tau_pitch_s=1.5 * tau_s), 0.25, -0.2, 15)
    assert np.max(np.abs(sim - other)[:, 0]) > 3 * 0.03 * 0.25


def test_one_step_near_hover_agrees_with_the_linear_model(client):
    """From random states near hover, one Ts of the world lands close to A x + B u."""
    model, rng = MultirotorModel(), np.random.default_rng(0)
    a, b = model.discrete()
    world = World(MultirotorParams(), client)
    for _ in range(10):
        x = hover_state() + np.r_[rng.uniform(-1, 1, 3), rng.uniform(-1.5, 1.5, 3), rng.uniform(-0.15, 0.15, 2)]
        u = np.r_[rng.uniform(-0.15, 0.15, 2), rng.uniform(-1, 1)]
        world.reset(x)
        world.step(u)
        err = world.state() - (a @ x + b @ u)
        assert np.all(np.abs(err[:3]) < 0.01), err
        assert np.all(np.abs(err[3:6]) < 0.08), err
        assert np.all(np.abs(err[6:]) < 0.01), err


@pytest.mark.parametrize("tilt_cmd", [(0.0, 0.0), (0.35, 0.0), (0.0, -0.35), (0.25, 0.3)])
def test_wind_along_world_x_pushes_world_x_whatever_the_attitude(client, tilt_cmd):
    world = World(MultirotorParams(), client)
    u = np.array([tilt_cmd[0], tilt_cmd[1], 0.0])
    wind = np.array([2.0, 0.0, 0.0])

    def final_position(force):
        world.reset(hover_state())
        for _ in range(10):
            world.step(u, force)
        return world.state()[:3]

    d = final_position(wind) - final_position(None)
    # 2 N on 1.3 kg for 1 s: 0.77 m without drag; drag takes a few centimetres
    assert 0.65 < d[0] < 0.78, d
    assert abs(d[1]) < 0.03 and abs(d[2]) < 0.03, d


def test_yaw_stays_near_zero_under_aggressive_commands(client):
    world = World(MultirotorParams(), client)
    world.reset(hover_state())
    rng = np.random.default_rng(1)
    for _ in range(30):
        world.step(np.r_[rng.uniform(-0.6, 0.6, 2), rng.uniform(-3, 3)], rng.normal(0, 1.5, 3))
        assert abs(world.yaw_rad()) < 0.01


def test_tilt_compensation_keeps_altitude_while_tilted(client):
    def altitude_drop(compensate: bool) -> float:
        world = World(MultirotorParams(tilt_compensation=compensate), client)
        world.reset(hover_state())
        for _ in range(10):
            world.step(np.array([0.0, 0.4, 0.0]))
        drop = 1.5 - world.state()[2]
        world.remove()
        return drop

    assert abs(altitude_drop(True)) < 0.03
    assert altitude_drop(False) > 0.2  # g (1 - cos 0.4) ≈ 0.77 m/s² for most of a second


def test_pose_and_state_agree(client):
    world = World(MultirotorParams(), client)
    x0 = np.array([0.5, 1.0, 2.0, 0.3, -0.2, 0.1, 0.2, -0.3])
    world.reset(x0)
    assert np.allclose(world.state(), x0, atol=1e-9)
    from tubenerf_flow.frames import T_IB
    assert np.allclose(world.pose(), T_IB(x0), atol=1e-9)


def test_errors_name_the_fix(client):
    world = World(MultirotorParams(), client)
    with pytest.raises(WorldStateError, match="reset"):
        world.step(np.zeros(3))
    with pytest.raises(WorldConfigError, match="shape"):
        world.reset(np.zeros(3))
    with pytest.raises(WorldConfigError, match="-1.0"):
        MultirotorParams(mass_kg=-1.0)
    with pytest.raises(WorldConfigError, match="attitude_hz"):
        MultirotorParams(physics_hz=250, attitude_hz=120)
