"""Real observations selected by the tube (paper Sec. IV-B "Tube-guided selection of extra real
observations"): a database of the demo's observations indexed by the estimated state x̂, queried
at every step t for those with x̂ ∈ x̄*_t ⊕ Z.

It also carries the demonstration's own samples (policy image, ō, u, X_des, x̂ per step, and
the expert's x̄*, ū*), so later stages never decode the MCAP again. Per step it stores *all* observations inside the tube, in a seeded uniformly random order;
``render`` keeps the first N_real,t = min(inside, ⌊ε̄ N_samples⌋) of them, so the choice is a
uniform sample, deterministic per seed, and changing N_samples or ε̄ reruns only render.
"""

from __future__ import annotations

from dataclasses import dataclass

from tubenerf_flow.flow import Artifact, Context

VERSIONS = ("numpy", "opencv-python-headless")


@dataclass(frozen=True)
class Params:
    image_width: int = 128
    """Width of the policy images (px, 4:3); the paper's student sees 128×96."""
    seed: int = 0
    """Seed of the per-step random order of the observations inside the tube."""

    def __post_init__(self):
        if self.image_width % 4 or not 16 <= self.image_width <= 640:
            raise ValueError(f"image_width must be a multiple of 4 in [16, 640], got {self.image_width}")


def run(ctx: Context, params: Params, demo: Artifact, tube: Artifact) -> None:
    import numpy as np

    from tubenerf_flow.arrays import save_npz
    from tubenerf_flow.augment import policy_images, real_candidates
    from tubenerf_flow.control.tube import TubeDesign
    from tubenerf_flow.logs.mcap_io import read_demo_mcap

    design = TubeDesign.from_json(tube.json("tube.json"))
    log = read_demo_mcap(demo.path / "demo.mcap")
    images = policy_images(log, params.image_width)
    ptr, idx, u = real_candidates(log.x_hat, log.x_bar, log.u_bar, design, params.seed)
    save_npz(ctx.out / "realdb.npz", images=images, x_hat=log.x_hat.astype(np.float32),
             o_bar=log.o_bar.astype(np.float32), u=log.u.astype(np.float32), x_des=log.x_des.astype(np.float32),
             x_bar=log.x_bar.astype(np.float32), u_bar=log.u_bar.astype(np.float32),
             T_BC=log.T_BC, cand_ptr=ptr, cand_idx=idx, cand_u=u.astype(np.float32))
    counts = np.diff(ptr)
    _plot_counts(ctx.out / "inside_per_step.png", counts, log.x_bar)
    ctx.metrics.update(observations=int(len(images)), inside_total=int(counts.sum()),
                       inside_max_per_step=int(counts.max(initial=0)), inside_min_per_step=int(counts.min(initial=0)))


def _plot_counts(path, counts, x_bar) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    ax[0].plot(counts)
    ax[0].set(xlabel="step t", ylabel="real observations with x̂ in x̄*_t ⊕ Z", title="tube-guided real views")
    sc = ax[1].scatter(x_bar[:, 0], x_bar[:, 1], c=counts, s=8, cmap="viridis")
    ax[1].set(xlabel="x (m)", ylabel="y (m)", aspect="equal", title="count along x̄*")
    fig.colorbar(sc, ax=ax[1])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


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
        rec.log("realdb/states", rr.Points3D(db["x_hat"][sel, :3], radii=0.03, colors=[[0, 200, 0]]))
        if len(sel):
            log_rgb(rec, "realdb/first", db["images"][sel[0]])
    return [rrb.Horizontal(rrb.TimeSeriesView(origin="realdb/inside", name="real views inside the tube"),
                           rrb.Spatial3DView(origin="realdb/states"), rrb.Spatial2DView(origin="realdb/first"),
                           name="realdb")]
