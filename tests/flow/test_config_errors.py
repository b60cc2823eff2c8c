"""Bad configuration exits 2 with one line naming the key, the value and what is allowed."""

from __future__ import annotations

import pytest


def _one_clean_line(r):
    assert r.rc == 2, (r.rc, r.stderr)
    assert "Traceback" not in r.stderr
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, r.stderr
    return lines[0]


@pytest.mark.parametrize("override, expected", [
    ("e.nn=3", "unknown key `e.nn` (did you mean `n`?)"),
    ("ee.n=3", "unknown stage `ee`"),
    ("e.n=three", "-s e.n = 'three': expected int"),
    ("e.n=-1", "n must be >= 0, got -1"),
    ("e.sleep_s=true", "expected float"),
    ("en=3", "expected stage.key=value"),
])
def test_bad_overrides(toy, override, expected):
    line = _one_clean_line(toy.cli("run", "i", "-s", override))
    assert expected in line


def test_bad_profile_and_toml(toy):
    line = _one_clean_line(toy.cli("status", "--profile", "quik"))
    assert "quik" in line and "did you mean `quick`" in line
    cfg = toy.root / "pipeline.toml"
    cfg.write_text(cfg.read_text() + "\n[profiles.quick.e]\nnn = 2\n")
    line = _one_clean_line(toy.cli("run", "i"))
    n_lines = len(cfg.read_text().splitlines())
    assert f"pipeline.toml:{n_lines} [profiles.quick.e] nn" in line and "`e.nn`" in line
    cfg.write_text("this is = not [toml")
    line = _one_clean_line(toy.cli("run", "i"))
    assert "pipeline.toml:1: not valid TOML" in line


def test_unknown_target(toy):
    assert "unknown stage `zz`" in _one_clean_line(toy.cli("run", "zz"))


def test_a_stage_without_type_hint_is_refused_with_the_fix(toy):
    (toy.root / "stages" / "j.py").write_text(
        "from dataclasses import dataclass\n@dataclass(frozen=True)\nclass Params:\n    pass\n"
        "def run(ctx, params, i):\n    pass\n")
    line = _one_clean_line(toy.cli("status"))
    assert "stages/j.py" in line and "`i: Artifact`" in line
