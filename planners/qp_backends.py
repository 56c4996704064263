"""The SQP's QP step behind one interface: our active set, OSQP, DAQP and ProxQP.

Every SQP iteration of :class:`planners.osqp_sqp.OsqpSqpSolver` solves one QP of the fixed
sparsity pattern of :class:`planners.problem.NavProblem`,

    minimize 1/2 x^T P x + q^T x   subject to   l <= A x <= u,

with ``P`` given by its upper triangle's values in the pattern's CSC order and ``A`` likewise,
warm started from the previous QP's primal and dual values. A back end is a small stateful
object (a factorisation to reuse, a previous working set) with ``solve`` and ``reset``; the
registry :data:`QP_BACKENDS` maps the names of :attr:`OsqpSqpSettings.qp_backend` to them, so
the SQP, the replay benchmark (``benchmarks/bench_qp_replay.py``) and the tests build them
the same way.

Dense back ends (DAQP, ProxQP) get the *condensed* QP: the initial-state and dynamics rows
are equalities in the states, so ``z = T v + t`` eliminates the states and leaves a dense QP
in the inputs and slacks (100 variables, ~325 inequality rows at horizon 25 with eight
slots) instead of a 178 x 403 one with 78 equalities; the states and the equalities'
multipliers are recovered afterwards (:class:`Condenser`).

Dual convention (OSQP's): ``y_i > 0`` where row ``i`` is at its upper bound, ``< 0`` at its
lower bound, and ``P x + q + A^T y = 0`` at the solution.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
import osqp
import scipy.sparse as sp
from scipy.linalg import solve_triangular

from torchref.exceptions import ConfigError

if TYPE_CHECKING:
    from .problem import NavProblem

__all__ = [
    "QP_BACKENDS", "BackendSettings", "Condenser", "QPBackend", "QPInstance", "QPSolution",
    "kkt_residuals", "make_backend", "sparse_matrices",
]  # fmt: skip


class BackendSettings(Protocol):
    """The settings a back end reads (:class:`planners.osqp_sqp.OsqpSqpSettings` has them
    all); a protocol, so the back ends do not depend on the SQP that drives them."""

    eps_abs: float
    """OSQP's absolute tolerance."""
    eps_rel: float
    """OSQP's relative tolerance."""
    osqp_max_iter: int
    """OSQP's ADMM iteration cap on an elastic QP."""
    slack_free_admm_max_iter: int
    """OSQP's ADMM iteration cap on a slack-free QP."""
    polishing: bool
    """Whether OSQP polishes its solution."""
    check_termination: int
    """ADMM iterations between OSQP's termination checks."""
    admm_rho: float
    """OSQP's initial ADMM step size."""
    adaptive_rho_interval: int
    """ADMM iterations between OSQP's step-size updates."""
    active_set_max_steps: int
    """Warm active-set steps before the fallback solves the QP (0: the fallback only)."""
    active_dual_tol: float
    """A warm dual beyond this marks its row active in a working-set warm start (DAQP)."""


PROXQP_EPS_ABS = 1e-6
"""ProxQP's absolute tolerance: OSQP's 1e-4 is followed by polishing (exact steps), so the
interior-point-like ProxQP gets a tolerance that makes its steps comparable."""

DAQP_INFEASIBLE = -1
"""DAQP's exit flag for primally infeasible constraints."""
PROXQP_MAX_ITER = 1000
"""ProxQP outer iteration cap (a warm QP here takes ~11; one at the cap counts as failed)."""
PROXQP_MAX_ITER_IN = 100
"""ProxQP inner (semi-smooth Newton) iteration cap per outer iteration."""


INF = 1e20
"""Bounds beyond this are infinite (OSQP's own threshold is 1e30; DAQP and ProxQP want a
finite number)."""


@dataclass
class QPInstance:
    """One SQP subproblem with its warm start (values in the problem's fixed patterns)."""

    P_data: np.ndarray
    """Upper-triangle Hessian values in the CSC order of ``NavProblem.H_pattern``."""
    q: np.ndarray
    """Linear cost. Shape: ``(n,)``."""
    A_data: np.ndarray
    """Constraint values in the CSC order of ``NavProblem.A_pattern``."""
    l: np.ndarray
    """Lower bounds. Shape: ``(m,)``."""
    u: np.ndarray
    """Upper bounds. Shape: ``(m,)``."""
    x_warm: np.ndarray
    """Primal warm start (the SQP's iterate). Shape: ``(n,)``."""
    y_warm: np.ndarray
    """Dual warm start (the previous QP's, or the shifted previous plan's). Shape: ``(m,)``."""
    warm_duals: bool
    """Whether ``y_warm`` comes from a previous solve (else zeros: nothing to guess from)."""
    elastic: bool
    """The DCBF slack is free (elastic QP) rather than fixed at zero."""


@dataclass
class QPSolution:
    """What a back end returns for one QP."""

    status: str
    """``"solved"`` (to the back end's tolerance), ``"inaccurate"`` (a usable iterate at
    reduced accuracy: ADMM's cap), ``"infeasible"`` (the back end proved the constraints
    inconsistent: a slack-free QP whose linearisation runs through an obstacle) or ``"failed"``
    (nothing usable)."""
    x: np.ndarray
    """Primal solution. Shape: ``(n,)``."""
    y: np.ndarray
    """Duals, OSQP's convention. Shape: ``(m,)``."""
    exact: bool
    """An active-set (or polished) solution: exact to rounding, not ADMM's tolerance."""
    iterations: int
    """The back end's own iterations (active-set steps, ADMM or ProxQP iterations)."""
    detail: str = ""
    """Which path solved it (``"active_set"`` / ``"osqp"``) or the solver's status text."""


class QPBackend(Protocol):
    """A stateful QP solver for one :class:`~planners.problem.NavProblem` pattern."""

    name: str

    def solve(self, qp: QPInstance) -> QPSolution:
        """Solve ``qp`` from its warm start."""
        ...

    def reset(self) -> None:
        """Forget state kept between QPs (factorisations, adapted step sizes)."""
        ...


# --- OSQP --------------------------------------------------------------------------------


class OsqpBackend:
    """OSQP on the sparse QP, set up once and updated in place (no re-factorisation of the
    pattern), warm started with the given primal and dual values."""

    name = "osqp"

    def __init__(self, problem: NavProblem, settings: BackendSettings) -> None:
        self.problem, self.settings = problem, settings
        self._solver: osqp.OSQP | None = None
        self._limit: int | None = None

    def reset(self) -> None:
        self._solver = None

    def _setup(self, qp: QPInstance) -> None:
        pb, st = self.problem, self.settings
        self._solver = osqp.OSQP()
        P, A = sparse_matrices(pb, qp)
        self._solver.setup(
            P, qp.q, A, qp.l, qp.u, verbose=False, eps_abs=st.eps_abs, eps_rel=st.eps_rel,
            max_iter=st.osqp_max_iter, polishing=st.polishing, warm_starting=True,
            check_dualgap=False,  # measured: doubles the p95 here and adds nothing for SQP
            check_termination=st.check_termination, rho=st.admm_rho,
            adaptive_rho_interval=st.adaptive_rho_interval,
        )  # fmt: skip
        self._limit = st.osqp_max_iter

    def solve(self, qp: QPInstance) -> QPSolution:
        st = self.settings
        if self._solver is None:
            self._setup(qp)
        else:
            self._solver.update(q=qp.q, l=qp.l, u=qp.u, Ax=qp.A_data, Px=qp.P_data)
        limit = st.osqp_max_iter if qp.elastic else st.slack_free_admm_max_iter
        if limit != self._limit:
            self._solver.update_settings(max_iter=limit)
            self._limit = limit
        self._solver.warm_start(x=qp.x_warm, y=qp.y_warm)
        res = self._solver.solve(raise_error=False)
        status = res.info.status
        usable = status in ("solved", "solved inaccurate", "maximum iterations reached")
        ok = usable and np.isfinite(res.x).all()
        return QPSolution(
            status="solved" if status == "solved" else (
                "inaccurate" if ok else "infeasible" if "primal infeasible" in status
                else "failed"
            ),
            x=res.x, y=res.y, exact=res.info.status_polish == 1,
            iterations=int(res.info.iter), detail=status,
        )  # fmt: skip


class ActiveSetBackend:
    """Our warm primal-dual active set (:mod:`planners.active_set`) where the warm duals
    guess an active set and the QP is slack-free; the ``fallback`` back end (OSQP, or DAQP)
    where it does not converge."""

    name = "active_set"

    def __init__(self, problem: NavProblem, settings: BackendSettings, fallback=None) -> None:
        from .active_set import ActiveSetSettings, ActiveSetSolver

        self._fallback = fallback or OsqpBackend(problem, settings)
        self._steps = settings.active_set_max_steps  # 0: the fallback only
        self._active = ActiveSetSolver(
            problem.H_pattern, problem.A_pattern,
            ActiveSetSettings(max_steps=max(settings.active_set_max_steps, 1)),
        )  # fmt: skip

    def reset(self) -> None:
        self._fallback.reset()

    def solve(self, qp: QPInstance) -> QPSolution:
        steps = 0
        if self._steps and qp.warm_duals and not qp.elastic:
            # Arrays of the problem's own pattern: no argument checks needed.
            res = self._active.solve_unchecked(qp.P_data, qp.q, qp.A_data, qp.l, qp.u, qp.y_warm)
            steps = res.steps
            if res.solved:
                return QPSolution("solved", res.x, res.y, True, res.steps, "active_set")
        sol = self._fallback.solve(qp)
        sol.iterations += steps
        return sol


def _active_set_daqp(problem: NavProblem, settings: BackendSettings) -> ActiveSetBackend:
    """Our active set, DAQP where it does not converge."""
    return ActiveSetBackend(problem, settings, DaqpBackend(problem, settings))


# --- dense back ends on the condensed QP ---------------------------------------------------


class Condenser:
    """The QP with the states eliminated: ``z = T w + t`` from the equality rows (initial
    state, dynamics), ``w = (v, s)`` the inputs and slacks.

    With ``E_z z + E_w w = b`` the equality rows (``E_z`` lower block-bidiagonal with identity
    blocks on the diagonal: the dynamics are explicit, so one triangular solve),
    ``T = -E_z^{-1} E_w`` and ``t = E_z^{-1} b``. The condensed Hessian is ``S^T P S`` with
    ``S = [T; I]``, the cost ``S^T (P s0 + q)`` with ``s0 = (t, 0)``. The input and slack rows
    are bounds on ``w`` itself (one entry each, in ``w``'s order), the DCBF and heading rows
    general rows ``A_g S`` with bounds shifted by ``A_g s0``.
    """

    def __init__(self, problem: NavProblem) -> None:
        self.problem = problem
        rb = problem.rows
        rng = lambda name: np.arange(rb[name].start, rb[name].stop)  # noqa: E731
        self.eq = np.r_[rng("init"), rng("dynamics")]
        self.bound = np.r_[rng("input"), rng("slack")]
        self.general = np.r_[rng("dcbf"), rng("heading")]
        self.ineq = np.r_[self.bound, self.general]
        self.n_z = problem.n_z
        n_w = problem.n - problem.n_z
        if len(self.eq) != self.n_z or len(self.bound) != n_w:
            raise ConfigError("the problem's rows do not condense (one equality per state)")
        # Dense scatter targets of the fixed patterns: values land in preallocated arrays.
        self._h_ij = _pattern_ij(problem.H_pattern)
        self._a_ij = _pattern_ij(problem.A_pattern)
        self._P = np.zeros(problem.H_pattern.shape)
        self._A = np.zeros(problem.A_pattern.shape)
        # Each bound row's single entry: its column in w and where its value sits in A_data.
        rows, cols = self._a_ij
        order = np.argsort(rows, kind="stable")
        self._bound_entry = order[np.searchsorted(rows[order], self.bound)]
        one_entry = np.bincount(rows, minlength=problem.m)[self.bound] == 1
        if not one_entry.all() or not np.array_equal(
            cols[self._bound_entry] - self.n_z, np.arange(n_w)
        ):
            raise ConfigError("the input and slack rows must bound w = (v, s) in order")

    def matrices(self, qp: QPInstance) -> tuple[np.ndarray, np.ndarray]:
        """Dense ``(P, A)`` of ``qp`` (``P`` symmetric; views of arrays reused per call)."""
        (hi, hj), (ai, aj) = self._h_ij, self._a_ij
        P, A = self._P, self._A
        P[hi, hj] = qp.P_data
        P[hj, hi] = qp.P_data
        A[ai, aj] = qp.A_data
        return P, A

    def condense(self, qp: QPInstance):
        """``(H_c, f_c, lo, hi, C, c_lo, c_hi, maps)``: the condensed dense QP
        ``min 1/2 w^T H_c w + f_c^T w  s.t.  lo <= w <= hi, c_lo <= C w <= c_hi`` and what
        :meth:`expand` needs to map its solution back."""
        P, A = self.matrices(qp)
        nz = self.n_z
        E = A[self.eq]
        sol = solve_triangular(E[:, :nz], np.c_[E[:, nz:], qp.l[self.eq]], lower=True,
                               check_finite=False)  # fmt: skip
        T, t = -sol[:, :-1], sol[:, -1]
        Pzz, Pzw = P[:nz, :nz], P[:nz, nz:]
        PzzT = Pzz @ T
        cross = T.T @ Pzw
        H_c = T.T @ PzzT + cross + cross.T + P[nz:, nz:]
        f_c = T.T @ (Pzz @ t + qp.q[:nz]) + Pzw.T @ t + qp.q[nz:]
        coef = qp.A_data[self._bound_entry]
        if coef.min() <= 0.0:
            raise ConfigError("a bound row's coefficient must be positive to condense")
        lo_b, hi_b = qp.l[self.bound] / coef, qp.u[self.bound] / coef
        Ag = A[self.general]
        C = Ag[:, :nz] @ T + Ag[:, nz:]
        off = Ag[:, :nz] @ t
        lo_g, hi_g = qp.l[self.general] - off, qp.u[self.general] - off
        return H_c, f_c, lo_b, hi_b, C, lo_g, hi_g, (T, t, P, A, E, coef)

    def expand(self, w, y_bound, y_general, maps, q) -> tuple[np.ndarray, np.ndarray]:
        """The full ``(x, y)`` from the condensed solution: states from ``z = T w + t``, the
        bound rows' multipliers scaled back by their coefficient, the equality rows' from the
        states' stationarity ``P_z x + q_z + A_z^T y = 0``."""
        T, t, P, A, E, coef = maps
        nz = self.n_z
        x = np.r_[T @ w + t, w]
        y = np.zeros(self.problem.m)
        y[self.bound] = y_bound / coef
        y[self.general] = y_general
        g = P[:nz] @ x + q[:nz] + A[self.general, :nz].T @ y_general
        y[self.eq] = solve_triangular(E[:, :nz], -g, trans="T", lower=True, check_finite=False)
        return x, y


def _pattern_ij(pattern: sp.csc_matrix) -> tuple[np.ndarray, np.ndarray]:
    """(row, column) of each stored entry of a CSC pattern, in its data order."""
    cols = np.repeat(np.arange(pattern.shape[1]), np.diff(pattern.indptr))
    return pattern.indices.astype(np.int64), cols


def _one_blas_thread():
    """A context that runs numpy's and scipy's BLAS on one thread: on the condensed QP's
    ~100 x 100 products two OpenBLAS threads were 2-10x slower than one on this 2-core
    machine (measured: condensing 0.39 ms on one thread, 0.8-10.7 ms on two)."""
    return _blas_controller().limit(limits=1, user_api="blas")


@functools.cache
def _blas_controller():
    """One controller per process (it inspects the loaded libraries when built)."""
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


@dataclass
class DenseQP:
    """The condensed QP a dense back end solves:
    ``min 1/2 w^T H w + f^T w  s.t.  lower <= [w; C w] <= upper`` (bounds first), with the
    warm start in the same order."""

    H: np.ndarray
    """Hessian. Shape: ``(n_w, n_w)``."""
    f: np.ndarray
    """Linear cost. Shape: ``(n_w,)``."""
    C: np.ndarray
    """General rows (DCBF, heading). Shape: ``(n_g, n_w)``."""
    lower: np.ndarray
    """Lower bounds of ``[w; C w]`` (finite: +-``INF``). Shape: ``(n_w + n_g,)``."""
    upper: np.ndarray
    """Upper bounds of ``[w; C w]``. Shape: ``(n_w + n_g,)``."""
    w_warm: np.ndarray
    """Primal warm start. Shape: ``(n_w,)``."""
    lam_warm: np.ndarray | None
    """Dual warm start of ``[w; C w]`` (None: none). Shape: ``(n_w + n_g,)``."""


class _CondensedBackend:
    """A dense solver on the condensed QP: condense, :meth:`_solve_dense`, expand, on one BLAS
    thread. Subclasses return ``(status, w, lam, iterations, detail)`` from ``_solve_dense``
    (``lam`` in the order of :class:`DenseQP`'s rows)."""

    name = ""
    exact = False
    """The solver's solutions are exact (an active set), not to an iterative tolerance."""

    def __init__(self, problem: NavProblem, settings: BackendSettings) -> None:
        self._condenser = Condenser(problem)
        self.settings = settings

    def reset(self) -> None:
        pass

    def solve(self, qp: QPInstance) -> QPSolution:
        with _one_blas_thread():
            cd = self._condenser
            H, f, lo_b, hi_b, C, lo_g, hi_g, maps = cd.condense(qp)
            dense = DenseQP(
                H, f, C, np.maximum(np.r_[lo_b, lo_g], -INF), np.minimum(np.r_[hi_b, hi_g], INF),
                qp.x_warm[cd.n_z :], qp.y_warm[cd.ineq] if qp.warm_duals else None,
            )  # fmt: skip
            status, w, lam, iterations, detail = self._solve_dense(dense)
            if status != "solved" or not np.isfinite(w).all():
                status = status if status != "solved" else "failed"
                return QPSolution(status, np.full(len(qp.q), np.nan), qp.y_warm, False,
                                  iterations, detail)  # fmt: skip
            n_w = len(lo_b)
            x, y = cd.expand(np.asarray(w), lam[:n_w], lam[n_w:], maps, qp.q)
            return QPSolution("solved", x, y, self.exact, iterations, detail)

    def _solve_dense(self, qp: DenseQP):
        raise NotImplementedError


class DaqpBackend(_CondensedBackend):
    """DAQP (dual active set, dense) on the condensed QP, warm started with the previous
    working set: the rows whose warm dual is nonzero, through DAQP's ``sense`` flags."""

    name = "daqp"
    exact = True

    def __init__(self, problem: NavProblem, settings: BackendSettings) -> None:
        try:
            import daqp  # noqa: F401
        except ImportError as err:  # pragma: no cover - a dependency of the project
            raise ConfigError("qp_backend='daqp' needs daqp: pip install daqp") from err
        super().__init__(problem, settings)

    def _solve_dense(self, qp: DenseQP):
        import daqp

        sense = np.zeros(len(qp.lower), dtype=np.int32)
        if qp.lam_warm is not None:
            # DAQP's flags: 1 active, 2 at the lower bound (bounds first, as its rows).
            tol = self.settings.active_dual_tol
            sense[qp.lam_warm > tol] = 1
            sense[qp.lam_warm < -tol] = 3
        w, _, flag, info = daqp.solve(qp.H, qp.f, qp.C, qp.upper, qp.lower, sense)
        status = "solved" if flag >= 1 else "infeasible" if flag == DAQP_INFEASIBLE else "failed"
        return status, w, np.asarray(info["lam"]), int(info["iterations"]), f"daqp {flag}"


class ProxQPBackend(_CondensedBackend):
    """ProxSuite's dense ProxQP on the condensed QP, warm started with the previous QP's
    primal and dual values (``WARM_START`` with the SQP's iterate and duals)."""

    name = "proxqp"

    def __init__(self, problem: NavProblem, settings: BackendSettings) -> None:
        try:
            import proxsuite  # noqa: F401
        except ImportError as err:  # pragma: no cover - a dependency of the project
            raise ConfigError("qp_backend='proxqp' needs proxsuite: pip install proxsuite") from err
        super().__init__(problem, settings)
        self._qp = None

    def reset(self) -> None:
        self._qp = None

    def _solve_dense(self, qp: DenseQP):
        from proxsuite import proxqp

        n_w = qp.H.shape[0]
        C = np.r_[np.eye(n_w), qp.C]
        if self._qp is None:
            self._qp = proxqp.dense.QP(n_w, 0, C.shape[0])
            st = self._qp.settings
            st.eps_abs, st.eps_rel, st.verbose = PROXQP_EPS_ABS, 0.0, False
            st.initial_guess = proxqp.InitialGuess.WARM_START
            # Its default caps (10,000 outer x 1,500 inner) let one QP of the replay run for
            # minutes.
            st.max_iter, st.max_iter_in = PROXQP_MAX_ITER, PROXQP_MAX_ITER_IN
            self._qp.init(qp.H, qp.f, None, None, C, qp.lower, qp.upper)
        else:
            self._qp.update(qp.H, qp.f, None, None, C, qp.lower, qp.upper)
        z0 = qp.lam_warm if qp.lam_warm is not None else np.zeros(C.shape[0])
        self._qp.solve(qp.w_warm, None, z0)
        r = self._qp.results
        out = proxqp.QPSolverOutput
        status = (
            "solved" if r.info.status == out.PROXQP_SOLVED
            else "infeasible" if r.info.status == out.PROXQP_PRIMAL_INFEASIBLE else "failed"
        )  # fmt: skip
        return status, np.asarray(r.x), np.asarray(r.z), int(r.info.iter), str(r.info.status)


# --- registry and checks ------------------------------------------------------------------

QP_BACKENDS: dict[str, Callable[[NavProblem, BackendSettings], QPBackend]] = {
    "active_set": ActiveSetBackend,
    "active_set_daqp": _active_set_daqp,
    "osqp": OsqpBackend,
    "daqp": DaqpBackend,
    "proxqp": ProxQPBackend,
}
"""Name -> constructor ``(problem, settings) -> QPBackend``; :attr:`OsqpSqpSettings.qp_backend`
names one."""


def make_backend(name: str, problem: NavProblem, settings: BackendSettings) -> QPBackend:
    """The back end registered as ``name`` for ``problem``."""
    if name not in QP_BACKENDS:
        raise ConfigError(f"unknown qp_backend {name!r}; one of {sorted(QP_BACKENDS)}")
    return QP_BACKENDS[name](problem, settings)


def sparse_matrices(problem: NavProblem, qp: QPInstance) -> tuple[sp.csc_matrix, sp.csc_matrix]:
    """``(P upper triangle, A)`` of ``qp`` as sparse matrices of the problem's patterns."""
    H = problem.H_pattern
    return sp.csc_matrix((qp.P_data, H.indices, H.indptr), shape=H.shape), problem.A_matrix(qp)


def kkt_residuals(problem: NavProblem, qp: QPInstance, x: np.ndarray, y: np.ndarray):
    """``(primal, dual, complementarity)`` infinity norms of the QP's optimality conditions
    at ``(x, y)``: bound violation of ``A x``, ``||P x + q + A^T y||``, and the multipliers
    of rows away from the bound they claim (``|y_i| * gap_i``)."""
    U, A = sparse_matrices(problem, qp)
    Ax = A @ x
    primal = float(np.max(np.maximum(qp.l - Ax, 0.0) + np.maximum(Ax - qp.u, 0.0), initial=0.0))
    Px = U @ x + U.T @ x - U.diagonal() * x
    dual = float(np.abs(Px + qp.q + A.T @ y).max())
    gap = np.where(y > 0, np.minimum(qp.u - Ax, INF), np.minimum(Ax - qp.l, INF))
    comp = float(np.max(np.abs(y) * np.abs(gap), initial=0.0))
    return primal, dual, comp


def timed_solve(backend: QPBackend, qp: QPInstance) -> tuple[QPSolution, float]:
    """``(solution, wall seconds)`` including the back end's own marshalling."""
    t0 = time.perf_counter()
    sol = backend.solve(qp)
    return sol, time.perf_counter() - t0
