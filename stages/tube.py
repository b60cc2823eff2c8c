"""The output-feedback tube: K, L, the error box S by Monte Carlo, Z, X̄ and Ū (paper Sec. IV-A)."""

from __future__ import annotations

from dataclasses import dataclass

from tubenerf_flow.flow import Context

VERSIONS = ("numpy", "scipy")


@dataclass(frozen=True)
class Params:
    w_bar_weight_frac: float = 0.2
    """W̄: disturbance force as a fraction of the weight used for the tube (paper: 20 %)."""
    v_3sigma: tuple[float, ...] = (0.6, 0.6, 0.4, 0.2, 0.2, 0.2, 0.05, 0.05)
    """V: 3σ sensing noise on [px, py, pz, vx, vy, vz, roll, pitch] (m, m/s, rad; paper Sec. V)."""
    q_diag: tuple[float, ...] = (4.0, 4.0, 8.0, 1.0, 1.0, 1.0, 5.0, 5.0)
    """Diagonal of the state weight Q (see control.tube.TubeConfig.q_diag for the trade-off)."""
    r_diag: tuple[float, ...] = (40.0, 40.0, 1.0)
    """Diagonal of the input weight R."""
    observer_pole_rad_s: float = 30.0
    """Continuous-time poles of A − LC (rad/s; paper: 30)."""
    flight_lo_m: tuple[float, ...] = (-6.2, -5.0, 0.3)
    """Lower corner of the flight space X (m); the world's scene keeps tall objects out of it."""
    flight_hi_m: tuple[float, ...] = (6.2, 5.0, 4.5)
    """Upper corner of the flight space X (m)."""
    w_hold_steps_mean: float = 1.0
    """Mean steps a sampled W̄ direction is held in the Monte Carlo (1: i.i.d., the paper's sampling)."""
    initial_set: str = "s_ctrl"
    """Initial constraint x̂ ∈ x̄_0 ⊕ S_init: "s_ctrl" (the paper's [0 I]S, Z = [I I]S) or "z_minus_s_est"."""
    input_tightening: str = "samples"
    """[0 K]S of Ū = U ⊖ [0 K]S: "samples" (box of K ξ_ctrl over the Monte Carlo) or "box" (K times the box S_init)."""
    vel_max_ms: tuple[float, ...] = (4.5, 4.5, 2.0)
    """Velocity limits |v| (m/s)."""
    tilt_max_rad: float = 0.7
    """Tilt limits |roll|, |pitch| of X and U (rad)."""
    mc_trajectories: int = 5000
    """Monte-Carlo trajectories of the error dynamics ξ."""
    mc_steps: int = 100
    """Steps per Monte-Carlo trajectory."""
    seed: int = 0
    """Seed of the Monte Carlo."""

    def __post_init__(self):
        if len(self.v_3sigma) != 8 or min(self.v_3sigma) < 0:
            raise ValueError(f"v_3sigma needs 8 non-negative values, got {list(self.v_3sigma)}")
        if len(self.q_diag) != 8 or len(self.r_diag) != 3:
            raise ValueError(f"q_diag needs 8 and r_diag 3 values, got {len(self.q_diag)} and {len(self.r_diag)}")
        if not 0 <= self.w_bar_weight_frac < 1:
            raise ValueError(f"w_bar_weight_frac must be in [0, 1), got {self.w_bar_weight_frac}")
        if self.initial_set not in ("s_ctrl", "z_minus_s_est"):
            raise ValueError(f'initial_set must be "s_ctrl" or "z_minus_s_est", got {self.initial_set!r}')
        if self.input_tightening not in ("samples", "box"):
            raise ValueError(f'input_tightening must be "samples" or "box", got {self.input_tightening!r}')
        if not self.w_hold_steps_mean >= 1:
            raise ValueError(f"w_hold_steps_mean must be >= 1, got {self.w_hold_steps_mean}")
        if self.mc_trajectories < 10 or self.mc_steps < 10:
            raise ValueError(f"mc_trajectories and mc_steps must be >= 10, got {self.mc_trajectories}, {self.mc_steps}")
        if min(self.q_diag) < 0 or min(self.r_diag) <= 0:
            raise ValueError(f"q_diag must be >= 0 and r_diag > 0, got {list(self.q_diag)} and {list(self.r_diag)}")
        if self.observer_pole_rad_s <= 0 or self.seed < 0:
            raise ValueError(f"observer_pole_rad_s > 0 and seed >= 0 required, got {self.observer_pole_rad_s}, {self.seed}")
        if len(self.flight_lo_m) != 3 or len(self.flight_hi_m) != 3 or any(
                lo >= hi for lo, hi in zip(self.flight_lo_m, self.flight_hi_m)):
            raise ValueError(f"flight_lo_m and flight_hi_m need 3 values each, lo < hi, got "
                             f"{list(self.flight_lo_m)} and {list(self.flight_hi_m)}")
        if len(self.vel_max_ms) != 3 or min(self.vel_max_ms) <= 0 or not 0 < self.tilt_max_rad < 1.5:
            raise ValueError(f"vel_max_ms needs 3 values > 0 and tilt_max_rad must be in (0, 1.5), got "
                             f"{list(self.vel_max_ms)} and {self.tilt_max_rad}")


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
