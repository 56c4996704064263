"""Navigation view: obstacles, plans, executed path and command plot from the closed loop."""

from __future__ import annotations

import numpy as np
import pytest

from planners.obstacles import HalfPlane
from tests.viser_scene import scene_node_names
from torchref.exceptions import ConfigError
from viz.dashboard_server import start_server, stop_server
from viz.navigation_dashboard import (
    ROOT,
    NavigationConfig,
    NavigationDashboard,
    half_plane_segment,
    prism_mesh,
)


@pytest.fixture(scope="module")
def nav():
    server = start_server(0)
    d = NavigationDashboard(server, NavigationConfig(course="random", seed=3, max_time_s=60.0))
    yield d
    d.close()
    stop_server(server)


def test_half_plane_segment_clips_to_the_box():
    # y >= 2 in the box [0, 10] x [0, 5]: the boundary y = 2 from x = 0 to x = 10.
    seg = half_plane_segment(HalfPlane((0.0, 1.0), 2.0), (0.0, 0.0, 10.0, 5.0))
    np.testing.assert_allclose(np.sort(seg[:, 0]), [0.0, 10.0], atol=1e-12)
    np.testing.assert_allclose(seg[:, 1], [2.0, 2.0], atol=1e-12)
    # x + y >= 1, scaled normal (2, 2) offset 2: the line x + y = 1 meets the unit box's axes.
    seg = half_plane_segment(HalfPlane((2.0, 2.0), 2.0), (0.0, 0.0, 1.0, 1.0))
    np.testing.assert_allclose(seg.sum(axis=1), [1.0, 1.0], atol=1e-12)
    assert half_plane_segment(HalfPlane((0.0, 1.0), 9.0), (0.0, 0.0, 1.0, 1.0)).shape == (0, 2)


def test_prism_mesh_is_closed_on_top_and_sides():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    v, f = prism_mesh(square, 0.5)
    assert v.shape == (9, 3) and f.shape == (12, 3)
    # Side area 4 * 1 * 0.5 = 2, top area 1: total 3.
    a = v[f[:, 1]] - v[f[:, 0]]
    b = v[f[:, 2]] - v[f[:, 0]]
    np.testing.assert_allclose(0.5 * np.linalg.norm(np.cross(a, b), axis=1).sum(), 3.0)


def test_scene_nodes_and_plan_follow_the_time(nav):
    names = scene_node_names(nav.server)
    for key in ("obstacles/inflated", "waypoints", "path_full", "path_done", "plan", "robot"):
        assert f"{ROOT}/{key}" in names, key
    assert any(n.startswith(f"{ROOT}/obstacles/ellipse") for n in names)
    r = nav.result
    t_mid = 0.5 * float(r.t[-1])
    nav.gui_time.value = t_mid
    assert nav.time_s == pytest.approx(round(t_mid, 2), abs=0.011)
    t_plan, plan_z = nav.current_plan()
    assert t_plan <= nav.time_s < t_plan + 0.8 + 1e-9  # re-planned every 0.8 s
    shown = np.asarray(nav.nodes["plan"].points)
    np.testing.assert_allclose(shown[:, 0, :2], plan_z[:-1, :2], atol=1e-5)
    k = int(np.searchsorted(r.t, nav.time_s))
    np.testing.assert_allclose(np.asarray(nav.nodes["robot"].position)[:2], r.z[k, :2])
    # The command plot holds the commands up to the shown time.
    t_plot = nav.gui_plot.data[0]
    assert t_plot[-1] <= nav.time_s + 1e-9 and t_plot[-1] > nav.time_s - 0.2
    np.testing.assert_allclose(nav.gui_plot.data[1], r.cmd[: len(r.t)][::5][: len(t_plot), 0])
    # Every cycle's plan, toggled from the panel: one polyline of N segments per solve.
    all_plans = nav.nodes["plans_all"]
    assert not all_plans.visible
    nav.gui_all_plans.value = True
    assert all_plans.visible
    n = len(r.plans[0][1].v)
    assert np.asarray(all_plans.points).shape == (len(r.plans) * n, 2, 3)
    nav.gui_all_plans.value = False
    assert nav.errors == []


def test_bad_gui_input_is_reported(nav):
    with pytest.raises(ConfigError):
        nav.rerun("moon", 0)
    nav.gui_time.value = float("nan")
    assert nav.time_s == 0.0
    nav.gui_time.value = 1e9
    assert nav.time_s == float(nav.result.t[-1])
    nav.gui_course.value = "random"
    nav.gui_seed.value = 4
    nav.gui_play.value = True
    nav.gui_run.value = True  # a click: re-runs the closed loop while playing
    assert nav.config.seed == 4 and nav.errors == []
    nav.gui_play.value = False
