"""The whole graph on the tiny profile, end to end, with the real libraries (PyBullet, COLMAP,
MCAP, OSQP, torch, Rerun): one run shared by the tests of this module, each asserting a real
outcome of one stage or of the engine on the real stages.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
STAGES = ["tube", "demo", "colmap", "align", "nerf", "task", "realdb", "render", "randomize", "train", "evaluate"]


def cli(store: Path, *args: str, timeout: float = 1500) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO), TUBENERF_STORE=str(store))
    return subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO, env=env)


def show(store: Path, stage: str, *sel: str) -> dict:
    r = cli(store, "show", stage, "--json", "--profile", "tiny", *sel)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.fixture(scope="module")
def store(tiny_build, tmp_path_factory) -> Path:
    """A copy of the session's tiny build (tests/conftest.py), which ran every stage once."""
    assert sorted(tiny_build.ran) == sorted(STAGES), tiny_build.ran
    return tiny_build.copy(tmp_path_factory.mktemp("pipeline") / "store")


def test_demo_logs_a_flight_that_tracks(store):
    m = show(store, "demo")["metrics"]
    assert m["violations"] == 0 and m["steps"] == 80 and m["images"] >= 80
    assert max(m["rmse_m"]) < 0.5


def test_colmap_registers_the_tiny_frames_and_align_is_metric(store):
    c, a = show(store, "colmap")["metrics"], show(store, "align")["metrics"]
    assert c["registered"] == c["frames"] == 24 and c["reproj_px"] < 1.0
    assert a["ate_gt_rmse_m"] < 0.15 and 0.05 < a["scale"] < 20


@pytest.mark.xdist_group("textureless-demo")  # the two build one demo: on one worker
def test_the_world_without_textures_stops_colmap_with_one_message_and_exit_2(store):
    before = {s: show(store, s)["output_digest"] for s in ("demo", "colmap")}
    r = cli(store, "run", "colmap", "--profile", "tiny", "-s", "demo.textured=false")
    assert r.returncode == 2, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
    assert "colmap" in r.stderr and "registered" in r.stderr and "too little texture" in r.stderr, r.stderr
    assert {s: show(store, s)["output_digest"] for s in ("demo", "colmap")} == before


@pytest.mark.xdist_group("textureless-demo")  # the two build one demo: on one worker
def test_the_world_without_textures_let_through_colmap_is_refused_by_align_and_exit_1(store):
    """Its floors lowered, colmap keeps the textureless room's model (22 of 24 frames, about 360 points,
    169 SIFT keypoints a frame: a warning); 4 of its cameras disagree with the estimator (the others
    4 cm off, against 0.3 cm textured), and align's outcome floor refuses it, naming colmap's warning."""
    sel = ("-s", "demo.textured=false", "-s", "colmap.min_points=0", "-s", "colmap.min_registered_ratio=0.5")
    r = cli(store, "run", "align", "--profile", "tiny", *sel)
    assert r.returncode == 1, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
    assert "agree with the estimator after the alignment, below the floor align.min_inlier_ratio = 0.9" in r.stderr
    assert "colmap warned: too little texture" in r.stderr, r.stderr
    c = show(store, "colmap", *sel)["metrics"]
    assert c["median_keypoints"] < 300 and c["warnings"] and not c["retried"] and c["first_octave_used"] == -1


def test_realdb_returns_exactly_the_observations_inside_the_tube(store):
    from tubenerf_flow.control.tube import TubeDesign

    db = np.load(Path(show(store, "realdb")["output_path"]) / "realdb.npz")
    design = TubeDesign.from_json(json.loads((Path(show(store, "tube")["output_path"]) / "tube.json").read_text()))
    ptr = db["cand_ptr"]
    for t in range(len(ptr) - 1):
        got = set(db["cand_idx"][ptr[t]:ptr[t + 1]].tolist())
        dev = db["real_x_hat"].astype(float) - db["x_bar"][t].astype(float)
        truth = set(np.flatnonzero(np.all((dev >= design.z.lo - 1e-6) & (dev <= design.z.hi + 1e-6), 1)).tolist())
        assert got == truth, t  # only inside, and all of them (render caps them with eps_bar)


def test_a_task_nobody_flew_is_flown_in_the_nerf_camera_simulator(store):
    """-s task.trajectory=circle (T2): the expert flies it with NeRF images; realdb then finds
    fewer real views along it than along the demonstration's own flight; nerf is not rebuilt."""
    T2 = ("-s", "task.trajectory=circle")
    st = _states(store, *T2)
    assert {s for s, v in st.items() if v != "fresh"} == {"task", "realdb", "render", "randomize", "train", "evaluate"}
    r = cli(store, "run", "realdb", "--profile", "tiny", "--json", *T2)
    assert r.returncode == 0, r.stderr[-3000:]
    t = show(store, "task", *T2)["metrics"]
    assert t["source"] == "nerf-sim" and t["trajectory"] == "circle" and t["steps"] == 60
    assert max(t["rmse_m"]) < 0.6  # the expert tracks T2 on NeRF images and its estimator
    db = np.load(Path(show(store, "realdb", *T2)["output_path"]) / "realdb.npz")
    assert db["images"].shape[0] == 60 and db["images"].std() > 2.0  # rendered, not blank
    assert show(store, "realdb", *T2)["metrics"]["inside_total"] < show(store, "realdb")["metrics"]["inside_total"]


def test_render_samples_lie_in_the_tube_with_actions_in_U(store):
    from tubenerf_flow.control.tube import TubeDesign

    r = show(store, "render")
    n_samples, eps = r["params"]["n_samples"], r["params"]["eps_bar"]
    design = TubeDesign.from_json(json.loads((Path(show(store, "tube")["output_path"]) / "tube.json").read_text()))
    db = np.load(Path(show(store, "realdb")["output_path"]) / "realdb.npz")
    out = Path(r["output_path"])
    index = json.loads((out / "index.json").read_text())
    per_step = {}
    for sh in index["shards"]:
        s = np.load(out / sh["file"])
        for t in np.unique(s["step"]):
            m = s["step"] == t
            syn = m & (s["source"] == 2)
            dev = s["x"][syn].astype(float) - db["x_bar"][t]
            assert np.all((dev >= design.z.lo - 1e-5) & (dev <= design.z.hi + 1e-5)), t
            assert np.all((s["u"][m] >= design.u.lo - 1e-5) & (s["u"][m] <= design.u.hi + 1e-5)), t
            per_step[int(t)] = (int(np.sum(m & (s["source"] == 1))), int(np.sum(syn)))
    assert sorted(per_step) == list(range(len(db["x_bar"])))
    for t, (n_real, n_syn) in per_step.items():
        assert n_real <= eps * n_samples + 1e-9 and n_real + n_syn == n_samples


def test_train_exports_onnx_that_matches_torch(store):
    m = show(store, "train")["metrics"]
    assert m["onnx_max_abs_diff"] <= 1e-4 and m["epochs"] >= 1 and np.isfinite(m["val_loss"])
    score = m["rounds_log"][0]["score"]  # one round, scored in the NeRF-camera simulator
    assert set(score) == {"noise", "noise+wind"}
    assert all(1 <= s["episode_length_mean"] <= s["steps"] for s in score.values())
    out = Path(show(store, "train")["output_path"])
    assert (out / "policy.onnx").stat().st_size > 10_000 and (out / "curves.png").exists()


def test_the_trained_student_flies_the_tiny_episode_further_than_an_untrained_one(store):
    """In the world camera, under noise + wind, the trained student stays inside X for longer than an
    untrained student of the same architecture and normalization, flown by evaluate on the same
    episodes (x0, noise and wind draws); under noise alone it does no worse. It also imitates the
    expert on held-out demonstration steps far better.

    Measured on the tiny profile (N_samples = 32), three training seeds: 57, 58 and 60 of 60 steps
    under noise + wind against the untrained student's 21.5 to 22 (it hovers and the wind carries it
    out of X), 60 against 60 under noise. The tiny NeRF (16.5 dB) is too coarse for the student to
    track the reference (x RMSE about 2 m): that is the quick profile's job."""
    from tubenerf_flow.policy.loader import ShardDataset
    from tubenerf_flow.policy.net import load_student, untrained_like
    from tubenerf_flow.policy.train import evaluate_loss

    res = {r["env"]: r for r in show(store, "evaluate")["metrics"]["results"]}
    wind, noise = res["noise+wind"], res["noise"]
    assert wind["episode_length_mean"] >= wind["untrained_episode_length_mean"] + 10, wind
    assert noise["episode_length_mean"] >= noise["untrained_episode_length_mean"], noise

    trained = load_student(Path(show(store, "train")["output_path"]) / "student.pt")
    untrained = untrained_like(trained)
    val = ShardDataset(show(store, "randomize")["output_path"], "val", 10, shuffle=False)
    assert evaluate_loss(trained, val) < 0.5 * evaluate_loss(untrained, val)


@pytest.mark.long(cpu_s=30)
def test_a_dr_round_collects_under_wind_and_trains_on_the_aggregate(store):
    """train.rounds = 2 for dr-bc: round 2 flies one expert demonstration in the NeRF-camera simulator
    under a wind force from W_T, aggregates it with round 1's set, refits the normalization on the
    aggregate, and is scored after each round."""
    from tubenerf_flow.world.params import MultirotorParams

    sel = ("-s", "train.method=dr-bc", "-s", "train.rounds=2", "-s", "train.demos_per_round=1",
           "-s", "train.collect_steps=15", "-s", "train.score_steps=15", "-s", "train.score_episodes=1")
    r = cli(store, "run", "train", "--profile", "tiny", "--json", *sel)
    assert r.returncode == 0, r.stderr[-3000:]
    train = show(store, "train", *sel)
    m = train["metrics"]
    first, second = m["rounds_log"]
    assert (first["demos"], second["demos"], m["demos"]) == (1, 2, 2)
    assert second["n_train"] + second["n_val"] == first["n_train"] + first["n_val"] + 15  # aggregated
    lo, hi = train["params"]["wind_weight_frac"]
    (wind,) = second["wind_force_n"]
    assert lo * MultirotorParams().weight_n - 1e-3 <= np.linalg.norm(wind) <= hi * MultirotorParams().weight_n + 1e-3  # |F| in W_T
    assert all(set(e["score"]) == {"noise", "noise+wind"} for e in (first, second))
    assert np.isfinite(second["val_loss"]) and second["val_loss"] < 10  # normalized on the aggregate
    # The artifact keeps the log without its seconds (the manifest's metric has them): the same
    # bytes however busy the machine was.
    from tubenerf_flow.imitation.rounds import TIMED_KEYS

    stored = json.loads((Path(train["output_path"]) / "rounds.json").read_text())
    assert stored == [{k: v for k, v in e.items() if k not in TIMED_KEYS} for e in m["rounds_log"]]
    assert all(e["wall_s"] > 0 for e in m["rounds_log"])
    # The refit itself: round 1's statistics are those of the randomize set; the saved (round-2)
    # student's label statistics must be the aggregate's, which adds a wind flight, so they differ.
    from tubenerf_flow.policy.loader import ShardDataset
    from tubenerf_flow.policy.net import Student, load_student
    from tubenerf_flow.policy.train import fit_norm_stats

    model = load_student(Path(train["output_path"]) / "student.pt")
    round1 = Student(model.config)  # stores round 1's statistics as the model stores its own (floored)
    round1.set_normalization(fit_norm_stats(ShardDataset(show(store, "randomize", *sel)["output_path"], "train",
                                                         train["params"]["val_every"])))
    labels = ("u_mean", "u_std", "x_mean", "x_std")
    kept = np.concatenate([getattr(round1, k).numpy().ravel() for k in labels])
    saved = np.concatenate([getattr(model, k).numpy().ravel() for k in labels])
    assert np.all(np.isfinite(saved)) and not np.allclose(saved, kept, rtol=1e-3, atol=1e-4)


def test_evaluate_metrics_are_finite(store):
    res = show(store, "evaluate")["metrics"]["results"]
    assert {r["env"] for r in res} == {"noise", "noise+wind"}
    for r in res:
        for k in ("success_rate", "episode_length_mean", "expert_gap"):
            assert np.isfinite(r[k]), (k, r)
        assert all(np.isfinite(r["rmse_m"]))
    noise = next(r for r in res if r["env"] == "noise")
    assert noise["untrained_episode_length_mean"] >= 1  # the untrained floor was flown on the same episodes
    out = Path(show(store, "evaluate")["output_path"])
    assert "| method | N_samples | task | env |" in (out / "report.md").read_text()


def test_evaluate_sweep_report_puts_the_variants_in_one_table(store):
    from tubenerf_flow.flow import Artifact
    from tubenerf_flow.flow.graph import load_stage

    m = show(store, "evaluate")
    art = Artifact("evaluate", Path(m["output_path"]), m["output_digest"], m["params"], m["metrics"])
    text = load_stage("evaluate", REPO / "stages" / "evaluate.py").sweep_report([("task.trajectory=demo", art),
                                                                                ("task.trajectory=circle", art)])
    rows = [line for line in text.splitlines() if line.startswith("| task.trajectory=")]
    assert len(rows) == 2 * len(m["metrics"]["results"]) and text.count("| variant |") == 1


def _states(store, *sel):
    r = cli(store, "status", "evaluate", "--json", "--profile", "tiny", *sel)
    return {json.loads(line)["stage"]: json.loads(line)["state"] for line in r.stdout.splitlines()}


def test_a_param_reruns_only_its_stage_and_what_depends_on_it(store):
    st = _states(store, "-s", "randomize.seed=1")
    assert {s for s, v in st.items() if v != "fresh"} == {"randomize", "train", "evaluate"}
    st = _states(store, "-s", "render.eps_bar=0.25")
    assert {s for s, v in st.items() if v != "fresh"} == {"render", "randomize", "train", "evaluate"}
    st = _states(store, "-s", "render.n_samples=6", "-s", "train.method=tn6-bc")  # the name says what is rendered
    assert {s for s, v in st.items() if v != "fresh"} == {"render", "randomize", "train", "evaluate"}
    st = _states(store, "-s", "colmap.overlap=5")
    assert {s for s, v in st.items() if v != "fresh"} == {"colmap", "align", "nerf", "render", "randomize", "train",
                                                         "evaluate"}
    assert _states(store) == {s: "fresh" for s in STAGES}


def test_view_writes_every_stage_into_one_recording(store, tmp_path):
    from rerun.chunk import RrdReader

    rrd = tmp_path / "all.rrd"
    r = cli(store, "view", "--profile", "tiny", "--out", str(rrd))
    assert r.returncode == 0, r.stderr
    rows: dict[str, int] = {}
    for chunk in RrdReader(rrd).stream():
        rows[str(chunk.entity_path)] = rows.get(str(chunk.entity_path), 0) + chunk.num_rows
    for stage in STAGES:
        assert any(p.startswith(f"/{stage}/") for p in rows), stage
    assert rows["/demo/camera/image"] == 80  # one onboard image per demo step
    assert rows["/colmap/points"] >= 1 and any(p.startswith("/colmap/cameras/") for p in rows)


def test_view_spawn_opens_the_file_in_the_viewer_on_path(store, tmp_path):
    """--spawn starts `rerun FILE` detached where there is a display, and says why not where there is
    none. (The real viewer needs a GPU window; a stand-in on PATH records how it was started.)"""
    fake = tmp_path / "bin" / "rerun"
    fake.parent.mkdir()
    fake.write_text(f"#!/bin/sh\necho \"$@\" > {tmp_path / 'args.txt'}\n")
    fake.chmod(0o755)
    base = dict(os.environ, PYTHONPATH=str(REPO), TUBENERF_STORE=str(store), PATH=f"{fake.parent}:{os.environ['PATH']}")
    rrd = tmp_path / "tube.rrd"
    run = lambda env: subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", "view", "tube", "--profile", "tiny",  # noqa: E731
                                      "--out", str(rrd), "--spawn"], capture_output=True, text=True, cwd=REPO, env=env)
    headless = run({k: v for k, v in base.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")})
    assert headless.returncode == 0 and "no display here" in headless.stdout and rrd.exists()
    shown = run({**base, "DISPLAY": ":0"})
    assert shown.returncode == 0 and f"opened in the viewer: {fake}" in shown.stdout, shown.stdout
    for _ in range(50):
        if (tmp_path / "args.txt").exists():
            break
        time.sleep(0.1)
    assert (tmp_path / "args.txt").read_text().strip() == str(rrd)


def test_view_names_what_is_not_built(tmp_path):
    r = cli(tmp_path / "empty", "view", "demo", "--profile", "tiny")
    assert r.returncode == 2 and "not built: demo" in r.stderr and "tubenerf-flow run demo --profile tiny" in r.stderr


@pytest.mark.long(cpu_s=110)  # Ray's processes are not the test's children: 110 s of wall time, alone on a core
def test_ray_executor_builds_identical_artifacts(store):
    """A local Ray (2 CPUs) fans out render shards and evaluation rollouts; digests must match."""
    import ray  # noqa: F401 - installed by `make test` (requirements-dev.txt); a missing Ray is a failure

    before = {s: show(store, s)["output_digest"] for s in ("render", "evaluate")}
    r = cli(store, "run", "evaluate", "--profile", "tiny", "--executor", "ray", "--force", "render",
            "--force", "evaluate", "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    ran = {json.loads(line)["stage"] for line in r.stdout.splitlines() if '"ran"' in line}
    assert ran == {"render", "evaluate"}  # identical render output: early cutoff spares randomize and train
    assert {s: show(store, s)["output_digest"] for s in ("render", "evaluate")} == before


def _summary(stdout: str) -> dict:
    lines = [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]
    (s,) = [x for x in lines if x.get("status") == "summary"]
    return s


@pytest.mark.long(cpu_s=70)
def test_evaluate_in_both_cameras_prints_one_table_with_their_difference(store):
    """`-s evaluate.camera=world,nerf`: the same episodes flown seeing the world's camera and the
    NeRF's, one table on stdout with both rows and their difference; --json carries the same rows."""
    sel = ("-s", "evaluate.camera=world,nerf")
    # in the stage's own process: the pool runs end to end in the user's-flight test below (no key depends on it)
    r = cli(store, "run", "evaluate", "--profile", "tiny", "--executor", "serial", *sel)
    assert r.returncode == 0, r.stderr[-3000:]
    header, rule, *body = [line for line in r.stdout.splitlines() if line and not line.startswith("report: ")]
    assert header.split()[:4] == ["variant", "method", "env", "camera"] and set(rule) <= {"-", " "}
    cams = [line.split()[3] for line in body]
    assert sorted(cams) == ["nerf"] * 2 + ["nerf-world"] * 2 + ["world"] * 2, r.stdout
    reports = [line[len("report: "):] for line in r.stdout.splitlines() if line.startswith("report: ")]
    assert len(reports) == 3 and all(Path(p).is_file() for p in reports)  # two variants' reports and the sweep's
    assert "The NeRF camera against the world camera" in Path(reports[-1]).read_text()

    rows = _summary(cli(store, "run", "evaluate", "--profile", "tiny", "--json", *sel).stdout)["rows"]
    by = {(x["env"], x["camera"]): x for x in rows}
    for env in ("noise", "noise+wind"):
        w, n, d = by[env, "world"], by[env, "nerf"], by[env, "nerf-world"]
        assert d["success_pct"] == round(n["success_pct"] - w["success_pct"], 1)
        assert d["rmse_m"] == round(n["rmse_m"] - w["rmse_m"], 4)
        assert n["expert_success_pct"] == w["expert_success_pct"]  # the expert sees no image: the same flights
        assert 0 <= n["far_pct"] <= 100 and w["far_pct"] is None
    # camera=world is what the built-in world's default (auto) flies: the same episodes, the same outcome
    auto = {x["env"]: x for x in show(store, "evaluate")["metrics"]["results"]}
    world = {x["env"]: x for x in show(store, "evaluate", "-s", "evaluate.camera=world")["metrics"]["results"]}
    for env in auto:
        assert auto[env]["camera"] == "world"
        assert {k: auto[env][k] for k in ("success_rate", "expert_gap", "rmse_m")} == \
            {k: world[env][k] for k in ("success_rate", "expert_gap", "rmse_m")}
    m = show(store, "evaluate", "-s", "evaluate.camera=nerf")
    nerf = m["metrics"]["results"][0]
    assert nerf["camera"] == "nerf" and "psnr_holdout_db" in nerf and 0 <= nerf["nerf_far_share_mean"] <= 1
    assert "Where the NeRF camera leaves what it has seen" in (Path(m["output_path"]) / "report.md").read_text()


@pytest.mark.slow
@pytest.mark.long(cpu_s=90)  # 56 s alone: 66 CPU-s in its stages
def test_a_users_flight_written_with_mcap_is_evaluated_in_the_nerf_camera(store, tmp_path):
    """A user's own flight (an MCAP written with the mcap library, no built-in world in it) runs
    through `run evaluate` to a results table in the NeRF camera; the world camera is refused."""
    from tubenerf_flow.logs.mcap_io import read_demo_mcap

    from tests.logs.foreign import write_foreign

    log = read_demo_mcap(Path(show(store, "demo")["output_path"]) / "demo.mcap")
    flight = write_foreign(tmp_path / "flight.mcap", log, drop=("/ground_truth/pose",))
    # a coarser field, 8 samples a step, a shorter training, one episode per environment and no untrained
    # baseline: this test is about the way through, not the student (the NeRF's floors still judge it)
    sel = ("-s", f"demo.source={flight}", "-s", "nerf.steps=[100]", "-s", "train.method=tn8-bc",
           "-s", "train.max_epochs=3", "-s", "train.score_single_round=false", "-s", "evaluate.episodes=1",
           "-s", "evaluate.untrained_baseline=false")
    r = cli(store, "run", "evaluate", "--profile", "tiny", "--json", *sel)
    assert r.returncode == 0, r.stderr[-3000:]
    s = _summary(r.stdout)
    assert {x["camera"] for x in s["rows"]} == {"nerf"} and {x["env"] for x in s["rows"]} == {"noise", "noise+wind"}
    assert all(Path(p).is_file() for p in s["reports"])
    res = show(store, "evaluate", *sel)["metrics"]["results"]
    assert all(np.isfinite(x["expert_gap"]) and x["expert_success_rate"] == 1.0 for x in res)
    r = cli(store, "run", "evaluate", "--profile", "tiny", *sel, "-s", "evaluate.camera=world")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "evaluate.camera=nerf" in r.stderr and "user's flight" in r.stderr


def test_paper_table_reads_table_ii_and_fig_4_from_the_store(store, tmp_path):
    """benchmarks/paper_table.py on this store: Tube-NeRF-100 scaled to the tiny profile's tn32-bc, one
    round: the module's own variant, so nothing is rebuilt (the study resumes); its row is the manifests'."""
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "paper_table.py"), "--profile", "tiny",
                        "--methods", "tn100-bc", "--rounds", "1,1", "--store", str(store), "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=900, cwd=REPO)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "paper_table: tn100-bc: built 0 stages" in r.stderr
    doc = json.loads((tmp_path / "paper_table-tiny.json").read_text())
    (row,) = doc["rows"]
    score = show(store, "train")["metrics"]["rounds_log"][0]["score"]
    results = {x["env"]: x for x in show(store, "evaluate")["metrics"]["results"]}
    for env in ("noise", "noise+wind"):
        assert row[f"success_nerf_{env}"] == pytest.approx(100 * score[env]["success_rate"])
        assert row[f"gap_nerf_{env}"] == pytest.approx(100 * score[env]["expert_gap"])
        assert row[f"success_eval_{env}"] == pytest.approx(100 * results[env]["success_rate"])
    md = (tmp_path / "paper_table-tiny.md").read_text()
    cost = doc["protocol"]["cost"]  # every stage of the variant, from its manifests
    assert set(cost["stages"]) >= {"tube", "demo", "colmap", "nerf", "render", "train", "evaluate"}
    assert cost["measured"]["cpu_s"] == pytest.approx(sum(show(store, s)["cpu_seconds"] for s in cost["stages"]))
    assert "## What it cost" in md and "| CPU |" in md
    assert f"| tn100-bc (as tn32-bc) | - (yes) | 100.0 / {100 * score['noise']['success_rate']:.1f} / " in md
    assert "seeds (tube-nerf): 1 (0); the paper: 10" in md and (tmp_path / "paper_fig4-tiny.png").stat().st_size > 10_000
