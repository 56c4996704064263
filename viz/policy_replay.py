"""Replay of a policy's walk recorded by the sim-to-sim runner, in the browser.

``torchref-eval --policy policy.onnx --record run.npz`` (:func:`torchref.deploy.evaluate` with
``record=True``, :meth:`torchref.deploy.EvalReport.save_npz`) stores episode 0 of every command
set as ``<command>/<field>`` arrays, one row per control step. This view shows them::

    python -m viz.policy_replay --replay run.npz [--port 8080]

The G1 meshes posed from the recorded MuJoCo ``qpos``, the executed pelvis path (blue), the
reference CoM path (grey), the reference swing-foot points (orange) and the measured swing-sole
path (magenta), a footprint where each step landed (green left, red right: the new stance sole
at every stance switch), and markers of the reference CoM and swing target at the shown time.
The panel picks the command set, plays, pauses, scrubs and sets the playback speed.

Body poses come from MuJoCo forward kinematics (``mj_kinematics`` on the runner's own model,
:func:`torchref.robots.g1_scene.build_model`) of every frame, computed once at load; playback
only moves scene nodes. Every GUI callback is guarded: an error is shown in the status line
instead of reaching the server.

Scene tree (all under ``/replay``)::

    ground, pelvis_path, ref_com_path, ref_swing_points, swing_sole_path,
    footprints_left, footprints_right, ref_com_marker, ref_swing_marker, robot/...
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import os
import threading
import zipfile
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import viser

from torchref.deploy import Recording
from torchref.exceptions import CheckpointError, ConfigError
from torchref.robots.g1_scene import build_model
from viz.dashboard_robot import RobotView
from viz.dashboard_rollout import footprint_segments, polyline_segments
from viz.dashboard_server import guarded, serve_dashboard, server_url, start_server, stop_server
from viz.playback import Playback

__all__ = [
    "RECORDING_FIELDS",
    "BodyPoses",
    "Footprints",
    "PolicyReplayView",
    "Replay",
    "forward_kinematics",
    "load_replay",
    "main",
]

ROOT = "/replay"
"""Scene path of everything this view draws."""

RECORDING_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(Recording))
"""Fields of each command set in the file (``<command>/<field>``): those of the recorder."""

SOLE_SITES = ("left_sole", "right_sole")
"""Sole sites of :func:`~torchref.robots.g1_scene.build_model` (left, right)."""

COLORS = {
    "pelvis_path": (30, 100, 230),
    "ref_com_path": (120, 120, 120),
    "ref_swing_points": (245, 140, 20),
    "swing_sole_path": (200, 30, 160),
    "footprints_left": (20, 170, 60),
    "footprints_right": (220, 50, 50),
    "ref_com_marker": (250, 200, 0),
    "ref_swing_marker": (245, 140, 20),
}
"""Colours of the overlays (RGB)."""


# --- the recording --------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class BodyPoses:
    """World poses of the model's bodies and soles at every frame (forward kinematics)."""

    body_names: tuple[str, ...]
    """Bodies in MuJoCo order, the world body excluded. Length: L."""
    wxyz: np.ndarray
    """Body orientations (unit quaternions, w first). Shape: (T, L, 4)."""
    xyz: np.ndarray
    """Body origins (m). Shape: (T, L, 3)."""
    sole_pos_w: np.ndarray
    """Sole points (left, right), the ``*_sole`` sites (m). Shape: (T, 2, 3)."""
    sole_yaw: np.ndarray
    """Yaw of each sole's x axis (left, right) (rad). Shape: (T, 2)."""

    def frame(self, k: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Body name to ``(wxyz (4,), xyz (3,))`` dictionaries at frame ``k``, the arguments of
        :meth:`viz.dashboard_robot.RobotView.set_poses`."""
        q, p = self.wxyz[k], self.xyz[k]
        return (
            {b: q[i] for i, b in enumerate(self.body_names)},
            {b: p[i] for i, b in enumerate(self.body_names)},
        )


@dataclass(frozen=True, eq=False)
class Footprints:
    """Where the steps landed: the new stance sole at each stance switch."""

    frame: np.ndarray
    """Frame k of each switch (``stance_left[k] != stance_left[k - 1]``). Shape: (K,), int."""
    pos_w: np.ndarray
    """Sole point of the new stance foot at that frame (m). Shape: (K, 3)."""
    yaw: np.ndarray
    """Its yaw (rad). Shape: (K,)."""
    left: np.ndarray
    """Whether it is the left foot. Shape: (K,), bool."""


@dataclass(frozen=True, eq=False)
class Replay:
    """Episode 0 of one command set: the recorded arrays and their forward kinematics."""

    name: str
    """Command set name (the ``<command>`` of the keys)."""
    recording: Recording
    """The recorded arrays (:class:`torchref.deploy.Recording`), cut at ``diverged_at``; float64
    positions, bool stance side. T frames, ``actions`` T - 1."""
    poses: BodyPoses
    """Forward kinematics of ``qpos``."""
    diverged_at: int | None = None
    """Frame at which the recorded physics state became non-finite (the replay ends before
    it), None if it never did."""

    @property
    def num_frames(self) -> int:
        """T."""
        return int(self.recording.time.shape[0])

    @property
    def dt(self) -> float:
        """Control period (s): the median frame spacing (1 for a single frame)."""
        return float(np.median(np.diff(self.recording.time))) if self.num_frames > 1 else 1.0

    @property
    def stance_switches(self) -> np.ndarray:
        """Frames k at which the stance side flips. Shape: (K,), int."""
        s = self.recording.stance_left
        return np.flatnonzero(s[1:] != s[:-1]) + 1

    def footprints(self) -> Footprints:
        """The new stance sole at every stance switch (the runner makes exactly this measured
        sole the stance foot)."""
        k = self.stance_switches
        side = np.where(self.recording.stance_left[k], 0, 1)  # left stance: sole 0 stands
        return Footprints(
            frame=k,
            pos_w=self.poses.sole_pos_w[k, side],
            yaw=self.poses.sole_yaw[k, side],
            left=self.recording.stance_left[k].copy(),
        )


@functools.lru_cache(maxsize=1)
def _model() -> mujoco.MjModel:
    """The runner's G1 scene (compiled once per process; read only)."""
    return build_model()


def forward_kinematics(qpos: np.ndarray, model: mujoco.MjModel | None = None) -> BodyPoses:
    """World poses of every body and both soles of each qpos row.

    Args:
        qpos: MuJoCo qpos per frame. Shape: (T, nq).
        model: A model from :func:`~torchref.robots.g1_scene.build_model` (default: the flat
            scene, compiled once).

    Returns:
        The :class:`BodyPoses`.

    Raises:
        CheckpointError: ``qpos`` does not have the model's nq columns.
    """
    model = _model() if model is None else model
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise CheckpointError(f"qpos must be (T, {model.nq}) for the G1 model, got {qpos.shape}")
    T, L = qpos.shape[0], model.nbody - 1
    wxyz, xyz = np.empty((T, L, 4)), np.empty((T, L, 3))
    sites = [model.site(s).id for s in SOLE_SITES]
    sole_pos, sole_mat = np.empty((T, 2, 3)), np.empty((T, 2, 9))
    d = mujoco.MjData(model)
    # mj_kinematics is per state; the copies out of MjData are whole arrays per frame.
    for k in range(T):
        d.qpos[:] = qpos[k]
        mujoco.mj_kinematics(model, d)
        wxyz[k], xyz[k] = d.xquat[1:], d.xpos[1:]
        sole_pos[k], sole_mat[k] = d.site_xpos[sites], d.site_xmat[sites]
    names = tuple(model.body(i).name for i in range(1, model.nbody))
    yaw = np.arctan2(sole_mat[..., 3], sole_mat[..., 0])  # yaw of the sole's x axis
    return BodyPoses(names, wxyz, xyz, sole_pos, yaw)


def _group_keys(files: list[str]) -> dict[str, dict[str, str]]:
    """``{command: {field: key}}`` of ``<command>/<field>`` keys (a command may hold '/')."""
    out: dict[str, dict[str, str]] = {}
    for key in files:
        name, sep, fld = key.rpartition("/")
        if sep and name:
            out.setdefault(name, {})[fld] = key
    return out


def _check_lengths(path: Path, name: str, a: dict[str, np.ndarray], nq: int) -> None:
    T = a["time"].shape[0] if a["time"].ndim == 1 else -1
    expected = {
        "time": (T,),
        "qpos": (T, nq),
        "ref_com_pos_w": (T, 3),
        "ref_swing_pos_w": (T, 3),
        "swing_sole_pos_w": (T, 3),
        "stance_left": (T,),
        "phase_time": (T,),
    }
    bad = [f"{f} {a[f].shape} (expected {s})" for f, s in expected.items() if a[f].shape != s]
    if a["actions"].ndim != 2 or a["actions"].shape[0] != T - 1:
        bad.append(f"actions {a['actions'].shape} (expected ({T - 1}, n_a))")
    if T < 1 or bad:
        raise CheckpointError(
            f"replay {path}: command set {name!r} has inconsistent lengths (T = {T} frames): "
            + "; ".join(bad or ["no frames"])
        )


def _replay(path: Path, name: str, a: dict[str, np.ndarray], model: mujoco.MjModel) -> Replay:
    _check_lengths(path, name, a, model.nq)
    finite = np.isfinite(a["qpos"]).all(axis=1)
    if not finite[0]:
        raise CheckpointError(f"replay {path}: command set {name!r} starts with a non-finite qpos")
    # A diverged physics state stays non-finite (the runner freezes it): end the replay there.
    n = int(np.argmin(finite)) if not finite.all() else a["time"].shape[0]
    cut = {f: v[:n] for f, v in a.items() if f != "actions"}
    rec = Recording(
        **{f: v.astype(bool if f == "stance_left" else np.float64) for f, v in cut.items()},
        actions=a["actions"][: n - 1],
    )
    return Replay(
        name=name,
        recording=rec,
        poses=forward_kinematics(rec.qpos, model),
        diverged_at=None if finite.all() else n,
    )


def load_replay(path: str | os.PathLike) -> dict[str, Replay]:
    """The command sets of a sim-to-sim recording, validated, with their forward kinematics.

    Args:
        path: An ``.npz`` of :meth:`torchref.deploy.EvalReport.save_npz`.

    Returns:
        Command set name to :class:`Replay`, in the file's order.

    Raises:
        CheckpointError: The file is missing or unreadable, holds no ``<command>/<field>``
            arrays, a command set lacks one of :data:`RECORDING_FIELDS`, or its arrays have
            inconsistent lengths or a qpos that is not the G1's.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(
            f"no replay recording at {path} (record one with torchref-eval --record {path})"
        )
    try:
        npz = np.load(path, allow_pickle=False)
        if not isinstance(npz, np.lib.npyio.NpzFile):  # a bare .npy array
            raise ValueError("not an .npz archive")
        with npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise CheckpointError(f"cannot read the replay recording {path}: {err}") from err
    groups = _group_keys(list(arrays))
    if not groups:
        raise CheckpointError(
            f"replay {path} has no '<command>/<field>' arrays (keys: {sorted(arrays)[:8]})"
        )
    model = _model()
    out = {}
    for name, keys in groups.items():
        missing = [f for f in RECORDING_FIELDS if f not in keys]
        if missing:
            raise CheckpointError(
                f"replay {path}: command set {name!r} lacks {missing} "
                f"(a recording has {list(RECORDING_FIELDS)})"
            )
        out[name] = _replay(path, name, {f: arrays[keys[f]] for f in RECORDING_FIELDS}, model)
    return out


# --- the view -------------------------------------------------------------------------------


def _nearest_frame(time: np.ndarray, t: float) -> int:
    """Index of the frame nearest to ``t`` (``time`` ascending)."""
    if time.size < 2:
        return 0
    i = int(np.clip(np.searchsorted(time, t), 1, time.size - 1))
    return i - 1 if t - time[i - 1] <= time[i] - t else i


def _finite(value: object, default: float) -> float:
    """``value`` as a finite float, else ``default``."""
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return default
    return v if math.isfinite(v) else default


class PolicyReplayView(Playback):
    """The replay of recorded walks on a running viser server.

    Args:
        server: The server (see :func:`viz.dashboard_server.start_server`).
        replays: Command set name to :class:`Replay` (:func:`load_replay`).
        command_set: The set shown first (default: the first one).
        play: Start playing right away.
        speed: Playback speed factor (1: real time), clamped to [0.1, 10].
        playback_fps: Animation ticks per second while playing, in (0, 60].

    Raises:
        ConfigError: No replays, an unknown ``command_set``, or ``playback_fps`` out of range.

    The public methods are what the GUI callbacks call; tests drive them directly.
    """

    SPEED_RANGE = (0.1, 10.0)
    """Allowed playback speed factors."""

    def __init__(
        self,
        server: viser.ViserServer,
        replays: dict[str, Replay],
        *,
        command_set: str | None = None,
        play: bool = False,
        speed: float = 1.0,
        playback_fps: float = 30.0,
    ) -> None:
        if not replays:
            raise ConfigError("PolicyReplayView needs at least one replay")
        if not (math.isfinite(playback_fps) and 0 < playback_fps <= 60):
            raise ConfigError(f"playback_fps must be in (0, 60], got {playback_fps}")
        self.server = server
        self.replays = dict(replays)
        self.errors: list[str] = []
        self.nodes: dict[str, object] = {}
        self.frame = 0
        self._playhead = 0.0  # playback time (s); a float so slow speeds still advance
        self._speed = float(np.clip(_finite(speed, 1.0), *self.SPEED_RANGE))
        self._playing = bool(play)
        self._period = 1.0 / float(playback_fps)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._syncing = False
        first = next(iter(self.replays)) if command_set is None else command_set
        self._check_name(first)
        self.command_set = first
        self._build_gui()
        scene = server.scene
        scene.set_up_direction("+z")
        # Shadow maps triple the cost of a frame under software WebGL (headless checks).
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        self.robot = RobotView(scene, f"{ROOT}/robot")
        with self._lock:
            self.set_command_set(first)
        self._thread = threading.Thread(target=self._animate, name="replay-animate", daemon=True)
        self._thread.start()

    # --- public API (what the GUI calls) ------------------------------------------------

    @property
    def replay(self) -> Replay:
        """The command set shown."""
        return self.replays[self.command_set]

    @property
    def num_frames(self) -> int:
        """Frames of the command set shown."""
        return self.replay.num_frames

    @property
    def speed(self) -> float:
        return self._speed

    @property
    def footprints(self) -> Footprints:
        """The footprints drawn (those of the command set shown)."""
        return self.replay.footprints()

    def set_command_set(self, name: str) -> None:
        """Show command set ``name`` from its first frame.

        Raises:
            ConfigError: ``name`` is not one of the replays (the shown set is kept).
        """
        self._check_name(name)
        with self._lock:
            self.command_set = name
            self._draw_static()
            self._sync_gui()
            self.set_frame(0)

    def set_frame(self, k: object) -> int:
        """Show frame ``k`` (clamped to [0, num_frames - 1]; non-numbers give 0); returns the
        frame shown."""
        with self._lock:
            n = self.num_frames
            self.frame = int(min(n - 1, max(0, round(_finite(k, 0.0)))))
            self._playhead = float(self.replay.recording.time[self.frame])
            self._show_frame()
            return self.frame

    def set_time(self, t: object) -> int:
        """Show the frame nearest to time ``t`` (s); returns the frame shown."""
        with self._lock:
            return self.set_frame(_nearest_frame(self.replay.recording.time, _finite(t, 0.0)))

    def set_speed(self, speed: object) -> float:
        """Set the playback speed factor (clamped); returns the one used."""
        self._speed = float(np.clip(_finite(speed, 1.0), *self.SPEED_RANGE))
        self._set_quiet(self.gui_speed, self._speed)
        return self._speed

    def play(self) -> None:
        super().play()
        self._set_quiet(self.gui_play, True)

    def pause(self) -> None:
        super().pause()
        self._set_quiet(self.gui_play, False)

    def close(self) -> None:
        """Stop the animation thread (the server is the caller's to stop); safe to call twice."""
        self._stop.set()
        t = getattr(self, "_thread", None)
        if t is not None and t.is_alive() and threading.current_thread() is not t:
            t.join(timeout=10.0)

    def _check_name(self, name: str) -> None:
        if name not in self.replays:
            raise ConfigError(f"unknown command set {name!r}; the replay has {list(self.replays)}")

    # --- scene --------------------------------------------------------------------------

    def _lines(self, key: str, seg: np.ndarray, thickness: float) -> None:
        seg = seg.reshape(-1, 2, 3).astype(np.float32)
        if seg.shape[0] == 0:  # viser needs at least one segment: a degenerate, invisible one
            seg = np.zeros((1, 2, 3), np.float32)
        self.nodes[key] = self.server.scene.add_line_segments(
            f"{ROOT}/{key}", seg, COLORS[key], thickness=thickness
        )

    def _draw_static(self) -> None:
        """The paths, footprints and ground of the shown set (same node names: replaced)."""
        r, scene = self.replay, self.server.scene
        switch = np.zeros((1, r.num_frames), bool)
        switch[0, r.stance_switches] = True  # the swing foot changes side: no segment across
        self._lines("pelvis_path", polyline_segments(r.recording.qpos[None, :, :3]), 0.012)
        self._lines("ref_com_path", polyline_segments(r.recording.ref_com_pos_w[None]), 0.010)
        self._lines(
            "swing_sole_path", polyline_segments(r.recording.swing_sole_pos_w[None], switch), 0.008
        )
        self.nodes["ref_swing_points"] = scene.add_point_cloud(
            f"{ROOT}/ref_swing_points",
            r.recording.ref_swing_pos_w.astype(np.float32),
            COLORS["ref_swing_points"],
            point_size=0.012,
            point_shape="circle",
        )
        fp = r.footprints()
        for key, sel in (("footprints_left", fp.left), ("footprints_right", ~fp.left)):
            self._lines(key, footprint_segments(fp.pos_w[sel], fp.yaw[sel], lift=0.005), 0.010)
        for key, radius in (("ref_com_marker", 0.03), ("ref_swing_marker", 0.022)):
            self.nodes[key] = scene.add_icosphere(f"{ROOT}/{key}", radius=radius, color=COLORS[key])
        self._draw_ground()

    def _draw_ground(self) -> None:
        r = self.replay
        xy = np.concatenate([r.recording.qpos[:, :2], r.poses.sole_pos_w[:, :, :2].reshape(-1, 2)])
        lo, hi = xy.min(axis=0) - 1.5, xy.max(axis=0) + 1.5
        self.nodes["ground"] = self.server.scene.add_grid(
            f"{ROOT}/ground",
            width=float(hi[0] - lo[0]),
            height=float(hi[1] - lo[1]),
            position=(float(0.5 * (lo[0] + hi[0])), float(0.5 * (lo[1] + hi[1])), -0.002),
            cell_size=0.25,
            section_size=1.0,
        )
        # Look at the walk from behind-right of the start, towards the middle of the path.
        (x0, y0), (xm, ym) = (
            r.recording.qpos[0, :2].tolist(),
            r.recording.qpos[r.num_frames // 2, :2].tolist(),
        )
        self.server.initial_camera.position = (x0 - 1.8, y0 - 2.4, 1.6)
        self.server.initial_camera.look_at = (xm, ym, 0.5)

    def _show_frame(self) -> None:
        r, k = self.replay, self.frame
        self.robot.set_poses(*r.poses.frame(k))
        self.nodes["ref_com_marker"].position = r.recording.ref_com_pos_w[k]  # type: ignore[attr-defined]
        self.nodes["ref_swing_marker"].position = r.recording.ref_swing_pos_w[k]  # type: ignore[attr-defined]
        self._set_quiet(self.gui_time, float(r.recording.time[k]))

    # --- GUI ----------------------------------------------------------------------------

    def _guard(self, fn):
        return guarded(self, fn)

    def _status(self, text: str) -> None:
        r = self.replay
        diverged = "" if r.diverged_at is None else f"  \nphysics diverged at frame {r.diverged_at}"
        self.gui_status.content = (
            f"{text}  \ncommand set **{r.name}**: {r.num_frames} frames of "
            f"{1e3 * r.dt:.0f} ms ({float(r.recording.time[-1]):.1f} s)  \n"
            f"{r.stance_switches.size} stance switches" + diverged
        )

    def _build_gui(self) -> None:
        gui = self.server.gui
        with gui.add_folder("Replay"):
            self.gui_command = gui.add_dropdown(
                "command set", tuple(self.replays), initial_value=self.command_set
            )
        with gui.add_folder("Playback"):
            self.gui_play = gui.add_checkbox("play", self._playing)
            self.gui_time = gui.add_slider("time [s]", 0.0, 1.0, 0.02, 0.0)
            lo, hi = self.SPEED_RANGE
            self.gui_speed = gui.add_slider("speed [x]", lo, hi, 0.1, self._speed)
        self.gui_status = gui.add_markdown("starting")
        self.gui_command.on_update(
            self._guard(lambda: self.set_command_set(self.gui_command.value))
        )
        self.gui_play.on_update(
            self._guard(lambda: self.play() if self.gui_play.value else self.pause())
        )
        self.gui_time.on_update(self._guard(lambda: self.set_time(self.gui_time.value)))
        self.gui_speed.on_update(self._guard(lambda: self.set_speed(self.gui_speed.value)))

    def _sync_gui(self) -> None:
        """The time slider spans the shown set; the dropdown names it."""
        r = self.replay
        self._syncing = True
        try:
            self.gui_time.step = r.dt
            self.gui_time.max = max(float(r.recording.time[-1]), float(r.recording.time[0]) + r.dt)
            self.gui_time.min = float(r.recording.time[0])
            self.gui_command.value = r.name
        finally:
            self._syncing = False
        self._status("ok")

    # --- animation ----------------------------------------------------------------------

    def _animate(self) -> None:
        self._animate_every(self._period)

    def _advance(self, period_s: float) -> None:
        time = self.replay.recording.time
        t = self._playhead + period_s * self._speed
        t = float(time[0]) if t > float(time[-1]) else t  # loop
        self.frame = _nearest_frame(time, t)
        self._playhead = t
        self._show_frame()


# --- entry point ----------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> None:
    """Serve the replay until Ctrl-C (``python -m viz.policy_replay --replay run.npz``)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--replay", type=Path, required=True, help="npz of torchref-eval --record")
    p.add_argument("--port", type=int, default=8080, help="port (0: any free port)")
    p.add_argument("--command", help="command set shown first (default: the first)")
    p.add_argument("--speed", type=float, default=1.0, help="playback speed factor")
    p.add_argument("--screenshot", type=Path, help="save a headless-Chromium screenshot and exit")
    p.add_argument("--no-serve", action="store_true", help="build the view and exit (tests)")
    a = p.parse_args(argv)
    try:
        replays = load_replay(a.replay)
        if a.command is not None and a.command not in replays:
            raise ConfigError(f"unknown command set {a.command!r}; the replay has {list(replays)}")
    except (CheckpointError, ConfigError) as err:
        raise SystemExit(f"policy_replay: {err}") from None
    server = start_server(a.port)
    try:
        view = PolicyReplayView(
            server,
            replays,
            command_set=a.command,
            play=a.screenshot is None and not a.no_serve,
            speed=a.speed,
        )
    except BaseException:
        stop_server(server)
        raise
    print(f"policy replay: {server_url(server)}", flush=True)
    serve_dashboard(server, view, screenshot=a.screenshot, serve=not a.no_serve)


if __name__ == "__main__":
    main()
