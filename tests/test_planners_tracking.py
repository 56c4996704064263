"""Tracking controller, closed-loop simulation and the default course."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planners import NavMPC, Plan
from planners.course import default_course
from planners.simulation import (
    PlantConfig,
    SE2Plant,
    SimConfig,
    clearance,
    command_smoothness,
    densify_route,
    run_closed_loop,
)
from planners.tracking import PlanTrajectory, Tracker, TrackingConfig, tracking_command
from torchref.exceptions import ConfigError, NonFiniteError


def _plan(z, v, dt=0.4):
    z, v = np.asarray(z, float), np.asarray(v, float)
    return Plan(z, v, "solved", 0.0, 0.0, dt, np.zeros(len(v)), 1, "osqp")


def test_plan_trajectory_interpolation():
    z = [[0.0, 0.0, 0.0], [0.4, 0.0, 0.2], [0.8, 0.4, 0.4]]
    v = [[1.0, 0.0, 0.5], [0.5, 0.5, 0.5]]
    traj = PlanTrajectory(_plan(z, v), t0=10.0)
    # t = 10.2 is halfway through step 0: z = (z0 + z1) / 2, v = v0 (sample and hold)
    np.testing.assert_allclose(traj.state(10.2), [0.2, 0.0, 0.1])
    np.testing.assert_allclose(traj.input(10.2), v[0])
    # t = 10.7: 0.75 through step 1
    np.testing.assert_allclose(traj.state(10.7), [0.7, 0.3, 0.35])
    np.testing.assert_allclose(traj.input(10.7), v[1])
    # before the start and past the horizon: clamp states, zero inputs at the end
    np.testing.assert_allclose(traj.state(9.0), z[0])
    np.testing.assert_allclose(traj.state(11.0), z[-1])
    np.testing.assert_allclose(traj.input(11.0), 0.0)


def test_tracking_command_feedforward_and_feedback():
    cfg = TrackingConfig(k_xy=2.0, k_theta=1.5)
    z = [[0.0, 0.0, math.pi / 2], [0.0, 0.2, math.pi / 2]]
    traj = PlanTrajectory(_plan(z, [[0.5, 0.1, 0.0]]), 0.0)
    # on the plan: the command is the plan's body velocity
    np.testing.assert_allclose(tracking_command(traj, 0.0, z[0], cfg), [0.5, 0.1, 0.0], atol=1e-12)
    # robot at (0.1, 0) facing +x while the plan is at (0, 0) facing +y:
    # ff world = R(pi/2) [0.5, 0.1] = [-0.1, 0.5]; error = [-0.1, 0, pi/2]
    # world cmd = [-0.1 - 0.2, 0.5, 1.5 * pi/2] = [-0.3, 0.5, 2.356]; body (theta = 0) = same,
    # then clipped: v_par -0.3 (limit -0.3), v_perp 0.5 -> 0.2, omega 2.356 -> 0.8
    cmd = tracking_command(traj, 0.0, [0.1, 0.0, 0.0], cfg)
    np.testing.assert_allclose(cmd, [-0.3, 0.2, 0.8], atol=1e-12)
    unclipped = TrackingConfig(k_xy=2.0, k_theta=1.5, v_min=(-9,) * 3, v_max=(9,) * 3)
    cmd = tracking_command(traj, 0.0, [0.1, 0.0, 0.0], unclipped)
    np.testing.assert_allclose(cmd, [-0.3, 0.5, 1.5 * math.pi / 2], atol=1e-12)


def test_tracking_heading_error_is_wrapped():
    z = [[0.0, 0.0, math.pi - 0.05], [0.0, 0.0, math.pi - 0.05]]
    traj = PlanTrajectory(_plan(z, [[0.0, 0.0, 0.0]]), 0.0)
    # robot at -pi + 0.05: the reference is 0.1 rad clockwise, not 2 pi - 0.1 the other way
    cmd = tracking_command(traj, 0.0, [0.0, 0.0, -math.pi + 0.05], TrackingConfig(k_theta=1.0))
    np.testing.assert_allclose(cmd[2], -0.1, atol=1e-12)
    with pytest.raises(NonFiniteError, match="z_w"):
        tracking_command(traj, 0.0, [np.nan, 0.0, 0.0])
    with pytest.raises(ConfigError):
        TrackingConfig(rate_hz=0.0)


def test_plant_lag_and_noise():
    rng = np.random.default_rng(0)
    plant = SE2Plant(np.zeros(3), PlantConfig(tau_s=0.2, noise_std=(0, 0, 0)), rng)
    for _ in range(10):  # 0.2 s = one time constant: v = 1 - (1 - 0.1)^10 = 0.6513
        plant.step(np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(plant.v_b[0], 1 - 0.9**10, rtol=1e-12)
    # position is the sum of the lagged speeds times dt
    np.testing.assert_allclose(plant.z[0], 0.02 * sum(1 - 0.9**k for k in range(1, 11)))


def test_densify_and_clearance():
    route = densify_route(np.zeros(3), np.array([[10.0, 0.0, 1.0]]), 4.0)
    np.testing.assert_allclose(route[:, 0], [10 / 3, 20 / 3, 10.0])
    np.testing.assert_allclose(route[:, 2], [0.0, 0.0, 1.0])
    course = default_course()
    h, d = clearance(list(course.obstacles), np.array([[0.0, 0.0]]))
    assert h[0] > 0 and d[0] > 0
    ell = course.obstacles[0]
    h, d = clearance([ell], np.array([ell.center]))
    assert d[0] < 0  # inside


def test_default_course_is_long_and_valid():
    course = default_course()
    assert course.route_length_m >= 70.0
    for p in np.vstack([course.start[None], course.waypoints]):
        assert min(float(ob.h(p[:2])) for ob in course.obstacles) > 0.5


def test_closed_loop_deterministic_under_seed():
    course = default_course()
    sim = SimConfig(max_time_s=8.0, seed=3)
    a = run_closed_loop(NavMPC(list(course.obstacles), max_obstacles=8), course, sim=sim)
    b = run_closed_loop(NavMPC(list(course.obstacles), max_obstacles=8), course, sim=sim)
    np.testing.assert_array_equal(a.z, b.z)
    np.testing.assert_array_equal(a.cmd, b.cmd)
    c = run_closed_loop(
        NavMPC(list(course.obstacles), max_obstacles=8), course, sim=SimConfig(max_time_s=8.0)
    )
    assert np.max(np.abs(a.z - c.z)) > 1e-3


def test_full_course_closed_loop():
    course = default_course()
    mpc = NavMPC(list(course.obstacles), max_obstacles=8)
    res = run_closed_loop(mpc, course, sim=SimConfig(max_time_s=200.0))
    assert res.reached_goal
    assert res.path_length_m >= 70.0
    assert res.min_h >= 0.0 and res.min_clearance_m >= 0.0
    assert len(res.solve_times_s) == len(res.statuses) > 100
    # re-planned every 0.8 s
    assert abs(len(res.statuses) - math.ceil(res.time_s / 0.8)) <= 1


def test_planners_import_no_torch_and_casadi_lazily():
    import subprocess
    import sys

    code = (
        "import sys, planners; from planners import NavMPC, Ellipse, HalfPlane; "
        "NavMPC([Ellipse((1, 1), (0.5, 0.5))]).solve([0, 0, 0], [2, 0, 0]); "
        "print('torch' in sys.modules, 'casadi' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_tracking_limits_must_be_finite():
    import math

    from planners.tracking import TrackingConfig
    from torchref.exceptions import ConfigError

    with pytest.raises(ConfigError, match="finite"):
        TrackingConfig(v_max=(math.nan,) * 3)


def test_a_nan_plan_never_becomes_a_command():
    nav = NavMPC([])
    plan = nav.solve(np.zeros(3), np.array([2.0, 0.0, 0.0]))
    bad = Plan(**{**plan.__dict__, "z": np.full_like(plan.z, np.nan)})
    with pytest.raises(NonFiniteError, match="guess"):
        nav.solve(np.zeros(3), np.array([2.0, 0.0, 0.0]), guess=bad)
    traj = PlanTrajectory(bad, t0=0.0)
    with pytest.raises(NonFiniteError, match="not finite"):
        tracking_command(traj, 0.1, np.zeros(3))


def _straight_plan():
    # 1 m/s along x for 2 s (5 steps of 0.4 s), heading 0.
    z = np.array([[0.4 * k, 0.0, 0.0] for k in range(6)])
    return PlanTrajectory(_plan(z, np.tile([1.0, 0.0, 0.0], (5, 1))), t0=0.0)


def test_tracker_without_filters_is_the_memoryless_law():
    traj = _straight_plan()
    cfg = TrackingConfig(k_xy=1.5, k_theta=0.7, v_max=(2.0, 0.5, 1.0))
    tracker = Tracker(cfg)
    rng = np.random.default_rng(0)
    for k in range(20):
        t = 0.1 * k
        z = np.array([t, 0.0, 0.0]) + rng.normal(0.0, 0.1, 3)
        np.testing.assert_allclose(tracker(traj, t, z), tracking_command(traj, t, z, cfg))


def test_tracker_feedback_filter_damps_a_gait_sway():
    # The pose sways sideways by 5 cm at 1.25 Hz (a gait cycle of 0.8 s) around the plan.
    traj = _straight_plan()
    raw, smooth = Tracker(TrackingConfig()), Tracker(TrackingConfig(feedback_tau_s=0.8))
    out_raw, out_smooth = [], []
    for k in range(20):
        t = 0.1 * k
        z = [t, 0.05 * math.sin(2 * math.pi * 1.25 * t), 0.0]
        out_raw.append(raw(traj, t, z)[1])
        out_smooth.append(smooth(traj, t, z)[1])
    # Raw feedback: v_perp = -k_xy * sway, peak 0.05 m/s; a first-order lag at
    # omega tau = 2 pi 1.25 0.8 = 6.3 attenuates a sine ~6.4x (after the start-up transient).
    assert max(map(abs, out_raw)) == pytest.approx(0.05, abs=2e-3)
    assert max(map(abs, out_smooth[5:])) < 0.3 * 0.05


def test_tracker_rate_limit_bounds_every_change():
    traj = _straight_plan()
    tracker = Tracker(TrackingConfig(max_rate=(0.5, 0.5, 1.0)))
    prev = tracker(traj, 0.0, [0.0, 0.0, 0.0])
    np.testing.assert_allclose(prev, [0.8, 0.0, 0.0])  # the first command is not limited
    # A 0.5 m pose error to the left and a 0.5 rad heading error: the raw command jumps by
    # 0.2 m/s and 0.5 rad/s; per 0.1 s tick at most 0.05 m/s and 0.1 rad/s.
    for k in range(1, 8):
        cmd = tracker(traj, 0.1 * k, [0.1 * k, -0.5, -0.5])
        assert np.all(np.abs(cmd - prev) <= np.array([0.05, 0.05, 0.1]) + 1e-12)
        prev = cmd
    assert prev[2] == pytest.approx(0.5, abs=1e-9)  # reached after 5 ticks of 0.1 rad/s
    with pytest.raises(ConfigError):
        TrackingConfig(max_rate=(0.5, 0.0, 1.0))
    with pytest.raises(ConfigError):
        TrackingConfig(feedback_tau_s=-1.0)


def test_command_smoothness_counts_flips_outside_the_deadband():
    # Yaw rates +0.1, -0.1, +0.1, 0.01, -0.01, +0.2: the two inside +-0.05 carry no sign,
    # leaving + - + + -> 2 flips in 6 ticks of 0.1 s = 0.6 s -> 33.3 per 10 s.
    w = [0.1, -0.1, 0.1, 0.01, -0.01, 0.2]
    cmd = np.stack([np.zeros(6), np.zeros(6), w], axis=-1)
    s = command_smoothness(cmd, 0.1)
    assert s.yaw_flips_per_10s == pytest.approx(10 * 2 / 0.6)
    # |diff| of the yaw rates: 0.2, 0.2, 0.09, 0.02, 0.21 -> mean 0.144.
    assert s.mean_abs_delta == pytest.approx((0.0, 0.0, 0.144))
