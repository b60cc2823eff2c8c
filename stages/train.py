"""The student: a SqueezeNet-style visuomotor policy u = π(I, X_des, o_other) with an auxiliary
state head, trained by imitation (paper Sec. V "Student policy" and Sec. VI-A: Adam, lr 1e-3,
batch 32, ≤ 50 epochs, stop after 7 without improvement). Exports ONNX and checks it against PyTorch.

A method is a configuration of the whole graph (names in :mod:`tubenerf_flow.imitation.methods`):
its name fixes render.n_samples (``derive``) and, unless set, the demonstrations per round. Round 1
trains on the randomize stage's set; each further round (``rounds`` > 1) collects K new
demonstrations in the NeRF-camera simulator and updates the policy, and every round is scored there
(:mod:`tubenerf_flow.imitation.rounds`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from tubenerf_flow.flow import Artifact, Context
from tubenerf_flow.flow.ranges import Range
from tubenerf_flow.imitation.methods import ENVS, WIND_WEIGHT_FRAC, MethodName, check_envs, parse_method
from tubenerf_flow.timing import EPISODE_STEPS

VERSIONS = ("torch", "numpy", "onnx", "onnxruntime", "pybullet", "osqp")
USES_DEVICE = True



@dataclass(frozen=True)
class Params:
    method: MethodName = "tn100-bc"
    """Imitation method: bc, dagger, dr-bc, dr-dagger, tn50-bc, tn100-bc, tn50-dagger, tn100-dagger, or
    tn<N>-bc / tn<N>-dagger at another N_samples. The name sets render.n_samples (N, 0 without
    augmentation): leave that key unset."""
    rounds: Annotated[int, Range(1)] = 1
    """Training rounds: round 1 on the randomize set; each further round collects new
    demonstrations in the NeRF-camera simulator and updates the policy (needs the NeRF)."""
    demos_per_round: Annotated[int, Range(0)] = 0
    """K: new demonstrations (expert flights or DAgger rollouts) per round after the first; 0 = the
    method's (the paper's: 1 for Tube-NeRF, 10 otherwise)."""
    collect_steps: Annotated[int, Range(0, EPISODE_STEPS)] = 0
    """Control steps of each collected demonstration (0 = the demonstration's length)."""
    collect_noise_scale: Annotated[float, Range(0)] = 1.0
    """Sensing noise during collection, as a multiple of the paper's σ (the source domain)."""
    wind_weight_frac: Annotated[tuple[float, float], Range(0, 1, "[)", n=2)] = WIND_WEIGHT_FRAC
    """W_T for the dr-* methods: range of the wind force, fractions of the weight (paper: 10–19 %)."""
    score_episodes: Annotated[int, Range(0)] = 10
    """Episodes per environment of the closed-loop score (success, episode length, expert gap) in the
    NeRF-camera simulator after every round, from round 1 on, when rounds > 1 (paper: 10; 0 = none;
    see also score_single_round)."""
    score_single_round: bool = False
    """Score a single round too (Tube-NeRF methods only, whose NeRF is built anyway; about 2 min on
    the quick profile): ``benchmarks/paper_table.py`` reads its time to full episode length from it."""
    score_steps: Annotated[int, Range(0, EPISODE_STEPS)] = 0
    """Control steps of a score episode (0 = the demonstration's length)."""
    score_envs: tuple[str, ...] = ENVS
    """Environments of the score: "noise" and "noise+wind" (wind from W_T)."""
    arch: Literal["squeezenet", "small"] = "squeezenet"
    """Image encoder: the paper's SqueezeNet 1.1 (BatchNorm fire modules) or a 5-layer CNN."""
    horizon_stride: Annotated[int, Range(1)] = 3
    """Give the network every k-th point of X_des (always the first and the last)."""
    max_epochs: Annotated[int, Range(1)] = 50
    """Epoch limit per round (paper: 50)."""
    patience: Annotated[int, Range(1)] = 7
    """Stop when the validation loss has not improved for this many epochs (paper: 7)."""
    lr: Annotated[float, Range(0, 1, "()")] = 1e-3
    """Adam learning rate (paper: 1e-3)."""
    batch_size: Annotated[int, Range(1)] = 32
    """Batch size (paper: 32)."""
    lr_schedule: Literal["constant", "cosine"] = "constant"
    """Learning rate over the epochs: "constant" (paper) or "cosine" (from lr down to 0 over
    max_epochs, per optimizer step)."""
    aux_weight: Annotated[float, Range(0)] = 1.0
    """λ in loss = MSE(u) + λ MSE(x): weight of the auxiliary state head."""
    val_every: Annotated[int, Range(2)] = 10
    """Hold out every k-th demonstration step (with all its augmented samples) for validation."""
    threads: Annotated[int, Range(1)] = 2
    """torch CPU threads."""
    seed: Annotated[int, Range(0)] = 0
    """Seed of the initialization, the shuffling and the collection (x0, noise, wind, tube samples)."""
    max_val_loss_ratio: Annotated[float, Range(0)] = 0.9
    """Quality floor: the stage fails when the student's validation loss on round 1's set is above
    this fraction of an untrained student's (it learned next to nothing; 0 = no floor)."""

    def __post_init__(self):
        if self.lr_schedule not in ("constant", "cosine"):
            raise ValueError(f"lr_schedule must be 'constant' or 'cosine', got {self.lr_schedule!r}")
        if self.wind_weight_frac[0] > self.wind_weight_frac[1]:
            raise ValueError(f"wind_weight_frac must be [lo, hi] with lo <= hi, got {list(self.wind_weight_frac)}")
        check_envs(self.score_envs, "score_envs", allow_empty=True)
        parse_method(self.method)


def derive(params: Params) -> dict[str, dict[str, int]]:
    """the method's name says what is rendered, N_samples = N for tn<N>-bc and tn<N>-dagger, 0 for the others."""
    return {"render": {"n_samples": parse_method(params.method).n_samples}}


def demos_per_round(params: Params) -> int:
    """K: ``demos_per_round``, or the method's when it is 0."""
    return params.demos_per_round or parse_method(params.method).demos_per_round


def inputs(params: Params) -> list[str]:
    """Further rounds, and the score, fly in the NeRF-camera simulator (nerf, the expert's tube, the
    demonstration's reference in realdb); Tube-NeRF renders with, and augments what it collects
    by, the render stage's settings (every method shards its rounds as render does). One round of a
    method without augmentation needs only its training set (no NeRF is built for it), so only
    Tube-NeRF's can be scored (score_single_round)."""
    tube_nerf = params.method.startswith("tn")
    if params.rounds == 1 and not (tube_nerf and params.score_single_round and _scores(params)):
        return ["randomize"]
    return ["randomize", "realdb", "tube", "nerf", "render"]


def _scores(params: Params) -> bool:
    return bool(params.score_episodes and params.score_envs)


def run(ctx: Context, params: Params, randomize: Artifact, realdb: Artifact | None = None,
        tube: Artifact | None = None, nerf: Artifact | None = None, render: Artifact | None = None) -> None:
    import torch

    from tubenerf_flow.control.tube import TubeDesign
    from tubenerf_flow.imitation.rounds import Hooks, RenderSettings, RoundsConfig, SimInputs, train_rounds, without_timings
    from tubenerf_flow.policy.dataset import read_index
    from tubenerf_flow.policy.export import export_onnx
    from tubenerf_flow.policy.net import StudentConfig, save_student
    from tubenerf_flow.policy.train import TrainConfig, plot_curves

    torch.set_num_threads(params.threads)
    index = read_index(randomize.path)
    student = StudentConfig(arch=params.arch, image_hw=tuple(index.image_hw), horizon_points=index.horizon,
                            horizon_stride=params.horizon_stride)
    # Rounds 2..R refit the input and label statistics on their own training set: one demonstration
    # spans far less than what later rounds visit (wind).
    train_cfg = TrainConfig(lr=params.lr, batch_size=params.batch_size, max_epochs=params.max_epochs,
                            patience=params.patience, aux_weight=params.aux_weight, val_every=params.val_every,
                            seed=params.seed, refit_normalization=True, lr_schedule=params.lr_schedule)
    cfg = RoundsConfig(**{f: getattr(params, f) for f in RoundsConfig.__dataclass_fields__
                          if f != "demos_per_round"}, demos_per_round=demos_per_round(params))
    sim = None
    if nerf is not None:  # more rounds, or a single Tube-NeRF round to score (inputs())
        sim = SimInputs(realdb.path, TubeDesign.from_json(tube.json("tube.json")), nerf.path,
                        RenderSettings.of(render.params), randomize.params)
    hooks = Hooks(log=ctx.log,
                  on_epoch=lambda r, epoch, total, tl, vl: ctx.emit({"event": "task", "stage": ctx.stage, "done": epoch,
                                                                      "desc": f"round {r}/{params.rounds} epochs",
                                                                      "total": total}))
    out = train_rounds(randomize.path, student, train_cfg, cfg, sim, ctx.device, hooks)
    save_student(out.model, ctx.out / "student.pt")
    onnx_diff = export_onnx(out.model, ctx.out / "policy.onnx")
    title = f"{params.method} ({params.arch})"
    if params.rounds == 1:
        plot_curves(out.last, ctx.out / "curves.png", title=title)
    else:
        from tubenerf_flow.imitation.plots import plot_rounds

        plot_rounds(out.rounds_log, out.curves, ctx.out / "curves.png", title)
    ctx.write_json("curves.json", out.curves)
    ctx.write_json("rounds.json", without_timings(out.rounds_log))
    last, log = out.last, out.rounds_log
    ctx.metrics.update(method=params.method, n_samples=int(index.meta.get("n_samples", 0)), demos=log[-1]["demos"],
                       rounds=params.rounds, demos_per_round=cfg.demos_per_round, epochs=len(out.curves["round"]),
                       train_s=round(log[-1]["wall_s"], 2), train_cpu_s=round(log[-1]["cpu_s"], 2), fit_s=round(sum(r["fit_s"] for r in log), 2),
                       collect_s=round(sum(r["collect_s"] for r in log), 2), val_loss=log[-1]["val_loss"],
                       n_train=last.n_train, n_val=last.n_val, images_per_s=round(last.images_per_s, 1),
                       onnx_max_abs_diff=float(onnx_diff), rounds_log=log)
    _check_floor(ctx, params, out.model, randomize.path, train_cfg)


def _check_floor(ctx: Context, params: Params, model, folder, cfg) -> None:
    """The student's validation loss on round 1's set against an untrained student's (same data)."""
    from tubenerf_flow.flow import QualityError
    from tubenerf_flow.policy.loader import ShardDataset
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
