"""Warm active-set QP steps (planners/active_set.py) against OSQP and the KKT conditions."""

from __future__ import annotations

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from planners import NavMPC
from planners.active_set import ActiveSetSettings, ActiveSetSolver
from planners.course import random_scene
from planners.osqp_sqp import OsqpSqpSettings
from planners.simulation import SimConfig, run_closed_loop
from torchref.exceptions import ConfigError, NonFiniteError, ShapeError


def _random_qp(rng, n=12, m_ineq=18, m_eq=3):
    """A strictly convex QP with equality rows, general inequalities and box rows."""
    L = rng.normal(size=(n, n))
    P = L @ L.T + 0.1 * np.eye(n)
    q = rng.normal(size=n)
    G = rng.normal(size=(m_ineq, n))
    E = rng.normal(size=(m_eq, n))
    A = np.vstack([E, G, np.eye(n)])
    x_feas = rng.normal(size=n) * 0.1
    e = E @ x_feas
    g = G @ x_feas
    l = np.concatenate([e, g - rng.uniform(0.0, 0.5, m_ineq), np.full(n, -0.6)])
    u = np.concatenate([e, np.where(rng.random(m_ineq) < 0.3, np.inf, g + 0.4), np.full(n, 0.6)])
    return sp.triu(sp.csc_matrix(P), format="csc"), q, sp.csc_matrix(A), l, u


def _osqp_solution(P, q, A, l, u):
    solver = osqp.OSQP()
    solver.setup(P, q, A, l, u, verbose=False, eps_abs=1e-10, eps_rel=1e-10, polishing=True,
                 max_iter=200000)  # fmt: skip
    res = solver.solve(raise_error=False)
    assert res.info.status == "solved"
    return res.x, res.y


def _kkt_residuals(P, q, A, l, u, x, y):
    """Stationarity, primal infeasibility and complementarity of ``(x, y)``."""
    Pf = (P + sp.triu(P, 1).T).toarray()
    Ad = A.toarray()
    ax = Ad @ x
    stat = np.max(np.abs(Pf @ x + q + Ad.T @ y))
    prim = max(np.max(l - ax), np.max(ax - u), 0.0)
    lo_gap = np.where(np.isfinite(l), ax - l, 0.0)
    hi_gap = np.where(np.isfinite(u), u - ax, 0.0)
    # y < 0 only at a finite lower bound, y > 0 only at a finite upper bound
    wrong_side = np.max(np.where(np.isfinite(l), 0.0, -np.minimum(y, 0.0))) + np.max(
        np.where(np.isfinite(u), 0.0, np.maximum(y, 0.0))
    )
    comp = np.max(-np.minimum(y, 0.0) * lo_gap) + np.max(np.maximum(y, 0.0) * hi_gap)
    return stat, prim, comp + wrong_side


@pytest.mark.parametrize("seed", range(6))
def test_exact_solution_from_a_correct_guess(seed):
    rng = np.random.default_rng(seed)
    P, q, A, l, u = _random_qp(rng)
    x_ref, y_ref = _osqp_solution(P, q, A, l, u)
    solver = ActiveSetSolver(P, A)
    # A guess with the right signs but wrong magnitudes (what shifted duals look like).
    guess = np.where(np.abs(y_ref) > 1e-6, y_ref * rng.uniform(0.3, 3.0, y_ref.size), 0.0)
    res = solver.solve(P.data, q, A.data, l, u, guess)
    assert res.solved and res.steps == 1
    np.testing.assert_allclose(res.x, x_ref, atol=1e-6)
    stat, prim, comp = _kkt_residuals(P, q, A, l, u, res.x, res.y)
    assert stat < 1e-9 and prim < 1e-9 and comp < 1e-9


@pytest.mark.parametrize("seed", range(6))
def test_a_solved_result_is_the_qp_solution_from_any_guess(seed):
    """From a zero or random guess the iteration may stop unsolved, but what it calls solved
    satisfies the QP's KKT conditions (so it is the unique solution)."""
    rng = np.random.default_rng(100 + seed)
    P, q, A, l, u = _random_qp(rng)
    x_ref, _ = _osqp_solution(P, q, A, l, u)
    solver = ActiveSetSolver(P, A, ActiveSetSettings(max_steps=20))
    solved = 0
    for guess in (np.zeros(A.shape[0]), rng.normal(size=A.shape[0])):
        res = solver.solve(P.data, q, A.data, l, u, guess)
        assert np.all(np.isfinite(res.x)) and np.all(np.isfinite(res.y))
        if res.solved:
            solved += 1
            np.testing.assert_allclose(res.x, x_ref, atol=1e-6)
            assert max(_kkt_residuals(P, q, A, l, u, res.x, res.y)) < 1e-8
    assert solved >= 1  # the zero guess (unconstrained start) converges on these small QPs


def test_wrong_guess_is_reported_not_returned():
    """A guess marking too many rows active (an inconsistent equality system) ends
    unsolved within max_steps, finite, so the caller can fall back."""
    rng = np.random.default_rng(7)
    P, q, A, l, u = _random_qp(rng)
    solver = ActiveSetSolver(P, A, ActiveSetSettings(max_steps=1))
    res = solver.solve(P.data, q, A.data, l, u, -np.ones(A.shape[0]))
    assert not res.solved and res.steps == 1
    assert np.all(np.isfinite(res.x))


def test_bad_settings_and_shapes_raise():
    with pytest.raises(ConfigError):
        ActiveSetSettings(max_steps=0)
    with pytest.raises(ConfigError):
        ActiveSetSettings(delta=0.0)
    with pytest.raises(ConfigError):
        OsqpSqpSettings(active_set_max_steps=-1)
    P = sp.csc_matrix(np.eye(3))
    with pytest.raises(ShapeError):
        ActiveSetSolver(P, sp.csc_matrix(np.ones((2, 4))))
    Pq, q, A, l, u = _random_qp(np.random.default_rng(0))
    solver = ActiveSetSolver(Pq, A)
    y = np.zeros(A.shape[0])
    with pytest.raises(ShapeError, match="q must have shape"):
        solver.solve(Pq.data, q[:-1], A.data, l, u, y)
    with pytest.raises(ShapeError, match="A_data"):
        solver.solve(Pq.data, q, A.data[:-1], l, u, y)
    with pytest.raises(NonFiniteError, match="q holds NaN"):
        solver.solve(Pq.data, np.where(np.arange(q.size) == 0, np.nan, q), A.data, l, u, y)
    with pytest.raises(NonFiniteError):
        solver.solve(Pq.data, q, A.data, np.full_like(l, np.nan), u, y)


def test_planner_with_active_set_steps_matches_osqp_only():
    """Closed loops on random scenes: the same plans (the active-set steps are exact QP
    solutions, OSQP's polished ones agree to ~1e-8), with most QPs solved without OSQP."""
    for seed in (1000, 1003):
        sc = random_scene(np.random.default_rng(seed))
        plans = {}
        for name, steps in (("osqp", 0), ("active", 3)):
            mpc = NavMPC(list(sc.obstacles), max_obstacles=8,
                         sqp=OsqpSqpSettings(active_set_max_steps=steps))  # fmt: skip
            counts = {"qp": 0, "osqp": 0}
            solve = mpc.solve

            def counted(*a, _solve=solve, _mpc=mpc, _counts=counts, **k):
                plan = _solve(*a, **k)
                paths = _mpc._solver.qp_paths
                _counts["qp"] += len(paths)
                _counts["osqp"] += sum(p != "active_set" for p in paths)
                return plan

            mpc.solve = counted
            res = run_closed_loop(mpc, sc, sim=SimConfig(max_time_s=6.0, seed=0,
                                                         keep_plans_every=1))  # fmt: skip
            plans[name] = res
            if steps:
                assert counts["osqp"] < 0.6 * counts["qp"], counts
        a, b = plans["osqp"], plans["active"]
        assert len(a.plans) == len(b.plans)
        np.testing.assert_allclose(b.z, a.z, atol=1e-4)
        for (_, pa), (_, pb) in zip(a.plans, b.plans, strict=True):
            np.testing.assert_allclose(pb.v, pa.v, atol=1e-4)
            assert pb.cost == pytest.approx(pa.cost, rel=1e-5)
