"""Image-space randomization of every real and synthetic sample, written as the training set
(paper Sec. IV-B "Robustification to visual changes"): solarization, sharpness, brightness, gamma,
Gaussian noise, Gaussian blur and an erased rectangle, each with a probability and a range.

The output is the documented ``tubenerf-trainset/1`` format (``tubenerf_flow/policy/dataset.py``):
the demonstration's own samples plus render's shards, one output shard per render shard, so
train streams it and never holds it all. Deterministic per seed: shard k uses generator (seed, k).
The shards are mixed by :func:`tubenerf_flow.imitation.trainset.mix`, as every later round's are.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from tubenerf_flow.flow import Artifact, Context
from tubenerf_flow.flow.ranges import Range
from tubenerf_flow.vision.randomize_config import RandomizeConfig  # no numpy: loading a stage stays cheap

VERSIONS = ("numpy", "opencv-python-headless")


@dataclass(frozen=True)
class Params(RandomizeConfig):
    """Every probability and range of ``vision.randomize.RandomizeConfig`` (documented there and
    checked by it, naming the field), plus:"""

    enabled: bool = True
    """Apply the randomizations (False writes the samples unchanged)."""
    seed: Annotated[int, Range(0)] = 0
    """Seed of the randomizations."""


def run(ctx: Context, params: Params, render: Artifact, realdb: Artifact) -> None:
    import numpy as np

    from tubenerf_flow.imitation.plots import image_grid
    from tubenerf_flow.imitation.trainset import Demonstration, add_counts, demo_rows, mix, shard_steps
    from tubenerf_flow.policy.dataset import FIELDS, ShardWriter

    demo = Demonstration.from_arrays(np.load(realdb.path / "realdb.npz"))
    index = render.json("index.json")
    shards = index["shards"]
    writer = ShardWriter(ctx.out, shard_size=10**9, image_hw=demo.images.shape[1:3], horizon=demo.x_des.shape[1],
                         meta={"n_samples": index["n_samples"], "eps_bar": index["eps_bar"], "randomized": params.enabled})
    counts: dict[str, int] = {}
    steps = shard_steps(demo.n_steps, max(1, len(shards)))
    for k in ctx.progress(range(len(steps)), desc="shards"):
        parts = [demo_rows(demo, steps[k])]
        if shards:
            s = np.load(render.path / shards[k]["file"])
            parts.append({f: s[f] for f in FIELDS})
        batch = mix(parts, np.random.default_rng([params.seed, k]), params if params.enabled else None)
        add_counts(counts, batch)
        writer.add(**batch)
        writer.end_shard()  # one output shard per render shard keeps the steps mixed
    writer.close()
    image_grid(ctx.out / "examples.png", batch["images"][:32])
    ctx.metrics.update(**counts, shards=len(steps))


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
