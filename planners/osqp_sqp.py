"""SQP for the navigation OCP: one QP of a fixed sparsity pattern per iteration.

Each iteration linearises the dynamics and DCBFs around the current iterate
(:meth:`NavProblem.linearise`), solves the QP slack-free (elastic only when the linearisation
is infeasible, see :meth:`OsqpSqpSolver.solve`) and line-searches an exact L1 merit, accepting
full steps near convergence. The QP step is a back end of :mod:`planners.qp_backends`
(:attr:`OsqpSqpSettings.qp_backend`): by default warm active-set steps from the previous
duals (:mod:`planners.active_set`: exact when they converge, on three in five QPs), and
DAQP on the condensed QP where they do not (OSQP, updated in place and polished, before
the replay table said otherwise). Default policy: iterate until the convergence test passes,
capped at ``max_iter`` (see :class:`OsqpSqpSettings` for why not one iteration per re-plan).

Why our own SQP and not a general NLP solver: the problem has one fixed structure, so a QP
factorisation plus a few value updates is far cheaper than IPOPT's barrier iterations with
CasADi's per-call overhead (see ``benchmarks/bench_mpc.py``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numba import njit

from torchref.exceptions import ConfigError

from .problem import NavProblem, rollout
from .qp_backends import QP_BACKENDS, QPInstance, QPSolution, make_backend

__all__ = ["OsqpSqpSettings", "OsqpSqpSolver", "SolveResult"]

ELASTIC_SLACK_TOL = 1e-3
"""A plan whose slack exceeds this (barrier units) makes the next solve start with the
elastic QP (ADMM's slack noise in an elastic QP is ~1e-5, measured)."""


@dataclass(frozen=True)
class OsqpSqpSettings:
    """Settings of the OSQP-based SQP."""

    max_iter: int = 10
    """SQP iteration cap for a warm-started solve with an unchanged goal (>= 1). The default
    policy is *converge or cap*: iterate until the convergence test passes. Measured on 20
    random scenes (2-core CPU, cost against a fresh IPOPT solve from the same state; table in
    docs/planners.md, "Iteration policy"): one iteration per re-plan (the former real-time
    iteration) is 0.42 ms at the median but its p95 plan costs 45 % more and 47 % of the
    default course's re-plans end at the cap; converging is 0.57 ms, cost ratio 1.000 median
    / 1.022 p95, none at the cap, since a converged warm start needs one or two QPs. The cap
    bounds the rare slow solve; ``deadline_s`` bounds wall time where that matters more than
    determinism."""
    max_iter_cold: int = 15
    """SQP iteration cap when there is no previous plan to start from (>= 1)."""
    step_tol: float = 1e-3
    """Stop when the largest accepted input change is below this."""
    newton_step_tol: float = 0.1
    """Stop after a full, polished step whose largest input change is below this (0: off).
    Near the optimum the SQP with exact QP steps contracts fast (traces: full steps of
    0.07-0.16 were followed by steps of 0.009-0.015), so little is left after such a step;
    without this test every re-plan spends a second QP confirming it (measured, 20 random
    scenes: 10.6x -> 12.7x warm IPOPT, cost ratio p95 1.009 -> 1.022 against a fresh IPOPT
    solve; 0.2 gave 13.7x at p95 1.038)."""
    merit_rtol: float = 1e-4
    """Stop when a full step decreases the merit by less than this (relative)."""
    line_search_steps: int = 4
    """Backtracking halvings tried on the merit (step 1, 1/2, 1/4, ...)."""
    prox_theta: float = 0.0
    """Proximal weight on heading changes per SQP iteration (>= 0)."""
    prox_v: float = 0.0
    """Proximal weight on input changes per SQP iteration (>= 0)."""
    merit_rho_min: float = 10.0
    """Smallest penalty weight of the line-search merit (raised to 1.5x the multipliers)."""
    exact_hessian: bool = True
    """Add the dynamics' curvature (weighted by the last QP's multipliers) to the Hessian."""
    hessian_floor: float = 0.05
    """Smallest eigenvalue each 3x3 (theta, v_par, v_perp) Hessian block is projected to."""
    trust_theta: float = 0.5
    """Initial trust-region radius on each heading change per iteration [rad]."""
    trust_v: float = 0.3
    """Initial trust-region radius on each input change per iteration."""
    deadline_s: float | None = None
    """Optional wall-clock budget per solve [s]; at least one iteration always runs."""
    eps_abs: float = 1e-4
    """OSQP absolute tolerance."""
    eps_rel: float = 1e-4
    """OSQP relative tolerance."""
    polishing: bool = True
    """OSQP solution polishing (an active-set KKT solve after ADMM). With the slack-free
    QPs it succeeds on 96 % of them and makes the step exact (input error 1e-8 instead of
    ~1e-3 at eps 1e-4), which the SQP's convergence test needs."""
    osqp_max_iter: int = 4000
    """OSQP ADMM iteration cap per elastic QP."""
    slack_free_admm_max_iter: int = 1000
    """ADMM iteration cap of a slack-free QP (>= 1): past it the QP is taken as infeasible
    and re-solved elastic (measured: warm slack-free QPs need <= 800, an infeasible one can
    run to ``osqp_max_iter`` before OSQP detects it)."""
    admm_rho: float = 0.1
    """OSQP's initial ADMM step size rho (OSQP adapts it; the adapted value carries over
    between the QPs of one solver)."""
    adaptive_rho_interval: int = 0
    """ADMM iterations between OSQP's rho adaptations (0: OSQP's automatic choice)."""
    check_termination: int = 10
    """OSQP checks its termination criteria every this many ADMM iterations (10: a QP warm
    started at its solution stops after 10 iterations instead of 25; measured -18 % median
    solve time against 25)."""
    active_set_max_steps: int = 6
    """Warm active-set KKT solves tried per slack-free QP before OSQP (0: OSQP only; see
    :mod:`planners.active_set`). Their solution is the exact QP solution, verified by the
    QP's optimality conditions; a guess that does not converge in this many steps costs
    ~0.1 ms per step and falls back to OSQP, warm started as before."""
    qp_backend: str = "active_set_daqp"
    """The QP step (:data:`planners.qp_backends.QP_BACKENDS`): ``"active_set_daqp"`` (ours,
    then DAQP on the condensed QP where it does not converge), ``"active_set"`` (ours, then
    OSQP: the former default), ``"osqp"``, ``"daqp"`` or ``"proxqp"``. Replayed on 1,802
    closed-loop QPs (docs/planners.md, "The QP step"): the same median as ours alone
    (0.12-0.13 ms), p99 4.0 ms against 9.5 and every solution exact, where OSQP's fallback
    left 9 at ADMM accuracy; DAQP alone 1.5 ms at the median (condensing, dense setup)."""
    active_dual_tol: float = 1e-9
    """A warm dual beyond this marks its row active in a working-set warm start (DAQP)."""
    elastic_weight: float = 1e4
    """With hard DCBFs (``slack_weight=None``) each QP still gets the per-step slack, at this
    L1 weight (elastic mode, > 0): the linearisation around a guess through an obstacle is
    often infeasible, and OSQP would return nothing. A plan that keeps slack is labelled
    ``infeasible_recovered``; the exact penalty drives the slack to 0 where the hard problem
    is feasible and its multipliers are below the weight."""

    def __post_init__(self) -> None:
        if self.max_iter < 1 or self.max_iter_cold < 1:
            raise ConfigError("max_iter and max_iter_cold must be >= 1")
        if self.prox_theta < 0.0 or self.prox_v < 0.0 or self.line_search_steps < 1:
            raise ConfigError("prox_theta, prox_v must be >= 0 and line_search_steps >= 1")
        if self.step_tol <= 0.0:
            raise ConfigError(f"step_tol must be > 0, got {self.step_tol}")
        if self.deadline_s is not None and self.deadline_s <= 0.0:
            raise ConfigError(f"deadline_s must be > 0 or None, got {self.deadline_s}")
        if self.active_set_max_steps < 0:
            raise ConfigError(f"active_set_max_steps must be >= 0, got {self.active_set_max_steps}")
        if self.qp_backend not in QP_BACKENDS:
            names = sorted(QP_BACKENDS)
            raise ConfigError(f"qp_backend must be one of {names}, got {self.qp_backend!r}")
        if not 0.0 < self.elastic_weight < float("inf"):
            raise ConfigError(f"elastic_weight must be finite and > 0, got {self.elastic_weight}")


@dataclass
class SolveResult:
    """Raw result of one solve, before :class:`planners.mpc.Plan` is made from it."""

    z: np.ndarray
    """States re-rolled from ``v`` through the nonlinear dynamics. Shape: ``(N + 1, 3)``."""
    v: np.ndarray
    """Inputs. Shape: ``(N, 3)``."""
    s: np.ndarray
    """DCBF slacks per step. Shape: ``(N,)``."""
    y: np.ndarray | None
    """Constraint duals in the solver's own layout (for warm starts)."""
    x_dual: np.ndarray | None
    """Bound duals (IPOPT only)."""
    converged: bool
    """The solver's own convergence test passed."""
    inaccurate: bool
    """The solver stopped at reduced accuracy."""
    failed: bool
    """No usable solution came back (the plan is the fallback)."""
    iterations: int
    """SQP iterations (OSQP) or IPOPT iterations."""
    cost: float | None = None
    """``J(z, v)`` of the returned plan, when the solver computed it (else None)."""
    violation: np.ndarray | None = None
    """Per-step worst DCBF violation of the returned plan ``(N,)``, when computed."""


class OsqpSqpSolver:
    """SQP solver for one :class:`NavProblem` (one fixed sparsity pattern)."""

    def __init__(self, problem: NavProblem, settings: OsqpSqpSettings | None = None) -> None:
        self.problem = problem
        self.settings = settings or OsqpSqpSettings()
        self._elastic = False
        st = self.settings
        # Proximal term 1/2 mu |x - x_bar|^2 on headings and inputs: a constant addition to P
        # (so the pattern and values of P never change) that damps the SQP's heading steps.
        prox = np.zeros(problem.n)
        prox[2 : problem.n_z : 3] = st.prox_theta
        prox[problem.n_z : problem.n_z + problem.n_v] = st.prox_v
        self._prox = prox
        self._diag = problem.P.diagonal() + prox
        self._gn_diag = problem.P.diagonal()
        N = problem.config.horizon
        h0, _, _ = problem.hessian(
            np.zeros((N + 1, 3)), np.zeros((N, 3)), np.zeros((N, 3)), self._diag, 0.0
        )
        self._P = sp.csc_matrix(
            (h0, problem.H_pattern.indices, problem.H_pattern.indptr), shape=problem.H_pattern.shape
        )
        # As arrays once: np.clip with the config's tuples converts them on every call.
        self._v_min = np.asarray(problem.config.v_min, dtype=float)
        self._v_max = np.asarray(problem.config.v_max, dtype=float)
        self._zeros_n = np.zeros(problem.n)
        # First rows of the blocks, in this order, for the kernels below.
        blocks = ("init", "dynamics", "dcbf", "input", "slack", "heading")
        self._row_starts = np.array([problem.rows[b].start for b in blocks], np.int64)
        self._backend = make_backend(st.qp_backend, problem, st)
        self.recorder: Callable[[QPInstance, QPSolution], None] | None = None
        """Called with every QP and its solution (``planners.qp_record``), None: off."""

    def reset(self) -> None:
        """Forget state kept between solves (the QP back end's factorisation and adapted
        step size, the elastic mode): the next solve is bit-identical to a first one."""
        self._backend.reset()
        self._elastic = False

    def solve(
        self,
        z0: np.ndarray,
        goal: np.ndarray,
        quad: tuple[np.ndarray, np.ndarray, np.ndarray],
        z_guess: np.ndarray,
        v_guess: np.ndarray,
        y_guess: np.ndarray | None,
        warm: bool,
        x_dual_guess: np.ndarray | None = None,
        v_ref: np.ndarray | None = None,
    ) -> SolveResult:
        """Run the SQP from the guess.

        Args:
            z0: Initial state. Shape: ``(3,)``.
            goal: Goal pose. Shape: ``(3,)``.
            quad: Slot quadratic forms ``(M, w, c0)``.
            z_guess: Initial states. Shape: ``(N + 1, 3)``.
            v_guess: Initial inputs. Shape: ``(N, 3)``.
            y_guess: Initial constraint duals (``(m,)``) or None.
            warm: Whether the guess is a shifted previous plan for the same goal (selects the
                iteration cap).
            x_dual_guess: Unused (OSQP has no separate bound duals); kept for one interface.
            v_ref: Reference of the cost's consistency term. Shape: ``(N, 3)``; None: zero.

        Returns:
            The result; ``z`` is re-rolled through the nonlinear dynamics.
        """
        pb, st = self.problem, self.settings
        cfg = pb.config
        t0 = time.perf_counter()
        iteration_limit = st.max_iter if warm else st.max_iter_cold
        # Hard DCBFs still get the slack in each QP, at the elastic weight (see the settings).
        hard = cfg.slack_weight is None
        merit_weight_limit = np.inf if hard else cfg.slack_weight
        v_bar = np.minimum(np.maximum(v_guess, self._v_min), self._v_max)
        z_bar = rollout(z0, v_bar, cfg.dt)
        # Exact-penalty weight of the merit: just above the DCBF multipliers (Han's rule), not
        # the problem's slack weight. With rho_merit = slack_weight every O(tau^2) violation of
        # an active, curved DCBF outweighs the cost decrease and good steps are rejected
        # (the Maratos effect, measured: warm solves stalled 1-2 % above IPOPT's cost).
        rho_m = st.merit_rho_min
        J, V = self.cost_and_violation(z_bar, v_bar, goal, quad, v_ref)
        phi = J + rho_m * float(V.sum())
        s_bar = np.zeros(cfg.horizon)
        tr_th, tr_v = st.trust_theta, st.trust_v
        y = y_guess
        # Only duals from a previous solve guess an active set (a cold start has none).
        warm_duals = y_guess is not None and y_guess.shape == (pb.m,)
        self.qp_iterations: list[int] = []  # per QP of the last solve: the back end's count
        self.qp_paths: list[str] = []  # per QP: what solved it ("active_set", OSQP's status)
        converged = inaccurate = failed = False
        it = 0
        for it in range(1, iteration_limit + 1):  # noqa: B007 (it is reported)
            data = pb.linearise(z_bar, v_bar, z0, goal, *quad, v_ref=v_ref)
            x_bar = pb.join(z_bar, v_bar, s_bar)
            y_dyn = None if y is None or y.shape != (pb.m,) else y[pb.rows["dynamics"]]
            if st.exact_hessian and y_dyn is not None:
                # Lagrangian Hessian with the dynamics' heading curvature (convexified): the
                # Gauss-Newton model alone converges only linearly when the multipliers of
                # the rotation are large (measured: 5+ SQP iterations per warm solve).
                h_data, hd, blocks = pb.hessian(
                    z_bar, v_bar, y_dyn.reshape(-1, 3), self._diag, st.hessian_floor
                )
                hx, base = pb.hessian_matvec(hd, blocks, x_bar), self._gn_diag
            else:
                h_data, hx, base = self._P.data, self._prox * x_bar, self._zeros_n
            # In place: q -= (H - P_gn) x_bar (absolute variables), the trust region (the
            # linearised heading coupling is only good for small turns, so steps are boxed;
            # rows that exist in the pattern anyway) and the slack's bounds and cost.
            # Slack-free first: the slack's large linear cost sets OSQP's cost scaling, and
            # with it in the QP ADMM stops (eps 1e-4) with input errors ~0.1 (measured on
            # 94 captured QPs: 0.002 with the slack fixed to 0, same iteration count). The
            # slack rows stay in the pattern; only their upper bound and cost change.
            q = data.q
            _subproblem(data.l, data.u, q, hx, base, x_bar, z_bar, v_bar, tr_th, tr_v,
                        self._row_starts, pb.n_z + pb.n_v, hard, self._elastic,
                        st.elastic_weight)  # fmt: skip
            if y is None or y.shape != (pb.m,):
                y = np.zeros(pb.m)  # else OSQP would reuse the last solve's duals silently
            status, x_qp, y_qp, polished = self._solve_qp(data, q, h_data, x_bar, y, warm_duals)
            if not self._elastic and status != "solved":
                # No slack-free solution (a linearisation through an obstacle, or a start
                # inside one) or the QP step stalled on it: the elastic QP instead.
                self._elastic = True
                data.u[pb.rows["slack"]] = np.inf
                q[pb.n_z + pb.n_v :] = st.elastic_weight if hard else cfg.slack_weight
                status, x_qp, y_qp, polished = self._solve_qp(data, q, h_data, x_bar, y, warm_duals)
            if self._elastic and status == "solved":
                # Back to slack-free QPs once the elastic step needs no slack (usually one
                # step after a guess through an obstacle).
                self._elastic = bool(x_qp[pb.n_z + pb.n_v :].max() > ELASTIC_SLACK_TOL)
            warm_duals = True
            # An ADMM iterate stopped at its cap is still a usable direction: the merit line
            # search below rejects it if it does not descend.
            if status in ("failed", "infeasible") or not np.isfinite(x_qp).all():
                failed = it == 1
                break
            inaccurate = status != "solved"
            _, v_qp, s_qp = pb.split(x_qp)
            y = y_qp.copy()
            if pb.num_slots:
                need = 1.5 * _largest_step_multiplier(y, self._row_starts[2], data.dcbf_scale)
                if need > rho_m:
                    rho_m = (
                        min(max(need, 2.0 * rho_m), merit_weight_limit)
                        if np.isfinite(merit_weight_limit)
                        else need
                    )
                    phi = J + rho_m * float(V.sum())
            dv = np.minimum(np.maximum(v_qp, self._v_min), self._v_max) - v_bar
            dv_max = float(np.abs(dv).max())
            if dv_max < st.step_tol:
                converged = True  # the QP confirms the iterate: no line search needed
                s_bar = s_qp.copy()
                break
            # Backtracking on the exact-penalty merit of the re-rolled trajectory: full SQP
            # steps oscillate (the linearised heading coupling is poor for large turns).
            tau, accepted, phi_full, phi_try, J_try, z_try, v_try, V_try = pb.line_search(
                z0, v_bar, dv, phi, rho_m, st.line_search_steps, goal, *quad, v_ref
            )
            step = tau * dv_max
            # A full step that changes the merit by less than the tolerance means the iterate
            # is optimal to the QP's accuracy (ADMM's inexact step): shrinking the trust region
            # or taking the cut step would only spend iterations confirming it.
            negligible = abs(phi_full - phi) < st.merit_rtol * max(1.0, abs(phi))
            if not accepted and negligible:
                converged = True
                break
            if not accepted:
                # No descent inside the trust region: shrink it, or stop once it is tiny.
                tr_th, tr_v = 0.25 * tr_th, 0.25 * tr_v
                if tr_v < st.step_tol:
                    converged = True
                    break
                continue
            if tau == 1.0:
                tr_th, tr_v = min(2.0 * tr_th, np.pi), min(2.0 * tr_v, 2.0)
            else:
                tr_th, tr_v = max(tau, 0.25) * tr_th, max(tau, 0.25) * tr_v
            decrease = phi - phi_try
            z_bar, v_bar, s_bar, phi = z_try, v_try, s_qp.copy(), phi_try
            J, V = J_try, V_try
            # A small decrease only means convergence on a full, unrestricted step: a step cut
            # by the line search or the trust region can decrease little far from the optimum.
            small = negligible or (tau == 1.0 and decrease < st.merit_rtol * max(1.0, abs(phi)))
            # An exact (polished) full step that is already small: the SQP contracts fast
            # here (see newton_step_tol), so a confirming QP would change little.
            newton = tau == 1.0 and polished and step < st.newton_step_tol
            if step < st.step_tol or small or newton:
                converged = True
                break
            if st.deadline_s is not None and time.perf_counter() - t0 > st.deadline_s:
                break
        # The next solve starts elastic only while plans need slack (a start in an obstacle):
        # otherwise every re-plan would first pay a failed slack-free QP.
        self._elastic = bool(s_bar.max(initial=0.0) > ELASTIC_SLACK_TOL)
        return SolveResult(
            z=z_bar,
            v=v_bar,
            s=np.maximum(s_bar, 0.0),
            y=y,
            x_dual=None,
            converged=converged,
            inaccurate=inaccurate,
            failed=failed,
            iterations=it,
            cost=J,
            violation=V,
        )

    def _solve_qp(self, data, q, h_data, x_bar, y, warm_duals):
        """One QP through the back end (:mod:`planners.qp_backends`).

        Returns:
            ``(status, x, y, exact)``: ``"solved"``, ``"inaccurate"`` (a usable iterate at
            reduced accuracy), ``"infeasible"`` or ``"failed"``; the primal and dual solution;
            whether the step is exact (an active-set solution or a polished one).
        """
        qp = QPInstance(h_data, q, data.A_data, data.l, data.u, x_bar, y, warm_duals,
                        self._elastic)  # fmt: skip
        sol = self._backend.solve(qp)
        self.qp_iterations.append(sol.iterations)
        self.qp_paths.append(sol.detail)
        if self.recorder is not None:
            self.recorder(qp, sol)
        return sol.status, sol.x, sol.y, sol.exact

    def cost_and_violation(self, z, v, goal, quad, v_ref=None) -> tuple[float, np.ndarray]:
        """``J(z, v)`` and the per-step worst DCBF violation ``(N,)`` (>= 0) of a plan."""
        return self.problem.cost_and_violation(z, v, goal, *quad, v_ref=v_ref)

    def merit(self, z, v, goal, quad, rho: float) -> float:
        """Exact L1 merit: cost plus ``rho`` times the per-step worst DCBF violation."""
        J, V = self.cost_and_violation(z, v, goal, quad)
        return J + rho * float(np.sum(V))

    def shift_multipliers(self, y, x_dual, shift: int, slot_map: np.ndarray):
        """:class:`planners.solvers.PlanSolver`'s shift: the duals (no bound duals here)."""
        return self.shift_duals(y, shift, slot_map), None

    def shift_duals(self, y: np.ndarray, shift: int, slot_map: np.ndarray) -> np.ndarray:
        """Shift constraint duals by ``shift`` steps and re-slot the DCBF duals.

        Args:
            y: Duals of the previous solve. Shape: ``(m,)``.
            shift: Steps the plan moved forward.
            slot_map: For each new slot, the old slot holding the same obstacle, or -1.

        Returns:
            Duals for the shifted problem (the tail repeats the last step's). Shape: ``(m,)``.
        """
        pb = self.problem
        out = np.zeros_like(y)
        _shift_duals(y, int(shift), np.asarray(slot_map, np.int64), pb.config.horizon,
                     pb.num_slots, self._row_starts, out)  # fmt: skip
        return out


@njit(cache=True)
def _shift_duals(y, shift, slot_map, N, K, starts, out):
    """:meth:`OsqpSqpSolver.shift_duals` as loops (numpy's fancy indexing of five row blocks
    cost ~45 us per re-plan here). ``starts``: first rows of init, dynamics, dcbf, input,
    slack (and heading); ``out`` is zero on entry. The tail repeats the last step's duals."""
    r_init, r_dyn, r_cbf, r_in, r_s = starts[0], starts[1], starts[2], starts[3], starts[4]
    for j in range(3):
        # the init duals equal the first dynamics rows' multipliers after a shift
        out[r_init + j] = y[r_init + j] if shift == 0 else y[r_dyn + 3 * (shift - 1) + j]
    for k in range(N):
        src = min(k + shift, N - 1)
        for j in range(3):
            out[r_dyn + 3 * k + j] = y[r_dyn + 3 * src + j]
            out[r_in + 3 * k + j] = y[r_in + 3 * src + j]
        out[r_s + k] = y[r_s + src]
        for i in range(K):
            if slot_map[i] >= 0:
                out[r_cbf + k * K + i] = y[r_cbf + src * K + slot_map[i]]


@njit(cache=True)
def _subproblem(l, u, q, hx, base, x_bar, z_bar, v_bar, tr_th, tr_v, rows, n_zv, hard, elastic,
                elastic_weight):  # fmt: skip
    """The QP's vectors around the iterate, in place: ``q -= hx - base * x_bar``; headings
    ``theta_1..N`` within ``tr_th`` of the iterate, inputs within ``tr_v`` (intersected with
    their bounds); the slack's upper bound (``inf``, or 0 for a slack-free QP) and cost
    (``elastic_weight`` with hard DCBFs, 0 slack-free). ``rows``: the blocks' first rows
    (init, dynamics, dcbf, input, slack, heading)."""
    r_input, r_slack, r_heading = rows[3], rows[4], rows[5]
    for i in range(q.size):
        q[i] -= hx[i] - base[i] * x_bar[i]
    N = v_bar.shape[0]
    for k in range(N):
        th = z_bar[k + 1, 2]
        l[r_heading + k] = th - tr_th
        u[r_heading + k] = th + tr_th
        for j in range(3):
            r = r_input + 3 * k + j
            l[r] = max(l[r], v_bar[k, j] - tr_v)
            u[r] = min(u[r], v_bar[k, j] + tr_v)
        if hard:
            u[r_slack + k] = np.inf
            q[n_zv + k] = elastic_weight
        if not elastic:
            u[r_slack + k] = 0.0
            q[n_zv + k] = 0.0


@njit(cache=True)
def _largest_step_multiplier(y, r_dcbf, scale):
    """``max_k sum_i |y_ik| scale_ik``: the largest per-step sum of the unscaled DCBF
    multipliers (what the L1 merit's weight must exceed). ``scale``: ``(N, K)``."""
    N, K = scale.shape
    best = 0.0
    for k in range(N):
        total = 0.0
        for i in range(K):
            total += abs(y[r_dcbf + k * K + i]) * scale[k, i]
        best = max(best, total)
    return best
