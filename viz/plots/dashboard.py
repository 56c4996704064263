"""Demo: serve both dashboards, print their addresses, screenshot them with headless Chromium,
shut down.

``render(out_dir)`` is what ``make demo`` calls: it writes ``dashboard_reference.png`` and
``dashboard_navigation.png`` and leaves no server running, so it also works in CI. To keep the
dashboards open instead, run ``torchref-dashboard --navigation``.
"""

from __future__ import annotations

from pathlib import Path

from viz.dashboard_browser import HeadlessChromium
from viz.dashboard_rollout import RolloutConfig
from viz.dashboard_server import server_url, start_server, stop_server
from viz.navigation_dashboard import NavigationConfig, NavigationDashboard
from viz.reference_dashboard import DashboardConfig, ReferenceDashboard

WINDOW = (1280, 760)
"""Screenshot size in CSS pixels (width, height)."""

DEMO_FRAME = 14
"""Rollout frame shown in the reference screenshot (mid-swing of the second step)."""


def render(out_dir: Path) -> list[Path]:
    """Start both dashboards on free ports, screenshot them into ``out_dir``, stop them.

    Returns:
        The two PNG paths.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ref_server, nav_server = start_server(0), start_server(0)
    ref = nav = None
    try:
        cfg = DashboardConfig(
            num_envs=2, terrain="stairs_up", difficulty=0.75, rollout=RolloutConfig(duration=2.4)
        )
        ref = ReferenceDashboard(ref_server, cfg)
        nav = NavigationDashboard(nav_server, NavigationConfig(course="default"))
        print(f"reference dashboard: {server_url(ref_server)}", flush=True)
        print(f"navigation dashboard: {server_url(nav_server)}", flush=True)
        ref.wait_idle(300)
        ref.set_frame(DEMO_FRAME)
        nav.set_time(0.6 * float(nav.result.t[-1]))
        paths = [out_dir / "dashboard_reference.png", out_dir / "dashboard_navigation.png"]
        with HeadlessChromium(*WINDOW) as browser:
            for server, path in zip((ref_server, nav_server), paths):
                shot = browser.screenshot(
                    server_url(server), path, ready=lambda s=server: bool(s.get_clients())
                )
                if shot.console_errors:
                    print(f"console errors on {path.name}: {shot.console_errors}")
        return paths
    finally:
        for d in (ref, nav):
            if d is not None:
                d.close()
        stop_server(ref_server)
        stop_server(nav_server)


if __name__ == "__main__":
    for p in render(Path("out")):
        print(p)
