"""Navigation view: obstacles, each cycle's MPC plan, the executed path and the tracker's commands.

Run ``python -m viz.navigation_dashboard`` (or ``torchref-dashboard --navigation``, which serves
it on the port after the reference inspector's) and open the printed address. The view is
driven by the planners' closed-loop simulation (:func:`planners.simulation.run_closed_loop`:
CBF-MPC re-planning every 0.8 s, the 10 Hz tracking controller, an SE(2) plant with a lagged,
noisy velocity) on the default long course or a random scene. The run is computed once per
"Run" click; play / scrub only move scene nodes and the command plot's window.

``python -m viz.navigation_dashboard --replay run.npz`` replays a MuJoCo run of
``torchref-navigate --out run.npz`` instead (:func:`load_navigation_run`): the G1 meshes posed
from the recorded ``qpos`` walk the executed path among the course's obstacles, with every
re-plan and the tracker's commands; the panel's "Run" is then disabled.

Scene tree (all under ``/navigation``)::

    obstacles/ellipse{i}, obstacles/inflated, obstacles/walls, waypoints,
    path_full, path_done, plan, plans_all (every cycle's plan, toggled), robot (a box; in a
    replay the G1 meshes under robot_g1/...)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import threading
import zipfile
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING

import numpy as np
import viser
import viser.uplot

from planners.course import Course, course_from_dict, default_course, random_scene
from planners.mpc import NavMPC
from planners.obstacles import Ellipse, HalfPlane
from planners.simulation import SimConfig, SimResult, run_closed_loop
from torchref.exceptions import CheckpointError, ConfigError
from viz.dashboard_server import (
    guarded,
    server_url,
    start_server,
    stop_server,
    wait_until_interrupted,
)
from viz.playback import Playback

if TYPE_CHECKING:  # annotations only: the stand-in view needs no meshes
    from viz.dashboard_robot import RobotView

ROOT = "/navigation"
"""Scene path of everything this view draws."""

COURSES = ("default", "random")
"""Selectable courses: the planners' default ~80 m course, or a random scene from the seed."""

OBSTACLE_HEIGHT_M = 0.6
"""Height of the drawn obstacle prisms and fences."""

PATH_DECIMATION = 5
"""Plant steps per drawn path vertex (the plant runs at 50 Hz)."""


@dataclass
class NavigationConfig:
    """Start-up state of the navigation view."""

    course: str = "default"
    """``"default"`` or ``"random"`` (see :data:`COURSES`)."""
    seed: int = 0
    """Seed of the plant noise and of the random scene."""
    max_time_s: float = 200.0
    """Time limit of a closed-loop run in seconds."""
    playback_speed: float = 8.0
    """Simulated seconds per wall-clock second while playing."""
    playback_fps: float = 10.0
    """Scene updates per second while playing."""
    play: bool = False
    """Start playing right away."""
    replay: str | None = None
    """A ``torchref-navigate --out`` file to replay instead of running the stand-in plant."""

    def __post_init__(self) -> None:
        if self.course not in COURSES:
            raise ConfigError(f"course must be one of {COURSES}, got {self.course!r}")
        if not (math.isfinite(self.max_time_s) and 0 < self.max_time_s <= 1000):
            raise ConfigError(f"max_time_s must be in (0, 1000], got {self.max_time_s}")
        if not (0 < self.playback_fps <= 60 and 0 < self.playback_speed <= 100):
            raise ConfigError("playback_fps must be in (0, 60] and playback_speed in (0, 100]")


def make_course(name: str, seed: int) -> Course:
    """The course called ``name`` (``random`` draws from ``seed``)."""
    if name == "default":
        return default_course()
    if name == "random":
        return random_scene(np.random.default_rng(int(seed)))
    raise ConfigError(f"course must be one of {COURSES}, got {name!r}")


@dataclass
class NavigationReplay:
    """A MuJoCo navigation run loaded from ``torchref-navigate --out`` (see the module doc)."""

    course: Course
    """The course driven."""
    result: SimResult
    """The loop's traces (``plans`` holds every re-plan as ``(time, plan)`` with ``plan.z``)."""
    qpos: np.ndarray
    """MuJoCo ``qpos`` per control step. Shape: (T, nq)."""
    metrics: dict
    """The run's metrics (:meth:`training.navigation.NavigationRun.metrics`)."""


_REPLAY_KEYS = ("t", "z", "cmd", "qpos", "plan_times_s", "plan_states", "statuses",
                "solve_times_s", "course_json", "metrics_json")  # fmt: skip


def load_navigation_run(path: str | os.PathLike) -> NavigationReplay:
    """Read a ``torchref-navigate --out`` file.

    Raises:
        CheckpointError: Unreadable, or missing arrays, or inconsistent lengths.
    """
    try:
        with np.load(Path(path), allow_pickle=False) as f:
            missing = [k for k in _REPLAY_KEYS if k not in f.files]
            if missing:
                raise CheckpointError(f"{path} is not a navigation run (missing {missing})")
            a = {k: f[k] for k in _REPLAY_KEYS}
    except (OSError, ValueError, zipfile.BadZipFile) as err:
        raise CheckpointError(f"cannot read navigation run {path}: {err}") from err
    t, z, cmd, qpos = a["t"], a["z"], a["cmd"], a["qpos"]
    if not (len(t) == len(z) == len(cmd) and len(qpos) >= len(t) >= 2):
        raise CheckpointError(f"{path}: inconsistent trace lengths")
    course = course_from_dict(json.loads(str(a["course_json"])))
    metrics = json.loads(str(a["metrics_json"]))
    plans = [(float(tp), SimpleNamespace(z=pz)) for tp, pz in zip(a["plan_times_s"],
                                                                   a["plan_states"])]  # fmt: skip
    result = SimResult(
        t=t, z=z, cmd=cmd, reached_goal=bool(metrics["reached"]), time_s=float(t[-1]),
        path_length_m=float(metrics["path_length_m"]), min_h=float(metrics["min_h_planner"]),
        min_clearance_m=float(metrics["min_clearance_m"]), solve_times_s=a["solve_times_s"],
        statuses=[str(s) for s in a["statuses"]], plan_costs=np.zeros(len(plans)),
        plan_states=[p.z[0] for _, p in plans], plans=plans, fell=bool(metrics["falls"]),
    )  # fmt: skip
    return NavigationReplay(course, result, qpos[: len(t)], metrics)


def prism_mesh(outline_xy: np.ndarray, height: float) -> tuple[np.ndarray, np.ndarray]:
    """A vertical prism over a convex outline (ellipse obstacles).

    Args:
        outline_xy: Counter-clockwise outline. Shape: (K, 2).
        height: Prism height in metres.

    Returns:
        ``(vertices (2K + 1, 3), faces (3K, 3))``: sides and a fan-triangulated top.
    """
    k = outline_xy.shape[0]
    low = np.concatenate([outline_xy, np.zeros((k, 1))], axis=1)
    high = np.concatenate([outline_xy, np.full((k, 1), height)], axis=1)
    top = np.array([[*outline_xy.mean(axis=0), height]])
    verts = np.concatenate([low, high, top], axis=0)
    i = np.arange(k)
    j = (i + 1) % k
    sides = np.concatenate([np.stack([i, j, k + j], -1), np.stack([i, k + j, k + i], -1)])
    cap = np.stack([np.full(k, 2 * k), k + i, k + j], -1)
    return verts, np.concatenate([sides, cap]).astype(np.int64)


def half_plane_segment(hp: HalfPlane, bounds: tuple[float, float, float, float]) -> np.ndarray:
    """The boundary line ``n^T p = b`` of a half-plane clipped to a rectangle.

    Args:
        hp: The half-plane.
        bounds: ``(x_min, y_min, x_max, y_max)``.

    Returns:
        End points. Shape: (2, 2); empty (0, 2) when the line misses the rectangle.
    """
    n = np.asarray(hp.normal, dtype=np.float64)
    p0 = n * hp.offset / float(n @ n)  # the boundary point closest to the origin
    d = np.array([-n[1], n[0]])
    x0, y0, x1, y1 = bounds
    lo, hi = -np.inf, np.inf
    for a, o, mn, mx in ((d[0], p0[0], x0, x1), (d[1], p0[1], y0, y1)):
        if abs(a) < 1e-12:
            if not mn <= o <= mx:
                return np.zeros((0, 2))
            continue
        t0, t1 = sorted(((mn - o) / a, (mx - o) / a))
        lo, hi = max(lo, t0), min(hi, t1)
    if lo > hi:
        return np.zeros((0, 2))
    return np.stack([p0 + lo * d, p0 + hi * d])


def _segments(points_xy: np.ndarray, z: float) -> np.ndarray:
    p = np.concatenate([points_xy, np.full((len(points_xy), 1), z)], axis=1)
    return np.stack([p[:-1], p[1:]], axis=1)


def _yaw_wxyz(theta: float) -> np.ndarray:
    return np.array([math.cos(0.5 * theta), 0.0, 0.0, math.sin(0.5 * theta)])


class NavigationDashboard(Playback):
    """The navigation view on a running viser server.

    Args:
        server: The server.
        config: Start-up state.
    """

    def __init__(self, server: viser.ViserServer, config: NavigationConfig | None = None) -> None:
        self.server = server
        self.config = config or NavigationConfig()
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self.errors: list[str] = []
        self.nodes: dict[str, object] = {}
        self.course: Course | None = None
        self.result: SimResult | None = None
        self.time_s = 0.0
        self._playing = bool(self.config.play)
        self._shown_plot = -1
        server.scene.set_up_direction("+z")
        server.scene.configure_fog(near=200.0, far=400.0, enabled=False)
        # Shadow maps triple the cost of a frame under software WebGL (headless checks).
        server.scene.configure_default_lights(enabled=True, cast_shadow=False)
        self.replay: NavigationReplay | None = None
        self._poses = None
        self._robot_g1 = None
        self._build_gui()
        if self.config.replay:
            self.load_replay(self.config.replay)
        else:
            self.rerun(self.config.course, self.config.seed)
        self._thread = threading.Thread(
            target=self._animate, name="navigation-animate", daemon=True
        )
        self._thread.start()

    # --- public API ---------------------------------------------------------------------

    def rerun(self, course: str | None = None, seed: int | None = None) -> SimResult:
        """Run the closed loop on ``course`` with ``seed`` and redraw everything."""
        name = self.config.course if course is None else str(course)
        s = self.config.seed if seed is None else int(_finite(seed, 0.0))
        c = make_course(name, s)  # raises ConfigError on an unknown name: state kept
        mpc = NavMPC(c.obstacles)
        res = run_closed_loop(
            mpc, c, sim=SimConfig(seed=s, keep_plans_every=1, max_time_s=self.config.max_time_s)
        )
        with self._lock:
            self.config.course, self.config.seed = name, s
            self.course, self.result = c, res
            self.time_s = 0.0
            self._draw_static()
            self._show_time()
            self._status("ok")
        return res

    def load_replay(self, path: str | os.PathLike) -> NavigationReplay:
        """Show a MuJoCo run of ``torchref-navigate --out`` (the G1 walking, every re-plan)."""
        from viz.dashboard_robot import RobotView  # deferred: the stand-in view needs no meshes
        from viz.policy_replay import forward_kinematics

        rep = load_navigation_run(path)
        poses = forward_kinematics(rep.qpos)
        with self._lock:
            self.replay, self._poses = rep, poses
            self.course, self.result = rep.course, rep.result
            self.config.replay = str(path)
            self.time_s = 0.0
            if self._robot_g1 is None:
                self._robot_g1 = RobotView(self.server.scene, f"{ROOT}/robot_g1")
            self.gui_run.disabled = True
            self._draw_static()
            self.nodes["robot"].visible = False  # type: ignore[attr-defined]
            self._show_time()
            self._status("replay")
        return rep

    def set_time(self, t: object) -> float:
        """Show the run at time ``t`` seconds (clamped); returns the time shown."""
        with self._lock:
            end = float(self.result.t[-1])
            self.time_s = min(end, max(0.0, _finite(t, 0.0)))
            self._show_time()
            return self.time_s

    def current_plan(self) -> tuple[float, np.ndarray]:
        """(solve time, plan states (N + 1, 3)) of the plan being tracked at the shown time."""
        plans = self.result.plans
        times = np.array([tp for tp, _ in plans])
        i = max(0, int(np.searchsorted(times, self.time_s, side="right")) - 1)
        return float(times[i]), plans[i][1].z

    def close(self) -> None:
        """Stop the animation thread (the server is the caller's to stop)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=5.0)

    # --- scene --------------------------------------------------------------------------

    def _bounds(self) -> tuple[float, float, float, float]:
        pts = [self.result.z[:, :2], self.course.waypoints[:, :2], self.course.start[None, :2]]
        for ob in self.course.raw_obstacles:
            if isinstance(ob, Ellipse):
                pts.append(ob.boundary(16))
        p = np.concatenate(pts)
        lo, hi = p.min(axis=0) - 3.0, p.max(axis=0) + 3.0
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    def _draw_static(self) -> None:
        scene, c, r = self.server.scene, self.course, self.result
        scene.remove_by_name(f"{ROOT}/obstacles")  # a new course may have fewer obstacles
        self.nodes = {k: v for k, v in self.nodes.items() if not k.startswith("obstacles/")}
        bounds = self._bounds()
        x0, y0, x1, y1 = bounds
        self.nodes["ground"] = scene.add_grid(
            f"{ROOT}/ground",
            width=x1 - x0,
            height=y1 - y0,
            position=(0.5 * (x0 + x1), 0.5 * (y0 + y1), -0.01),
            cell_size=1.0,
            section_size=5.0,
        )
        ellipses = [ob for ob in c.raw_obstacles if isinstance(ob, Ellipse)]
        for i, ob in enumerate(ellipses):
            v, f = prism_mesh(ob.boundary(48), OBSTACLE_HEIGHT_M)
            self.nodes[f"obstacles/ellipse{i}"] = scene.add_mesh_simple(
                f"{ROOT}/obstacles/ellipse{i}", v, f, color=(150, 110, 70)
            )
        inflated = [ob for ob in c.obstacles if isinstance(ob, Ellipse)]
        rings = [ob.boundary(64) for ob in inflated]
        seg = [_segments(np.vstack([b, b[:1]]), 0.02) for b in rings]
        walls = [
            half_plane_segment(ob, bounds) for ob in c.raw_obstacles if isinstance(ob, HalfPlane)
        ]
        walls = [w for w in walls if len(w)]
        fences = [half_plane_segment(ob, bounds) for ob in c.obstacles if isinstance(ob, HalfPlane)]
        seg += [_segments(w, 0.02) for w in fences if len(w)]
        self.nodes["obstacles/inflated"] = scene.add_line_segments(
            f"{ROOT}/obstacles/inflated",
            np.concatenate(seg).astype(np.float32) if seg else np.zeros((1, 2, 3), np.float32),
            (240, 150, 30),
            thickness=2.0,
            thickness_units="screen",
        )
        if walls:
            quads_v, quads_f = [], []
            for w in walls:
                base = len(quads_v) * 4
                a, b = w
                quads_v.append(
                    [[*a, 0.0], [*b, 0.0], [*b, OBSTACLE_HEIGHT_M], [*a, OBSTACLE_HEIGHT_M]]
                )
                quads_f += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
            self.nodes["obstacles/walls"] = scene.add_mesh_simple(
                f"{ROOT}/obstacles/walls",
                np.array(quads_v, dtype=np.float64).reshape(-1, 3),
                np.array(quads_f),
                color=(120, 120, 130),
                side="double",
                opacity=0.6,
            )
        wp = np.concatenate([c.waypoints[:, :2], np.full((len(c.waypoints), 1), 0.05)], axis=1)
        self.nodes["waypoints"] = scene.add_point_cloud(
            f"{ROOT}/waypoints",
            wp.astype(np.float32),
            colors=(200, 30, 160),
            point_size=0.3,
            point_shape="circle",
        )
        path = r.z[::PATH_DECIMATION, :2]
        self.nodes["path_full"] = scene.add_line_segments(
            f"{ROOT}/path_full", _segments(path, 0.03).astype(np.float32), (170, 170, 170),
            thickness=2.0, thickness_units="screen",
        )  # fmt: skip
        every = [_segments(plan.z[:, :2], 0.04) for _, plan in r.plans]
        self.nodes["plans_all"] = scene.add_line_segments(
            f"{ROOT}/plans_all",
            np.concatenate(every).astype(np.float32) if every else np.zeros((1, 2, 3), np.float32),
            (150, 215, 160),
            thickness=1.0,
            thickness_units="screen",
            visible=bool(self.gui_all_plans.value),
        )
        self.nodes["robot"] = scene.add_box(
            f"{ROOT}/robot", color=(30, 100, 230), dimensions=(0.9, 0.5, 0.4)
        )
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        span = max(x1 - x0, y1 - y0)
        # The control panel covers the right of the page: aim right of the centre.
        if self.replay is not None:  # close enough to see the robot walk
            span = min(span, 7.0)
            z0 = self.result.z[0]
            cx, cy = float(z0[0]) + 0.2 * span, float(z0[1])
        self.server.initial_camera.position = (cx + 0.1 * span, cy - 0.3 * span, 0.42 * span)
        self.server.initial_camera.look_at = (cx + 0.1 * span, cy + 0.02 * span, 0.0)
        end = float(r.t[-1])
        self.gui_time.max = end
        self._set_quiet(self.gui_time, 0.0)
        self.gui_plot.scales = {
            "x": {"time": False, "range": (0.0, end)},
            "y": {"range": (-1.0, 1.0)},
        }
        self._shown_plot = -1

    def _show_time(self) -> None:
        r = self.result
        k = min(len(r.t) - 1, int(np.searchsorted(r.t, self.time_s)))
        z = r.z[k]
        robot = self.nodes["robot"]
        robot.position = (z[0], z[1], 0.15)  # type: ignore[attr-defined]
        robot.wxyz = _yaw_wxyz(z[2])  # type: ignore[attr-defined]
        if self._poses is not None:
            self._robot_g1.set_poses(*self._poses.frame(min(k, len(self._poses.xyz) - 1)))
        done = r.z[: k + 1 : PATH_DECIMATION, :2]
        if len(done) < 2:
            done = r.z[:2, :2]
        scene = self.server.scene
        self.nodes["path_done"] = scene.add_line_segments(
            f"{ROOT}/path_done", _segments(done, 0.05).astype(np.float32), (30, 100, 230),
            thickness=3.0, thickness_units="screen",
        )  # fmt: skip
        _, plan_z = self.current_plan()
        self.nodes["plan"] = scene.add_line_segments(
            f"{ROOT}/plan", _segments(plan_z[:, :2], 0.07).astype(np.float32), (20, 170, 60),
            thickness=4.0, thickness_units="screen",
        )  # fmt: skip
        self._update_plot(k)
        self._set_quiet(self.gui_time, round(self.time_s, 2))

    def _update_plot(self, k: int) -> None:
        """Commands up to the shown time (the x axis spans the whole run)."""
        r = self.result
        step = max(1, PATH_DECIMATION)
        kk = max(2, k + 1)
        if kk == self._shown_plot:
            return
        self._shown_plot = kk
        t = r.t[:kk:step]
        cmd = r.cmd[:kk:step]
        if len(t) < 2:
            t, cmd = r.t[:2], r.cmd[:2]
        self.gui_plot.data = (t, cmd[:, 0], cmd[:, 1], cmd[:, 2])

    # --- GUI ----------------------------------------------------------------------------

    def _guard(self, fn):
        return guarded(self, fn)

    def _status(self, text: str) -> None:
        r = self.result
        if r is None:
            self.gui_status.content = text
            return
        solve_ms = 1e3 * np.median(r.solve_times_s) if len(r.solve_times_s) else float("nan")
        if self.replay is not None:
            m = self.replay.metrics
            self.gui_status.content = (
                f"{text}: {self.config.replay}  \nMuJoCo run, "
                f"{'goal reached' if r.reached_goal else 'goal NOT reached'} in {r.time_s:.1f} s, "
                f"falls {m['falls']}, contacts {m['contacts']}  \n"
                f"path {r.path_length_m:.1f} m, min robot-obstacle distance "
                f"{m['min_clearance_m']:.2f} m  \nyaw flips {m['yaw_flips_per_10s']:.1f} / 10 s, "
                f"{len(r.solve_times_s)} MPC solves, median {solve_ms:.1f} ms"
            )
            return
        self.gui_status.content = (
            f"{text}  \ncourse: {self.config.course} (seed {self.config.seed}), "
            f"{'goal reached' if r.reached_goal else 'goal NOT reached'} in {r.time_s:.1f} s  \n"
            f"path {r.path_length_m:.1f} m, min clearance {r.min_clearance_m:.2f} m  \n"
            f"{len(r.solve_times_s)} MPC solves, median {solve_ms:.1f} ms"
        )

    @property
    def robot_view(self) -> RobotView | None:
        """The G1 drawn from a MuJoCo replay's poses (None before one is loaded)."""
        return self._robot_g1

    def _build_gui(self) -> None:
        gui = self.server.gui
        with gui.add_folder("Closed loop"):
            self.gui_course = gui.add_dropdown("course", COURSES, initial_value=self.config.course)
            self.gui_seed = gui.add_number("seed", int(self.config.seed), step=1)
            self.gui_run = gui.add_button("Run")
        with gui.add_folder("Playback"):
            self.gui_play = gui.add_checkbox("play", bool(self.config.play))
            self.gui_time = gui.add_slider("time [s]", 0.0, 1.0, 0.1, 0.0)
            self.gui_speed = gui.add_slider("speed [x]", 1.0, 30.0, 1.0, self.config.playback_speed)
            self.gui_all_plans = gui.add_checkbox("every cycle's plan", False)
        self.gui_plot = gui.add_uplot(
            (np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2)),
            (
                viser.uplot.Series(label="t [s]"),
                viser.uplot.Series(label="v_par [m/s]", stroke="#1f77b4", width=2),
                viser.uplot.Series(label="v_perp [m/s]", stroke="#2ca02c", width=2),
                viser.uplot.Series(label="omega [rad/s]", stroke="#d62728", width=2),
            ),
            title="tracker commands",
            aspect=1.6,
        )
        self.gui_status = gui.add_markdown("starting")
        self.gui_run.on_click(self._guard(self._run_clicked))
        self.gui_play.on_update(
            self._guard(lambda: self.play() if self.gui_play.value else self.pause())
        )
        self.gui_time.on_update(self._guard(lambda: self.set_time(self.gui_time.value)))
        self.gui_all_plans.on_update(self._guard(self._toggle_all_plans))

    def _run_clicked(self) -> None:
        if self.replay is not None:
            self._status("replay: Run is disabled")
            return
        self.rerun(self.gui_course.value, self.gui_seed.value)

    def _toggle_all_plans(self) -> None:
        with self._lock:
            self.nodes["plans_all"].visible = bool(self.gui_all_plans.value)  # type: ignore[attr-defined]

    # --- animation ----------------------------------------------------------------------

    def _animate(self) -> None:
        self._animate_every(1.0 / self.config.playback_fps)

    def _advance(self, period_s: float) -> None:
        if self.result is None:
            return
        speed = _finite(self.gui_speed.value, 1.0)
        t = self.time_s + period_s * min(100.0, max(0.1, speed))
        self.time_s = 0.0 if t > float(self.result.t[-1]) else t
        self._show_time()


def _finite(value: object, default: float) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return default
    return v if math.isfinite(v) else default


def main(argv: list[str] | None = None) -> None:
    """Serve the navigation view until Ctrl-C (``python -m viz.navigation_dashboard``)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--port", type=int, default=8081, help="port (0: any free port)")
    p.add_argument("--course", default="default", choices=COURSES)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--play", action="store_true")
    p.add_argument("--replay", help="a torchref-navigate --out .npz to replay")
    a = p.parse_args(argv)
    server = start_server(a.port)
    cfg = NavigationConfig(course=a.course, seed=a.seed, play=a.play, replay=a.replay)
    dash = NavigationDashboard(server, cfg)
    print(f"torchref navigation dashboard: {server_url(server)}", flush=True)
    try:
        wait_until_interrupted()
    except KeyboardInterrupt:
        pass
    finally:
        dash.close()
        stop_server(server)


if __name__ == "__main__":
    main()
