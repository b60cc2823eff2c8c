"""Bad input, round two (issue 35): symbolic links, empty values, a config with no profiles, a full
disk, and a store that is not there. Each is refused with exit 2 and one line naming the path or the
option, no traceback, and the store left as it was; a full disk ends the run with one line that names
the path not written, the free space and the fix, leaving nothing behind but what ``gc`` removes.

The full-disk cases mount a tmpfs of a few MB (as root, where the kernel lets this process mount);
elsewhere they skip, saying why.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_bad_inputs import _as, needs_unprivileged, shared_toy  # noqa: F401 - the fixture, for the unreadable config
from toykit import REPO, Result, Toy, listing
from toykit import refused as _refused

VERBS = [("run", "i"), ("status",), ("verify",), ("gc",)]


def _cli(toy: Toy, *args: str, env: dict | None = None, store: bool = True) -> Result:
    cmd = toy.cmd(*args) if store else [sys.executable, "-m", "tubenerf_flow.cli", *args, "--project", str(toy.root)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": str(REPO), **(env or {})})
    return Result(p.returncode, p.stdout, p.stderr)


# --- symbolic links -----------------------------------------------------------------------------
def _loops(base: Path) -> dict[str, Path]:
    (base / "self").symlink_to("self")
    (base / "ping").symlink_to("pong")
    (base / "pong").symlink_to("ping")
    (base / "nowhere").symlink_to(base / "gone" / "deep")
    return {"a link to itself": base / "self", "two links to each other": base / "ping",
            "a path below a loop": base / "self" / "store", "a link to nothing": base / "nowhere"}


@pytest.mark.parametrize("verb", VERBS, ids=lambda v: v[0])
def test_a_store_that_is_a_link_loop_or_leads_nowhere(toy, tmp_path, verb):
    for name, path in _loops(tmp_path).items():
        before = listing(tmp_path)
        line = _refused(Toy(toy.root, path).cli(*verb), f"--store {path}")
        assert ("link to nothing" in line) == (name == "a link to nothing"), line
        assert listing(tmp_path) == before  # the missing target (and its parents) is never made
    assert not (tmp_path / "gone").exists()


def test_a_project_that_is_a_link_loop(toy, tmp_path):
    (tmp_path / "loop").symlink_to("loop")
    r = _cli(Toy(tmp_path / "loop", toy.store), "status")
    _refused(r, "--project", "symbolic link loop")


def test_stray_links_in_the_project_never_break_a_run_and_status_names_them(complete):
    """Loops, a link to nothing and a FIFO where an import could name them: left out of every code
    digest (nothing reruns), named by status, and a run and status still work."""
    root = complete.root
    (root / "loop").symlink_to("loop")
    (root / "gone.py").symlink_to("nothing.py")
    os.mkfifo(root / "pipe.py")
    (root / "helpers" / "cycle").symlink_to("cycle")
    (root / "helpers" / "util2.py").symlink_to("util2.py")
    st = complete.cli("status", "--json")
    assert st.rc == 0 and set(st.statuses().values()) == {"fresh"}, st.stderr
    for name, kind in (("loop", "a symbolic link loop"), ("gone.py", "a link to nothing"), ("pipe.py", "a FIFO")):
        assert f"note: {name} in the project is {kind}" in st.stderr, st.stderr
    r = complete.cli("run", "i", "--json", "-s", "e.n=3")
    assert r.rc == 0 and r.ran() == {"e", "f", "g", "h", "i"}, r.stderr
    assert "Traceback" not in r.stderr


def test_a_stage_module_that_is_not_a_file_is_refused(toy):
    (toy.root / "stages" / "z.py").symlink_to("nowhere.py")
    _refused(toy.cli("status"), "stages/z.py", "a link to nothing")


# --- empty values --------------------------------------------------------------------------------
@pytest.mark.parametrize("args, name", [
    (("status", "--profile", ""), "--profile"),
    (("status", "--profile", "  "), "--profile"),
    (("run", "i", "--device", ""), "--device"),
    (("run", "", "--dry-run"), "TARGET"),
    (("run", "i", "--force", ""), "--force"),
    (("status", "-s", ""), "-s"),
    (("show", " "), "stage"),
])
def test_an_empty_value_is_refused_with_the_options_name(complete, args, name):
    before = listing(complete.store)
    _refused(complete.cli(*args), f"{name} ", "an empty value")
    assert listing(complete.store) == before


@pytest.mark.parametrize("value", ["", "   "])
def test_an_empty_store_or_project_flag(toy, value):
    for flag in ("--store", "--project"):
        args = ["status", "--project", str(toy.root), flag, value] if flag == "--store" else ["status", flag, value]
        p = subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", *args], capture_output=True, text=True,
                           env={**os.environ, "PYTHONPATH": str(REPO)}, cwd=toy.root.parent, timeout=60)
        _refused(Result(p.returncode, p.stdout, p.stderr), f"{flag} {value!r}", "an empty value")
    assert sorted(os.listdir(toy.root.parent)) == ["proj"]  # no folder named by blanks, no artifacts/


def test_tubenerf_store_of_blanks_is_refused_and_empty_means_unset(complete):
    r = _cli(complete, "status", env={"TUBENERF_STORE": "   "}, store=False)
    _refused(r, "TUBENERF_STORE='   '", "unset it")
    assert not (complete.root / "   ").exists() and not Path("   ").exists()
    unset = _cli(complete, "status", env={"TUBENERF_STORE": str(complete.store)}, store=False)
    empty = _cli(complete, "status", env={"TUBENERF_STORE": ""})  # --store given: an empty variable is unset
    assert unset.rc == empty.rc == 0 and unset.stdout == empty.stdout and "fresh" in empty.stdout


# --- a config with no profiles, a config that is not a file ---------------------------------------
@pytest.mark.parametrize("text", ["", "# nothing here\n", "[executor]\nkind = \"serial\"\n"])
def test_a_config_with_no_profiles_accepts_only_the_default(toy, text):
    (toy.root / "pipeline.toml").write_text(text)
    _refused(toy.cli("run", "i", "--profile", "tiny"), "--profile 'tiny'", "no profiles",
             str(toy.root / "pipeline.toml"))
    assert listing(toy.store) == ["absent"]
    r = toy.cli("status", "--profile", "quick", "--json")  # the default: every stage with its defaults
    assert r.rc == 0 and set(r.statuses().values()) == {"missing"}, r.stderr


@pytest.mark.parametrize("kind", ["a folder", "a symbolic link loop", "a FIFO"])
def test_a_config_that_is_not_a_file_is_refused(toy, kind):
    path = toy.root / "pipeline.toml"
    path.unlink()
    if kind == "a folder":
        path.mkdir()
    elif kind == "a FIFO":
        os.mkfifo(path)  # reading it would block for ever
    else:
        path.symlink_to("pipeline.toml")
    _refused(toy.cli("run", "i", timeout=30), str(path), kind, "not a TOML file")
    assert listing(toy.store) == ["absent"]


# --- verify where there is no store ----------------------------------------------------------------
@pytest.mark.parametrize("where", ["missing", "empty"])
def test_verify_where_there_is_no_store(toy, where):
    if where == "empty":
        toy.store.mkdir()
    _refused(toy.cli("verify"), str(toy.store), "there is no store there")
    assert (os.listdir(toy.store) == []) if where == "empty" else not toy.store.exists()


# --- a full disk ------------------------------------------------------------------------------------
FILL_STAGE = '''"""Toy stage z: writes ``kb`` kB, from its own process or from the executor's pool workers."""

from __future__ import annotations

from dataclasses import dataclass

from tubenerf_flow.flow import Context


@dataclass(frozen=True)
class Params:
    kb: int = 4
    """Kilobytes written."""
    parts: int = 1
    """Files, each written by one task of the stage's executor (a pool worker where there is a pool)."""


def write_part(state, item) -> int:
    path, kb = item
    with open(path, "wb") as f:
        for _ in range(kb):
            f.write(b"z" * 1024)
    return kb


def run(ctx: Context, params: Params) -> None:
    items = [(str(ctx.out / f"part{i}.bin"), params.kb // params.parts) for i in range(params.parts)]
    ctx.metrics["kb"] = sum(ctx.executor.map(write_part, items))
'''


@pytest.fixture
def small_disk(toy, tmp_path):
    """The toy project with stage z, its store on a 4 MB tmpfs (unmounted afterwards)."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if p.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here ({(p.stderr or p.stdout).strip() or 'not permitted'}): "
                    "the full-disk cases need a file system this test may fill")
    (toy.root / "stages" / "z.py").write_text(FILL_STAGE)
    try:
        yield Toy(toy.root, mnt / "store")
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def _no_space(r: Result, small: Toy) -> str:
    """Exit 2; the error is one line naming a path on the small disk, the free space and the fix;
    no traceback; nothing left but what gc removes (no staging, no temporary file, no orphan log)."""
    errors = [line for line in r.stderr.splitlines() if line.startswith("error:")]
    assert r.rc == 2 and len(errors) == 1 and "Traceback" not in r.stderr, (r.rc, r.stderr)
    line = errors[0]
    assert "no space left" in line and f"could not write {small.store}" in line and " free there" in line, line
    assert "--store DIR on a larger one" in line, line
    left = [p for p in small.store.rglob("*") if p.name.endswith(".tmp") or p.name.endswith(".run")]
    assert left == [] and not any((small.store / "staging").iterdir()), left
    logs = {p.stem for p in (small.store / "logs").rglob("*.log")}
    keys = {p.stem for p in (small.store / "manifests").rglob("*.json")}
    assert logs <= keys, logs - keys
    return line


def _fill(small: Toy, leave_kb: int) -> Path:
    """Fill the small disk but ``leave_kb`` kB."""
    filler = small.store.parent / "filler"
    subprocess.run(["dd", "if=/dev/zero", f"of={filler}", "bs=4k"], capture_output=True)
    os.truncate(filler, max(0, filler.stat().st_size - leave_kb * 1024))
    return filler


@pytest.mark.parametrize("parts, executor", [(1, "serial"), (4, "local")], ids=["stage", "pool worker"])
def test_a_full_disk_in_a_stage_or_a_pool_worker(small_disk, parts, executor):
    r = small_disk.cli("run", "z", "-s", "z.kb=8000", "-s", f"z.parts={parts}", "--executor", executor)
    line = _no_space(r, small_disk)
    assert "/staging/" in line, line
    assert small_disk.cli("gc").rc == 0 and not list((small_disk.store / "objects").glob("*"))
    ok = small_disk.cli("run", "z", "-s", "z.kb=400", "-s", f"z.parts={parts}", "--executor", executor, "--json")
    assert ok.rc == 0 and ok.ran() == {"z"}, ok.stderr  # the store still works once it fits


def test_a_full_disk_under_the_runners_own_writes(small_disk):
    """Less and less room: the lock, the output, the manifest or its ref cannot be written; each time one
    line naming the file (not only staging/), no .tmp left; status still reads on the full disk."""
    assert small_disk.cli("run", "a").rc == 0
    lines = []
    for leave_kb in range(0, 80, 4):
        filler = _fill(small_disk, leave_kb)
        r = small_disk.cli("run", "z")
        if r.rc == 0:
            break
        lines.append(_no_space(r, small_disk))
        st = small_disk.cli("status", "z")  # reading needs no room (the caches only save time)
        assert st.rc == 0 and "Traceback" not in st.stderr, st.stderr
        filler.unlink()
    assert r.rc == 0 and len(lines) >= 2, lines
    assert any("/locks/" in line for line in lines) and any("/staging/" not in line for line in lines[1:]), lines
    filler.unlink()
    assert small_disk.cli("verify").rc == 0


# --- more bad inputs, of kinds nobody had listed ------------------------------------------------
@pytest.mark.parametrize("args, words", [
    (("run", "i", "-s", "a.n=1", "-s", "a.n=2"), ("-s a.n is given twice (1 and 2)",)),
    (("run", "i", "-s", "a.n=1,2", "-s", "a.n=3"), ("-s a.n is given twice (1,2 and 3)",)),
    (("status", "-s", "a.n=" + ",".join(map(str, range(40))), "-s", "b.n=" + ",".join(map(str, range(40)))),
     ("a sweep of 1,600 variants (a.n 40 x b.n 40)", "at most 1,000")),
    (("run", "i", "-s", "a.sleep_s=nan"), ("'nan': expected float",)),
    (("run", "i", "-s", "a.sleep_s=1e400"), ("'1e400': expected float",)),
    (("run", "i", "-s", "a.n=1,"), ("-s a.n = '': expected int",)),
    (("run", "i", "-s", ".n=1"), ("unknown stage ``",)),
    (("run", "i", "-s", "a.ñ=1"), ("unknown key `a.ñ`",)),
    (("run", "i", "--force", "nosuch"), ("unknown stage `nosuch`",)),
    (("run", "nosuch"), ("unknown stage `nosuch`",)),
])
def test_bad_selections_are_one_line(complete, args, words):
    before = listing(complete.store)
    _refused(complete.cli(*args), *words)
    assert listing(complete.store) == before


@pytest.mark.parametrize("text, words", [
    ('[profiles."../../evil".a]\nsize = 3\n[profiles.quick.a]\nsize = 1\n', ("profile name '../../evil'",)),
    ('default_profile = ""\n', ("[default_profile]", "profile name ''")),  # no profiles: it names the scope
    ('default_profile = "  "\n', ("[default_profile]", "profile name '  '")),
])
def test_a_profile_name_that_is_no_folder_name(toy, text, words):
    """A profile names folders in the store (refs/<profile>/): '../..' would write outside it."""
    (toy.root / "pipeline.toml").write_text(text)
    _refused(toy.cli("run", "i", *(["--profile", "../../evil"] if "evil" in text else [])), *words)
    assert listing(toy.store) == ["absent"] and not (toy.store.parent.parent / "evil").exists()


def test_a_config_with_a_byte_order_mark_is_read(toy):
    (toy.root / "pipeline.toml").write_bytes(b"\xef\xbb\xbf" + (toy.root / "pipeline.toml").read_bytes())
    r = toy.cli("status", "--profile", "tiny", "--json")  # tiny is defined only in the file: it was read
    assert r.rc == 0 and set(r.statuses().values()) == {"missing"} and len(r.statuses()) == 9, r.stderr


@pytest.mark.parametrize("value, words", [
    ("{store}\n", ("a control character or blanks at an end",)),
    (" {store}", ("a control character or blanks at an end",)),
    ("{base}/" + "x" * 300, ("longer than the file system allows",)),
    ("~nosuchuser/store", ("~nosuchuser names no home folder",)),
])
def test_a_store_path_that_cannot_be_meant(toy, value, words):
    value = value.format(store=toy.store, base=toy.store.parent)
    for flag, env in (("--store", None), ("TUBENERF_STORE", {"TUBENERF_STORE": value})):
        r = _cli(toy, "status", env=env, store=False) if env else _cli(Toy(toy.root, value), "status")
        _refused(r, flag, *words)
    assert sorted(os.listdir(toy.store.parent)) == ["proj"]


def test_a_deleted_working_folder(toy, tmp_path):
    """A shell left in a folder that was removed: a path found from it is refused, not a traceback."""
    gone = tmp_path / "gone"
    script = (f"import os, sys; os.mkdir({str(gone)!r}); os.chdir({str(gone)!r}); os.rmdir({str(gone)!r}); "
              "from tubenerf_flow.cli import main; sys.exit(main(sys.argv[1:]))")
    for args, flag in ((["status", "--store", str(toy.store)], "--project"),
                       (["status", "--project", str(toy.root), "--store", "rel"], "--store")):
        p = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, timeout=60,
                           env={**os.environ, "PYTHONPATH": str(REPO)})
        _refused(Result(p.returncode, p.stdout, p.stderr), "the working folder no longer exists", flag)


def _key(toy: Toy, stage: str, *sel: str) -> str:
    return next(e["key"] for e in toy.cli("run", "i", "--dry-run", "--json", *sel).events if e["stage"] == stage)


@pytest.mark.parametrize("what", ["refs/ a file", "a lock that is a folder", "logs/<stage> a file"])
def test_something_in_the_way_inside_the_store(complete, what):
    """Not the store's own shape: refused with one error line, exit 2, nothing half-built left."""
    store = complete.store
    if what == "refs/ a file":
        shutil.rmtree(store / "refs")
        (store / "refs").write_text("mine")
    elif what == "a lock that is a folder":
        (store / "locks" / f"{_key(complete, 'e', '-s', 'e.n=4')}.lock").mkdir()
    else:
        shutil.rmtree(store / "logs" / "e")
        (store / "logs" / "e").write_text("mine")
    before = {p for p in store.rglob("*") if "locks" not in p.parts}
    r = complete.cli("run", "i", "-s", "e.n=4")
    errors = [line for line in r.stderr.splitlines() if line.startswith("error:")]
    assert r.rc == 2 and len(errors) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "refs is not a folder" in errors[0] if what == "refs/ a file" else "something is in the way" in errors[0]
    assert not any((store / "staging").iterdir())
    assert {p for p in store.rglob("*") if "locks" not in p.parts} == before


def test_a_cache_that_is_a_folder_only_costs_time(complete):
    cache = complete.store / "cache" / "code.json"
    cache.unlink()
    cache.mkdir()
    r = complete.cli("run", "i", "--json", "-s", "e.n=5")
    assert r.rc == 0 and r.ran() == {"e", "f", "g", "h", "i"}, r.stderr
    assert cache.is_dir() and not list((complete.store / "cache").glob(".*.tmp"))


def test_a_helper_with_a_null_byte_is_named(toy):
    (toy.root / "helpers" / "util.py").write_bytes(b"x = 1\x00\n")
    line = _refused(toy.cli("status"), "helpers/util.py", "null bytes")
    assert ":None" not in line


def test_a_reader_that_leaves_ends_the_command_quietly(complete):
    """``tubenerf-flow status | head -1``: exit 141, no traceback, no 'Exception ignored'."""
    p = subprocess.run(" ".join(f"'{a}'" for a in complete.cmd("status")) + " | head -c 1 >/dev/null; "
                       "echo ${PIPESTATUS[0]}", shell=True, executable="/bin/bash", capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=60)
    assert p.stdout.strip() in ("0", "141") and "Traceback" not in p.stderr and "Exception" not in p.stderr, p.stderr


@needs_unprivileged
def test_a_config_that_cannot_be_read_is_refused(shared_toy):
    """As a user whom the file mode binds (see test_bad_inputs: nobody, or root without CAP_DAC_OVERRIDE)."""
    path = shared_toy.root / "pipeline.toml"
    path.chmod(0)
    try:
        before = listing(shared_toy.store)
        _refused(_as(shared_toy, "run", "i"), str(path), "cannot read it")
        assert listing(shared_toy.store) == before
    finally:
        path.chmod(0o644)


def test_view_out_through_a_link_loop_is_refused(complete, tmp_path):
    """--out is a path the user gives too: a loop was replaced by the recording, or named only as 'File exists'."""
    (tmp_path / "loop").symlink_to("loop")
    for out in (tmp_path / "loop", tmp_path / "loop" / "x.rrd"):
        _refused(complete.cli("view", "i", "--out", str(out)), f"--out {out}", "a symbolic link loop")
    assert (tmp_path / "loop").is_symlink()
