"""The one writer of training sets (``tubenerf-trainset/1``, :mod:`tubenerf_flow.policy.dataset`).

Every round's samples are made by these functions: round 1 split over two stages (``render``
writes :func:`render_shard`'s augmented rows, ``randomize`` mixes them with the demonstration's
own rows by :func:`mix`), later rounds in one pass (:func:`write_trainset`). A test builds round 1
both ways and compares the bytes.

Per step t of a demonstration (paper Sec. IV-B, eq. tubempc_feedback_policy)::

    demonstration   (I_t, o_other(ō_t), X^des_t, u_t, x̂_t)                               source 0
    real views      the first N_real,t = min(inside, ⌊ε̄ N_samples⌋) observations with
                    x̂ ∈ x̄*_t ⊕ Z (seeded order), labelled sat_U(ū*_t + K (x̂ − x̄*_t))       source 1
    synthetic       N_samples − N_real,t states x⁺ ~ U(x̄*_t ⊕ Z), u⁺ = sat_U(ū*_t + K (x⁺ − x̄*_t)),
                    I⁺ = NeRF(T_IB(x⁺) · T̂_BC)                                              source 2

Step t goes to shard t mod n_shards, so a batch of the streaming loader mixes the whole flight;
step t's tube samples draw from generator ``[*aug_seed, t]``; a shard's rows are shuffled and
image-randomized with the shard's own generator.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from tubenerf_flow.frames import NX
from tubenerf_flow.imitation.augment import AugmentConfig, n_real, o_other, real_candidates, tube_samples
from tubenerf_flow.imitation.methods import ImitationError
from tubenerf_flow.imitation.seeds import MIX_SEED
from tubenerf_flow.policy.dataset import (FIELDS, FORMAT, SOURCE_DEMO, SOURCE_REAL, SOURCE_SYNTHETIC, ShardWriter,
                                          read_index, trainset_dtypes)

Rows = dict[str, np.ndarray]
"""One array per field of :data:`~tubenerf_flow.policy.dataset.FIELDS`, a row per sample, in the
training set's dtypes."""


@dataclass(frozen=True)
class Demonstration:
    """One labelled demonstration, per step t: the policy image, ō_t, X^des_t, the label u_t, x̂_t,
    and the expert's x̄*_t, ū*_t (what augmentation needs)."""

    images: np.ndarray
    """(T, H, W, 3) uint8."""
    o_bar: np.ndarray
    """(T, 8) measurements ō_t."""
    x_des: np.ndarray
    """(T, N+1, 8) references X^des_t."""
    u: np.ndarray
    """(T, 3) labels u*_t."""
    x_hat: np.ndarray
    """(T, 8) the expert's estimates x̂_t (the auxiliary label)."""
    x_bar: np.ndarray
    """(T, 8) nominal states x̄*_t."""
    u_bar: np.ndarray
    """(T, 3) nominal inputs ū*_t."""

    @property
    def n_steps(self) -> int:
        return len(self.u)

    @classmethod
    def from_arrays(cls, d) -> "Demonstration":
        """From the task/realdb arrays (``images``, ``o_bar``, ``x_des``, ``u``, ``x_hat``, ``x_bar``, ``u_bar``)."""
        return cls(*(np.asarray(d[k]) for k in ("images", "o_bar", "x_des", "u", "x_hat", "x_bar", "u_bar")))

    @classmethod
    def from_rollout(cls, rollout) -> "Demonstration":
        """The labelled steps of a :class:`~tubenerf_flow.world.rollout.Rollout` flown by
        :func:`~tubenerf_flow.imitation.collect.collect` (its infos are the expert's ExpertSteps)."""
        from tubenerf_flow.control.expert import ExpertStep

        infos = [s for s in rollout.infos if isinstance(s, ExpertStep)]
        n = len(infos)
        if n != len(rollout.infos):
            raise ImitationError("rollout infos must all be ExpertStep labels; fly it with collect()")
        cam = rollout.camera
        h, w = rollout.images.shape[1:3] if rollout.images is not None else (cam.height, cam.width)
        field = lambda name, width: np.array([getattr(s, name) for s in infos]).reshape(n, width)  # noqa: E731
        return cls(images=rollout.images[:n] if n else np.zeros((0, h, w, 3), np.uint8),
                   o_bar=np.asarray(rollout.o_bars[:n]).reshape(n, NX),
                   x_des=np.array([s.x_des_horizon for s in infos]).reshape(n, -1, NX) if n else np.zeros((0, 1, NX)),
                   u=field("u", 3), x_hat=field("x_hat", NX), x_bar=field("x_bar", NX), u_bar=field("u_bar", 3))


@dataclass(frozen=True)
class RealViews:
    """Observations that can serve as real views, and for every step t of a demonstration those
    whose x̂ lies in x̄*_t ⊕ Z, in a seeded order (CSR: ``idx[ptr[t]:ptr[t+1]]``, actions ``u``)."""

    images: np.ndarray
    o_bar: np.ndarray
    x_hat: np.ndarray
    ptr: np.ndarray
    idx: np.ndarray
    u: np.ndarray

    @classmethod
    def from_arrays(cls, d) -> "RealViews":
        """From the realdb arrays (``real_images``, ``real_o_bar``, ``real_x_hat``, ``cand_*``)."""
        return cls(*(np.asarray(d[k]) for k in ("real_images", "real_o_bar", "real_x_hat", "cand_ptr", "cand_idx",
                                                  "cand_u")))

    @classmethod
    def own(cls, demo: Demonstration, design, seed: int) -> "RealViews":
        """A demonstration's own observations as its real views (a collected round)."""
        ptr, idx, u = real_candidates(np.asarray(demo.x_hat, float), np.asarray(demo.x_bar, float),
                                      np.asarray(demo.u_bar, float), design, seed)
        return cls(demo.images, demo.o_bar, demo.x_hat, ptr, idx, u)


def rows(images, o_other_, x_des, u, x, source, step, demo) -> Rows:
    """Training rows in the training set's dtypes; scalars ``source``, ``step``, ``demo`` are broadcast."""
    images = np.asarray(images)
    n = len(images)
    arrays = dict(images=images, o_other=o_other_, x_des=x_des, u=u, x=x, source=source, step=step, demo=demo)
    out = {}
    for f, dtype in trainset_dtypes().items():
        a = np.asarray(arrays[f])
        out[f] = (np.full(n, a) if a.ndim == 0 else a).astype(dtype, copy=False)
    return out


def demo_rows(demo: Demonstration, steps: np.ndarray, demo_id: int = 0) -> Rows:
    """The demonstration's own samples (source 0) at ``steps``."""
    steps = np.asarray(steps, dtype=int)
    return rows(demo.images[steps], o_other(demo.o_bar[steps]), demo.x_des[steps], demo.u[steps], demo.x_hat[steps],
                SOURCE_DEMO, steps, demo_id)


def augmented_rows(demo: Demonstration, real: RealViews, steps: np.ndarray, cfg: AugmentConfig, design,
                   T_BC: np.ndarray, render_batch: Callable[[np.ndarray], np.ndarray] | None,
                   seed: tuple[int, ...], demo_id: int = 0) -> Rows:
    """Tube-guided samples (source 1 real, 2 synthetic) for ``steps`` of ``demo``: N_samples per
    step. ``render_batch(T_ICs (B, 4, 4)) -> (B, H, W, 3) uint8`` renders the synthetic views
    (None is allowed only when nothing is rendered)."""
    h, w = demo.images.shape[1:3]
    k_all = n_real(np.diff(real.ptr), cfg.n_samples, cfg.eps_bar)
    parts = []
    for t in np.asarray(steps, dtype=int):
        k, lo = int(k_all[t]), int(real.ptr[t])
        sel = real.idx[lo:lo + k]
        n_syn = cfg.n_samples - k
        xs, us, poses = tube_samples(np.random.default_rng([*seed, int(t)]), design, np.asarray(demo.x_bar[t], float),
                                     np.asarray(demo.u_bar[t], float), n_syn, T_BC, cfg.rot_sigma_deg, cfg.trans_sigma_m)
        images = render_batch(poses) if n_syn else np.zeros((0, h, w, 3), np.uint8)
        parts.append(rows(np.concatenate([real.images[sel], images]),
                          np.concatenate([o_other(real.o_bar[sel]), o_other(xs)]),
                          np.repeat(demo.x_des[t][None], k + n_syn, axis=0),
                          np.concatenate([real.u[lo:lo + k], us]), np.concatenate([real.x_hat[sel], xs]),
                          np.r_[np.full(k, SOURCE_REAL), np.full(n_syn, SOURCE_SYNTHETIC)], t, demo_id))
    if not parts:
        return demo_rows(demo, np.zeros(0, int), demo_id)
    return {f: np.concatenate([p[f] for p in parts]) for f in FIELDS}


def mix(parts: list[Rows], rng: np.random.Generator, randomize=None) -> Rows:
    """One shard: ``parts`` concatenated, shuffled by ``rng``, then the images randomized from the
    same ``rng`` when ``randomize`` (a :class:`~tubenerf_flow.vision.randomize.RandomizeConfig`) is given."""
    batch = {f: np.concatenate([p[f] for p in parts]) for f in FIELDS}
    order = rng.permutation(len(batch["step"]))
    batch = {f: v[order] for f, v in batch.items()}
    if randomize is not None:
        from tubenerf_flow.vision.randomize import randomize_images

        batch["images"] = randomize_images(batch["images"], randomize, rng)
    return batch


def source_counts(batch: Rows) -> dict[str, int]:
    """Samples per source, named as the stages' metrics name them."""
    return {"demo_samples": int(np.sum(batch["source"] == SOURCE_DEMO)),
            "real_samples": int(np.sum(batch["source"] == SOURCE_REAL)),
            "synthetic_samples": int(np.sum(batch["source"] == SOURCE_SYNTHETIC))}


def add_counts(total: dict[str, int], batch: Rows) -> None:
    for k, v in source_counts(batch).items():
        total[k] = total.get(k, 0) + v
    total["samples"] = sum(total[k] for k in ("demo_samples", "real_samples", "synthetic_samples"))


def shard_steps(n_steps: int, n_shards: int) -> list[np.ndarray]:
    """Step t goes to shard t mod n_shards (no empty shard)."""
    if n_shards < 1:
        raise ImitationError(f"n_shards={n_shards!r}: must be >= 1")
    return [np.arange(s, n_steps, n_shards) for s in range(min(n_shards, n_steps))]


def write_trainset(folder: str | Path, demos: list[Demonstration], reals: list[RealViews] | None, design,
                   T_BC: np.ndarray, render_batch, augment: AugmentConfig | None, n_shards: int,
                   aug_seeds: list[tuple[int, ...]], shard_seed: Callable[[int], tuple[int, ...]],
                   randomize=None, meta: dict | None = None, first_demo: int = 0,
                   horizon: int | None = None) -> dict[str, int]:
    """A whole training set in ``folder`` from ``demos`` (their rows, plus their tube-guided
    augmentation from ``reals`` when ``augment`` is given), one shard per step class t mod
    ``n_shards``; returns the counts per source. Round 1 of the stages is exactly this with one
    demonstration, ``aug_seeds = [(render.seed,)]`` and ``shard_seed(s) = (randomize.seed, s)``."""
    if not demos:
        raise ImitationError(f"{folder}: no demonstration to write")
    h, w = demos[0].images.shape[1:3]
    writer = ShardWriter(folder, shard_size=10**9, image_hw=(h, w), horizon=horizon or demos[0].x_des.shape[1],
                         meta=meta)
    counts: dict[str, int] = {}
    for s in range(n_shards):
        parts = []
        for j, d in enumerate(demos):
            steps = np.arange(s, d.n_steps, n_shards)
            parts.append(demo_rows(d, steps, first_demo + j))
            if augment is not None and augment.n_samples and len(steps):
                parts.append(augmented_rows(d, reals[j], steps, augment, design, T_BC, render_batch, aug_seeds[j],
                                            first_demo + j))
        batch = mix(parts, np.random.default_rng(shard_seed(s)), randomize)
        if len(batch["step"]) == 0:
            continue
        add_counts(counts, batch)
        writer.add(**batch)
        writer.end_shard()
    if writer.n == 0:
        raise ImitationError(f"{folder}: the round collected no labelled step (every rollout failed at once)")
    writer.close()
    return counts


def write_round(folder: str | Path, sim, design, rollouts: list, first_demo: int, horizon: int,
                augment: AugmentConfig | None, n_shards: int, seed: tuple[int, ...], randomize=None) -> dict[str, int]:
    """One collected round as a training set in ``folder``: the rollouts' labelled steps (demos
    ``first_demo``, ``first_demo`` + 1, …), plus their tube-guided augmentation rendered in the
    NeRF-camera simulator ``sim`` when ``augment`` is given, each rollout's own observations being
    its real views. Rollout j's tube samples draw from ``[*seed, j, t]``, shard s is mixed with
    ``[*seed, MIX_SEED + s]`` (``imitation.seeds``)."""
    demos = [Demonstration.from_rollout(r) for r in rollouts]
    reals = [RealViews.own(d, design, seed[0]) for d in demos] if augment else None
    meta = {"collected": True, "demos": list(range(first_demo, first_demo + len(demos))),
            "n_samples": augment.n_samples if augment else 0}
    return write_trainset(folder, demos, reals, design, sim.T_BC, sim.render_batch, augment, n_shards,
                          [(*seed, j) for j in range(len(demos))], lambda s: (*seed, MIX_SEED + s), randomize, meta,
                          first_demo, horizon)


def render_shard(field, job: dict) -> dict:
    """The render stage's unit of fan-out: the augmented rows of one shard's steps of the task
    demonstration in ``job["realdb"]``, rendered by ``field``, written to ``job["out"]``.
    Returns the shard's file name, sample counts and seconds."""
    from tubenerf_flow.camera import Camera
    from tubenerf_flow.npz import save_npz
    from tubenerf_flow.control.tube import TubeDesign
    from tubenerf_flow.nerf.render import render

    t0 = time.perf_counter()
    db = np.load(job["realdb"])
    demo, real = Demonstration.from_arrays(db), RealViews.from_arrays(db)
    h, w = demo.images.shape[1:3]
    cam = Camera.from_json(job["camera"]).scaled(w, h) if job["camera"] else None
    aug = AugmentConfig(**job["augment"])
    batch = (lambda poses: render(field, poses, cam, supersample=job["supersample"])) if field is not None else None
    out = augmented_rows(demo, real, np.asarray(job["steps"], int), aug, TubeDesign.from_json(job["design"]),
                         np.asarray(job["T_BC"]), batch, (job["seed"],))
    name = f"shard-{job['shard']:05d}.npz"
    save_npz(Path(job["out"]) / name, **out)
    return {"file": name, "n": int(len(out["step"])), "n_synthetic": int(np.sum(out["source"] == SOURCE_SYNTHETIC)),
            "seconds": time.perf_counter() - t0}


def combine_trainsets(folders: list[str | Path], out: str | Path) -> Path:
    """A training set in ``out`` whose shards are those of ``folders`` (symbolic links, no copy):
    DAgger's aggregate of every round so far. Returns ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=False)
    indices = [read_index(f) for f in folders]
    if not indices:
        raise ImitationError("combine_trainsets needs at least one training set")
    hw, hz = indices[0].image_hw, indices[0].horizon
    shards = []
    for i, idx in enumerate(indices):
        if idx.image_hw != hw or idx.horizon != hz:
            raise ImitationError(f"{idx.folder}: images {idx.image_hw} / horizon {idx.horizon} differ from "
                                 f"{indices[0].folder}: {hw} / {hz}; collect at the same resolution")
        for file, n in idx.shards:
            name = f"set{i:03d}-{file}"
            os.symlink(Path(idx.folder, file).resolve(), out / name)
            shards.append({"file": name, "n": n})
    index = {"format": FORMAT, "n": sum(s["n"] for s in shards), "image_hw": list(hw), "horizon": hz,
             "shards": shards, "meta": {"combined": [str(f) for f in folders]}}
    tmp = out / "index.json.tmp"
    tmp.write_text(json.dumps(index, indent=1))
    os.replace(tmp, out / "index.json")
    return out
