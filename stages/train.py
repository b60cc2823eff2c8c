"""The student: a SqueezeNet-style visuomotor policy u = π(I, X_des, o_other) with an auxiliary
state head, trained by imitation (paper Sec. V "Student policy" and Sec. VI-A: Adam, lr 1e-3,
batch 32, ≤ 50 epochs, stop after 7 without improvement). Exports ONNX and checks it against PyTorch.

A method is a preset of the whole graph (``pipeline.toml [presets."train.method"]``), one of
``bc``, ``dagger``, ``dr-bc``, ``dr-dagger``, ``tn50-bc``, ``tn100-bc``, ``tn50-dagger``,
``tn100-dagger`` (:mod:`tubenerf_flow.imitation`). Round 1 always trains on the randomize
stage's set: the single demonstration, plus Tube-NeRF augmentation for ``tn*``
(render.n_samples = 50 / 100; 0 for the others). Each further round (``rounds`` > 1) collects
``demos_per_round`` = K new demonstrations in the NeRF-camera simulator (PyBullet dynamics, NeRF
images) and updates the previous policy (paper "Evaluation details", K = 10 for the baselines,
1 for Tube-NeRF):

- ``bc``: K expert demonstrations; ``dr-bc``: the same under a wind force from W_T;
- ``dagger`` / ``dr-dagger``: β = 0, the student flies and the expert labels in shadow mode;
- ``tn*-bc`` / ``tn*-dagger``: one expert demonstration / student rollout plus its tube-guided
  augmentation (the render stage's N_samples, ε̄ and extrinsic perturbation);
- BC, DAgger and DR aggregate every round's data; Tube-NeRF trains on the new data only.

Per round it records the demonstrations so far, the wall time so far (collection + training in
this stage) and a quick closed-loop score in the NeRF-camera simulator (``rounds_log``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from tubenerf_flow.flow import Artifact, Context

VERSIONS = ("torch", "numpy", "onnx", "onnxruntime", "pybullet", "osqp")
USES_DEVICE = True

MethodName = Literal["bc", "dagger", "dr-bc", "dr-dagger", "tn50-bc", "tn100-bc", "tn50-dagger", "tn100-dagger"]


@dataclass(frozen=True)
class Params:
    method: MethodName = "tn100-bc"
    """Imitation method (a preset: it also sets render.n_samples and demos_per_round, see pipeline.toml)."""
    rounds: int = 1
    """Training rounds: round 1 on the randomize set; each further round collects new
    demonstrations in the NeRF-camera simulator and updates the policy (needs the NeRF)."""
    demos_per_round: int = 10
    """K: new demonstrations (expert flights or DAgger rollouts) per round after the first
    (paper: 10 for the baselines, 1 for Tube-NeRF)."""
    collect_steps: int = 0
    """Control steps of each collected demonstration (0 = the demonstration's length)."""
    collect_noise_scale: float = 1.0
    """Sensing noise during collection, as a multiple of the paper's σ (the source domain)."""
    wind_weight_frac: tuple[float, float] = (0.10, 0.19)
    """W_T for the dr-* methods: range of the wind force, fractions of the weight (paper: 10–19 %)."""
    score_episodes: int = 3
    """Episodes per environment of the quick closed-loop score in the NeRF-camera simulator after
    every round, from round 1 on, when rounds > 1 (0 = none; see also score_single_round)."""
    score_single_round: bool = False
    """Score a single round too (Tube-NeRF methods only, whose NeRF is built anyway; about 2 min on
    the quick profile): ``benchmarks/paper_table.py`` reads its time to full episode length from it."""
    score_steps: int = 0
    """Control steps of a score episode (0 = the demonstration's length)."""
    score_envs: tuple[str, ...] = ("noise", "noise+wind")
    """Environments of the quick score: "noise" and "noise+wind" (wind from W_T)."""
    arch: Literal["squeezenet", "small"] = "squeezenet"
    """Image encoder: the paper's SqueezeNet 1.1 (BatchNorm fire modules) or a 5-layer CNN."""
    horizon_stride: int = 3
    """Give the network every k-th point of X_des (always the first and the last)."""
    max_epochs: int = 50
    """Epoch limit per round (paper: 50)."""
    patience: int = 7
    """Stop when the validation loss has not improved for this many epochs (paper: 7)."""
    lr: float = 1e-3
    """Adam learning rate (paper: 1e-3)."""
    batch_size: int = 32
    """Batch size (paper: 32)."""
    aux_weight: float = 1.0
    """λ in loss = MSE(u) + λ MSE(x): weight of the auxiliary state head."""
    val_every: int = 10
    """Hold out every k-th demonstration step (with all its augmented samples) for validation."""
    threads: int = 2
    """torch CPU threads."""
    seed: int = 0
    """Seed of the initialization, the shuffling and the collection (x0, noise, wind, tube samples)."""
    max_val_loss_ratio: float = 0.9
    """Quality floor: the stage fails when the student's validation loss on round 1's set is above
    this fraction of an untrained student's (it learned next to nothing; 0 = no floor)."""

    def __post_init__(self):
        if self.max_epochs < 1 or self.patience < 1 or self.batch_size < 1 or self.threads < 1:
            raise ValueError(f"max_epochs, patience, batch_size, threads must be >= 1, got "
                             f"{self.max_epochs}, {self.patience}, {self.batch_size}, {self.threads}")
        if not 0 < self.lr < 1 or self.aux_weight < 0 or self.horizon_stride < 1:
            raise ValueError(f"lr in (0, 1), aux_weight >= 0, horizon_stride >= 1 required, got "
                             f"{self.lr}, {self.aux_weight}, {self.horizon_stride}")
        if self.max_val_loss_ratio < 0:
            raise ValueError(f"max_val_loss_ratio must be >= 0, got {self.max_val_loss_ratio}")
        if self.rounds < 1 or self.demos_per_round < 1:
            raise ValueError(f"rounds and demos_per_round must be >= 1, got {self.rounds}, {self.demos_per_round}")
        if self.collect_steps < 0 or self.score_steps < 0 or self.score_episodes < 0 or self.collect_noise_scale < 0:
            raise ValueError(f"collect_steps, score_steps, score_episodes, collect_noise_scale must be >= 0, got "
                             f"{self.collect_steps}, {self.score_steps}, {self.score_episodes}, {self.collect_noise_scale}")
        if len(self.wind_weight_frac) != 2 or not 0 <= self.wind_weight_frac[0] <= self.wind_weight_frac[1] < 1:
            raise ValueError(f"wind_weight_frac must be [lo, hi] with 0 <= lo <= hi < 1, got {list(self.wind_weight_frac)}")
        bad = [e for e in self.score_envs if e not in ("noise", "noise+wind")]
        if bad:
            raise ValueError(f"score_envs must be a subset of ('noise', 'noise+wind'), got {list(self.score_envs)}")


def inputs(params: Params) -> list[str]:
    """Further rounds, and the score, fly in the NeRF-camera simulator (nerf, the expert's tube, the
    demonstration's reference in realdb); Tube-NeRF renders with, and augments what it collects
    by, the render stage's settings. One round of a method without augmentation needs only its
    training set (no NeRF is built for it), so only Tube-NeRF's can be scored (score_single_round)."""
    tube_nerf = params.method.startswith("tn")
    if params.rounds == 1 and not (tube_nerf and params.score_single_round and _scores(params)):
        return ["randomize"]
    need = ["randomize", "realdb", "tube", "nerf"]
    return need + ["render"] if tube_nerf else need


def _scores(params: Params) -> bool:
    return bool(params.score_episodes and params.score_envs)


def run(ctx: Context, params: Params, randomize: Artifact, realdb: Artifact | None = None,
        tube: Artifact | None = None, nerf: Artifact | None = None, render: Artifact | None = None) -> None:
    import time

    import torch

    from tubenerf_flow.policy.dataset import read_index
    from tubenerf_flow.policy.export import export_onnx
    from tubenerf_flow.policy.net import StudentConfig, save_student
    from tubenerf_flow.policy.train import TrainConfig, plot_curves

    torch.set_num_threads(params.threads)
    index = read_index(randomize.path)
    student = StudentConfig(arch=params.arch, image_hw=tuple(index.image_hw), horizon_points=index.horizon,
                            horizon_stride=params.horizon_stride)
    # Rounds 2..R refit the input and label statistics on their own training set: one demonstration
    # spans far less than what later rounds visit (wind); with round 1's statistics dr-bc's
    # normalized loss started at 150-220 instead of about 1, and its validation loss only rose.
    cfg = TrainConfig(lr=params.lr, batch_size=params.batch_size, max_epochs=params.max_epochs,
                      patience=params.patience, aux_weight=params.aux_weight, val_every=params.val_every,
                      seed=params.seed, refit_normalization=True)
    curves = {"train_loss": [], "val_loss": [], "round": [], "best_epoch": 0}
    t0 = time.perf_counter()
    result = _fit_round(ctx, randomize.path, student, cfg, None, 1, params.rounds, curves)
    rounds_log = [_round_entry(1, 1, result, fit_s=time.perf_counter() - t0, collect_s=0.0, wall_s=time.perf_counter() - t0)]
    if nerf is not None:  # more rounds, or a single Tube-NeRF round to score (inputs())
        result = _more_rounds(ctx, params, student, cfg, result, rounds_log, curves, randomize, realdb, tube, nerf, render)
    save_student(result.model, ctx.out / "student.pt")
    onnx_diff = export_onnx(result.model, ctx.out / "policy.onnx")
    title = f"{params.method} ({params.arch})"
    if params.rounds == 1:
        plot_curves(result, ctx.out / "curves.png", title=title)
    else:
        from tubenerf_flow.imitation import plot_rounds

        plot_rounds(rounds_log, curves, ctx.out / "curves.png", title)
    ctx.write_json("curves.json", curves)
    ctx.write_json("rounds.json", rounds_log)
    last = rounds_log[-1]
    ctx.metrics.update(method=params.method, n_samples=int(index.meta.get("n_samples", 0)), demos=last["demos"],
                       rounds=params.rounds, epochs=len(curves["round"]),
                       train_s=round(last["wall_s"], 2), fit_s=round(sum(r["fit_s"] for r in rounds_log), 2),
                       collect_s=round(sum(r["collect_s"] for r in rounds_log), 2), val_loss=last["val_loss"],
                       n_train=result.n_train, n_val=result.n_val, images_per_s=round(result.images_per_s, 1),
                       onnx_max_abs_diff=float(onnx_diff), rounds_log=rounds_log)
    _check_floor(ctx, params, result.model, randomize.path, cfg)


def _check_floor(ctx: Context, params: Params, model, folder, cfg) -> None:
    """The student's validation loss on round 1's set against an untrained student's (same data)."""
    from tubenerf_flow.flow import QualityError
    from tubenerf_flow.policy.dataset import ShardDataset
    from tubenerf_flow.policy.net import untrained_like
    from tubenerf_flow.policy.train import evaluate_loss

    val = ShardDataset(folder, "val", cfg.val_every, seed=cfg.seed, shuffle=False)
    trained, floor = (evaluate_loss(m, val, cfg.aux_weight, device=ctx.device)
                      for m in (model, untrained_like(model, params.seed).to(ctx.device)))
    ctx.metrics.update(val_loss_round1=round(trained, 5), untrained_val_loss=round(floor, 5))
    if params.max_val_loss_ratio and floor == floor and not trained <= params.max_val_loss_ratio * floor:  # NaN: no split
        raise QualityError(f"train: validation loss {trained:.4g} is {trained / floor:.2f} of an untrained student's "
                           f"{floor:.4g}, above the floor train.max_val_loss_ratio = {params.max_val_loss_ratio:g}; "
                           "check the training set (randomize, render) and the epochs, or raise the floor")


def _fit_round(ctx: Context, folder, student, cfg, init_state, round_no: int, rounds: int, curves: dict):
    """One BC update on ``folder`` (from ``init_state`` after round 1); appends to ``curves``."""
    from tubenerf_flow.policy.train import train_student

    def progress(epoch, total, train_loss, val_loss):
        ctx.emit({"event": "task", "stage": ctx.stage, "desc": f"round {round_no}/{rounds} epochs", "total": total,
                  "done": epoch})
        ctx.log.info("round %d epoch %d/%d train %.4f val %.4f", round_no, epoch, total, train_loss, val_loss)

    result = train_student(folder, student, cfg, device=ctx.device, init_state=init_state, progress=progress)
    curves["best_epoch"] = len(curves["round"]) + result.best_epoch
    curves["train_loss"] += result.train_loss
    curves["val_loss"] += result.val_loss
    curves["round"] += [round_no] * result.epochs_run
    return result


def _round_entry(round_no: int, demos: int, result, fit_s: float, collect_s: float, wall_s: float, **extra) -> dict:
    val = result.val_loss[result.best_epoch] if result.val_loss else float("nan")
    return {"round": round_no, "demos": demos, "epochs": result.epochs_run, "val_loss": round(float(val), 5),
            "n_train": result.n_train, "n_val": result.n_val, "fit_s": round(fit_s, 2),
            "collect_s": round(collect_s, 2), "wall_s": round(wall_s, 2), **extra}


def _more_rounds(ctx: Context, params: Params, student, cfg, result, rounds_log: list, curves: dict,
                 randomize: Artifact, realdb: Artifact, tube: Artifact, nerf: Artifact, render: Artifact | None):
    """Score round 1 in the NeRF-camera simulator; then rounds 2 … R: collect K demonstrations
    there, write them (and their augmentation) as a training set, update the policy, score it."""
    import tempfile
    import time
    from pathlib import Path

    import numpy as np

    from tubenerf_flow.control.tube import TubeDesign
    from tubenerf_flow.imitation import (AugmentConfig, CollectConfig, collect, combine_trainsets, load_field,
                                         open_nerf_sim, parse_method, reference_from_windows, write_round)
    from tubenerf_flow.nerf.io import load_camera
    from tubenerf_flow.policy.controller import StudentController

    method = parse_method(params.method)
    if realdb is None or tube is None or nerf is None or (method.augments and render is None):
        from tubenerf_flow.flow import StageError

        raise StageError(f"train: rounds = {params.rounds} with score_episodes = {params.score_episodes} needs the "
                         f"realdb, tube and nerf inputs (and render for {params.method}); check inputs() in "
                         "stages/train.py")
    design = TubeDesign.from_json(tube.json("tube.json"))
    db = np.load(realdb.path / "realdb.npz")
    x_ref = reference_from_windows(db["x_des"])
    steps_demo = len(db["x_des"])
    collect_cfg = CollectConfig(steps=params.collect_steps or steps_demo, noise_scale=params.collect_noise_scale,
                                wind_weight_frac=tuple(params.wind_weight_frac))
    rp = render.params if render is not None else {}
    augment = AugmentConfig(rp["n_samples"], rp["eps_bar"], rp["rot_sigma_deg"], rp["trans_sigma_m"]) if method.augments else None
    camera = load_camera(nerf.path)
    field = load_field(nerf.path, ctx.device)
    image_cfg = _randomize_config(randomize.params)
    sets = [Path(randomize.path)]
    wall = rounds_log[-1]["wall_s"]
    demos = 1
    with tempfile.TemporaryDirectory(prefix="tubenerf-train-") as tmp, \
            open_nerf_sim(field, camera, db["T_BC"], student.image_hw, supersample=int(rp.get("supersample", 1))) as sim:
        rounds_log[-1]["score"], rounds_log[-1]["score_s"] = _score(sim, design, result, x_ref, params, steps_demo, ctx)
        for r in range(2, params.rounds + 1):
            t0 = time.perf_counter()
            policy = StudentController(result.model, ctx.device) if method.student_flies else None
            rollouts = []
            for k in ctx.progress(range(params.demos_per_round), desc=f"round {r}/{params.rounds} demos"):
                rollouts.append(collect(sim, design, x_ref, method, collect_cfg, (params.seed, r, k), student=policy))
            folder = Path(tmp) / f"round{r:03d}"
            counts = write_round(folder, sim, design, rollouts, demos, int(db["x_des"].shape[1]), augment,
                                 int(rp.get("n_shards", 4)), (params.seed, r), image_cfg)
            collect_s = time.perf_counter() - t0
            sets.append(folder)
            train_on = combine_trainsets(sets, Path(tmp) / f"all{r:03d}") if method.aggregates else folder
            t1 = time.perf_counter()
            result = _fit_round(ctx, train_on, student, cfg, result.model.state_dict(), r, params.rounds, curves)
            fit_s = time.perf_counter() - t1
            demos += len(rollouts)
            wall += collect_s + fit_s
            entry = _round_entry(r, demos, result, fit_s, collect_s, wall, collected=counts,
                                 collect_lengths=[int(x.episode_length) for x in rollouts],
                                 collect_violations=sum(x.violation is not None for x in rollouts),
                                 wind_force_n=[None if x.wind_force_n is None else np.round(x.wind_force_n, 3).tolist()
                                               for x in rollouts])
            entry["score"], entry["score_s"] = _score(sim, design, result, x_ref, params, steps_demo, ctx)
            rounds_log.append(entry)
            ctx.log.info("round %d: %d demos, %s, wall %.1f s, score %s", r, demos, counts, wall, entry["score"])
    return result


def _score(sim, design, result, x_ref, params: Params, steps_demo: int, ctx: Context) -> tuple[dict, float]:
    import time

    from tubenerf_flow.imitation import score_policy
    from tubenerf_flow.policy.controller import StudentController

    if not _scores(params):
        return {}, 0.0
    t0 = time.perf_counter()
    score = score_policy(sim, design, StudentController(result.model, ctx.device), x_ref,
                         result.model.config.horizon_points, tuple(params.score_envs), params.score_episodes,
                         params.score_steps or steps_demo, seed=10_000 + params.seed, noise_scale=1.0,
                         wind_weight_frac=tuple(params.wind_weight_frac))
    return score, round(time.perf_counter() - t0, 2)


def _randomize_config(rp: dict):
    """The randomize stage's image-space randomization, applied to collected data as well (None if off)."""
    from tubenerf_flow.vision.randomize import RandomizeConfig

    if not rp.get("enabled", True):
        return None
    return RandomizeConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in rp.items()
                              if k not in ("enabled", "seed")})


def view(rec, art: Artifact) -> list:
    import rerun as rr
    import rerun.blueprint as rrb

    c = art.json("curves.json")
    for e, (tl, vl) in enumerate(zip(c["train_loss"], c["val_loss"])):
        rec.set_time("epoch", sequence=e)
        rec.log("train/loss/train", rr.Scalars(tl))
        rec.log("train/loss/val", rr.Scalars(vl))
    views = [rrb.TimeSeriesView(origin="train/loss", name="training curves")]
    rounds = art.json("rounds.json") if (art.path / "rounds.json").exists() else []
    if any(r.get("score") for r in rounds):
        for r in rounds:
            rec.set_time("demos", sequence=int(r["demos"]))
            for env, s in r.get("score", {}).items():
                rec.log(f"train/score/{env.replace('+', '_')}/episode_length", rr.Scalars(s["episode_length_mean"]))
        views.append(rrb.TimeSeriesView(origin="train/score", name="episode length vs demonstrations"))
    return views
