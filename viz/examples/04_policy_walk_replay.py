"""Example 04: a trained policy's walk in plain MuJoCo, replayed against its reference.

Shows episode 0 of each command set the sim-to-sim runner recorded (``torchref-eval --record``):
the G1 posed from the recorded MuJoCo state, its pelvis path (blue) over the reference CoM path
(grey), the reference swing-foot points (orange) against the measured swing sole (magenta),
and a footprint where each step landed (green left, red right). The yellow and orange spheres
are the reference CoM and swing target at the shown time. Pick a command set, press "play",
scrub the time slider or change the speed.

The recording needs a trained policy; make one with
``torchref-eval --policy policies/g1_flat_walk/policy.onnx --record policies/g1_flat_walk/run.npz``
(add ``--episodes 1`` for a quick one).

Run: ``python viz/examples/04_policy_walk_replay.py [--replay run.npz]`` and open the printed
address (``--screenshot out.png`` saves a headless-Chromium screenshot and exits).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from viz.dashboard_server import serve_dashboard, server_url, start_server, stop_server
from viz.policy_replay import PolicyReplayView, load_replay

DEFAULT_REPLAY = Path(__file__).resolve().parents[2] / "policies" / "g1_flat_walk" / "run.npz"
"""Where ``torchref-eval --record`` of the shipped policy is expected."""


def main(argv: list[str] | None = None) -> int:
    """Serve the replay; returns 1 (after a one-line message) when there is no recording."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--replay", type=Path, default=DEFAULT_REPLAY, help="npz of --record")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--screenshot", type=Path, help="save a screenshot here and exit")
    p.add_argument("--no-serve", action="store_true", help="build the view and exit (tests)")
    a = p.parse_args(argv)
    if not a.replay.is_file():
        # Returned, not raised: the examples test builds every example without a policy.
        hint = f"torchref-eval --policy {a.replay.parent / 'policy.onnx'} --record {a.replay}"
        print(f"no recording at {a.replay}; make one with: {hint}", file=sys.stderr)
        return 1
    replays = load_replay(a.replay)
    server = start_server(a.port)
    try:
        view = PolicyReplayView(server, replays, play=a.screenshot is None and not a.no_serve)
    except BaseException:
        stop_server(server)
        raise
    print(f"policy replay: {server_url(server)}", flush=True)

    def half_way() -> None:
        view.set_frame(view.num_frames // 2)

    serve_dashboard(
        server,
        view,
        screenshot=a.screenshot,
        serve=not a.no_serve,
        prepare=half_way if a.screenshot is not None else None,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
