"""Planner safety: exact barrier checks, repair geometry, stop plans and the fuzzing property.

The property tests draw adversarial scenes (obstacles dead ahead on the start-goal line or
off it by < 1 cm, far goals 300-1000 m away, walls, corridors, several or thin obstacles, a
start next to an obstacle, a goal inside one) and check with an independent dense sampling
(<= 5 cm spacing, ``Obstacle.h``) that no go plan enters an obstacle. ``NAV_SCENES=1000``
runs 1,000 scenes per solver (the default is fewer, to keep ``make test`` fast).
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter

import numpy as np
import pytest

from planners import Ellipse, HalfPlane, IpoptSettings, NavMPC, rollout, wrap_angle
from planners.mpc import GO_STATUSES, STOP_STATUSES, initial_guess
from planners.safety import (
    ObstacleSet,
    SafetySettings,
    backoff_inputs,
    clip_goal,
    detour_path,
    follow_path,
    segment_safe,
    verify_plan,
)
from planners.tracking import PlanTrajectory, tracking_command
from torchref.exceptions import ConfigError, ShapeError

pytestmark = pytest.mark.slow

_N = os.environ.get("NAV_SCENES")
SCENES = {"osqp": int(_N) if _N else 300, "ipopt": int(_N) if _N else 80}
README = [Ellipse((2.0, 0.2), (0.6, 0.4), 0.3).inflate(0.35),
          HalfPlane((0.0, -1.0), -2.0).inflate(0.35)]  # fmt: skip
DEAD_AHEAD = [Ellipse((1.1, 0.0), (1.0, 1.0))]


def _dense_min_h(obstacles, z, spacing=0.05):
    """Smallest ``h`` at the knots and on every segment sampled at ``<= spacing``."""
    p = np.asarray(z)[:, :2]
    pts = [p[:1]]
    for a, b in zip(p[:-1], p[1:]):
        n = max(1, math.ceil(float(np.hypot(*(b - a))) / spacing))
        pts.append(a + np.linspace(0.0, 1.0, n + 1)[1:, None] * (b - a))
    pts = np.vstack(pts)
    return min((float(np.min(ob.h(pts))) for ob in obstacles), default=np.inf)


def _assert_valid(plan, z0, n=25):
    assert plan.status in GO_STATUSES + STOP_STATUSES
    assert plan.z.shape == (n + 1, 3) and plan.v.shape == (n, 3)
    assert np.isfinite(plan.v).all() and np.isfinite(plan.cost)
    np.testing.assert_array_equal(plan.z[0], z0)
    np.testing.assert_allclose(plan.z[1:], rollout(z0, plan.v, plan.dt)[1:], atol=1e-9)


# --- scenes ----------------------------------------------------------------------------------


def _rotate(p, a):
    c, s = math.cos(a), math.sin(a)
    return np.array([c * p[0] - s * p[1], s * p[0] + c * p[1]])


def _moved(ob, a, t):
    if isinstance(ob, Ellipse):
        return Ellipse(tuple(_rotate(ob.center, a) + t), ob.semi_axes, ob.angle + a)
    n = _rotate(ob.normal, a)
    return HalfPlane(tuple(n), ob.offset + float(n @ t))


KINDS = ("dead_ahead", "several", "wall", "far", "corridor", "behind_wall", "thin", "at_start",
         "goal_inside")  # fmt: skip


def _ellipses(rng, kind, dist):
    """The scene's ellipses in its own frame (start at 0 facing the goal on +x)."""
    count = {"several": int(rng.integers(2, 6)), "corridor": int(rng.integers(1, 3)),
             "thin": int(rng.integers(1, 8))}.get(kind, 1)  # fmt: skip
    out = []
    for _ in range(count):
        # on the line, < 1 cm off it, or up to 0.5 m off
        y = float(rng.choice([0.0, rng.uniform(-0.01, 0.01), rng.uniform(-0.5, 0.5)]))
        x = float(rng.uniform(1.0, min(dist, 8.0) - 0.3))
        a, b = rng.uniform(0.15, 1.2, size=2)
        angle, radius = float(rng.uniform(-np.pi, np.pi)), float(rng.choice([0.0, 0.35]))
        if kind == "several":
            x, y = float(rng.uniform(0.8, min(dist, 9.0))), float(rng.uniform(-1.5, 1.5))
        elif kind == "thin":
            (a, b), y = rng.uniform(0.02, 0.15, size=2), float(rng.uniform(-0.3, 0.3))
        elif kind == "at_start":  # its near side 0-10 cm in front of the start
            x, angle, radius = float(a + rng.uniform(0.0, 0.1)), 0.0, 0.0
        elif kind == "goal_inside":
            x = min(dist, 5.0)
        ell = Ellipse((x, y), (float(a), float(b)), angle)
        out.append(ell.inflate(radius) if radius else ell)
    return out


def _walls(rng, kind, dist):
    out = []
    if kind in ("wall", "far", "corridor"):
        w = float(rng.uniform(0.8, 2.5))
        out.append(HalfPlane((0.0, -1.0), -w).inflate(float(rng.choice([0.0, 0.35]))))
        if kind == "corridor":
            out.append(HalfPlane((0.0, 1.0), -w))
    if kind == "behind_wall":  # the goal lies behind it: x <= X is safe
        out.append(HalfPlane((-1.0, 0.0), -float(rng.uniform(1.5, dist - 0.5))))
    return out


def random_hard_scene(rng):
    """``(obstacles, z0, goal, kind)`` with ``h(z0) >= 0``, randomly moved in the plane."""
    kind = KINDS[int(rng.integers(len(KINDS)))]
    dist = float(rng.uniform(3.0, 10.0))
    if kind == "far" or rng.random() < 0.1:
        dist = float(rng.uniform(300.0, 1000.0))
    obstacles = _ellipses(rng, kind, dist) + _walls(rng, kind, dist)
    z0 = np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
    goal = np.array([dist, rng.uniform(-0.3, 0.3), rng.uniform(-np.pi, np.pi)])
    a, t = float(rng.uniform(-np.pi, np.pi)), rng.uniform(-20.0, 20.0, size=2)
    obstacles = [_moved(ob, a, t) for ob in obstacles]
    z0[:2], z0[2] = _rotate(z0[:2], a) + t, z0[2] + a
    goal[:2], goal[2] = _rotate(goal[:2], a) + t, goal[2] + a
    return [ob for ob in obstacles if ob.h(z0[:2]) >= 0.0], z0, goal, kind


class _Planners:
    """One NavMPC per obstacle count (the solver is built once per problem size)."""

    def __init__(self, solver):
        self.solver, self.by_count = solver, {}

    def __call__(self, obstacles):
        mpc = self.by_count.get(len(obstacles))
        if mpc is None:
            mpc = self.by_count[len(obstacles)] = NavMPC(obstacles, solver=self.solver)
        mpc.set_obstacles(obstacles)
        mpc.reset()
        return mpc


# --- exact barrier checks --------------------------------------------------------------------


def test_segment_min_is_exact():
    rng = np.random.default_rng(0)
    obs = [Ellipse((0.5, 0.2), (0.7, 0.2), 0.4), HalfPlane((0.3, -1.0), -0.5),
           Ellipse((-1.0, 1.0), (0.3, 0.5), -1.0)]  # fmt: skip
    p = rng.uniform(-2.0, 2.0, size=(40, 2))
    seg = ObstacleSet(obs).segment_min(p)
    t = np.linspace(0.0, 1.0, 20001)[None, :, None]
    dense = p[:-1, None] + t * (p[1:] - p[:-1])[:, None]  # (39, 20001, 2)
    for i, ob in enumerate(obs):
        sampled = ob.h(dense).min(axis=1)
        assert np.all(seg[:, i] <= sampled + 1e-12)  # never above any sample: a true minimum
        np.testing.assert_allclose(seg[:, i], sampled, atol=1e-6)  # and attained
    h = ObstacleSet(obs).h(p)
    for i, ob in enumerate(obs):  # the set's kernel against each obstacle's own numpy h
        np.testing.assert_allclose(h[:, i], ob.h(p), rtol=1e-12, atol=1e-12)


def test_verify_plan_reports_the_first_violation():
    ell = Ellipse((1.0, 0.0), (0.2, 0.2))
    wall = HalfPlane((-1.0, 0.0), -5.0)  # x <= 5
    z = np.zeros((8, 3))
    z[:, 0] = [0.0, 0.5, 1.5, 2.0, 3.0, 4.0, 5.5, 6.0]  # knots skip over the ellipse
    rep = verify_plan(z, [wall, ell])
    assert not rep.safe and rep.first_violation == 1 and rep.obstacle == 1
    np.testing.assert_allclose(rep.min_h_per_obstacle, [-1.0, -1.0], atol=1e-12)
    assert rep.min_h == pytest.approx(-1.0)
    assert verify_plan(z[:2], [wall, ell]).safe  # 0 -> 0.5 stays out
    # a start inside may leave but not go deeper; strict mode rejects it
    inside = np.array([[1.05, 0.0, 0.0], [1.15, 0.0, 0.0], [1.4, 0.0, 0.0]])
    assert verify_plan(inside, [ell]).safe and not verify_plan(inside[::-1], [ell]).safe
    assert not verify_plan(inside, [ell], allow_start_inside=False).safe
    assert verify_plan(z, []).safe and verify_plan(z, []).min_h == np.inf
    with pytest.raises(ShapeError, match="plan"):
        verify_plan(np.zeros(3), [ell])


def test_segment_safe_ellipse_bounds_every_short_segment():
    rng = np.random.default_rng(1)
    ell = Ellipse((0.3, -0.2), (0.6, 0.05), 0.7)
    step = 0.33
    big = segment_safe(ell, step)
    a = rng.uniform(-1.5, 1.5, size=(200_000, 2))
    d = rng.normal(size=(200_000, 2))
    b = a + d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0, step, (200_000, 1))
    outside = (big.h(a) >= 0.0) & (big.h(b) >= 0.0)
    assert outside.sum() > 50_000
    seg = np.array([ObstacleSet([ell]).segment_min(np.stack([p, q]))[0, 0]
                    for p, q in zip(a[outside][:20_000], b[outside][:20_000])])  # fmt: skip
    assert seg.min() >= -1e-9
    # the bound is tight: the chord of length `step` parallel to the short axis, ends on the
    # scaled ellipse, touches the original; with 3 % less scaling it enters
    local = Ellipse((0.0, 0.0), ell.semi_axes)
    for scale in (1.0, 0.97):
        a2, b2 = np.asarray(segment_safe(local, step).semi_axes) * scale
        x = a2 * math.sqrt(1.0 - (step / (2.0 * b2)) ** 2)
        chord = np.array([[x, -step / 2], [x, step / 2]])
        np.testing.assert_allclose(Ellipse((0.0, 0.0), (a2, b2)).h(chord), 0.0, atol=1e-12)
        h_mid = ObstacleSet([local]).segment_min(chord)[0, 0]
        if scale == 1.0:
            np.testing.assert_allclose(h_mid, 0.0, atol=1e-9)
        else:
            assert h_mid < -0.01


# --- repair geometry -------------------------------------------------------------------------


def test_detour_paths_go_around_on_each_side():
    ell = Ellipse((2.0, 0.0), (0.8, 0.4), 0.5)
    start, goal = np.zeros(2), np.array([4.0, 0.0])
    sides = []
    for side in (1, -1):
        path = detour_path(start, goal, ell, side, level=0.5)
        np.testing.assert_allclose(path[-1], goal)
        poly = np.vstack([start, path])
        seg = ObstacleSet([ell]).segment_min(poly)[:, 0]
        assert seg.min() > 0.3  # tangent legs and arc chords stay near h = 0.5, outside
        np.testing.assert_allclose(ell.h(path[:-1]), 0.5, atol=1e-9)  # the arc is the level set
        sides.append(np.sign(np.mean(poly[:, 1])))
    assert sides == [-1.0, 1.0]  # counter-clockwise passes below, clockwise above


def _old_initial_guess(z0, goal, config):
    """The cold-start guess as it was before the safety work (golden reference)."""
    N, dt = config.horizon, config.dt
    vmin, vmax = np.asarray(config.v_min), np.asarray(config.v_max)
    v = np.zeros((N, 3))
    z = np.asarray(z0, dtype=float).copy()
    for k in range(N):
        d = goal[:2] - z[:2]
        dist = float(np.hypot(*d))
        if dist > 0.5:
            err = float(wrap_angle(math.atan2(d[1], d[0]) - z[2]))
            cmd = np.array([dist * max(math.cos(err), 0.0) / (4 * dt), 0.0, err / (2 * dt)])
        else:
            c, s = math.cos(z[2]), math.sin(z[2])
            body = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]]) / (4 * dt)
            cmd = np.array([body[0], body[1], float(wrap_angle(goal[2] - z[2])) / (2 * dt)])
        if abs(abs(cmd[2]) * 2 * dt - math.pi) < 1e-9:
            cmd[2] -= 1e-3
        v[k] = np.clip(cmd, vmin, vmax)
        z = rollout(z, v[k : k + 1], dt)[1]
    return v


def test_follow_path_keeps_the_cold_guess_and_follows_a_detour():
    cfg = NavMPC().config
    rng = np.random.default_rng(2)
    for _ in range(20):
        z0, goal = rng.uniform(-3, 3, 3), rng.uniform(-3, 3, 3)
        np.testing.assert_array_equal(
            initial_guess(z0, goal, cfg), _old_initial_guess(z0, goal, cfg)
        )
    ell = Ellipse((2.0, 0.0), (0.5, 0.5))
    goal = np.array([4.0, 0.0, 0.0])
    path = detour_path(np.zeros(2), goal[:2], ell, 1, 0.5)
    z = rollout(np.zeros(3), follow_path(np.zeros(3), path, goal, cfg), cfg.dt)
    assert _dense_min_h([ell], z) > 0.0 and np.hypot(*(z[-1, :2] - goal[:2])) < 0.2
    assert z[:, 1].min() < -0.5  # it went around below


def test_clip_goal():
    obs = ObstacleSet([Ellipse((8.0, 0.0), (1.0, 0.5))])
    goal = np.array([500.0, 0.0, 1.0])
    np.testing.assert_array_equal(clip_goal(np.zeros(2), goal[:3] * [0.01, 1, 1], 8.0, obs, 0.5),
                                  goal * [0.01, 1, 1])  # fmt: skip
    mid = clip_goal(np.zeros(2), goal, 5.0, obs, 0.5)
    np.testing.assert_allclose(mid, [5.0, 0.0, 1.0])  # on the line, heading kept
    out = clip_goal(np.zeros(2), goal, 8.0, obs, 0.5)  # 8 m lies inside: slide past it
    np.testing.assert_allclose(out, [8.0 + math.sqrt(1.5), 0.0, 1.0])
    np.testing.assert_allclose(obs.h(out[None, :2])[0], [0.5])


def test_backoff_moves_straight_away_within_bounds():
    cfg = NavMPC().config
    ell = Ellipse((0.0, 0.0), (1.0, 1.0))
    z0 = np.array([0.6, 0.6, 0.0])  # inside; the way out is +x +y, the robot faces +x
    v = backoff_inputs(z0, ObstacleSet([ell]), cfg, 2)
    np.testing.assert_allclose(v[:2], [[0.2, 0.2, 0.0]] * 2)  # v_perp's bound limits both
    assert np.all(v[2:] == 0.0)
    z = rollout(z0, v, cfg.dt)
    assert np.all(np.diff(ell.h(z[:, :2])) >= 0.0)


def test_settings_are_checked():
    for bad in (dict(max_repair_solves=-1), dict(detour_level=0.0), dict(goal_reach_m=0.0),
                dict(backoff_steps=0), dict(repair_deadline_s=0.0), dict(detour_margin_m=-1.0),
                dict(backoff_level=math.inf), dict(max_repair_solves=math.nan)):  # fmt: skip
        with pytest.raises(ConfigError, match=next(iter(bad))):
            SafetySettings(**bad)


# --- the reproducers -------------------------------------------------------------------------


@pytest.mark.parametrize("solver", ["osqp", "ipopt"])
@pytest.mark.parametrize("dy", [0.0, 0.01])
def test_obstacle_dead_ahead_is_passed(solver, dy):
    """Reproducer: a guess through the centre gave the DCBF no gradient; the plan drove
    through it (min h -0.98) as ``infeasible_recovered``."""
    obstacles = [Ellipse((1.1, dy), (1.0, 1.0))]
    mpc = NavMPC(obstacles, solver=solver)
    z, goal = np.zeros(3), np.array([5.0, 0.0, 0.0])
    plan = mpc.solve(z, goal)
    _assert_valid(plan, z)
    assert plan.status in ("solved", "max_iter") and plan.safety.safe
    assert _dense_min_h(obstacles, plan.z) >= 0.0
    assert plan.z[-1, 0] > 3.0  # around it, not stopped in front
    for _ in range(25):  # the closed loop (exact execution) gets there and stays out
        plan = mpc.solve(z, goal)
        assert _dense_min_h(obstacles, plan.z[:3]) >= 0.0
        z = plan.z[2]
    assert np.hypot(*(z[:2] - goal[:2])) < 0.05


@pytest.mark.parametrize("solver", ["osqp", "ipopt"])
def test_far_goal_plans_to_an_intermediate_goal(solver):
    """Reproducer: goals 300-1000 m away made the cost ~1e7 and the plan entered the
    inflated ellipse (at 1,000 m the raw one)."""
    raw = Ellipse((2.0, 0.2), (0.6, 0.4), 0.3)
    for dist in (300.0, 1000.0):
        mpc = NavMPC(README, solver=solver)
        z, goal = np.zeros(3), np.array([dist, 0.0, 0.0])
        plan = mpc.solve(z, goal)
        _assert_valid(plan, z)
        assert plan.status == "solved" and plan.safety.safe
        assert _dense_min_h(README, plan.z) > 0.0 and _dense_min_h([raw], plan.z) > 1.0
        assert plan.cost < 1e3  # bounded: the intermediate goal is 8 m away
        assert 6.0 < plan.z[-1, 0] < 8.0 + 1e-6 and abs(plan.z[-1, 1]) < 0.1
        for _ in range(10):  # 8 s of the closed loop
            plan = mpc.solve(z, goal)
            assert plan.status in GO_STATUSES and _dense_min_h(README, plan.z[:3]) >= 0.0
            z = plan.z[2]
        assert z[0] > 4.0


def test_osqp_hard_dcbfs_solve_the_readme_scene():
    """``slack_weight=None`` returned ``failed`` here (the linearised QP around the cold guess
    is infeasible); the elastic QPs now reach IPOPT's hard solution."""
    z0, goal = np.zeros(3), np.array([6.0, 0.0, 0.0])
    osqp = NavMPC(README, slack_weight=None).solve(z0, goal)
    ipopt = NavMPC(README, slack_weight=None, solver="ipopt").solve(z0, goal)
    assert osqp.status == ipopt.status == "solved"
    assert np.max(osqp.slack) <= 1e-2 and _dense_min_h(README, osqp.z) > 0.0
    np.testing.assert_allclose(osqp.cost, ipopt.cost, rtol=1e-2)


# --- stop plans ------------------------------------------------------------------------------


def test_stop_and_backoff_plans_are_valid_and_trackable():
    goal = np.array([5.0, 0.0, 0.0])
    # the first plan enters (dead ahead, through the centre), no repair: out far enough -> stop
    no_repair = SafetySettings(max_repair_solves=0, guess_repair_level=None)
    z0 = np.array([-0.3, 0.0, 0.0])
    plan = NavMPC(DEAD_AHEAD, safety=no_repair).solve(z0, goal)
    _assert_valid(plan, z0)
    assert plan.status == "stop" and np.all(plan.v == 0.0) and plan.repairs == 0
    np.testing.assert_array_equal(plan.z, np.tile(z0, (26, 1)))
    cmd = tracking_command(PlanTrajectory(plan, 0.0), 0.5, z0)
    np.testing.assert_allclose(cmd, np.zeros(3), atol=1e-12)
    # closer than the DCBF steady state (h = 0.21 < 0.25): back off straight away (-x)
    plan = NavMPC(DEAD_AHEAD, safety=no_repair).solve(np.zeros(3), goal)
    _assert_valid(plan, np.zeros(3))
    assert plan.status == "backoff" and plan.safety.safe
    np.testing.assert_allclose(plan.v[:2], [[-0.3, 0.0, 0.0]] * 2, atol=1e-12)
    assert np.all(plan.v[2:] == 0.0)
    cmd = tracking_command(PlanTrajectory(plan, 0.0), 0.2, np.zeros(3))
    assert np.isfinite(cmd).all() and cmd[0] < 0.0
    # the warm start is dropped after a stop: the next solve is a cold one
    mpc = NavMPC(DEAD_AHEAD, safety=no_repair)
    mpc.solve(z0, goal)
    assert not mpc.has_warm_start


def test_repair_budget_and_ipopt_wall_clock_are_honoured():
    goal = np.array([5.0, 0.0, 0.0])
    # without the guess repair IPOPT starts through the centre and stalls (3,000 iterations,
    # ~1.7 s here); its wall-clock cap stops it, and every repair run is capped too
    cap = 0.05
    stall = SafetySettings(guess_repair_level=None)
    mpc = NavMPC(DEAD_AHEAD, solver="ipopt", ipopt=IpoptSettings(max_wall_time_s=cap), safety=stall)
    mpc.solve(np.zeros(3), goal)  # builds the NLP
    mpc.reset()
    t0 = time.perf_counter()
    plan = mpc.solve(np.zeros(3), goal)
    assert time.perf_counter() - t0 < (1 + SafetySettings().max_repair_solves) * cap + 0.5
    assert plan.repairs >= 1 and plan.status in GO_STATUSES and plan.safety.safe
    # a spent repair deadline still allows one run; it replaces the deep-crossing guess
    late = NavMPC(DEAD_AHEAD, safety=SafetySettings(repair_deadline_s=1e-9)).solve(
        np.zeros(3), goal
    )
    assert late.repairs == 0 and late.iterations > 0
    assert late.status in STOP_STATUSES or _dense_min_h(DEAD_AHEAD, late.z) >= 0.0


# --- the property tests ----------------------------------------------------------------------


@pytest.mark.parametrize("solver", ["osqp", "ipopt"])
def test_no_go_plan_enters_an_obstacle(solver):
    n = SCENES[solver]
    planners = _Planners(solver)
    statuses, kinds = Counter(), Counter()
    for i in range(n):
        obstacles, z0, goal, kind = random_hard_scene(np.random.default_rng(10_000 + i))
        plan = planners(obstacles).solve(z0, goal)
        _assert_valid(plan, z0)
        statuses[plan.status] += 1
        kinds[kind] += 1
        if plan.status not in STOP_STATUSES:
            assert plan.safety.safe, (i, kind, plan.status)
            assert _dense_min_h(obstacles, plan.z) >= 0.0, (i, kind, plan.status)
    assert set(kinds) == set(KINDS) or n < 100
    # safety must not come from stopping: measured 1 / 1,000 (osqp), 0-2 / 300 (ipopt)
    assert statuses["stop"] + statuses["backoff"] <= max(2, 0.01 * n), statuses


@pytest.mark.parametrize("solver", ["osqp", "ipopt"])
def test_closed_loop_never_enters_an_obstacle(solver):
    """Re-plan every 0.8 s and execute the plan's first 0.8 s exactly (a perfect tracker)."""
    scenes = [random_hard_scene(np.random.default_rng(20_000 + i)) for i in range(40)]
    scenes = [s for s in scenes if np.hypot(*(s[2][:2] - s[1][:2])) < 20.0]
    scenes = scenes[: 12 if solver == "osqp" else 5]
    planners = _Planners(solver)
    reached = 0
    for obstacles, z, goal, kind in scenes:
        mpc = planners(obstacles)
        for _ in range(30):
            plan = mpc.solve(z, goal)
            assert _dense_min_h(obstacles, plan.z[:3]) >= 0.0, (kind, plan.status)
            z = plan.z[2].copy()
            z[2] = wrap_angle(z[2])
            if np.hypot(*(z[:2] - goal[:2])) < 0.1:
                reached += 1
                break
    assert reached >= len(scenes) // 2  # unreachable goals (behind a wall) are among them
