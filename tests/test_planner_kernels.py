"""planners.kernels (numba) against the numpy reference in tests/planner_reference.py.

Random problems over horizons N = 1, 5, 25 and K = 0, 1, 8 obstacle slots (ellipses,
half-planes with ``M = 0`` and unused slots ``M = 0, w = 0, c0 = 1e3``), with and without the
consistency term and its reference, with soft and hard DCBFs, and Hessian multipliers large
enough that the eigen projection is active. Plus invariants of the linearisation and the
kernels' type handling (each compiled once; other inputs converted, wrong shapes refused).
"""

from __future__ import annotations

import numpy as np
import pytest

from planners import Ellipse, HalfPlane, NavConfig, NavProblem, kernels, rollout
from planners.problem import UNUSED_SLOT_C0, obstacle_quadratic
from tests import planner_reference as ref
from torchref.exceptions import ShapeError

TOL = {"rtol": 1e-12, "atol": 1e-12}
SEEDS = (0, 1, 2)
HORIZONS = (1, 5, 25)
SLOTS = (0, 1, 8)


def _obstacles(rng, K: int) -> list:
    """K slots: for K = 8 three ellipses, two half-planes and three unused slots (shuffled);
    for K = 1 an ellipse, a half-plane or an unused slot depending on the draw."""

    def ellipse():
        return Ellipse(
            tuple(rng.uniform(-3, 3, 2)), tuple(rng.uniform(0.3, 1.2, 2)), rng.uniform(-3, 3)
        )

    def half_plane():
        n = rng.normal(size=2)
        return HalfPlane(tuple(n / np.linalg.norm(n)), rng.uniform(-4, 4))

    if K == 1:
        return [[ellipse, half_plane, lambda: None][rng.integers(3)]()]
    obs = [ellipse() for _ in range(3)] + [half_plane() for _ in range(2)] + [None] * (K - 5)
    return [obs[i] for i in rng.permutation(K)] if K else []


def _case(seed: int, N: int, K: int, consistency: bool = True, hard: bool = False):
    """A problem, its slot quadratic forms and a random (off-dynamics) point."""
    rng = np.random.default_rng(seed * 1000 + 10 * N + K)
    rc = (0.3, 0.1, 0.05) if consistency else (0.0, 0.0, 0.0)
    cfg = NavConfig(horizon=N, r_consistency=rc, slack_weight=None if hard else 1e3)
    pb = NavProblem(cfg, K)
    quad = obstacle_quadratic(_obstacles(rng, K))
    v = rng.uniform(-1.0, 1.0, size=(N, 3))  # line-search trials can leave the bounds
    z0 = np.array([*rng.uniform(-4, 4, 2), rng.uniform(-np.pi, np.pi)])
    z = rollout(z0, v, cfg.dt) + rng.normal(0.0, 0.1, (N + 1, 3))
    goal = np.array([*rng.uniform(-6, 6, 2), rng.uniform(-np.pi, np.pi)])
    v_ref = rng.uniform(-1.0, 1.0, size=(N, 3))
    return pb, quad, z0, z, v, goal, v_ref, rng


def test_slot_kinds_are_the_documented_quadratics():
    pb, (M, w, c0), *_ = _case(0, 5, 8)
    unused = c0 == UNUSED_SLOT_C0
    assert unused.sum() == 3 and np.all(M[unused] == 0.0) and np.all(w[unused] == 0.0)
    half = ~unused & np.all(M == 0.0, axis=(1, 2))
    assert half.sum() == 2 and np.all(np.linalg.norm(w[half], axis=1) > 0.0)


@pytest.mark.parametrize("N", HORIZONS)
@pytest.mark.parametrize("seed", SEEDS)
def test_rollout_matches_reference(seed, N):
    pb, _, z0, _, v, *_ = _case(seed, N, 0)
    z = rollout(z0, v, pb.config.dt)
    np.testing.assert_allclose(z, ref.rollout(z0, v, pb.config.dt), **TOL)
    assert z.shape == (N + 1, 3) and z.dtype == np.float64


@pytest.mark.parametrize("K", SLOTS)
@pytest.mark.parametrize("N", HORIZONS)
@pytest.mark.parametrize("seed", SEEDS)
def test_cost_dcbf_and_violation_match_reference(seed, N, K):
    for consistency in (False, True):
        for hard in (False, True):
            pb, quad, _, z, v, goal, v_ref, rng = _case(seed, N, K, consistency, hard)
            s = np.abs(rng.normal(size=N))
            for vr in (None, v_ref):
                for sl in (None, s):
                    J = pb.cost(z, v, goal, sl, v_ref=vr)
                    np.testing.assert_allclose(J, ref.cost(pb, z, v, goal, sl, v_ref=vr), **TOL)
                    assert isinstance(J, float)
                J, V = pb.cost_and_violation(z, v, goal, *quad, v_ref=vr)
                J_ref, V_ref = ref.cost_and_violation(pb, z, v, goal, *quad, v_ref=vr)
                np.testing.assert_allclose(J, J_ref, **TOL)
                np.testing.assert_allclose(V, V_ref, **TOL)
                assert V.shape == (N,) and np.all(V >= 0.0)
            g = pb.dcbf(z, *quad)
            np.testing.assert_allclose(g, ref.dcbf(pb, z, *quad), **TOL)
            assert g.shape == (N, K)


@pytest.mark.parametrize("K", SLOTS)
@pytest.mark.parametrize("seed", SEEDS)
def test_line_search_matches_the_python_backtracking(seed, K):
    """The kernel's backtracking against the loop it replaced in the SQP: the same trials,
    the same accepted step (or the same rejection), for merits to beat from easy to none."""
    N = 25
    pb, quad, z0, _, v, goal, v_ref, rng = _case(seed, N, K)
    dv = rng.normal(0.0, 0.2, (N, 3))
    J0, V0 = ref.cost_and_violation(pb, rollout(z0, v, pb.config.dt), v, goal, *quad)
    for phi in (J0 + 1e3, J0, J0 - 1e-3, -np.inf):
        for vr in (None, v_ref):
            rho = 10.0
            got = pb.line_search(z0, v, dv, phi, rho, 4, goal, *quad, v_ref=vr)
            tau, accepted, phi_full = 1.0, False, np.inf
            for _ in range(4):  # the former Python loop, on the reference functions
                v_try = v + tau * dv
                z_try = ref.rollout(z0, v_try, pb.config.dt)
                J_try, V_try = ref.cost_and_violation(pb, z_try, v_try, goal, *quad, v_ref=vr)
                phi_try = J_try + rho * float(np.sum(V_try))
                phi_full = phi_try if tau == 1.0 else phi_full
                if phi_try < phi:
                    accepted = True
                    break
                tau *= 0.5
            assert got[0] == tau and got[1] == accepted
            np.testing.assert_allclose(got[2:5], (phi_full, phi_try, J_try), **TOL)
            for a, b in zip(got[5:], (z_try, v_try, V_try), strict=True):
                np.testing.assert_allclose(a, b, **TOL)


def test_violation_is_active_somewhere():
    # the random cases above are not all trivially safe: some step violates a DCBF
    viol = [
        ref.cost_and_violation(pb, z, v, goal, *quad)[1].max()
        for pb, quad, _, z, v, goal, *_ in (_case(s, 25, 8) for s in SEEDS)
    ]
    assert max(viol) > 0.0


@pytest.mark.parametrize("K", SLOTS)
@pytest.mark.parametrize("N", HORIZONS)
@pytest.mark.parametrize("seed", SEEDS)
def test_linearise_matches_reference(seed, N, K):
    for consistency in (False, True):
        for hard in (False, True):
            pb, quad, z0, z, v, goal, v_ref, _ = _case(seed, N, K, consistency, hard)
            for vr in (None, v_ref):
                data = pb.linearise(z, v, z0, goal, *quad, v_ref=vr)
                want = ref.linearise(pb, z, v, z0, goal, *quad, v_ref=vr)
                for name, val in want.items():
                    got = getattr(data, name)
                    assert got.dtype == val.dtype and got.shape == val.shape, name
                    np.testing.assert_allclose(got, val, err_msg=name, **TOL)


def test_linearise_returns_fresh_arrays():
    pb, quad, z0, z, v, goal, *_ = _case(0, 5, 8)
    a = pb.linearise(z, v, z0, goal, *quad)
    a.l[:] = 7.0  # callers set the trust region in place
    a.u[:] = 7.0
    a.q[:] = 7.0
    b = pb.linearise(z, v, z0, goal, *quad)
    want = ref.linearise(pb, z, v, z0, goal, *quad)
    for name in ("l", "u", "q", "A_data"):
        np.testing.assert_allclose(getattr(b, name), want[name], err_msg=name, **TOL)
        assert not np.shares_memory(getattr(a, name), getattr(b, name)), name


@pytest.mark.parametrize("equal_inputs", (True, False))
@pytest.mark.parametrize("K", SLOTS)
@pytest.mark.parametrize("N", HORIZONS)
@pytest.mark.parametrize("seed", SEEDS)
def test_hessian_and_matvec_match_reference(seed, N, K, equal_inputs):
    # equal v_par / v_perp weights (the default) or not: the two paths of the eigen solver
    pb, _, _, z, v, _, _, rng = _case(seed, N, K, consistency=not equal_inputs)
    diag = pb.P.diagonal() + 0.01
    assert (diag[pb.n_z] == diag[pb.n_z + 1]) == equal_inputs
    # Multipliers from 0.1 to 100 per step: large ones make the block indefinite (step 0
    # always), small ones leave it above the floor (the last step when N > 1).
    y = rng.normal(size=(N, 3)) * 10.0 ** rng.uniform(-1, 2, size=(N, 1))
    y[0] = [100.0, -80.0, 5.0]
    if N > 1:
        y[-1] *= 1e-3
    raw = pb.hessian(z, v, y, diag, -np.inf)[2]  # unprojected blocks
    for floor in (0.05, 0.0, -np.inf):
        data, d, blocks = pb.hessian(z, v, y, diag, floor)
        data_r, d_r, blocks_r = ref.hessian(pb, z, v, y, diag, floor)
        # The projection differs from eigh's V max(w, floor) V^T by rounding relative to the
        # block's size (|entries| ~ |y| dt ~ 40 here): compare at 1e-12 of that size.
        atol = 1e-12 * max(1.0, float(np.max(np.abs(blocks_r))))
        np.testing.assert_allclose(data, data_r, rtol=1e-12, atol=atol)
        np.testing.assert_allclose(d, d_r, rtol=1e-12, atol=atol)
        np.testing.assert_allclose(blocks, blocks_r, rtol=1e-12, atol=atol)
        assert data.shape == data_r.shape and blocks.shape == (N, 3, 3)
        x = rng.normal(size=pb.n)
        hx = pb.hessian_matvec(d, blocks, x)
        np.testing.assert_allclose(
            hx, ref.hessian_matvec(pb, d_r, blocks_r, x), rtol=1e-12, atol=atol
        )
        if floor > -np.inf:
            assert np.all(np.linalg.eigvalsh(blocks) >= floor - atol)
            projected = np.linalg.eigvalsh(raw).min(axis=1) < floor
            assert projected[0] and (N == 1 or not projected[-1])  # both cases exercised
            # blocks already above the floor are returned as built
            np.testing.assert_array_equal(blocks[~projected], raw[~projected])


def test_hessian_matvec_equals_dense_product():
    pb, _, _, z, v, _, _, rng = _case(4, 25, 8)
    y = rng.normal(size=(25, 3)) * 30.0
    data, d, blocks = pb.hessian(z, v, y, pb.P.diagonal() + 0.1, 0.05)
    U = np.zeros((pb.n, pb.n))
    Hp = pb.H_pattern
    for j in range(pb.n):
        for e in range(Hp.indptr[j], Hp.indptr[j + 1]):
            U[Hp.indices[e], j] = data[e]
    H = U + np.triu(U, 1).T
    x = rng.normal(size=pb.n)
    np.testing.assert_allclose(pb.hessian_matvec(d, blocks, x), H @ x, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("K", SLOTS)
@pytest.mark.parametrize("N", HORIZONS)
def test_linearisation_is_exact_at_a_rollout(N, K):
    """At ``z_bar = rollout(z0, v_bar)``: ``z_bar[0] = z0``, ``A x_bar`` equals ``l = u`` on the
    init and dynamics rows, and on the DCBF rows ``A x_bar - l`` is the scaled residual."""
    pb, quad, z0, _, v, goal, *_ = _case(5, N, K)
    z = rollout(z0, v, pb.config.dt)
    np.testing.assert_array_equal(z[0], z0)
    data = pb.linearise(z, v, z0, goal, *quad)
    x_bar = pb.join(z, v, np.zeros(N))
    Ax = pb.A_matrix(data) @ x_bar
    rb = pb.rows
    for block in ("init", "dynamics"):
        np.testing.assert_allclose(Ax[rb[block]], data.l[rb[block]], rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(data.l[rb[block]], data.u[rb[block]])
    resid = (pb.dcbf(z, *quad) * data.dcbf_scale).ravel()
    np.testing.assert_allclose(Ax[rb["dcbf"]] - data.l[rb["dcbf"]], resid, rtol=1e-9, atol=1e-10)


def test_other_input_types_are_converted_not_recompiled():
    pb, quad, z0, z, v, goal, v_ref, _ = _case(1, 5, 8)
    dt = pb.config.dt
    want = ref.rollout(z0, v, dt)
    # a list, a Fortran-ordered and a strided array, int inputs, a read-only array
    v_f = np.asfortranarray(v)
    v_s = np.repeat(v, 2, axis=0)[::2]
    v_ro = v.copy()
    v_ro.flags.writeable = False
    for z0_, v_ in ((list(z0), v), (z0, v_f), (z0, v_s), (z0, v_ro)):
        np.testing.assert_allclose(rollout(z0_, v_, dt), want, **TOL)
    vi = np.ones((5, 3), dtype=int)
    np.testing.assert_allclose(rollout([0, 0, 0], vi, 1), ref.rollout(np.zeros(3), vi, 1.0), **TOL)
    np.testing.assert_allclose(
        pb.cost(np.asfortranarray(z), v_s, list(goal), v_ref=v_ref[::1]),
        ref.cost(pb, z, v, goal, v_ref=v_ref),
        **TOL,
    )
    M, w, c0 = quad
    J, V = pb.cost_and_violation(z, v_f, goal, M.transpose(0, 2, 1), w, c0)  # M symmetric
    np.testing.assert_allclose(V, ref.cost_and_violation(pb, z, v, goal, *quad)[1], **TOL)
    data = pb.linearise(np.asfortranarray(z), v_s, z0, goal, *quad)
    np.testing.assert_allclose(
        data.A_data, ref.linearise(pb, z, v, z0, goal, *quad)["A_data"], **TOL
    )
    y = np.asfortranarray(np.ones((5, 3)))
    h = pb.hessian(z, v, y, pb.P.diagonal(), 0)
    h_ref = ref.hessian(pb, z, v, y, pb.P.diagonal(), 0.0)
    np.testing.assert_allclose(h[0], h_ref[0], rtol=1e-12, atol=1e-12)
    # every kernel still has its one compiled signature
    for name in kernels.__all__:
        assert len(getattr(kernels, name).signatures) == 1, name


def test_shapes_are_checked():
    pb, quad, z0, z, v, goal, *_ = _case(2, 5, 8)
    dt = pb.config.dt
    with pytest.raises(ShapeError, match="z_bar/v_bar"):
        pb.linearise(z[:-1], v, z0, goal, *quad)
    with pytest.raises(ShapeError):
        rollout(z0, v[:, :2], dt)
    with pytest.raises(ShapeError):
        rollout(z0[:2], v, dt)
    M, w, c0 = quad
    with pytest.raises(ShapeError):
        pb.linearise(z, v, z0, goal, M[:7], w[:7], c0[:7])  # 7 slots for an 8-slot problem
    with pytest.raises(ShapeError):
        pb.dcbf(z, M, w[:7], c0)
    with pytest.raises(ShapeError):
        pb.cost_and_violation(z, v, goal, M, w, c0[:7])
    with pytest.raises(ShapeError):
        pb.cost(z, v, goal, v_ref=v[:4])
    with pytest.raises(ShapeError):
        pb.hessian(z, v[:4], v[:4], pb.P.diagonal(), 0.05)
    with pytest.raises(ShapeError):
        pb.hessian_matvec(pb.P.diagonal(), np.zeros((5, 3, 3)), np.zeros(3))
