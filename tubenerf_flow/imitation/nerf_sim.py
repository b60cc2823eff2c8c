"""The NeRF-camera simulator (the paper's numerical study: PyBullet dynamics, images from the NeRF)::

    x_{t+1} = f(x_t, u_t) + w_t              PyBullet multirotor, w_t the wind force (N)
    I_t     = NeRF(T_IB(x_t) · T_BC)          at the policy resolution, COLMAP intrinsics scaled
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
import pybullet as p

from tubenerf_flow.camera import Camera
from tubenerf_flow.control.errors import InfeasibleMPCError
from tubenerf_flow.control.tube import TubeDesign
from tubenerf_flow.frames import NX
from tubenerf_flow.imitation.methods import ImitationError
from tubenerf_flow.nerf.field import Field
from tubenerf_flow.nerf.render import render
from tubenerf_flow.world.multirotor import World
from tubenerf_flow.world.params import MultirotorParams
from tubenerf_flow.world.rollout import Controller, Rollout, fly


@dataclass
class NerfCameraSim:
    """PyBullet multirotor dynamics with the onboard camera rendered by a NeRF.

    Built by :func:`open_nerf_sim`, which owns the PyBullet client. ``camera`` is the policy-size
    camera (the NeRF's COLMAP intrinsics scaled to the training set's images).
    """

    field: Field
    camera: Camera
    """Intrinsics of the rendered images (policy resolution)."""
    T_BC: np.ndarray
    """(4, 4) camera extrinsic used for every image."""
    client: int
    """The PyBullet DIRECT client id holding the vehicle (no scene: the NeRF is the scene)."""
    world: World
    supersample: int = 1
    """Render at this multiple of the policy resolution and area-average down."""

    def render(self, T_IC: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 NeRF image from camera pose T_IC (4, 4) (OpenCV, robot world frame)."""
        return self.render_batch(np.asarray(T_IC)[None])[0]

    def render_batch(self, T_ICs: np.ndarray) -> np.ndarray:
        """(B, H, W, 3) uint8 NeRF images from poses T_ICs (B, 4, 4)."""
        return render(self.field, T_ICs, self.camera, supersample=self.supersample)

    def fly(self, controller: Controller, x_des: np.ndarray, steps: int, rng: np.random.Generator,
            design: TubeDesign, noise_scale: float = 1.0, wind_force_n: np.ndarray | None = None) -> Rollout:
        """Fly ``controller`` along x_des (≥ steps + 1, 8) with NeRF images at every step.

        The episode ends when the state leaves X (``design.x``) or the expert's QP is infeasible
        (both recorded in the Rollout's ``violation``).
        """
        return fly(self.world, controller, x_des, steps, rng, noise_scale=noise_scale, wind_force_n=wind_force_n,
                   render_fn=self.render, T_BC=self.T_BC, state_lo=design.x.lo, state_hi=design.x.hi,
                   stop_on=(InfeasibleMPCError,), camera=self.camera)


@contextlib.contextmanager
def open_nerf_sim(field: Field, camera: Camera, T_BC: np.ndarray, image_hw: tuple[int, int],
                  params: MultirotorParams = MultirotorParams(), supersample: int = 1) -> Iterator[NerfCameraSim]:
    """A :class:`NerfCameraSim` rendering (H, W) = ``image_hw`` images with ``camera`` (any
    resolution, e.g. COLMAP's, scaled here); the PyBullet client is disconnected on exit."""
    h, w = (int(v) for v in image_hw)
    if h < 1 or w < 1 or supersample < 1:
        raise ImitationError(f"image_hw {image_hw!r} and supersample {supersample!r} must be positive")
    client = p.connect(p.DIRECT)
    try:
        world = World(params, client)
        yield NerfCameraSim(field, camera.scaled(w, h), np.asarray(T_BC, dtype=float), client, world, supersample)
    finally:
        p.disconnect(physicsClientId=client)


def load_field(folder: str | Path, device: str) -> Field:
    """The NeRF in a nerf artifact folder, on ``device`` (inference only)."""
    from tubenerf_flow.nerf.io import load

    field = load(folder, device)
    field.requires_grad_(False)
    return field


def reference_from_windows(x_des_windows: np.ndarray) -> np.ndarray:
    """The task reference (T+N+1, 8) behind the demonstration's windows X^des_t (T, N+1, 8).

    Window t is x_des[t : t+N+1] of a reference whose last state is held (``extend_reference``),
    so the reference is the windows' first points, then the last window's tail, then its end held
    once more. An :class:`Expert` on it acts for t = 0 … T-1, like the demonstrator.
    """
    w = np.asarray(x_des_windows, dtype=float)
    if w.ndim != 3 or w.shape[2] != NX or len(w) < 1:
        raise ImitationError(f"x_des windows must be (T, N+1, {NX}), got {w.shape}")
    return np.concatenate([w[:, 0], w[-1, 1:], w[-1, -1:]])
