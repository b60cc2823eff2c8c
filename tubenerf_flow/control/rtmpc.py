"""Output-feedback RTMPC for trajectory tracking (eq. ofrtmpc) and its ancillary controller.

At every step t the QP

    min_{X̄, Ū}  ‖x̄_N − x^des_N‖²_P + Σ_{i<N} ‖x̄_i − x^des_i‖²_Q + ‖ū_i‖²_R
    s.t.        x̄_{i+1} = A x̄_i + B ū_i,   x̄_i ∈ X̄,  ū_i ∈ Ū,  x̄_N ∈ X̄_N,
                x̂_t ∈ x̄_0 ⊕ S_init  ⇔   x̂_t − S_init.hi ≤ x̄_0 ≤ x̂_t − S_init.lo

is solved and the input is u_t = ū*_0 + K (x̂_t − x̄*_0), saturated to U (eq. ancillary_controller).

:class:`RTMPC` builds the sparse OSQP matrices once; a step only writes the linear cost q (the
reference window) and the bounds of x̄_0, then warm-starts OSQP from its previous iterates.
:class:`CvxpyRTMPC` states the same problem in CVXPY, rebuilt every step or with DPP
parameters, and serves as the reference oracle and the timing baseline.

Decision vector z = [x̄_0, …, x̄_N, ū_0, …, ū_{N−1}] (8 (N+1) + 3 N), constraint rows:
dynamics (8 N, equalities), state boxes (8 (N+1)), input boxes (3 N). The initial tube and
x̄_0 ∈ X̄ are both boxes on x̄_0, so they share the first 8 state rows:
max(X̄.lo, x̂ − S_init.hi) ≤ x̄_0 ≤ min(X̄.hi, x̂ − S_init.lo).

Solver settings (OSQP's own warm start, alpha 1.45, rho 1, a termination check every 5
iterations, no polishing) were chosen by replaying recorded closed-loop steps against the
CVXPY/Clarabel oracle: ``benchmarks/NOTES.md`` has the figures.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import osqp
import scipy.sparse as sp

from tubenerf_flow.control.errors import InfeasibleMPCError
from tubenerf_flow.control.sets import Box
from tubenerf_flow.control.tube import TubeDesign
from tubenerf_flow.frames import INPUT_NAMES, NU, NX, STATE_NAMES
from tubenerf_flow.timing import HORIZON

if TYPE_CHECKING:  # CVXPY is imported by the oracle alone: 1.2 s of every process that flies the expert
    import cvxpy as cp

_UNITS = ("m", "m", "m", "m/s", "m/s", "m/s", "rad", "rad")
_INPUT_UNITS = ("rad", "rad", "m/s²")


@dataclass(frozen=True)
class MPCConfig:
    """Horizon and OSQP settings of the RTMPC."""

    horizon: int = HORIZON
    """N: prediction steps (the paper's 30 at Ts = 0.1 s, i.e. 3 s)."""
    eps_abs: float = 1e-6
    """OSQP absolute tolerance."""
    eps_rel: float = 1e-5
    """OSQP relative tolerance (with eps_abs 1e-6: ū*_0 within 4e-4 relative of the CVXPY/Clarabel
    oracle on 900 recorded steps, 15 iterations; 1e-5 for both: 1.0e-3, too close; 3e-6: 2e-4, 19)."""
    max_iter: int = 4000
    """OSQP iteration cap; a solve that reaches it is retried once from a cold start with 10× the
    cap, then raises :class:`InfeasibleMPCError`."""
    polish: bool = False
    """Refine the ADMM solution on the active set: exact to ~1e-9, but costs a KKT factorization (~0.18 ms here)."""
    warm_start: bool = True
    """Start OSQP from its previous iterates (primal x, z and dual y of the last step)."""
    alpha: float = 1.45
    """OSQP's ADMM relaxation parameter in (0, 2) (OSQP's default 1.6 needs 15 iterations here, 1.45 needs 10)."""
    rho: float = 1.0
    """OSQP initial ADMM step size rho (with alpha 1.45: ~10 iterations, at most 20, without any update)."""
    adaptive_rho: bool = True
    """Let OSQP adapt rho (each change refactors the KKT matrix; at ≤ 20 iterations a solve never reaches
    the 25-iteration update period)."""
    adaptive_rho_interval: int = 25
    """OSQP rho update period (iterations); a fixed period keeps timings reproducible."""
    check_termination: int = 5
    """Check the OSQP stopping criteria every this many iterations: a check costs ~14 µs, more than an
    iteration (9 µs); with alpha 1.45 and rho 1, 5 stops at 10 iterations, within 2.4e-4 of the oracle
    (at alpha 1.6: 3 gave 0.23 ms a solve, 4 and 6 0.22 ms, 5 0.21 ms)."""

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"MPCConfig.horizon must be >= 1, got {self.horizon!r}")
        for name in ("eps_abs", "eps_rel"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ValueError(f"MPCConfig.{name} must be in (0, 1), got {getattr(self, name)!r}")
        if self.max_iter < 10:
            raise ValueError(f"MPCConfig.max_iter must be >= 10, got {self.max_iter!r}")
        if not 0.0 < self.alpha < 2.0:
            raise ValueError(f"MPCConfig.alpha must be in (0, 2), got {self.alpha!r}")
        if not (np.isfinite(self.rho) and self.rho > 0):
            raise ValueError(f"MPCConfig.rho must be positive, got {self.rho!r}")


@dataclass(frozen=True)
class MPCSolution:
    """One solve of eq. ofrtmpc."""

    x_bar: np.ndarray
    """X̄*_t, (N+1, 8) safe reference states."""
    u_bar: np.ndarray
    """Ū*_t, (N, 3) safe reference inputs."""
    solve_ms: float
    """Wall time of the solver call (ms): update + solve for OSQP, problem build + solve for CVXPY."""
    iterations: int
    """Solver iterations (0 where the solver does not report them)."""


def _as_horizon(x_des: np.ndarray, n: int) -> np.ndarray:
    x_des = np.asarray(x_des, dtype=float)
    if x_des.shape != (n + 1, NX):
        raise ValueError(f"x_des must be (N+1, 8) = ({n + 1}, {NX}), got {x_des.shape}")
    return x_des


def ancillary(design: TubeDesign, u_bar0: np.ndarray, x_bar0: np.ndarray, x_hat: np.ndarray) -> np.ndarray:
    """u = ū*_0 + K (x̂ − x̄*_0), saturated to U (eq. ancillary_controller).

    Broadcasts: u_bar0 (..., 3), x_bar0 (..., 8), x_hat (..., 8) → (..., 3). This is also eq.
    tubempc_feedback_policy for states x⁺ sampled in x̄* ⊕ Z during data augmentation.
    """
    u = np.asarray(u_bar0) + (np.asarray(x_hat) - np.asarray(x_bar0)) @ design.k.T
    return saturate(design.u, u)


def saturate(u_box: Box, u: np.ndarray) -> np.ndarray:
    """Clip actions u (..., 3), e.g. a batch (B, 3), to the input box U."""
    return u_box.clip(np.asarray(u, dtype=float))


class RTMPC:
    """eq. ofrtmpc solved by OSQP on matrices built once; per step only q and the x̄_0 bounds change."""

    def __init__(self, design: TubeDesign, config: MPCConfig = MPCConfig()):
        self.design, self.config = design, config
        n = config.horizon
        self.n = n
        self.nz = NX * (n + 1) + NU * n
        self._iu = NX * (n + 1)  # offset of ū_0 in z
        h, a_mat, self._l, self._u = _qp_matrices(design, n)
        self._rows = _RowLayout(n)
        self._q = np.zeros(self.nz)
        self._q_diag2 = -2.0 * np.diag(design.q)  # (8,): q_i = −2 Q x^des_i when Q is diagonal
        self._q_is_diag = bool(np.count_nonzero(design.q - np.diag(np.diag(design.q))) == 0)
        self._solver = osqp.OSQP()
        self._solver.setup(
            h, self._q, a_mat, self._l, self._u,
            eps_abs=config.eps_abs, eps_rel=config.eps_rel, max_iter=config.max_iter,
            polishing=config.polish, warm_starting=config.warm_start, verbose=False,
            rho=config.rho, alpha=config.alpha, adaptive_rho=config.adaptive_rho,
            adaptive_rho_interval=config.adaptive_rho_interval,
            check_termination=config.check_termination,
        )
        # osqp 1.x keeps the compiled solver in ``_solver``; calling it directly skips the wrapper's
        # per-call copies (35 µs a step). Fall back to the public API where it is absent.
        ext = getattr(self._solver, "_solver", None)
        self._ext = ext if all(hasattr(ext, a) for a in ("update_data_vec", "solve", "info", "solution")) else None
        self._p2 = -2.0 * design.p
        # views into q, l, u that a step writes in place
        self._q_states = self._q[: NX * n].reshape(n, NX)
        self._q_terminal = self._q[NX * n : self._iu]
        r0 = self._rows.state
        self._l0, self._u0 = self._l[r0 : r0 + NX], self._u[r0 : r0 + NX]

    def reset(self) -> None:
        """Forget the warm start (call at the start of an episode and after a failure)."""
        self._solver.warm_start(x=np.zeros(self.nz), y=np.zeros(self._rows.total))

    def _write_data(self, x_hat: np.ndarray, x_des: np.ndarray) -> bool:
        """Write q and the x̄_0 bounds; False when x̂ lies outside X̄ ⊕ S_init (no x̄_0 exists)."""
        n, d = self.n, self.design
        # linear cost: ½ zᵀ H z + qᵀ z with H = 2 blkdiag(Q…, P, R…), q_i = −2 Q_i x^des_i
        if self._q_is_diag:
            np.multiply(x_des[:n], self._q_diag2, out=self._q_states)
        else:
            np.matmul(x_des[:n], -2.0 * d.q.T, out=self._q_states)
        np.matmul(self._p2, x_des[n], out=self._q_terminal)
        lo0, hi0 = self._l0, self._u0
        np.subtract(x_hat, d.s_init.hi, out=lo0)
        np.maximum(lo0, d.x_bar.lo, out=lo0)
        np.subtract(x_hat, d.s_init.lo, out=hi0)
        np.minimum(hi0, d.x_bar.hi, out=hi0)
        if np.any(lo0 > hi0 + 1e-9):
            return False
        np.minimum(lo0, hi0, out=lo0)  # x̂ on a face of X̄ ⊕ S_init: rounding may cross
        return True

    def _solve_once(self) -> tuple[int, str, int, np.ndarray, np.ndarray]:
        """(status_val, status, iterations, x, y) of one OSQP solve on the current data."""
        if self._ext is not None:
            self._ext.update_data_vec(q=self._q, l=self._l, u=self._u)
            self._ext.solve()
            info, sol = self._ext.info, self._ext.solution
            return info.status_val, info.status, info.iter, sol.x, sol.y
        self._solver.update(q=self._q, l=self._l, u=self._u)
        res = self._solver.solve(raise_error=False)
        return res.info.status_val, res.info.status, res.info.iter, res.x, res.y

    def solve(self, x_hat: np.ndarray, x_des: np.ndarray, step: int = 0) -> MPCSolution:
        """Solve eq. ofrtmpc for estimate x̂_t (8,) and reference window x_des (N+1, 8).

        Raises :class:`InfeasibleMPCError` naming ``step`` and the binding constraint when x̂ lies
        outside X̄ ⊕ S_init, when OSQP reports infeasibility, or when it does not converge even
        after one cold restart with 10× ``max_iter``; never returns NaN. OSQP's "solved
        inaccurate" (tolerances met only loosely, before max_iter) is accepted.
        """
        x_des = _as_horizon(x_des, self.n)
        x_hat = np.asarray(x_hat, dtype=float)
        t0 = time.perf_counter()
        if not self._write_data(x_hat, x_des):
            self.reset()
            raise diagnose_infeasibility(self.design, self.n, x_hat, step, "x̂ outside X̄ ⊕ S_init", None)
        status_val, status, iters, z, y = self._solve_once()
        if not _solved(status_val, z):  # a cold start with more iterations before giving up
            self.reset()
            self._solver.update_settings(max_iter=10 * self.config.max_iter)
            status_val, status, more, z, y = self._solve_once()
            self._solver.update_settings(max_iter=self.config.max_iter)
            iters += more
        solve_ms = 1e3 * (time.perf_counter() - t0)
        if not _solved(status_val, z):
            self.reset()
            primal_infeasible = status_val in (osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE,
                                               osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE)
            raise diagnose_infeasibility(self.design, self.n, x_hat, step, status, y if primal_infeasible else None,
                                         primal_infeasible=primal_infeasible)
        x_bar = z[: self._iu].reshape(self.n + 1, NX)
        u_bar = z[self._iu :].reshape(self.n, NU)
        return MPCSolution(x_bar=x_bar.copy(), u_bar=u_bar.copy(), solve_ms=solve_ms, iterations=int(iters))


def _solved(status_val: int, z: np.ndarray) -> bool:
    return status_val in (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE) and bool(
        np.all(np.isfinite(z)))


@dataclass(frozen=True)
class _RowLayout:
    """Row offsets of the constraint blocks: dynamics, state boxes (x̄_0's rows carry the
    initial tube), input boxes."""

    n: int

    @property
    def state(self) -> int:
        return NX * self.n

    @property
    def inp(self) -> int:
        return NX * self.n + NX * (self.n + 1)

    @property
    def total(self) -> int:
        return self.inp + NU * self.n


def _qp_matrices(design: TubeDesign, n: int) -> tuple[sp.csc_matrix, sp.csc_matrix, np.ndarray, np.ndarray]:
    """(H (nz, nz), A (m, nz), l (m,), u (m,)) of the QP; x̄_0's rows hold X̄ until a step writes the initial tube."""
    h = 2.0 * sp.block_diag([design.q] * n + [design.p] + [design.r] * n, format="csc")
    # dynamics −A x̄_i + x̄_{i+1} − B ū_i = 0
    ax = sp.kron(sp.eye(n + 1), -sp.eye(NX)) + sp.kron(sp.eye(n + 1, k=-1), design.a)
    ax = -ax[NX:, :]  # rows i = 0..N−1: x̄_{i+1} − A x̄_i
    bu = sp.kron(sp.eye(n), -design.b)
    a_dyn = sp.hstack([ax, bu])
    nz = NX * (n + 1) + NU * n
    a_mat = sp.vstack([a_dyn, sp.eye(nz)], format="csc")
    lo = np.concatenate([np.zeros(NX * n), np.tile(design.x_bar.lo, n), design.x_bar_n.lo, np.tile(design.u_bar.lo, n)])
    hi = np.concatenate([np.zeros(NX * n), np.tile(design.x_bar.hi, n), design.x_bar_n.hi, np.tile(design.u_bar.hi, n)])
    return h, a_mat, lo, hi


def diagnose_infeasibility(
    design: TubeDesign, n: int, x_hat: np.ndarray, step: int, status: str, cert: np.ndarray | None,
    primal_infeasible: bool = True,
) -> InfeasibleMPCError:
    """Name the constraint that makes eq. ofrtmpc infeasible at ``step``.

    First the initial-tube constraint is checked component-wise: x̂_t must lie in
    X̄ ⊕ S_init. Otherwise, for a solver that proved infeasibility (``primal_infeasible``), the
    primal-infeasibility certificate y is read: the state or input bounds with the two largest |y|
    are reported as binding; a solver that merely stopped (iteration cap) is reported as such.
    """
    lo = design.x_bar.lo + design.s_init.lo
    hi = design.x_bar.hi + design.s_init.hi
    for i in range(NX):
        name, unit = STATE_NAMES[i], _UNITS[i]
        if x_hat[i] > hi[i] or x_hat[i] < lo[i]:
            side, bound = ("≤", hi[i]) if x_hat[i] > hi[i] else ("≥", lo[i])
            return InfeasibleMPCError(
                step,
                f"x̂ {name}",
                f"step {step}: x̂ {name}={x_hat[i]:.3f} {unit} is outside X̄ ⊕ S_init ({name} {side} {bound:.3f} {unit}); "
                "the start state, the reference or a disturbance beyond W̄ put the vehicle outside the flight space the "
                "tube covers — move the trajectory away from that bound, widen X, or design the tube for a larger W̄",
            )
    rows = _RowLayout(n)
    binding = f"solver status '{status}'"
    if not primal_infeasible:
        return InfeasibleMPCError(
            step,
            binding,
            f"step {step}: OSQP did not solve the RTMPC QP ({binding}, also after a cold restart); raise "
            "MPCConfig.max_iter or check the reference for NaN or huge values",
        )
    if cert is not None and np.all(np.isfinite(cert)) and np.any(cert != 0):
        binding = _binding_from_certificate(np.abs(np.asarray(cert)), rows)
    return InfeasibleMPCError(
        step,
        binding,
        f"step {step}: the RTMPC QP is infeasible although x̂ lies in X̄ ⊕ S_init; the binding constraint is {binding} — "
        "the nominal trajectory cannot be kept in X̄ with inputs in Ū from this estimate: slow the reference down "
        "near the boundary, or widen X or U",
    )


def _binding_from_certificate(y: np.ndarray, rows: _RowLayout) -> str:
    """Name the (at most two) constraint groups with the largest certificate weight.

    Groups are one per state or input component (summed over the horizon) and one per
    component of x̄_0, whose rows carry both X̄ and the initial tube x̂ ∈ x̄_0 ⊕ S_init;
    dynamics rows are in every certificate and are not named.
    """
    n = rows.n
    state = y[rows.state : rows.inp].reshape(n + 1, NX)
    inp = y[rows.inp : rows.total].reshape(n, NU)
    groups: list[tuple[float, str]] = []
    for c in range(NX):
        groups.append((float(state[0, c]), f"x̂ ∈ x̄_0 ⊕ S_init, x̄_0 ∈ X̄ ({STATE_NAMES[c]})"))
        if state[1:, c].any():
            i = 1 + int(np.argmax(state[1:, c]))
            groups.append((float(state[1:, c].sum()), f"x̄_i {STATE_NAMES[c]} ∈ X̄ ({_UNITS[c]}, mostly i={i})"))
    for c in range(NU):
        if inp[:, c].any():
            i = int(np.argmax(inp[:, c]))
            groups.append((float(inp[:, c].sum()), f"ū_i {INPUT_NAMES[c]} ∈ Ū ({_INPUT_UNITS[c]}, mostly i={i})"))
    groups.sort(key=lambda g: -g[0])
    top = [name for weight, name in groups[:2] if weight > 1e-3 * groups[0][0]]
    return " and ".join(top)


class CvxpyRTMPC:
    """eq. ofrtmpc in CVXPY: the reference oracle and the timing baseline.

    ``parametric=False`` rebuilds the problem from constants every step (what a first
    implementation does); ``parametric=True`` builds it once with DPP Parameters for x̂ and the
    reference window, so CVXPY caches its canonicalization. ``per_step=True`` states the cost and
    the constraints one horizon step at a time, as eq. ofrtmpc is written (and as the CVXPY MPC
    examples of OSQP and CVXPY do), instead of as whole-horizon matrix expressions; it is the
    same QP, and CVXPY takes ~9× longer to canonicalize it.
    """

    def __init__(self, design: TubeDesign, horizon: int = HORIZON, parametric: bool = True, solver: str = "CLARABEL",
                 solver_options: dict | None = None, per_step: bool = False):
        self.design, self.n, self.parametric, self.per_step = design, horizon, parametric, per_step
        self.solver, self.solver_options = solver, dict(solver_options or {})
        if parametric:
            import cvxpy as cp

            self._x_hat = cp.Parameter(NX)
            self._x_des = cp.Parameter((horizon + 1, NX))
            self._prob, self._xs, self._us = self._build(self._x_hat, self._x_des)

    def _build(self, x_hat, x_des) -> tuple[cp.Problem, cp.Variable, cp.Variable]:
        import cvxpy as cp

        if self.per_step:
            return self._build_per_step(x_hat, x_des)
        d, n = self.design, self.n
        xs, us = cp.Variable((n + 1, NX)), cp.Variable((n, NU))
        q_half = np.linalg.cholesky(d.q).T
        p_half = np.linalg.cholesky(d.p).T
        r_half = np.linalg.cholesky(d.r).T
        cost = cp.sum_squares((xs[:n] - x_des[:n]) @ q_half.T) + cp.sum_squares(us @ r_half.T)
        cost += cp.sum_squares(p_half @ (xs[n] - x_des[n]))
        cons = [
            xs[1:] == xs[:n] @ d.a.T + us @ d.b.T,
            xs[:n] >= d.x_bar.lo, xs[:n] <= d.x_bar.hi,
            xs[n] >= d.x_bar_n.lo, xs[n] <= d.x_bar_n.hi,
            us >= d.u_bar.lo, us <= d.u_bar.hi,
            xs[0] >= x_hat - d.s_init.hi, xs[0] <= x_hat - d.s_init.lo,
        ]
        return cp.Problem(cp.Minimize(cost), cons), xs, us

    def _build_per_step(self, x_hat, x_des) -> tuple[cp.Problem, cp.Variable, cp.Variable]:
        import cvxpy as cp

        d, n = self.design, self.n
        xs, us = cp.Variable((n + 1, NX)), cp.Variable((n, NU))
        cost = cp.quad_form(xs[n] - x_des[n], d.p)
        cons = [xs[0] >= x_hat - d.s_init.hi, xs[0] <= x_hat - d.s_init.lo,
                xs[n] >= d.x_bar_n.lo, xs[n] <= d.x_bar_n.hi]
        for i in range(n):
            cost += cp.quad_form(xs[i] - x_des[i], d.q) + cp.quad_form(us[i], d.r)
            cons += [xs[i + 1] == d.a @ xs[i] + d.b @ us[i], xs[i] >= d.x_bar.lo, xs[i] <= d.x_bar.hi,
                     us[i] >= d.u_bar.lo, us[i] <= d.u_bar.hi]
        return cp.Problem(cp.Minimize(cost), cons), xs, us

    def solve(self, x_hat: np.ndarray, x_des: np.ndarray, step: int = 0) -> MPCSolution:
        """Same contract as :meth:`RTMPC.solve`."""
        import cvxpy as cp

        x_des = _as_horizon(x_des, self.n)
        x_hat = np.asarray(x_hat, dtype=float)
        t0 = time.perf_counter()
        if self.parametric:
            self._x_hat.value, self._x_des.value = x_hat, x_des
            prob, xs, us = self._prob, self._xs, self._us
        else:
            prob, xs, us = self._build(x_hat, x_des)
        prob.solve(solver=self.solver, canon_backend=cp.SCIPY_CANON_BACKEND, **self.solver_options)
        solve_ms = 1e3 * (time.perf_counter() - t0)
        if prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or xs.value is None:
            raise diagnose_infeasibility(self.design, self.n, x_hat, step, str(prob.status), None)
        iters = int(prob.solver_stats.num_iters or 0) if prob.solver_stats is not None else 0
        return MPCSolution(x_bar=np.array(xs.value), u_bar=np.array(us.value), solve_ms=solve_ms, iterations=iters)
