"""Example 01: the terrain-consistent reference against unMod-Ref on stairs, in the browser.

Shows two envs walking up pyramid stairs (difficulty 0.75, 0.185 m risers) at 0.5 m/s: the flat
(unMod-Ref) swing curves in orange cut through the risers, the terrain-consistent ones in blue
clear them over the upper hull of the terrain (magenta); green footprints are the footsteps
projected onto the foothold polygons (white outlines), orange ones the nominal LIP footsteps;
red lines join each stance foot to its projected step (the CoM rises along them). The G1 is
posed on the consistent reference by leg IK, and the chest camera's 26x30 depth image (legs
self-scanned) is in the side panel. Press "play", or scrub the time slider.

Run: ``python viz/examples/01_reference_on_stairs.py`` and open the printed address
(``--screenshot out.png`` saves a headless-Chromium screenshot and exits).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from viz.dashboard_rollout import ReferenceMode
from viz.dashboard_server import serve_dashboard, server_url, start_server
from viz.reference_dashboard import DashboardConfig, ReferenceDashboard


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--screenshot", type=Path, help="save a screenshot here and exit")
    p.add_argument("--no-serve", action="store_true", help="build the view and exit (tests)")
    a = p.parse_args(argv)
    server = start_server(a.port)
    cfg = DashboardConfig(
        num_envs=2,
        terrain="stairs_up",
        difficulty=0.75,
        command=(0.5, 0.0, 0.0),
        mode=ReferenceMode.BOTH,
        play=a.screenshot is None and not a.no_serve,
    )
    dash = ReferenceDashboard(server, cfg)
    print(f"reference dashboard: {server_url(server)}", flush=True)
    serve_dashboard(
        server,
        dash,
        screenshot=a.screenshot,
        serve=not a.no_serve,
        prepare=lambda: dash.wait_idle(300),
    )


if __name__ == "__main__":
    main()
