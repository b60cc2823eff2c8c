"""The training set on disk (``tubenerf-trainset/1``): written by ``randomize``, read by ``train``.

A training set is a folder::

    index.json          written last (a folder without it is incomplete)
    shard-00000.npz     uncompressed numpy archives, ``shard_size`` samples each (the last may be short)
    shard-00001.npz
    ...

``index.json``::

    {"format": "tubenerf-trainset/1", "n": 30000, "image_hw": [96, 128], "horizon": 31,
     "shards": [{"file": "shard-00000.npz", "n": 1000}, ...], "meta": {...}}

``meta`` is free-form JSON from the writer (profile, camera, method); readers ignore it.
Each shard holds these arrays, one row per sample (n rows):

=========  ==============  =====================================================================
name       dtype, shape    meaning
=========  ==============  =====================================================================
images     uint8 (n,H,W,3) RGB camera image I_t (after image-space randomization)
o_other    float32 (n,6)   [p_z^m, v_x^m, v_y^m, v_z^m, roll^m, pitch^m] (m, m/s, rad)
x_des      float32 (n,N+1,8) reference X_des_t = x_des_{0|t} .. x_des_{N|t} (frames.STATE_NAMES)
u          float32 (n,3)   action label [roll_cmd_rad, pitch_cmd_rad, thrust_ms2]
x          float32 (n,8)   auxiliary-head label: x_hat_t for real samples, x^+ for synthetic ones
source     uint8 (n,)      0 demonstration, 1 real view selected from the tube, 2 synthetic (NeRF)
step       int32 (n,)      demonstration time step t the sample belongs to
demo       int32 (n,)      which demonstration (0, 1, ... as DAgger / BC collect more)
=========  ==============  =====================================================================

:class:`~tubenerf_flow.policy.loader.ShardDataset` streams it (torch: this module needs numpy alone, so
that a stage that only writes a training set imports no torch): at most ``shards_in_memory`` (default 2)
shards are resident, shard order and the order inside each group of shards are shuffled per epoch
from ``(seed, epoch)``, and the validation split holds out every ``val_every``-th demonstration step
(``step % val_every == 0``), so all augmented samples of a held-out step -- which share its image
content -- are held out together.

Mixing is only as good as the shards: a batch draws from at most ``shards_in_memory`` shards, so
a writer should not fill shards in trajectory order (one shard = one stretch of the flight).
Write samples in a shuffled order, or send step t to shard t mod n_shards.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from tubenerf_flow.npz import save_npz
from tubenerf_flow.frames import NU, NX, O_OTHER_IDX

FORMAT = "tubenerf-trainset/1"
SOURCE_DEMO, SOURCE_REAL, SOURCE_SYNTHETIC = 0, 1, 2
SPLITS = ("train", "val", "all")


class TrainsetFormatError(ValueError):
    """A training-set folder or a batch handed to :class:`ShardWriter` breaks ``tubenerf-trainset/1``."""


def _fields(image_hw: tuple[int, int], horizon: int) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    h, w = image_hw
    return {
        "images": (np.dtype(np.uint8), (h, w, 3)),
        "o_other": (np.dtype(np.float32), (len(O_OTHER_IDX),)),
        "x_des": (np.dtype(np.float32), (horizon, NX)),
        "u": (np.dtype(np.float32), (NU,)),
        "x": (np.dtype(np.float32), (NX,)),
        "source": (np.dtype(np.uint8), ()),
        "step": (np.dtype(np.int32), ()),
        "demo": (np.dtype(np.int32), ()),
    }


FIELDS = tuple(_fields((1, 1), 1))
"""The fields of every shard, in order."""


def trainset_dtypes() -> dict[str, np.dtype]:
    """The dtype of every field of :data:`FIELDS`."""
    return {k: dtype for k, (dtype, _) in _fields((1, 1), 1).items()}


def _atomic_write_bytes(path: Path, write: Callable) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class ShardWriter:
    """Append samples in batches; a shard is written each time ``shard_size`` samples are buffered;
    :meth:`close` writes the last short shard and then ``index.json``.

    Usable as a context manager (``close`` on success; on an exception nothing is indexed).
    """

    def __init__(self, folder: str | Path, shard_size: int, image_hw: tuple[int, int], horizon: int,
                 meta: dict | None = None):
        if shard_size < 1:
            raise TrainsetFormatError(f"shard_size={shard_size!r}: must be >= 1 (1000 is a good size)")
        if horizon < 1:
            raise TrainsetFormatError(f"horizon={horizon!r}: must be N+1 >= 1")
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        if (self.folder / "index.json").exists():
            raise TrainsetFormatError(f"{self.folder}: already holds a training set (index.json); use a new folder")
        self.shard_size, self.image_hw, self.horizon = int(shard_size), tuple(int(v) for v in image_hw), int(horizon)
        self.meta = dict(meta or {})
        self._spec = _fields(self.image_hw, self.horizon)
        self._buf: dict[str, list[np.ndarray]] = {k: [] for k in self._spec}
        self._buffered = 0
        self._shards: list[dict] = []
        self._closed = False

    @property
    def n(self) -> int:
        """Samples added so far."""
        return sum(s["n"] for s in self._shards) + self._buffered

    def add(self, images: np.ndarray, o_other: np.ndarray, x_des: np.ndarray, u: np.ndarray, x: np.ndarray,
            source: np.ndarray | int, step: np.ndarray | int, demo: np.ndarray | int) -> None:
        """Add a batch of b samples: images (b,H,W,3) uint8, o_other (b,6), x_des (b,N+1,8), u (b,3),
        x (b,8); source, step, demo (b,) or scalars broadcast to the batch."""
        if self._closed:
            raise TrainsetFormatError(f"{self.folder}: writer already closed; open a new ShardWriter")
        images = np.asarray(images)
        if images.dtype != np.uint8:
            raise TrainsetFormatError(f"images dtype {images.dtype}: convert to uint8 RGB (0..255) first")
        b = images.shape[0] if images.ndim == 4 else -1
        arrays = {"images": images, "o_other": o_other, "x_des": x_des, "u": u, "x": x,
                  "source": source, "step": step, "demo": demo}
        batch: dict[str, np.ndarray] = {}
        for name, (dtype, shape) in self._spec.items():
            a = np.asarray(arrays[name])
            if a.ndim == 0 and shape == ():
                a = np.full((b,), a)
            if a.shape != (b, *shape):
                raise TrainsetFormatError(f"{name} shape {a.shape}: expected {(b, *shape)} (b = batch size)")
            if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
                raise TrainsetFormatError(f"{name}: contains NaN or inf; check the stage that produced it")
            if name == "source" and not np.isin(a, (SOURCE_DEMO, SOURCE_REAL, SOURCE_SYNTHETIC)).all():
                raise TrainsetFormatError(f"source values {np.unique(a).tolist()}: use 0 demo, 1 real, 2 synthetic")
            batch[name] = a.astype(dtype, copy=False)
        start = 0
        while start < b:
            take = min(b - start, self.shard_size - self._buffered)
            for name in self._spec:
                self._buf[name].append(batch[name][start:start + take])
            self._buffered += take
            start += take
            if self._buffered == self.shard_size:
                self._flush()

    def end_shard(self) -> None:
        """Write the buffered samples as a (possibly short) shard now, so the caller decides
        which samples share a shard (e.g. steps t ≡ k mod n_shards for good mixing)."""
        self._flush()

    def _flush(self) -> None:
        if self._buffered == 0:
            return
        arrays = {k: np.concatenate(v) for k, v in self._buf.items()}
        name = f"shard-{len(self._shards):05d}.npz"
        _atomic_write_bytes(self.folder / name, lambda f: save_npz(f, **arrays))
        self._shards.append({"file": name, "n": int(self._buffered)})
        self._buf = {k: [] for k in self._spec}
        self._buffered = 0

    def close(self) -> Path:
        """Write the remaining samples and ``index.json`` (last, atomically); returns the index path."""
        if self._closed:
            return self.folder / "index.json"
        self._flush()
        if not self._shards:
            raise TrainsetFormatError(f"{self.folder}: no samples were added; a training set needs at least one")
        index = {"format": FORMAT, "n": self.n, "image_hw": list(self.image_hw), "horizon": self.horizon,
                 "shards": self._shards, "meta": self.meta}
        path = self.folder / "index.json"
        _atomic_write_bytes(path, lambda f: f.write(json.dumps(index, indent=1).encode()))
        self._closed = True
        return path

    def __enter__(self) -> "ShardWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()


@dataclass(frozen=True)
class TrainsetIndex:
    """The parsed ``index.json`` of a training-set folder."""

    folder: Path
    n: int
    image_hw: tuple[int, int]
    horizon: int
    shards: tuple[tuple[str, int], ...]
    """(file name, samples) per shard."""
    meta: dict


def read_index(folder: str | Path) -> TrainsetIndex:
    """Parse and check ``folder/index.json``; raises :class:`TrainsetFormatError` naming the problem."""
    folder = Path(folder)
    path = folder / "index.json"
    if not path.is_file():
        raise TrainsetFormatError(f"{path}: missing; the folder is not a finished training set (rerun randomize)")
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise TrainsetFormatError(f"{path}: not valid JSON ({e}); rerun randomize") from e
    if d.get("format") != FORMAT:
        raise TrainsetFormatError(f"{path}: format {d.get('format')!r}, expected {FORMAT!r}")
    try:
        shards = tuple((str(s["file"]), int(s["n"])) for s in d["shards"])
        idx = TrainsetIndex(folder, int(d["n"]), tuple(int(v) for v in d["image_hw"]), int(d["horizon"]),
                            shards, dict(d.get("meta", {})))
    except (KeyError, TypeError, ValueError) as e:
        raise TrainsetFormatError(f"{path}: missing or malformed key ({e!r}); rerun randomize") from e
    if sum(n for _, n in shards) != idx.n or idx.n < 1:
        raise TrainsetFormatError(f"{path}: n={idx.n} but shards hold {sum(n for _, n in shards)}")
    for f, _ in shards:
        if not (folder / f).is_file():
            raise TrainsetFormatError(f"{folder / f}: listed in index.json but missing")
    return idx


def load_shard(folder: str | Path, file: str, index: TrainsetIndex | None = None) -> dict[str, np.ndarray]:
    """All arrays of one shard, fully read into memory (see the module table)."""
    path = Path(folder) / file
    with np.load(path, allow_pickle=False) as z:
        missing = set(FIELDS) - set(z.files)
        if missing:
            raise TrainsetFormatError(f"{path}: missing arrays {sorted(missing)}")
        arrays = {k: z[k] for k in FIELDS}
    if index is not None:
        spec = _fields(index.image_hw, index.horizon)
        for k, (dtype, shape) in spec.items():
            a = arrays[k]
            if a.dtype != dtype or a.shape[1:] != shape:
                raise TrainsetFormatError(f"{path}: {k} is {a.dtype}{a.shape}, expected {dtype} (n, *{shape})")
    return arrays


def split_mask(step: np.ndarray, split: str, val_every: int) -> np.ndarray:
    """Rows of a shard in ``split``: validation is every ``val_every``-th demonstration step
    (``step % val_every == 0``); ``val_every = 0`` puts everything in train."""
    if split == "all":
        return np.ones(step.shape, dtype=bool)
    val = (step % val_every == 0) if val_every > 0 else np.zeros(step.shape, dtype=bool)
    return val if split == "val" else ~val


Batch = dict[str, np.ndarray]
