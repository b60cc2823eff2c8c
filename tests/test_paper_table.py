"""benchmarks/paper_table.py's figures from synthetic round logs: Table II's cells, the demonstrations
to 70 %, the time to full length and its ratio to the best DR method, the 95 % CI, the protocol
header, and Fig. 4 written as a PNG. (Its CLI on a tiny store: tests/test_pipeline_tiny.py.)"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

SPEC = importlib.util.spec_from_file_location("paper_table", Path(__file__).parents[1] / "benchmarks" / "paper_table.py")
pt = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(pt)


def _rec(method, seed, lengths, success, gaps, walls, data_s=10.0, k=10, violations=0, steps=300, data_cpu_s=None):
    """One variant's record: per round, the score in both environments (the same in each)."""
    rounds = []
    for i, (n, s, g, w) in enumerate(zip(lengths, success, gaps, walls)):
        score = {env: {"episode_length_mean": n, "success_rate": s, "expert_gap": g, "steps": steps, "episodes": 10}
                 for env in ("noise", "noise+wind")}
        rounds.append({"round": i + 1, "demos": 1 + k * i, "wall_s": w, "cpu_s": 2 * w,
                       "collect_violations": violations if i else 0, "score": score})
    ev = {env: {"success_rate": 0.5, "expert_gap": 0.25, "episode_length_mean": 200.0, "episodes": 10, "steps": steps}
          for env in ("noise", "noise+wind")}
    return {"method": method, "as": method, "seed": seed, "rounds": rounds, "data_s": data_s, "data_cpu_s": data_cpu_s,
            "nerf_s": 300.0,
            "evaluate": ev, "evaluate_camera": "world", "k": k, "score_episodes": 10, "score_steps": 0}


RECS = {
    "bc": [_rec("bc", 0, [100, 250, 300], [0.2, 0.6, 0.9], [1.0, 0.5, 0.2], [5, 50, 100]),
           _rec("bc", 1, [120, 300, 300], [0.4, 0.8, 1.0], [1.0, 0.5, 0.4], [5, 60, 120])],
    "dr-bc": [_rec("dr-bc", 0, [50, 300, 300], [0.0, 1.0, 1.0], [2.0, 0.3, 0.1], [5, 40, 90], violations=1,
                   data_cpu_s=12.0)],
    "tn50-bc": [_rec("tn50-bc", 0, [300, 300], [1.0, 1.0], [0.1, 0.08], [20, 30], data_s=8.0, k=1, data_cpu_s=9.0),
                _rec("tn50-bc", 1, [300, 300], [1.0, 1.0], [0.3, 0.1], [22, 34], data_s=6.0, k=1, data_cpu_s=7.0)],
    "dagger": [{"method": "dagger", "as": "dagger", "seed": 0, "error": "train failed"}],
}
PROTOCOL = {"profile": "unit", "seeds": {"baselines": [0, 1], "tube-nerf": [0, 1]}, "rounds": [3, 2],
            "demos": {"the baselines": 21, "Tube-NeRF": 2}, "k": "K = 10 for bc", "score_episodes": 10, "score_steps": 300,
            "evaluate_camera": "world", "evaluate_episodes": 10, "sample_scale": 1.0, "run_as": [], "commit": "abc1234",
            "machine": "2 cores", "date": "2026-12-24", "command": "python benchmarks/paper_table.py --profile unit"}


def test_mean_ci_is_students_t_over_seeds():
    assert pt.mean_ci([100, 120]) == pytest.approx((110.0, 127.062), abs=1e-3)  # t(0.975, 1) = 12.706
    assert pt.mean_ci([7.0]) == (7.0, 0.0)


def test_table_rows_read_the_rounds_as_the_paper_does():
    bc, dr, tn, dagger = (pt.summarize(m, r) for m, r in RECS.items())
    assert bc["demos70_noise"] == 11  # seed-averaged success 0.3, 0.7, 0.95: 70 % first at 11 demonstrations
    assert bc["success_nerf_noise"] == pytest.approx(95.0) and bc["gap_nerf_noise+wind"] == pytest.approx(30.0)
    assert bc["success_eval_noise"] == pytest.approx(50.0) and bc["gap_eval_noise"] == pytest.approx(25.0)
    assert bc["full_noise"] == {"time_s": pytest.approx(10 + 110), "cpu_time_s": None, "demos": 21}  # lengths 110, 275, 300
    assert bc["safe"] is True and dr["safe"] is False and tn["safe"] is True
    assert dr["full_noise+wind"] == {"time_s": 50.0, "cpu_time_s": 92.0, "demos": 11}  # CPU: 12 + 2 x 40
    assert tn["full_noise+wind"] == {"time_s": pytest.approx(28.0), "cpu_time_s": pytest.approx(50.0), "demos": 1}
    # wall (8 + 20 + 6 + 22) / 2, CPU (9 + 40 + 7 + 44) / 2
    assert [(r["env"], r["ratio"]) for r in pt.time_ratios([bc, dr, tn], "cpu_time_s")] == \
        [("noise", pytest.approx(50 / 92)), ("noise+wind", pytest.approx(50 / 92))]
    assert pt.time_ratios([bc, tn], "cpu_time_s") == []  # no DR method with CPU seconds: no CPU ratio
    assert [p["length_ci"] for p in bc["curves"]["noise"]] == pytest.approx([127.062, 317.655, 0.0], abs=1e-3)
    assert dagger["errors"] == ["seed 0: train failed"] and not dagger["seeds"]
    (ratio, _) = pt.time_ratios([bc, dr, tn, dagger])
    short = pt.summarize("tn50-bc", [_rec("tn50-bc", 0, [200, 250], [0.0, 0.0], [0.1, 0.1], [20, 30], k=1)])
    assert [r["ratio"] for r in pt.time_ratios([dr, short])] == [None, None]  # Tube-NeRF short of full length: no ratio
    assert ratio == {"method": "tn50-bc", "env": "noise", "ratio": pytest.approx(28 / 50), "vs": "dr-bc", "bound": None}


def test_a_dr_method_that_never_flies_full_length_bounds_the_ratio():
    dr = pt.summarize("dr-bc", [_rec("dr-bc", 0, [50, 200], [0.0, 0.5], [2.0, 0.3], [5, 40])])
    tn = pt.summarize("tn50-bc", RECS["tn50-bc"])
    assert dr["full_noise"] is None
    ratios = pt.time_ratios([dr, tn])
    assert [(r["env"], r["ratio"], r["bound"]) for r in ratios] == [("noise", pytest.approx(28 / 50), "<"),
                                                                     ("noise+wind", pytest.approx(28 / 50), "<")]
    # two DR methods short of full length: the best one's time is above the shorter whole time (20 s), not the longer
    quick = pt.summarize("dr-dagger", [_rec("dr-dagger", 0, [50, 200], [0.0, 0.5], [2.0, 0.3], [5, 10])])
    assert [(r["ratio"], r["vs"], r["bound"]) for r in pt.time_ratios([dr, quick, tn])] == \
        [(pytest.approx(28 / 20), "dr-dagger", "<")] * 2


def test_a_dr_method_at_full_length_gives_only_a_floor_while_a_faster_one_may_still_get_there():
    tn = pt.summarize("tn50-bc", RECS["tn50-bc"])
    reached = pt.summarize("dr-bc", RECS["dr-bc"])  # full length after 50 s
    quick = pt.summarize("dr-dagger", [_rec("dr-dagger", 0, [50, 200], [0.0, 0.5], [2.0, 0.3], [5, 10])])  # 20 s so far
    slow = pt.summarize("dr-dagger", [_rec("dr-dagger", 0, [50, 200], [0.0, 0.5], [2.0, 0.3], [5, 90])])  # 100 s so far
    assert [(r["ratio"], r["bound"]) for r in pt.time_ratios([reached, quick, tn])] == [(pytest.approx(28 / 50), ">")] * 2
    assert [(r["ratio"], r["bound"]) for r in pt.time_ratios([reached, slow, tn])] == [(pytest.approx(28 / 50), None)] * 2


def test_results_are_markdown_json_and_a_png_with_the_paper_beside_ours(tmp_path):
    doc = pt.write_results(RECS, PROTOCOL, tmp_path)
    md = (tmp_path / "paper_table-unit.md").read_text()
    assert "| bc | yes (yes) | 95.5 / 95.0 / 50.0 | 13.0 / 95.0 / 50.0 |" in md  # paper / NeRF cam / eval cam
    assert "| dr-bc | no (yes) |" in md and "| 30 / 11 | - / 11 |" in md
    assert "| dagger | failed: seed 0: train failed |" in md
    assert "seeds (baselines): 2 (0, 1); the paper: 10" in md and "evaluated the baselines after 21 demonstrations (the paper: 150) and Tube-NeRF after 2" in md
    assert "the NeRF, 300 s, is left out" in md
    assert "- tn50-bc / best DR (dr-bc), noise + wind: 0.560 (the paper: < 0.5)" in md
    assert "- tn50-bc / best DR (dr-bc), noise + wind, in CPU seconds (the stages' processes, which a shared or " \
           "paused machine does not inflate): 0.543" in md
    stored = json.loads((tmp_path / "paper_table-unit.json").read_text())
    assert stored["rows"][0]["demos70_noise"] == 11 and stored["paper"]["bc"]["success"] == [95.5, 13.0]
    assert stored["ratios"] == json.loads(json.dumps(doc["ratios"]))
    import matplotlib.image

    img = matplotlib.image.imread(tmp_path / "paper_fig4-unit.png")
    assert img.shape[0] > 400 and img.shape[1] > 800 and img.std() > 0.05  # two rows of two panels, drawn


def test_a_partial_table_names_what_is_not_built_and_reads_the_rest(tmp_path):
    """``--built-only`` (a study still running): the variants not built are listed in the header, a method
    with none built says so (not "failed"), and a method with some seeds built is read from those."""
    recs = {"tn50-bc": [RECS["tn50-bc"][0], {"method": "tn50-bc", "as": "tn50-bc", "seed": 1, "error": pt.NOT_BUILT}],
            "dr-bc": RECS["dr-bc"],
            "dagger": [{"method": "dagger", "as": "dagger", "seed": 0, "error": pt.NOT_BUILT}]}
    protocol = dict(PROTOCOL, not_built=["tn50-bc seed 1", "dagger seed 0"])
    doc = pt.write_results(recs, protocol, tmp_path)
    md = (tmp_path / "paper_table-unit.md").read_text()
    assert "**a partial table** (`--built-only`, the study not finished): not built yet: tn50-bc seed 1, dagger seed 0" in md
    assert "| dagger | not built yet |" in md and "failed" not in md
    (tn,) = [r for r in doc["rows"] if r["method"] == "tn50-bc"]
    assert tn["seeds"] == [0] and tn["errors"] == ["seed 1: not built yet"]


def _staged(rec, train_s, **own):
    """``rec`` with its stages: a shared NeRF, its own train (``train_s`` wall, 2× CPU) and ``own``."""
    stages = {"nerf": {"key": "n0", "seconds": 100.0, "cpu_seconds": 150.0},
              "train": {"key": f"t-{rec['method']}-{rec['seed']}", "seconds": train_s, "cpu_seconds": 2 * train_s}}
    stages.update({st: {"key": k, "seconds": s, "cpu_seconds": s} for st, (k, s) in own.items()})
    return dict(rec, stages=stages)


def test_the_cost_counts_each_build_once_and_projects_the_papers_protocol():
    """Shared stages once; a baseline's train grown by its per-round increments, linear in the
    demonstrations (here 45 and 55 s for 11 and 21 demonstrations: 34 + 1 × demos), plus its per-round
    rest; Tube-NeRF as run; the variants spread longest first over the nodes."""
    bc = _staged(_rec("bc", 0, [100, 250, 300], [0.2, 0.6, 0.9], [1.0, 0.5, 0.2], [5, 50, 105]), 120.0,
                 render=("r-none", 4.0))
    tn0 = _staged(RECS["tn50-bc"][0], 40.0, render=("r-tn", 60.0))
    tn1 = _staged(RECS["tn50-bc"][1], 44.0, render=("r-tn", 60.0))  # the same render: built once
    c = pt.cost({"bc": [bc], "tn50-bc": [tn0, tn1], "dagger": RECS["dagger"]}, seeds=10, rounds=5, nodes=4)
    assert c["builds"] == 6 and c["shared"] == ["nerf"]
    assert c["stages"]["render"] == {"builds": 2, "wall_s": 64.0, "cpu_s": 64.0}
    assert c["measured"] == {"wall_s": pytest.approx(100 + 120 + 4 + 40 + 60 + 44), "cpu_s": pytest.approx(150 + 240 + 4 + 80 + 60 + 88)}
    # bc, wall: rounds at 1, 11, 21 demos, cumulative 5, 50, 105 -> increments 45 (11), 55 (21): 34 + 1 x demos;
    # rounds 4, 5 at 31, 41 demos: 65 + 75; the rest per round (120 - 105) / 3 = 5, two more rounds: 10
    bc_wall = 120 + 65 + 75 + 10 + 4
    assert pt._projected_train(120.0, bc["rounds"], "wall_s", 5) == pytest.approx(120 + 65 + 75 + 10)
    tn_wall = (40 + 60 + 44) / 2  # the seed that rendered owns the render; the mean of the two seeds
    p = c["projected"]["wall_s"]
    assert p["per_method"] == {"bc": pytest.approx(bc_wall), "tn50-bc": pytest.approx(tn_wall)}
    assert p["shared"] == 100 and p["one_machine"] == pytest.approx(100 + 10 * bc_wall + 10 * tn_wall)
    # 4 nodes, 10 of 274 and 10 of 72 longest first: the bc variants 3, 3, 2, 2 a node, the tn variants fill
    loads = [0.0] * 4
    for v in [bc_wall] * 10 + [tn_wall] * 10:
        loads[loads.index(min(loads))] += v
    assert p["nodes"] == pytest.approx(100 + max(loads)) and p["nodes"] < p["one_machine"] / 3
    md = "\n".join(pt.cost_lines(c))
    assert "| render | 2 | 64 | 64 |" in md and "| wall | 0.0 h |" in md and "10 seeds a method, the baselines to 5 rounds, 41 demonstrations" in md
    assert pt._projected_train(120.0, bc["rounds"], "wall_s", 3) == 120.0  # run to the paper's rounds: as measured
    assert pt.cost({"dagger": RECS["dagger"]}) == {}
