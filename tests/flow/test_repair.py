"""Verify and repair are one story (issue 23 item 1): damage that keeps size and mtime (bit rot,
``cp -p``, ``rsync -t``, a restored backup) is found by ``verify`` or ``run --verify``, and the
next run of a target that needs it rebuilds it, a same-digest rebuild included."""

from __future__ import annotations

import json
import os
from pathlib import Path


def _rot(toy, stage: str) -> Path:
    """Flip one byte of the stage's output, keeping its size and mtime."""
    m = json.loads(toy.cli("show", stage, "--json").stdout)
    f = toy.store / "objects" / m["output_digest"] / "out.txt"
    st = f.stat()
    f.chmod(0o644)
    data = bytearray(f.read_bytes())
    data[0] ^= 0x20
    f.write_bytes(bytes(data))
    f.chmod(0o444)
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert f.stat().st_size == st.st_size
    return f


def test_rot_keeping_size_and_mtime_is_invisible_to_a_plain_run(complete):
    _rot(complete, "e")
    assert complete.cli("run", "i", "--json").ran() == set()  # why --verify and verify exist
    assert complete.cli("verify").rc == 1


def test_verify_names_it_and_the_next_run_rebuilds_it(complete):
    _rot(complete, "e")
    v = complete.cli("verify")
    assert v.rc == 1, v.stdout + v.stderr
    line = next(line for line in v.stdout.splitlines() if line.startswith("corrupted: e"))
    assert "moved to corrupt/" in line and "the next run of a target that needs e rebuilds it" in line
    assert "verify --repair --profile quick" in line
    st = {e["stage"]: e for e in complete.cli("status", "--json").events}
    assert st["e"]["state"] == "stale" and "the next run rebuilds it" in st["e"]["reasons"][0]
    assert {s for s, e in st.items() if e["state"] == "fresh"} == set("abcd")
    r = complete.cli("run", "i", "--json")
    assert r.rc == 0 and r.ran() == {"e"}, r.stderr  # same digest again: f..i are spared
    assert complete.cli("verify").rc == 0
    assert complete.output("e").startswith("e+d")


def test_a_forced_same_digest_rebuild_replaces_the_damaged_object(complete):
    f = _rot(complete, "e")
    r = complete.cli("run", "i", "--json", "--force", "e")
    assert r.rc == 0 and r.ran() == {"e"}, r.stderr
    assert complete.cli("verify").rc == 0
    assert f.read_text().startswith("e+d")
    assert list((complete.store / "corrupt").iterdir())  # the damaged copy is kept for inspection


def test_run_verify_rehashes_what_it_reuses_and_rebuilds_the_damaged(complete):
    _rot(complete, "b")
    r = complete.cli("run", "i", "--json", "--verify")
    assert r.rc == 0 and r.ran() == {"b"}, r.stderr
    assert complete.cli("verify").rc == 0
    assert complete.cli("run", "i", "--json", "--verify").ran() == set()


def test_a_store_can_ask_every_run_to_rehash(complete):
    marker = complete.store / "tubenerf-store.json"
    marker.write_text(json.dumps({**json.loads(marker.read_text()), "rehash_on_run": True}))
    _rot(complete, "h")
    r = complete.cli("run", "i", "--json")
    assert r.rc == 0 and r.ran() == {"h"}, r.stderr


def test_verify_repair_rebuilds_every_corrupt_artifact(complete):
    _rot(complete, "c")
    _rot(complete, "h")
    v = complete.cli("verify", "--repair")
    assert v.rc == 0, v.stdout + v.stderr
    assert "repaired: c" in v.stdout and "repaired: h" in v.stdout
    assert complete.cli("verify").rc == 0
    assert complete.cli("run", "i", "--json").ran() == set()


def test_verify_repair_names_what_another_selection_built(complete):
    other = ("--profile", "tiny", "-s", "a.n=2")
    assert complete.cli("run", "a", *other).rc == 0
    _rot(complete, "e")
    m = json.loads(complete.cli("show", "a", "--json", *other).stdout)
    f = complete.store / "objects" / m["output_digest"] / "out.txt"
    f.chmod(0o644)
    f.write_text("damaged")
    v = complete.cli("verify", "--repair")  # the default profile: quick
    assert v.rc == 1 and "repaired: e" in v.stdout, v.stdout + v.stderr
    assert "not repaired: a key" in v.stdout and "profile quick" in v.stdout
    assert "verify --repair --profile tiny" in v.stdout  # its manifest knows the profile that built it
    v = complete.cli("verify", "--repair", *other)
    assert v.rc == 0 and "repaired: a" in v.stdout, v.stdout + v.stderr
    assert complete.cli("verify").rc == 0


def test_a_store_copied_without_its_mtimes_is_reused_after_one_rehash(complete, tmp_path):
    """``cp -r`` (or rsync without -t) keeps the bytes and not the mtimes: the next run rehashes what it
    would reuse, finds the recorded bytes, builds nothing and records the new mtimes; damage that the
    copy carried (the same size, other bytes) is still rebuilt."""
    import shutil

    from tests.flow.toykit import Toy

    copied = Toy(complete.root, tmp_path / "copied")
    shutil.copytree(complete.store, copied.store, copy_function=shutil.copyfile)  # bytes only: new mtimes
    st = {e["stage"]: e for e in copied.cli("status", "--json").events}
    assert {s for s, e in st.items() if e["state"] == "fresh"} == set("abcdefghi"), st
    r = copied.cli("run", "i", "--json")
    assert r.rc == 0 and r.ran() == set(), r.stderr
    m = json.loads(copied.cli("show", "e", "--json").stdout)
    out = Path(m["output_path"])
    now = [[p.relative_to(out).as_posix(), p.stat().st_size, p.stat().st_mtime_ns] for p in sorted(out.rglob("*"))
           if p.is_file()]
    assert now == m["files"]  # the copy's mtimes: the next check is the cheap one
    f = out / "out.txt"
    os.utime(f, ns=(1, 1))  # a new mtime, with damage behind it
    f.chmod(0o644)
    f.write_text("X" * f.stat().st_size)
    os.utime(f, ns=(1, 1))
    r = copied.cli("run", "i", "--json")
    assert r.rc == 0 and r.ran() == {"e"}, r.stderr
    assert copied.output("e").startswith("e+d") and copied.cli("verify").rc == 0
