"""Example 03: a turning, side-stepping command on stepping stones, nominal vs projected steps.

Shows one env on the hardest stepping-stone field (0.35 m stones, 0.30 m gaps, 0.6 m deep)
walking at v_x 0.4 m/s, v_y 0.1 m/s while turning at 0.4 rad/s: many nominal LIP footsteps
(orange) fall into the gaps and are projected onto the nearest stone (green), and the
terrain-consistent swing curves (blue) climb out of and over the gaps along the upper hull
(magenta) while the flat unMod-Ref curves (orange) do not see them. Toggle "show" between
"terrain-consistent", "unMod-Ref" and "both"; "Reset to a random start" draws a new start.

Run: ``python viz/examples/03_stepping_stones_turning.py`` and open the printed address.
"""

from __future__ import annotations

import argparse

from viz.dashboard_server import serve_dashboard, server_url, start_server
from viz.reference_dashboard import DashboardConfig, ReferenceDashboard


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--no-serve", action="store_true", help="build the view and exit (tests)")
    a = p.parse_args(argv)
    server = start_server(a.port)
    cfg = DashboardConfig(
        num_envs=1, terrain="stones", difficulty=1.0, command=(0.4, 0.1, 0.4), play=not a.no_serve
    )
    dash = ReferenceDashboard(server, cfg)
    print(f"reference dashboard: {server_url(server)}", flush=True)
    serve_dashboard(server, dash, serve=not a.no_serve, prepare=lambda: dash.wait_idle(300))


if __name__ == "__main__":
    main()
