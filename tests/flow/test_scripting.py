"""Every verb scriptable (issue 33): ``--json`` on dag, params, gc and verify, ``gc --dry-run``,
``--config``, an unknown ``--profile`` refused by every verb, ``init`` and ``--version``."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

from test_repair import _rot
from toykit import REPO, listing

TOY_STAGES = list("abcdefghi")


def _lines(r) -> list[dict]:
    assert r.rc == 0, r.stderr
    return [json.loads(line) for line in r.stdout.splitlines()]


def test_dag_json_is_the_graph_that_dot_draws(toy):
    rows = _lines(toy.cli("dag", "--json"))
    assert [r["stage"] for r in rows] == TOY_STAGES
    edges = {(i, r["stage"]) for r in rows for i in r["inputs"]}
    assert edges == set(re.findall(r'"(\w+)" -> "(\w+)"', toy.cli("dag", "--dot").stdout))
    assert all(set(r["optional"]) <= set(r["inputs"]) and r["doc"] for r in rows)


def test_params_json_has_every_key_with_its_default_type_and_doc(toy):
    rows = {r["stage"]: r for r in _lines(toy.cli("params", "--json", "--profile", "quick"))}
    assert list(rows) == TOY_STAGES
    text = toy.cli("params").stdout
    keys = [f"{r['stage']}.{p['key']}" for r in rows.values() for p in r["params"]]
    assert keys == re.findall(r"^  (\w+\.\w+) = ", text, re.M)
    assert all(p["type"] and p["doc"] in text for r in rows.values() for p in r["params"])
    assert next(p for p in rows["a"]["params"] if p["key"] == "size")["default"] == 1  # the default, not quick's 3


def test_gc_dry_run_lists_what_gc_then_removes_and_touches_nothing(toy):
    assert toy.cli("run", "i", "--json", "-s", "a.n=2").rc == 0
    assert toy.cli("run", "i", "--json").rc == 0
    before = listing(toy.store)
    dry = json.loads(toy.cli("gc", "--dry-run", "--keep-last", "0", "--json").stdout)
    assert listing(toy.store) == before
    assert dry["dry_run"] is True and dry["entries"]
    assert dry["freed_bytes"] == sum(e["bytes"] for e in dry["entries"]) > 0
    assert {e["path"].split("/")[0] for e in dry["entries"]} >= {"manifests", "objects", "logs"}
    text = toy.cli("gc", "--dry-run", "--keep-last", "0")
    assert text.rc == 0 and [line.split()[2] for line in text.stdout.splitlines()[:-1]] == [e["path"] for e in dry["entries"]]
    assert text.stdout.splitlines()[-1].startswith(f"would free ") and f"({len(dry['entries'])} entries)" in text.stdout
    real = json.loads(toy.cli("gc", "--keep-last", "0", "--json").stdout)
    assert real["dry_run"] is False and real["entries"] == dry["entries"]
    assert not any((toy.store / e["path"]).exists() for e in real["entries"])
    assert toy.cli("status", "--json").statuses() == {s: "fresh" for s in TOY_STAGES}
    assert json.loads(toy.cli("gc", "--dry-run", "--json").stdout)["entries"] == []


def test_verify_json_names_the_corrupted_artifact(complete):
    clean = json.loads(complete.cli("verify", "--json").stdout)
    assert clean == {"store": str(complete.store.resolve()), "verified": 9, "corrupted": [], "foreign": [],
                     "repaired": [], "not_repaired": []}
    key = json.loads(complete.cli("show", "e", "--json").stdout)["key"]
    _rot(complete, "e")
    v = complete.cli("verify", "--json")
    assert v.rc == 1
    report = json.loads(v.stdout)
    assert [(c["stage"], c["key"], c["state"]) for c in report["corrupted"]] == [("e", key, "moved")]
    assert (complete.store / report["corrupted"][0]["path"]).is_dir()
    fixed = complete.cli("verify", "--json", "--repair")
    assert fixed.rc == 0, fixed.stderr
    report = json.loads(fixed.stdout)
    assert report["corrupted"][0]["state"] == "missing" and report["repaired"] == [{"stage": "e", "key": key}]
    assert json.loads(complete.cli("verify", "--json").stdout)["corrupted"] == []


@pytest.mark.parametrize("verb", [("dag",), ("params",), ("status",), ("gc", "--dry-run"), ("run", "a", "--dry-run")],
                         ids=lambda v: v[0])
def test_every_verb_refuses_an_unknown_profile_naming_the_profiles(toy, verb):
    r = toy.cli(*verb, "--profile", "nosuch")
    assert r.rc == 2 and "Traceback" not in r.stderr
    assert f"--profile 'nosuch': no [profiles.nosuch] in {toy.root / 'pipeline.toml'}; profiles: quick, tiny" in r.stderr


def test_config_flag_replaces_the_project_file(toy, tmp_path):
    other = tmp_path / "other.toml"
    other.write_text('default_profile = "wide"\n\n[profiles.wide.a]\nsize = 7\n')
    assert toy.cli("status", "--profile", "wide").rc == 2
    r = toy.cli("status", "a", "--json", "--config", str(other))
    assert r.rc == 0 and f"config: {other}" in r.stderr
    assert toy.cli("run", "a", "--json", "--config", str(other)).rc == 0
    assert json.loads(toy.cli("show", "a", "--json", "--config", str(other)).stdout)["params"]["size"] == 7
    missing = toy.cli("status", "--config", str(tmp_path / "nope.toml"))
    assert missing.rc == 2 and f"--config {tmp_path / 'nope.toml'}: no such file" in missing.stderr


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "TUBENERF_STORE"}
    env["PYTHONPATH"] = str(REPO)
    return subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", *args], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=120)


def _key(r: subprocess.CompletedProcess, stage: str) -> str:
    assert r.returncode == 0, r.stderr
    return next(e["key"] for e in map(json.loads, r.stdout.splitlines()) if e["stage"] == stage)


def test_init_writes_the_file_the_next_commands_use_and_never_overwrites_it(tmp_path):
    home = tmp_path / "flights"
    r = _cli("init", str(home), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    cfg = home / "pipeline.toml"
    assert cfg.read_text().startswith("# pipeline.toml, written by `tubenerf-flow init`")
    assert cfg.read_text().endswith((REPO / "pipeline.toml").read_text())
    again = _cli("init", cwd=home)
    assert again.returncode == 2 and "init never overwrites one" in again.stderr
    # found from a subfolder as git finds .git; unedited, the keys are the checkout's, with the store beside it
    sub = home / "a" / "b"
    sub.mkdir(parents=True)
    status = _cli("status", "tube", "--profile", "tiny", "--json", cwd=sub)
    assert f"config: {cfg}" in status.stderr
    checkout = _cli("status", "tube", "--profile", "tiny", "--json", "--project", str(REPO), "--store",
                    str(tmp_path / "s"), cwd=tmp_path)
    assert _key(status, "tube") == _key(checkout, "tube")
    cfg.write_text(cfg.read_text().replace("mc_trajectories = 500", "mc_trajectories = 400"))
    assert _key(_cli("status", "tube", "--profile", "tiny", "--json", cwd=sub), "tube") != _key(checkout, "tube")


def test_version_names_the_package_and_the_keyed_libraries(tmp_path):
    import tubenerf_flow

    r = _cli("--version", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == f"tubenerf-flow {tubenerf_flow.__version__}"
    libs = dict(line.split() for line in lines[2:])
    assert {"numpy", "torch", "pycolmap"} <= set(libs)
    assert libs["numpy"] == metadata.version("numpy")
