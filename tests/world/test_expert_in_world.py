"""The RTMPC expert of tubenerf_flow.control flies the paper's T1 in the nonlinear world."""

from __future__ import annotations

import numpy as np
import pytest

from tubenerf_flow.control.errors import InfeasibleMPCError
from tubenerf_flow.control.expert import Expert
from tubenerf_flow.control.trajectories import extend_reference, reference
from tubenerf_flow.control.tube import TubeConfig, design_tube
from tubenerf_flow.world.multirotor import World
from tubenerf_flow.world.params import MultirotorParams
from tubenerf_flow.world.rollout import expert_controller, fly


@pytest.fixture(scope="module")
def design():
    return design_tube(TubeConfig(mc_trajectories=2000))


@pytest.mark.parametrize("noise_scale", [0.0, 1.0])
def test_expert_tracks_t1_without_wind(client, design, noise_scale):
    x_des = extend_reference(reference("T1", design.x_bar), 30)
    steps = len(x_des) - 31
    world = World(MultirotorParams(), client)
    r = fly(world, expert_controller(Expert(design, x_des)), x_des, steps, np.random.default_rng(0),
            noise_scale=noise_scale, state_lo=design.x.lo, state_hi=design.x.hi, stop_on=(InfeasibleMPCError,))
    assert r.success, r.violation
    assert np.all(r.position_rmse_m(x_des) <= 0.20), r.position_rmse_m(x_des)
    # the true state stays in the tube around the expert's safe reference: x_t ∈ x̄*_t ⊕ Z
    dev = r.xs[:-1] - np.array([s.x_bar for s in r.infos])
    inside = np.all((dev >= design.z.lo) & (dev <= design.z.hi), axis=1)
    assert inside.mean() > 0.97
