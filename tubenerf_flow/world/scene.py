"""A procedural indoor scene, generated from a seed: floor, walls, ceiling and objects.

The flight space is a box of x ∈ [-6.2, 6.2], y ∈ [-5, 5], z ∈ [0.3, 4.5] m (the expert's X); the camera looks
along body +x (yaw 0), 45° down, with a 90° horizontal field of view, tilting with roll and
pitch. The room is therefore closed (floor, four walls, ceiling) and reaches well beyond the
flight space, furthest ahead (+x), so that every view from inside the tube sees scene and never
PyBullet's white background. Tall objects (boxes, pillars, shelves) stand in the ring between
the flight space (plus a margin) and the walls; only flat mats and low crates lie under the
flight space.

Every surface is a mesh quad with explicit texture coordinates and its own texture
(:func:`tubenerf_flow.world.textures.procedural_texture`), written as a BMP file that ``p.loadTexture``
loads; the files are kept in the user's cache for the next opening of the same room
(:mod:`tubenerf_flow.world.texture_cache`). Surfaces seen from close range (the floor
near the flight space, the objects) get finer textures. ``textured=False`` builds the same
geometry with flat colours. Geometry, textures and colours draw from separate generators seeded
by ``(seed, stream, index)``, so the two modes share the geometry exactly and one seed always
gives the same bytes.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet as p

from tubenerf_flow.world import textures
from tubenerf_flow.world.errors import WorldConfigError
from tubenerf_flow.world.texture_cache import Textures, room_key, room_textures
from tubenerf_flow.world.textures import flat_colour, procedural_texture

# generator streams: (seed, stream, index)
_GEOMETRY, _TEXTURE, _COLOUR = 0, 1, 2


@dataclass(frozen=True)
class SceneConfig:
    """The procedural room and its contents."""

    seed: int = 0
    """Seed of the whole scene: geometry, textures and colours."""
    textured: bool = True
    """False: same geometry with flat colours (a scene that structure-from-motion must fail on)."""
    room_x_m: tuple[float, float] = (-8.0, 14.0)
    """Room extent along x (m); the camera looks towards +x, so the room reaches further there."""
    room_y_m: tuple[float, float] = (-9.0, 9.0)
    """Room extent along y (m)."""
    room_height_m: float = 6.0
    """Height of the walls and of the ceiling (m)."""
    ceiling: bool = True
    """Close the room with a ceiling (False lets views that look up see the white background)."""
    flight_lo_m: tuple[float, float, float] = (-6.2, -5.0, 0.3)
    """Lower corner of the flight space (m): no object taller than ``low_object_max_m`` inside
    its footprint grown by ``keepout_margin_m``."""
    flight_hi_m: tuple[float, float, float] = (6.2, 5.0, 4.5)
    """Upper corner of the flight space (m); the default is the expert's X
    (``control.tube.TubeConfig.flight_lo_m``/``flight_hi_m``)."""
    keepout_margin_m: float = 0.7
    """Horizontal clearance between the flight space and any tall object (m)."""
    low_object_max_m: float = 0.15
    """Height of the tallest object allowed under the flight space (m); below flight_lo_m z."""
    floor_tile_m: float = 2.0
    """Side of a floor tile (m); each tile has its own texture."""
    wall_panel_m: tuple[float, float] = (4.0, 3.0)
    """Width and height of a wall panel (m)."""
    ceiling_tile_m: float = 4.0
    """Side of a ceiling tile (m)."""
    texture_near_px: int = 512
    """Texture size of surfaces seen from close range (floor near the flight space, objects)."""
    texture_far_px: int = 256
    """Texture size of the outer floor and of the walls."""
    texture_ceiling_px: int = 128
    """Texture size of ceiling tiles."""
    near_floor_pad_m: tuple[float, float, float] = (2.0, 5.0, 2.0)
    """Floor tiles within (behind, ahead, sideways) of the flight footprint get near textures."""
    n_boxes: int = 10
    """Boxes and crates in the outer ring."""
    n_pillars: int = 6
    """Floor-to-ceiling cylindrical pillars in the outer ring."""
    n_shelves: int = 4
    """Shelving units (side panels, boards, items) in the outer ring."""
    n_mats: int = 6
    """Flat mats on the floor under the flight space."""
    n_low_crates: int = 4
    """Low crates (at most ``low_object_max_m`` tall) under the flight space."""

    def __post_init__(self) -> None:
        (x0, x1), (y0, y1) = self.room_x_m, self.room_y_m
        lo, hi = np.asarray(self.flight_lo_m, float), np.asarray(self.flight_hi_m, float)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(lo >= hi):
            raise WorldConfigError(f"SceneConfig needs flight_lo_m < flight_hi_m per axis, got "
                                   f"{self.flight_lo_m!r} and {self.flight_hi_m!r}")
        m = self.keepout_margin_m + 1.0
        if not (x0 < lo[0] - m and x1 > hi[0] + m and y0 < lo[1] - m and y1 > hi[1] + m):
            raise WorldConfigError(
                f"SceneConfig: the room x {self.room_x_m!r}, y {self.room_y_m!r} must contain the flight "
                f"space {self.flight_lo_m!r}..{self.flight_hi_m!r} with keepout_margin_m + 1 m to spare")
        if self.room_height_m <= hi[2] + 0.5:
            raise WorldConfigError(f"SceneConfig.room_height_m ({self.room_height_m!r}) must exceed the flight "
                                   f"space top ({hi[2]!r}) by 0.5 m")
        if not (0.0 < self.low_object_max_m < lo[2]):
            raise WorldConfigError(f"SceneConfig.low_object_max_m ({self.low_object_max_m!r}) must be in "
                                   f"(0, flight_lo_m z = {lo[2]!r})")
        for name in ("floor_tile_m", "ceiling_tile_m", "keepout_margin_m"):
            if not getattr(self, name) > 0:
                raise WorldConfigError(f"SceneConfig.{name} must be positive, got {getattr(self, name)!r}")
        if min(self.wall_panel_m) <= 0:
            raise WorldConfigError(f"SceneConfig.wall_panel_m must be positive, got {self.wall_panel_m!r}")
        for name in ("texture_near_px", "texture_far_px", "texture_ceiling_px"):
            v = getattr(self, name)
            if not (16 <= v <= 2048):
                raise WorldConfigError(f"SceneConfig.{name} must be in [16, 2048] pixels, got {v!r}")
        for name in ("n_boxes", "n_pillars", "n_shelves", "n_mats", "n_low_crates"):
            if getattr(self, name) < 0:
                raise WorldConfigError(f"SceneConfig.{name} must be >= 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class SceneObject:
    """One body of the scene, for inspection and logging."""

    name: str
    """Kind and index, e.g. ``floor_3_4``, ``pillar_2``, ``shelf_1_board_2``."""
    body_id: int
    """PyBullet body id in the scene's client."""
    aabb_lo_m: tuple[float, float, float]
    """World-frame lower corner of its bounding box (m)."""
    aabb_hi_m: tuple[float, float, float]
    """World-frame upper corner of its bounding box (m)."""


@dataclass
class Scene:
    """A built scene: its bodies live in ``client`` until :meth:`remove`."""

    config: SceneConfig
    client: int
    objects: list[SceneObject] = field(default_factory=list)

    @property
    def body_ids(self) -> list[int]:
        return [o.body_id for o in self.objects]

    def remove(self) -> None:
        """Remove every body of the scene from its client."""
        for o in self.objects:
            p.removeBody(o.body_id, physicsClientId=self.client)
        self.objects.clear()


# --- meshes ---------------------------------------------------------------------------------
@dataclass
class _Mesh:
    """Triangle mesh with per-vertex uv and normal, in body coordinates."""

    vertices: list = field(default_factory=list)
    uvs: list = field(default_factory=list)
    normals: list = field(default_factory=list)
    indices: list = field(default_factory=list)

    def quad(self, origin: np.ndarray, edge_u: np.ndarray, edge_v: np.ndarray,
             uv_rect: tuple[float, float, float, float] = (0.0, 0.0, 1.0, 1.0)) -> None:
        """Add the rectangle origin + s edge_u + t edge_v, s, t ∈ [0, 1], facing edge_u × edge_v."""
        o, a, b = (np.asarray(v, dtype=float) for v in (origin, edge_u, edge_v))
        n = np.cross(a, b)
        n = n / np.linalg.norm(n)
        u0, v0, u1, v1 = uv_rect
        k = len(self.vertices)
        self.vertices += [o.tolist(), (o + a).tolist(), (o + a + b).tolist(), (o + b).tolist()]
        self.uvs += [[u0, v0], [u1, v0], [u1, v1], [u0, v1]]
        self.normals += [n.tolist()] * 4
        self.indices += [k, k + 1, k + 2, k, k + 2, k + 3]


def _atlas_cell(i: int, cols: int = 3, rows: int = 2) -> tuple[float, float, float, float]:
    """uv rectangle of cell i of a cols × rows texture atlas."""
    c, r = i % cols, (i // cols) % rows
    return (c / cols, r / rows, (c + 1) / cols, (r + 1) / rows)


def _box_mesh(half_m: np.ndarray, bottom: bool = False) -> _Mesh:
    """A box centred at the origin, faces outward, each face on its own atlas cell."""
    hx, hy, hz = (float(v) for v in half_m)
    m = _Mesh()
    faces = [  # origin, edge_u, edge_v with edge_u × edge_v pointing outward
        ((hx, -hy, -hz), (0, 2 * hy, 0), (0, 0, 2 * hz)),    # +x
        ((-hx, hy, -hz), (0, -2 * hy, 0), (0, 0, 2 * hz)),   # -x
        ((hx, hy, -hz), (-2 * hx, 0, 0), (0, 0, 2 * hz)),    # +y
        ((-hx, -hy, -hz), (2 * hx, 0, 0), (0, 0, 2 * hz)),   # -y
        ((-hx, -hy, hz), (2 * hx, 0, 0), (0, 2 * hy, 0)),    # +z
    ]
    if bottom:
        faces.append(((-hx, hy, -hz), (2 * hx, 0, 0), (0, -2 * hy, 0)))
    for i, (o, a, b) in enumerate(faces):
        m.quad(np.array(o), np.array(a), np.array(b), _atlas_cell(i))
    return m


def _cylinder_mesh(radius_m: float, height_m: float, segments: int = 20) -> _Mesh:
    """A vertical cylinder from z = 0 to height_m with a top cap; the side wraps the texture
    (the top band of the texture is left for the cap)."""
    m = _Mesh()
    ang = np.linspace(0.0, 2 * np.pi, segments + 1)
    for i in range(segments):
        p0 = np.array([radius_m * np.cos(ang[i]), radius_m * np.sin(ang[i]), 0.0])
        p1 = np.array([radius_m * np.cos(ang[i + 1]), radius_m * np.sin(ang[i + 1]), 0.0])
        m.quad(p0, p1 - p0, np.array([0.0, 0.0, height_m]), (i / segments, 0.0, (i + 1) / segments, 0.85))
    top = np.array([0.0, 0.0, height_m])
    k = len(m.vertices)
    m.vertices.append(top.tolist())
    m.uvs.append([0.5, 0.925])
    m.normals.append([0.0, 0.0, 1.0])
    for i in range(segments):
        m.vertices.append([radius_m * np.cos(ang[i]), radius_m * np.sin(ang[i]), height_m])
        m.uvs.append([0.5 + 0.45 * np.cos(ang[i]), 0.925 + 0.07 * np.sin(ang[i])])
        m.normals.append([0.0, 0.0, 1.0])
    for i in range(segments):
        m.indices += [k, k + 1 + i, k + 1 + (i + 1) % segments]
    return m


# --- builder --------------------------------------------------------------------------------
class _Builder:
    """Creates bodies one by one, each with its own texture (or flat colour)."""

    def __init__(self, client: int, config: SceneConfig, textures: Textures | None):
        self.client, self.config, self.textures = client, config, textures
        self.scene = Scene(config, client)
        self.count = 0

    def add(self, name: str, mesh: _Mesh, position: np.ndarray, yaw_rad: float, texture_px: int) -> None:
        cid, i = self.client, self.count
        self.count += 1
        vs = p.createVisualShape(p.GEOM_MESH, vertices=mesh.vertices, indices=mesh.indices, uvs=mesh.uvs,
                                 normals=mesh.normals, rgbaColor=[1, 1, 1, 1], specularColor=[0, 0, 0],
                                 physicsClientId=cid)
        quat = p.getQuaternionFromEuler([0.0, 0.0, yaw_rad])
        body = p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=vs,
                                 basePosition=list(map(float, position)), baseOrientation=quat,
                                 physicsClientId=cid)
        seed = self.config.seed
        if self.config.textured:
            path = self.textures.file(i, texture_px, lambda: procedural_texture(
                np.random.default_rng([seed, _TEXTURE, i]), texture_px))
            tid = p.loadTexture(str(path), physicsClientId=cid)
            p.changeVisualShape(body, -1, textureUniqueId=tid, physicsClientId=cid)
        else:
            rgb = flat_colour(np.random.default_rng([seed, _COLOUR, i]))
            p.changeVisualShape(body, -1, rgbaColor=[*rgb, 1.0], physicsClientId=cid)
        v = np.asarray(mesh.vertices)
        c, s = np.cos(yaw_rad), np.sin(yaw_rad)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        w = v @ rot.T + np.asarray(position, dtype=float)
        self.scene.objects.append(SceneObject(name, body, tuple(w.min(0)), tuple(w.max(0))))


def _room(b: _Builder) -> None:
    cfg = b.config
    (x0, x1), (y0, y1), h = cfg.room_x_m, cfg.room_y_m, cfg.room_height_m
    lo, hi = np.asarray(cfg.flight_lo_m), np.asarray(cfg.flight_hi_m)
    back, ahead, side = cfg.near_floor_pad_m
    near = (lo[0] - back, hi[0] + ahead, lo[1] - side, hi[1] + side)
    xs = np.append(np.arange(x0, x1, cfg.floor_tile_m), x1)
    ys = np.append(np.arange(y0, y1, cfg.floor_tile_m), y1)
    for i in range(len(xs) - 1):
        for j in range(len(ys) - 1):
            if xs[i + 1] - xs[i] < 1e-6 or ys[j + 1] - ys[j] < 1e-6:
                continue
            m = _Mesh()
            m.quad(np.zeros(3), np.array([xs[i + 1] - xs[i], 0, 0]), np.array([0, ys[j + 1] - ys[j], 0]))
            is_near = xs[i + 1] > near[0] and xs[i] < near[1] and ys[j + 1] > near[2] and ys[j] < near[3]
            b.add(f"floor_{i}_{j}", m, np.array([xs[i], ys[j], 0.0]), 0.0,
                  cfg.texture_near_px if is_near else cfg.texture_far_px)
    pw, ph = cfg.wall_panel_m
    zs = np.append(np.arange(0.0, h, ph), h)
    walls = [  # start corner, direction along the wall (inside on the left), length
        ("wall_xpos", np.array([x1, y0, 0.0]), np.array([0.0, 1.0, 0.0]), y1 - y0),
        ("wall_ypos", np.array([x1, y1, 0.0]), np.array([-1.0, 0.0, 0.0]), x1 - x0),
        ("wall_xneg", np.array([x0, y1, 0.0]), np.array([0.0, -1.0, 0.0]), y1 - y0),
        ("wall_yneg", np.array([x0, y0, 0.0]), np.array([1.0, 0.0, 0.0]), x1 - x0),
    ]
    for name, start, d, length in walls:
        ss = np.append(np.arange(0.0, length, pw), length)
        for i in range(len(ss) - 1):
            for k in range(len(zs) - 1):
                if ss[i + 1] - ss[i] < 1e-6 or zs[k + 1] - zs[k] < 1e-6:
                    continue
                m = _Mesh()
                # facing inward: edge_u up, edge_v along d gives the normal z × d, inside the room
                m.quad(np.zeros(3), np.array([0.0, 0.0, zs[k + 1] - zs[k]]), d * (ss[i + 1] - ss[i]))
                b.add(f"{name}_{i}_{k}", m, start + d * ss[i] + np.array([0.0, 0.0, zs[k]]), 0.0,
                      cfg.texture_far_px)
    if cfg.ceiling:
        xs = np.append(np.arange(x0, x1, cfg.ceiling_tile_m), x1)
        ys = np.append(np.arange(y0, y1, cfg.ceiling_tile_m), y1)
        for i in range(len(xs) - 1):
            for j in range(len(ys) - 1):
                if xs[i + 1] - xs[i] < 1e-6 or ys[j + 1] - ys[j] < 1e-6:
                    continue
                m = _Mesh()  # facing down: edge_u along y, edge_v along x
                m.quad(np.zeros(3), np.array([0, ys[j + 1] - ys[j], 0]), np.array([xs[i + 1] - xs[i], 0, 0]))
                b.add(f"ceiling_{i}_{j}", m, np.array([xs[i], ys[j], h]), 0.0, cfg.texture_ceiling_px)


def _overlaps(lo: np.ndarray, hi: np.ndarray, placed: list[tuple[np.ndarray, np.ndarray]], gap_m: float) -> bool:
    return any(np.all(lo < h2 + gap_m) and np.all(hi > l2 - gap_m) for l2, h2 in placed)


def _place_ring(rng: np.random.Generator, cfg: SceneConfig, half_xy: np.ndarray,
                placed: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray | None:
    """A footprint centre (2,) in the ring between the keepout and the walls, or None."""
    (x0, x1), (y0, y1) = cfg.room_x_m, cfg.room_y_m
    klo = np.asarray(cfg.flight_lo_m[:2]) - cfg.keepout_margin_m
    khi = np.asarray(cfg.flight_hi_m[:2]) + cfg.keepout_margin_m
    wall_gap = 0.3
    for _ in range(200):
        c = rng.uniform([x0 + wall_gap + half_xy[0], y0 + wall_gap + half_xy[1]],
                        [x1 - wall_gap - half_xy[0], y1 - wall_gap - half_xy[1]])
        lo, hi = c - half_xy, c + half_xy
        if np.all(lo < khi) and np.all(hi > klo):
            continue  # intrudes on the flight space
        if _overlaps(lo, hi, placed, 0.3):
            continue
        placed.append((lo, hi))
        return c
    return None


def _place_under(rng: np.random.Generator, cfg: SceneConfig, half_xy: np.ndarray,
                 placed: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray | None:
    """A footprint centre (2,) under the flight space, not overlapping earlier low objects."""
    lo_f, hi_f = np.asarray(cfg.flight_lo_m[:2]), np.asarray(cfg.flight_hi_m[:2])
    for _ in range(200):
        c = rng.uniform(lo_f + half_xy, hi_f - half_xy)
        lo, hi = c - half_xy, c + half_xy
        if _overlaps(lo, hi, placed, 0.1):
            continue
        placed.append((lo, hi))
        return c
    return None


def _objects(b: _Builder, rng: np.random.Generator) -> None:
    cfg = b.config
    ring: list[tuple[np.ndarray, np.ndarray]] = []
    under: list[tuple[np.ndarray, np.ndarray]] = []
    near_px = cfg.texture_near_px
    for i in range(cfg.n_pillars):
        r = rng.uniform(0.2, 0.45)
        c = _place_ring(rng, cfg, np.array([r, r]), ring)
        if c is not None:
            b.add(f"pillar_{i}", _cylinder_mesh(r, cfg.room_height_m), np.array([c[0], c[1], 0.0]), 0.0, near_px)
    for i in range(cfg.n_shelves):
        width, depth, height = rng.uniform(1.2, 2.6), rng.uniform(0.35, 0.6), rng.uniform(1.6, 2.8)
        yaw = float(rng.choice([0.0, np.pi / 2]))
        half = np.array([width / 2, depth / 2]) if yaw == 0.0 else np.array([depth / 2, width / 2])
        c = _place_ring(rng, cfg, half, ring)
        if c is None:
            continue
        _shelf(b, f"shelf_{i}", rng, np.array([c[0], c[1], 0.0]), yaw, width, depth, height)
    for i in range(cfg.n_boxes):
        half = rng.uniform([0.2, 0.2, 0.15], [0.8, 0.8, 1.0])
        yaw = float(rng.uniform(0, np.pi))
        c = _place_ring(rng, cfg, np.full(2, np.linalg.norm(half[:2])), ring)
        if c is not None:
            b.add(f"box_{i}", _box_mesh(half), np.array([c[0], c[1], half[2]]), yaw, near_px)
    for i in range(cfg.n_mats):
        half = np.array([rng.uniform(0.3, 1.0), rng.uniform(0.3, 1.0), 0.01])
        c = _place_under(rng, cfg, np.full(2, np.linalg.norm(half[:2])), under)
        if c is not None:
            b.add(f"mat_{i}", _box_mesh(half), np.array([c[0], c[1], half[2]]), float(rng.uniform(0, np.pi)),
                  cfg.texture_far_px)
    for i in range(cfg.n_low_crates):
        half = np.array([rng.uniform(0.15, 0.4), rng.uniform(0.15, 0.4), rng.uniform(0.03, cfg.low_object_max_m / 2)])
        c = _place_under(rng, cfg, np.full(2, np.linalg.norm(half[:2])), under)
        if c is not None:
            b.add(f"crate_{i}", _box_mesh(half), np.array([c[0], c[1], half[2]]), float(rng.uniform(0, np.pi)),
                  cfg.texture_far_px)


def _shelf(b: _Builder, name: str, rng: np.random.Generator, base: np.ndarray, yaw: float,
           width: float, depth: float, height: float) -> None:
    """Side panels, a back panel, boards and a few items, in the shelf's yawed frame."""
    c, s = np.cos(yaw), np.sin(yaw)

    def at(local: np.ndarray) -> np.ndarray:
        return base + np.array([c * local[0] - s * local[1], s * local[0] + c * local[1], local[2]])

    t = 0.03
    px = b.config.texture_far_px
    for k, sx in enumerate((-1.0, 1.0)):
        b.add(f"{name}_side_{k}", _box_mesh(np.array([t / 2, depth / 2, height / 2])),
              at(np.array([sx * (width / 2 - t / 2), 0.0, height / 2])), yaw, px)
    b.add(f"{name}_back", _box_mesh(np.array([width / 2, t / 2, height / 2])),
          at(np.array([0.0, depth / 2 - t / 2, height / 2])), yaw, px)
    n_boards = int(rng.integers(3, 6))
    for k, z in enumerate(np.linspace(0.1, height - t, n_boards)):
        b.add(f"{name}_board_{k}", _box_mesh(np.array([width / 2 - t, depth / 2 - t, t / 2])),
              at(np.array([0.0, 0.0, z])), yaw, px)
        if k == n_boards - 1 or rng.random() < 0.3:
            continue
        gap = (height - 0.1) / max(n_boards - 1, 1)
        item = np.array([rng.uniform(0.1, min(0.4, width / 4)), rng.uniform(0.08, depth / 2 - t),
                         rng.uniform(0.05, max(0.06, 0.4 * gap))])
        x = rng.uniform(-width / 2 + t + item[0], width / 2 - t - item[0])
        b.add(f"{name}_item_{k}", _box_mesh(item), at(np.array([x, 0.0, z + t / 2 + item[2]])), yaw,
              b.config.texture_near_px // 2)


def build_scene(client: int, config: SceneConfig = SceneConfig()) -> Scene:
    """Build the scene of ``config`` into PyBullet ``client`` and return its bodies.

    Deterministic: the same config gives the same bodies in the same order and the same
    texture bytes, whether this room's textures were generated now or read from the user's cache.
    """
    if not p.isConnected(physicsClientId=client):
        raise WorldConfigError(f"PyBullet client {client!r} is not connected; create it with "
                               "pybullet.connect(pybullet.DIRECT) and pass its id")
    key = room_key(repr(config), Path(__file__), Path(textures.__file__))
    with room_textures(key) if config.textured else contextlib.nullcontext() as tex:
        b = _Builder(client, config, tex)
        _room(b)
        _objects(b, np.random.default_rng([config.seed, _GEOMETRY]))
    return b.scene
