"""A real headless Chromium opens the reference inspector and renders its WebGL scene.

Needs Debian's ``chromium`` (``.ci/run`` installs it when missing).
"""

from __future__ import annotations

import numpy as np
import pytest

from viz.dashboard_browser import capture, find_chromium
from viz.dashboard_rollout import RolloutConfig
from viz.dashboard_server import server_url, start_server, stop_server
from viz.reference_dashboard import DashboardConfig, ReferenceDashboard


def scene_region(image: np.ndarray) -> np.ndarray:
    """The 3-D canvas left of viser's control panel (the panel is ~330 px wide on the right)."""
    return image[:, : image.shape[1] - 360, :3].astype(np.float64)


def test_chromium_is_installed():
    assert find_chromium() is not None, "install Debian's chromium (see .ci/run)"


@pytest.fixture(scope="module")
def served():
    server = start_server(0)
    cfg = DashboardConfig(
        num_envs=1, terrain="stairs_up", rollout=RolloutConfig(duration=1.6), robot_stride=4
    )
    dash = ReferenceDashboard(server, cfg)
    assert dash.wait_idle(180)
    yield server, dash
    dash.close()
    stop_server(server)


def test_page_renders_scene_without_console_errors(served, tmp_path):
    server, dash = served
    shot = capture(
        server_url(server),
        tmp_path / "reference.png",
        width=1100,
        height=700,
        ready=lambda: bool(server.get_clients()),
        settle_s=4.0,
    )
    assert shot.console_errors == []
    assert shot.image.shape[:2] == (700, 1100)
    canvas = scene_region(shot.image)
    grey = canvas.mean(axis=-1)
    # A blank (white or black) canvas has std 0; the terrain, lines and robot give structure.
    assert grey.std() > 10.0, grey.std()
    # The height colour map of the terrain is green to brown: some clearly non-grey pixels.
    chroma = canvas.max(axis=-1) - canvas.min(axis=-1)
    assert (chroma > 40).mean() > 0.05
    assert dash.errors == []
