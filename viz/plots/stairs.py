"""The shipped terrain policy climbing and descending a flight of 0.15 m stairs in plain MuJoCo
(ONNX + sidecar, standing start, full contacts): side view of the pelvis and both soles over the
stair profile, with the terrain-consistent reference it tracks.

    python -m viz.plots.stairs --out out [--policy policies/g1_terrain_scan/policy.onnx]
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from viz.plots.policy_cli import run_render  # noqa: E402

SHIPPED_POLICY = (
    Path(__file__).resolve().parents[2] / "policies" / "g1_terrain_scan" / "policy.onnx"
)
"""The terrain policy ``make demo`` plays."""
CASES = ("stairs_up_0.15", "stairs_down_0.15")
"""The flights of the picture."""


def side_view(ax, rec, title: str) -> None:
    """One panel: x-z of a :class:`torchref.deploy.terrain_eval.ClimbRecording`."""
    ax.fill_between(rec.profile_x_w, rec.profile_z_w, rec.profile_z_w.min() - 0.2,
                    color="0.85", step=None, label="terrain")  # fmt: skip
    ax.plot(rec.profile_x_w, rec.profile_z_w, color="0.4", lw=1)
    ax.plot(rec.ref_com_pos_w[:, 0], rec.ref_com_pos_w[:, 2], "--", color="0.3",
            label="reference pelvis")  # fmt: skip
    ax.plot(rec.pelvis_pos_w[:, 0], rec.pelvis_pos_w[:, 2], color="C0", label="pelvis")
    ax.plot(rec.sole_pos_w[:, 0, 0], rec.sole_pos_w[:, 0, 2], color="C2", lw=1, label="left sole")
    ax.plot(rec.sole_pos_w[:, 1, 0], rec.sole_pos_w[:, 1, 2], color="C3", lw=1, label="right sole")
    ax.plot(rec.ref_swing_pos_w[:, 0], rec.ref_swing_pos_w[:, 2], ":", color="k", lw=0.8,
            label="reference swing sole")  # fmt: skip
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_title(title, fontsize=10)


def render(out: Path, policy: Path = SHIPPED_POLICY) -> list[Path]:
    """Run episode 0 of each case and write ``stairs_climb.png``; nothing without a policy."""
    if not Path(policy).is_file():
        print(f"[viz.plots.stairs] no terrain policy at {policy}: skipped")
        return []
    from torchref.deploy.terrain_eval import evaluate_terrains

    recs: dict = {}
    results = evaluate_terrains(policy, list(CASES), episodes=1, duration_s=25.0,
                                recordings=recs)  # fmt: skip
    fig, axes = plt.subplots(len(CASES), 1, figsize=(12, 3.6 * len(CASES)))
    for ax, r in zip(np.atleast_1d(axes), results, strict=True):
        outcome = "fell" if r.falls else ("reached the platform" if r.success_rate else "timed out")
        side_view(ax, recs[r.terrain], f"{r.terrain}: {outcome}, command {r.commands_mps[0]} m/s")
    np.atleast_1d(axes)[0].legend(loc="upper left", fontsize=7, ncol=3)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    path = out / "stairs_climb.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


def main() -> None:
    run_render(__doc__, render, SHIPPED_POLICY)


if __name__ == "__main__":
    main()
