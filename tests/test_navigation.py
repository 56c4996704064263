"""The autonomy stack closed in MuJoCo: the shipped policy, the CBF-MPC and the tracker."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from planners.course import (
    course_from_dict,
    default_course,
    load_course,
    random_scene,
    short_course,
)
from planners.obstacles import Ellipse, HalfPlane
from torchref.exceptions import CheckpointError, ConfigError
from training.navigate_cli import course_names, table
from training.navigation import (
    CLEARANCE_RANGE_M,
    ELLIPSE_SIDES,
    NavigationConfig,
    PolicyWalker,
    navigate,
    navigation_model,
    navigation_tracking,
    tracking_by_command,
    tracking_error,
)

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "policies" / "g1_flat_walk" / "policy.onnx"
SHORT_COURSE = {
    "start": [0.0, 0.0, 0.0],
    "waypoints": [[6.0, 0.0, 0.0]],
    "robot_radius": 0.35,
    "obstacles": [
        {"type": "ellipse", "center": [2.5, 0.7], "semi_axes": [0.4, 0.4], "angle": 0.0},
        {"type": "ellipse", "center": [4.5, -0.8], "semi_axes": [0.5, 0.3], "angle": 0.3},
        {"type": "half_plane", "normal": [0.0, 1.0], "offset": -2.5},
    ],
}
"""Two obstacles on a 6 m route and a fence 2.5 m to the right."""


def test_the_short_course_file_is_the_short_course():
    assert course_from_dict(SHORT_COURSE).to_dict() == short_course().to_dict()


@pytest.fixture(scope="module")
def short_run():
    course = short_course()
    return navigate(POLICY, course, NavigationConfig(tracking=navigation_tracking()))


def test_the_walking_policy_reaches_the_goal_of_a_short_course_without_contact(short_run):
    m = short_run.metrics()
    assert m["reached"], m
    assert m["falls"] == 0 and m["contacts"] == 0, m
    # The planner keeps the inflated obstacles (robot radius 0.35 m) outside: the geoms stay
    # clear of the raw ones by a margin.
    assert m["min_clearance_m"] >= 0.05, m
    # Both obstacles were near the path: their measured clearance is below the range cap.
    assert np.all(short_run.min_clearance_m[:2] < CLEARANCE_RANGE_M)
    # The run is a walk: the pelvis stays up and the path is about the route's length.
    assert np.all(short_run.qpos[:, 2] > 0.5)
    assert 6.0 <= m["path_length_m"] < 9.0, m
    end = short_run.result.z[-1]
    assert math.hypot(end[0] - 6.0, end[1]) < 0.25


def test_a_run_saves_and_replays(short_run, tmp_path):
    from viz.navigation_dashboard import load_navigation_run

    path = short_run.save_npz(tmp_path / "run.npz")
    rep = load_navigation_run(path)
    assert rep.metrics == json.loads(json.dumps(short_run.metrics()))
    assert rep.course.to_dict() == short_run.course.to_dict()
    np.testing.assert_allclose(rep.result.z, short_run.result.z)
    assert len(rep.result.plans) == len(short_run.result.statuses)
    assert rep.qpos.shape == (len(rep.result.t), 36)
    with pytest.raises(CheckpointError):
        np.savez(tmp_path / "bad.npz", t=np.zeros(3))
        load_navigation_run(tmp_path / "bad.npz")


def test_the_replay_view_poses_the_robot(short_run, tmp_path):
    from viz.dashboard_server import start_server, stop_server
    from viz.navigation_dashboard import NavigationConfig as ViewConfig
    from viz.navigation_dashboard import NavigationDashboard

    path = short_run.save_npz(tmp_path / "run.npz")
    server = start_server(0)
    try:
        dash = NavigationDashboard(server, ViewConfig(replay=str(path)))
        t_mid = float(short_run.result.t[len(short_run.result.t) // 2])
        dash.set_time(t_mid)
        k = int(np.searchsorted(short_run.result.t, t_mid))
        pelvis = dash.robot_view.frames["pelvis"].position
        np.testing.assert_allclose(pelvis, short_run.qpos[k, :3], atol=1e-5)
        assert "MuJoCo run" in dash.gui_status.content
        assert dash.gui_run.disabled
        assert dash.errors == []
        dash.close()
    finally:
        stop_server(server)


def _standing_walker(obstacles):
    course = course_from_dict({"start": [0.0, 0.0, 0.0], "waypoints": [[5.0, 0.0, 0.0]],
                               "obstacles": obstacles})  # fmt: skip
    return PolicyWalker(POLICY, course)


def test_an_obstacle_on_the_robot_is_a_contact():
    # An ellipse through the standing robot's pelvis: the first physics steps touch it.
    walker = _standing_walker([
        {"type": "ellipse", "center": [0.05, 0.0], "semi_axes": [0.1, 0.1], "angle": 0.0},
        {"type": "ellipse", "center": [3.0, 0.0], "semi_axes": [0.3, 0.3], "angle": 0.0},
    ])  # fmt: skip
    walker.step(np.zeros(3))
    assert walker.contacts[0] >= 1 and walker.contacts[1] == 0
    assert walker.contact_steps >= 1


@pytest.mark.parametrize("shift", [0.0, 0.2])
def test_measured_clearance_moves_with_the_wall(shift):
    # A wall 1 m ahead (safe side x <= 1 + shift): moving it by `shift` moves the measured
    # robot-wall distance by the same amount (the robot stands still for the 5 steps).
    walls = [{"type": "half_plane", "normal": [-1.0, 0.0], "offset": -(1.0 + shift)}]
    walker = _standing_walker(walls)
    for _ in range(walker.clearance_every):
        walker.step(np.zeros(3))
    d = float(walker.min_clearance_m[0])
    ref = _standing_walker([{"type": "half_plane", "normal": [-1.0, 0.0], "offset": -1.0}])
    for _ in range(ref.clearance_every):
        ref.step(np.zeros(3))
    assert d == pytest.approx(float(ref.min_clearance_m[0]) + shift, abs=0.01)
    assert 0.5 < d < 1.0 + shift  # the feet/hands reach ~0.1-0.3 m ahead of the pelvis


def test_the_scene_holds_the_obstacles_as_collision_geoms():
    course = default_course()
    model, obstacles, robot = navigation_model(course.raw_obstacles, 0.005)
    assert len(obstacles) == len(course.raw_obstacles) and len(robot) == 23
    # Every robot geom is paired with every obstacle.
    pairs = {(int(a), int(b)) for a, b in zip(model.pair_geom1, model.pair_geom2)}
    assert all((int(o), int(g)) in pairs for o in obstacles for g in robot)
    # An ellipse's prism circumscribes it: every mesh vertex lies on or outside the ellipse,
    # and the edge midpoints (the polygon's closest points) touch it (h = 0 to 1e-9).
    ell = course.raw_obstacles[0]
    mesh = model.geom_dataid[obstacles[0]]
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    adr, n = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    local = model.mesh_vert[adr : adr + n]
    world = local @ data.geom_xmat[obstacles[0]].reshape(3, 3).T + data.geom_xpos[obstacles[0]]
    assert n == 2 * ELLIPSE_SIDES
    assert np.all(ell.h(world[:, :2]) >= -1e-9)


def test_course_files_round_trip(tmp_path):
    c = default_course()
    back = load_course(str(c.save(tmp_path / "c.json")))
    assert back.raw_obstacles == c.raw_obstacles and back.obstacles == c.obstacles
    np.testing.assert_array_equal(back.waypoints, c.waypoints)
    r = load_course("random:3")
    assert r.raw_obstacles == random_scene(np.random.default_rng(3)).raw_obstacles
    assert course_names("random:2..4") == ["random:2", "random:3", "random:4"]
    bad = tmp_path / "bad.json"
    for text in ("{", json.dumps({"start": [0, 0], "waypoints": [[1, 0, 0]], "obstacles": []}),
                 json.dumps({"start": [0, 0, 0], "waypoints": [[1, 0, 0]],
                             "obstacles": [{"type": "circle"}]})):  # fmt: skip
        bad.write_text(text)
        with pytest.raises(ConfigError):
            load_course(str(bad))
    for name in ("nowhere.json", "random:x", "random:5..1"):
        with pytest.raises(ConfigError):
            course_names(name) if ".." in name else load_course(name)


def test_tracking_error_averages_over_gait_cycles():
    # 0.02 s steps; velocity = command + a sway of zero mean over each 0.8 s window (40 steps):
    # the error is only the 0.1 m/s offset of v_par.
    t = np.arange(400) * 0.02
    cmd = np.tile([0.5, 0.0, 0.2], (400, 1))
    sway = 0.3 * np.sin(2 * np.pi * t / 0.8)
    vel = cmd + np.stack([0.1 + sway, sway, -sway], axis=-1)
    err = tracking_error(t, cmd, vel, window_s=0.8, skip_s=0.0)
    np.testing.assert_allclose(err, [0.1, 0.0, 0.0], atol=1e-9)


def test_tracking_by_command_bins_the_cycle_means():
    # Two 0.8 s cycles at 0.8 m/s achieving 0.7, then two at 0.3 achieving 0.45.
    t = np.arange(160) * 0.02
    cmd = np.zeros((160, 3))
    vel = np.zeros((160, 3))
    cmd[:80, 0], vel[:80, 0] = 0.8, 0.7
    cmd[80:, 0], vel[80:, 0] = 0.3, 0.45
    rows = tracking_by_command(t, cmd, vel, 0.8, 0, [0.0, 0.5, 1.0], skip_s=0.0)
    assert [r["cycles"] for r in rows] == [2, 2]
    assert rows[0]["achieved"] == pytest.approx(0.45) and rows[0]["abs_err"] == pytest.approx(0.15)
    assert rows[1]["command"] == pytest.approx(0.8) and rows[1]["abs_err"] == pytest.approx(0.1)


def test_the_metrics_table_counts_clean_runs():
    row = {"course": "random:0", "reached": True, "time_s": 20.0, "path_length_m": 9.0,
           "falls": 0, "contacts": 0, "min_clearance_m": 0.3, "yaw_flips_per_10s": 1.0,
           "tracking_error": [0.1, 0.05, 0.1]}  # fmt: skip
    text = table([row, {**row, "course": "random:1", "contacts": 1}])
    assert "1/2 reached with 0 contacts and 0 falls" in text
    assert text.count("| random:") == 2


def test_navigate_cli_fails_in_one_line(tmp_path):
    cmd = [sys.executable, "-m", "training.navigate_cli", "--course", "random:x"]
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        "torchref-navigate: error: random course needs an integer seed, got 'random:x'"
    ]
    path = tmp_path / "c.json"
    cmd = [sys.executable, "-m", "training.navigate_cli", "--write-course", str(path)]
    assert subprocess.run(cmd, capture_output=True, cwd=ROOT, timeout=120).returncode == 0
    assert load_course(str(path)).raw_obstacles == default_course().raw_obstacles


def test_the_obstacle_types_are_the_planner_ones():
    c = course_from_dict(SHORT_COURSE)
    assert isinstance(c.raw_obstacles[0], Ellipse) and isinstance(c.raw_obstacles[2], HalfPlane)
    assert c.obstacles[0].semi_axes[0] > c.raw_obstacles[0].semi_axes[0] + 0.34
