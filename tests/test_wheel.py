"""The wheel, as a new user gets it (issue 33): built with ``pip wheel``, installed with
``--no-deps`` into a fresh virtual environment that sees this environment's packages (numpy,
torch…) after its own, and run from empty folders. Nothing but ``tubenerf_flow`` lands at the top
of site-packages, the store goes in the working folder, the packaged pipeline.toml is in use (an
unknown profile is refused), ``init`` writes the file the next run uses, and a stage's key is the
one the checkout computes."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

import tubenerf_flow
from tubenerf_flow.flow.codedeps import CodeIndex

REPO = Path(__file__).resolve().parents[1]
NOT_SOURCE = (".git", ".venv", "artifacts", "build", "*.egg-info", "__pycache__", ".pytest_cache", "tests", "benchmarks")


def _clean_env() -> dict:
    """This environment without what points a process at the checkout or its store."""
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "TUBENERF_STORE")}


def _run(cmd: list, cwd: Path, **kw) -> subprocess.CompletedProcess:
    env = _clean_env()
    env.update(kw.pop("env", {}))
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, cwd=cwd, env=env, timeout=300, **kw)


def _ok(p: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert p.returncode == 0, p.stdout + p.stderr
    return p


@pytest.fixture(scope="module")
def wheel_env(tmp_path_factory) -> tuple[Path, Path]:
    """(the new environment's bin/, its site-packages) with the wheel of this checkout installed."""
    base = tmp_path_factory.mktemp("wheel")
    src = base / "src"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(*NOT_SOURCE))  # pip wheel builds in the tree
    _ok(_run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", base / "dist", src], base))
    wheel = next((base / "dist").glob("tubenerf_flow-*.whl"))
    venv = base / "venv"
    _ok(_run([sys.executable, "-m", "venv", "--without-pip", venv], base))
    py = venv / "bin" / "python"
    _ok(_run([sys.executable, "-m", "pip", "--python", py, "install", "--no-deps", "-q", wheel], base))
    site = Path(_ok(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], base)).stdout.strip())
    (site / "test-env.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")  # after the install: pip never sees it
    return venv / "bin", site


def test_the_wheel_installs_one_package_with_the_stages_and_the_config_inside(wheel_env):
    _, site = wheel_env
    assert {p.name for p in site.iterdir() if p.suffix != ".pth"} == {
        "tubenerf_flow", f"tubenerf_flow-{tubenerf_flow.__version__}.dist-info"}
    pkg = site / "tubenerf_flow"
    want = {f"tubenerf_flow/{p.relative_to(REPO / 'tubenerf_flow').as_posix()}" for p in (REPO / "tubenerf_flow").rglob("*.py")}
    want |= {f"tubenerf_flow/stages/{p.name}" for p in (REPO / "stages").glob("*.py")}
    assert want <= {p.relative_to(site).as_posix() for p in pkg.rglob("*.py")}
    assert (pkg / "pipeline.toml").read_bytes() == (REPO / "pipeline.toml").read_bytes()


def test_a_new_user_runs_the_tiny_tube_from_an_empty_folder(wheel_env, tmp_path):
    bin_, site = wheel_env
    tool = bin_ / "tubenerf-flow"
    empty = tmp_path / "empty"
    empty.mkdir()
    r = _ok(_run([tool, "run", "tube", "--profile", "tiny", "--json"], empty))
    key = json.loads(r.stdout.splitlines()[-1])["key"]
    assert (empty / "artifacts" / "manifests" / "tube" / f"{key}.json").is_file()
    assert not list(site.rglob("artifacts")) and sorted(p.name for p in empty.iterdir()) == ["artifacts"]
    show = _ok(_run([tool, "show", "tube", "--profile", "tiny", "--json"], empty))
    assert f"config: {site / 'tubenerf_flow' / 'pipeline.toml'} (the packaged default" in show.stderr

    # the key (code digest included) is the one the checkout computes for the same selection
    checkout = _ok(_run([sys.executable, "-m", "tubenerf_flow.cli", "status", "tube", "--profile", "tiny", "--json",
                         "--project", REPO, "--store", tmp_path / "checkout-store"], tmp_path, env={"PYTHONPATH": str(REPO)}))
    assert json.loads(show.stdout)["parts"]["code"] == CodeIndex(REPO).digest(REPO / "stages" / "tube.py")
    assert json.loads(checkout.stdout)["key"] == key

    bad = _run([tool, "run", "tube", "--profile", "nosuch"], empty)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert "--profile 'nosuch': no [profiles.nosuch]" in bad.stderr and "profiles: paper, quick, tiny" in bad.stderr

    version = _ok(_run([tool, "--version"], empty)).stdout.splitlines()
    assert version[0] == f"tubenerf-flow {tubenerf_flow.__version__}" and any(v.split()[0] == "torch" for v in version[2:])

    # `init`, edited, is the file the next run uses (its store beside it)
    mine = tmp_path / "mine"
    mine.mkdir()
    _ok(_run([tool, "init"], mine))
    cfg = mine / "pipeline.toml"
    cfg.write_text(cfg.read_text().replace("mc_trajectories = 500", "mc_trajectories = 400"))
    r = _ok(_run([tool, "run", "tube", "--profile", "tiny", "--json"], mine))
    assert json.loads(r.stdout.splitlines()[-1])["key"] != key
    m = json.loads(_ok(_run([tool, "show", "tube", "--profile", "tiny", "--json"], mine)).stdout)
    assert m["params"]["mc_trajectories"] == 400 and Path(m["output_path"]).is_relative_to(mine / "artifacts")

    # a code change names the file as the checkout names it
    stage = site / "tubenerf_flow" / "stages" / "tube.py"
    stage.write_text(stage.read_text() + "\nEDITED = 1\n")
    st = json.loads(_ok(_run([tool, "status", "tube", "--profile", "tiny", "--json"], empty)).stdout)
    assert st["state"] == "stale" and st["reasons"] == ["code stages/tube.py"]


def test_stage_functions_import_by_name_in_a_pool_worker(wheel_env, tmp_path):
    """A process pool's worker (forked by the fork server, or spawned) unpickles a stage's function by
    its module's name: the wheel has no top-level ``stages``, so the module is
    ``tubenerf_flow.stages.<name>`` there."""
    bin_, site = wheel_env
    py = bin_ / "python"
    dump = ("import pathlib, pickle, sys, tubenerf_flow; from tubenerf_flow.flow.graph import discover; "
            "specs = discover(pathlib.Path(tubenerf_flow.__file__).parent); sys.stdout.buffer.write(pickle.dumps(specs['render'].run))")
    env = _clean_env()  # the wheel's own package, as in _run (bytes on stdin, so not _run itself)
    dumped = subprocess.run([py, "-c", dump], capture_output=True, cwd=tmp_path, env=env)
    assert dumped.returncode == 0, dumped.stderr.decode()
    load = "import pickle, sys; f = pickle.loads(sys.stdin.buffer.read()); print(f.__module__, f.__code__.co_filename)"
    p = subprocess.run([py, "-c", load], input=dumped.stdout, capture_output=True, cwd=tmp_path, env=env)
    assert p.returncode == 0, p.stderr
    assert p.stdout.decode().split() == ["tubenerf_flow.stages.render", str(site / "tubenerf_flow" / "stages" / "render.py")]
    assert _run([py, "-c", "import stages"], tmp_path).returncode != 0


def test_an_installed_layout_names_and_digests_every_stage_as_the_checkout(tmp_path):
    """The code digest from site-packages (``tubenerf_flow/`` with ``stages/`` inside) equals the
    checkout's, file names included, for every stage; nothing else in site-packages enters it."""
    site = tmp_path / "site-packages"
    shutil.copytree(REPO / "tubenerf_flow", site / "tubenerf_flow", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(REPO / "stages", site / "tubenerf_flow" / "stages", ignore=shutil.ignore_patterns("__pycache__"))
    (site / "numpy").mkdir()  # another distribution beside the package, which the stages import
    (site / "numpy" / "__init__.py").write_text("x = 1\n")
    checkout, installed = CodeIndex(REPO), CodeIndex(site / "tubenerf_flow")
    for f in sorted((REPO / "stages").glob("*.py")):
        want = checkout.digest(f)
        assert installed.digest(site / "tubenerf_flow" / "stages" / f.name) == want, f.name
        assert f"stages/{f.name}" in want and any(k.startswith("tubenerf_flow/") for k in want)
