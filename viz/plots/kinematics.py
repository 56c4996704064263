"""Demo figure: the G1 skeleton from torch FK in the standing keyframe and in a walking pose
placed on the LIP reference by IK, with the sole frames and the chest camera's frustum."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from torchref.gait import GaitState  # noqa: E402
from torchref.ik import IKConfig, reference_state  # noqa: E402
from torchref.kinematics import G1Kinematics  # noqa: E402
from torchref.reference import ReferenceConfig, flat_reference  # noqa: E402
from torchref.robots import g1  # noqa: E402

FX, FY, CX, CY = g1.CAMERA_INTRINSICS  # pixels of the policy's depth image
H, W = g1.CAMERA_IMAGE_HW


def _frustum_ground_hits(R_opt: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Where the four image-corner rays meet the ground z = 0 (or 3 m out if they miss)."""
    corners = torch.tensor(
        [[(u - CX) / FX, (v - CY) / FY, 1.0] for u, v in ((0, 0), (W, 0), (W, H), (0, H))],
        dtype=p.dtype,
    )
    d = corners @ R_opt.T  # world directions
    t = torch.where(d[:, 2] < -1e-6, -p[2] / d[:, 2], torch.full_like(d[:, 2], 3.0))
    return p + t[:, None] * d


def _draw(ax, kin: G1Kinematics, qpos: torch.Tensor, title: str) -> None:
    R, p = kin.forward_unchecked(qpos)
    p = p[0]
    for i in range(1, kin.nbody):
        j = kin._parent[i]
        ax.plot(*zip(p[j].tolist(), p[i].tolist()), color="0.25", lw=2)
    occl = [kin.body_names.index(b) for b in g1.SELF_OCCLUSION_BODIES]
    ax.scatter(*p[occl].T.tolist(), color="tab:orange", s=18, label="self-occlusion links")
    frames = kin.frame_poses(qpos, [*g1.SOLE_FRAMES, g1.CAMERA_OPTICAL_FRAME])
    for name in g1.SOLE_FRAMES:
        T = frames[name][0]
        for k, c in enumerate(("r", "g", "b")):
            tip = T[:3, 3] + 0.08 * T[:3, k]
            ax.plot(*zip(T[:3, 3].tolist(), tip.tolist()), color=c, lw=1.5)
    T = frames[g1.CAMERA_OPTICAL_FRAME][0]
    cam = T[:3, 3]
    hits = _frustum_ground_hits(T[:3, :3], cam)
    for h in hits:
        ax.plot(*zip(cam.tolist(), h.tolist()), color="tab:blue", lw=0.8)
    ring = torch.cat([hits, hits[:1]])
    ax.plot(*ring.T.tolist(), color="tab:blue", lw=0.8, label="camera frustum to ground")
    ax.scatter(*cam.tolist(), color="tab:blue", s=20)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    c = p[0]
    ax.set_xlim(c[0].item() - 0.5, c[0].item() + 1.3)
    ax.set_ylim(c[1].item() - 0.9, c[1].item() + 0.9)
    ax.set_zlim(0.0, 1.8)
    ax.set_box_aspect((1.8, 1.8, 1.8))
    ax.view_init(elev=15, azim=-60)


def render(out_dir: Path) -> list[Path]:
    """Write ``kinematics_g1.png`` into ``out_dir`` and return its path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    kin = G1Kinematics(dtype=torch.float64)
    cfg = ReferenceConfig()
    gait = GaitState.standing(
        1, cfg, phase_time=torch.tensor([0.2], dtype=torch.float64), dtype=torch.float64
    )
    ref = flat_reference(torch.tensor([[0.6, 0.0, 0.0]], dtype=torch.float64), gait, cfg)
    q_walk, _, ok = reference_state(kin, ref, IKConfig(seeds=1))
    fig = plt.figure(figsize=(10, 5))
    ax1 = fig.add_subplot(1, 2, 1, projection="3d")
    _draw(ax1, kin, kin.default_qpos, "standing keyframe: sole frames (rgb) and camera")
    ax2 = fig.add_subplot(1, 2, 2, projection="3d")
    status = "converged" if bool(ok[0]) else "NOT converged"
    _draw(ax2, kin, q_walk, f"IK on the LIP reference, v_x 0.6 m/s, mid-swing ({status})")
    ax1.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    path = out_dir / "kinematics_g1.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


if __name__ == "__main__":
    print(render(Path("out")))
