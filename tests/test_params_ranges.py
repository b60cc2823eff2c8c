"""Every numeric stage parameter declares its range beside its field (``Annotated[int, Range(1, 300)]``).
The cases are generated from those declarations: each bound, just inside and just outside it (and a
value off the step, a tuple of the wrong length); the engine accepts the ones inside and refuses the
others naming the key and the range, and the CLI refuses them at validation, before any stage runs
(exit 2, one line). The checks a range cannot state (one value against another) have their own rows."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import typing
from pathlib import Path

import pytest

from tubenerf_flow.flow.config import ConfigError, PipelineConfig, Resolver
from tubenerf_flow.flow.graph import discover
from tubenerf_flow.flow.ranges import check_ranges

REPO = Path(__file__).resolve().parents[1]
SPECS = discover(REPO)
RESOLVER = Resolver(SPECS, PipelineConfig(REPO / "no-such-pipeline.toml", {}))
"""The stages' own defaults, no profile: each case sets one key."""


def _numeric(t) -> bool:
    t = next((a for a in typing.get_args(t) if a is not type(None)), t) if type(None) in typing.get_args(t) else t
    return t in (int, float) or (typing.get_origin(t) is tuple and typing.get_args(t)[0] in (int, float))


NUMERIC = [(s.name, f) for s in SPECS.values() for f in s.fields if _numeric(f.type)]


def _cases(f) -> list[tuple[object, bool]]:
    """(value, inside its range) at and beside each bound of the field ``f``."""
    r, default = f.range, f.default
    is_tuple = isinstance(default, tuple)
    integer = (type(default[0]) if is_tuple else type(default)) is int
    nudge = (lambda x, d: x + d) if integer else (lambda x, d: math.nextafter(x, d * math.inf))
    out = []
    for bound, is_open, d in ((r.lo, r.open_lo, -1), (r.hi, r.open_hi, 1)):
        if bound is not None:
            out += [(bound, not is_open), (nudge(bound, d), False), (nudge(bound, -d * (r.step or 1)), True)]
    if r.step and r.step > 1:
        out.append((r.lo + 1, False))
    out = [(type(default[0] if is_tuple else default)(v), ok) for v, ok in out]
    if is_tuple:  # every item at the value (the checks between items still hold)
        out = [((v,) * len(default), ok) for v, ok in out]
        if r.n is not None:
            out += [(default[:-1], False), (default + default[-1:], False)]
    return out


CASES = [(f"{stage}.{f.name}", v, ok) for stage, f in NUMERIC if f.range for v, ok in _cases(f)]


def _set(name: str, value) -> str:
    shown = f"[{', '.join(map(repr, value))}]" if isinstance(value, tuple) else repr(value)
    return f"{name}={shown}"


def test_every_numeric_parameter_declares_its_range():
    assert [f"{stage}.{f.name}" for stage, f in NUMERIC if f.range is None] == []


def test_the_defaults_are_inside_every_range():
    assert RESOLVER.variants("quick", [])
    for stage, f in NUMERIC:
        assert f.range.refusal(f.name, f.default) is None, f"{stage}.{f.name}"


@pytest.mark.parametrize("name, value, inside", CASES, ids=[f"{_set(n, v)}-{'in' if ok else 'out'}" for n, v, ok in CASES])
def test_each_bound_is_accepted_inside_and_refused_outside_naming_key_and_range(name, value, inside):
    stage, key = name.split(".")
    rng = str(next(f.range for f in SPECS[stage].fields if f.name == key))
    if inside:  # as the stage's Params (a key that another stage's setting derives cannot be set with -s)
        check_ranges(SPECS[stage].params_cls(**{key: value}))
        return
    with pytest.raises(ConfigError) as e:
        RESOLVER.variants("quick", [_set(name, value)])
    assert f"{key} must be {rng}, got " in str(e.value)


# What a range cannot say: one value against another (stage.key -> values refused, each on its own).
BETWEEN: dict[str, list] = {
    "tube.flight_lo_m": [(6.2, -5.0, 0.3)],
    "tube.flight_hi_m": [(-6.2, 5.0, 4.5)],
    "nerf.steps": [(300, 1200)],
    "nerf.voxel_m": [(0.032, 0.064, 0.128)],
    "colmap.loop_detection": [True],
    "colmap.refine_intrinsics": [False],
    "randomize.solarize_threshold": [(0.7, 0.6)],
    "train.wind_weight_frac": [(0.2, 0.1)],
    "evaluate.wind_weight_frac": [(0.2, 0.1)],
}
BETWEEN_CASES = [(n, v) for n, vs in BETWEEN.items() for v in vs]


@pytest.mark.parametrize("name, value", BETWEEN_CASES, ids=[_set(n, v) for n, v in BETWEEN_CASES])
def test_a_check_between_values_refuses_naming_the_key(name, value):
    overrides = [_set(name, value)] + (["colmap.use_calibration_prior=false"] if name == "colmap.refine_intrinsics" else [])
    with pytest.raises(ConfigError) as e:
        RESOLVER.variants("quick", overrides)
    assert name.split(".")[1] in str(e.value)


@pytest.mark.parametrize("override", ["nerf.batch_rays=-1", "demo.jpeg_quality=0", "tube.seed=-1",
                                      "nerf.box_margin_m=nan", "render.rot_sigma_deg=inf"])
def test_the_cli_refuses_it_at_validation_before_any_stage_runs(tmp_path, override):
    store = tmp_path / "store"
    p = subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", "run", "train", "--profile", "tiny",
                        "-s", override, "--project", str(REPO), "--store", str(store)],
                       capture_output=True, text=True, timeout=120, env=dict(os.environ, PYTHONPATH=str(REPO)))
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert p.returncode == 2 and len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    assert override.split("=")[0].split(".")[1] in lines[0]
    assert not store.exists()  # nothing ran: the store was not even created


def test_a_cuda_device_on_a_machine_without_one_is_refused_before_any_stage_runs(tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA: --device cuda is valid here")
    store = tmp_path / "store"
    p = subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", "run", "nerf", "--profile", "tiny", "--device", "cuda",
                        "--project", str(REPO), "--store", str(store)],
                       capture_output=True, text=True, timeout=120, env=dict(os.environ, PYTHONPATH=str(REPO)))
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert p.returncode == 2 and len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    assert "--device cuda" in lines[0] and "use --device cpu" in lines[0]
    assert not store.exists()
