"""The NeRF camera against the world's at the views the augmentation will ask for: states sampled
inside the tube around the demonstration (the nerf stage's ``psnr_tube_db``, built-in world only)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tubenerf_flow.camera import Camera
from tubenerf_flow.control.tube import TubeDesign
from tubenerf_flow.frames import T_IB
from tubenerf_flow.imitation.augment import sample_tube_states
from tubenerf_flow.imitation.world_sim import WorldSpec, open_world
from tubenerf_flow.logs.demo_log import DemoLog
from tubenerf_flow.nerf.evaluate import side_by_side
from tubenerf_flow.nerf.field import Field
from tubenerf_flow.nerf.render import psnr, render


def tube_psnr(field: Field, camera: Camera, log: DemoLog, design: TubeDesign, world: dict, n_views: int, seed: int,
              png: str | Path | None = None) -> float:
    """How close the NeRF camera is to the world's at the views the augmentation will ask for (the nerf
    stage's psnr_tube_db; built-in world only): PSNR (dB) of NeRF vs world renders at ``n_views`` states
    x ~ U(x̄*_t ⊕ Z) along the demo ``log`` (``design`` its tube, ``world`` its built-in world's JSON),
    rendered by ``camera``. ``png``: the first six pairs side by side."""
    spec = WorldSpec.from_json(world)
    rng = np.random.default_rng(seed)
    steps = rng.integers(0, log.n_steps, n_views)
    xs = np.stack([sample_tube_states(rng, log.x_bar[t], design, 1)[0] for t in steps])
    poses = np.stack([T_IB(x) @ log.T_BC for x in xs])
    with open_world(spec) as sim:
        render_world = sim.renderer(spec.policy_camera())
        truth = np.stack([render_world(T) for T in poses])
    pred = render(field, poses, camera)
    if png is not None:
        side_by_side(png, truth[:6], pred[:6])
    return psnr(pred, truth)
