"""The RTMPC expert of tubenerf_flow.control flies the paper's T1 in the nonlinear world as it
does on its own linear model: the world's dynamics are what the expert was designed for."""

from __future__ import annotations

import numpy as np
import pytest

from tubenerf_flow.control.errors import InfeasibleMPCError
from tubenerf_flow.control.expert import Expert
from tubenerf_flow.control.simulate import rollout as linear_rollout
from tubenerf_flow.control.trajectories import extend_reference, reference
from tubenerf_flow.control.tube import TubeConfig, design_tube
from tubenerf_flow.world.multirotor import World
from tubenerf_flow.world.params import MultirotorParams
from tubenerf_flow.world.rollout import expert_controller, fly


@pytest.fixture(scope="module")
def design():
    return design_tube(TubeConfig(mc_trajectories=2000))


def _rmse(xs: np.ndarray, x_des: np.ndarray) -> np.ndarray:
    n = len(xs) - 1
    return np.sqrt(np.mean((xs[1:, :3] - x_des[1:n + 1, :3]) ** 2, axis=0))


@pytest.mark.parametrize("noise_scale", [0.0, 1.0])
def test_expert_tracks_t1_in_the_world_as_on_its_model(client, design, noise_scale):
    x_des = extend_reference(reference("T1", design.x_bar), 30)
    steps = len(x_des) - 31
    world = World(MultirotorParams(), client)
    r = fly(world, expert_controller(Expert(design, x_des)), x_des, steps, np.random.default_rng(0),
            noise_scale=noise_scale, state_lo=design.x.lo, state_hi=design.x.hi, stop_on=(InfeasibleMPCError,))
    assert r.success, r.violation
    world_rmse = r.position_rmse_m(x_des)
    assert np.all(world_rmse <= 0.25), world_rmse
    if noise_scale == 0.0:  # deterministic: compare with the expert on its own linear model
        model = linear_rollout(Expert(design, x_des), r.x0, np.random.default_rng(1), noise_sigma=np.zeros(8))
        # the nonlinear world costs the expert at most 2 cm of RMSE per axis over its model
        assert np.all(world_rmse <= _rmse(model.x, x_des) + 0.02), (world_rmse, _rmse(model.x, x_des))
    # the true state stays in the tube around the expert's safe reference: x_t ∈ x̄*_t ⊕ Z
    dev = r.xs[:-1] - np.array([s.x_bar for s in r.infos])
    inside = np.all((dev >= design.z.lo) & (dev <= design.z.hi), axis=1)
    assert inside.mean() > 0.97


def test_expert_holds_t1_in_a_constant_wind_in_the_world(client, design):
    """The paper's target domain at its worst: sensing noise and a constant 19 % of the weight
    pushing along +x, where T1 comes closest to the faces of X."""
    x_des = extend_reference(reference("T1", design.x_bar), 30)
    world = World(MultirotorParams(), client)
    wind_n = np.array([0.19 * MultirotorParams().weight_n, 0.0, 0.0])
    r = fly(world, expert_controller(Expert(design, x_des)), x_des, 300, np.random.default_rng(3), noise_scale=1.0,
            wind_force_n=wind_n, state_lo=design.x.lo, state_hi=design.x.hi, stop_on=(InfeasibleMPCError,))
    assert r.success, r.violation
    dev = r.xs[:-1] - np.array([s.x_bar for s in r.infos])
    assert np.all((dev >= design.z.lo) & (dev <= design.z.hi), axis=1).mean() > 0.97
