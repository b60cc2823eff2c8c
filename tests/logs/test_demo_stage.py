"""The demo stage through the CLI: importing a foreign flight (what its log and metrics say, how it
refuses, what `show` shows for it) and the built-in demo's reproducibility (issue 23, item 7)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from tubenerf_flow.logs.mcap_io import builtin_world, read_demo_mcap

from .foreign import jpeg, write_foreign
from .synthetic import H, N_IMAGES, W, make_log

REPO = Path(__file__).resolve().parents[2]


def cli(store: Path, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", *args, "--store", str(store)], capture_output=True,
                          text=True, timeout=timeout, cwd=REPO, env=env)


def show(store: Path, *sel: str) -> dict:
    r = cli(store, "show", "demo", "--json", "--profile", "tiny", *sel)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def _flight_with_a_late_image(path: Path, seed: int = 0) -> Path:
    log = make_log(seed)
    t = np.append(log.image_t_s, float(log.est_t_s[-1]) + 0.037)
    return write_foreign(path, replace(log, image_t_s=t, images_jpeg=log.images_jpeg + [jpeg(W, H, seed=7)]))


def test_import_logs_what_no_crc_protects_and_what_it_dropped_once(tmp_path: Path) -> None:
    store, flight = tmp_path / "store", _flight_with_a_late_image(tmp_path / "flight.mcap")
    r = cli(store, "run", "demo", "--profile", "tiny", "-s", f"demo.source={flight}", "--json")
    assert r.returncode == 0, r.stderr
    m = show(store, "-s", f"demo.source={flight}")
    assert m["metrics"]["images_dropped"] == 1 and m["metrics"]["images"] == N_IMAGES
    assert any("no data-section CRC" in p for p in m["metrics"]["crc_unprotected"])
    stored = read_demo_mcap(Path(m["output_path"]) / "demo.mcap")  # the flight in the contract's own form:
    assert stored.n_images == N_IMAGES and builtin_world(stored) is None  # the late image dropped, never a world
    log = Path(m["log_path"]).read_text()
    assert log.count("accepted without CRC protection") == 1 and log.count("dropped 1 images") == 1


def test_import_refusals_name_the_demo_parameter(tmp_path: Path) -> None:
    store = tmp_path / "store"
    log = make_log()
    few = write_foreign(tmp_path / "nine.mcap", replace(log, image_t_s=log.image_t_s[:9], images_jpeg=log.images_jpeg[:9]))
    r = cli(store, "run", "demo", "--profile", "tiny", "-s", f"demo.source={few}")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "9 images" in r.stderr and "fewer than the minimum 10" in r.stderr and "lower -s demo.min_images" in r.stderr
    assert cli(store, "run", "demo", "--profile", "tiny", "-s", f"demo.source={few}", "-s", "demo.min_images=9").returncode == 0
    late = _flight_with_a_late_image(tmp_path / "late.mcap")
    r = cli(store, "run", "demo", "--profile", "tiny", "-s", f"demo.source={late}", "-s", "demo.images_outside_poses=refuse")
    assert r.returncode == 2 and f"1 of {N_IMAGES + 1} images lie outside" in r.stderr
    assert "-s demo.images_outside_poses=drop" in r.stderr


def test_show_never_passes_off_another_selections_manifest(tmp_path: Path) -> None:
    store = tmp_path / "store"
    a, b = write_foreign(tmp_path / "a.mcap", make_log(1)), write_foreign(tmp_path / "b.mcap", make_log(2))
    assert cli(store, "run", "demo", "--profile", "tiny", "-s", f"demo.source={a}").returncode == 0
    assert show(store, "-s", f"demo.source={a}")["params"]["source"] == str(a)
    r = cli(store, "show", "demo", "--profile", "tiny", "-s", f"demo.source={b}")
    assert r.returncode == 2 and "demo has not been built for this selection" in r.stderr
    assert "params.demo.source" in r.stderr and "Traceback" not in r.stderr
    # an upstream stage's parameters differ: the same, named by the stage that changed, whether that
    # stage was never built for them or was (then only the input digest tells the demo apart)
    other_tube = ("-s", f"demo.source={a}", "-s", "tube.w_bar_weight_frac=0.25")
    for _ in range(2):
        r = cli(store, "show", "demo", "--profile", "tiny", *other_tube)
        assert r.returncode == 2 and "tube: params.tube.w_bar_weight_frac" in r.stderr, r.stderr
        assert cli(store, "run", "tube", "--profile", "tiny", *other_tube).returncode == 0
    assert show(store, "-s", f"demo.source={a}")["state"] == "fresh"  # the selection that was built: shown


@pytest.mark.slow
def test_the_builtin_demo_gives_the_same_bytes_in_two_stores(tiny_build, tmp_path: Path) -> None:
    """The session's tiny build (tests/conftest.py) and a run of demo alone into an empty store."""
    r = cli(tmp_path / "two", "run", "demo", "--profile", "tiny")
    assert r.returncode == 0, r.stderr
    digests, files = [], []
    for store in (tiny_build.store, tmp_path / "two"):
        m = show(store)
        digests.append(m["output_digest"])
        files.append(Path(m["output_path"]) / "demo.mcap")
        assert m["metrics"]["mpc_ms_mean"] > 0  # the solve times stay in the metrics
    assert files[0].read_bytes() == files[1].read_bytes() and digests[0] == digests[1]
    with open(files[0], "rb") as f:
        steps = [json.loads(m.data) for _, ch, m in make_reader(f).iter_messages(topics=["/expert/step"])]
    assert steps and not any("solve_ms" in s for s in steps)
