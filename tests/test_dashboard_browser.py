"""A real headless Chromium opens both dashboards and renders their WebGL scenes.

Needs Debian's ``chromium`` (``make test`` installs it when missing). One browser visits both
pages (SwiftShader's shader compilation dominates a visit; the second page reuses it).
"""

from __future__ import annotations

import numpy as np
import pytest

from viz.dashboard_browser import HeadlessChromium, find_chromium
from viz.dashboard_rollout import RolloutConfig
from viz.dashboard_server import server_url, start_server, stop_server
from viz.navigation_dashboard import NavigationConfig, NavigationDashboard
from viz.reference_dashboard import DashboardConfig, ReferenceDashboard

pytestmark = [pytest.mark.slow, pytest.mark.browser]


def scene_region(image: np.ndarray) -> np.ndarray:
    """The 3-D canvas left of viser's control panel (the panel is ~330 px wide on the right)."""
    return image[:, : image.shape[1] - 360, :3].astype(np.float64)


def test_chromium_is_installed():
    assert find_chromium() is not None, "install Debian's chromium (make browser)"


@pytest.fixture(scope="module")
def shots(tmp_path_factory):
    out = tmp_path_factory.mktemp("shots")
    ref_server, nav_server = start_server(0), start_server(0)
    ref = nav = None
    try:
        cfg = DashboardConfig(
            num_envs=1, terrain="stairs_up", rollout=RolloutConfig(duration=1.6), robot_stride=4
        )
        ref = ReferenceDashboard(ref_server, cfg)
        nav = NavigationDashboard(nav_server, NavigationConfig(course="random", max_time_s=40.0))
        assert ref.wait_idle(180)
        with HeadlessChromium(width=960, height=600) as browser:
            a = browser.screenshot(
                server_url(ref_server),
                out / "ref.png",
                ready=lambda: bool(ref_server.get_clients()),
            )
            b = browser.screenshot(
                server_url(nav_server),
                out / "nav.png",
                ready=lambda: bool(nav_server.get_clients()),
            )
        yield {"reference": (a, ref), "navigation": (b, nav)}
    finally:
        for d in (ref, nav):
            if d is not None:
                d.close()
        stop_server(ref_server)
        stop_server(nav_server)


@pytest.mark.parametrize("view", ["reference", "navigation"])
def test_page_renders_scene_without_console_errors(shots, view):
    shot, dash = shots[view]
    assert shot.console_errors == []
    assert shot.image.shape[:2] == (600, 960)
    canvas = scene_region(shot.image)
    grey = canvas.mean(axis=-1)
    # A blank (white or black) canvas has std 0; terrain, obstacles, lines and robot give
    # structure, and coloured pixels (terrain colour map, obstacle prisms) are present.
    assert grey.std() > 10.0, grey.std()
    chroma = canvas.max(axis=-1) - canvas.min(axis=-1)
    assert (chroma > 40).mean() > 0.01, (chroma > 40).mean()
    assert dash.errors == []
