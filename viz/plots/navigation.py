"""Demo figure: one closed-loop run of the CBF-MPC (OSQP-SQP) + tracker on the default ~80 m
course: obstacles (raw and inflated), executed path, a few MPC plans, solve times, clearance."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

from planners import Ellipse, HalfPlane, NavMPC  # noqa: E402
from planners.course import default_course  # noqa: E402
from planners.simulation import SimConfig, clearance, run_closed_loop  # noqa: E402


def _draw_half_plane(ax, hp: HalfPlane, xlim, ylim, **kw) -> None:
    """Shade the unsafe side (h < 0) of a half-plane inside the axes box."""
    xs = np.linspace(*xlim, 300)
    ys = np.linspace(*ylim, 300)
    X, Y = np.meshgrid(xs, ys)
    H = hp.h(np.stack([X, Y], axis=-1))
    ax.contourf(X, Y, H, levels=[-1e9, 0.0], **kw)


def render(out_dir: Path) -> list[Path]:
    """Write ``navigation.png`` into ``out_dir`` and return its path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    course = default_course()
    mpc = NavMPC(list(course.obstacles), max_obstacles=8, solver="osqp")
    res = run_closed_loop(mpc, course, sim=SimConfig(max_time_s=200.0, seed=0, keep_plans_every=12))

    fig = plt.figure(figsize=(17, 7))
    grid = fig.add_gridspec(2, 3, width_ratios=[2.2, 2.2, 1.4], height_ratios=[1, 1])
    ax = fig.add_subplot(grid[:, :2])
    xlim, ylim = (-3.5, 79.0), (-5.0, 15.5)
    for ob in course.raw_obstacles:
        if isinstance(ob, HalfPlane):
            _draw_half_plane(ax, ob, xlim, ylim, colors=["0.55"], alpha=0.6)
    for ob in course.obstacles:
        if isinstance(ob, HalfPlane):
            _draw_half_plane(ax, ob, xlim, ylim, colors=["0.85"], alpha=0.5)
    for raw, inf in zip(course.raw_obstacles, course.obstacles, strict=True):
        if isinstance(raw, Ellipse):
            b = raw.boundary(128)
            ax.fill(b[:, 0], b[:, 1], color="tab:brown", alpha=0.8, lw=0)
            bi = inf.boundary(128)
            ax.plot(*np.vstack([bi, bi[:1]]).T, color="tab:brown", lw=0.8, ls="--")
    for _, plan in res.plans:
        ax.plot(plan.z[:, 0], plan.z[:, 1], color="tab:blue", lw=1.0, alpha=0.55)
        ax.plot(plan.z[0, 0], plan.z[0, 1], "o", color="tab:blue", ms=3)
    speed = np.r_[np.linalg.norm(np.diff(res.z[:, :2], axis=0), axis=1) / np.diff(res.t), 0.0]
    segs = np.stack([res.z[:-1, :2], res.z[1:, :2]], axis=1)
    lc = LineCollection(segs, cmap="viridis", array=speed[:-1], linewidths=2.2)
    ax.add_collection(lc)
    fig.colorbar(lc, ax=ax, fraction=0.025, pad=0.01, label="executed speed [m/s]")
    ax.plot(*course.waypoints[:, :2].T, "k*", ms=11, label="waypoints")
    ax.plot(*course.start[:2], "ks", ms=8, label="start")
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    verdict = "reached" if res.reached_goal else "NOT reached"
    ax.set_title(
        "CBF-MPC (OSQP-SQP, N=25, dt=0.4 s) + 10 Hz tracker on an SE(2) plant (lag + noise)\n"
        f"{res.path_length_m:.1f} m in {res.time_s:.1f} s, goal {verdict}, min h = {res.min_h:.3f}"
    )
    ax.plot([], [], color="tab:blue", label="MPC plans (every 12th)")
    ax.plot([], [], color="tab:brown", ls="--", label="inflated by robot radius")
    ax.legend(loc="lower right", fontsize=8)

    ax2 = fig.add_subplot(grid[0, 2])
    t_solve = np.arange(len(res.solve_times_s)) * 0.8
    ax2.plot(t_solve, res.solve_times_s * 1e3, ".", ms=4)
    ax2.set_yscale("log")
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel("solve time [ms]")
    ax2.set_title(f"per-solve wall time (median {np.median(res.solve_times_s) * 1e3:.1f} ms)")
    ax3 = fig.add_subplot(grid[1, 2])
    _, d = clearance(list(course.obstacles), res.z[:, :2])
    ax3.plot(res.t, d)
    ax3.axhline(0.0, color="r", lw=0.8)
    ax3.set_xlabel("time [s]")
    ax3.set_ylabel("clearance to inflated obstacles [m]")
    ax3.set_ylim(-0.1, 3.0)
    ax3.set_title(f"min clearance {res.min_clearance_m:.3f} m")
    fig.tight_layout()
    path = out_dir / "navigation.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


if __name__ == "__main__":
    import sys

    print(render(Path(sys.argv[1] if len(sys.argv) > 1 else "out")))
