"""The autonomy stack closed in MuJoCo: the shipped policy walks a course among obstacle geoms,
driven by the CBF-MPC re-planning every 0.8 s and the 10 Hz tracker (``torchref-navigate``).

The demo stage walks the 6 m short course (two ellipses and a fence, ~15 s simulated) and draws
the obstacles (raw: the MuJoCo geoms; dashed: inflated by the robot radius, what the planner
avoids), the pelvis path, every re-plan, and the commanded against the achieved velocities
averaged over each gait cycle. The same figure of any saved run::

    python -m viz.plots.walk_navigation --replay run.npz --out run.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from planners.obstacles import Ellipse, HalfPlane  # noqa: E402
from viz.plots.navigation import _draw_half_plane  # noqa: E402

SHIPPED_POLICY = Path(__file__).resolve().parents[2] / "policies" / "g1_flat_walk" / "policy.onnx"
"""The policy the demo drives."""
CYCLE_S = 0.8
"""Gait cycle of the shipped policy (two steps of T = 0.4 s): the averaging window."""


def _cycle_mean(x: np.ndarray, n: int) -> np.ndarray:
    k = len(x) // n
    return x[: k * n].reshape(k, n, -1).mean(1)


def _bounds(replay) -> tuple[tuple[float, float], tuple[float, float]]:
    pts = [replay.result.z[:, :2], replay.course.waypoints[:, :2]]
    pts += [ob.boundary(16) for ob in replay.course.raw_obstacles if isinstance(ob, Ellipse)]
    p = np.concatenate(pts)
    lo, hi = p.min(0) - 1.5, p.max(0) + 1.5
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


def _map(ax, replay, plans_every: int) -> None:
    course, r = replay.course, replay.result
    xlim, ylim = _bounds(replay)
    for raw, inf in zip(course.raw_obstacles, course.obstacles, strict=True):
        if isinstance(raw, HalfPlane):
            _draw_half_plane(ax, raw, xlim, ylim, colors=["0.55"], alpha=0.6)
            _draw_half_plane(ax, inf, xlim, ylim, colors=["0.85"], alpha=0.5)
        else:
            b = raw.boundary(128)
            ax.fill(b[:, 0], b[:, 1], color="tab:brown", alpha=0.8, lw=0)
            bi = inf.boundary(128)
            ax.plot(*np.vstack([bi, bi[:1]]).T, color="tab:brown", lw=0.8, ls="--")
    for i, (_, plan) in enumerate(r.plans):
        if i % plans_every == 0:
            ax.plot(plan.z[:, 0], plan.z[:, 1], color="tab:green", lw=0.8, alpha=0.5)
    ax.plot(r.z[:, 0], r.z[:, 1], color="tab:blue", lw=1.2, label="pelvis (MuJoCo)")
    ax.plot(*course.waypoints[:, :2].T, "k*", ms=11, label="waypoints")
    ax.plot(*course.start[:2], "ks", ms=7, label="start")
    ax.plot([], [], color="tab:green", label=f"MPC plans (every {plans_every})")
    ax.plot([], [], color="tab:brown", ls="--", label="inflated (planner)")
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="best", fontsize=7)


def _velocities(axes, replay, velocity_b: np.ndarray | None) -> None:
    r = replay.result
    dt = float(r.t[1] - r.t[0])
    n = max(1, round(CYCLE_S / dt))
    t = _cycle_mean(r.t[:, None], n)[:, 0]
    cmd = _cycle_mean(r.cmd, n)
    labels = ("v_par [m/s]", "v_perp [m/s]", "omega [rad/s]")
    for i, ax in enumerate(axes):
        ax.step(r.t[::5], r.cmd[::5, i], where="post", color="0.6", lw=0.7, label="command")
        ax.plot(t, cmd[:, i], color="k", lw=1.2, label="command, cycle mean")
        if velocity_b is not None:
            ax.plot(t, _cycle_mean(velocity_b, n)[:, i], color="tab:red", lw=1.2,
                    label="achieved, cycle mean")  # fmt: skip
        ax.set_ylabel(labels[i])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower right")
    axes[-1].set_xlabel("time [s]")


def plot_run(replay, out_path: Path, velocity_b: np.ndarray | None = None,
             plans_every: int = 1) -> Path:  # fmt: skip
    """Draw a :class:`viz.navigation_dashboard.NavigationReplay` into ``out_path`` (PNG)."""
    m = replay.metrics
    wide = np.ptp(replay.result.z[:, 0]) > 3 * max(np.ptp(replay.result.z[:, 1]), 1.0)
    fig = plt.figure(figsize=(16, 6.5) if wide else (14, 6.5), layout="constrained")
    grid = fig.add_gridspec(3, 2, width_ratios=[2.4 if wide else 1.6, 1])
    ax = fig.add_subplot(grid[:, 0])
    _map(ax, replay, plans_every)
    verdict = "reached" if m["reached"] else "NOT reached"
    ax.set_title(
        f"G1 policy (ONNX, MuJoCo) + CBF-MPC + 10 Hz tracker: goal {verdict} in "
        f"{m['time_s']:.1f} s, {m['path_length_m']:.1f} m\n"
        f"falls {m['falls']}, robot-obstacle contacts {m['contacts']}, min distance "
        f"{m['min_clearance_m']:.2f} m, yaw flips {m['yaw_flips_per_10s']:.1f} / 10 s",
        fontsize=10,
    )
    axes = [fig.add_subplot(grid[i, 1]) for i in range(3)]
    _velocities(axes, replay, velocity_b)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=100)
    plt.close(fig)
    return out_path


def plot_npz(npz: Path, out_path: Path, plans_every: int = 1) -> Path:
    """:func:`plot_run` of a ``torchref-navigate --out`` file."""
    from viz.navigation_dashboard import load_navigation_run

    with np.load(npz) as f:
        vel = f["velocity_b"] if "velocity_b" in f.files else None
    return plot_run(load_navigation_run(npz), out_path, vel, plans_every)


def render(out_dir: Path, policy: Path = SHIPPED_POLICY) -> list[Path]:
    """Walk the short course in MuJoCo; write ``navigation_mujoco.{npz,png}`` in ``out_dir``."""
    from planners.course import short_course
    from training.navigation import navigate

    out_dir.mkdir(parents=True, exist_ok=True)
    run = navigate(policy, short_course())
    npz = run.save_npz(out_dir / "navigation_mujoco.npz")
    return [npz, plot_npz(npz, out_dir / "navigation_mujoco.png")]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("out"), help="folder, or .png with --replay")
    p.add_argument("--replay", type=Path, help="a torchref-navigate --out .npz")
    p.add_argument("--plans-every", type=int, default=1, help="draw every n-th plan")
    a = p.parse_args(argv)
    if a.replay:
        print(plot_npz(a.replay, a.out, a.plans_every))
    else:
        print(render(a.out))


if __name__ == "__main__":
    main()


def comparison_figure(course, stand_in, run, path: Path | None = None):
    """The stand-in plant's run against the MuJoCo run on one course: paths and commands.

    Args:
        course: The course both drove.
        stand_in: :class:`planners.simulation.SimResult` of the SE(2) stand-in.
        run: :class:`training.navigation.NavigationRun` of the walking policy.
        path: Save the figure here (PNG) when given.

    Returns:
        The matplotlib figure.
    """
    from types import SimpleNamespace

    fig = plt.figure(figsize=(15, 6), layout="constrained")
    grid = fig.add_gridspec(3, 2, width_ratios=[1.8, 1])
    ax = fig.add_subplot(grid[:, 0])
    _map(ax, SimpleNamespace(course=course, result=run.result, metrics=run.metrics()), 10**9)
    ax.plot(stand_in.z[:, 0], stand_in.z[:, 1], color="tab:orange", lw=1.2,
            label="SE(2) stand-in")  # fmt: skip
    ax.legend(loc="best", fontsize=7)
    ax.set_title("executed paths: the walking G1 in MuJoCo (blue) and the stand-in plant")
    labels = ("v_par [m/s]", "v_perp [m/s]", "omega [rad/s]")
    for i in range(3):
        a = fig.add_subplot(grid[i, 1])
        a.step(stand_in.t[::5], stand_in.cmd[::5, i], where="post", color="tab:orange", lw=0.8,
               label="stand-in command")  # fmt: skip
        a.step(run.result.t[::5], run.result.cmd[::5, i], where="post", color="tab:blue",
               lw=0.8, label="MuJoCo command")  # fmt: skip
        a.set_ylabel(labels[i])
        a.grid(alpha=0.3)
    a.set_xlabel("time [s]")
    fig.axes[1].legend(fontsize=7)
    if path is not None:
        fig.savefig(path, dpi=100)
    return fig
