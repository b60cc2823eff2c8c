"""Image-space randomization of every real and synthetic sample, written as the training set
(paper Sec. IV-B "Robustification to visual changes"): solarization, sharpness, brightness, gamma,
Gaussian noise, Gaussian blur and an erased rectangle, each with a probability and a range.

The output is the documented ``tubenerf-trainset/1`` format (``tubenerf_flow/policy/dataset.py``):
the demonstration's own samples plus render's shards, one output shard per render shard, so
train streams it and never holds it all. Deterministic per seed: shard k uses generator (seed, k).
"""

from __future__ import annotations

from dataclasses import dataclass

from tubenerf_flow.flow import Artifact, Context
from tubenerf_flow.vision.randomize import RandomizeConfig  # numpy only: cheap to import

VERSIONS = ("numpy", "opencv-python-headless")


@dataclass(frozen=True)
class Params(RandomizeConfig):
    """Every probability and range of ``vision.randomize.RandomizeConfig`` (documented there and
    checked by it, naming the field), plus:"""

    enabled: bool = True
    """Apply the randomizations (False writes the samples unchanged)."""
    seed: int = 0
    """Seed of the randomizations."""

    def __post_init__(self):
        super().__post_init__()
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")


def run(ctx: Context, params: Params, render: Artifact, realdb: Artifact) -> None:
    import numpy as np

    from tubenerf_flow.augment import o_other
    from tubenerf_flow.policy.dataset import ShardWriter
    from tubenerf_flow.vision.randomize import randomize_images

    db = np.load(realdb.path / "realdb.npz")
    index = render.json("index.json")
    shards = index["shards"]
    n_shards = max(1, len(shards))
    T, (h, w) = len(db["x_bar"]), db["images"].shape[1:3]
    writer = ShardWriter(ctx.out, shard_size=10**9, image_hw=(h, w), horizon=db["x_des"].shape[1],
                         meta={"n_samples": index["n_samples"], "eps_bar": index["eps_bar"], "randomized": params.enabled})
    counts = {0: 0, 1: 0, 2: 0}
    for k in ctx.progress(range(n_shards), desc="shards"):
        steps = np.arange(k, T, n_shards)
        parts = [dict(images=db["images"][steps], o_other=o_other(db["o_bar"][steps]), x_des=db["x_des"][steps],
                      u=db["u"][steps], x=db["x_hat"][steps], source=np.zeros(len(steps), np.uint8),
                      step=steps.astype(np.int32))]
        if shards:
            s = np.load(render.path / shards[k]["file"])
            parts.append({f: s[f] for f in ("images", "o_other", "x_des", "u", "x", "source", "step")})
        batch = {f: np.concatenate([p[f] for p in parts]) for f in parts[0]}
        rng = np.random.default_rng([params.seed, k])
        order = rng.permutation(len(batch["step"]))
        batch = {f: v[order] for f, v in batch.items()}
        if params.enabled:
            batch["images"] = randomize_images(batch["images"], params, rng)  # Params is a RandomizeConfig
        for src in counts:
            counts[src] += int(np.sum(batch["source"] == src))
        writer.add(**batch, demo=np.zeros(len(order), np.int32))
        writer.end_shard()  # one output shard per render shard keeps the steps mixed
    writer.close()
    _grid(ctx.out / "examples.png", batch["images"][:32])
    ctx.metrics.update(samples=sum(counts.values()), demo_samples=counts[0], real_samples=counts[1],
                       synthetic_samples=counts[2], shards=n_shards)


def _grid(path, images) -> None:
    import cv2
    import numpy as np

    n = len(images)
    if n == 0:
        return
    cols = 8
    rows = -(-n // cols)
    h, w = images.shape[1:3]
    canvas = np.full((rows * h, cols * w, 3), 255, np.uint8)
    for i, im in enumerate(images):
        canvas[(i // cols) * h:(i // cols + 1) * h, (i % cols) * w:(i % cols + 1) * w] = im
    cv2.imwrite(str(path), canvas[..., ::-1])


def view(rec, art: Artifact) -> list:
    import numpy as np
    import rerun.blueprint as rrb

    from tubenerf_flow.logs.rerun_view import log_rgb
    from tubenerf_flow.policy.dataset import load_shard, read_index

    index = read_index(art.path)
    s = load_shard(art.path, index.shards[0][0], index)
    for i in range(min(64, len(s["step"]))):
        rec.set_time("sample", sequence=i)
        log_rgb(rec, f"randomize/examples/source{int(s['source'][i])}", s["images"][i])
    return [rrb.Spatial2DView(origin="randomize/examples", name="randomized samples")]
