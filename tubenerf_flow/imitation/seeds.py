"""The offsets that keep the method's random streams apart, side by side: each is added to a
stage's ``seed`` so that two streams never draw the same episodes or the same mixing."""

WIND_SEED = 1000
"""Evaluation: episode k of the noise environment is seeded ``seed + k``, of the wind environment
``seed + 1000 + k`` (apart for fewer than 1000 episodes)."""
SCORE_SEED = 10_000
"""The train stage's closed-loop score after each round flies from ``10_000 + train.seed``, apart from
the evaluate stage's episodes (``evaluate.seed`` = 1000 by default)."""
MIX_SEED = 1_000_000
"""A collected round's shard s is mixed with the generator ``[*seed, 1_000_000 + s]``, apart from its
rollouts' tube samples, ``[*seed, j, t]``."""
