"""`tubenerf-flow params` documents every parameter of every stage of the real project."""

from __future__ import annotations

import dataclasses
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


def test_params_verb_lists_the_inherited_fields():
    p = subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", "params", "--markdown"], capture_output=True,
                       text=True, cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert p.returncode == 0, p.stderr
    assert "| `randomize.noise_p` | float | `0.3` | Probability of additive Gaussian noise. |" in p.stdout
    assert "`randomize.seed`" in p.stdout and "`demo.noise_scale`" in p.stdout
