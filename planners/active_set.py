"""Warm-started primal-dual active-set steps for the SQP's QPs, on one fixed KKT pattern.

A re-plan's QPs are close to the previous ones: the shifted duals of the last solve already
mark almost every active constraint. Guessing the active set from them and solving the
equality-constrained KKT system gives the exact QP solution whenever the guess is right,
which the QP's own optimality conditions verify (primal feasibility of the inactive rows,
dual signs of the active ones). A wrong guess is corrected by the primal-dual active-set
update (drop rows whose multiplier has the wrong sign, add violated rows; Hintermueller, Ito
and Kunisch 2002), at most ``max_steps`` times; then the caller falls back to OSQP.

Why not OSQP alone: from a shifted warm start OSQP's ADMM needs 60-120 iterations (~0.8 ms)
per QP here, while one KKT factorisation and solve is ~0.06 ms, and the guess is right, or
one or two updates away, on most QPs (measured on 316 captured QPs: 61 % of first and 71 %
of second QPs of a re-plan converged, 30 % in one step). The KKT pattern
``[[P + sigma I, A^T], [A, -D]]`` is built once; a row leaves the active set by zeroing its
values (``D_ii = 1``, right-hand side 0, so its multiplier is exactly 0), so every step is a
numeric refactorisation of the same pattern (:class:`FixedPatternLDL`, below), and
iterative refinement removes the regularisation ``sigma``, ``delta`` (as in OSQP's
polishing). The whole iteration is one numba call.

**The factorisation** (:class:`FixedPatternLDL`): sparse LDL^T of a quasi-definite matrix
with a fixed pattern, in numba. Why our own and not qdldl (OSQP's, used here before): the
active-set steps refactorise one ~500 x 500 KKT matrix (~1,700 entries) two or three
times per QP. qdldl's Python binding costs ~22 us per refactorisation (most of it converting
the scipy matrix) plus ~9 us per solve, and it cannot be called from numba, so every step
went back to Python. Here the symbolic part (ordering, elimination tree, column counts) is
done once and the numeric factorisation and the solves are numba functions that the whole
active-set iteration calls without leaving compiled code.

The algorithm is the classic up-looking LDL^T: row ``k`` of ``L`` is a sparse triangular
solve whose pattern is the path of the elimination tree from each entry of column ``k`` of
the upper triangle (T. A. Davis, "Algorithm 849: a concise sparse Cholesky factorization
package", ACM TOMS 31(4), 2005). As the pattern never changes, the tree walks are done once:
the symbolic pass records every row's pattern in topological order and where each entry
lands in ``L``, so the numeric pass is plain gathers and scatters (measured: 27 -> 18 us per
factorisation of the navigation KKT). Quasi-definite matrices (``[[P + sigma I, A^T], [A, -D]]``
with ``P + sigma I`` and ``D`` positive definite) factor stably in any symmetric order, so
no pivoting is needed; the fill-reducing order is qdldl's AMD permutation, taken once.

It lives in this module, with the iteration that calls it from compiled code, because
numba's cache only checks the source file of the cached function: a kernel in another file
could change without the cached caller noticing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import qdldl
import scipy.sparse as sp
from numba import njit

from torchref.exceptions import ConfigError, NonFiniteError, ShapeError

__all__ = ["ActiveSetResult", "ActiveSetSettings", "ActiveSetSolver", "FixedPatternLDL"]


@dataclass(frozen=True)
class ActiveSetSettings:
    """Settings of the warm active-set QP steps."""

    max_steps: int = 5
    """KKT solves per QP before giving up (the caller then runs OSQP) (>= 1)."""
    sigma: float = 1e-9
    """Primal regularisation added to ``P``'s diagonal (the slack columns have none)."""
    delta: float = 1e-9
    """Dual regularisation of the active rows."""
    refine_steps: int = 1
    """Iterative-refinement solves against the unregularised system per KKT solve."""
    primal_tol: float = 1e-6
    """Largest bound violation of an inactive row accepted as feasible."""
    dual_tol: float = 1e-9
    """Largest wrong-signed multiplier of an active row accepted as optimal."""

    def __post_init__(self) -> None:
        if self.max_steps < 1 or self.refine_steps < 0:
            raise ConfigError("max_steps must be >= 1 and refine_steps >= 0")
        if min(self.sigma, self.delta, self.primal_tol, self.dual_tol) <= 0.0:
            raise ConfigError("sigma, delta, primal_tol and dual_tol must be > 0")


@dataclass
class ActiveSetResult:
    """Outcome of :meth:`ActiveSetSolver.solve`."""

    x: np.ndarray
    """Primal solution (valid when ``solved``). Shape: ``(n,)``."""
    y: np.ndarray
    """Multipliers in OSQP's convention (< 0 at a lower bound, > 0 at an upper bound).
    Shape: ``(m,)``."""
    solved: bool
    """The KKT conditions of the QP hold to the tolerances."""
    steps: int
    """KKT solves made."""


class ActiveSetSolver:
    """Active-set KKT solves of ``min 1/2 x^T P x + q^T x  s.t.  l <= A x <= u`` for one
    fixed pattern of ``P`` (upper triangle, CSC) and ``A`` (CSC)."""

    def __init__(
        self,
        P_pattern: sp.csc_matrix,
        A_pattern: sp.csc_matrix,
        settings: ActiveSetSettings | None = None,
    ) -> None:
        self.settings = settings or ActiveSetSettings()
        self.n, self.m = P_pattern.shape[0], A_pattern.shape[0]
        if A_pattern.shape[1] != self.n or P_pattern.shape != (self.n, self.n):
            raise ShapeError(f"P {P_pattern.shape} and A {A_pattern.shape} do not match")
        self._build_kkt(sp.csc_matrix(P_pattern), sp.csc_matrix(A_pattern))
        self._ldl = FixedPatternLDL(self._kkt)

    def _build_kkt(self, P: sp.csc_matrix, A: sp.csc_matrix) -> None:
        """The KKT pattern (upper triangle) with, for each of its entries, where its value
        comes from: tags 1..nnz(P) are P's values, then A's, then the dual diagonal."""
        n, m = self.n, self.m
        nP, nA = P.nnz, A.nnz
        Pt = sp.csc_matrix((np.arange(1, nP + 1, dtype=float), P.indices, P.indptr), P.shape)
        At = sp.csc_matrix(
            (np.arange(nP + 1, nP + nA + 1, dtype=float), A.indices, A.indptr), A.shape
        )
        Dt = sp.diags(np.arange(nP + nA + 1, nP + nA + m + 1, dtype=float))
        K = sp.bmat([[Pt, At.T], [None, Dt]], format="csc")
        if K.nnz != nP + nA + m:
            raise ShapeError("internal: the KKT pattern lost entries")
        tag = K.data.astype(np.int64) - 1
        self._kkt = sp.csc_matrix((np.zeros(K.nnz), K.indices, K.indptr), K.shape)
        self._src_P = np.flatnonzero(tag < nP)
        self._tag_P = tag[self._src_P]
        self._src_A = np.flatnonzero((tag >= nP) & (tag < nP + nA))
        self._tag_A = tag[self._src_A] - nP
        self._src_D = np.flatnonzero(tag >= nP + nA)
        self._tag_D = tag[self._src_D] - nP - nA
        # Row of every A value (CSC stores rows in `indices`), to zero inactive rows.
        self._a_row = A.indices.astype(np.int64)
        self._p_diag = np.zeros(nP, dtype=bool)
        cols = np.repeat(np.arange(n), np.diff(P.indptr))
        self._p_diag[P.indices == cols] = True
        self._sigma_P = np.where(self._p_diag[self._tag_P], self.settings.sigma, 0.0)
        self._A_indptr, self._A_indices = A.indptr.astype(np.int64), A.indices.astype(np.int64)
        self._P_indptr, self._P_indices = P.indptr.astype(np.int64), P.indices.astype(np.int64)

    def solve(
        self,
        P_data: np.ndarray,
        q: np.ndarray,
        A_data: np.ndarray,
        l: np.ndarray,
        u: np.ndarray,
        y_guess: np.ndarray,
    ) -> ActiveSetResult:
        """Solve the QP from the active set the multipliers ``y_guess`` mark.

        Args:
            P_data: Values of ``P`` (upper triangle) in the pattern's CSC order.
            q: Linear cost. Shape: ``(n,)``.
            A_data: Values of ``A`` in the pattern's CSC order.
            l: Lower bounds (``-inf`` allowed). Shape: ``(m,)``.
            u: Upper bounds (``inf`` allowed). Shape: ``(m,)``.
            y_guess: Multipliers guessing the active set (OSQP's sign convention).
                Shape: ``(m,)``.

        Returns:
            The result; ``solved`` False means the caller should solve the QP otherwise.
        """
        return self.solve_unchecked(*self._checked(P_data, q, A_data, l, u, y_guess))

    def solve_unchecked(self, P_data, q, A_data, l, u, y_guess) -> ActiveSetResult:
        """:meth:`solve` without the argument checks (~18 us of a ~70 us step), for a caller
        that builds the arrays for this pattern itself (the SQP: C-contiguous float64 of the
        pattern's sizes, finite). Wrong sizes read out of bounds: the kernels do not check."""
        st = self.settings
        sol = np.zeros(self.n + self.m)
        state = np.empty(self.m, np.int8)
        steps, solved = _pdas(
            P_data, q, A_data, l, u, y_guess, state, sol, st.max_steps, st.refine_steps,
            st.delta, st.primal_tol, st.dual_tol, self._kkt.data, self._src_P, self._tag_P,
            self._sigma_P, self._src_A, self._tag_A, self._a_row, self._src_D, self._tag_D,
            self._P_indptr, self._P_indices, self._A_indptr, self._A_indices, *self._ldl.arrays,
        )  # fmt: skip
        return ActiveSetResult(sol[: self.n], sol[self.n :], bool(solved), int(steps))

    def _checked(self, P_data, q, A_data, l, u, y_guess) -> tuple:
        """The arguments as contiguous float64 arrays of the pattern's sizes (the kernels do
        not bounds-check); ShapeError / NonFiniteError otherwise."""
        sizes = {"P_data": self._tag_P.size, "q": self.n, "A_data": self._a_row.size,
                 "l": self.m, "u": self.m, "y_guess": self.m}  # fmt: skip
        out = []
        for (name, size), arr in zip(sizes.items(), (P_data, q, A_data, l, u, y_guess),
                                     strict=True):  # fmt: skip
            arr = np.ascontiguousarray(arr, dtype=np.float64)
            if arr.shape != (size,):
                raise ShapeError(f"{name} must have shape ({size},), got {arr.shape}")
            out.append(arr)
        for name, arr in (("P_data", out[0]), ("q", out[1]), ("A_data", out[2]),
                          ("y_guess", out[5])):  # fmt: skip
            if not np.isfinite(arr).all():
                raise NonFiniteError(f"{name} holds NaN or inf")
        if np.isnan(out[3]).any() or np.isnan(out[4]).any():
            raise NonFiniteError("l and u may be infinite but not NaN")
        return tuple(out)


FREE, LOWER, UPPER, EQ = 0, 1, 2, 3
"""Row states of the active-set iteration."""


@njit(cache=True)
def _pdas(
    P_data, q, A_data, l, u, y_guess, state, sol, max_steps, refine_steps, delta, primal_tol,
    dual_tol, kd, src_P, tag_P, sigma_P, src_A, tag_A, a_row, src_D, tag_D, p_ptr, p_idx,
    a_ptr, a_idx, Ap, Ai, Ax, src, Lp, Li, Lx, D, perm, y, row_ptr, row_col, row_pos,
):  # fmt: skip
    """The active-set iteration from the guess's signs; ``sol = [x; y]``. Returns
    ``(steps, solved)``."""
    n, m = q.size, l.size
    for i in range(m):
        if l[i] == u[i]:
            state[i] = EQ
        elif y_guess[i] < 0.0 and np.isfinite(l[i]):
            state[i] = LOWER
        elif y_guess[i] > 0.0 and np.isfinite(u[i]):
            state[i] = UPPER
        else:
            state[i] = FREE
    rhs = np.empty(n + m)
    r = np.empty(n + m)
    dx = np.empty(n + m)
    a_vals = np.empty_like(A_data)
    for step in range(1, max_steps + 1):
        _fill_kkt(kd, src_P, tag_P, P_data, sigma_P, src_A, tag_A, A_data, a_row, state,
                  src_D, tag_D, delta, q, l, u, rhs, a_vals)  # fmt: skip
        if not ldl_factor(kd, Ap, Ai, Ax, src, Lp, Li, Lx, D, perm, y, row_ptr, row_col,
                          row_pos):  # fmt: skip
            return step, False
        ldl_solve(rhs, sol, Ap, Ai, Ax, src, Lp, Li, Lx, D, perm, y, row_ptr, row_col, row_pos)
        for i in range(n + m):
            if not np.isfinite(sol[i]):
                return step, False
        if _update_state(state, sol[:n], sol[n:], a_ptr, a_idx, A_data, l, u, primal_tol,
                         dual_tol) > 0:  # fmt: skip
            continue
        # The guess holds: refine against the unregularised system (sigma = 0, delta = 0 on
        # active rows; only now, the intermediate steps only decide the next active set),
        # then confirm the conditions on the refined solution.
        for _ in range(refine_steps):
            _kkt_residual(p_ptr, p_idx, P_data, a_ptr, a_idx, a_vals, state, rhs, sol, r)
            ldl_solve(r, dx, Ap, Ai, Ax, src, Lp, Li, Lx, D, perm, y, row_ptr, row_col,
                      row_pos)  # fmt: skip
            for i in range(n + m):
                sol[i] += dx[i]
        for i in range(n + m):
            if not np.isfinite(sol[i]):
                return step, False
        for i in range(m):
            if state[i] == FREE:
                sol[n + i] = 0.0
        if _update_state(state, sol[:n], sol[n:], a_ptr, a_idx, A_data, l, u, primal_tol,
                         dual_tol) == 0:  # fmt: skip
            return step, True
    return max_steps, False


@njit(cache=True)
def _fill_kkt(
    kd, src_P, tag_P, P_data, sigma_P, src_A, tag_A, A_data, a_row, state, src_D, tag_D, delta,
    q, l, u, rhs, a_vals,
):  # fmt: skip
    """KKT values (free rows zeroed, unit dual diagonal) and right-hand side ``[-q; b]``;
    ``a_vals`` receives ``A`` with the free rows zeroed."""
    n = q.size
    for k in range(a_vals.size):
        a_vals[k] = A_data[k] if state[a_row[k]] != FREE else 0.0
    for k in range(src_P.size):
        kd[src_P[k]] = P_data[tag_P[k]] + sigma_P[k]
    for k in range(src_A.size):
        kd[src_A[k]] = a_vals[tag_A[k]]
    for k in range(src_D.size):
        kd[src_D[k]] = -1.0 if state[tag_D[k]] == FREE else -delta
    for i in range(n):
        rhs[i] = -q[i]
    for i in range(l.size):
        s = state[i]
        rhs[n + i] = 0.0 if s == FREE else (u[i] if s == UPPER else l[i])


@njit(cache=True)
def _update_state(state, x, y, a_ptr, a_idx, a_val, l, u, primal_tol, dual_tol):
    """The primal-dual active-set update in place: active rows whose multiplier has the
    wrong sign are freed, free rows outside their bounds become active. Returns the number
    of rows changed (0: the KKT conditions hold)."""
    m = l.size
    ax = np.zeros(m)
    for j in range(a_ptr.size - 1):
        for p in range(a_ptr[j], a_ptr[j + 1]):
            ax[a_idx[p]] += a_val[p] * x[j]
    changed = 0
    for i in range(m):
        s = state[i]
        if (s == LOWER and y[i] > dual_tol) or (s == UPPER and y[i] < -dual_tol):
            state[i] = FREE
            changed += 1
        elif s == FREE:
            if ax[i] < l[i] - primal_tol:
                state[i] = LOWER
                changed += 1
            elif ax[i] > u[i] + primal_tol:
                state[i] = UPPER
                changed += 1
    return changed


@njit(cache=True)
def _kkt_residual(p_ptr, p_idx, p_val, a_ptr, a_idx, a_val, state, rhs, sol, r):
    """``r = rhs - K sol`` with ``K = [[P, A^T], [A, -E]]`` (``P`` given by its upper
    triangle, ``A`` with the free rows zeroed, ``E`` the identity on free rows)."""
    n = p_ptr.size - 1
    for i in range(rhs.size):
        r[i] = rhs[i]
    for i in range(state.size):
        if state[i] == FREE:
            r[n + i] += sol[n + i]
    for j in range(n):
        for p in range(p_ptr[j], p_ptr[j + 1]):
            i = p_idx[p]
            r[i] -= p_val[p] * sol[j]
            if i != j:
                r[j] -= p_val[p] * sol[i]
        for p in range(a_ptr[j], a_ptr[j + 1]):
            i = a_idx[p]
            r[n + i] -= a_val[p] * sol[j]
            r[j] -= a_val[p] * sol[n + i]


# --- the fixed-pattern LDL^T ---------------------------------------------------------------


class FixedPatternLDL:
    """LDL^T of symmetric matrices sharing one upper-triangular CSC pattern.

    Attributes:
        n: Matrix size.
        perm: Fill-reducing order (row ``a`` of the permuted matrix is row ``perm[a]``).
        src: For each entry of the permuted upper triangle (CSC order), the index of its value
            in the original pattern's data array.
    """

    def __init__(self, upper: sp.csc_matrix) -> None:
        upper = sp.csc_matrix(upper)
        n = upper.shape[0]
        if upper.shape != (n, n):
            raise ShapeError(f"the matrix must be square, got {upper.shape}")
        rows = upper.indices
        cols = np.repeat(np.arange(n), np.diff(upper.indptr))
        if np.any(rows > cols):
            raise ShapeError("the pattern must be upper triangular")
        self.n = n
        # The order: qdldl's AMD on the pattern (tags keep every entry nonzero).
        tagged = sp.csc_matrix(
            (np.arange(1, upper.nnz + 1, dtype=float), upper.indices, upper.indptr), (n, n)
        )
        ident = sp.eye(n, format="csc") * (upper.nnz + 1.0)  # a nonsingular stand-in diagonal
        self.perm = np.asarray(qdldl.Solver(tagged + ident, upper=True).factors()[2], np.int64)
        iperm = np.empty(n, np.int64)
        iperm[self.perm] = np.arange(n)
        a, b = iperm[rows], iperm[cols]
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        permuted = sp.coo_matrix(
            (np.arange(1, upper.nnz + 1, dtype=float), (lo, hi)), shape=(n, n)
        ).tocsc()
        if permuted.nnz != upper.nnz:
            raise ShapeError("internal: the permuted pattern lost entries")
        self.src = permuted.data.astype(np.int64) - 1
        self._Ap = permuted.indptr.astype(np.int64)
        self._Ai = permuted.indices.astype(np.int64)
        parent, lnz = _etree(n, self._Ap, self._Ai)
        self._Lp = np.zeros(n + 1, np.int64)
        self._Lp[1:] = np.cumsum(lnz)
        self._Li, self._row_ptr, self._row_col, self._row_pos = _symbolic(
            n, self._Ap, self._Ai, parent, self._Lp
        )
        self._Lx = np.zeros(int(self._Lp[-1]))
        self._D = np.zeros(n)
        self._Ax = np.zeros(upper.nnz)
        self._y = np.zeros(n)

    @property
    def arrays(self) -> tuple:
        """The arrays the numba functions :func:`ldl_factor` / :func:`ldl_solve` take."""
        return (self._Ap, self._Ai, self._Ax, self.src, self._Lp, self._Li, self._Lx, self._D,
                self.perm, self._y, self._row_ptr, self._row_col, self._row_pos)  # fmt: skip

    def factor(self, data: np.ndarray) -> bool:
        """Factorise the matrix with values ``data`` (the original pattern's order).
        Returns False on a zero pivot (the matrix is singular)."""
        data = np.ascontiguousarray(data, dtype=np.float64)
        if data.shape != (self.src.size,):
            raise ShapeError(f"data must have shape ({self.src.size},), got {data.shape}")
        return ldl_factor(data, *self.arrays)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """``x`` with ``K x = b`` for the last factorised ``K``. Shape: ``(n,) -> (n,)``."""
        b = np.ascontiguousarray(b, dtype=np.float64)
        if b.shape != (self.n,):
            raise ShapeError(f"b must have shape ({self.n},), got {b.shape}")
        x = np.empty(self.n)
        ldl_solve(b, x, *self.arrays)
        return x


@njit(cache=True)
def _etree(n, Ap, Ai):
    """Elimination tree (parent, -1 at roots) and the entry count of each column of ``L``."""
    parent = np.full(n, -1, np.int64)
    lnz = np.zeros(n, np.int64)
    flag = np.full(n, -1, np.int64)
    for k in range(n):
        flag[k] = k
        for p in range(Ap[k], Ap[k + 1]):
            i = Ai[p]
            while flag[i] != k:  # walk up from i to the root of its subtree, marking it
                if parent[i] == -1:
                    parent[i] = k
                lnz[i] += 1
                flag[i] = k
                i = parent[i]
    return parent, lnz


@njit(cache=True)
def _symbolic(n, Ap, Ai, parent, Lp):
    """Row indices of ``L`` and, per row ``k``, its pattern in topological order
    (``row_col[row_ptr[k]:row_ptr[k + 1]]``) with the position of each entry in ``L``."""
    nnz = Lp[n]
    Li = np.empty(nnz, np.int64)
    row_ptr = np.zeros(n + 1, np.int64)
    row_col = np.empty(nnz, np.int64)
    row_pos = np.empty(nnz, np.int64)
    flag = np.full(n, -1, np.int64)
    count = np.zeros(n, np.int64)
    pattern = np.empty(n, np.int64)
    out = 0
    for k in range(n):
        top = n
        flag[k] = k
        for p in range(Ap[k], Ap[k + 1]):
            i = Ai[p]
            length = 0
            while flag[i] != k:  # the path from i to k in the tree: row k's pattern
                pattern[length] = i
                length += 1
                flag[i] = k
                i = parent[i]
            while length > 0:  # pushed in reverse so the pattern ends topologically sorted
                top -= 1
                length -= 1
                pattern[top] = pattern[length]
        for t in range(top, n):
            i = pattern[t]
            pos = Lp[i] + count[i]
            Li[pos] = k
            count[i] += 1
            row_col[out] = i
            row_pos[out] = pos
            out += 1
        row_ptr[k + 1] = out
    return Li, row_ptr, row_col, row_pos


@njit(cache=True)
def ldl_factor(data, Ap, Ai, Ax, src, Lp, Li, Lx, D, perm, y, row_ptr, row_col, row_pos):
    """Numeric LDL^T of the permuted matrix; False on a zero pivot."""
    n = D.size
    for p in range(Ax.size):
        Ax[p] = data[src[p]]
    for k in range(n):
        y[k] = 0.0  # the scratch is shared with ldl_solve
    for k in range(n):
        dk = 0.0
        for p in range(Ap[k], Ap[k + 1]):  # scatter column k of the upper triangle
            i = Ai[p]
            if i == k:
                dk += Ax[p]
            else:
                y[i] += Ax[p]
        for t in range(row_ptr[k], row_ptr[k + 1]):
            i = row_col[t]
            pos = row_pos[t]
            yi = y[i]
            y[i] = 0.0
            if yi != 0.0:  # structural zeros are common (free rows of a KKT are zeroed)
                for p in range(Lp[i], pos):  # the entries of column i above row k
                    y[Li[p]] -= Lx[p] * yi
            l_ki = yi / D[i]
            dk -= l_ki * yi
            Lx[pos] = l_ki
        D[k] = dk
        if dk == 0.0:
            return False
    return True


@njit(cache=True)
def ldl_solve(b, x, Ap, Ai, Ax, src, Lp, Li, Lx, D, perm, y, row_ptr, row_col, row_pos):
    """``x = K^{-1} b`` from the last :func:`ldl_factor` (``y`` is scratch)."""
    n = D.size
    for a in range(n):
        y[a] = b[perm[a]]
    for j in range(n):
        yj = y[j]
        if yj != 0.0:
            for p in range(Lp[j], Lp[j + 1]):
                y[Li[p]] -= Lx[p] * yj
    for j in range(n):
        y[j] /= D[j]
    for j in range(n - 1, -1, -1):
        s = y[j]
        for p in range(Lp[j], Lp[j + 1]):
            s -= Lx[p] * y[Li[p]]
        y[j] = s
    for a in range(n):
        x[perm[a]] = y[a]
