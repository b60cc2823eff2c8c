"""Training a student over rounds (paper Sec. VI-A, "Evaluation details").

Round 1 trains on the randomize stage's set: the single demonstration, plus Tube-NeRF
augmentation for ``tn*``. Each further round collects K new demonstrations in the NeRF-camera
simulator and updates the previous policy (K = 10 for the baselines, 1 for Tube-NeRF):

- ``bc``: K expert demonstrations; ``dr-bc``: the same under a wind force from W_T;
- ``dagger`` / ``dr-dagger``: β = 0, the student flies and the expert labels in shadow mode;
- ``tn*-bc`` / ``tn*-dagger``: one expert demonstration / student rollout plus its tube-guided
  augmentation (the render stage's N_samples, ε̄ and extrinsic perturbation);
- BC, DAgger and DR aggregate every round's data; Tube-NeRF trains on the new data only.

Per round it records the demonstrations so far, the time so far (collection + training: wall
seconds ``wall_s`` and this process's CPU seconds ``cpu_s``, both kept out of the artifact) and the
paper's evaluation of the student in the NeRF-camera simulator (``score``: per environment success
rate, episode length and expert gap over ``score_episodes`` episodes, 10 in the paper).
"""

from __future__ import annotations

import functools
import logging
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from tubenerf_flow.imitation.augment import AugmentConfig
from tubenerf_flow.imitation.methods import parse_method
from tubenerf_flow.imitation.seeds import SCORE_SEED


@dataclass(frozen=True)
class RoundsConfig:
    """The train stage's round settings (defaults and docs on its Params; K resolved from the
    method there when it is 0)."""

    method: str
    rounds: int
    demos_per_round: int
    collect_steps: int
    collect_noise_scale: float
    wind_weight_frac: tuple[float, float]
    score_episodes: int
    score_steps: int
    score_envs: tuple[str, ...]
    seed: int

    @property
    def scores(self) -> bool:
        return bool(self.score_episodes and self.score_envs)


@dataclass(frozen=True)
class RenderSettings:
    """What the rounds take from the render stage's Params, with no default of their own: a
    collected round is augmented, rendered and sharded as the render stage made round 1's set."""

    augment: AugmentConfig
    """N_samples, ε̄ and the extrinsic's perturbation (applied only by the Tube-NeRF methods)."""
    supersample: int
    n_shards: int

    @classmethod
    def of(cls, render_params: dict) -> "RenderSettings":
        """From the render stage's Params as its artifact records them (a dict)."""
        p = render_params
        return cls(AugmentConfig(**{f: p[f] for f in AugmentConfig.__dataclass_fields__}), int(p["supersample"]),
                   int(p["n_shards"]))


@dataclass(frozen=True)
class SimInputs:
    """What rounds after the first (and the score) fly with: the upstream artifacts' folders."""

    realdb: Path
    """Folder holding ``realdb.npz`` (the task demonstration: its reference and extrinsic)."""
    design: object
    """The expert's :class:`~tubenerf_flow.control.tube.TubeDesign`."""
    nerf: Path
    """The nerf artifact folder (field and camera)."""
    render: "RenderSettings"
    """The render stage's settings (Tube-NeRF augmentation, supersampling, shards)."""
    randomize_params: dict
    """The randomize stage's params (image-space randomization of collected data)."""


@dataclass
class Hooks:
    """How the loop reports: every epoch, and log lines."""

    on_epoch: Callable[[int, int, int, float, float], None] = lambda round_no, epoch, total, tl, vl: None
    log: logging.Logger = field(default_factory=lambda: logging.getLogger(__name__))


@dataclass
class RoundsResult:
    model: object
    """The student after the last round."""
    last: object
    """The last round's :class:`~tubenerf_flow.policy.train.TrainResult`."""
    rounds_log: list[dict]
    curves: dict


def train_rounds(trainset: Path, student, train_cfg, cfg: RoundsConfig, sim_inputs: SimInputs | None,
                 device: str, hooks: Hooks = Hooks()) -> RoundsResult:
    """Round 1 on ``trainset``; with ``sim_inputs``, its score in the NeRF-camera simulator and
    rounds 2 … R (collect K demonstrations, write them and their augmentation as a training set,
    update the policy, score it)."""
    curves = {"train_loss": [], "val_loss": [], "round": [], "best_epoch": 0}
    t0, c0 = time.perf_counter(), time.process_time()
    result = _fit_round(trainset, student, train_cfg, None, 1, cfg.rounds, curves, device, hooks)
    wall = time.perf_counter() - t0
    rounds_log = [_round_entry(1, 1, result, fit_s=wall, collect_s=0.0, wall_s=wall, cpu_s=time.process_time() - c0)]
    if sim_inputs is not None:
        result = _more_rounds(trainset, student, train_cfg, cfg, sim_inputs, result, rounds_log, curves, device, hooks)
    return RoundsResult(result.model, result, rounds_log, curves)


def _fit_round(folder, student, train_cfg, init_state, round_no: int, rounds: int, curves: dict, device: str,
               hooks: Hooks):
    """One BC update on ``folder`` (from ``init_state`` after round 1); appends to ``curves``."""
    from tubenerf_flow.policy.train import train_student

    def progress(epoch, total, train_loss, val_loss):
        hooks.on_epoch(round_no, epoch, total, train_loss, val_loss)
        hooks.log.info("round %d epoch %d/%d train %.4f val %.4f", round_no, epoch, total, train_loss, val_loss)

    result = train_student(folder, student, train_cfg, device=device, init_state=init_state, progress=progress)
    curves["best_epoch"] = len(curves["round"]) + result.best_epoch
    curves["train_loss"] += result.train_loss
    curves["val_loss"] += result.val_loss
    curves["round"] += [round_no] * result.epochs_run
    return result


TIMED_KEYS = ("fit_s", "collect_s", "wall_s", "cpu_s", "score_s")
"""The seconds in a ``rounds_log`` entry: metrics of the manifest, kept out of the artifact.
``wall_s`` and ``cpu_s`` are cumulative (collection + training so far; the score is not counted)."""


def without_timings(rounds_log: list[dict]) -> list[dict]:
    """``rounds_log`` as the train artifact stores it (``rounds.json``): the same bytes however
    busy the machine was."""
    return [{k: v for k, v in r.items() if k not in TIMED_KEYS} for r in rounds_log]


def _round_entry(round_no: int, demos: int, result, fit_s: float, collect_s: float, wall_s: float, cpu_s: float,
                 **extra) -> dict:
    val = result.val_loss[result.best_epoch] if result.val_loss else float("nan")
    return {"round": round_no, "demos": demos, "epochs": result.epochs_run, "val_loss": round(float(val), 5),
            "n_train": result.n_train, "n_val": result.n_val, "fit_s": round(fit_s, 2),
            "collect_s": round(collect_s, 2), "wall_s": round(wall_s, 2), "cpu_s": round(cpu_s, 2), **extra}


def _more_rounds(trainset: Path, student, train_cfg, cfg: RoundsConfig, si: SimInputs, result, rounds_log: list,
                 curves: dict, device: str, hooks: Hooks):
    from tubenerf_flow.imitation.collect import CollectConfig
    from tubenerf_flow.imitation.lockstep import fly_lockstep
    from tubenerf_flow.imitation.nerf_sim import load_field, open_nerf_sim, reference_from_windows
    from tubenerf_flow.imitation.trainset import combine_trainsets, write_round
    from tubenerf_flow.nerf.io import load_camera
    from tubenerf_flow.policy.controller import StudentController

    method = parse_method(cfg.method)
    rs = si.render
    db = np.load(si.realdb / "realdb.npz")
    x_ref = reference_from_windows(db["x_des"])
    steps_demo = len(db["x_des"])
    collect_cfg = CollectConfig(steps=cfg.collect_steps or steps_demo, noise_scale=cfg.collect_noise_scale,
                                wind_weight_frac=tuple(cfg.wind_weight_frac))
    augment = rs.augment if method.augments else None
    image_cfg = randomize_config(si.randomize_params)
    sets = [Path(trainset)]
    wall, cpu = rounds_log[-1]["wall_s"], rounds_log[-1]["cpu_s"]
    demos, experts = 1, {}
    with tempfile.TemporaryDirectory(prefix="tubenerf-train-") as tmp, \
            open_nerf_sim(load_field(si.nerf, device), load_camera(si.nerf), db["T_BC"], student.image_hw,
                          supersample=rs.supersample) as sim:
        rounds_log[-1]["score"], rounds_log[-1]["score_s"] = _score(sim, si.design, result, x_ref, cfg, steps_demo,
                                                                    device, experts)
        for r in range(2, cfg.rounds + 1):
            t0, c0 = time.perf_counter(), time.process_time()
            policy = StudentController(result.model, device) if method.student_flies else None
            rollouts = fly_lockstep(sim, [functools.partial(_collect_one, si.design, x_ref, method, collect_cfg,
                                                            (cfg.seed, r, k), policy)
                                          for k in range(cfg.demos_per_round)])
            folder = Path(tmp) / f"round{r:03d}"
            counts = write_round(folder, sim, si.design, rollouts, demos, int(db["x_des"].shape[1]), augment,
                                 rs.n_shards, (cfg.seed, r), image_cfg)
            collect_s = time.perf_counter() - t0
            sets.append(folder)
            train_on = combine_trainsets(sets, Path(tmp) / f"all{r:03d}") if method.aggregates else folder
            t1 = time.perf_counter()
            result = _fit_round(train_on, student, train_cfg, result.model.state_dict(), r, cfg.rounds, curves,
                                device, hooks)
            fit_s = time.perf_counter() - t1
            demos += len(rollouts)
            wall += collect_s + fit_s
            cpu += time.process_time() - c0
            entry = _round_entry(r, demos, result, fit_s, collect_s, wall, cpu, collected=counts,
                                 collect_lengths=[int(x.episode_length) for x in rollouts],
                                 collect_violations=sum(x.violation is not None for x in rollouts),
                                 wind_force_n=[None if x.wind_force_n is None else np.round(x.wind_force_n, 3).tolist()
                                               for x in rollouts])
            entry["score"], entry["score_s"] = _score(sim, si.design, result, x_ref, cfg, steps_demo, device, experts)
            rounds_log.append(entry)
            hooks.log.info("round %d: %d demos, %s, wall %.1f s, score %s", r, demos, counts, wall, entry["score"])
    return result


def _collect_one(design, x_ref, method, collect_cfg, seed: tuple[int, ...], policy, sim):
    """One demonstration of a round (:func:`~tubenerf_flow.imitation.collect.collect`), in ``sim``:
    the round's demonstrations are collected side by side (one batched render a step)."""
    from tubenerf_flow.imitation.collect import collect

    return collect(sim, design, x_ref, method, collect_cfg, seed, student=policy)


def _score(sim, design, result, x_ref, cfg: RoundsConfig, steps_demo: int, device: str,
           experts: dict) -> tuple[dict, float]:
    from tubenerf_flow.imitation.evaluation import score_policy
    from tubenerf_flow.policy.controller import StudentController

    if not cfg.scores:
        return {}, 0.0
    t0 = time.perf_counter()
    score = score_policy(sim, design, StudentController(result.model, device), x_ref, tuple(cfg.score_envs),
                         cfg.score_episodes, cfg.score_steps or steps_demo, seed=SCORE_SEED + cfg.seed, noise_scale=1.0,
                         wind_weight_frac=tuple(cfg.wind_weight_frac), experts=experts)
    return score, round(time.perf_counter() - t0, 2)


def randomize_config(rp: dict):
    """The randomize stage's image-space randomization from its params (None if off)."""
    from tubenerf_flow.vision.randomize import RandomizeConfig

    if not rp.get("enabled", True):
        return None
    return RandomizeConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in rp.items()
                              if k not in ("enabled", "seed")})
