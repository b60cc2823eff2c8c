"""A room's texture files, kept between processes in the user's cache (``textures/<key>/``).

Generating the glyph room's 237 textures is 2.5 s of the 3.4 s a world takes to open, and every stage
that renders the world opens it again (the demo's frame workers, the nerf stage's tube views,
evaluate's workers). The first opening writes the BMP files PyBullet loads into a folder of its own,
then renames it into place; later ones load those files and generate nothing: the same bytes, so the
same renders (tests/world/test_scene.py). The key names everything the bytes depend on: the room's
config, the sources of the modules that generate and assign the textures, numpy's and OpenCV's
versions.

A room's folder appears whole or not at all; a file missing or of the wrong size is generated again
(and the room written anew by the next opening); at most
``KEEP`` rooms are kept (the least recently opened goes: about 93 MB a glyph room); a folder left by
a process that died is removed by the next one to write. A cache that cannot be written or read only
costs the time: the textures then go through a temporary folder, as they did before it existed.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Callable, Iterator

import cv2
import numpy as np

from tubenerf_flow.flow.cachedir import user_cache_dir

KEEP = 4
"""Rooms kept in the cache: the built-in room, and a few others a study flies."""


def room_key(config_repr: str, *sources: Path) -> str:
    """The cache key of a room: its config (as text), the bytes of ``sources`` and of this module (which
    writes the files), numpy's and OpenCV's versions."""
    h = hashlib.sha256(f"{config_repr}\nnumpy {np.__version__}\nopencv {cv2.__version__}\n".encode())
    for src in (*sources, Path(__file__)):
        h.update(src.read_bytes())
    return h.hexdigest()[:32]


class Textures:
    """Where a room's texture files are: :meth:`file` gives the file of texture ``i``, generating it
    (``make()``) only where the cache does not hold it."""

    def __init__(self, folder: Path | None, cached: bool):
        self.folder, self.cached = folder, cached
        self.published = folder is not None and not cached  # None: no cache; False also once a write failed
        self.damaged = False  # a cached file was missing or of the wrong size: the folder is written anew
        self._scratch: tempfile.TemporaryDirectory | None = None

    def file(self, i: int, size_px: int, make: Callable[[], np.ndarray]) -> Path:
        name = f"tex_{i:04d}.bmp"
        if self.cached:
            with contextlib.suppress(OSError):
                if (self.folder / name).stat().st_size == _bmp_bytes(size_px):
                    return self.folder / name
            self.damaged = True  # damaged, or evicted by another process meanwhile
            return self._write(self._spare() / name, make())
        if self.published:
            try:
                return self._write(self.folder / name, make())
            except OSError:  # the cache's disk is full or read-only: go on in a temporary folder
                self.published = False
        return self._write(self._spare() / name, make())

    @staticmethod
    def _write(path: Path, img: np.ndarray) -> Path:
        ok, buf = cv2.imencode(".bmp", img[..., ::-1])  # uncompressed: written and read 1 s sooner than a PNG
        if not ok:
            raise ValueError(f"OpenCV could not encode a {img.shape} texture as BMP")
        path.write_bytes(buf.tobytes())  # an OSError names the file (a full disk: the runner's message)
        return path

    def _spare(self) -> Path:
        if self._scratch is None:
            self._scratch = tempfile.TemporaryDirectory(prefix="tubenerf_scene_")
        return Path(self._scratch.name)

    def close(self) -> None:
        if self._scratch is not None:
            self._scratch.cleanup()


def _bmp_bytes(size_px: int) -> int:
    return 54 + size_px * ((3 * size_px + 3) // 4 * 4)  # the header, then rows padded to 4 bytes


@contextlib.contextmanager
def room_textures(key: str) -> Iterator[Textures]:
    """The texture files of the room ``key`` for the duration of its building (PyBullet reads a file
    when it loads it): the cache's folder when it holds the room, else a new one published on success."""
    root = user_cache_dir() / "textures"
    done, new = root / key, None
    if done.is_dir():
        with contextlib.suppress(OSError):
            os.utime(done)  # most recently opened: the last to be evicted
        tex = Textures(done, cached=True)
    else:
        with contextlib.suppress(OSError):  # no cache here: every file goes through the temporary folder
            root.mkdir(parents=True, exist_ok=True)
            new = Path(tempfile.mkdtemp(prefix=f".new-{os.getpid()}-", dir=root))
        tex = Textures(new, cached=False)
    try:
        yield tex
        if tex.published:
            with contextlib.suppress(OSError):
                new.rename(done)  # fails where another process published the room first: ours goes
    finally:
        tex.close()
        if new is not None:
            shutil.rmtree(new, ignore_errors=True)
        if tex.damaged:  # the next opening writes the room again
            shutil.rmtree(done, ignore_errors=True)
    if new is not None:
        _tidy(root)


def _tidy(root: Path) -> None:
    """Drop the folders of processes that died while writing, and all but the ``KEEP`` most recent rooms."""
    rooms = []
    with contextlib.suppress(OSError):
        for entry in os.scandir(root):
            if entry.name.startswith(".new-"):
                pid = entry.name.split("-")[1]
                if (pid.isdigit() and not _alive(int(pid))) or _age_s(entry) > 86400:
                    shutil.rmtree(entry.path, ignore_errors=True)
            elif entry.is_dir(follow_symlinks=False):
                rooms.append((_mtime(entry), entry.path))
    for _, path in sorted(rooms, reverse=True)[KEEP:]:
        shutil.rmtree(path, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's process
        return True
    return True


def _mtime(entry: os.DirEntry) -> float:
    try:
        return entry.stat(follow_symlinks=False).st_mtime
    except OSError:
        return 0.0


def _age_s(entry: os.DirEntry) -> float:
    return time.time() - _mtime(entry)
