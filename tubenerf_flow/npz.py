"""Byte-reproducible ``.npz`` files.

``np.savez`` stamps every zip entry with the current time, so the same arrays saved twice
give different bytes, different artifact digests, and no early cutoff. :func:`save_npz` writes
the same layout (``np.load`` reads it) with a fixed entry time and sorted names.
"""

from __future__ import annotations

import os
import zipfile

import numpy as np

_EPOCH = (1980, 1, 1, 0, 0, 0)


def save_npz(path: str | os.PathLike | object, **arrays: np.ndarray) -> None:
    """Like ``np.savez`` (uncompressed), but identical arrays give identical bytes."""
    with zipfile.ZipFile(path, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_EPOCH)
            info.external_attr = 0o644 << 16
            with zf.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(arrays[name]), allow_pickle=False)
