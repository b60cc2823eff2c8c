"""The output-feedback tube: K, L, the error box S by Monte Carlo, Z, X̄ and Ū (paper Sec. IV-A)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from tubenerf_flow.flow import Context
from tubenerf_flow.flow.ranges import Range

VERSIONS = ("numpy", "scipy")


@dataclass(frozen=True)
class Params:
    w_bar_weight_frac: Annotated[float, Range(0, 1, "[)")] = 0.2
    """W̄: disturbance force as a fraction of the weight used for the tube (paper: 20 %)."""
    v_3sigma: Annotated[tuple[float, ...], Range(0, n=8)] = (0.6, 0.6, 0.4, 0.2, 0.2, 0.2, 0.05, 0.05)
    """V: 3σ sensing noise on [px, py, pz, vx, vy, vz, roll, pitch] (m, m/s, rad; paper Sec. V)."""
    q_diag: Annotated[tuple[float, ...], Range(0, n=8)] = (4.0, 4.0, 8.0, 1.0, 1.0, 1.0, 5.0, 5.0)
    """Diagonal of the state weight Q (see control.tube.TubeConfig.q_diag for the trade-off)."""
    r_diag: Annotated[tuple[float, ...], Range(0, ends="(]", n=3)] = (40.0, 40.0, 1.0)
    """Diagonal of the input weight R."""
    observer_pole_rad_s: Annotated[float, Range(0, ends="(]")] = 30.0
    """Continuous-time poles of A − LC (rad/s; paper: 30)."""
    flight_lo_m: Annotated[tuple[float, ...], Range(n=3)] = (-6.2, -5.0, 0.3)
    """Lower corner of the flight space X (m); the world's scene keeps tall objects out of it."""
    flight_hi_m: Annotated[tuple[float, ...], Range(n=3)] = (6.2, 5.0, 4.5)
    """Upper corner of the flight space X (m)."""
    w_hold_steps_mean: Annotated[float, Range(1)] = 1.0
    """Mean steps a sampled W̄ direction is held in the Monte Carlo (1: i.i.d., the paper's sampling)."""
    initial_set: str = "s_ctrl"
    """Initial constraint x̂ ∈ x̄_0 ⊕ S_init: "s_ctrl" (the paper's [0 I]S, Z = [I I]S) or "z_minus_s_est"."""
    input_tightening: str = "samples"
    """[0 K]S of Ū = U ⊖ [0 K]S: "samples" (box of K ξ_ctrl over the Monte Carlo) or "box" (K times the box S_init)."""
    vel_max_ms: Annotated[tuple[float, ...], Range(0, ends="(]", n=3)] = (4.5, 4.5, 2.0)
    """Velocity limits |v| (m/s)."""
    tilt_max_rad: Annotated[float, Range(0, 1.5, "()")] = 0.7
    """Tilt limits |roll|, |pitch| of X and U (rad)."""
    mc_trajectories: Annotated[int, Range(10)] = 5000
    """Monte-Carlo trajectories of the error dynamics ξ."""
    mc_steps: Annotated[int, Range(10)] = 100
    """Steps per Monte-Carlo trajectory."""
    seed: Annotated[int, Range(0)] = 0
    """Seed of the Monte Carlo."""

    def __post_init__(self):
        if self.initial_set not in ("s_ctrl", "z_minus_s_est"):
            raise ValueError(f'initial_set must be "s_ctrl" or "z_minus_s_est", got {self.initial_set!r}')
        if self.input_tightening not in ("samples", "box"):
            raise ValueError(f'input_tightening must be "samples" or "box", got {self.input_tightening!r}')
        if any(lo >= hi for lo, hi in zip(self.flight_lo_m, self.flight_hi_m)):
            raise ValueError(f"flight_lo_m must be below flight_hi_m on every axis, got "
                             f"{list(self.flight_lo_m)} and {list(self.flight_hi_m)}")


def run(ctx: Context, params: Params) -> None:
    from dataclasses import asdict

    from tubenerf_flow.control.errors import ControlError
    from tubenerf_flow.control.tube import TubeConfig, design_tube
    from tubenerf_flow.flow import StageError

    p = asdict(params)
    cfg = TubeConfig(tilt_cmd_max_rad=params.tilt_max_rad, **p)
    try:
        design = design_tube(cfg)
    except ControlError as e:
        raise StageError(f"tube: {e}") from None
    ctx.write_json("tube.json", design.to_json())
    ctx.metrics["tube_halfwidth"] = [round(float(v), 4) for v in design.z.half_width]
    ctx.metrics["mc_trajectories"] = params.mc_trajectories
    ctx.metrics["u_bar_halfwidth"] = [round(float(v), 4) for v in design.u_bar.half_width]


def view(rec, art) -> list:
    """The tube cross-section Z (half-widths per state) and the tightened input box Ū."""
    import rerun as rr
    import rerun.blueprint as rrb

    rec.log("tube/z_halfwidth", rr.BarChart(art.metrics["tube_halfwidth"]), static=True)
    rec.log("tube/u_bar_halfwidth", rr.BarChart(art.metrics["u_bar_halfwidth"]), static=True)
    return [rrb.BarChartView(origin="tube/z_halfwidth", name="Z half-widths [p, v, roll, pitch]"),
            rrb.BarChartView(origin="tube/u_bar_halfwidth", name="Ū half-widths")]
