"""Output-feedback RTMPC for trajectory tracking (eq. ofrtmpc) and its ancillary controller.

At every step t the QP

    min_{X̄, Ū}  ‖x̄_N − x^des_N‖²_P + Σ_{i<N} ‖x̄_i − x^des_i‖²_Q + ‖ū_i‖²_R
    s.t.        x̄_{i+1} = A x̄_i + B ū_i,   x̄_i ∈ X̄,  ū_i ∈ Ū,  x̄_N ∈ X̄_N,
                x̂_t ∈ x̄_0 ⊕ S_init  ⇔   x̂_t − S_init.hi ≤ x̄_0 ≤ x̂_t − S_init.lo

is solved and the input is u_t = ū*_0 + K (x̂_t − x̄*_0), saturated to U (eq. ancillary_controller).

:class:`RTMPC` builds the sparse OSQP matrices once; a step only writes the linear cost q (the
reference window) and the bounds of the initial-state rows, then warm-starts OSQP.
:class:`CvxpyRTMPC` states the same problem in CVXPY, rebuilt every step or with DPP
parameters, and serves as the reference oracle and the timing baseline.

Decision vector z = [x̄_0, …, x̄_N, ū_0, …, ū_{N−1}] (8 (N+1) + 3 N), constraint rows:
dynamics (8 N, equalities), state boxes (8 (N+1)), input boxes (3 N), initial tube (8).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import osqp
import scipy.sparse as sp

from tubenerf_flow.control.errors import InfeasibleMPCError
from tubenerf_flow.control.sets import Box
from tubenerf_flow.control.tube import TubeDesign
from tubenerf_flow.frames import INPUT_NAMES, NU, NX, STATE_NAMES

_UNITS = ("m", "m", "m", "m/s", "m/s", "m/s", "rad", "rad")
_INPUT_UNITS = ("rad", "rad", "m/s²")


@dataclass(frozen=True)
class MPCConfig:
    """Horizon and OSQP settings of the RTMPC."""

    horizon: int = 30
    """N: prediction steps (the paper's 30 at Ts = 0.1 s, i.e. 3 s)."""
    eps_abs: float = 1e-6
    """OSQP absolute tolerance (1e-6 keeps ū*_0 within ~2e-5 absolute of the CVXPY/Clarabel oracle)."""
    eps_rel: float = 1e-6
    """OSQP relative tolerance."""
    max_iter: int = 4000
    """OSQP iteration cap; reaching it raises :class:`InfeasibleMPCError`."""
    polish: bool = False
    """Refine the ADMM solution on the active set: exact to ~1e-6, but costs a KKT factorization (~0.17 ms here)."""
    warm_start: bool = True
    """Start OSQP from the previous step's solution."""
    shift_warm_start: bool = False
    """Shift the previous primal and dual solution one step before warm-starting (else reuse as is)."""
    rho: float = 10.0
    """OSQP initial ADMM step size rho (10 took ~35 % fewer iterations than OSQP's 0.1 on T1)."""
    adaptive_rho: bool = True
    """Let OSQP adapt rho (each change refactors the KKT matrix)."""
    adaptive_rho_interval: int = 25
    """OSQP rho update period (iterations); a fixed period keeps timings reproducible."""
    check_termination: int = 5
    """Check the OSQP stopping criteria every this many iterations."""

    def __post_init__(self) -> None:
        if self.horizon < 1:
            raise ValueError(f"MPCConfig.horizon must be >= 1, got {self.horizon!r}")
        for name in ("eps_abs", "eps_rel"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ValueError(f"MPCConfig.{name} must be in (0, 1), got {getattr(self, name)!r}")
        if self.max_iter < 10:
            raise ValueError(f"MPCConfig.max_iter must be >= 10, got {self.max_iter!r}")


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
    """eq. ofrtmpc solved by OSQP on matrices built once; per step only q, l, u change."""

    def __init__(self, design: TubeDesign, config: MPCConfig = MPCConfig()):
        self.design, self.config = design, config
        n = config.horizon
        self.n = n
        self.nz = NX * (n + 1) + NU * n
        self._iu = NX * (n + 1)  # offset of ū_0 in z
        h, a_mat, self._l, self._u = _qp_matrices(design, n)
        self._rows = _RowLayout(n)
        self._q = np.zeros(self.nz)
        self._solver = osqp.OSQP()
        self._solver.setup(
            h, self._q, a_mat, self._l, self._u,
            eps_abs=config.eps_abs, eps_rel=config.eps_rel, max_iter=config.max_iter,
            polishing=config.polish, warm_starting=config.warm_start, verbose=False,
            rho=config.rho, adaptive_rho=config.adaptive_rho, adaptive_rho_interval=config.adaptive_rho_interval,
            check_termination=config.check_termination,
        )
        self._qstack = np.stack([design.q] * n + [design.p])  # (N+1, 8, 8)
        self._z_prev: np.ndarray | None = None
        self._y_prev: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the warm start (call at the start of an episode and after a failure)."""
        self._z_prev = None
        self._y_prev = None
        self._solver.warm_start(x=np.zeros(self.nz), y=np.zeros(self._rows.total))

    def solve(self, x_hat: np.ndarray, x_des: np.ndarray, step: int = 0) -> MPCSolution:
        """Solve eq. ofrtmpc for estimate x̂_t (8,) and reference window x_des (N+1, 8).

        Raises :class:`InfeasibleMPCError` naming ``step`` and the binding constraint when OSQP
        reports infeasibility or does not converge; never returns NaN. OSQP's "solved
        inaccurate" (tolerances met only loosely, before max_iter) is accepted.
        """
        x_des = _as_horizon(x_des, self.n)
        x_hat = np.asarray(x_hat, dtype=float)
        t0 = time.perf_counter()
        # linear cost: ½ zᵀ H z + qᵀ z with H = 2 blkdiag(Q…, P, R…), q_i = −2 Q_i x^des_i
        self._q[: self._iu] = -2.0 * np.einsum("kij,kj->ki", self._qstack, x_des).ravel()
        r0 = self._rows.init
        self._l[r0 : r0 + NX] = x_hat - self.design.s_init.hi
        self._u[r0 : r0 + NX] = x_hat - self.design.s_init.lo
        self._solver.update(q=self._q, l=self._l, u=self._u)
        if self.config.warm_start and self.config.shift_warm_start and self._z_prev is not None:
            self._solver.warm_start(x=self._z_prev, y=self._y_prev)
        res = self._solver.solve(raise_error=False)
        solve_ms = 1e3 * (time.perf_counter() - t0)
        if res.info.status_val not in (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE) or not np.all(
            np.isfinite(res.x)
        ):
            self.reset()
            raise diagnose_infeasibility(self.design, self.n, x_hat, step, res.info.status, getattr(res, "prim_inf_cert", None))
        z = res.x
        if self.config.shift_warm_start:
            n = self.n
            self._z_prev = _shift_blocks(z, [(n + 1, NX), (n, NU)])
            self._y_prev = _shift_blocks(res.y, [(n, NX), (n + 1, NX), (n, NU), (1, NX)])
        x_bar = z[: self._iu].reshape(self.n + 1, NX)
        u_bar = z[self._iu :].reshape(self.n, NU)
        return MPCSolution(x_bar=x_bar.copy(), u_bar=u_bar.copy(), solve_ms=solve_ms, iterations=int(res.info.iter))


@dataclass(frozen=True)
class _RowLayout:
    """Row offsets of the constraint blocks."""

    n: int

    @property
    def state(self) -> int:
        return NX * self.n

    @property
    def inp(self) -> int:
        return NX * self.n + NX * (self.n + 1)

    @property
    def init(self) -> int:
        return self.inp + NU * self.n

    @property
    def total(self) -> int:
        return self.init + NX


def _qp_matrices(design: TubeDesign, n: int) -> tuple[sp.csc_matrix, sp.csc_matrix, np.ndarray, np.ndarray]:
    """(H (nz, nz), A (m, nz), l (m,), u (m,)) of the QP; the initial-tube rows are left open."""
    h = 2.0 * sp.block_diag([design.q] * n + [design.p] + [design.r] * n, format="csc")
    # dynamics −A x̄_i + x̄_{i+1} − B ū_i = 0
    ax = sp.kron(sp.eye(n + 1), -sp.eye(NX)) + sp.kron(sp.eye(n + 1, k=-1), design.a)
    ax = -ax[NX:, :]  # rows i = 0..N−1: x̄_{i+1} − A x̄_i
    bu = sp.kron(sp.eye(n), -design.b)
    a_dyn = sp.hstack([ax, bu])
    nz = NX * (n + 1) + NU * n
    a_box = sp.eye(nz)
    a_init = sp.hstack([sp.eye(NX), sp.csc_matrix((NX, nz - NX))])
    a_mat = sp.vstack([a_dyn, a_box, a_init], format="csc")
    lo = np.concatenate(
        [np.zeros(NX * n), np.tile(design.x_bar.lo, n), design.x_bar_n.lo, np.tile(design.u_bar.lo, n), np.full(NX, -np.inf)]
    )
    hi = np.concatenate(
        [np.zeros(NX * n), np.tile(design.x_bar.hi, n), design.x_bar_n.hi, np.tile(design.u_bar.hi, n), np.full(NX, np.inf)]
    )
    return h, a_mat, lo, hi


def _shift_blocks(v: np.ndarray, sizes: list[tuple[int, int]]) -> np.ndarray:
    """Shift each (count, width) block of v one step earlier, repeating its last entry."""
    out, k = [], 0
    for count, width in sizes:
        b = v[k : k + count * width].reshape(count, width)
        out.append(np.vstack([b[1:], b[-1:]]).ravel() if count > 1 else b.ravel())
        k += count * width
    return np.concatenate(out)


def diagnose_infeasibility(
    design: TubeDesign, n: int, x_hat: np.ndarray, step: int, status: str, cert: np.ndarray | None
) -> InfeasibleMPCError:
    """Name the constraint that makes eq. ofrtmpc infeasible at ``step``.

    First the initial-tube constraint is checked component-wise: x̂_t must lie in
    X̄ ⊕ S_init. Otherwise the OSQP primal-infeasibility certificate y is read: the state or
    input bounds with the two largest |y| are reported as binding.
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
    if cert is not None and np.all(np.isfinite(cert)) and np.any(cert != 0):
        binding = _binding_from_certificate(np.abs(np.asarray(cert)), rows)
    elif status not in ("primal infeasible", "primal infeasible inaccurate"):
        return InfeasibleMPCError(
            step,
            binding,
            f"step {step}: OSQP did not solve the RTMPC QP ({binding}); raise MPCConfig.max_iter or check the "
            "reference for NaN or huge values",
        )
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
    initial-tube component; dynamics rows are in every certificate and are not named.
    """
    n = rows.n
    state = y[rows.state : rows.inp].reshape(n + 1, NX)
    inp = y[rows.inp : rows.init].reshape(n, NU)
    init = y[rows.init : rows.total]
    groups: list[tuple[float, str]] = []
    for c in range(NX):
        groups.append((float(init[c]), f"x̂ ∈ x̄_0 ⊕ S_init ({STATE_NAMES[c]})"))
        if state[:, c].any():
            i = int(np.argmax(state[:, c]))
            groups.append((float(state[:, c].sum()), f"x̄_i {STATE_NAMES[c]} ∈ X̄ ({_UNITS[c]}, mostly i={i})"))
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
    reference window, so CVXPY caches its canonicalization.
    """

    def __init__(self, design: TubeDesign, horizon: int = 30, parametric: bool = True, solver: str = "CLARABEL",
                 solver_options: dict | None = None):
        self.design, self.n, self.parametric = design, horizon, parametric
        self.solver, self.solver_options = solver, dict(solver_options or {})
        if parametric:
            self._x_hat = cp.Parameter(NX)
            self._x_des = cp.Parameter((horizon + 1, NX))
            self._prob, self._xs, self._us = self._build(self._x_hat, self._x_des)

    def _build(self, x_hat, x_des) -> tuple[cp.Problem, cp.Variable, cp.Variable]:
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

    def solve(self, x_hat: np.ndarray, x_des: np.ndarray, step: int = 0) -> MPCSolution:
        """Same contract as :meth:`RTMPC.solve`."""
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
