"""Demo figure: flat LIP references for a few SE(2) commands (CoM, footsteps, swing curves,
swing height, CoM height and arm sinusoids)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from torchref.gait import GaitState  # noqa: E402
from torchref.reference import ReferenceConfig, flat_reference  # noqa: E402

COMMANDS = {
    "forward 0.6 m/s": (0.6, 0.0, 0.0),
    "diagonal 0.4 / 0.2 m/s": (0.4, 0.2, 0.0),
    "turning 0.5 m/s, 0.6 rad/s": (0.5, 0.0, 0.6),
    "in place": (0.0, 0.0, 0.0),
}


def rollout(cfg: ReferenceConfig, duration: float = 2.4, dt: float = 0.01) -> dict:
    """Roll the gait forward for every demo command at once (one batch)."""
    cmd = torch.tensor(list(COMMANDS.values()), dtype=torch.float64)
    gait = GaitState.standing(len(COMMANDS), cfg, dtype=torch.float64)
    keys = ("com_pos_w", "swing_pos_w", "step_target_pos_w", "com_height", "arm_pitch")
    hist = {k: [] for k in keys + ("stance_pos_w",)}
    for _ in range(int(duration / dt)):
        ref = flat_reference(cmd, gait, cfg)
        for k in keys:
            hist[k].append(getattr(ref, k))
        hist["stance_pos_w"].append(gait.stance_pos_w)
        gait = gait.advance(dt, cfg, ref.step_target_pos_w, ref.step_target_yaw_w)
    out = {k: torch.stack(v, dim=1) for k, v in hist.items()}
    out["t"] = torch.arange(int(duration / dt)) * dt
    return out


def render(out_dir: Path) -> list[Path]:
    """Write ``reference.png`` into ``out_dir`` and return its path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg = ReferenceConfig()
    h = rollout(cfg)
    fig, axes = plt.subplots(2, 3, figsize=(15, 8.5))
    for i, name in enumerate(COMMANDS):
        ax = axes.flat[i] if i < 3 else axes[1, 0]
        com, sw, st = h["com_pos_w"][i], h["swing_pos_w"][i], h["stance_pos_w"][i]
        ax.plot(com[:, 0], com[:, 1], "k-", lw=2, label="CoM")
        sw = sw.clone()
        switched = (st[1:] != st[:-1]).any(dim=-1)
        sw[1:][switched] = float("nan")  # one curve per step, no line across a stance switch
        ax.plot(sw[:, 0], sw[:, 1], "-", color="tab:orange", lw=1, label="swing foot")
        feet = torch.unique(st[:, :2], dim=0)
        ax.plot(feet[:, 0], feet[:, 1], "s", color="tab:blue", ms=7, label="footholds")
        ax.set_title(name)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper left", fontsize=8)
    t = h["t"]
    ax = axes[1, 1]
    ax.plot(t, h["swing_pos_w"][0, :, 2], label="swing z (forward)")
    ax.plot(t, h["com_height"][0], label="CoM height z_d (forward)")
    ax.plot(t, h["com_height"][3], "--", label="CoM height z_d (in place)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("height [m]")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[1, 2]
    ax.plot(t, h["arm_pitch"][0, :, 0], label="left shoulder pitch")
    ax.plot(t, h["arm_pitch"][0, :, 1], label="right shoulder pitch")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("angle [rad]")
    ax.set_title("arm sinusoids (forward 0.6 m/s)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.suptitle("torchref flat LIP references (T = 0.4 s, z0 = 0.75 m, w = 0.24 m)")
    fig.tight_layout()
    path = out_dir / "reference.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]
