"""Fixtures: frames of the small PyBullet room along a figure-eight, and one tiny fitted field."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import torch

from tubenerf_flow.camera import Camera
from tubenerf_flow.nerf.field import Field, scene_box
from tubenerf_flow.nerf.train import NerfConfig, fit

from .room import build_room, camera_poses, figure_eight_states, room_points

TINY = NerfConfig(voxel_m=(0.2, 0.1), steps=(150, 250), occ_cell_m=0.1, occ_every=150, batch_rays=2048,
                  train_width=None, seed=0)


@dataclass
class Flight:
    camera: Camera
    images: np.ndarray
    """(N, H, W, 3) uint8."""
    poses: np.ndarray
    """(N, 4, 4) T_IC."""
    test: np.ndarray
    """(N,) bool, held-out frames."""
    room: object

    @property
    def box(self):
        return scene_box(self.poses[:, :3, 3], room_points(), margin_m=0.1)


@pytest.fixture(scope="session")
def flight(tmp_path_factory) -> Flight:
    torch.set_num_threads(1)  # 2 threads on a shared 2-core machine oversubscribe it (OpenMP barriers)
    room = build_room(tmp_path_factory.mktemp("room_textures"))
    camera = Camera.from_fov(64, 48, 90.0)
    poses = camera_poses(figure_eight_states(40))
    images = np.stack([room.render(camera, t) for t in poses])
    test = np.arange(len(poses)) % 8 == 4
    yield Flight(camera, images, poses, test, room)
    room.close()


@pytest.fixture(scope="session")
def tiny_field(flight: Flight) -> Field:
    f = flight
    return fit(f.images[~f.test], f.poses[~f.test], f.camera, f.box, TINY)
