"""A second built-in room, "office": painted walls, a repeated plank floor, furniture from ``pybullet_data``.

The glyph room (:mod:`tubenerf_flow.world.scene`) is textured edge to edge with random marks, a best
case for SIFT. This one is what a lab looks like: walls in one plain paint each (a faint roller
noise, a skirting board, a door, a whiteboard), a laminate floor of staggered wood planks whose 2 m
tile repeats over the whole floor, a patterned rug and a plain one under the flight space, a few
framed pictures (images that PyBullet ships), ceiling light panels, and furniture that PyBullet
ships: desks (``table/table.urdf``, ``table_square``), shelving pods (``kiva_shelf``), storage cubes
(``cube.urdf``), trays, mugs, a duck and a ball on them or beside them, plus plain cabinets and monitors.

It keeps the glyph room's box, flight space and keep-out (:class:`SceneConfig`'s defaults), so the
expert's tube and trajectories fit as they do there: only flat rugs lie under the flight space, the
rest stands in the ring between the keep-out and the walls. Everything draws from generators seeded
by ``(seed, stream)``; the same seed gives the same bodies and texture bytes (no downloads: every
asset is a file of the installed ``pybullet_data``).
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pybullet as p

from tubenerf_flow.world.errors import WorldConfigError
from tubenerf_flow.world.scene import Scene, SceneConfig, SceneObject, _box_mesh, _Mesh, _place_ring
from tubenerf_flow.world.textures import HI, LO, value_noise

_LAYOUT, _TEXTURE = 10, 11  # generator streams (seed, stream), apart from the glyph room's

PAINTS = ((232, 228, 218), (214, 222, 214), (226, 216, 198), (205, 212, 222), (236, 234, 230), (222, 206, 196))
"""Wall paints (RGB): off-white, sage, beige, pale blue, white, clay."""
WOODS = ((150, 104, 62), (178, 132, 84), (124, 84, 52), (192, 156, 110))
"""Tones of a laminate (RGB): the room draws one; its planks vary by a few per cent around it."""
PICTURES = ("roboschool/models_outdoor/stadium/stadium_grass.jpg", "tray/tray.jpg", "heightmaps/wm_height_out.png",
            "heightmaps/gimp_overlay_out.png", "duckCM.png", "colors16.png", "heightmaps/Maze.png", "tex256.png")
"""Images of ``pybullet_data`` hung as framed pictures and posters."""


@dataclass(frozen=True)
class OfficeConfig:
    """The office room: the glyph room's box and flight space, and what furnishes it."""

    seed: int = 0
    """Seed of the layout (positions, paints, which pictures) and of the generated textures."""
    bounds: SceneConfig = SceneConfig()
    """Room box, flight space and keep-out (only these fields of the glyph room's config are read)."""
    plank_m: tuple[float, float] = (1.2, 0.2)
    """Length and width of a floor plank (m); the floor tile is 2 m, repeated."""
    n_desks: int = 6
    """Desks (table/table.urdf) with a monitor and a few objects on each."""
    n_side_tables: int = 3
    """Small square tables (table_square/table_square.urdf) with a tray."""
    n_shelves: int = 3
    """Shelving pods (kiva_shelf/model.sdf)."""
    n_cabinets: int = 4
    """Plain painted cabinets."""
    n_cubes: int = 5
    """Storage cubes (cube.urdf, scaled) on the floor."""
    n_pictures: int = 7
    """Framed pictures on the walls (from :data:`PICTURES`)."""

    def __post_init__(self) -> None:
        for name in ("n_desks", "n_side_tables", "n_shelves", "n_cabinets", "n_cubes", "n_pictures"):
            if getattr(self, name) < 0:
                raise WorldConfigError(f"OfficeConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if not (0.05 <= self.plank_m[1] <= self.plank_m[0] <= 2.0):
            raise WorldConfigError(f"OfficeConfig.plank_m (length, width) needs 0.05 <= width <= length <= 2 m, "
                                   f"got {self.plank_m!r}")


# --- textures -------------------------------------------------------------------------------
def _clip(img: np.ndarray) -> np.ndarray:
    return np.clip(img, LO, HI).astype(np.uint8)


def paint_texture(rng: np.random.Generator, rgb, size_px: int = 256) -> np.ndarray:
    """A painted surface (size_px, size_px, 3) uint8: one colour, a faint roller noise (±4) and grain (±2)."""
    shade = 8.0 * (value_noise(rng, size_px, octaves=4, base_cells=4) - 0.5)
    grain = rng.integers(-2, 3, size=(size_px, size_px)).astype(np.float32)
    return _clip(np.asarray(rgb, np.float32) + (shade + grain)[..., None])


def plank_texture(rng: np.random.Generator, tile_m: float, plank_m: tuple[float, float], size_px: int = 512) -> np.ndarray:
    """A laminate tile (size_px, size_px, 3) uint8 of side tile_m: rows of planks along the texture's
    columns, staggered row by row, each a few per cent off one wood tone, with a faint grain and dark joints."""
    px_m = size_px / tile_m
    length, width = (max(2, int(round(v * px_m))) for v in plank_m)
    img = np.zeros((size_px, size_px, 3), np.float32)
    grain = value_noise(rng, size_px, octaves=5, base_cells=6)
    streak = cv2.resize(rng.random((size_px, 8), dtype=np.float32), (size_px, size_px), interpolation=cv2.INTER_CUBIC)
    wood = np.asarray(WOODS[int(rng.integers(len(WOODS)))], np.float32)
    for r0 in range(0, size_px, width):
        offset = int(rng.integers(0, length))
        for c0 in range(-offset, size_px, length):
            a, b = max(c0, 0), min(c0 + length, size_px)
            tone = wood * rng.uniform(0.93, 1.07) * rng.uniform(0.97, 1.03, size=3)
            rows = slice(r0, min(r0 + width, size_px))
            g = 0.9 + 0.12 * grain[rows, a:b] + 0.06 * streak[rows, a:b]
            img[rows, a:b] = tone * g[..., None]
            img[rows, a:min(a + 2, b)] *= 0.7  # the butt joint
        img[r0:r0 + 2] *= 0.7  # the long joint
    return _clip(img)


def rug_texture(rng: np.random.Generator, size_px: int = 256) -> np.ndarray:
    """A rug (size_px, size_px, 3) uint8: a field, two borders and a lattice of diamonds, woven grain."""
    field, border, motif = (np.asarray(c, np.float32) for c in rng.integers(40, 200, size=(3, 3)))
    yy, xx = np.mgrid[0:size_px, 0:size_px].astype(np.float32) / size_px
    edge = np.minimum(np.minimum(xx, 1 - xx), np.minimum(yy, 1 - yy))
    img = np.where((edge < 0.1)[..., None], border, field)
    img = np.where(((edge > 0.03) & (edge < 0.05))[..., None], motif, img)
    cells = int(rng.integers(3, 6))
    u, v = (xx * cells) % 1 - 0.5, (yy * cells) % 1 - 0.5
    img = np.where(((np.abs(u) + np.abs(v) < 0.3) & (edge > 0.12))[..., None], motif, img)
    return _clip(img + rng.integers(-6, 7, size=(size_px, size_px, 1)))


# --- builder --------------------------------------------------------------------------------
class _Office:
    def __init__(self, client: int, config: OfficeConfig, folder: Path):
        import pybullet_data

        self.client, self.config, self.folder = client, config, folder
        self.data = Path(pybullet_data.getDataPath())
        self.scene = Scene(config.bounds, client)
        self.tex_rng = np.random.default_rng([config.seed, _TEXTURE])
        self.n_tex = 0

    def texture(self, img: np.ndarray) -> int:
        path = self.folder / f"tex_{self.n_tex:04d}.bmp"
        self.n_tex += 1
        cv2.imwrite(str(path), img[..., ::-1])
        return p.loadTexture(str(path), physicsClientId=self.client)

    def _record(self, name: str, body: int) -> None:
        lo, hi = (np.array(v) for v in p.getAABB(body, -1, physicsClientId=self.client))
        for j in range(p.getNumJoints(body, physicsClientId=self.client)):
            jl, jh = p.getAABB(body, j, physicsClientId=self.client)
            lo, hi = np.minimum(lo, jl), np.maximum(hi, jh)
        self.scene.objects.append(SceneObject(name, body, tuple(map(float, lo)), tuple(map(float, hi))))

    def mesh(self, name: str, mesh: _Mesh, position, yaw_rad: float = 0.0, rgb=None, texture: int | None = None) -> None:
        """A mesh body, flat-coloured (rgb in 0..255) or with a loaded texture."""
        colour = [1.0, 1.0, 1.0, 1.0] if rgb is None else [*(np.asarray(rgb) / 255.0), 1.0]
        vs = p.createVisualShape(p.GEOM_MESH, vertices=mesh.vertices, indices=mesh.indices, uvs=mesh.uvs,
                                 normals=mesh.normals, rgbaColor=colour, specularColor=[0, 0, 0],
                                 physicsClientId=self.client)
        body = p.createMultiBody(baseMass=0.0, baseVisualShapeIndex=vs, basePosition=list(map(float, position)),
                                 baseOrientation=p.getQuaternionFromEuler([0.0, 0.0, yaw_rad]),
                                 physicsClientId=self.client)
        if texture is not None:
            p.changeVisualShape(body, -1, textureUniqueId=texture, physicsClientId=self.client)
        v = np.asarray(mesh.vertices)
        c, s = np.cos(yaw_rad), np.sin(yaw_rad)
        w = v @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T + np.asarray(position, float)
        self.scene.objects.append(SceneObject(name, body, tuple(w.min(0)), tuple(w.max(0))))

    def urdf(self, name: str, rel: str, position, yaw_rad: float = 0.0, scale: float = 1.0) -> None:
        body = p.loadURDF(str(self.data / rel), list(map(float, position)), p.getQuaternionFromEuler([0, 0, yaw_rad]),
                          useFixedBase=True, globalScaling=scale, physicsClientId=self.client)
        self._record(name, body)

    def box(self, name: str, half, position, yaw_rad: float = 0.0, rgb=(128, 128, 128)) -> None:
        self.mesh(name, _box_mesh(np.asarray(half, float), bottom=True), position, yaw_rad, rgb)


def _shell(o: _Office, rng: np.random.Generator) -> list:
    """Floor tiles (one plank texture), walls (a paint each), skirting, ceiling and its light panels;
    returns the walls as (name, start, direction, length)."""
    b = o.config.bounds
    (x0, x1), (y0, y1), h = b.room_x_m, b.room_y_m, b.room_height_m
    tile = 2.0
    planks = o.texture(plank_texture(o.tex_rng, tile, o.config.plank_m))
    for i, x in enumerate(np.arange(x0, x1 - 1e-6, tile)):
        for j, y in enumerate(np.arange(y0, y1 - 1e-6, tile)):
            m = _Mesh()
            m.quad(np.zeros(3), np.array([min(tile, x1 - x), 0, 0]), np.array([0, min(tile, y1 - y), 0]),
                   (0.0, 0.0, min(tile, x1 - x) / tile, min(tile, y1 - y) / tile))
            o.mesh(f"floor_{i}_{j}", m, (x, y, 0.0), texture=planks)
    walls = [("wall_xpos", np.array([x1, y0, 0.0]), np.array([0.0, 1.0, 0.0]), y1 - y0),
             ("wall_ypos", np.array([x1, y1, 0.0]), np.array([-1.0, 0.0, 0.0]), x1 - x0),
             ("wall_xneg", np.array([x0, y1, 0.0]), np.array([0.0, -1.0, 0.0]), y1 - y0),
             ("wall_yneg", np.array([x0, y0, 0.0]), np.array([1.0, 0.0, 0.0]), x1 - x0)]
    paints = rng.permutation(len(PAINTS))
    skirting = PAINTS[int(rng.integers(len(PAINTS)))]
    for k, (name, start, d, length) in enumerate(walls):
        inward = np.cross([0.0, 0.0, 1.0], d)
        m = _Mesh()  # edge_u up, edge_v along d: facing z × d, into the room
        m.quad(np.zeros(3), np.array([0.0, 0.0, h]), d * length)
        o.mesh(name, m, start, texture=o.texture(paint_texture(o.tex_rng, PAINTS[paints[k]])))
        sk = _Mesh()
        sk.quad(np.zeros(3), np.array([0.0, 0.0, 0.1]), d * length)
        o.mesh(f"{name}_skirting", sk, start + 0.01 * inward, rgb=np.asarray(skirting) * 0.8)
    m = _Mesh()  # facing down
    m.quad(np.zeros(3), np.array([0, y1 - y0, 0]), np.array([x1 - x0, 0, 0]))
    o.mesh("ceiling", m, (x0, y0, h), texture=o.texture(paint_texture(o.tex_rng, (238, 238, 236))))
    for i, x in enumerate(np.arange(x0 + 2.0, x1 - 1.0, 4.0)):
        for j, y in enumerate(np.arange(y0 + 2.0, y1 - 1.0, 4.0)):
            m = _Mesh()
            m.quad(np.zeros(3), np.array([0, 0.6, 0]), np.array([1.2, 0, 0]))
            o.mesh(f"light_{i}_{j}", m, (x - 0.6, y - 0.3, h - 0.02), rgb=(HI, HI, HI))
    return walls


def _on_walls(o: _Office, rng: np.random.Generator, walls: list) -> None:
    """A door, a whiteboard and framed pictures, flat on the walls (1 and 2 cm in front of them)."""
    placed: dict[str, list] = {w[0]: [] for w in walls}

    def hang(name: str, width: float, height: float, z: float, rgb=None, texture=None, frame=None, tries=100):
        for _ in range(tries):
            wname, start, d, length = walls[int(rng.integers(len(walls)))]
            s = rng.uniform(1.0, length - 1.0 - width)
            if any(s < e + 0.4 and s + width > b - 0.4 for b, e in placed[wname]):
                continue
            placed[wname].append((s, s + width))
            inward = np.cross([0.0, 0.0, 1.0], d)
            if frame is not None:
                f = _Mesh()
                f.quad(np.zeros(3), np.array([0.0, 0.0, height + 0.08]), d * (width + 0.08))
                o.mesh(f"{name}_frame", f, start + d * (s - 0.04) + np.array([0, 0, z - 0.04]) + 0.01 * inward, rgb=frame)
            m = _Mesh()
            m.quad(np.zeros(3), np.array([0.0, 0.0, height]), d * width, (0.0, 0.0, 1.0, 1.0))
            o.mesh(name, m, start + d * s + np.array([0, 0, z]) + 0.02 * inward, rgb=rgb, texture=texture)
            return

    hang("door", 1.0, 2.1, 0.0, rgb=(120, 86, 58))
    hang("whiteboard", 2.4, 1.2, 0.9, rgb=(240, 240, 238), frame=(150, 150, 155))
    pictures = rng.permutation(len(PICTURES))
    for i in range(o.config.n_pictures):
        rel = PICTURES[pictures[i % len(PICTURES)]]
        w = rng.uniform(0.6, 1.4)
        tid = p.loadTexture(str(o.data / rel), physicsClientId=o.client)
        hang(f"picture_{i}", w, w * rng.uniform(0.6, 1.0), rng.uniform(1.2, 1.8), texture=tid,
             frame=(40, 36, 32) if rng.random() < 0.6 else (200, 190, 170))


def _furniture(o: _Office, rng: np.random.Generator) -> None:
    """Desks, side tables, shelving pods, cabinets and cubes in the ring; two rugs under the flight space."""
    cfg, b = o.config, o.config.bounds
    ring: list = []

    def spot(half_xy) -> np.ndarray | None:
        return _place_ring(rng, b, np.asarray(half_xy, float), ring)

    for i in range(cfg.n_desks):
        yaw = float(rng.choice([0.0, np.pi / 2]))
        c = spot((1.0, 0.7) if yaw == 0.0 else (0.7, 1.0))
        if c is None:
            continue
        top = 0.626 * 1.2
        o.urdf(f"desk_{i}", "table/table.urdf", (c[0], c[1], 0.0), yaw, 1.2)
        cy, sy = np.cos(yaw), np.sin(yaw)
        at = lambda lx, ly, z: (c[0] + cy * lx - sy * ly, c[1] + sy * lx + cy * ly, z)  # noqa: E731
        o.box(f"desk_{i}_monitor", (0.28, 0.02, 0.18), at(0.0, 0.35, top + 0.26), yaw, rgb=(30, 30, 34))
        o.box(f"desk_{i}_stand", (0.04, 0.04, 0.04), at(0.0, 0.38, top + 0.04), yaw, rgb=(60, 60, 64))
        o.urdf(f"desk_{i}_mug", "objects/mug.urdf", at(rng.uniform(-0.6, -0.3), rng.uniform(-0.3, 0.2), top), yaw)
        if rng.random() < 0.5:
            o.urdf(f"desk_{i}_tray", "tray/traybox.urdf", at(0.55, -0.1, top), yaw, 0.5)
        else:
            o.urdf(f"desk_{i}_duck", "duck_vhacd.urdf", at(0.5, -0.1, top + 0.03), yaw + np.pi / 2, 1.5)
    for i in range(cfg.n_side_tables):
        c = spot((0.4, 0.4))
        if c is not None:
            o.urdf(f"side_table_{i}", "table_square/table_square.urdf", (c[0], c[1], 0.0), 0.0, 1.1)
            o.urdf(f"side_table_{i}_tray", "tray/traybox.urdf", (c[0], c[1], 0.7), 0.0, 0.6)
    for i in range(cfg.n_shelves):
        yaw = float(rng.choice([0.0, np.pi / 2]))
        c = spot((0.5, 0.5))
        if c is not None:
            (body,) = p.loadSDF(str(o.data / "kiva_shelf/model.sdf"), physicsClientId=o.client)
            p.resetBasePositionAndOrientation(body, (c[0], c[1], 1.2045), p.getQuaternionFromEuler([0, 0, yaw]),
                                              physicsClientId=o.client)
            o._record(f"shelf_{i}", body)
    for i in range(cfg.n_cabinets):
        half = np.array([rng.uniform(0.4, 0.8), 0.25, rng.uniform(0.45, 1.0)])
        yaw = float(rng.choice([0.0, np.pi / 2]))
        c = spot(half[:2] if yaw == 0.0 else half[1::-1])
        if c is not None:
            o.box(f"cabinet_{i}", half, (c[0], c[1], half[2]), yaw, rgb=PAINTS[int(rng.integers(len(PAINTS)))])
    for i in range(cfg.n_cubes):
        s = rng.uniform(0.35, 0.6)
        c = spot((s * 0.75, s * 0.75))
        if c is not None:
            o.urdf(f"cube_{i}", "cube.urdf", (c[0], c[1], s / 2), float(rng.uniform(0, np.pi)), s)
    c = spot((0.15, 0.15))
    if c is not None:
        o.urdf("ball", "soccerball.urdf", (c[0], c[1], 0.11), 0.0, 0.22)
    lo, hi = np.asarray(b.flight_lo_m[:2]), np.asarray(b.flight_hi_m[:2])
    for i, (size, tex) in enumerate(((rng.uniform([2.5, 1.8], [3.5, 2.5]), rug_texture(o.tex_rng)),
                                     (rng.uniform([1.5, 1.2], [2.2, 1.6]), None))):
        c = rng.uniform(lo + 1.5, hi - 1.5)
        rgb = None if tex is not None else rng.integers(60, 180, size=3)
        m = _Mesh()  # a flat quad a few mm above the floor, centred on its origin, the whole texture on it
        m.quad(np.array([-size[0] / 2, -size[1] / 2, 0.0]), np.array([size[0], 0, 0]), np.array([0, size[1], 0]))
        o.mesh(f"rug_{i}", m, (c[0], c[1], 0.004 + 0.002 * i), float(rng.uniform(0, np.pi)), rgb=rgb,
               texture=None if tex is None else o.texture(tex))


def build_office(client: int, config: OfficeConfig = OfficeConfig()) -> Scene:
    """Build the office room of ``config`` into PyBullet ``client`` and return its bodies.

    Deterministic: the same config gives the same bodies in the same order and the same texture
    bytes. Generated textures pass through a temporary folder deleted before returning."""
    if not p.isConnected(physicsClientId=client):
        raise WorldConfigError(f"PyBullet client {client!r} is not connected; create it with "
                               "pybullet.connect(pybullet.DIRECT) and pass its id")
    rng = np.random.default_rng([config.seed, _LAYOUT])
    with tempfile.TemporaryDirectory(prefix="tubenerf_office_") as tmp:
        o = _Office(client, config, Path(tmp))
        walls = _shell(o, rng)
        _on_walls(o, rng, walls)
        _furniture(o, rng)
    return o.scene
