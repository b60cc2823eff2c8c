"""The evaluate stage's camera choice and the results table a run prints (no flight needed)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from tubenerf_flow.cli import format_table
from tubenerf_flow.flow.graph import load_stage
from tubenerf_flow.imitation.plots import camera_differences, result_rows

REPO = Path(__file__).resolve().parents[1]
SPEC = load_stage("evaluate", REPO / "stages" / "evaluate.py")


@dataclass(frozen=True)
class _Demo:
    source: str = ""


def _result(env: str, camera: str, success: float, gap: float, rmse: list[float], **extra) -> dict:
    return {"env": env, "camera": camera, "method": "tn50-bc", "episodes": 10, "success_rate": success,
            "expert_success_rate": 1.0, "expert_gap": gap, "rmse_m": rmse, **extra}


@pytest.mark.parametrize("camera, source, expect", [
    ("auto", "", ()), ("auto", "flight.mcap", ("nerf", "align")), ("nerf", "", ("nerf", "align")),
    ("world", "", ())])
def test_the_camera_decides_whether_evaluate_needs_the_nerf(camera, source, expect):
    params = SPEC.params_cls(camera=camera)
    used = SPEC.used_inputs(params, {"evaluate": params, "demo": _Demo(source)})
    assert set(used) == {"train", "tube", "demo", "task", *expect}


def test_the_world_camera_on_a_users_flight_is_refused_naming_the_fix():
    params = SPEC.params_cls(camera="world")
    SPEC.check({"evaluate": params, "demo": _Demo("")})  # the built-in world: fine
    with pytest.raises(ValueError, match=r"demo.source = f.mcap is a user's flight.*-s evaluate.camera=nerf"):
        SPEC.check({"evaluate": params, "demo": _Demo("f.mcap")})


def test_the_camera_difference_is_nerf_minus_world_per_environment():
    world = [_result("noise", "world", 1.0, 0.10, [0.03, 0.04, 0.0]), _result("noise+wind", "world", 0.9, 0.2, [0.1, 0, 0])]
    nerf = [_result("noise", "nerf", 0.8, 0.25, [0.06, 0.08, 0.0], nerf_far_share_mean=0.125),
            _result("noise+wind", "nerf", 0.9, 0.1, [0.1, 0, 0], nerf_far_share_mean=0.0)]
    diffs = camera_differences([("evaluate.camera=world", world), ("evaluate.camera=nerf", nerf)])
    by = {d["env"]: d for d in diffs}
    assert set(by) == {"noise", "noise+wind"} and {d["camera"] for d in diffs} == {"nerf-world"}
    assert by["noise"]["success_pct"] == -20.0 and by["noise"]["gap_pct"] == 15.0
    assert by["noise"]["rmse_m"] == pytest.approx(0.1 - 0.05, abs=1e-4)
    assert by["noise+wind"]["success_pct"] == 0.0 and by["noise+wind"]["gap_pct"] == -10.0
    assert result_rows(nerf)[0]["far_pct"] == 12.5 and result_rows(world)[0]["far_pct"] is None
    # variants that differ in something else as well are not paired
    assert camera_differences([("train.seed=0 evaluate.camera=world", world),
                               ("train.seed=1 evaluate.camera=nerf", nerf)]) == []
    paired = camera_differences([("train.seed=1 evaluate.camera=world", world), ("train.seed=1 evaluate.camera=nerf", nerf)])
    assert [d["variant"] for d in paired] == ["train.seed=1"] * 2


def test_the_results_table_aligns_its_columns():
    rows = result_rows([_result("noise", "world", 1.0, -0.116, [0.03, 0.04, 0.0])], "")
    header, rule, line = format_table(rows)
    assert header.split() == list(rows[0]) and len(header) == len(rule) == len(line)
    assert line.split()[:4] == ["(base)", "tn50-bc", "noise", "world"] and " -11.6 " in line and "0.05" in line
    assert format_table([]) == []
