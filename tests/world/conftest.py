"""Shared fixtures: one PyBullet client with the default textured scene, built once."""

from __future__ import annotations

import pybullet as p
import pytest

from tubenerf_flow.world.scene import SceneConfig, build_scene


@pytest.fixture(scope="session")
def scene_client():
    """(client id, Scene) of the default scene (seed 0); tests that add bodies remove them."""
    cid = p.connect(p.DIRECT)
    scene = build_scene(cid, SceneConfig(seed=0))
    yield cid, scene
    p.disconnect(cid)


@pytest.fixture()
def client():
    """A fresh, empty DIRECT client."""
    cid = p.connect(p.DIRECT)
    yield cid
    p.disconnect(cid)
