"""NavMPC behaviour: API, warm starts, OSQP vs IPOPT, safety, heading wrap, recovery, errors."""

from __future__ import annotations

import numpy as np
import pytest

from planners import Ellipse, HalfPlane, NavMPC, OsqpSqpSettings, rollout, wrap_angle
from planners.course import Course, default_course, random_scene
from planners.simulation import SimConfig, run_closed_loop
from torchref.exceptions import ConfigError, NonFiniteError, ShapeError

pytestmark = pytest.mark.slow

PAPER = dict(
    horizon=25, dt=0.4, q_xy=1.0, q_theta=0.5, r=(0.1, 0.1, 0.05), alpha=0.2, delta=0.05,
    v_min=(-0.3, -0.2, -0.8), v_max=(0.8, 0.2, 0.8),
)  # fmt: skip
OBS = [Ellipse((2.0, 0.3), (0.6, 0.4), 0.3), Ellipse((4.0, -1.0), (0.5, 0.5)),
       HalfPlane((0.0, -1.0), -2.0)]  # fmt: skip


def _dense_h_min(obstacles, z, num=10):
    """Smallest h along the piecewise-linear path through the plan states (not just knots)."""
    t = np.linspace(0.0, 1.0, num, endpoint=False)
    pts = (z[:-1, None, :2] * (1 - t)[None, :, None] + z[1:, None, :2] * t[None, :, None]).reshape(
        -1, 2
    )
    pts = np.vstack([pts, z[-1:, :2]])
    return min(float(np.min(ob.h(pts))) for ob in obstacles)


@pytest.mark.parametrize("solver", ["osqp", "ipopt"])
def test_api_and_plan_consistency(solver):
    mpc = NavMPC(OBS, solver=solver, **PAPER)
    z0, goal = np.array([0.0, 0.0, 0.3]), np.array([6.0, 0.0, 0.0])
    plan = mpc.solve(z0, goal)
    assert plan.z.shape == (26, 3) and plan.v.shape == (25, 3)
    np.testing.assert_array_equal(plan.z[0], z0)
    np.testing.assert_allclose(plan.z, rollout(z0, plan.v, 0.4), atol=1e-12)
    assert np.all(plan.v >= np.array(PAPER["v_min"]) - 1e-9)
    assert np.all(plan.v <= np.array(PAPER["v_max"]) + 1e-9)
    assert plan.status in ("solved", "max_iter")
    assert np.isfinite(plan.cost) and plan.solve_time_s > 0.0
    assert _dense_h_min(OBS, plan.z) >= 0.0
    # the plan heads for the goal: its end is much closer than the start (6 m away)
    assert np.hypot(*(plan.z[-1, :2] - goal[:2])) < 0.5


def test_warm_start_reset_and_set_obstacles():
    mpc = NavMPC(OBS, **PAPER)
    z0, goal = np.zeros(3), np.array([6.0, 0.0, 0.0])
    cold = mpc.solve(z0, goal)
    warm = mpc.solve(z0, goal)  # same state: the previous plan is already optimal
    assert warm.iterations <= 2 < cold.iterations
    np.testing.assert_allclose(warm.cost, cold.cost, rtol=2e-3)
    mpc.reset()
    again = mpc.solve(z0, goal)
    assert again.iterations == cold.iterations
    np.testing.assert_allclose(again.cost, cold.cost, rtol=1e-9)
    # replacing the obstacles: a block straight ahead is avoided
    block = Ellipse((3.0, 0.05), (0.7, 0.7))
    mpc.set_obstacles([block])
    plan = mpc.solve(z0, goal)
    assert len(mpc.obstacles) == 1
    assert _dense_h_min([block], plan.z) >= 0.0
    # empty obstacle list is allowed: straight to the goal
    mpc.set_obstacles([])
    free = mpc.solve(z0, goal)
    assert free.status == "solved" and np.max(np.abs(free.z[:, 1])) < 1e-3


def test_osqp_cost_matches_ipopt_on_random_scenes():
    """20 scenes, short receding-horizon runs; at each re-plan both solvers start from the
    same state and the same warm start (the previous OSQP plan). The SQP runs in its default
    (real-time) mode, which iterates to its convergence test."""
    ratios, h_mins = [], []
    for seed in range(20):
        sc = random_scene(np.random.default_rng(seed))
        goal = sc.waypoints[0]
        osqp_mpc = NavMPC(list(sc.obstacles), **PAPER)
        ipopt_mpc = NavMPC(list(sc.obstacles), solver="ipopt", **PAPER)
        z = sc.start.copy()
        prev = osqp_mpc.solve(z, goal)
        executed = [prev.z[:3]]
        for _ in range(2):
            z = prev.z[2]  # execute two steps (the 0.8 s re-plan period) exactly
            plan = osqp_mpc.solve(z, goal)
            ref = ipopt_mpc.solve(z, goal, guess=prev)
            assert ref.status == "solved" and plan.status == "solved"
            ratios.append(plan.cost / ref.cost)
            executed.append(plan.z[:3])
            prev = plan
        path = np.vstack(executed + [prev.z])
        h_mins.append(_dense_h_min(sc.obstacles, path))
    ratios = np.array(ratios)
    assert ratios.size == 40
    assert np.all(ratios <= 1.01), ratios.max()
    assert np.all(ratios >= 0.95)  # IPOPT is not much worse either (same local problem)
    assert min(h_mins) >= 0.0


def test_default_mode_converges_on_the_default_course():
    """The default policy (iterate to the convergence test, capped) ends fewer than 10 % of
    the default course's re-plans at the cap (the issue's bound; the former one-iteration
    real-time mode ended 102 of 124 there) and stays outside every obstacle."""
    course = default_course()
    mpc = NavMPC(list(course.obstacles), max_obstacles=8)
    sim = SimConfig(max_time_s=200.0, seed=0, keep_plans_every=0)
    res = run_closed_loop(mpc, course, sim=sim)
    assert res.reached_goal and res.min_h >= 0.0
    assert res.statuses.count("max_iter") < 0.1 * len(res.statuses)
    assert set(res.statuses) <= {"solved", "max_iter", "solved_inaccurate"}


def test_closed_loop_with_plant_noise_is_safe():
    for seed in range(3):
        sc = random_scene(np.random.default_rng(100 + seed))
        res = run_closed_loop(NavMPC(list(sc.obstacles), **PAPER), sc,
                              sim=SimConfig(max_time_s=40.0, seed=seed))  # fmt: skip
        assert res.reached_goal
        assert res.min_h >= 0.0 and res.min_clearance_m >= 0.0


def _turn_in_place(z0, goal, solver="osqp", solves=6):
    mpc = NavMPC([], solver=solver, **PAPER)
    z = np.asarray(z0, float)
    total = 0.0
    for _ in range(solves):
        plan = mpc.solve(z, goal)
        total += float(np.sum(np.abs(np.diff(plan.z[:3, 2]))))
        z = plan.z[2].copy()
        z[2] = wrap_angle(z[2])
    return z, total


@pytest.mark.parametrize("solver", ["osqp", "ipopt"])
def test_heading_wrap(solver):
    # across the +-pi seam: start at pi - 0.2, goal at -pi + 0.1: the short way is +0.3 rad
    z, turned = _turn_in_place([0.0, 0.0, np.pi - 0.2], np.array([0.0, 0.0, -np.pi + 0.1]), solver)
    assert abs(wrap_angle(z[2] - (-np.pi + 0.1))) < 0.02
    assert turned < 0.3 + 0.05
    # facing away: goal heading +pi and -pi are the same pose, turning pi at most
    for goal_th in (np.pi, -np.pi):
        z, turned = _turn_in_place([0.0, 0.0, 0.0], np.array([0.0, 0.0, goal_th]), solver, 8)
        assert abs(wrap_angle(z[2] - np.pi)) < 0.05
        assert turned < np.pi + 0.1
    a = NavMPC([], **PAPER).solve(np.array([1.0, 0.0, 0.5]), np.array([-2.0, 1.0, np.pi]))
    b = NavMPC([], **PAPER).solve(np.array([1.0, 0.0, 0.5]), np.array([-2.0, 1.0, -np.pi]))
    np.testing.assert_allclose(a.cost, b.cost, rtol=1e-9)


@pytest.mark.parametrize("solver", ["osqp", "ipopt"])
def test_start_inside_obstacle_recovers(solver):
    ell = Ellipse((0.3, 0.0), (1.0, 0.8))
    z0 = np.array([0.0, 0.1, 0.0])
    assert ell.h(z0[:2]) < 0
    plan = NavMPC([ell], solver=solver, **PAPER).solve(z0, np.array([5.0, 0.0, 0.0]))
    assert plan.status == "infeasible_recovered"
    assert np.all(np.isfinite(plan.v)) and np.max(plan.slack) > 0.0
    assert ell.h(plan.z[-1, :2]) > 0.0  # the recovery plan ends outside
    if solver == "osqp":
        course = Course((ell,), (ell,), z0, np.array([[5.0, 0.0, 0.0]]), 0.0)
        res = run_closed_loop(NavMPC([ell], **PAPER), course, sim=SimConfig(max_time_s=30.0))
        h = ell.h(res.z[:, :2])
        first_out = int(np.argmax(h >= 0.0))
        assert h[first_out] >= 0.0 and res.t[first_out] < 5.0
        assert np.all(h[first_out:] >= 0.0)  # once out, it stays out
        assert res.reached_goal


def test_unreachable_goal_stops_safely():
    wall = HalfPlane((-1.0, 0.0), -3.0)  # x <= 3 is safe; the goal at x = 5 lies behind it
    ell = Ellipse((1.5, 1.0), (0.4, 0.4))
    course = Course((wall, ell), (wall, ell), np.zeros(3), np.array([[5.0, 0.0, 0.0]]), 0.0)
    res = run_closed_loop(NavMPC([wall, ell], **PAPER), course,
                          sim=SimConfig(max_time_s=30.0))  # fmt: skip
    assert not res.reached_goal
    assert res.min_h >= 0.0
    last = res.t > res.t[-1] - 5.0
    assert np.max(np.abs(res.z[last, 0] - res.z[-1, 0])) < 0.05  # at rest in the last 5 s
    assert np.all(np.isfinite(res.cmd)) and np.abs(res.cmd[-1, 0]) < 0.1
    # it waits just in front of the wall: the DCBF's steady state is h >= delta / alpha
    assert 2.0 < res.z[-1, 0] < 3.0 - 0.05 / 0.2 + 0.05


def test_bad_input_typed_errors():
    mpc = NavMPC(OBS, **PAPER)
    goal = np.array([1.0, 0.0, 0.0])
    with pytest.raises(NonFiniteError, match="z0"):
        mpc.solve(np.array([np.nan, 0.0, 0.0]), goal)
    with pytest.raises(NonFiniteError, match="goal"):
        mpc.solve(np.zeros(3), np.array([1.0, np.inf, 0.0]))
    with pytest.raises(ShapeError, match="z0"):
        mpc.solve(np.zeros(2), goal)
    with pytest.raises(ConfigError, match="horizon"):
        NavMPC(OBS, horizon=0)
    with pytest.raises(ConfigError, match="solver"):
        NavMPC(OBS, solver="qpoases")
    with pytest.raises(ShapeError, match="obstacles"):
        NavMPC([(1.0, 2.0)])
    # the failed calls left the planner usable and it never returns NaN
    plan = mpc.solve(np.zeros(3), goal)
    assert np.all(np.isfinite(plan.v)) and np.all(np.isfinite(plan.z))


@pytest.mark.parametrize("solver", ["osqp", "ipopt"])
def test_hard_dcbf_inside_obstacle_leaves_or_backs_off(solver):
    ell = Ellipse((0.0, 0.0), (1.0, 1.0))
    mpc = NavMPC([ell], slack_weight=None, solver=solver, **PAPER)
    z0 = np.array([0.05, 0.0, 0.0])
    plan = mpc.solve(z0, np.array([4.0, 0.0, 0.0]))
    assert np.all(np.isfinite(plan.v))
    np.testing.assert_allclose(plan.z, rollout(z0, plan.v, 0.4), atol=1e-12)
    inside = np.minimum(ell.h(plan.z[:, :2]), 0.0)
    assert np.all(np.diff(inside) >= -1e-12)  # out, never deeper on the way
    h = ell.h(plan.z[:, :2])
    if solver == "osqp":  # the elastic QPs give a recovery plan that leaves the obstacle
        assert plan.status == "infeasible_recovered" and h[-1] > 0.0
    else:  # IPOPT finds the hard problem infeasible: back off along the gradient (+x), rest
        assert plan.status == "backoff" and np.all(plan.v[2:] == 0.0)
        assert plan.v[0, 0] == PAPER["v_max"][0] and plan.v[0, 1] == 0.0


def test_ipopt_warm_start_uses_fewer_iterations():
    mpc = NavMPC(OBS, solver="ipopt", **PAPER)
    z0, goal = np.zeros(3), np.array([6.0, 0.0, 0.0])
    cold = mpc.solve(z0, goal)
    warm = mpc.solve(cold.z[2], goal)
    assert warm.status == "solved"
    assert warm.iterations < cold.iterations


def test_deadline_and_obstacle_slots():
    far = [Ellipse((50.0 + 3 * i, 20.0), (0.5, 0.5)) for i in range(6)]
    near = Ellipse((3.0, 0.05), (0.7, 0.7))
    mpc = NavMPC(far + [near], max_obstacles=2, sqp=OsqpSqpSettings(deadline_s=1e-6), **PAPER)
    plan = mpc.solve(np.zeros(3), np.array([6.0, 0.0, 0.0]))
    assert plan.iterations == 1  # the deadline stops after the first iteration
    # one iteration from the cold guess (straight through the block) may still need slack
    assert plan.status in ("max_iter", "solved", "infeasible_recovered")
    assert np.all(np.isfinite(plan.v))
    # the near block is among the 2 slots (it is avoided), the far ones are not
    assert near in [mpc.obstacles[i] for i in mpc.slot_ids]
    full = NavMPC(far + [near], max_obstacles=2, **PAPER)
    p = full.solve(np.zeros(3), np.array([6.0, 0.0, 0.0]))
    assert _dense_h_min([near], p.z) >= 0.0
    ids = full.slot_ids
    full.solve(p.z[2], np.array([6.0, 0.0, 0.0]))
    assert full.slot_ids == ids  # same nearby obstacles keep their slots (dual warm start)


def test_ipopt_has_a_wall_clock_cap():
    from planners.ipopt_solver import IpoptSettings

    obstacles = [Ellipse((2.0, 0.1), (0.5, 0.4))]
    nav = NavMPC(obstacles, solver="ipopt", ipopt=IpoptSettings(max_wall_time_s=1e-4))
    nav.solve(np.zeros(3), np.array([4.0, 0.0, 0.0]))  # the first call builds the NLP
    plan = nav.solve(np.zeros(3), np.array([4.0, 0.0, 0.0]), guess=None)
    # Stopped by the clock at its guess: not labelled solved (the guess violates the DCBFs).
    assert plan.status != "solved" and plan.iterations <= 3
    assert plan.solve_time_s < 1.0
    with pytest.raises(ConfigError, match="max_wall_time_s"):
        IpoptSettings(max_wall_time_s=float("inf"))


def test_shift_duals_moves_every_block_and_reslots_the_dcbf_duals():
    """The dual shift against a direct numpy statement of the same rule."""
    from planners.osqp_sqp import OsqpSqpSolver
    from planners.problem import NavConfig, NavProblem

    N, K = 6, 3
    pb = NavProblem(NavConfig(horizon=N), K)
    solver = OsqpSqpSolver(pb)
    rng = np.random.default_rng(0)
    rb = pb.rows
    for shift in range(N + 1):
        y = rng.normal(size=pb.m)
        slot_map = rng.integers(-1, K, size=K)
        out = solver.shift_duals(y, shift, slot_map)
        src = np.minimum(np.arange(N) + shift, N - 1)  # the tail repeats the last step
        np.testing.assert_array_equal(
            out[rb["dynamics"]], y[rb["dynamics"]].reshape(N, 3)[src].ravel()
        )
        np.testing.assert_array_equal(out[rb["input"]], y[rb["input"]].reshape(N, 3)[src].ravel())
        np.testing.assert_array_equal(out[rb["slack"]], y[rb["slack"]][src])
        init = y[rb["init"]] if shift == 0 else y[rb["dynamics"]][3 * (shift - 1) : 3 * shift]
        np.testing.assert_array_equal(out[rb["init"]], init)
        old = y[rb["dcbf"]].reshape(N, K)[src]
        want = np.where(slot_map >= 0, old[:, np.maximum(slot_map, 0)], 0.0)
        np.testing.assert_array_equal(out[rb["dcbf"]].reshape(N, K), want)
        np.testing.assert_array_equal(out[rb["heading"]], 0.0)


def test_compiled_helpers_match_their_numpy_statements():
    """The NavMPC / SQP loops against the numpy expressions they replaced."""
    from planners.mpc import _translated
    from planners.osqp_sqp import _largest_step_multiplier
    from planners.problem import obstacle_quadratic

    rng = np.random.default_rng(3)
    obs = [Ellipse((1.0, 2.0), (0.5, 0.3), 0.4), HalfPlane((0.6, -0.8), 1.5),
           Ellipse((-2.0, 0.5), (0.2, 0.7), -1.1), None]  # fmt: skip
    M, w, c0 = obstacle_quadratic(obs)
    o = rng.normal(size=2)
    w2, c2 = _translated(M, w, c0, float(o[0]), float(o[1]))
    np.testing.assert_allclose(w2, w + 2.0 * M @ o, rtol=1e-12)
    np.testing.assert_allclose(c2, np.einsum("i,kij,j->k", o, M, o) + w @ o + c0, rtol=1e-12)
    p = rng.normal(size=(7, 2))  # h(p + o) in the moved frame equals h in the world
    h_world = np.einsum("tj,kij,ti->tk", p + o, M, p + o) + (p + o) @ w.T + c0
    h_moved = np.einsum("tj,kij,ti->tk", p, M, p) + p @ w2.T + c2
    np.testing.assert_allclose(h_moved, h_world, rtol=1e-10, atol=1e-9)

    mpc = NavMPC([ob for ob in obs if ob is not None])
    path = rng.normal(size=(26, 2)) * 3.0
    dist = mpc.distance_bounds(path)  # the numba loop, against numpy from the obstacles
    for i, ob in enumerate(mpc.obstacles):
        if isinstance(ob, Ellipse):
            want = np.linalg.norm(path - np.asarray(ob.center), axis=1) - max(ob.semi_axes)
        else:
            n = np.asarray(ob.normal)
            want = (path @ n - ob.offset) / np.linalg.norm(n)
        np.testing.assert_allclose(dist[i], want.min(), rtol=1e-12)

    N, K, r0 = 5, 3, 4
    y = rng.normal(size=r0 + N * K + 2)
    scale = rng.uniform(0.1, 1.0, (N, K))
    want = np.max(np.sum(np.abs(y[r0 : r0 + N * K]).reshape(N, K) * scale, axis=1))
    assert _largest_step_multiplier(y, r0, scale) == pytest.approx(want, rel=1e-12)
