"""Demo figure: a walk up pyramid stairs with the flat (unMod-Ref) and terrain-consistent
references -- nominal vs projected footsteps on the foothold polygons (top view) and the swing
curves over the heightfield profile (side view)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.patches import Polygon as MplPolygon  # noqa: E402

from torchref.consistency import ConsistencyConfig, make_consistent  # noqa: E402
from torchref.gait import GaitState  # noqa: E402
from torchref.reference import ReferenceConfig, flat_reference  # noqa: E402
from torchref.terrain.footholds import build_footholds  # noqa: E402
from torchref.terrain.generator import TerrainType, generate, single_config  # noqa: E402
from torchref.terrain.index import build_index  # noqa: E402


def walk(num_steps: int = 11, dt: float = 0.02, vx: float = 0.55):
    """One env walking +x up the hardest stairs; both references along the same gait."""
    grid = generate(single_config(TerrainType.STAIRS_UP, num_levels=2))
    fh = build_footholds(grid)
    idx = build_index(fh, grid.heightfield).to(dtype=torch.float64)
    cx, cy = grid.sub(1, 0).centre_xy_w
    cfg = ReferenceConfig()
    start = torch.tensor([[cx - 3.75, cy + 0.03]], dtype=torch.float64)
    gait = GaitState.standing(1, cfg, base_xy_w=start, dtype=torch.float64)
    cmd = torch.tensor([[vx, 0.0, 0.0]], dtype=torch.float64)
    keys = ("swing_pos_w", "step_target_pos_w", "com_pos_w")
    hist = {m: {k: [] for k in keys} for m in ("flat", "cons")}
    for _ in range(int(num_steps * cfg.T / dt)):
        flat = flat_reference(cmd, gait, cfg)
        cons, _ = make_consistent(flat, idx, cfg.T, ConsistencyConfig())
        for m, r in (("flat", flat), ("cons", cons)):
            for k in keys:
                hist[m][k].append(getattr(r, k)[0])
        gait = gait.advance(dt, cfg, cons.step_target_pos_w, cons.step_target_yaw_w)
    out = {m: {k: torch.stack(v).numpy() for k, v in d.items()} for m, d in hist.items()}
    return grid, fh, out, cfg, dt


def render(out_dir: Path) -> list[Path]:
    """Writes ``terrain_consistency.png`` into ``out_dir``; returns its path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    grid, fh, h, cfg, dt = walk()
    hf = grid.heightfield
    per_step = int(round(cfg.T / dt))
    swing_c, swing_f = h["cons"]["swing_pos_w"], h["flat"]["swing_pos_w"]
    tgt_c = h["cons"]["step_target_pos_w"][per_step - 1 :: per_step]
    tgt_f = h["flat"]["step_target_pos_w"][per_step - 1 :: per_step]
    x_lo, x_hi = swing_c[:, 0].min() - 0.3, swing_c[:, 0].max() + 0.3
    y_lo, y_hi = swing_c[:, 1].min() - 0.35, swing_c[:, 1].max() + 0.35

    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(11, 8.5), height_ratios=[1, 1.15])
    x0, y0, x1, y1 = hf.bounds
    ax0.imshow(
        hf.heights.numpy(),
        origin="lower",
        extent=(x0, x1, y0, y1),
        cmap="terrain",
        interpolation="nearest",
        alpha=0.85,
    )
    verts = fh.vertices_xy_w.numpy()
    counts = fh.num_vertices.numpy()
    for v, k in zip(verts, counts):
        if v[:, 0].max() < x_lo or v[:, 0].min() > x_hi or v[:, 1].max() < y_lo:
            continue
        ax0.add_patch(MplPolygon(v[:k], closed=True, fill=False, ec="k", lw=0.6, alpha=0.7))
    ax0.plot(swing_c[:, 0], swing_c[:, 1], "-", c="tab:blue", lw=0.8, alpha=0.6)
    ax0.scatter(tgt_f[:, 0], tgt_f[:, 1], marker="x", c="tab:red", s=40, label="nominal u_d")
    ax0.scatter(tgt_c[:, 0], tgt_c[:, 1], marker="o", c="tab:blue", s=28, label="projected u*_d")
    for a, b in zip(tgt_f, tgt_c):
        ax0.plot([a[0], b[0]], [a[1], b[1]], c="tab:gray", lw=0.8)
    ax0.set_xlim(x_lo, x_hi)
    ax0.set_ylim(y_lo, y_hi)
    ax0.set_aspect("equal")
    ax0.set_title("Top view: foothold polygons (black), nominal vs projected footsteps")
    ax0.legend(loc="upper left", fontsize=8)

    # Side view: the stair profile (the risers run along y here) and both swing curves.
    xs = np.linspace(x_lo, x_hi, 1200)
    prof = np.stack([xs, np.full_like(xs, float(swing_c[0, 1]))], axis=1)
    ground = hf.height_at(torch.from_numpy(prof).float()).numpy()
    ax1.fill_between(xs, ground.min() - 0.1, ground, color="0.8", label="heightfield profile")
    ground_c = hf.height_at(torch.from_numpy(swing_c[:, :2]).float()).numpy()
    ax1.plot(swing_c[:, 0], swing_c[:, 2], ".", ms=1.5, c="tab:blue", label="consistent swing")
    ax1.plot(swing_f[:, 0], swing_f[:, 2], ".", ms=1.5, c="tab:red", label="flat (unMod-Ref)")
    ax1.plot(
        h["cons"]["com_pos_w"][:, 0],
        h["cons"]["com_pos_w"][:, 2] - cfg.z0 + 0.9,
        c="tab:green",
        lw=1,
        label="CoM z - z0 + 0.9 (consistent)",
    )
    pen_f = (hf.height_at(torch.from_numpy(swing_f[:, :2]).float()).numpy() - swing_f[:, 2]).max()
    pen_c = (ground_c - swing_c[:, 2]).max()
    ax1.set_title(
        f"Side view: max swing penetration flat {max(pen_f, 0) * 100:.1f} cm, "
        f"consistent {max(pen_c, 0) * 1000:.2f} mm"
    )
    ax1.set_xlabel("x [m]")
    ax1.set_ylabel("z [m]")
    ax1.set_xlim(x_lo, x_hi)
    ax1.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    path = out_dir / "terrain_consistency.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


if __name__ == "__main__":
    import sys

    print(render(Path(sys.argv[1] if len(sys.argv) > 1 else "out")))
