"""Fixed-pattern sparse LDL^T (planners/active_set.py) against dense solves and scipy."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spl

from planners.active_set import FixedPatternLDL
from torchref.exceptions import ShapeError


def _quasi_definite(rng, n=40, m=25, density=0.15):
    """``[[H, A^T], [A, -D]]`` with ``H`` and ``D`` positive definite (sparse)."""
    H = sp.random(n, n, density=density, random_state=rng)
    H = H @ H.T + sp.eye(n)
    A = sp.random(m, n, density=density, random_state=rng)
    D = sp.diags(rng.uniform(0.1, 2.0, m))
    return sp.bmat([[H, A.T], [A, -D]], format="csc")


@pytest.mark.parametrize("seed", range(5))
def test_solves_match_scipy_for_new_values_on_the_same_pattern(seed):
    rng = np.random.default_rng(seed)
    K = _quasi_definite(rng)
    upper = sp.triu(K, format="csc")
    ldl = FixedPatternLDL(upper)
    diag = upper.indices == np.repeat(np.arange(K.shape[0]), np.diff(upper.indptr))
    primal = upper.indices < 40
    for _ in range(3):
        # New values on the same pattern (the upper triangle defines the symmetric matrix);
        # a larger diagonal keeps the blocks definite.
        data = upper.data * rng.uniform(0.5, 1.5, upper.nnz)
        data[diag & primal] += 10.0
        data[diag & ~primal] -= 1.0
        assert ldl.factor(data)
        b = rng.normal(size=K.shape[0])
        full = sp.csc_matrix((data, upper.indices, upper.indptr), upper.shape)
        full = (full + sp.triu(full, 1).T).tocsc()
        np.testing.assert_allclose(ldl.solve(b), spl.spsolve(full, b), rtol=1e-9, atol=1e-10)


def test_factors_reproduce_the_matrix_with_explicit_zeros():
    """Zero values on the pattern (what the active-set steps write for free rows) are fine."""
    rng = np.random.default_rng(3)
    K = _quasi_definite(rng)
    upper = sp.triu(K, format="csc")
    ldl = FixedPatternLDL(upper)
    data = upper.data.copy()
    off = np.flatnonzero(upper.indices != np.repeat(np.arange(K.shape[0]), np.diff(upper.indptr)))
    data[off[::3]] = 0.0  # a third of the off-diagonal entries become exact zeros
    assert ldl.factor(data)
    full = sp.csc_matrix((data, upper.indices, upper.indptr), upper.shape)
    full = (full + sp.triu(full, 1).T).toarray()
    b = rng.normal(size=K.shape[0])
    np.testing.assert_allclose(full @ ldl.solve(b), b, atol=1e-9)


def test_singular_matrix_is_reported_and_bad_patterns_raise():
    upper = sp.csc_matrix(np.array([[1.0, 1.0], [0.0, 1.0]]))
    ldl = FixedPatternLDL(upper)
    assert not ldl.factor(np.array([1.0, 1.0, 1.0]))  # [[1, 1], [1, 1]] is singular
    with pytest.raises(ShapeError):
        FixedPatternLDL(sp.csc_matrix(np.array([[1.0, 0.0], [1.0, 1.0]])))  # lower triangle
    with pytest.raises(ShapeError):
        FixedPatternLDL(sp.csc_matrix(np.ones((2, 3))))
    with pytest.raises(ShapeError):
        ldl.factor(np.ones(2))  # the pattern has 3 entries
    with pytest.raises(ShapeError):
        ldl.solve(np.ones(3))
