"""`tubenerf-flow params` documents every parameter of every stage of the real project."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

from tubenerf_flow.flow.graph import field_docs, load_stage

REPO = Path(__file__).resolve().parents[1]


def test_every_stage_field_has_its_docstring_including_inherited_ones():
    for file in sorted((REPO / "stages").glob("*.py")):
        spec = load_stage(file.stem, file)
        docs = field_docs(spec)
        for f in dataclasses.fields(spec.params_cls):
            assert docs[f.name].strip(), f"{file.name}: Params.{f.name}"
    randomize = load_stage("randomize", REPO / "stages" / "randomize.py")
    assert {"noise_p", "blur_sigma_px", "enabled", "seed"} <= set(field_docs(randomize))


def _params(*args: str) -> str:
    p = subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", "params", *args], capture_output=True,
                       text=True, cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert p.returncode == 0, p.stderr
    return p.stdout


def test_params_verb_lists_the_inherited_fields_with_their_ranges():
    out = _params("--markdown")
    assert "| `randomize.noise_p` | float | `0.3` | in [0, 1] | Probability of additive Gaussian noise. |" in out
    assert "| `colmap.overlap` | int | `10` | >= 1 | Sequential matching: each frame is matched" in out
    assert "| `demo.image_width` | int | `640` | a multiple of 4 in [64, 1920] |" in out
    assert "| `nerf.alpha_init` | float | `0.0001` | in (0, 1) |" in out  # from the library's NerfConfig
    assert "| `randomize.enabled` | bool | `True` |  |" in out  # no range where none applies
    assert "`randomize.seed`" in out and "`demo.noise_scale`" in out


def test_params_json_gives_each_range_as_printed():
    rows = {(d["stage"], p["key"]): p for d in map(json.loads, _params("--json").splitlines()) for p in d["params"]}
    assert rows["tube", "v_3sigma"]["range"] == "8 values, each >= 0"
    assert rows["render", "eps_bar"]["range"] == "in (0, 1]" and rows["colmap", "camera_model"]["range"] is None
