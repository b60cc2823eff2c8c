"""A cheap linear closed loop (numpy): x_{t+1} = A x_t + B u_t + G a_w,t, ō_t = C x_t + v_t.

Used by tests and the benchmark to exercise the expert without PyBullet. Sensing noise is
v ~ N(0, σ) with σ = V half-width / 3 (the paper's 3σ bounds); wind is a force of a fraction of
the weight, constant in a random direction over the episode, or redrawn every step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from tubenerf_flow.control.errors import ControlError
from tubenerf_flow.control.expert import Expert, ExpertStep
from tubenerf_flow.control.tube import TubeDesign
from tubenerf_flow.frames import GRAVITY_MS2, NX, random_directions


def sample_wind_ms2(
    rng: np.random.Generator,
    n_steps: int,
    frac_range: tuple[float, float] = (0.10, 0.19),
    mode: str = "constant",
    gravity_ms2: float = GRAVITY_MS2,
) -> np.ndarray:
    """Disturbance accelerations (n_steps, 3): |a| = frac · g, frac ~ U(frac_range), random direction.

    mode "constant": one force for the whole episode (the paper's W_T); "iid": redrawn every step.
    """
    if mode not in ("constant", "iid"):
        raise ValueError(f'mode must be "constant" or "iid", got {mode!r}')
    n_draw = 1 if mode == "constant" else n_steps
    d = random_directions(rng, n_draw)
    mag = rng.uniform(frac_range[0], frac_range[1], size=(n_draw, 1)) * gravity_ms2
    return np.broadcast_to(d * mag, (n_steps, 3)).copy()


@dataclass(frozen=True)
class ClosedLoopLog:
    """One episode of the linear closed loop."""

    x: np.ndarray
    """True states x_0 … x_T, (T+1, 8)."""
    o_bar: np.ndarray
    """Measurements ō_0 … ō_{T−1}, (T, 8)."""
    steps: list[ExpertStep]
    """The expert's steps (T of them)."""

    @property
    def u(self) -> np.ndarray:
        return np.stack([s.u for s in self.steps])

    @property
    def x_bar(self) -> np.ndarray:
        return np.stack([s.x_bar for s in self.steps])

    @property
    def x_hat(self) -> np.ndarray:
        return np.stack([s.x_hat for s in self.steps])

    @property
    def solve_ms(self) -> np.ndarray:
        return np.array([s.solve_ms for s in self.steps])


def rollout(
    expert: Expert,
    x0: np.ndarray,
    rng: np.random.Generator,
    wind_ms2: np.ndarray | None = None,
    noise_sigma: np.ndarray | None = None,
    n_steps: int | None = None,
    clip_noise_to_v: bool = False,
    on_step: Callable[[int, np.ndarray, ExpertStep], None] | None = None,
) -> ClosedLoopLog:
    """Fly ``expert`` on the linear model from x0 (8,); x̂_0 = ō_0's noise-free part x0 + v.

    wind_ms2: (T, 3) disturbance accelerations (None: no wind). noise_sigma: (8,) σ of v
    (None: the design's V / 3). ``clip_noise_to_v`` clips v to the box V (the bounded noise
    the tube assumes). ``on_step(t, x_t, step)`` is called after each step.
    """
    d: TubeDesign = expert.design
    t_max = expert.n_steps if n_steps is None else n_steps
    sigma = d.noise_sigma() if noise_sigma is None else np.asarray(noise_sigma, dtype=float)
    if wind_ms2 is not None and wind_ms2.shape[0] < t_max:
        raise ControlError(f"wind_ms2 has {wind_ms2.shape[0]} steps, the rollout needs {t_max}")
    def noise() -> np.ndarray:
        v = rng.standard_normal(NX) * sigma
        return d.v.clip(v) if clip_noise_to_v else v

    x = np.asarray(x0, dtype=float).copy()
    xs, os_, steps = [x.copy()], [], []
    expert.reset(x + noise())
    for t in range(t_max):
        o_bar = d.c @ x + noise()
        step = expert.act(t, o_bar)
        x = d.a @ x + d.b @ step.u + (d.g @ wind_ms2[t] if wind_ms2 is not None else 0.0)
        xs.append(x.copy())
        os_.append(o_bar)
        steps.append(step)
        if on_step is not None:
            on_step(t, x, step)
    return ClosedLoopLog(x=np.stack(xs), o_bar=np.stack(os_) if os_ else np.zeros((0, NX)), steps=steps)

