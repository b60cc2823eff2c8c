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

SMALL = dict(texture_near_px=16, texture_far_px=16, texture_ceiling_px=16, floor_tile_m=11.0, wall_panel_m=(11.0, 6.0),
             ceiling_tile_m=11.0, n_boxes=2, n_pillars=1, n_shelves=0, n_mats=1, n_low_crates=1)
"""A room of 21 bodies with the smallest textures (a texture costs 4 ms whatever its size): the default code path."""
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


def test_a_room_read_from_the_cache_renders_the_bytes_of_one_generated_and_a_damaged_file_is_made_again(cache, monkeypatch):
    config = SceneConfig(seed=3, **SMALL)
    made = _generated(monkeypatch)
    first = _image(config)
    (room,) = cache.iterdir()
    assert len(made) == len(list(room.glob("tex_*.bmp"))) > 10 and not room.name.startswith(".")
    made.clear()
    assert _image(config) == first and made == []  # the second opening generated nothing
    victim = sorted(room.glob("tex_*.bmp"))[7]
    victim.write_bytes(victim.read_bytes()[:100])  # a truncated file (a disk error, a hand edit)
    assert _image(config) == first and made == [16]  # only the damaged texture was made again
    assert not room.exists()  # dropped: the next opening writes the room whole
    assert _image(config) == first and room.is_dir() and len(made) > 10


def test_a_cache_that_cannot_be_written_costs_only_the_time(tmp_path, monkeypatch):
    expected = _image(SceneConfig(seed=3, **SMALL))  # wherever the suite's cache is
    blocked = tmp_path / "a-file"
    blocked.write_text("")
    monkeypatch.setenv("TUBENERF_CACHE_DIR", str(blocked))  # a file where the cache folder would be
    made = _generated(monkeypatch)
    assert _image(SceneConfig(seed=3, **SMALL)) == expected and len(made) > 10
    assert blocked.read_text() == ""


def test_the_cache_keeps_the_most_recent_rooms_and_drops_what_a_dead_writer_left(cache, monkeypatch):
    monkeypatch.setattr(texture_cache, "KEEP", 1)
    dead = subprocess.Popen(["true"])
    dead.wait()
    cache.mkdir(parents=True)
    (cache / f".new-{dead.pid}-x").mkdir()  # a room killed while it was written
    (cache / f".new-{os.getpid()}-y").mkdir()  # one being written now, by a live process
    first = _image(SceneConfig(seed=1, **SMALL))
    second = _image(SceneConfig(seed=2, **SMALL))  # another seed is another room, with other bytes
    rooms = sorted(e.name for e in cache.iterdir())
    assert first != second and len(rooms) == 2 and rooms[0] == f".new-{os.getpid()}-y", rooms
    made = _generated(monkeypatch)
    _image(SceneConfig(seed=2, **SMALL))
    assert made == []  # the most recent room is kept
    assert _image(SceneConfig(seed=1, **SMALL)) == first and made != []  # the older one was dropped
