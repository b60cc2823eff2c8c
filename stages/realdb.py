"""Real observations selected by the tube (paper Sec. IV-B "Tube-guided selection of extra real
observations"): a database of the demo's observations indexed by the estimated state x̂, queried
at every step t of the task for those with x̂ ∈ x̄*_t ⊕ Z.

It also carries the task demonstration's own samples (policy image, ō, u, X_des, x̂ per step,
and the expert's x̄*, ū*), so later stages never decode the MCAP again; the real observations are
``real_images``, ``real_x_hat`` and ``real_o_bar``. Per step it stores *all* observations inside
the tube, in a seeded uniformly random order;
``render`` keeps the first N_real,t = min(inside, ⌊ε̄ N_samples⌋) of them, so the choice is a
uniform sample, deterministic per seed, and changing N_samples or ε̄ reruns only render.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from tubenerf_flow.flow import Artifact, Context
from tubenerf_flow.flow.ranges import Range

VERSIONS = ("numpy", "opencv-python-headless")


@dataclass(frozen=True)
class Params:
    seed: Annotated[int, Range(0)] = 0
    """Seed of the per-step random order of the observations inside the tube."""


def run(ctx: Context, params: Params, demo: Artifact, tube: Artifact, task: Artifact) -> None:
    import numpy as np

    from tubenerf_flow.npz import save_npz
    from tubenerf_flow.imitation.augment import policy_images, real_candidates
    from tubenerf_flow.imitation.plots import plot_inside_counts
    from tubenerf_flow.control.tube import TubeDesign
    from tubenerf_flow.logs.mcap_io import read_demo_mcap

    design = TubeDesign.from_json(tube.json("tube.json"))
    tk = dict(np.load(task.path / "task.npz"))
    if task.metrics.get("source") == "demo":  # the task is the demo: its samples are the observations
        real = dict(real_images=tk["images"], real_x_hat=tk["x_hat"], real_o_bar=tk["o_bar"])
    else:
        log = read_demo_mcap(demo.path / "demo.mcap")
        real = dict(real_images=policy_images(log, tk["images"].shape[2]), real_x_hat=log.x_hat.astype(np.float32),
                    real_o_bar=log.o_bar.astype(np.float32))
    ptr, idx, u = real_candidates(real["real_x_hat"].astype(float), tk["x_bar"].astype(float),
                                  tk["u_bar"].astype(float), design, params.seed)
    save_npz(ctx.out / "realdb.npz", **tk, **real, cand_ptr=ptr, cand_idx=idx, cand_u=u.astype(np.float32))
    counts = np.diff(ptr)
    plot_inside_counts(ctx.out / "inside_per_step.png", counts, tk["x_bar"])
    ctx.metrics.update(observations=int(len(real["real_images"])), task=task.metrics.get("trajectory"),
                       inside_total=int(counts.sum()),
                       inside_max_per_step=int(counts.max(initial=0)), inside_min_per_step=int(counts.min(initial=0)))


def view(rec, art: Artifact) -> list:
    """Per step: how many real observations lie inside the tube, and the first of them."""
    import numpy as np
    import rerun as rr
    import rerun.blueprint as rrb

    from tubenerf_flow.logs.rerun_view import log_rgb

    db = np.load(art.path / "realdb.npz")
    ptr = db["cand_ptr"]
    for t in range(len(ptr) - 1):
        rec.set_time("step", sequence=t)
        rec.log("realdb/inside", rr.Scalars(float(ptr[t + 1] - ptr[t])))
        sel = db["cand_idx"][ptr[t]:ptr[t + 1]]
        rec.log("realdb/states", rr.Points3D(db["real_x_hat"][sel, :3], radii=0.03, colors=[[0, 200, 0]]))
        if len(sel):
            log_rgb(rec, "realdb/first", db["real_images"][sel[0]])
    return [rrb.Horizontal(rrb.TimeSeriesView(origin="realdb/inside", name="real views inside the tube"),
                           rrb.Spatial3DView(origin="realdb/states"), rrb.Spatial2DView(origin="realdb/first"),
                           name="realdb")]
