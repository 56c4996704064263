"""Reference inspector: terrain-consistent vs nominal (unMod-Ref) references in the browser.

Run ``torchref-dashboard`` (or ``python -m viz.reference_dashboard``) and open the printed
address. The scene shows a curriculum sub-terrain with its foothold polygons and, for every env,
the references over the next steps: CoM path, nominal and projected footsteps, nominal and
terrain-consistent swing curves, the upper-hull lift under the swing path, the stance-to-step
line; the G1 posed on the reference by leg IK, animated; the chest camera's frustum and its
simulated 26x30 depth image in the side panel.

Heavy work is batched in torch: a GUI change runs one :func:`viz.dashboard_rollout.roll_out`
(all envs and frames) and one batched IK; playback only moves scene nodes. Every GUI callback
is guarded: bad input is clamped, and any error is shown in the panel's status line instead of
reaching the server.

Scene tree (all under ``/reference``)::

    terrain/mesh, terrain/footholds
    env{i}/com_nominal, env{i}/com_consistent, env{i}/footsteps_nominal,
    env{i}/footsteps_projected, env{i}/swing_nominal, env{i}/swing_consistent, env{i}/hull,
    env{i}/stance_to_step, env{i}/com_marker, env{i}/robot/...
    camera/frustum
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import viser

from torchref.cli import run_cli
from torchref.exceptions import ConfigError
from torchref.reference import ReferenceConfig
from viz.dashboard_depth import DepthView
from viz.dashboard_robot import RobotView
from viz.dashboard_rollout import (
    ReferenceMode,
    ReferenceRollout,
    RolloutConfig,
    footprint_segments,
    polyline_segments,
    roll_out,
    sanitize_command,
)
from viz.dashboard_server import (
    guarded,
    server_url,
    start_server,
    stop_server,
    wait_until_interrupted,
)
from viz.dashboard_terrain import TERRAIN_NAMES, DashboardTerrain, build_terrain
from viz.dashboard_threads import acquire_single_thread, release_single_thread
from viz.playback import Playback

ROOT = "/reference"
"""Scene path of everything this dashboard draws."""

COLORS = {
    "com_nominal": (120, 120, 120),
    "com_consistent": (20, 20, 20),
    "footsteps_nominal": (245, 140, 20),
    "footsteps_projected": (20, 170, 60),
    "swing_nominal": (245, 140, 20),
    "swing_consistent": (30, 100, 230),
    "hull": (200, 30, 160),
    "stance_to_step": (230, 40, 40),
    "footholds": (255, 255, 255),
}
"""Colours of the reference overlays (RGB)."""

NODE_MODES = {
    "com_nominal": (ReferenceMode.UNMOD, ReferenceMode.BOTH),
    "swing_nominal": (ReferenceMode.UNMOD, ReferenceMode.BOTH),
    "footsteps_nominal": (ReferenceMode.UNMOD, ReferenceMode.CONSISTENT, ReferenceMode.BOTH),
    "com_consistent": (ReferenceMode.CONSISTENT, ReferenceMode.BOTH),
    "swing_consistent": (ReferenceMode.CONSISTENT, ReferenceMode.BOTH),
    "footsteps_projected": (ReferenceMode.CONSISTENT, ReferenceMode.BOTH),
    "hull": (ReferenceMode.CONSISTENT, ReferenceMode.BOTH),
    "stance_to_step": (ReferenceMode.CONSISTENT, ReferenceMode.BOTH),
}
"""Reference modes in which each per-env overlay is visible."""


@dataclass
class DashboardConfig:
    """Start-up state of the reference inspector."""

    num_envs: int = 2
    """Envs previewed side by side (1..4)."""
    terrain: str = "stairs_up"
    """Terrain type (a :data:`viz.dashboard_terrain.TERRAIN_NAMES` key)."""
    difficulty: float = 0.5
    """Terrain difficulty in [0, 1]."""
    command: tuple[float, float, float] = (0.5, 0.0, 0.0)
    """Initial [v_x, v_y, omega_z] (m/s, m/s, rad/s)."""
    mode: ReferenceMode = ReferenceMode.BOTH
    """Reference shown (and followed by the gait)."""
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    """Previewed duration and frame rate."""
    playback_fps: float = 20.0
    """Animation frames per second while playing."""
    seed: int = 0
    """Seed of the random starts."""
    robot: bool = True
    """Draw the G1 posed on the reference (needs the kinematics module)."""
    robot_stride: int = 2
    """Pose every n-th frame (IK cost) and show the nearest one."""
    depth: bool = True
    """Render the chest depth camera (needs the depth renderer)."""
    play: bool = False
    """Start playing right away."""

    def __post_init__(self) -> None:
        if not 1 <= int(self.num_envs) <= 4:
            raise ConfigError(f"num_envs must be in [1, 4], got {self.num_envs}")
        if not (math.isfinite(self.playback_fps) and 0 < self.playback_fps <= 60):
            raise ConfigError(f"playback_fps must be in (0, 60], got {self.playback_fps}")
        self.mode = ReferenceMode(self.mode)


def _clamp(value: object, lo: float, hi: float, default: float) -> float:
    """A finite float in [lo, hi]; anything non-numeric or non-finite becomes ``default``."""
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return default
    return default if not math.isfinite(v) else min(hi, max(lo, v))


@dataclass(frozen=True)
class StepOverlays:
    """Per-step geometry of one env derived from a rollout (world frame).

    Attributes:
        stance_w: Stance foothold of each step. Shape: (S, 3).
        nominal_w: Nominal footstep target u^d of each step. Shape: (S, 3).
        projected_w: Projected footstep u^d_* of each step. Shape: (S, 3).
        yaw: Touchdown yaw of each step. Shape: (S,).
    """

    stance_w: np.ndarray
    nominal_w: np.ndarray
    projected_w: np.ndarray
    yaw: np.ndarray


def step_overlays(rollout: ReferenceRollout, env: int, T: float) -> StepOverlays:
    """Footstep geometry of env ``env``: one entry per step started in the rollout.

    Args:
        rollout: The rollout.
        env: Env index.
        T: Step period (the touchdown yaw is the stance yaw plus ``omega_z T``).
    """
    starts = rollout.step_starts()[env]
    return StepOverlays(
        stance_w=rollout.stance_pos_w[env, starts],
        nominal_w=rollout.target_nominal_w[env, starts],
        projected_w=rollout.target_projected_w[env, starts],
        yaw=rollout.stance_yaw_w[env, starts] + rollout.command[env, 2] * T,
    )


class ReferenceDashboard(Playback):
    """The reference inspector on a running viser server.

    Args:
        server: The server (see :func:`viz.dashboard_server.start_server`).
        config: Start-up state.

    The public methods (``set_command``, ``set_terrain``, ``set_mode``, ``reset_start``,
    ``set_frame``, ``play``/``pause``) are what the GUI callbacks call; tests drive them (or the
    GUI handles) directly.
    """

    def __init__(self, server: viser.ViserServer, config: DashboardConfig | None = None) -> None:
        self.server = server
        self.config = config or DashboardConfig()
        acquire_single_thread()
        self._released = False
        self._stop = threading.Event()
        try:
            self.ref_cfg = ReferenceConfig()
            self._lock = threading.RLock()
            self._rng = np.random.default_rng(self.config.seed)
            self.errors: list[str] = []
            self.robot_status = "off"
            self.depth_status = "off"
            self.frame = 0
            self.terrain: DashboardTerrain = build_terrain(
                self.config.terrain, self.config.difficulty
            )
            self.command = sanitize_command(self.config.command, self.ref_cfg)[0].numpy()
            self.mode = self.config.mode
            self.starts_xy_w, self.starts_yaw = self._default_starts()
            self.rollout: ReferenceRollout | None = None
            self.trajectory = None
            self.nodes: dict[str, object] = {}
            self.robots: list[RobotView] = []
            self._build_gui()
            self.depth = DepthView(server, f"{ROOT}/camera", self._gui_depth_folder)
            self.server.scene.set_up_direction("+z")
            # Fog would wash out the far side of an 8 m sub-terrain.
            self.server.scene.configure_fog(near=50.0, far=100.0, enabled=False)
            # Shadow maps triple the cost of a frame under software WebGL (headless checks).
            self.server.scene.configure_default_lights(enabled=True, cast_shadow=False)
            self._generation = 0
            self._job: tuple | None = None
            self._busy = False
            self._work = threading.Condition()
            self._draw_terrain()
            self._playing = bool(self.config.play)
            self._threads = [
                threading.Thread(target=self._animate, name="reference-animate", daemon=True),
                threading.Thread(target=self._pose_worker, name="reference-pose", daemon=True),
            ]
            with self._lock:  # the pose thread may already touch the scene
                for t in self._threads:
                    t.start()
                self._recompute()
        except BaseException:
            self.close()  # stops any started thread and releases the thread setting
            raise

    # --- public API (what the GUI calls) ------------------------------------------------

    def set_command(self, vx: float, vy: float, wz: float) -> np.ndarray:
        """Set the SE(2) command (clipped to the reference limits); returns the clipped one."""
        lo, hi = self.ref_cfg.cmd_min, self.ref_cfg.cmd_max
        cmd = [_clamp(v, lo[i], hi[i], 0.0) for i, v in enumerate((vx, vy, wz))]
        with self._lock:
            self.command = np.asarray(cmd, dtype=np.float64)
            self._recompute()
        return self.command

    def set_terrain(self, name: str, difficulty: float) -> None:
        """Switch terrain type and difficulty (envs restart at the default starts)."""
        d = _clamp(difficulty, 0.0, 1.0, 0.0)
        terrain = build_terrain(name, d)  # raises ConfigError on an unknown name: state kept
        with self._lock:
            self.terrain = terrain
            self.starts_xy_w, self.starts_yaw = self._default_starts()
            self.frame = 0
            self._draw_terrain()
            self._recompute()

    def set_mode(self, mode: ReferenceMode | str) -> None:
        """Show (and follow) the terrain-consistent reference, unMod-Ref, or both."""
        mode = ReferenceMode(mode)
        with self._lock:
            self.mode = mode
            self._recompute()

    def reset_start(self) -> None:
        """New random starts on the current sub-terrain (outer flat ring, facing the centre)."""
        with self._lock:
            self.starts_xy_w, self.starts_yaw = self._random_starts()
            self.frame = 0
            self._recompute()

    def set_frame(self, frame: int) -> int:
        """Show rollout frame ``frame`` (clamped); returns the frame shown."""
        with self._lock:
            n = self.rollout.num_frames if self.rollout is not None else 1
            self.frame = int(_clamp(frame, 0, n - 1, 0))
            self._show_frame()
            return self.frame

    def footsteps(self, kind: str = "nominal") -> np.ndarray:
        """Footstep centres the scene shows, all envs stacked: ``kind`` is ``"nominal"``,
        ``"projected"`` or ``"stance"``. Shape: (K, 3)."""
        with self._lock:
            steps = [step_overlays(self.rollout, i, self.ref_cfg.T) for i in range(self.B)]
            parts = [getattr(s, f"{kind}_w") for s in steps]
        return np.concatenate(parts, axis=0)

    def wait_idle(self, timeout_s: float = 120.0) -> bool:
        """Block until the robot pose and depth images of the current state are shown.

        Returns:
            False if that took longer than ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        with self._work:
            while self._job is not None or self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._work.wait(left)
        return True

    @property
    def running(self) -> bool:
        """Whether the animation and pose threads are alive (False after :meth:`close`)."""
        threads = getattr(self, "_threads", ())
        return bool(threads) and all(t.is_alive() for t in threads)

    def close(self) -> None:
        """Stop the animation and pose threads (the server is the caller's to stop)."""
        self._stop.set()
        if hasattr(self, "_work"):
            with self._work:
                self._work.notify_all()
        for t in getattr(self, "_threads", ()):
            if t.is_alive() and threading.current_thread() is not t:
                t.join(timeout=30.0)
        if not self._released:
            self._released = True
            release_single_thread()

    @property
    def B(self) -> int:
        return int(self.config.num_envs)

    # --- starts -------------------------------------------------------------------------

    def _default_starts(self) -> tuple[np.ndarray, np.ndarray]:
        """Envs side by side on the outer flat ring, walking +x towards the centre."""
        c = self.terrain.origin_w
        half_ring = 0.5 * self.terrain.sub.n * self.terrain.sub.spacing - 0.25
        y = (np.arange(self.B) - 0.5 * (self.B - 1)) * 0.9
        xy = np.stack([np.full(self.B, c[0] - half_ring), c[1] + y], axis=-1)
        return xy, np.zeros(self.B)

    def _random_starts(self) -> tuple[np.ndarray, np.ndarray]:
        c = self.terrain.origin_w
        half = 0.5 * self.terrain.sub.n * self.terrain.sub.spacing
        x = c[0] - self._rng.uniform(half - 0.4, half - 0.15, self.B)
        y = c[1] + (np.arange(self.B) - 0.5 * (self.B - 1)) * 0.9 + self._rng.uniform(-1, 1, self.B)
        yaw = self._rng.uniform(-0.4, 0.4, self.B)
        return np.stack([x, y], axis=-1), yaw

    # --- computation --------------------------------------------------------------------

    def _recompute(self) -> None:
        """One batched rollout for the current state, drawn at once; the robot pose (IK) and
        depth images follow from the pose thread."""
        cmd = torch.as_tensor(np.tile(self.command, (self.B, 1)))
        rollout = roll_out(
            cmd,
            torch.as_tensor(self.starts_xy_w),
            torch.as_tensor(self.starts_yaw),
            self.terrain,
            self.ref_cfg,
            self.config.rollout,
            self.mode,
        )
        self.rollout = rollout
        self.frame = min(self.frame, rollout.num_frames - 1)
        self._draw_references()
        self._ensure_robots()
        self._sync_gui()
        self._show_frame()
        with self._work:
            self._generation += 1
            self._job = (self._generation, rollout, self.mode, self.terrain)
            self._work.notify_all()

    def _pose_worker(self) -> None:
        """Pose thread: IK and depth for the newest rollout only (stale requests are dropped)."""
        while True:
            with self._work:
                while self._job is None and not self._stop.is_set():
                    self._work.wait()
                if self._stop.is_set():
                    return
                job, self._job, self._busy = self._job, None, True
            gen, rollout, mode, terrain = job
            try:
                traj, status = self._pose(rollout, mode)
                depth = DepthView.compute(terrain, traj) if self.config.depth else None
                with self._lock:
                    if gen == self._generation:
                        self.trajectory, self.robot_status = traj, status
                        if depth is not None:
                            self.depth.set(depth)
                            self.depth_status = depth.status
                        self._ensure_robots()
                        self._show_frame()
                        self._status("ok")
            except Exception as err:  # noqa: BLE001 - report in the panel, keep serving
                self.errors.append(f"{type(err).__name__}: {err}\n{traceback.format_exc(limit=3)}")
                self._status(f"**error** (pose) {type(err).__name__}: {err}")
            finally:
                with self._work:
                    self._busy = False
                    self._work.notify_all()

    def _pose(self, rollout: ReferenceRollout, mode: ReferenceMode):
        if not self.config.robot:
            return None, "off"
        from viz.dashboard_pose import pose_rollout

        try:
            traj = pose_rollout(rollout, mode, self.config.robot_stride)
        except ImportError as err:  # the kinematics module is not installed
            return None, f"unavailable ({err})"
        return traj, f"IK converged on {100.0 * traj.converged.mean():.0f} % of frames"

    # --- scene --------------------------------------------------------------------------

    def _draw_terrain(self) -> None:
        scene = self.server.scene
        t = self.terrain
        self.nodes["terrain/mesh"] = scene.add_mesh_trimesh(f"{ROOT}/terrain/mesh", t.trimesh())
        seg = t.outline_segments_w
        self.nodes["terrain/footholds"] = scene.add_line_segments(
            f"{ROOT}/terrain/footholds",
            seg.astype(np.float32),
            COLORS["footholds"],
            thickness=0.008,
        )
        # Look at the walk from behind and to the right of the starts.
        x0, y0 = self._default_starts()[0].mean(axis=0)
        z0 = float(t.vertices_w[:, 2].max())
        self.server.initial_camera.position = (x0 - 0.6, y0 - 2.6, 1.9 + 0.3 * z0)
        self.server.initial_camera.look_at = (x0 + 1.5, y0 + 0.5, 0.3 + 0.2 * z0)

    def _lines(self, key: str, seg: np.ndarray, color, thickness: float) -> None:
        seg = seg.reshape(-1, 2, 3).astype(np.float32)
        if seg.shape[0] == 0:  # viser needs at least one segment: a degenerate, invisible one
            seg = np.zeros((1, 2, 3), np.float32)
        self.nodes[key] = self.server.scene.add_line_segments(
            f"{ROOT}/{key}", seg, color, thickness=thickness
        )

    def _draw_references(self) -> None:
        r = self.rollout
        starts = r.step_starts()
        for i in range(self.B):
            e = f"env{i}"
            s = step_overlays(r, i, self.ref_cfg.T)
            sl, br = slice(i, i + 1), starts[i : i + 1]
            curves = {
                "com_nominal": (polyline_segments(r.com_nominal_w[sl]), 0.018),
                "com_consistent": (polyline_segments(r.com_consistent_w[sl]), 0.022),
                "swing_nominal": (polyline_segments(r.swing_nominal_w[sl], br), 0.014),
                "swing_consistent": (polyline_segments(r.swing_consistent_w[sl], br), 0.018),
                "hull": (polyline_segments(r.hull_w[sl], br), 0.012),
                "footsteps_nominal": (footprint_segments(s.nominal_w, s.yaw, 0.012), 0.014),
                "footsteps_projected": (footprint_segments(s.projected_w, s.yaw, 0.02), 0.018),
            }
            for key, (seg, width) in curves.items():
                self._lines(f"{e}/{key}", seg, COLORS[key], width)
            line = np.stack([s.stance_w, s.projected_w], axis=1) + np.array([0.0, 0.0, 0.02])
            self._lines(f"{e}/stance_to_step", line, COLORS["stance_to_step"], 0.012)
            self.nodes[f"{e}/com_marker"] = self.server.scene.add_icosphere(
                f"{ROOT}/{e}/com_marker", radius=0.035, color=(250, 200, 0)
            )
            for key, modes in NODE_MODES.items():
                self.nodes[f"{e}/{key}"].visible = self.mode in modes  # type: ignore[attr-defined]

    def _ensure_robots(self) -> None:
        if self.trajectory is None:
            for rv in self.robots:
                rv.visible = False
            return
        while len(self.robots) < self.B:
            self.robots.append(RobotView(self.server.scene, f"{ROOT}/env{len(self.robots)}/robot"))
        for rv in self.robots:
            rv.visible = True

    def _show_frame(self) -> None:
        r, k = self.rollout, self.frame
        com = r.com_w(self.mode)
        for i in range(self.B):
            marker = self.nodes.get(f"env{i}/com_marker")
            if marker is not None:
                marker.position = com[i, k]  # type: ignore[attr-defined]
            if self.trajectory is not None and i < len(self.robots):
                self.robots[i].set_poses(*self.trajectory.frame(i, k))
        self.depth.show(k)
        if hasattr(self, "gui_time"):
            self._set_quiet(self.gui_time, float(r.t[k]))

    # --- GUI ----------------------------------------------------------------------------

    def _guard(self, fn):
        return guarded(self, fn)

    def _status(self, text: str) -> None:
        r = self.rollout
        c = r.command[0] if r is not None else self.command
        consistent = "on" if (r is not None and r.consistent) else "off (unMod-Ref only)"
        self.gui_status.content = (
            f"{text}  \ncommand (clipped): v_x {c[0]:+.2f}, v_y {c[1]:+.2f}, "
            f"omega_z {c[2]:+.2f}  \nterrain: {self.terrain.kind.name.lower()}, "
            f"difficulty {self.terrain.difficulty:.2f}  \nconsistency: {consistent}  \n"
            f"robot: {self.robot_status}  \ndepth: {self.depth_status}"
        )

    def _build_gui(self) -> None:
        gui = self.server.gui
        lo, hi = self.ref_cfg.cmd_min, self.ref_cfg.cmd_max
        c = self.command
        with gui.add_folder("Command"):
            self.gui_vx = gui.add_slider("v_x [m/s]", lo[0], hi[0], 0.05, float(c[0]))
            self.gui_vy = gui.add_slider("v_y [m/s]", lo[1], hi[1], 0.05, float(c[1]))
            self.gui_wz = gui.add_slider("omega_z [rad/s]", lo[2], hi[2], 0.05, float(c[2]))
        with gui.add_folder("Terrain"):
            self.gui_terrain = gui.add_dropdown(
                "type", tuple(TERRAIN_NAMES), initial_value=self.terrain.kind.name.lower()
            )
            self.gui_difficulty = gui.add_slider(
                "difficulty", 0.0, 1.0, 0.25, float(self.config.difficulty)
            )
            self.gui_reset = gui.add_button("Reset to a random start")
        with gui.add_folder("Reference"):
            self.gui_mode = gui.add_dropdown(
                "show", tuple(m.value for m in ReferenceMode), initial_value=self.mode.value
            )
        with gui.add_folder("Playback"):
            self.gui_play = gui.add_checkbox("play", bool(self.config.play))
            duration = self.config.rollout.duration
            self.gui_time = gui.add_slider("time [s]", 0.0, duration, 0.02, 0.0)
        self._gui_depth_folder = gui.add_folder("Depth camera (26x30)")
        self.gui_status = gui.add_markdown("starting")

        cmd = self._guard(
            lambda: self.set_command(self.gui_vx.value, self.gui_vy.value, self.gui_wz.value)
        )
        for h in (self.gui_vx, self.gui_vy, self.gui_wz):
            h.on_update(cmd)
        terrain = self._guard(
            lambda: self.set_terrain(self.gui_terrain.value, self.gui_difficulty.value)
        )
        self.gui_terrain.on_update(terrain)
        self.gui_difficulty.on_update(terrain)
        self.gui_reset.on_click(self._guard(self.reset_start))
        self.gui_mode.on_update(self._guard(lambda: self.set_mode(self.gui_mode.value)))
        self.gui_play.on_update(
            self._guard(lambda: self.play() if self.gui_play.value else self.pause())
        )
        self.gui_time.on_update(self._guard(lambda: self._scrub(self.gui_time.value)))

    def _scrub(self, t: object) -> None:
        r = self.rollout
        dt = float(r.t[1] - r.t[0]) if r.num_frames > 1 else 1.0
        self.set_frame(int(round(_clamp(t, 0.0, float(r.t[-1]), 0.0) / dt)))

    def _sync_gui(self) -> None:
        self._set_quiet(self.gui_vx, float(self.command[0]))
        self._set_quiet(self.gui_vy, float(self.command[1]))
        self._set_quiet(self.gui_wz, float(self.command[2]))
        self._status("ok")

    # --- animation ----------------------------------------------------------------------

    def _animate(self) -> None:
        self._animate_every(1.0 / self.config.playback_fps)

    def _advance(self, period_s: float) -> None:
        self.frame = (self.frame + 1) % self.rollout.num_frames
        self._show_frame()


def run(
    port: int = 8080,
    config: DashboardConfig | None = None,
    *,
    screenshot: Path | None = None,
    exit_after_screenshot: bool = False,
    navigation: bool = False,
) -> None:
    """Serve the inspector (and optionally the navigation view on the next port) until Ctrl-C.

    Args:
        port: Port of the reference inspector (0: any free one).
        config: Start-up state.
        screenshot: Also save a headless-Chromium screenshot of the page there.
        exit_after_screenshot: Stop after the screenshot (CI, ``make demo``).
        navigation: Also serve the navigation view.
    """
    server = start_server(port)
    servers = [server]
    dash = ReferenceDashboard(server, config)
    print(f"torchref reference dashboard: {server_url(server)}", flush=True)
    nav = None
    if navigation:
        from viz.navigation_dashboard import NavigationDashboard

        nav_server = start_server(0 if port == 0 else port + 1)
        servers.append(nav_server)
        nav = NavigationDashboard(nav_server)
        print(f"torchref navigation dashboard: {server_url(nav_server)}", flush=True)
    try:
        if screenshot is not None:
            from viz.dashboard_browser import capture

            shot = capture(server_url(server), screenshot, ready=lambda: bool(server.get_clients()))
            print(f"screenshot: {shot.path} (console errors: {len(shot.console_errors)})")
        if not exit_after_screenshot:
            wait_until_interrupted()
    except KeyboardInterrupt:
        pass
    finally:
        dash.close()
        if nav is not None:
            nav.close()
        for s in servers:
            stop_server(s)


def main(argv: list[str] | None = None) -> None:
    """Console entry point ``torchref-dashboard``: a project error ends in one line and exit
    status 2 (``--debug``: the traceback)."""
    args = ["torchref-dashboard", *(sys.argv[1:] if argv is None else argv)]
    run_cli("torchref-dashboard", lambda: _main(args[1:]), args)


def _main(argv: list[str]) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--port", type=int, default=8080, help="port (0: any free port)")
    p.add_argument("--envs", type=int, default=2, help="envs previewed side by side (1..4)")
    p.add_argument("--terrain", default="stairs_up", choices=sorted(TERRAIN_NAMES))
    p.add_argument("--difficulty", type=float, default=0.5)
    p.add_argument("--vx", type=float, default=0.5)
    p.add_argument("--vy", type=float, default=0.0)
    p.add_argument("--wz", type=float, default=0.0)
    modes = [m.value for m in ReferenceMode]
    p.add_argument("--mode", default=ReferenceMode.BOTH.value, choices=modes)
    p.add_argument("--no-robot", action="store_true", help="skip the IK-posed G1")
    p.add_argument("--play", action="store_true", help="start the animation")
    p.add_argument("--navigation", action="store_true", help="also serve the navigation view")
    p.add_argument("--screenshot", type=Path, help="save a headless-Chromium screenshot here")
    p.add_argument("--exit-after-screenshot", action="store_true")
    a = p.parse_args(argv)
    cfg = DashboardConfig(
        num_envs=a.envs,
        terrain=a.terrain,
        difficulty=a.difficulty,
        command=(a.vx, a.vy, a.wz),
        mode=ReferenceMode(a.mode),
        robot=not a.no_robot,
        play=a.play,
    )
    run(
        a.port,
        cfg,
        screenshot=a.screenshot,
        exit_after_screenshot=a.exit_after_screenshot,
        navigation=a.navigation,
    )


if __name__ == "__main__":
    main()
