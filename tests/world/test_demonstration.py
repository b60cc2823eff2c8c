"""The demo stage's flight (tubenerf_flow.imitation.demonstration): frames rendered after the flight, in
executor workers, are the frames the flight would have rendered itself, and the flight is the same."""

from __future__ import annotations

import numpy as np
import pytest

from tubenerf_flow.control.tube import TubeConfig, design_tube
from tubenerf_flow.flow.executors import LocalExecutor
from tubenerf_flow.imitation.demonstration import fly_demonstration
from tubenerf_flow.imitation.world_sim import WorldSpec, demo_log, fly_expert, open_world, task_reference

STEPS = 12


@pytest.fixture(scope="module")
def design():
    return design_tube(TubeConfig(mc_trajectories=500, mc_steps=60, seed=0))


def _interleaved(design, spec: WorldSpec, per_step: int):
    """The former flight: each mapping frame rendered inside the control loop."""
    x_des = task_reference(design, "lemniscate", steps=STEPS)
    with open_world(spec) as sim:
        r = fly_expert(sim, design, x_des, STEPS, np.random.default_rng(0), 0.05, None, per_step)
    return demo_log(r, spec, {}, 90)


@pytest.mark.parametrize("per_step, workers", [(1, 1), (3, 2)])
def test_frames_rendered_after_the_flight_are_those_it_rendered_before(design, per_step, workers):
    spec = WorldSpec(map_width=96)
    before = _interleaved(design, spec, per_step)
    # spawned: a fork server would preload all that pytest's process has imported for other tests
    # (cvxpy, Rerun, pycolmap…): 22 CPU-s against 14 for this test; a stage process imports what it uses
    after = fly_demonstration(design, spec, "lemniscate", STEPS, 0, 0.05, 0.0, per_step, 90,
                              LocalExecutor(workers, start="spawn") if workers > 1 else None)
    assert after.n_images == before.n_images == (STEPS - 1) * per_step + 1  # none after the last step's pose
    assert after.images_jpeg == before.images_jpeg
    np.testing.assert_array_equal(after.image_t_s, before.image_t_s)
    for name in ("x_true", "x_hat", "u", "o_bar", "gt_T_IB"):
        np.testing.assert_array_equal(getattr(after, name), getattr(before, name))

