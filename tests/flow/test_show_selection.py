"""`show` prints what this selection built: a stale manifest of the same selection (code changed) is
shown, marked stale; one built with other parameters, here or upstream, is refused (issue 24, 8)."""

from __future__ import annotations

import json


def test_show_refuses_a_manifest_built_for_other_parameters(toy):
    assert toy.cli("run", "e", "--json").rc == 0
    # a's parameters differ, a never built for them: e's last manifest is not this selection's
    r = toy.cli("show", "e", "-s", "a.n=2")
    assert r.rc == 2 and "e has not been built for this selection" in r.stderr and "a: params.a.n" in r.stderr
    # a built for them (fresh), e not: only the input digest e recorded tells them apart
    assert toy.cli("run", "a", "-s", "a.n=2").rc == 0
    r = toy.cli("show", "e", "-s", "a.n=2")
    assert r.rc == 2 and "a: params.a.n" in r.stderr


def test_show_still_shows_a_stale_manifest_of_the_same_selection(toy):
    assert toy.cli("run", "e", "--json").rc == 0
    stage = toy.root / "stages" / "e.py"
    stage.write_text(stage.read_text() + "\nEDITED = True\n")  # code, not a comment: comments are not in the digest
    r = toy.cli("show", "e", "--json")
    assert r.rc == 0, r.stderr
    m = json.loads(r.stdout)
    assert m["state"] == "stale" and any(x.startswith("code") for x in m["reasons"])
