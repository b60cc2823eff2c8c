"""Reference trajectories X^des of the paper's tasks, as (T+1, 8) state sequences at Ts.

T1: figure-eight (lemniscate of Gerono), peak speed 3.15 m/s, 30 s.
T2: circle of radius 2 m, peak speed 2.0 m/s, 30 s.

Both start and end in hover: the phase rate θ̇(t) = ω s(t) ramps up and down with a quintic
smoothstep over ``ramp_s``, so the expert is feasible from x_0 ~ x^des_0 + U(−0.1, 0.1)⁸.
Velocities and accelerations are the exact time derivatives of the positions, and the tilts
follow the hover-linearized model (eq. linearized_dynamics, drag neglected):
pitch = a_x / g, roll = −a_y / g.

The defaults fit the tightened flight space X̄ of the default :class:`~tubenerf_flow.control.tube.TubeConfig`
(about x ∈ [−4.26, 4.25] m, y ∈ [−3.06, 3.09] m, z ∈ [1.69, 3.11] m; both fly at 2.4 m) and the
nominal's tilt budget Ū (±0.18–0.22 rad; T1 needs up to 0.25 rad of tilt command at its turns,
T2 at r = 2 m 0.21 rad). The QP is feasible only while the *estimate* x̂ lies in
X̄ ⊕ S_init = X ⊖ [I 0]S, and x̂ carries up to 0.6 m of camera noise plus, in a constant wind of
19 % of the weight, about 1.3 m of offset (0.85 m in z), so the references keep that far from
the faces of X.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from tubenerf_flow.control.errors import ReferenceOutsideError
from tubenerf_flow.control.sets import Box
from tubenerf_flow.frames import GRAVITY_MS2, NX, STATE_NAMES
from tubenerf_flow.timing import EPISODE_S, TS_S


def _smoothstep(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ on τ clipped to [0, 1], with ∫_0^τ s and ds/dτ."""
    tau = np.clip(tau, 0.0, 1.0)
    s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
    s_int = tau**4 * (2.5 - 3.0 * tau + tau**2)
    ds = 30.0 * tau**2 * (1.0 - tau) ** 2
    return s, s_int, ds


def _phase(t_s: np.ndarray, duration_s: float, ramp_s: float, omega_rad_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """θ, θ̇, θ̈ (each (T+1,)) with θ̇ = ω (s(t/ramp) − s((t − duration + ramp)/ramp)), θ(0) = 0."""
    if not 0.0 < 2.0 * ramp_s <= duration_s:
        raise ValueError(f"ramp_s must be positive and at most duration_s / 2, got ramp_s={ramp_s}, duration_s={duration_s}")
    s_in, int_in, ds_in = _smoothstep(t_s / ramp_s)
    s_out, int_out, ds_out = _smoothstep((t_s - (duration_s - ramp_s)) / ramp_s)
    theta = ramp_s * int_in + np.clip(t_s - ramp_s, 0.0, None) - ramp_s * int_out
    return omega_rad_s * theta, omega_rad_s * (s_in - s_out), omega_rad_s * (ds_in - ds_out) / ramp_s


def _states(pos: np.ndarray, vel: np.ndarray, acc: np.ndarray, gravity_ms2: float) -> np.ndarray:
    """Stack p, v (T+1, 3) and tilts from a (T+1, 3) into (T+1, 8)."""
    roll = -acc[:, 1] / gravity_ms2
    pitch = acc[:, 0] / gravity_ms2
    return np.column_stack([pos, vel, roll, pitch])


def lemniscate(
    duration_s: float = EPISODE_S,
    ts_s: float = TS_S,
    peak_speed_ms: float = 3.15,
    half_size_xy_m: tuple[float, float] = (3.5, 0.9),
    centre_xy_m: tuple[float, float] = (0.0, 0.0),
    height_m: float = 2.4,
    ramp_s: float = 5.0,
    gravity_ms2: float = GRAVITY_MS2,
) -> np.ndarray:
    """T1, figure-eight of Gerono: p = c + [a sin θ, b sin 2θ, h], (T+1, 8) with T = duration / Ts.

    The plateau rate ω = peak_speed / sqrt(a² + 4 b²) makes the speed at the crossing (θ = 0 mod π)
    equal ``peak_speed_ms``; half_size_xy_m = (a, b) are the half extents in x and y.
    """
    a, b = half_size_xy_m
    omega = peak_speed_ms / np.hypot(a, 2.0 * b)
    t = np.arange(int(round(duration_s / ts_s)) + 1) * ts_s
    th, thd, thdd = _phase(t, duration_s, ramp_s, omega)
    s1, c1, s2, c2 = np.sin(th), np.cos(th), np.sin(2 * th), np.cos(2 * th)
    dp = np.column_stack([a * c1, 2 * b * c2, 0 * th])  # dp/dθ
    ddp = np.column_stack([-a * s1, -4 * b * s2, 0 * th])
    pos = np.column_stack([centre_xy_m[0] + a * s1, centre_xy_m[1] + b * s2, np.full_like(th, height_m)])
    vel = dp * thd[:, None]
    acc = ddp * (thd**2)[:, None] + dp * thdd[:, None]
    return _states(pos, vel, acc, gravity_ms2)


def circle(
    duration_s: float = EPISODE_S,
    ts_s: float = TS_S,
    peak_speed_ms: float = 2.0,
    radius_m: float = 2.0,
    centre_xy_m: tuple[float, float] = (0.0, 0.0),
    height_m: float = 2.4,
    ramp_s: float = 5.0,
    gravity_ms2: float = GRAVITY_MS2,
) -> np.ndarray:
    """T2, circle p = c + r [cos θ, sin θ] at height h, starting at θ = 0, (T+1, 8)."""
    omega = peak_speed_ms / radius_m
    t = np.arange(int(round(duration_s / ts_s)) + 1) * ts_s
    th, thd, thdd = _phase(t, duration_s, ramp_s, omega)
    c, s = np.cos(th), np.sin(th)
    dp = radius_m * np.column_stack([-s, c, 0 * th])
    ddp = radius_m * np.column_stack([-c, -s, 0 * th])
    pos = np.column_stack([centre_xy_m[0] + radius_m * c, centre_xy_m[1] + radius_m * s, np.full_like(th, height_m)])
    vel = dp * thd[:, None]
    acc = ddp * (thd**2)[:, None] + dp * thdd[:, None]
    return _states(pos, vel, acc, gravity_ms2)


TRAJECTORIES: dict[str, Callable[..., np.ndarray]] = {
    "T1": lemniscate, "lemniscate": lemniscate, "T2": circle, "circle": circle,
}


def check_inside(x_des: np.ndarray, x_bar: Box) -> None:
    """Raise :class:`ReferenceOutsideError` naming the first step of x_des (T, 8) outside X̄."""
    inside = x_bar.contains(x_des)
    if inside.all():
        return
    t = int(np.argmin(inside))
    i = int(np.flatnonzero((x_des[t] < x_bar.lo) | (x_des[t] > x_bar.hi))[0])
    raise ReferenceOutsideError(
        t,
        f"reference step {t}: {STATE_NAMES[i]}={x_des[t, i]:.3f} is outside X̄ "
        f"[{x_bar.lo[i]:.3f}, {x_bar.hi[i]:.3f}]; shrink or slow the trajectory, or move its centre",
    )


def reference(name: str, x_bar: Box | None = None, **params: float) -> np.ndarray:
    """The (T+1, 8) reference ``name`` ("T1"/"lemniscate", "T2"/"circle") with ``params``.

    If ``x_bar`` (X̄) is given, every state is checked to lie in it (:func:`check_inside`).
    """
    if name not in TRAJECTORIES:
        raise ValueError(f"unknown trajectory {name!r}; choose one of {sorted(TRAJECTORIES)}")
    x_des = TRAJECTORIES[name](**params)
    if x_bar is not None:
        check_inside(x_des, x_bar)
    return x_des


def extend_reference(x_des: np.ndarray, horizon: int) -> np.ndarray:
    """(T+1, 8) → (T+N+1, 8): hold the last state for N more steps (the MPC looks N ahead)."""
    x_des = np.asarray(x_des, dtype=float)
    if x_des.ndim != 2 or x_des.shape[1] != NX:
        raise ValueError(f"x_des must be (T+1, {NX}), got {x_des.shape}")
    return np.vstack([x_des, np.repeat(x_des[-1:], horizon, axis=0)])
