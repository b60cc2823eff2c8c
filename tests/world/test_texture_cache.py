"""The room's textures kept in the user's cache (tubenerf_flow/world/texture_cache.py): a room read
from the cache renders the same bytes as one generated, a damaged or unusable cache only costs time,
and the cache keeps a bounded number of rooms."""

from __future__ import annotations

import os
import subprocess

import numpy as np
import pybullet as p
import pytest

import tubenerf_flow.world.scene as scene_module
from tubenerf_flow.frames import T_IB, camera_extrinsic
from tubenerf_flow.world import texture_cache
from tubenerf_flow.world.renderer import default_camera, render
from tubenerf_flow.world.scene import SceneConfig, build_scene

SMALL = dict(texture_near_px=64, texture_far_px=64, texture_ceiling_px=32)
POSE = np.array([-4.0, 1.0, 1.2, 0, 0, 0, 0.1, -0.1])


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("TUBENERF_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache" / "textures"


def _image(config: SceneConfig) -> bytes:
    cid = p.connect(p.DIRECT)
    try:
        build_scene(cid, config)
        return render(cid, default_camera().scaled(128, 96), T_IB(POSE) @ camera_extrinsic(45.0)).tobytes()
    finally:
        p.disconnect(cid)


def _generated(monkeypatch) -> list[int]:
    """Counts the textures generated from here on."""
    made, real = [], scene_module.procedural_texture
    monkeypatch.setattr(scene_module, "procedural_texture", lambda rng, px: made.append(px) or real(rng, px))
    return made


def test_a_room_read_from_the_cache_renders_the_bytes_of_one_generated(cache, monkeypatch):
    config = SceneConfig(seed=3, **SMALL)
    made = _generated(monkeypatch)
    first = _image(config)
    (room,) = cache.iterdir()
    assert len(made) == len(list(room.glob("tex_*.bmp"))) > 100 and not room.name.startswith(".")
    made.clear()
    assert _image(config) == first and made == []  # the second opening generated nothing
    # another seed is another room; the first one's bytes do not change with it
    assert _image(SceneConfig(seed=4, **SMALL)) != first and len(list(cache.iterdir())) == 2


def test_a_damaged_file_is_generated_again_and_the_room_written_anew(cache, monkeypatch):
    config = SceneConfig(seed=3, **SMALL)
    first = _image(config)
    (room,) = cache.iterdir()
    victim = sorted(room.glob("tex_*.bmp"))[7]
    victim.write_bytes(victim.read_bytes()[:100])  # a truncated file (a disk error, a hand edit)
    made = _generated(monkeypatch)
    assert _image(config) == first and made == [64]  # only the damaged texture was made again
    assert not room.exists()  # dropped: the next opening writes it whole
    assert _image(config) == first and room.is_dir() and len(made) > 100


def test_a_cache_that_cannot_be_written_costs_only_the_time(tmp_path, monkeypatch):
    expected = _image(SceneConfig(seed=3, **SMALL))  # wherever the suite's cache is
    blocked = tmp_path / "a-file"
    blocked.write_text("")
    monkeypatch.setenv("TUBENERF_CACHE_DIR", str(blocked))  # a file where the cache folder would be
    made = _generated(monkeypatch)
    assert _image(SceneConfig(seed=3, **SMALL)) == expected and len(made) > 100
    assert blocked.read_text() == ""


def test_the_cache_keeps_the_most_recent_rooms_and_drops_what_a_dead_writer_left(cache, monkeypatch):
    monkeypatch.setattr(texture_cache, "KEEP", 2)
    dead = subprocess.Popen(["true"])
    dead.wait()
    cache.mkdir(parents=True)
    (cache / f".new-{dead.pid}-x").mkdir()  # a room killed while it was written
    (cache / f".new-{os.getpid()}-y").mkdir()  # one being written now, by a live process
    for seed in (1, 2, 3):
        _image(SceneConfig(seed=seed, **SMALL))
    rooms = sorted(e.name for e in cache.iterdir())
    assert rooms == sorted([f".new-{os.getpid()}-y", *[r for r in rooms if not r.startswith(".")]]) and len(rooms) == 3
    made = _generated(monkeypatch)
    _image(SceneConfig(seed=3, **SMALL))
    assert made == []  # the most recent room is kept
    _image(SceneConfig(seed=1, **SMALL))
    assert made != []  # the oldest was dropped
