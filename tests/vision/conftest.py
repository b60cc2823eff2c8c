"""Fixtures for the vision tests: a tiny textured PyBullet scene seen along a smooth arc.

The scene code lives in ``benchmarks/textured_scene.py`` (shared with ``benchmarks/colmap.py``)
and is loaded from its file, so the tests need no package for ``benchmarks``.
"""

from __future__ import annotations

import importlib.util
import sys
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from tubenerf_flow.camera import Camera

SCENE_FILE = Path(__file__).resolve().parents[2] / "benchmarks" / "textured_scene.py"
TRUE_CAMERA = Camera(320, 240, 260.0, 260.0, 160.0, 120.0)
N_FRAMES = 24


def _load_scene_module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("textured_scene", SCENE_FILE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("textured_scene", module)
    spec.loader.exec_module(module)
    return module


@dataclass(frozen=True)
class Frames:
    images: list[np.ndarray]
    """(H, W, 3) uint8 RGB each."""
    T_wc: np.ndarray
    """True camera-to-world poses (N, 4, 4), OpenCV axes."""
    camera: Camera


@pytest.fixture(scope="session")
def scene() -> ModuleType:
    return _load_scene_module()


@pytest.fixture(scope="session")
def textured_frames(scene: ModuleType, tmp_path_factory: pytest.TempPathFactory) -> Frames:
    images, poses = scene.render_arc(N_FRAMES, TRUE_CAMERA, scene.SceneSpec(textured=True, seed=3),
                                     tmp_path_factory.mktemp("textures"))
    return Frames(images, poses, TRUE_CAMERA)


@pytest.fixture(scope="session")
def flat_frames(scene: ModuleType, tmp_path_factory: pytest.TempPathFactory) -> Frames:
    images, poses = scene.render_arc(10, TRUE_CAMERA, scene.SceneSpec(textured=False, seed=3),
                                     tmp_path_factory.mktemp("flat"))
    return Frames(images, poses, TRUE_CAMERA)
