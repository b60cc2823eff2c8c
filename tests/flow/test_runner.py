"""The runner on the 9-stage toy project, through the real CLI in real processes.

Graph: a -> b, c -> d -> e -> f, g -> h -> i.
"""

from __future__ import annotations

import json
import os

ALL = set("abcdefghi")


def test_first_run_then_noop(toy):
    r = toy.cli("run", "i", "--json")
    assert r.rc == 0, r.stderr
    assert r.ran() == ALL
    assert all(set(e) >= {"stage", "status", "key", "seconds"} for e in r.events)
    again = toy.cli("run", "i", "--json")
    assert again.rc == 0 and again.ran() == set() and set(again.statuses().values()) == {"cached"}
    assert toy.output("i").startswith("i+h+f+e+d+b+a")


def test_param_change_reruns_exactly_the_stage_and_its_dependants(toy):
    toy.cli("run", "i", "--json")
    st = toy.cli("status", "--json", "-s", "e.n=3")
    rows = {e["stage"]: e for e in st.events}
    assert rows["e"]["state"] == "stale" and rows["e"]["reasons"] == ["params.e.n 1→3"]
    assert rows["f"]["reasons"] == ["input e (stale)"]
    assert {s for s, e in rows.items() if e["state"] == "fresh"} == set("abcd")
    r = toy.cli("run", "i", "--json", "-s", "e.n=3")
    assert r.ran() == set("efghi")
    assert toy.output("e", "-s", "e.n=3").startswith("eee+")


def test_editing_an_imported_helper_invalidates_the_stage(toy):
    toy.cli("run", "i", "--json")
    (toy.root / "helpers" / "special.py").write_text('TAG = "C"\n')
    st = {e["stage"]: e for e in toy.cli("status", "--json").events}
    assert st["c"]["reasons"] == ["code helpers/special.py"]
    assert st["b"]["state"] == "fresh"
    r = toy.cli("run", "i", "--json")
    assert r.ran() == set("cdefghi")


def test_editing_a_presentation_hook_reruns_nothing(toy):
    toy.cli("run", "i", "--json")
    f = toy.root / "stages" / "i.py"
    src = f.read_text()
    f.write_text(src.replace('n={a.metrics[\'n\']}', 'N={a.metrics[\'n\']}'))  # restyle sweep_report
    assert f.read_text() != src and toy.cli("status", "--json").statuses()["i"] == "fresh"
    f.write_text(src.replace('combine("i" * params.n', 'combine("I" * params.n'))  # the stage's own code
    assert toy.cli("status", "--json").statuses()["i"] == "stale"


def test_early_cutoff_identical_output_reruns_nothing_below(toy):
    toy.cli("run", "i", "--json")
    r = toy.cli("run", "i", "--json", "-s", "b.n=2")  # b's output ignores n <= 5
    assert r.ran() == {"b"}
    r = toy.cli("run", "i", "--json", "-s", "b.n=7")
    assert r.ran() == set("bdefghi")


def test_force_and_dry_run(toy):
    toy.cli("run", "i", "--json")
    dry = toy.cli("run", "i", "--json", "--dry-run", "-s", "h.n=2")
    assert {e["stage"] for e in dry.events if e["state"] != "fresh"} == {"h", "i"}
    assert toy.cli("status", "--json").statuses()["h"] == "fresh"  # nothing was built
    r = toy.cli("run", "i", "--json", "--force", "g")
    assert "g" in r.ran() and "a" not in r.ran()


def test_sweep_variants_share_upstream(toy):
    r = toy.cli("run", "i", "--json", "-s", "e.n=1,2")
    assert r.rc == 0, r.stderr
    counts = {}
    for e in r.events:
        counts[e["stage"]] = counts.get(e["stage"], 0) + (e["status"] == "ran")
    assert all(counts[s] == 1 for s in "abcd") and all(counts[s] == 2 for s in "efghi")


def test_a_sweep_writes_one_combined_report_of_its_target(toy):
    r = toy.cli("run", "i", "--json", "-s", "e.n=1,2")
    path = r.stderr.split("sweep report: ")[1].split()[0]
    assert open(path).read().splitlines() == ["e.n=1: i+h n=1", "e.n=2: i+h n=1"]
    again = toy.cli("run", "i", "--json", "-s", "e.n=1,2")  # all cached: the same report again
    assert again.ran() == set() and f"sweep report: {path}" in again.stderr
    assert "sweep report" not in toy.cli("run", "i", "--json").stderr  # no sweep, no report


def test_preset_sets_other_stages(toy):
    r = toy.cli("run", "i", "--json", "-s", "i.mode=double")
    assert r.rc == 0, r.stderr
    assert toy.output("e", "-s", "i.mode=double").startswith("ee+")
    # an explicit -s wins over the preset
    r = toy.cli("run", "i", "--json", "-s", "i.mode=double", "-s", "e.n=3")
    assert toy.output("e", "-s", "i.mode=double", "-s", "e.n=3").startswith("eee+")


def test_profiles_select_params(toy):
    assert toy.cli("run", "a", "--json", "--profile", "tiny").rc == 0
    m = json.loads(toy.cli("show", "a", "--json", "--profile", "tiny").stdout)
    assert m["params"]["size"] == 1
    for k in ("stage", "key", "params", "inputs", "output_digest", "output_path", "metrics", "seconds",
              "cpu_seconds", "versions", "log_path"):
        assert k in m
    # the stage process's CPU (its interpreter's start at least), no more than the machine could give it
    assert 0 < m["cpu_seconds"] <= m["seconds"] * (os.cpu_count() or 1) + 0.5, m
    assert toy.cli("show", "a", "--json").rc == 2  # quick profile: not built


def test_stage_errors_exit_codes_and_messages(toy):
    bad = toy.cli("run", "c", "-s", "c.fail=bad")
    assert bad.rc == 2 and "toy input is bad: fix it" in bad.stderr and "Traceback" not in bad.stderr
    crash = toy.cli("run", "c", "-s", "c.fail=crash")
    assert crash.rc == 1 and "RuntimeError: toy bug" in crash.stderr and "log:" in crash.stderr
    log = crash.stderr.split("log:")[1].strip()
    assert "Traceback" in open(log).read()
    # a failure leaves earlier stages stored
    assert toy.cli("status", "a", "--json").statuses()["a"] == "fresh"


def test_gc_frees_unreachable(toy):
    toy.cli("run", "i", "--json", "-s", "a.n=2")
    toy.cli("run", "i", "--json")
    r = toy.cli("gc", "--keep-last", "0")
    assert r.rc == 0 and "freed" in r.stdout
    assert toy.cli("status", "--json").statuses() == {s: "fresh" for s in ALL}
    assert set(toy.cli("status", "--json", "-s", "a.n=2").statuses().values()) == {"stale"}


def test_dag_lists_edges(toy):
    r = toy.cli("dag", "--dot")
    assert '"a" -> "b"' in r.stdout and '"h" -> "i"' in r.stdout


def test_preset_sits_below_whoever_chose_the_value(toy):
    cfg = toy.root / "pipeline.toml"
    cfg.write_text(cfg.read_text() + "\n[profiles.p.e]\nn = 5\n\n[profiles.p.i]\nmode = \"double\"\n")
    # the profile chose the method: its own e.n wins over the preset's
    toy.cli("run", "e", "--json", "--profile", "p")
    assert json.loads(toy.cli("show", "e", "--json", "--profile", "p").stdout)["params"]["n"] == 5
    # -s chose the method: the preset wins over the profile, an explicit -s wins over both
    st = {e["stage"]: e for e in toy.cli("status", "e", "--json", "--profile", "p", "-s", "i.mode=double").events}
    assert st["e"]["reasons"] == ["params.e.n 5→2"]
    st = {e["stage"]: e for e in toy.cli("status", "e", "--json", "--profile", "p", "-s", "i.mode=double",
                                          "-s", "e.n=5").events}
    assert st["e"]["state"] == "fresh"
