"""Reference inspector: server lifecycle, scene contents, GUI-driven updates and bad GUI input.

GUI callbacks are driven programmatically: assigning ``handle.value`` on the server runs the
same callbacks a browser edit runs.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from tests.viser_scene import scene_node_names
from torchref.exceptions import ConfigError
from torchref.reference import ReferenceConfig
from viz.dashboard_rollout import ReferenceMode, RolloutConfig
from viz.dashboard_server import server_url, start_server, stop_server
from viz.reference_dashboard import ROOT, DashboardConfig, ReferenceDashboard, footprint_segments

SHORT = RolloutConfig(duration=1.6, steps_per_period=10)  # 4 steps, 40 frames


def _port_is_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


@pytest.fixture(scope="module")
def dash():
    server = start_server(0)
    cfg = DashboardConfig(terrain="flat", difficulty=0.0, rollout=SHORT, robot=False)
    d = ReferenceDashboard(server, cfg)
    yield d
    d.close()
    stop_server(server)


def _scene_names(server) -> set[str]:
    return scene_node_names(server)


def test_server_on_free_port_and_shutdown_leaks_nothing():
    before = {t.name for t in threading.enumerate()}
    server = start_server(0)
    port = server.get_port()
    assert port > 0 and server_url(server) == f"http://127.0.0.1:{port}/"
    assert not _port_is_free(port)
    d = ReferenceDashboard(server, DashboardConfig(num_envs=1, rollout=SHORT, robot=False))
    d.close()
    stop_server(server)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not _port_is_free(port):
        time.sleep(0.1)
    assert _port_is_free(port)
    leaked = {t.name for t in threading.enumerate() if t.is_alive()} - before
    assert not [n for n in leaked if n.startswith("reference-")], leaked


def test_scene_has_expected_nodes(dash):
    names = _scene_names(dash.server)
    expected = [f"{ROOT}/terrain/mesh", f"{ROOT}/terrain/footholds", f"{ROOT}/camera"]
    for i in range(dash.B):
        for key in (
            "com_nominal",
            "com_consistent",
            "footsteps_nominal",
            "footsteps_projected",
            "swing_nominal",
            "swing_consistent",
            "hull",
            "stance_to_step",
            "com_marker",
        ):
            expected.append(f"{ROOT}/env{i}/{key}")
    missing = [n for n in expected if n not in names]
    assert not missing, missing


def test_vx_slider_moves_the_footsteps(dash):
    T = ReferenceConfig().T
    dash.gui_vx.value = 0.2
    before = dash.footsteps("nominal").copy()
    shown_before = np.asarray(dash.nodes["env0/footsteps_nominal"].points).copy()
    dash.gui_vx.value = 0.9
    after = dash.footsteps("nominal")
    stance = dash.footsteps("stance")
    assert before.shape == after.shape
    assert not np.allclose(before, after)
    # Flat ground, yaw 0: u_x = v_x T = 0.9 * 0.4 = 0.36 m ahead of the stance foot.
    np.testing.assert_allclose(after[:, 0] - stance[:, 0], 0.9 * T, atol=1e-9)
    shown = np.asarray(dash.nodes["env0/footsteps_nominal"].points)
    assert not np.allclose(shown, shown_before)
    # The scene shows exactly the footprints of the new footsteps of env 0.
    k = len(after) // dash.B
    yaw = np.zeros(k)
    expect = footprint_segments(after[:k], yaw, 0.012).astype(np.float32)
    np.testing.assert_allclose(shown, expect, atol=1e-6)
    assert dash.errors == []


def test_extreme_and_garbage_slider_values_are_clamped(dash):
    cfg = ReferenceConfig()
    dash.gui_vx.value = 1e9
    assert dash.command[0] == cfg.cmd_max[0]
    assert dash.gui_vx.value == cfg.cmd_max[0]  # the slider shows the clipped command
    dash.gui_wz.value = -1e9
    assert dash.command[2] == cfg.cmd_min[2]
    dash.set_command(float("nan"), float("inf"), float("-inf"))
    assert np.isfinite(dash.command).all()
    np.testing.assert_allclose(dash.command, [0.0, 0.0, 0.0])
    assert np.isfinite(dash.rollout.com_consistent_w).all()
    dash.gui_time.value = 1e6
    assert dash.frame == dash.rollout.num_frames - 1
    dash.gui_time.value = -5.0
    assert dash.frame == 0
    assert dash.errors == []


def test_bad_terrain_name_is_reported_not_raised(dash):
    with pytest.raises(ConfigError, match="terrain must be one of"):
        dash.set_terrain("lava", 0.5)
    # Through the GUI: the callback catches it and shows it; the state is kept.
    kind = dash.terrain.kind
    dash.gui_terrain.value = "lava"
    assert dash.terrain.kind == kind
    assert "ConfigError" in dash.gui_status.content
    assert len(dash.errors) == 1
    dash.errors.clear()
    dash.gui_terrain.value = "flat"


def test_switching_terrain_and_mode_mid_animation(dash):
    dash.gui_vx.value = 0.5
    dash.gui_play.value = True
    assert dash.playing
    for name in ("stairs_up", "rough", "stones", "flat"):
        dash.gui_terrain.value = name
        dash.gui_difficulty.value = 1.0 if name != "flat" else 0.0
        time.sleep(0.15)
    for mode in ReferenceMode:
        dash.gui_mode.value = mode.value
        assert dash.nodes["env0/swing_nominal"].visible == (mode != ReferenceMode.CONSISTENT)
        assert dash.nodes["env0/swing_consistent"].visible == (mode != ReferenceMode.UNMOD)
    f0 = dash.frame
    deadline = time.monotonic() + 10.0
    while dash.frame == f0 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert dash.frame != f0  # still animating
    dash.gui_play.value = False
    starts = dash.starts_xy_w.copy()
    dash.gui_reset.value = True  # a click: new random starts, rollout from there
    assert not np.allclose(dash.starts_xy_w, starts)
    # The first stance foot stands half a step width (0.24 / 2 m) beside the new start.
    first = dash.rollout.stance_pos_w[:, 0, :2]
    np.testing.assert_allclose(np.linalg.norm(first - dash.starts_xy_w, axis=1), 0.12, atol=1e-9)
    assert dash.errors == []
    assert dash.running


def test_terrain_heights_under_footsteps(dash):
    """On stairs the footsteps the gait lands on sit on the terrain surface."""
    dash.gui_mode.value = ReferenceMode.UNMOD.value
    dash.set_terrain("stairs_up", 1.0)
    dash.set_command(0.6, 0.0, 0.0)
    steps = dash.footsteps("stance")
    hf = dash.terrain.heightfield
    import torch

    z = hf.height_at(torch.as_tensor(steps[:, :2], dtype=hf.dtype)).double().numpy()
    np.testing.assert_allclose(steps[:, 2], z, atol=1e-5)
    assert steps[:, 2].max() > 0.1  # it climbed at least one riser (0.23 m at difficulty 1)
    dash.set_terrain("flat", 0.0)


def test_robot_and_depth_follow_the_reference():
    server = start_server(0)
    try:
        cfg = DashboardConfig(num_envs=1, terrain="stairs_up", rollout=SHORT, robot_stride=4)
        d = ReferenceDashboard(server, cfg)
        assert d.wait_idle(180)
        assert d.trajectory is not None, d.robot_status
        names = _scene_names(server)
        assert f"{ROOT}/env0/robot/pelvis/mesh" in names
        assert f"{ROOT}/env0/robot/left_ankle_roll_link/mesh" in names
        # The pelvis frame is at the reference CoM of the shown frame.
        d.set_frame(8)
        pelvis = np.asarray(d.robots[0].frames["pelvis"].position)
        np.testing.assert_allclose(pelvis, d.rollout.com_consistent_w[0, 8], atol=1e-4)
        assert d.depth.depth is not None, d.depth_status
        depth = d.depth.depth
        assert depth.shape == (d.trajectory.wxyz.shape[1], 26, 30)
        # The camera looks down at the ground in front of the robot: every ray hits within
        # a few metres.
        assert np.isfinite(depth).all() and depth.max() < 4.0
        # Self-scan: with the legs moved 100 m down, pixels the legs covered see farther.
        from viz.dashboard_depth import depth_scene, render_depth

        names = depth_scene(d.terrain).links.names
        away = d.trajectory.poses_of(0, names).copy()
        away[..., 2, 3] -= 100.0
        terrain_only = render_depth(d.terrain, d.trajectory.camera_pose_w[0], away)
        assert (depth <= terrain_only + 1e-5).all()
        assert (depth < terrain_only - 0.05).mean() > 0.02
        assert d.errors == []
        d.close()
    finally:
        stop_server(server)


def test_consistent_footsteps_lie_on_footholds_and_swings_clear_the_terrain():
    """Projected footsteps are on a foothold polygon (checked with shapely) at its plane height;
    the consistent swing and the upper hull never dip below the terrain; the nominal ones do."""
    import torch
    from shapely.geometry import Point

    server = start_server(0)
    try:
        cfg = DashboardConfig(
            num_envs=2, terrain="stairs_up", difficulty=1.0, robot=False, depth=False
        )
        d = ReferenceDashboard(server, cfg)
        r = d.rollout
        polys = d.terrain.footholds.shapely_polygons()
        fh = d.terrain.footholds
        proj = d.footsteps("projected")
        for p in proj:
            dist = [poly.distance(Point(p[0], p[1])) for poly in polys]
            i = int(np.argmin(dist))
            assert dist[i] < 1e-5
            z = fh.plane_height(torch.tensor([i]), torch.tensor(p[None, :2], dtype=fh.plane.dtype))
            np.testing.assert_allclose(p[2], float(z[0]), atol=1e-4)
        hf = d.terrain.heightfield

        def ground(xyz):
            xy = torch.as_tensor(xyz.reshape(-1, 3)[:, :2], dtype=hf.dtype)
            return hf.height_at(xy).double().numpy().reshape(xyz.shape[:-1])

        assert (r.swing_consistent_w[..., 2] >= ground(r.swing_consistent_w) - 1e-4).all()
        assert (r.hull_w[..., 2] >= ground(r.hull_w) - 1e-4).all()
        # The flat (unMod) swing cuts through the 0.23 m risers somewhere on the way up.
        assert (r.swing_nominal_w[..., 2] < ground(r.swing_nominal_w) - 0.05).any()
        hull = np.asarray(d.nodes["env0/hull"].points)
        assert hull.shape[0] > 10 and d.nodes["env0/hull"].visible
        d.close()
    finally:
        stop_server(server)
