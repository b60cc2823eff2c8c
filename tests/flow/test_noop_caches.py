"""What a no-op run skips, and that what it skips is still noticed when it changes: pipeline.toml is
read back from the store's cache (no TOML parser imported) until the file changes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _imported(toy, *args: str) -> set[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.run([sys.executable, "-X", "importtime", "-m", "tubenerf_flow.cli", *toy.cmd(*args)[3:]],
                       capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    return {line.split("|")[-1].strip() for line in p.stderr.splitlines() if line.startswith("import time:")}


def test_a_noop_reads_pipeline_toml_from_the_cache_until_it_changes(toy):
    assert toy.cli("run", "i", "--json").rc == 0
    # the build saved the parsed file in the store's cache once the store was checked and written
    assert "tomllib" not in _imported(toy, "run", "i")
    assert "tomllib" not in _imported(toy, "status")
    toml = toy.root / "pipeline.toml"
    toml.write_text(toml.read_text().replace("[profiles.quick.a]\nsize = 3", "[profiles.quick.a]\nsize = 4"))
    st = {e["stage"]: e for e in toy.cli("status", "--json").events}
    assert st["a"]["reasons"] == ["params.a.size 3→4"]
    toml.write_text(toml.read_text() + "\n[profiles.quick.a\n")
    r = toy.cli("status")
    assert r.rc == 2 and "pipeline.toml:" in r.stderr and "not valid TOML" in r.stderr and "Traceback" not in r.stderr


def test_dag_on_a_new_store_creates_nothing_there(toy):
    assert toy.cli("dag").rc == 0
    assert not toy.store.exists()
