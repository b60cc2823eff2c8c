"""The procedural scene: deterministic per seed, different across seeds, textured vs flat, layout."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from tubenerf_flow.frames import T_IB, camera_extrinsic
from tubenerf_flow.world.renderer import default_camera, render, render_with_mask
from tubenerf_flow.world.errors import WorldConfigError
from tubenerf_flow.world.scene import SceneConfig, build_scene
from tubenerf_flow.world.textures import HI, LO, procedural_texture

SMALL = dict(texture_near_px=64, texture_far_px=64, texture_ceiling_px=32)
"""Small textures keep the rebuilds fast; the code path is the default one."""
POSES = [np.array([-4.0, 1.0, 1.2, 0, 0, 0, 0.1, -0.1]), np.array([2.0, -2.0, 2.5, 0, 0, 0, -0.3, 0.2])]


def _images(config: SceneConfig, width: int = 128, height: int = 96) -> list[np.ndarray]:
    cid = p.connect(p.DIRECT)
    try:
        build_scene(cid, config)
        cam = default_camera().scaled(width, height)
        return [render(cid, cam, T_IB(x) @ camera_extrinsic(45.0)) for x in POSES]
    finally:
        p.disconnect(cid)


def test_same_seed_gives_the_same_bytes_and_another_seed_does_not():
    a = _images(SceneConfig(seed=3, **SMALL))
    b = _images(SceneConfig(seed=3, **SMALL))
    c = _images(SceneConfig(seed=4, **SMALL))
    for ia, ib, ic in zip(a, b, c):
        assert ia.tobytes() == ib.tobytes()
        assert np.mean(np.abs(ia.astype(int) - ic.astype(int))) > 20


def test_texture_is_deterministic_bounded_and_rich():
    t1 = procedural_texture(np.random.default_rng([5, 1, 0]), 128)
    t2 = procedural_texture(np.random.default_rng([5, 1, 0]), 128)
    t3 = procedural_texture(np.random.default_rng([5, 1, 1]), 128)
    assert t1.tobytes() == t2.tobytes() and t1.tobytes() != t3.tobytes()
    assert t1.min() >= LO and t1.max() <= HI
    gray = t1.astype(float).mean(-1)
    # texture at every scale: strong gradients and many distinct local patches
    assert np.mean(np.abs(np.diff(gray, axis=1))) > 5.0
    assert len(np.unique(t1.reshape(-1, 3), axis=0)) > 3000


def _gradient_energy(img: np.ndarray) -> float:
    g = img.astype(float).mean(-1)
    return float(np.mean(np.diff(g, axis=0) ** 2) + np.mean(np.diff(g, axis=1) ** 2))


def test_textureless_scene_has_the_same_geometry_and_little_gradient(scene_client):
    cid, scene = scene_client
    flat_cid = p.connect(p.DIRECT)
    try:
        flat = build_scene(flat_cid, SceneConfig(seed=0, textured=False))
        assert [o.name for o in flat.objects] == [o.name for o in scene.objects]
        assert [o.aabb_lo_m for o in flat.objects] == [o.aabb_lo_m for o in scene.objects]
        cam = default_camera().scaled(160, 120)
        for x in POSES:
            T = T_IB(x) @ camera_extrinsic(45.0)
            tex_rgb, tex_mask = render_with_mask(cid, cam, T)
            flat_rgb, flat_mask = render_with_mask(flat_cid, cam, T)
            assert np.mean(tex_mask == flat_mask) > 0.99  # same bodies in the same pixels
            assert _gradient_energy(tex_rgb) > 10 * _gradient_energy(flat_rgb)
    finally:
        p.disconnect(flat_cid)


def test_tall_objects_stay_out_of_the_flight_space(scene_client):
    _, scene = scene_client
    cfg = scene.config
    lo = np.asarray(cfg.flight_lo_m[:2]) - cfg.keepout_margin_m
    hi = np.asarray(cfg.flight_hi_m[:2]) + cfg.keepout_margin_m
    kinds = {o.name.split("_")[0] for o in scene.objects}
    assert {"floor", "wall", "ceiling", "pillar", "shelf", "box", "mat", "crate"} <= kinds
    for o in scene.objects:
        olo, ohi = np.asarray(o.aabb_lo_m), np.asarray(o.aabb_hi_m)
        if o.name.split("_")[0] in ("floor", "wall", "ceiling"):
            continue
        inside = np.all(olo[:2] < hi) and np.all(ohi[:2] > lo)
        if inside:
            assert ohi[2] <= cfg.low_object_max_m + 1e-9, o
        else:
            assert np.all(olo[:2] >= np.array([cfg.room_x_m[0], cfg.room_y_m[0]])), o
            assert np.all(ohi[:2] <= np.array([cfg.room_x_m[1], cfg.room_y_m[1]])), o


def test_scene_config_errors_quote_the_value():
    with pytest.raises(WorldConfigError, match=r"\(-4.0, 14.0\)"):
        SceneConfig(room_x_m=(-4.0, 14.0))
    with pytest.raises(WorldConfigError, match="2.5"):
        SceneConfig(room_height_m=2.5)
    with pytest.raises(WorldConfigError, match="not connected"):
        dead = p.connect(p.DIRECT)
        p.disconnect(dead)
        build_scene(dead, SceneConfig(**SMALL))
