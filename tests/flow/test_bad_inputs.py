"""Bad input of every kind (issue 25's two tables, issue 23's manifests): each is refused before any
stage runs with exit 2 and one line on stderr, no traceback, and the store listing unchanged; a
read-only store still serves the verbs that only read.

The permission cases need a user whom the file modes bind. As root, the CLI runs as ``nobody``
(``setpriv --reuid``) where that user can start this interpreter; where it cannot (an interpreter
under a private home), as root without the capabilities that override file permissions
(CAP_DAC_OVERRIDE and friends), which the kernel then checks as for any other user (a store chowned
to ``nobody`` is another user's). A read-only file system is simulated as root with ``chattr +i``
(immutable: even root cannot write).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from toykit import REPO, Result, copy_toy, listing
from toykit import refused as _refused

VERBS = [("run", "i"), ("status",), ("verify",), ("gc",)]
READ_VERBS = [("status",), ("show", "e"), ("verify",), ("run", "i")]  # a no-op run reads only


def _refused_untouched(toy, args, *words) -> str:
    before = listing(toy.store)
    line = _refused(toy.cli(*args), *words)
    assert listing(toy.store) == before
    return line


# --- the store folder itself ------------------------------------------------------------------
@pytest.mark.parametrize("verb", VERBS, ids=lambda v: v[0])
def test_a_store_that_is_a_file_or_lies_below_one(toy, verb):
    toy.store.write_text("not a folder")
    _refused_untouched(toy, verb, str(toy.store), "is a file, not a folder")
    below = toy.__class__(toy.root, toy.store / "sub")
    _refused(below.cli(*verb), str(toy.store), "is a file, so no folder can be made below it")
    assert toy.store.read_text() == "not a folder"


@pytest.mark.parametrize("verb", VERBS, ids=lambda v: v[0])
def test_a_folder_of_someone_elses_files_is_not_a_store(toy, verb):
    toy.store.mkdir()
    (toy.store / "objects").write_text("mine")
    (toy.store / "staging").mkdir()
    (toy.store / "staging" / "thesis.tex").write_text("mine too")
    _refused_untouched(toy, verb, "not a tubenerf-flow store", "objects", "tubenerf-store.json")


def test_gc_never_deletes_a_foreign_folder_shaped_like_a_store(toy):
    """Issue 23 item 5: objects/, staging/ and corrupt/ holding someone's files."""
    for d in ("objects", "staging", "corrupt"):
        (toy.store / d).mkdir(parents=True)
        (toy.store / d / "notes.txt").write_text(d)
    _refused_untouched(toy, ("gc", "--keep-last", "0"), "not a tubenerf-flow store")


@pytest.mark.parametrize("verb", [("gc",), ("verify", "--repair")], ids=lambda v: " ".join(v))
def test_maintenance_of_a_store_that_is_not_there(toy, verb):
    _refused_untouched(toy, verb, str(toy.store), "there is no store there")


def test_an_empty_folder_is_a_store_and_is_marked_on_first_write(toy):
    toy.store.mkdir()
    assert toy.cli("status").rc == 0 and os.listdir(toy.store) == []  # status writes nothing
    assert toy.cli("run", "a").rc == 0
    assert json.loads((toy.store / "tubenerf-store.json").read_text())["format"] == "tubenerf-store/1"


def test_a_store_from_before_the_marker_is_still_recognised(complete):
    (complete.store / "tubenerf-store.json").unlink()
    r = complete.cli("run", "i", "--json")
    assert r.rc == 0 and r.ran() == set(), r.stderr
    assert not (complete.store / "tubenerf-store.json").exists()  # a verb that only reads writes nothing
    assert complete.cli("run", "i", "--json", "-s", "h.n=2").ran() == {"h", "i"}
    assert (complete.store / "tubenerf-store.json").is_file()  # the first build marks it


# --- garbage and invalid manifests inside a complete store ----------------------------------
GARBAGE = {  # name: (path, bytes, the entry named)
    "binary manifest": ("manifests/e/" + "f" * 64 + ".json", b"\xff\xfe\x00garbage", None),
    "a stray file": ("manifests/e/notes.txt", b"hello", None),
    "a ref that is a number": ("refs/quick/a.json", b"5", None),
    "a file among objects": ("objects/README", b"hi", None),
    "an unknown folder": ("mine/data.bin", b"\x00\x01", "mine"),
    "a lock that is not one": ("locks/held", b"", None),
}


@pytest.mark.parametrize("name", GARBAGE)
def test_verify_and_gc_report_garbage_and_touch_nothing(complete, name):
    rel, data, named = GARBAGE[name]
    named = named or rel
    path = complete.store / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    before = listing(complete.store)
    v = complete.cli("verify")
    _refused(v, "did not write", f"first: {named}:")
    assert f"not the store's: {named}:" in v.stdout and "verified 9 artifacts: 0 corrupted" in v.stdout
    _refused(complete.cli("gc", "--keep-last", "0"), "nothing was deleted", f"first: {named}:")
    assert listing(complete.store) == before
    # the verbs that plan are not bothered: everything is still fresh
    assert set(complete.cli("status", "--json").statuses().values()) == {"fresh"}
    r = complete.cli("run", "i", "--json")
    assert r.rc == 0 and r.ran() == set(), r.stderr
    assert path.read_bytes() == data


MANIFESTS = {"invalid JSON": b'{"stage": "e", ', "a list": b"[]", "a stage only": b'{"stage": "nerf"}',
             "binary bytes": b"\x89PNG\r\n\x1a\n\xff\x00"}


@pytest.mark.parametrize("name", MANIFESTS)
def test_an_invalid_manifest_is_reported_and_rebuilt_never_a_crash(complete, name):
    """Issue 23 item 6: the current manifest of e replaced by bad bytes."""
    m = json.loads(complete.cli("show", "e", "--json").stdout)
    path = complete.store / "manifests" / "e" / f"{m['key']}.json"
    path.chmod(0o644)
    path.write_bytes(MANIFESTS[name])
    before = listing(complete.store)
    v = complete.cli("verify")
    _refused(v, "did not write", path.name)
    assert f"manifests/e/{path.name}" in v.stdout and "verified 8 artifacts" in v.stdout
    _refused(complete.cli("gc"), "nothing was deleted")
    st = complete.cli("status", "--json")
    assert st.rc == 0 and st.statuses()["e"] in ("stale", "missing") and st.statuses()["d"] == "fresh", st.stderr
    assert listing(complete.store) == before
    r = complete.cli("run", "i", "--json")
    assert r.rc == 0 and r.ran() == {"e"}, r.stderr  # same bytes: early cutoff spares f..i
    assert json.loads(path.read_text())["key"] == m["key"]  # the rebuild wrote a valid manifest in its place
    assert complete.cli("verify").rc == 0


def test_garbage_caches_are_ignored(complete):
    for name in ("code.json", "files.json"):
        (complete.store / "cache" / name).write_bytes(b'{"files": 7, "env": [1], "versions": []}')
    r = complete.cli("run", "i", "--json")
    assert r.rc == 0 and r.ran() == set(), r.stderr


# --- usage ---------------------------------------------------------------------------------
@pytest.mark.parametrize("args, words", [
    (("run", "i", "-j", "0"), ("-j must be >= 1, got 0",)),
    (("run", "i", "-j", "-2"), ("-j must be >= 1, got -2",)),
    (("run", "i", "-j", "two"), ("'two' is not a whole number",)),
    (("gc", "--keep-last", "-1"), ("--keep-last must be >= 0, got -1",)),
    (("run", "i", "--device", "nosuch"), ("--device 'nosuch'", "cpu, cuda, cuda:N or mps")),
    (("status", "--device", "cuda:x"), ("--device 'cuda:x'",)),
    (("run", "i", "--executor", "nosuch"), ("invalid choice",)),
])
def test_bad_usage_is_one_line(complete, args, words):
    _refused_untouched(complete, args, *words)


def test_a_bad_device_from_the_environment_is_named(complete):
    env = dict(os.environ, PYTHONPATH=str(REPO), TUBENERF_DEVICE="gpu0")
    p = subprocess.run(complete.cmd("status"), capture_output=True, text=True, env=env, timeout=60)
    _refused(Result(p.returncode, p.stdout, p.stderr), "TUBENERF_DEVICE", "'gpu0'")


# --- pipeline.toml -------------------------------------------------------------------------
TOML = {
    "invalid UTF-8": (b"default_profile = \"quick\"\n# caf\xe9\n", ("pipeline.toml:2", "not UTF-8", "save the file as UTF-8")),
    "a selector without a dot": (b'[presets.method.double]\ne = { n = 2 }\n', ("pipeline.toml:1", "stage.key")),
    "a selector naming no key": (b'[presets."i.mood".double]\ne = { n = 2 }\n', ("pipeline.toml:1", "`i.mood`", "did you mean `mode`")),
    "a bundle that is not a table": (b'[presets."i.mode"]\ndouble = 5\n', ("pipeline.toml:2", "a preset bundle is a table")),
    "a bundle naming a value of the wrong type": (b'[presets."e.n".two]\nd = { n = 2 }\n', ("pipeline.toml:1", "'two'", "expected int")),
    "a preset value of the wrong type": (b'[presets."i.mode".double]\ne = { n = "two" }\n', ("pipeline.toml:2", "n = 'two'", "expected int")),
    "a preset value outside its range in a table": (b'[presets."i.mode".double.e]\nn = 1.5\n', ("pipeline.toml:2", "expected int")),
    "an unknown executor kind": (b'[executor]\nkind = "sereal"\n', ("pipeline.toml:2", "kind = 'sereal'", "did you mean `serial`")),
    "an unknown executor key": (b'[executor]\nworker = 2\n', ("pipeline.toml:2", "did you mean `workers`")),
    "executor workers of zero": (b'[executor]\nworkers = 0\n', ("pipeline.toml:2", "int >= 1")),
    "an unknown pool start": (b'[executor]\nstart = "fork"\n', ("pipeline.toml:2", "start = 'fork'", "forkserver, spawn")),
    "an executor that is not a table": (b'executor = "ray"\n', ("pipeline.toml:1", "expected a table")),
    "a profile value outside its range": (b'[profiles.quick.e]\nn = -1\n', ("pipeline.toml:1", "[profiles.quick.e]", "n must be >= 0")),
    "a bad value in a profile not chosen": (b'[profiles.quick.a]\n[profiles.other.e]\nsleep_s = "long"\n', ("pipeline.toml:3", "expected float")),
    "a profile that is not a table": (b'[profiles]\nquick = 3\n', ("pipeline.toml:2", "expected a table of stages")),
    "a default profile that is not one": (b'default_profile = "quik"\n[profiles.quick.a]\nsize = 3\n', ("pipeline.toml:1", "'quik'")),
    "not TOML": (b"[profiles.quick\n", ("pipeline.toml:1", "not valid TOML")),
    "an unknown section": (b"[profile.quick.a]\nsize = 3\n", ("pipeline.toml:1", "did you mean `profiles`")),
}


@pytest.mark.parametrize("name", TOML)
def test_pipeline_toml_is_checked_whole_before_anything_runs(complete, name):
    data, words = TOML[name]
    (complete.root / "pipeline.toml").write_bytes(data)
    _refused_untouched(complete, ("run", "i"), *words)


def test_the_project_pipeline_toml_passes():
    from tubenerf_flow.flow.config import check_config, load_config
    from tubenerf_flow.flow.graph import discover

    check_config(load_config(REPO / "pipeline.toml"), discover(REPO))


# --- permissions and read-only stores ------------------------------------------------------
_NO_DAC = "-dac_override,-dac_read_search,-fowner"
NOBODY = 65534


def _unprivileged() -> tuple[list[str], str] | None:
    """(command prefix, what it is) under which file modes bind the CLI, or None (then skip):
    as a non-root user, this user; as root, the user nobody where it can start this interpreter,
    else root without the capabilities that override file permissions."""
    if os.geteuid() != 0:
        return [], "this user"
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        return None
    env = dict(os.environ, PYTHONPATH=str(REPO))
    nobody = [setpriv, f"--reuid={NOBODY}", f"--regid={NOBODY}", "--clear-groups", "--"]
    if subprocess.run([*nobody, sys.executable, "-c", "import tubenerf_flow.cli"], env=env, cwd="/",
                      capture_output=True).returncode == 0:
        return nobody, "nobody"
    no_dac = [setpriv, f"--inh-caps={_NO_DAC}", f"--bounding-set={_NO_DAC}", "--"]
    d = Path(tempfile.mkdtemp())
    try:
        d.chmod(0o555)
        p = subprocess.run([*no_dac, sys.executable, "-c", f"open({str(d / 'x')!r}, 'w')"], capture_output=True)
        return (no_dac, "root without CAP_DAC_OVERRIDE") if b"PermissionError" in p.stderr else None
    finally:
        d.chmod(0o755)
        shutil.rmtree(d)


UNPRIVILEGED = _unprivileged()
PREFIX, AS_WHOM = UNPRIVILEGED or (None, "")
needs_unprivileged = pytest.mark.skipif(PREFIX is None, reason="running as root without setpriv (or it can neither "
                                        "switch to nobody nor drop CAP_DAC_OVERRIDE): file modes cannot bind the CLI")


@pytest.fixture
def shared_toy(built_toy):
    """A complete toy project and store under a folder every user can traverse (the unprivileged
    CLI must reach them), restored and removed afterwards."""
    base = Path(tempfile.mkdtemp())
    base.chmod(0o755)
    toy = copy_toy(built_toy, base)
    yield toy
    for p in [base, *base.rglob("*")]:
        if os.geteuid() == 0:
            os.lchown(p, 0, 0)
        if not p.is_symlink():
            p.chmod(p.lstat().st_mode | 0o700)
    shutil.rmtree(base)


def _as(toy, *args) -> Result:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.run([*PREFIX, *toy.cmd(*args)], capture_output=True, text=True, env=env, timeout=120, cwd="/")
    return Result(p.returncode, p.stdout, p.stderr)


def _chmod_tree(path: Path, write: bool) -> None:
    for p in [path, *path.rglob("*")]:
        mode = p.lstat().st_mode & 0o7777
        p.chmod(mode | 0o200 if write else mode & ~0o222)


def _serves_reads_refuses_writes(run, toy, *words) -> None:
    before = listing(toy.store)
    for verb in READ_VERBS:
        r = run(*verb)
        assert r.rc == 0 and "Traceback" not in r.stderr, (verb, r.stderr)
    r = run("run", "i", "--json", "-s", "e.n=3")  # e..i must build: refused before any stage runs
    _refused(r, str(toy.store), *words)
    _refused(run("gc"), str(toy.store), *words)
    assert listing(toy.store) == before


@needs_unprivileged
def test_a_store_not_writable_by_this_user(shared_toy):
    _chmod_tree(shared_toy.store, write=False)
    _serves_reads_refuses_writes(lambda *a: _as(shared_toy, *a), shared_toy, "not writable by this user")


@needs_unprivileged
@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to give the store to another user")
def test_a_store_owned_by_another_user(shared_toy):
    """Run as nobody, the store is root's; run as root without the override, the store is nobody's."""
    if AS_WHOM != "nobody":
        for p in [shared_toy.store, *shared_toy.store.rglob("*")]:
            os.lchown(p, NOBODY, NOBODY)
    _serves_reads_refuses_writes(lambda *a: _as(shared_toy, *a), shared_toy, "not writable by this user")


@needs_unprivileged
def test_a_new_store_in_a_folder_this_user_cannot_write(shared_toy):
    parent = shared_toy.store.parent / "locked"
    parent.mkdir()
    parent.chmod(0o555)
    inside = shared_toy.__class__(shared_toy.root, parent / "store")
    _refused(_as(inside, "run", "i"), "cannot create it", str(parent), "not writable by this user")
    st = _as(inside, "status", "--json")  # nothing built yet: every stage missing
    assert st.rc == 0 and set(st.statuses().values()) == {"missing"}, st.stderr
    assert os.listdir(parent) == []


def _chattr(path: Path, flag: str) -> bool:
    chattr = shutil.which("chattr")
    return chattr is not None and subprocess.run([chattr, "-R", flag, str(path)], capture_output=True).returncode == 0


@pytest.mark.skipif(os.geteuid() != 0, reason="chattr +i needs root")
def test_a_read_only_complete_store_serves_reads(complete):
    """The read-only file system case, as root: an immutable tree refuses even root's writes."""
    if not _chattr(complete.store, "+i"):
        pytest.skip("chattr +i is not supported on this file system")
    try:
        _serves_reads_refuses_writes(complete.cli, complete, "not writable")
    finally:
        _chattr(complete.store, "-i")


@pytest.mark.skipif(os.geteuid() != 0, reason="chattr +i needs root")
def test_verify_on_a_read_only_store_says_it_cannot_repair(complete):
    m = json.loads(complete.cli("show", "e", "--json").stdout)
    f = complete.store / "objects" / m["output_digest"] / "out.txt"
    f.chmod(0o644)
    f.write_text("rot" + f.read_text()[3:])
    if not _chattr(complete.store, "+i"):
        pytest.skip("chattr +i is not supported on this file system")
    try:
        v = complete.cli("verify")
        assert v.rc == 1 and "the store is read-only, so it stays in place" in v.stdout, v.stdout + v.stderr
    finally:
        _chattr(complete.store, "-i")


def test_a_copy_of_a_store_still_serves(built_toy, tmp_path):
    """The store copied elsewhere (times kept, paths changed): status and a no-op run work."""
    copy = copy_toy(built_toy, tmp_path)
    r = copy.cli("run", "i", "--json")
    assert r.rc == 0 and r.ran() == set(), r.stderr
