"""The MPC's consistency term: the change of each input from the previous plan is penalised."""

from __future__ import annotations

import numpy as np
import pytest

from planners import Ellipse, NavConfig, NavMPC, NavProblem, rollout
from planners.problem import obstacle_quadratic
from torchref.exceptions import ConfigError

R_C = (0.5, 0.5, 10.0)
SMOOTH = {"r": (0.1, 0.1, 10.0), "r_consistency": R_C}


def test_the_qp_objective_is_the_cost_up_to_a_constant():
    # With z fixed, 1/2 x'Px + q'x and J(z, v) differ by a constant in v: the P diagonal is
    # 2 (r + r_c) and q_v = -2 r_c v_ref.
    cfg = NavConfig(horizon=6, r_consistency=R_C)
    pb = NavProblem(cfg, 1)
    rng = np.random.default_rng(0)
    z0, goal = np.zeros(3), np.array([3.0, 1.0, 0.2])
    v_ref = rng.uniform(cfg.v_min, cfg.v_max, (6, 3))
    z = rollout(z0, v_ref, cfg.dt)
    quad = obstacle_quadratic([Ellipse((9.0, 9.0), (0.5, 0.5))])
    data = pb.linearise(z, v_ref, z0, goal, *quad, v_ref=v_ref)
    P = pb.P.toarray()

    def qp(v):
        x = pb.join(z, v, np.zeros(6))
        return 0.5 * x @ P @ x + data.q @ x

    def gap(v):
        return qp(v) - pb.cost(z, v, goal, v_ref=v_ref)

    for _ in range(3):
        v = rng.uniform(cfg.v_min, cfg.v_max, (6, 3))
        assert gap(v) == pytest.approx(gap(v_ref), abs=1e-9)
    # Golden: one input 0.1 rad/s off the reference costs r_omega 0.01 + r_c 0.01 more.
    v = v_ref.copy()
    v[2, 2] += 0.1
    extra = pb.cost(z, v, goal, v_ref=v_ref) - pb.cost(z, v_ref, goal, v_ref=v_ref)
    expected = 0.05 * ((v_ref[2, 2] + 0.1) ** 2 - v_ref[2, 2] ** 2) + 10.0 * 0.01
    assert extra == pytest.approx(expected, rel=1e-12)


def test_weights_are_validated():
    with pytest.raises(ConfigError):
        NavConfig(r_consistency=(0.0, -1.0, 0.0))
    with pytest.raises(ConfigError):
        NavConfig(r_consistency=(0.0, float("nan"), 0.0))


def _first_inputs(mpc: NavMPC, noise: float) -> np.ndarray:
    # Re-plan every 0.8 s from the plan's own state two steps on, perturbed like a walking
    # robot's measured pose; return the two executed inputs of every plan.
    rng = np.random.default_rng(1)
    z, goal, out = np.array([0.0, 0.0, 0.0]), np.array([8.0, 0.0, 0.0]), []
    for _ in range(8):
        plan = mpc.solve(z, goal)
        out.append(plan.v[:2])
        z = plan.z[2] + rng.normal(0.0, noise, 3)
    return np.concatenate(out)


def _replan_change(mpc: NavMPC, noise: float = 0.05) -> float:
    # Mean |omega| change where consecutive plans overlap: plan k's steps 2-3 (what it would
    # do after the 0.8 s re-plan period) against plan k+1's steps 0-1 (what is executed).
    rng = np.random.default_rng(1)
    z, goal, prev, change = np.zeros(3), np.array([8.0, 0.0, 0.0]), None, []
    for _ in range(10):
        plan = mpc.solve(z, goal)
        if prev is not None:
            change.append(np.abs(plan.v[:2, 2] - prev.v[2:4, 2]).mean())
        prev, z = plan, plan.z[2] + rng.normal(0.0, noise, 3)
    return float(np.mean(change))


@pytest.mark.parametrize("solver", ["osqp", "ipopt"])
def test_consistency_keeps_consecutive_plans_together(solver):
    obstacles = [Ellipse((3.0, 0.25), (0.7, 0.7)), Ellipse((6.0, -0.4), (0.6, 0.6))]
    paper = _replan_change(NavMPC(obstacles, solver=solver))
    consistent = _replan_change(NavMPC(obstacles, solver=solver, r_consistency=R_C))
    # Measured 0.061 -> 0.040 rad/s (OSQP) and 0.063 -> 0.049 (IPOPT).
    assert consistent < 0.85 * paper, (consistent, paper)


@pytest.mark.parametrize("solver", ["osqp", "ipopt"])
def test_the_navigation_weights_smooth_the_executed_yaw_rate(solver):
    obstacles = [Ellipse((3.0, 0.25), (0.7, 0.7)), Ellipse((6.0, -0.4), (0.6, 0.6))]
    paper = _first_inputs(NavMPC(obstacles, solver=solver), 0.05)
    smooth = _first_inputs(NavMPC(obstacles, solver=solver, **SMOOTH), 0.05)
    # The executed yaw-rate sequence changes less from one 0.4 s step to the next.
    jerk_paper = np.abs(np.diff(paper[:, 2])).mean()
    jerk_smooth = np.abs(np.diff(smooth[:, 2])).mean()
    assert jerk_smooth < 0.6 * jerk_paper, (jerk_smooth, jerk_paper)


def test_both_solvers_agree_with_the_term():
    obstacles = [Ellipse((3.0, 0.25), (0.7, 0.7))]
    goal = np.array([6.0, 0.0, 0.0])
    plans = {}
    for solver in ("osqp", "ipopt"):
        mpc = NavMPC(obstacles, solver=solver, **SMOOTH)
        first = mpc.solve(np.zeros(3), goal)
        plans[solver] = mpc.solve(first.z[2], goal, guess=first)
    # From the same state and guess (hence the same v_ref) the costs agree within 2 %.
    c_o, c_i = plans["osqp"].cost, plans["ipopt"].cost
    assert abs(c_o - c_i) <= 0.02 * c_i, (c_o, c_i)
