"""The NeRF-camera simulator and the data collection beyond BC (tubenerf_flow.imitation), on real
components: a tube designed by the control library, a NeRF fitted for a few seconds on frames of
the built-in PyBullet world, the RTMPC expert, and a small student trained by the policy library.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from tubenerf_flow.control.expert import Expert
from tubenerf_flow.control.tube import TubeConfig, design_tube
from tubenerf_flow.frames import O_OTHER_IDX, T_IB
from tubenerf_flow.imitation.augment import AugmentConfig
from tubenerf_flow.imitation.collect import CollectConfig, collect
from tubenerf_flow.imitation.methods import METHODS, ImitationError, parse_method
from tubenerf_flow.imitation.nerf_sim import open_nerf_sim, reference_from_windows
from tubenerf_flow.imitation.trainset import Demonstration, combine_trainsets, write_round
from tubenerf_flow.nerf.field import scene_box
from tubenerf_flow.nerf.render import render
from tubenerf_flow.nerf.train import NerfConfig, fit
from tubenerf_flow.policy.dataset import load_shard, read_index
from tubenerf_flow.policy.loader import ShardDataset
from tubenerf_flow.policy.net import StudentConfig
from tubenerf_flow.policy.train import TrainConfig, train_student
from tubenerf_flow.imitation.world_sim import WorldSpec, open_world, task_reference
from tubenerf_flow.world.params import MultirotorParams

STEPS = 8
HW = (48, 64)


@pytest.fixture(scope="module")
def env():
    """Tube, an 8-step task reference, and a NeRF fitted to 20 world frames along T1 (64x48)."""
    torch.set_num_threads(2)
    design = design_tube(TubeConfig(mc_trajectories=500, mc_steps=60, seed=0))
    spec = WorldSpec(map_width=HW[1])
    cam = spec.mapping_camera()
    full = task_reference(design, "T1")
    with open_world(spec) as world:
        shoot = world.renderer(cam)
        poses = np.stack([T_IB(x) @ spec.T_BC for x in full[:300:15]])
        images = np.stack([shoot(T) for T in poses])
    field = fit(images, poses, cam, scene_box(poses[:, :3, 3], None, margin_m=2.0),
                NerfConfig(voxel_m=(0.4,), steps=(25,), occ_cell_m=0.4, train_width=None, batch_rays=1024, occ_every=25))
    field.requires_grad_(False)
    return {"design": design, "x_des": task_reference(design, "T1", steps=STEPS), "field": field, "camera": cam,
            "T_BC": spec.T_BC}


@pytest.fixture(scope="module")
def sim(env):
    with open_nerf_sim(env["field"], env["camera"], env["T_BC"], HW) as s:
        yield s


@pytest.fixture(scope="module")
def expert_demo(env, sim):
    return collect(sim, env["design"], env["x_des"], parse_method("bc"), CollectConfig(steps=STEPS), seed=3)


@pytest.fixture(scope="module")
def student(env, sim, expert_demo, tmp_path_factory):
    """A small student trained one epoch on the expert's demonstration in the simulator."""
    folder = tmp_path_factory.mktemp("sets") / "demo"
    write_round(folder, sim, env["design"], [expert_demo], 0, env["x_des"].shape[0] - STEPS, None, 2, (0,))
    cfg = StudentConfig(arch="small", image_hw=HW, horizon_points=read_index(folder).horizon, horizon_stride=5)
    return folder, train_student(folder, cfg, TrainConfig(max_epochs=1, val_every=0)).model


def test_methods_parse_into_who_flies_and_what_robustifies():
    assert [parse_method(m).student_flies for m in METHODS] == [False, True, False, True, False, False, True, True]
    assert [m for m in METHODS if parse_method(m).wind] == ["dr-bc", "dr-dagger"]
    assert [m for m in METHODS if parse_method(m).aggregates] == ["bc", "dagger", "dr-bc", "dr-dagger"]
    assert [parse_method(m).demos_per_round for m in METHODS] == [10, 10, 10, 10, 1, 1, 1, 1]
    with pytest.raises(ImitationError, match="tn100-dagger"):
        parse_method("tn-dagger")
    assert [parse_method(m).n_samples for m in ("bc", "dr-dagger", "tn50-bc", "tn100-dagger", "tn10-bc")] == [0, 0, 50, 100, 10]
    for bad in ("tn0-bc", "tn10-dr", "tn10bc", "tn10-bc ", "tn01-bc"):
        with pytest.raises(ImitationError):
            parse_method(bad)


@pytest.mark.parametrize("sets, n, k", [
    ([], 100, 1), (["-s", "train.method=tn20-dagger"], 20, 1), (["-s", "train.method=dr-bc"], 0, 10),
    (["-s", "train.method=bc", "-s", "train.demos_per_round=3"], 0, 3),
])
def test_the_method_name_sets_n_samples_and_k(sets, n, k):
    """No preset restates them: the train stage derives render.n_samples and K from the method."""
    import stages.train as train_stage
    from tubenerf_flow.flow.config import Resolver, load_config
    from tubenerf_flow.flow.graph import discover

    repo = Path(__file__).resolve().parents[1]
    overrides = [v for v in sets if v != "-s"]
    (variant,) = Resolver(discover(repo), load_config(repo / "pipeline.toml")).variants("paper", overrides)
    assert variant.params["render"].n_samples == n
    assert train_stage.demos_per_round(variant.params["train"]) == k


@pytest.mark.parametrize("sets, says", [
    (["-s", "render.n_samples=20"], "render.n_samples = 20 is set (by -s, the profile or a preset), but train's settings make it 50"),
    (["-s", "train.method=bc", "-s", "render.n_samples=50"], "make it 0"),
])
def test_no_selection_renders_other_than_the_method_name_promises(tmp_path, sets, says):
    import subprocess
    import sys

    repo = Path(__file__).resolve().parents[1]
    p = subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", "run", "train", "--dry-run", "--store", str(tmp_path), *sets],
                       capture_output=True, text=True, cwd=repo)
    assert p.returncode == 2 and says in p.stderr and "leave render.n_samples unset" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr
    ok = subprocess.run([sys.executable, "-m", "tubenerf_flow.cli", "run", "train", "--dry-run", "--store", str(tmp_path),
                         "-s", "train.method=tn20-bc", "-s", "render.n_samples=20"], capture_output=True, text=True, cwd=repo)
    assert ok.returncode == 0, ok.stderr


def test_reference_from_windows_rebuilds_the_task_reference(env):
    x_des, n = env["x_des"], 30
    windows = np.stack([x_des[t:t + n + 1] for t in range(STEPS)])
    np.testing.assert_array_equal(reference_from_windows(windows), x_des)


def test_simulator_renders_the_nerf_at_the_visited_poses(env, sim, expert_demo):
    r = expert_demo
    assert r.success and r.images.shape == (STEPS, *HW, 3) and r.images.dtype == np.uint8
    np.testing.assert_allclose(r.T_ICs, r.T_IBs[:STEPS] @ env["T_BC"], atol=1e-12)  # the true poses flown
    again = render(env["field"], r.T_ICs[[0, STEPS - 1]], env["camera"].scaled(HW[1], HW[0]))
    np.testing.assert_array_equal(again, r.images[[0, STEPS - 1]])
    assert r.images.std() > 2.0  # an image of the scene, not a constant fill
    assert np.abs(r.images[0].astype(int) - r.images[-1]).mean() > 0.5  # the view moves with the vehicle


def test_dagger_rollout_is_flown_by_the_student_and_labelled_by_the_expert(env, sim, student, tmp_path):
    folder0, model = student
    from tubenerf_flow.policy.controller import StudentController

    policy = StudentController(model)
    r = collect(sim, env["design"], env["x_des"], parse_method("dagger"), CollectConfig(steps=STEPS), seed=4,
                student=policy)
    n = len(r.infos)
    assert n >= 3
    d, n_h = env["design"], model.config.horizon_points
    replay = Expert(d, env["x_des"])
    for t in range(n):
        o = r.o_bars[t]
        # the student flew: u_t is its output on the rendered image
        u_student = policy(r.images[t], env["x_des"][t:t + n_h], o[list(O_OTHER_IDX)])
        np.testing.assert_allclose(r.us[t], u_student, atol=1e-6)
        # the label is Expert.act on the same estimate and measurement
        replay.reset(r.infos[t].x_hat)
        np.testing.assert_allclose(r.infos[t].u, replay.act(t, o).u, atol=1e-9)
        if t + 1 < n:  # the observer runs on the applied (student's) input
            x = r.infos[t].x_hat
            np.testing.assert_allclose(r.infos[t + 1].x_hat, d.a @ x + d.b @ r.us[t] + d.l @ (o - d.c @ x), atol=1e-9)
    assert not np.allclose(r.us[:n], [s.u for s in r.infos])  # labels are the expert's, not the student's
    # one DAgger round: the new samples carry the expert's labels and aggregate with the old set
    counts = write_round(tmp_path / "round2", sim, d, [r], 1, n_h, None, 2, (0, 2))
    assert counts == {"samples": n, "demo_samples": n, "real_samples": 0, "synthetic_samples": 0}
    new = read_index(tmp_path / "round2")
    rows = np.concatenate([load_shard(new.folder, f)["u"] for f, _ in new.shards])
    steps = np.concatenate([load_shard(new.folder, f)["step"] for f, _ in new.shards])
    np.testing.assert_allclose(rows, np.array([s.u for s in r.infos])[steps], atol=1e-6)
    both = combine_trainsets([folder0, tmp_path / "round2"], tmp_path / "all")
    assert len(ShardDataset(both, "all")) == read_index(folder0).n + n
    res = train_student(both, model.config, TrainConfig(max_epochs=1, val_every=0), init_state=model.state_dict())
    assert res.n_train == read_index(folder0).n + n


def test_dr_collection_flies_under_wind_from_W_T(env, sim, expert_demo):
    dr = collect(sim, env["design"], env["x_des"], parse_method("dr-bc"), CollectConfig(steps=STEPS), seed=3)
    assert expert_demo.wind_force_n is None and dr.wind_force_n is not None
    frac = np.linalg.norm(dr.wind_force_n) / MultirotorParams().weight_n
    assert 0.10 <= frac <= 0.19
    np.testing.assert_array_equal(dr.x0, expert_demo.x0)  # same seed: same x0 and noise, only the wind differs
    np.testing.assert_array_equal(dr.o_bars[0], expert_demo.o_bars[0])
    n = min(dr.episode_length, expert_demo.episode_length)
    assert np.abs(dr.xs[1:n + 1, :6] - expert_demo.xs[1:n + 1, :6]).max() > 1e-3


def test_tube_guided_augmentation_of_a_rollout(env, sim, expert_demo, tmp_path):
    d = env["design"]
    cfg = AugmentConfig(n_samples=3, eps_bar=0.34)
    counts = write_round(tmp_path / "tn", sim, d, [expert_demo], 1, env["x_des"].shape[0] - STEPS, cfg, 2, (0, 5))
    assert counts["samples"] == STEPS * (1 + 3) and counts["demo_samples"] == STEPS
    assert counts["real_samples"] <= STEPS * 1  # ⌊ε̄ N_samples⌋ = 1 real view per step at most
    idx = read_index(tmp_path / "tn")
    s = {k: np.concatenate([load_shard(idx.folder, f)[k] for f, _ in idx.shards]) for k in ("x", "u", "source", "step", "images")}
    base = Demonstration.from_rollout(expert_demo)
    x_bar = np.array([i.x_bar for i in expert_demo.infos])
    syn = s["source"] == 2
    dev = s["x"][syn].astype(float) - x_bar[s["step"][syn]]
    assert np.all((dev >= d.z.lo - 1e-5) & (dev <= d.z.hi + 1e-5))
    assert np.all((s["u"] >= d.u.lo - 1e-5) & (s["u"] <= d.u.hi + 1e-5))
    assert s["images"][syn].std() > 2.0 and base.n_steps == STEPS


def test_round_one_is_the_same_bytes_through_the_stages_and_through_write_trainset(env, expert_demo, tmp_path):
    """The render and randomize stages (split over two artifacts) and a later round's one-pass
    writer build round 1 with the same functions: on the same demonstration, field and seeds the
    training shards are byte-identical, randomization included."""
    import json

    import stages.randomize as randomize_stage
    import stages.render as render_stage
    from tubenerf_flow.npz import save_npz
    from tubenerf_flow.flow import Artifact, Context
    from tubenerf_flow.flow.executors import SerialExecutor
    from tubenerf_flow.imitation.nerf_sim import load_field
    from tubenerf_flow.imitation.rounds import randomize_config
    from tubenerf_flow.imitation.trainset import RealViews, write_trainset
    from tubenerf_flow.nerf.io import save

    demo = Demonstration.from_rollout(expert_demo)
    real = RealViews.own(demo, env["design"], seed=0)
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731 - realdb stores float32, as the stage does
    folders = {n: tmp_path / n for n in ("realdb", "tube", "nerf", "render", "randomize", "one_pass")}
    for f in folders.values():
        f.mkdir()
    save_npz(folders["realdb"] / "realdb.npz", images=demo.images, o_bar=f32(demo.o_bar), x_des=f32(demo.x_des),
             u=f32(demo.u), x_hat=f32(demo.x_hat), x_bar=f32(demo.x_bar), u_bar=f32(demo.u_bar), T_BC=env["T_BC"],
             real_images=real.images, real_o_bar=f32(real.o_bar), real_x_hat=f32(real.x_hat), cand_ptr=real.ptr,
             cand_idx=real.idx, cand_u=f32(real.u))
    (folders["tube"] / "tube.json").write_text(json.dumps(env["design"].to_json()))
    save(env["field"], folders["nerf"], env["camera"])
    rp, zp = render_stage.Params(n_samples=3, eps_bar=0.34, n_shards=3, seed=7), randomize_stage.Params(seed=11)
    art = lambda n, p=None: Artifact(n, folders[n], "", vars(p) if p else {})  # noqa: E731
    render_stage.run(Context("render", folders["render"], executor=SerialExecutor()), rp, art("realdb"), art("tube"),
                     art("nerf"))
    randomize_stage.run(Context("randomize", folders["randomize"]), zp, art("render", rp), art("realdb"))

    torch.set_num_threads(1)  # as the render stage's workers
    db = np.load(folders["realdb"] / "realdb.npz")
    d1, r1 = Demonstration.from_arrays(db), RealViews.from_arrays(db)
    field = load_field(folders["nerf"], "cpu")
    cam = env["camera"].scaled(HW[1], HW[0])
    write_trainset(folders["one_pass"], [d1], [r1], env["design"], db["T_BC"], lambda poses: render(field, poses, cam),
                   AugmentConfig(3, 0.34), rp.n_shards, [(rp.seed,)], lambda s: (zp.seed, s),
                   randomize_config(vars(zp)), meta={"n_samples": 3, "eps_bar": 0.34, "randomized": True})
    torch.set_num_threads(2)
    staged, one = read_index(folders["randomize"]), read_index(folders["one_pass"])
    assert staged.shards == one.shards and len(one.shards) == 3
    assert (folders["randomize"] / "index.json").read_bytes() == (folders["one_pass"] / "index.json").read_bytes()
    for file, _ in one.shards:
        assert (folders["randomize"] / file).read_bytes() == (folders["one_pass"] / file).read_bytes(), file
    s = load_shard(one.folder, one.shards[0][0])
    assert {0, 2} <= set(np.unique(s["source"]).tolist())  # the demonstration and its NeRF views, mixed


def test_the_round_score_gives_the_expert_gap_on_the_same_episodes(env, sim, student):
    """The per-round score (the paper's evaluation, in the NeRF camera) flies the expert on the student's
    episodes (same x0, noise and wind), once: a second round reuses its flights."""
    from tubenerf_flow.imitation.collect import student_controller
    from tubenerf_flow.imitation.evaluation import env_wind, expert_gap, score_policy
    from tubenerf_flow.imitation.lockstep import fly_lockstep
    from tubenerf_flow.policy.controller import StudentController

    policy, experts = StudentController(student[1], "cpu"), {}
    score = score_policy(sim, env["design"], policy, env["x_des"], ("noise", "noise+wind"), 2, STEPS, seed=5,
                         experts=experts)
    assert sorted(experts) == [("noise", 0), ("noise", 1), ("noise+wind", 0), ("noise+wind", 1)]
    assert score["noise"]["expert_success_rate"] == 1.0 and score["noise"]["episodes"] == 2
    def episode(e: int, k: int):  # episode k of environment e, flown again by hand (side by side, as the score)
        wind = env_wind(("noise", "noise+wind")[e], np.random.default_rng([5, e, k, 1]), sim.world.params.weight_n)
        return lambda own: own.fly(student_controller(policy, env["x_des"]), env["x_des"], STEPS,
                                   np.random.default_rng([5, e, k, 0]), env["design"], 1.0, wind)

    flown = fly_lockstep(sim, [episode(e, k) for e in (0, 1) for k in (0, 1)])
    gaps = [expert_gap(r, experts[("noise+wind", k)], env["x_des"], env["design"]) for k, r in enumerate(flown[2:])]
    assert score["noise+wind"]["expert_gap"] == pytest.approx(np.mean(gaps), abs=1e-5) and np.isfinite(gaps).all()
    assert score["noise"]["episode_length_mean"] == np.mean([r.episode_length for r in flown[:2]])
    flights = dict(experts)
    assert score_policy(sim, env["design"], policy, env["x_des"], ("noise", "noise+wind"), 2, STEPS, seed=5,
                        experts=experts) == score
    assert all(experts[k] is flights[k] for k in flights)  # not flown again


def _expert_flight(env, k: int, bounds=None):
    """Episode k flown by the expert with the camera rendered (a BC demonstration's flight)."""
    from tubenerf_flow.world.rollout import expert_controller

    def flight(own):
        design = env["design"] if bounds is None else _with_x_bounds(env["design"], *bounds)
        return own.fly(expert_controller(Expert(env["design"], env["x_des"])), env["x_des"], STEPS,
                       np.random.default_rng([9, k]), design)
    return flight


def _with_x_bounds(design, lo, hi):
    import dataclasses

    return dataclasses.replace(design, x=dataclasses.replace(design.x, lo=lo, hi=hi))


def test_flights_side_by_side_fly_as_alone_with_one_batched_render_a_step(env, sim):
    """fly_lockstep: each flight has its own vehicle (the same states as flown alone: the expert
    ignores the images), the frames of the flights still flying are rendered in one call a step,
    and a flight that ends early (here: a state bound it leaves at once) stops being waited for."""
    from tubenerf_flow.imitation.lockstep import fly_lockstep

    alone = [_expert_flight(env, k)(sim) for k in range(3)]
    x0 = alone[2].xs[0]
    tight = (x0 - 1e-3, x0 + 1e-3)  # flight 2 leaves this box within a step or two
    batches = []
    counted = type(sim)(sim.field, sim.camera, sim.T_BC, sim.client, sim.world, sim.supersample)
    counted.render_batch = lambda T_ICs: batches.append(len(T_ICs)) or sim.render_batch(T_ICs)
    side = fly_lockstep(counted, [_expert_flight(env, 0), _expert_flight(env, 1), _expert_flight(env, 2, tight)])
    assert [np.array_equal(a.xs, b.xs) for a, b in zip(alone[:2], side[:2])] == [True, True]
    assert side[2].violation is not None and side[2].episode_length < 3
    ends = len(side[2].images)  # the frames flight 2 asked for before it left the box
    assert batches == [3] * ends + [2] * (STEPS - ends)
    for a, b in zip(alone[:2], side[:2]):  # the same frames, up to the render's rounding across batch sizes
        assert np.abs(np.asarray(a.images, int) - np.asarray(b.images, int)).mean() < 0.05
    again = fly_lockstep(sim, [_expert_flight(env, k) for k in range(3)])
    assert all(np.array_equal(np.asarray(a.images), np.asarray(b.images)) for a, b in zip(side[:2], again[:2]))


def test_a_flight_that_raises_side_by_side_is_raised_after_the_others_land(env, sim):
    from tubenerf_flow.imitation.lockstep import fly_lockstep

    landed = []

    def broken(own):
        own.render(np.eye(4))
        raise ValueError("flight 1 broke")

    def fine(own):
        landed.append(_expert_flight(env, 0)(own))
        return landed[-1]

    with pytest.raises(ValueError, match="flight 1 broke"):
        fly_lockstep(sim, [fine, broken, fine])
    assert len(landed) == 2 and all(r.episode_length == STEPS for r in landed)
    assert fly_lockstep(sim, []) == []


def test_a_batched_render_that_fails_is_raised_and_no_flight_waits_forever(env, sim):
    from tubenerf_flow.imitation.lockstep import fly_lockstep

    calls = []

    def render_batch(T_ICs):
        calls.append(len(T_ICs))
        if len(calls) == 3:
            raise MemoryError("no memory for the batch")
        return sim.render_batch(T_ICs)

    failing = type(sim)(sim.field, sim.camera, sim.T_BC, sim.client, sim.world, sim.supersample)
    failing.render_batch = render_batch
    with pytest.raises(MemoryError, match="no memory for the batch"):
        fly_lockstep(failing, [_expert_flight(env, k) for k in range(3)])
    assert calls == [3, 3, 3]
