"""The office room: built from pybullet_data, plainer than the glyph room, deterministic per seed; the
glyph room's WorldSpec JSON unchanged by the new ``scene`` field."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from tubenerf_flow.frames import T_IB, camera_extrinsic
from tubenerf_flow.imitation.world_sim import WorldSpec
from tubenerf_flow.world.errors import WorldConfigError
from tubenerf_flow.world.office import OfficeConfig, build_office
from tubenerf_flow.world.renderer import default_camera, render

POSES = [np.array([-4.0, 1.0, 1.2, 0, 0, 0, 0.1, -0.1]), np.array([2.0, -2.0, 2.5, 0, 0, 0, -0.3, 0.2])]
"""Inside the flight space, yaw 0 (the demonstration's heading), as in test_scene.py."""


def _views(client: int) -> list[np.ndarray]:
    cam = default_camera().scaled(160, 120)
    return [render(client, cam, T_IB(x) @ camera_extrinsic(45.0)) for x in POSES]


def _office(seed: int):
    cid = p.connect(p.DIRECT)
    try:
        scene = build_office(cid, OfficeConfig(seed=seed))
        return scene, _views(cid)
    finally:
        p.disconnect(cid)


def _low_gradient_fraction(img: np.ndarray, level: float = 2.0) -> float:
    """Share of pixels whose grey value differs by less than ``level`` from both the right and lower neighbour."""
    g = img.astype(float).mean(-1)
    return float(np.mean((np.abs(np.diff(g, axis=0))[:, :-1] < level) & (np.abs(np.diff(g, axis=1))[:-1] < level)))


@pytest.fixture(scope="module")
def office_seed0():
    return _office(0)


def test_office_is_furnished_from_pybullet_data_and_leaves_the_flight_space_free(office_seed0):
    scene, _ = office_seed0
    kinds = {o.name.split("_")[0] for o in scene.objects}
    assert {"floor", "wall", "ceiling", "door", "whiteboard", "picture", "desk", "side", "shelf", "cabinet", "cube",
            "rug"} <= kinds
    b = scene.config
    lo = np.asarray(b.flight_lo_m[:2]) - b.keepout_margin_m
    hi = np.asarray(b.flight_hi_m[:2]) + b.keepout_margin_m
    for o in scene.objects:
        olo, ohi = np.asarray(o.aabb_lo_m), np.asarray(o.aabb_hi_m)
        assert np.all(olo[:2] >= np.array([b.room_x_m[0], b.room_y_m[0]]) - 1e-6), o
        assert np.all(ohi[:2] <= np.array([b.room_x_m[1], b.room_y_m[1]]) + 1e-6), o
        assert ohi[2] <= b.room_height_m + 1e-6, o
        if o.name.split("_")[0] not in ("floor", "wall", "ceiling", "light") and np.all(olo[:2] < hi) and np.all(ohi[:2] > lo):
            assert ohi[2] <= b.low_object_max_m, o  # only the rugs lie under the flight space


def test_office_views_are_mostly_plain_where_the_glyph_rooms_are_not(office_seed0, scene_client):
    _, office = office_seed0
    glyphs = _views(scene_client[0])
    for o, g in zip(office, glyphs):
        assert np.mean(o >= 254) < 0.01  # inside a closed room: no white background
        # measured: 0.39 to 0.44 of the office's pixels are flat, 0.02 to 0.03 of the glyph room's
        assert _low_gradient_fraction(o) > 0.3
        assert _low_gradient_fraction(o) > 5 * _low_gradient_fraction(g)


def test_office_is_the_same_bytes_for_a_seed_and_another_room_for_another(office_seed0):
    scene, a = office_seed0
    again, b = _office(0)
    other, c = _office(1)
    assert [o.name for o in again.objects] == [o.name for o in scene.objects]
    assert [o.aabb_lo_m for o in again.objects] == [o.aabb_lo_m for o in scene.objects]
    assert all(x.tobytes() == y.tobytes() for x, y in zip(a, b))
    assert any(np.mean(np.abs(x.astype(int) - y.astype(int))) > 10 for x, y in zip(a, c))


def test_the_glyph_rooms_spec_json_is_unchanged_and_the_office_names_itself():
    # the JSON every demo artifact of the glyph room holds (meta["world"]), as before the scene field
    assert WorldSpec().to_json() == {"scene_seed": 0, "textured": True, "hfov_deg": 90.0, "k1": -0.05,
                                     "tilt_deg": 45.0, "map_width": 640, "policy_width": 128}
    office = WorldSpec(scene="office", scene_seed=2)
    assert office.to_json()["scene"] == "office"
    assert WorldSpec.from_json(office.to_json()) == office
    assert WorldSpec.from_json(WorldSpec().to_json()).scene == "glyphs"
    with pytest.raises(WorldConfigError, match="'attic'"):
        WorldSpec(scene="attic")
    with pytest.raises(WorldConfigError, match="textured=False"):
        WorldSpec(scene="office", textured=False)
    with pytest.raises(WorldConfigError, match=r"n_desks must be >= 0, got -1"):
        OfficeConfig(n_desks=-1)
