"""The planner's solver registry and QP back ends: recorded closed-loop QPs replayed through
every back end agree with each other and satisfy the QP's optimality conditions; the SQP
plans the same on each; a new solver plugs into NavMPC by registration alone."""

from __future__ import annotations

from typing import get_type_hints

import numpy as np
import pytest

from planners import NavConfig, NavMPC, NavProblem, OsqpSqpSettings, register_plan_solver
from planners.course import random_scene
from planners.osqp_sqp import OsqpSqpSolver
from planners.qp_backends import (
    QP_BACKENDS,
    BackendSettings,
    Condenser,
    kkt_residuals,
    make_backend,
)
from planners.qp_record import QPRecording, replay
from planners.simulation import SimConfig, run_closed_loop
from planners.solvers import make_plan_solver, plan_solver_names, unregister_plan_solver
from torchref.exceptions import ConfigError


@pytest.fixture(scope="module")
def recording() -> QPRecording:
    rec = QPRecording()
    for seed in (1000, 1001):
        sc = random_scene(np.random.default_rng(seed))
        mpc = NavMPC(list(sc.obstacles), max_obstacles=8)
        rec.attach(mpc)
        run_closed_loop(mpc, sc, sim=SimConfig(max_time_s=5.0, seed=0, keep_plans_every=0))
    return rec


def test_the_recording_holds_the_loops_qps_with_their_warm_starts(recording):
    assert len(recording) >= 10 and set(recording.stream) == {0, 1}
    # Re-plan indices grow along the recording; the first QP of each stream has no duals.
    assert recording.replan == sorted(recording.replan)
    first = [recording.stream.index(s) for s in (0, 1)]
    assert not any(recording.qps[i].warm_duals for i in first)
    assert any(qp.warm_duals for qp in recording.qps)


def test_condensing_keeps_the_equality_rows_and_the_optimum(recording):
    """The condensed QP's solution, expanded, satisfies the full QP's KKT conditions."""
    pb = recording.problems[0]
    cd = Condenser(pb)
    assert len(cd.eq) == pb.n_z  # initial state plus dynamics: one row per state
    daqp = make_backend("daqp", pb, OsqpSqpSettings())
    for qp in [q for q, st in zip(recording.qps, recording.stream, strict=True) if st == 0][:8]:
        sol = daqp.solve(qp)
        assert sol.status == "solved"
        primal, dual, comp = kkt_residuals(pb, qp, sol.x, sol.y)
        assert primal <= 1e-7 and dual <= 1e-6 and comp <= 1e-6, (primal, dual, comp)


@pytest.mark.parametrize("name", sorted(QP_BACKENDS))
def test_every_back_end_solves_the_recorded_qps_like_daqp(recording, name):
    """DAQP's solutions are exact (KKT residuals ~1e-14, the test above); an exact solution of
    any back end equals them, ADMM's (OSQP unpolished, the active set's OSQP fallback) and
    ProxQP's at its tolerance are within 1e-2 of them in the inputs."""
    settings = OsqpSqpSettings()
    ref = replay(recording, "daqp", settings)
    rows = replay(recording, name, settings)
    n_z, n_v = recording.problems[0].n_z, recording.problems[0].n_v
    exact = 0
    for r, b in zip(rows, ref, strict=True):
        assert r.status != "failed" and b.status == "solved"
        diff = np.abs(r.x[n_z : n_z + n_v] - b.x[n_z : n_z + n_v]).max()
        assert diff <= (1e-6 if r.exact else 1e-2), (name, r.exact, diff)
        exact += r.exact
    assert max(r.primal for r in rows) <= 1e-3
    if name in ("active_set_daqp", "daqp"):
        assert exact == len(rows)


@pytest.mark.parametrize("name", ["active_set_daqp", "daqp", "proxqp"])
def test_the_sqp_plans_the_same_on_the_dense_back_ends(name):
    sc = random_scene(np.random.default_rng(1002))
    plans = {}
    for backend in ("active_set", name):
        mpc = NavMPC(list(sc.obstacles), max_obstacles=8,
                     sqp=OsqpSqpSettings(qp_backend=backend))  # fmt: skip
        plans[backend] = [mpc.solve(sc.start, sc.waypoints[0]) for _ in range(3)]
    for a, b in zip(plans["active_set"], plans[name], strict=True):
        assert a.status == b.status == "solved"
        # The SQP stops at its own tolerances (step 1e-3, a polished step below 0.1), so QP
        # steps of different accuracy end at nearby iterates: costs within 0.1 %.
        assert b.cost == pytest.approx(a.cost, rel=1e-3)
        np.testing.assert_allclose(b.v, a.v, atol=0.05)


def test_registry_errors_and_a_registered_solver_plugs_in():
    with pytest.raises(ConfigError, match="solver must be one of"):
        NavMPC([], solver="nope")
    with pytest.raises(ConfigError, match="qp_backend"):
        OsqpSqpSettings(qp_backend="nope")
    with pytest.raises(ConfigError, match="unknown qp_backend"):
        make_backend("nope", None, OsqpSqpSettings())
    with pytest.raises(ConfigError, match="takes OsqpSqpSettings"):
        make_plan_solver("osqp", NavProblem(NavConfig(), 0), object())
    calls, settings = [], []

    class Counting(OsqpSqpSolver):
        def __init__(self, problem, st=None):
            settings.append(st)
            super().__init__(problem, st)

        def solve(self, *a, **k):
            calls.append(1)
            return super().solve(*a, **k)

    register_plan_solver("counting_sqp", Counting, OsqpSqpSettings)
    try:
        assert "counting_sqp" in plan_solver_names()
        plan = NavMPC([], solver="counting_sqp").solve(np.zeros(3), np.array([2.0, 0.0, 0.0]))
        # The per-solver keyword that predates the registry still reaches the solver.
        legacy = OsqpSqpSettings(max_iter=2)
        NavMPC([], solver="counting_sqp", sqp=legacy).solve(np.zeros(3), np.array([1.0, 0, 0]))
    finally:
        unregister_plan_solver("counting_sqp")
    assert "counting_sqp" not in plan_solver_names()
    assert plan.status == "solved" and plan.solver == "counting_sqp" and calls
    assert settings == [None, legacy]


def test_the_sqp_settings_carry_every_field_a_back_end_reads():
    # The back ends read their settings through a protocol (no import of the SQP module).
    hints = get_type_hints(BackendSettings)
    assert len(hints) == 10
    st = OsqpSqpSettings()
    for name, kind in hints.items():
        assert isinstance(getattr(st, name), kind), name
