"""Sparse LDL^T factorisation of a quasi-definite matrix with a fixed pattern, in numba.

Why our own and not qdldl (OSQP's, used here before): the active-set QP steps of
:mod:`planners.active_set` refactorise one ~500 x 500 KKT matrix (~1,700 entries) two or three
times per QP. qdldl's Python binding costs ~22 us per refactorisation (most of it converting
the scipy matrix) plus ~9 us per solve, and it cannot be called from numba, so every step
went back to Python. Here the symbolic part (ordering, elimination tree, column counts) is
done once and the numeric factorisation and the solves are numba functions that the whole
active-set iteration calls without leaving compiled code.

The algorithm is the classic up-looking LDL^T: row ``k`` of ``L`` is a sparse triangular
solve whose pattern is the path of the elimination tree from each entry of column ``k`` of
the upper triangle (T. A. Davis, "Algorithm 849: a concise sparse Cholesky factorization
package", ACM TOMS 31(4), 2005). Quasi-definite matrices (``[[P + sigma I, A^T], [A, -D]]``
with ``P + sigma I`` and ``D`` positive definite) factor stably in any symmetric order, so
no pivoting is needed; the fill-reducing order is qdldl's AMD permutation, taken once.
"""

from __future__ import annotations

import numpy as np
import qdldl
import scipy.sparse as sp
from numba import njit

from torchref.exceptions import ShapeError

__all__ = ["FixedPatternLDL"]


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
        self._parent, lnz = _etree(n, self._Ap, self._Ai)
        self._Lp = np.zeros(n + 1, np.int64)
        self._Lp[1:] = np.cumsum(lnz)
        nnz_l = int(self._Lp[-1])
        self._Li = np.zeros(nnz_l, np.int64)
        self._Lx = np.zeros(nnz_l)
        self._D = np.zeros(n)
        self._Ax = np.zeros(upper.nnz)
        self._work = (np.zeros(n), np.zeros(n, np.int64), np.zeros(n, np.int64),
                      np.zeros(n, np.int64))  # fmt: skip

    @property
    def arrays(self) -> tuple:
        """The arrays the numba functions :func:`ldl_factor` / :func:`ldl_solve` take."""
        return (self._Ap, self._Ai, self._Ax, self.src, self._parent, self._Lp, self._Li,
                self._Lx, self._D, self.perm, *self._work)  # fmt: skip

    def factor(self, data: np.ndarray) -> bool:
        """Factorise the matrix with values ``data`` (the original pattern's order).
        Returns False on a zero pivot (the matrix is singular)."""
        return ldl_factor(data, *self.arrays)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """``x`` with ``K x = b`` for the last factorised ``K``. Shape: ``(n,) -> (n,)``."""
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
def ldl_factor(data, Ap, Ai, Ax, src, parent, Lp, Li, Lx, D, perm, y, pattern, flag, count):
    """Numeric LDL^T of the permuted matrix; False on a zero pivot."""
    n = D.size
    for p in range(Ax.size):
        Ax[p] = data[src[p]]
    for k in range(n):
        y[k] = 0.0
        top = n
        flag[k] = k
        count[k] = 0
        for p in range(Ap[k], Ap[k + 1]):
            i = Ai[p]
            y[i] += Ax[p]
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
        D[k] = y[k]
        y[k] = 0.0
        for t in range(top, n):
            i = pattern[t]
            yi = y[i]
            y[i] = 0.0
            end = Lp[i] + count[i]
            if yi != 0.0:  # structural zeros are common (free rows of a KKT are zeroed)
                for p in range(Lp[i], end):
                    y[Li[p]] -= Lx[p] * yi
            l_ki = yi / D[i]
            D[k] -= l_ki * yi
            Li[end] = k
            Lx[end] = l_ki
            count[i] += 1
        if D[k] == 0.0:
            return False
    return True


@njit(cache=True)
def ldl_solve(b, x, Ap, Ai, Ax, src, parent, Lp, Li, Lx, D, perm, y, pattern, flag, count):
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
