"""The after-stage hook: a dotted callable the worker resolves and calls once a stage's output is
finished (``run --rerun`` is one). A hook that fails is a warning in the stage log, never a failure."""

from __future__ import annotations

import json
from pathlib import Path

from tubenerf_flow.flow.config import load_config
from tubenerf_flow.flow.graph import discover
from tubenerf_flow.flow.runner import Pipeline
from tubenerf_flow.flow.store import LocalStore

HOOKS = '''
import json


def record(arg, module, artifact):
    with open(arg, "a") as f:
        f.write(json.dumps({"module": module.__name__, "has_run": callable(module.run), "stage": artifact.stage,
                            "out": (artifact.path / "out.txt").read_text(), "n": artifact.metrics["n"]}) + "\\n")


def broken(arg, module, artifact):
    raise RuntimeError("the hook broke")
'''


def _build(toy, targets: list[str], hook: dict, overrides: tuple[str, ...] = ()) -> tuple[Pipeline, list]:
    (toy.root / "toyhooks.py").write_text(HOOKS)
    pipe = Pipeline(toy.root, discover(toy.root), load_config(toy.root / "pipeline.toml"), LocalStore(toy.store),
                    executor={"kind": "serial"})
    order = pipe.plan(targets, "quick", list(overrides))
    return pipe, pipe.execute(order, after_stage=hook)


def test_the_hook_sees_each_finished_output_with_its_stage_module(toy, tmp_path):
    log = tmp_path / "hook.jsonl"
    _, events = _build(toy, ["c"], {"call": "toyhooks:record", "arg": str(log)})
    assert [e.status for e in events] == ["ran", "ran"]
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    assert rows == [{"module": "stages.a", "has_run": True, "stage": "a", "out": "a", "n": 1},
                    {"module": "stages.c", "has_run": True, "stage": "c", "out": "c+a", "n": 1}]
    assert toy.output("c") == "c+a"  # the stored output is the one the hook read


def test_a_failing_or_missing_hook_is_a_warning_and_the_stage_is_stored(toy):
    for n, call in enumerate(("toyhooks:broken", "no_such_module:record", "toyhooks:no_such_function"), 2):
        _, events = _build(toy, ["a"], {"call": call, "arg": None}, (f"a.n={n}",))
        assert [e.status for e in events] == ["ran"], events
        text = Path(events[0].log_path).read_text()
        assert f"WARNING tubenerf_flow.flow.worker: after-stage hook {call} failed" in text, text
        assert toy.cli("status", "a", "--json", "-s", f"a.n={n}").statuses() == {"a": "fresh"}


def test_profiling_a_stage_writes_its_statistics_beside_its_log_and_verify_accepts_them(toy, monkeypatch):
    import pstats

    monkeypatch.setenv("TUBENERF_FLOW_PROFILE", "1")
    r = toy.cli("run", "c", "--json")
    assert r.rc == 0, r.stderr
    logs = sorted((toy.store / "logs").rglob("*.pstats"))
    assert {p.parent.name for p in logs} == r.ran() and all(p.with_suffix(".log").is_file() for p in logs)
    assert any("run" in fn for (_, _, fn) in pstats.Stats(str(logs[0])).stats)
    assert toy.cli("verify").rc == 0
