"""Synthetic views inside the tube (paper Sec. IV-B): per step N_samples samples, of which the
first N_real,t = min(inside, ⌊ε̄ N_samples⌋) are the real views realdb found and the other
N_synthetic,t are states x⁺ ~ U(x̄*_t ⊕ Z) with u⁺ = sat_U(ū*_t + K(x⁺ − x̄*_t)), rendered by the
NeRF from T_IB(x⁺)·T̂_BC (a perturbed extrinsic).

Work is split into shards by step (step t goes to shard t mod n_shards) and fanned out through
the executor; every step draws from its own generator seeded by (seed, t) and is rendered in one
batch, so the output is identical whatever the executor and the number of workers. The rows are
made by :mod:`tubenerf_flow.imitation.trainset`, the same functions every later round uses.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Annotated

from tubenerf_flow.flow import Artifact, Context
from tubenerf_flow.flow.ranges import Range
from tubenerf_flow.imitation.augment_config import AugmentConfig  # no numpy: loading a stage stays cheap

VERSIONS = ("torch", "numpy")
USES_DEVICE = True


@dataclass(frozen=True)
class Params(AugmentConfig):
    """N_samples, ε̄ and the extrinsic's perturbation of ``imitation.augment_config.AugmentConfig``
    (documented and checked there), plus:"""

    supersample: Annotated[int, Range(1, 8)] = 1
    """Render at this multiple of the policy resolution and area-average down (1 = off)."""
    n_shards: Annotated[int, Range(1)] = 8
    """Output shards (a step t goes to shard t mod n_shards); also the units of fan-out."""
    seed: Annotated[int, Range(0)] = 0
    """Seed of the sampled states and extrinsic perturbations."""


def inputs(params: Params) -> list[str]:
    """No NeRF is needed when nothing is rendered (the baselines without augmentation)."""
    return ["realdb", "tube"] if params.n_samples == 0 else ["nerf", "realdb", "tube"]


def _load(nerf_path: str, device: str):
    import torch

    from tubenerf_flow.nerf.io import load

    torch.set_num_threads(1)  # one thread per worker: identical results whatever the executor
    return load(nerf_path, device)


def run(ctx: Context, params: Params, realdb: Artifact, tube: Artifact, nerf: Artifact | None = None) -> None:
    import time

    import numpy as np

    from tubenerf_flow.imitation.augment import n_real
    from tubenerf_flow.imitation.trainset import render_shard, shard_steps

    db = np.load(realdb.path / "realdb.npz")
    aug = {f.name: getattr(params, f.name) for f in fields(AugmentConfig)}
    cam = nerf.json("field.json")["camera"] if nerf else None
    jobs = [{"shard": s, "steps": steps.tolist(), "design": tube.json("tube.json"), "realdb": str(realdb.path / "realdb.npz"),
             "augment": aug, "supersample": params.supersample, "seed": params.seed, "camera": cam,
             "T_BC": db["T_BC"].tolist(), "out": str(ctx.out)}
            for s, steps in enumerate(shard_steps(len(db["x_bar"]), params.n_shards))]
    t0 = time.perf_counter()
    if nerf is None:  # nothing to render (n_samples = 0): the shards hold the real views only
        done = [render_shard(None, j) for j in jobs]
    else:
        done = ctx.executor.map(render_shard, jobs, setup=_load, setup_args=(str(nerf.path), ctx.device))
    seconds = time.perf_counter() - t0
    shards = [{k: d[k] for k in ("file", "n", "n_synthetic")} for d in done]  # no timings: same bytes every run
    ctx.write_json("index.json", {"format": "tubenerf-augmented/1", "shards": shards, "steps": len(db["x_bar"]),
                                  "n_samples": params.n_samples, "eps_bar": params.eps_bar})
    n_syn = sum(d["n_synthetic"] for d in done)
    n_all = sum(d["n"] for d in done)
    counts = n_real(np.diff(db["cand_ptr"]), params.n_samples, params.eps_bar)
    ctx.metrics.update(n_synthetic=n_syn, n_real_total=n_all - n_syn, n_real_max_per_step=int(counts.max(initial=0)),
                       samples=n_all,
                       images_per_s=round(n_syn / seconds, 2) if n_syn else 0.0, render_s=round(seconds, 2))


def view(rec, art: Artifact) -> list:
    """The sampled states inside the tube with their images and actions, per step."""
    import numpy as np
    import rerun as rr
    import rerun.blueprint as rrb

    from tubenerf_flow.logs.rerun_view import log_rgb

    index = art.json("index.json")
    for sh in index["shards"][:1]:
        s = np.load(art.path / sh["file"])
        for t in np.unique(s["step"])[:40]:
            m = s["step"] == t
            rec.set_time("step", sequence=int(t))
            colors = np.where(s["source"][m, None] == 1, [[0, 200, 0]], [[255, 80, 0]])
            rec.log("render/states", rr.Points3D(s["x"][m, :3], colors=colors, radii=0.03))
            rec.log("render/actions", rr.Arrows3D(origins=s["x"][m, :3],
                                                  vectors=np.c_[s["u"][m, 1], -s["u"][m, 0], 0.1 * s["u"][m, 2]]))
            first = np.flatnonzero(m)[:4]
            for j, i in enumerate(first):
                log_rgb(rec, f"render/images/{j}", s["images"][i])
    return [rrb.Horizontal(rrb.Spatial3DView(origin="render", contents=["render/states", "render/actions"],
                                             name="states in the tube (green real, orange synthetic)"),
                           rrb.Grid(*[rrb.Spatial2DView(origin=f"render/images/{j}") for j in range(4)]),
                           name="render")]
