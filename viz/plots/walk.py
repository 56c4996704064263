"""The shipped walking policy, played for 10 s in the sim-to-sim runner (plain MuJoCo, ONNX,
standing start): footprints and pelvis path over the reference, and the achieved forward
velocity against the command.

    python -m viz.plots.walk --out out [--policy policies/g1_flat_walk/policy.onnx]
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from torchref.deploy.loop import yaw_of  # noqa: E402
from viz.plots.policy_cli import run_render  # noqa: E402

SHIPPED_POLICY = Path(__file__).resolve().parents[2] / "policies" / "g1_flat_walk" / "policy.onnx"
"""The policy ``make demo`` plays."""
COMMAND = (0.3, 0.0, 0.0)
"""The demo's command: walk forward at 0.3 m/s."""


def footholds(stance_left: np.ndarray, sole_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where each step landed: the swing sole at the frame before each stance switch.

    Args:
        stance_left: Stance side per frame. Shape: (N,), bool.
        sole_w: Measured swing sole per frame. Shape: (N, 3).

    Returns:
        ``(xy, left)``: landing points (K, 2) and whether each was the left foot (K,).
    """
    k = np.flatnonzero(stance_left[1:] != stance_left[:-1])
    # Before the switch at k+1 the swinging foot is the one not standing at frame k.
    return sole_w[k, :2], ~stance_left[k]


def plot(rec, out_path: Path, command=COMMAND, control_dt: float = 0.02) -> Path:
    """Two panels of a :class:`torchref.deploy.Recording`; writes ``out_path`` (PNG)."""
    fig, (top, vel) = plt.subplots(1, 2, figsize=(13, 4.2), width_ratios=[2.2, 1])
    q = rec.qpos
    top.plot(rec.ref_com_pos_w[:, 0], rec.ref_com_pos_w[:, 1], "--", color="0.5",
             label="reference CoM (LIP)")  # fmt: skip
    top.plot(q[:, 0], q[:, 1], color="C0", label="pelvis (MuJoCo)")
    xy, left = footholds(rec.stance_left, rec.swing_sole_pos_w)
    top.scatter(*xy[left].T, marker="s", color="C2", label="left footholds", zorder=3)
    top.scatter(*xy[~left].T, marker="s", color="C3", label="right footholds", zorder=3)
    top.set_aspect("equal")
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    top.legend(loc="upper left", fontsize=8)
    top.set_title(f"{rec.time[-1]:.0f} s from standing, command v_x = {command[0]} m/s")
    yaw0 = yaw_of(q[0, 3:7])  # the start heading
    v = np.diff(q[:, :2], axis=0) @ np.array([np.cos(yaw0), np.sin(yaw0)]) / control_dt
    window = int(round(0.8 / control_dt))  # one gait cycle: the LIP sway averages out
    v_cycle = np.convolve(v, np.ones(window) / window, mode="valid")
    vel.plot(rec.time[1:], v, color="C0", alpha=0.3, label="v_x per control step")
    vel.plot(rec.time[window:], v_cycle, color="C0", label="v_x over a gait cycle")
    vel.axhline(command[0], color="k", ls=":", label="command")
    vel.set_xlabel("time (s)")
    vel.set_ylabel("forward velocity (m/s)")
    vel.legend(fontsize=8)
    fig.tight_layout()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=100)
    plt.close(fig)
    return out_path


def render(out: Path, policy: Path = SHIPPED_POLICY, duration_s: float = 10.0) -> list[Path]:
    """Play ``policy`` for ``duration_s`` at :data:`COMMAND`; the picture and the replay npz
    (for ``python -m viz.policy_replay --replay out/walk.npz``)."""
    from torchref.deploy import evaluate  # deferred: the demo's other stages need no onnx

    if not Path(policy).is_file():
        print(f"[walk] no policy at {policy}: train one (docs/training.md) to see it walk")
        return []
    report = evaluate(policy, {"walk": COMMAND}, episodes=1, duration_s=duration_s, record=True)
    rec = report.recordings["walk"]
    r = report.results[0]
    print(f"[walk] fell: {r.fall_rate > 0}, forward distance {r.forward_distance_m:.2f} m")
    return [plot(rec, Path(out) / "walk.png"), report.save_npz(Path(out) / "walk.npz")]


def main() -> None:
    run_render(__doc__, render, SHIPPED_POLICY)


if __name__ == "__main__":
    main()
