"""Saving and loading a fitted field: a plain state dict plus JSON (never a pickle).

A folder holds ``field.pt`` (``torch.save(field.state_dict())``: the allocated vertices, the
voxel table, the environment map, the occupancy grid) and ``field.json`` (the box, the grid
geometry, the sampling, and optionally the camera and the :class:`NerfConfig` it was fitted with).
Files are written to a temporary name and renamed, so a crash leaves no half-written field.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch

from tubenerf_flow.camera import Camera
from tubenerf_flow.nerf.field import Field, NerfError
from tubenerf_flow.nerf.train import NerfConfig

WEIGHTS, META = "field.pt", "field.json"
FORMAT = 1


def save(field: Field, folder: str | Path, camera: Camera | None = None, config: NerfConfig | None = None) -> Path:
    """Write the field (and the camera and config it came with) into ``folder``; returns it."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    meta = {"format": FORMAT, "field": field.meta(),
            "camera": camera.to_json() if camera is not None else None,
            "config": config.to_json() if config is not None else None}
    tmp = folder / (WEIGHTS + ".tmp")
    torch.save({k: v.detach().cpu() for k, v in field.state_dict().items()}, tmp)
    os.replace(tmp, folder / WEIGHTS)
    tmp = folder / (META + ".tmp")
    tmp.write_text(json.dumps(meta, indent=1, sort_keys=True))
    os.replace(tmp, folder / META)
    return folder


def read_meta(folder: str | Path) -> dict:
    """The JSON side of a saved field (box, grid, camera, config)."""
    path = Path(folder) / META
    if not path.is_file():
        raise NerfError(f"{path} not found: pass the folder written by tubenerf_flow.nerf.io.save")
    meta = json.loads(path.read_text())
    if meta.get("format") != FORMAT:
        raise NerfError(f"{path} has format {meta.get('format')!r}, this code reads {FORMAT}: refit the field")
    return meta


def load(folder: str | Path, device: str | torch.device = "cpu") -> Field:
    """The field saved in ``folder``, on ``device`` (weights read with ``weights_only=True``)."""
    meta = read_meta(folder)
    path = Path(folder) / WEIGHTS
    if not path.is_file():
        raise NerfError(f"{path} not found: the folder holds {META} but no weights; save the field again")
    state = torch.load(path, map_location=device, weights_only=True)
    field = Field.from_meta(meta["field"], device)
    field.load_state_dict(state)
    field.after_load()
    return field


def load_camera(folder: str | Path) -> Camera | None:
    """The camera saved beside the field, if any."""
    cam = read_meta(folder).get("camera")
    return Camera.from_json(cam) if cam is not None else None


def load_config(folder: str | Path) -> NerfConfig | None:
    """The configuration the field was fitted with, if saved."""
    cfg = read_meta(folder).get("config")
    return NerfConfig.from_json(cfg) if cfg is not None else None
