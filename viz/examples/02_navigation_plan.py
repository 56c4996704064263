"""Example 02: the navigation MPC in closed loop on the default ~80 m course.

Shows the obstacles (brown ellipse prisms, grey fences; orange outlines are the obstacles
inflated by the robot radius, which the CBF-MPC keeps out of), the waypoints (magenta), the
executed path (blue up to the shown time, grey ahead), the MPC plan of the current 0.8 s
re-planning cycle (green) and the 10 Hz tracker's commands v_par, v_perp, omega up to the shown
time (panel plot). "Run" re-runs the closed loop for the chosen course and seed.

Run: ``python viz/examples/02_navigation_plan.py`` and open the printed address
(``--screenshot out.png`` saves a headless-Chromium screenshot and exits).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from viz.dashboard_server import serve_dashboard, server_url, start_server
from viz.navigation_dashboard import NavigationConfig, NavigationDashboard


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--port", type=int, default=8081)
    p.add_argument("--course", default="default", choices=("default", "random"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--screenshot", type=Path, help="save a screenshot here and exit")
    p.add_argument("--no-serve", action="store_true", help="build the view and exit (tests)")
    a = p.parse_args(argv)
    server = start_server(a.port)
    cfg = NavigationConfig(course=a.course, seed=a.seed, play=a.screenshot is None)
    dash = NavigationDashboard(server, cfg)
    print(f"navigation dashboard: {server_url(server)}", flush=True)

    def half_way() -> None:
        dash.set_time(0.5 * float(dash.result.t[-1]))

    serve_dashboard(
        server,
        dash,
        screenshot=a.screenshot,
        serve=not a.no_serve,
        prepare=half_way if a.screenshot is not None else None,
    )


if __name__ == "__main__":
    main()
