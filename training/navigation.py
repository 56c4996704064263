"""The paper's autonomy stack closed in MuJoCo: CBF-MPC and the tracker drive the walking G1.

:func:`planners.simulation.run_closed_loop` re-plans every 0.8 s from the robot's pose and
sends the 10 Hz tracker's SE(2) command; here the plant is :class:`PolicyWalker`, the exported
ONNX policy walking in MuJoCo as :mod:`torchref.deploy` deploys it (the sidecar's observation
layout, 50 Hz policy, 200 Hz physics, full contacts) in a scene that holds the course's raw
obstacles as collision geoms:

* an ellipse is a prism of height :data:`OBSTACLE_HEIGHT_M` over a polygon that circumscribes it
  (:data:`ELLIPSE_SIDES` sides, so the geom contains the ellipse and exceeds it by at most
  ``a (1 / cos(pi / sides) - 1)``, 0.2 % of the semi-axis);
* a half-plane is a wall: a box :data:`WALL_THICKNESS_M` thick on its unsafe side, along its
  boundary line.

Every robot collision geom (those the scene pairs with the floor) gets an explicit contact pair
with every obstacle geom (the scene collides nothing by ``contype``), so touching an obstacle
is a physical contact that pushes the robot. The measured pose is the pelvis' ``(x, y, yaw)``,
what the localisation stack gives on hardware. Metrics come from MuJoCo, not from the
planner's point model: the clearance between the robot's collision geoms and each obstacle
(``mj_geomDistance`` at every command tick for the obstacles within
:data:`CLEARANCE_RANGE_M`) and the robot-obstacle contacts at every physics step.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import torch

from planners.course import Course
from planners.mpc import NavMPC
from planners.obstacles import Ellipse, Obstacle
from planners.simulation import SimConfig, SimResult, run_closed_loop
from planners.tracking import TrackingConfig
from torchref.deploy import Deployment, load_interface, start_episodes
from torchref.deploy.loop import yaw_of, yaw_quat
from torchref.exceptions import ConfigError
from torchref.robots import g1
from torchref.robots.g1_scene import build_model

__all__ = [
    "CLEARANCE_RANGE_M",
    "ELLIPSE_SIDES",
    "OBSTACLE_HEIGHT_M",
    "NavigationConfig",
    "NavigationRun",
    "PolicyWalker",
    "navigate",
    "navigation_cost",
    "navigation_model",
    "navigation_tracking",
    "tracking_by_command",
    "tracking_error",
]

OBSTACLE_HEIGHT_M = 1.5
"""Height of the obstacle prisms and walls (taller than the G1)."""
ELLIPSE_SIDES = 48
"""Sides of the polygon that circumscribes an elliptic obstacle."""
WALL_THICKNESS_M = 0.3
"""Thickness of a half-plane's wall."""
WALL_LENGTH_M = 400.0
"""Length of a half-plane's wall (centred on the boundary point nearest the origin)."""
CLEARANCE_RANGE_M = 1.5
"""Robot-obstacle distances are measured up to this; farther obstacles count as this far."""
_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS


# --- the scene ------------------------------------------------------------------------------


def _ellipse_prism(ob: Ellipse) -> np.ndarray:
    """Vertices of the circumscribing prism in the ellipse's own frame. Shape: (2 sides, 3)."""
    t = np.linspace(0.0, 2.0 * math.pi, ELLIPSE_SIDES, endpoint=False)
    grow = 1.0 / math.cos(math.pi / ELLIPSE_SIDES)  # the polygon's edges touch the ellipse
    a, b = ob.semi_axes
    ring = np.stack([grow * a * np.cos(t), grow * b * np.sin(t)], axis=-1)
    lo = np.column_stack([ring, np.zeros(len(t))])
    hi = np.column_stack([ring, np.full(len(t), OBSTACLE_HEIGHT_M)])
    return np.vstack([lo, hi])


def _add_obstacle(spec: mujoco.MjSpec, i: int, ob: Obstacle) -> str:
    name = f"obstacle{i}"
    geom = spec.worldbody.add_geom()
    geom.name, geom.contype, geom.conaffinity = name, 0, 0
    geom.rgba = [0.85, 0.45, 0.2, 1.0]
    if isinstance(ob, Ellipse):
        mesh = spec.add_mesh()
        mesh.name = f"{name}_mesh"
        mesh.uservert = _ellipse_prism(ob).ravel().tolist()
        geom.type, geom.meshname = mujoco.mjtGeom.mjGEOM_MESH, mesh.name
        geom.pos = [ob.center[0], ob.center[1], 0.0]
        geom.quat = yaw_quat(ob.angle).tolist()
    else:
        n = np.asarray(ob.normal)
        unit = n / np.linalg.norm(n)
        on_line = unit * ob.offset / np.linalg.norm(n)  # the boundary point nearest the origin
        centre = on_line - unit * 0.5 * WALL_THICKNESS_M  # the wall stands on the unsafe side
        geom.type = mujoco.mjtGeom.mjGEOM_BOX
        geom.size = [0.5 * WALL_THICKNESS_M, 0.5 * WALL_LENGTH_M, 0.5 * OBSTACLE_HEIGHT_M]
        geom.pos = [centre[0], centre[1], 0.5 * OBSTACLE_HEIGHT_M]
        geom.quat = yaw_quat(math.atan2(unit[1], unit[0])).tolist()
    return name


def _robot_geoms(spec: mujoco.MjSpec) -> list[str]:
    """The robot's collision geoms: every geom the scene pairs with the ground."""
    names: list[str] = []
    for pair in spec.pairs:
        for a, b in ((pair.geomname1, pair.geomname2), (pair.geomname2, pair.geomname1)):
            if a in ("floor", "terrain") and b not in names:
                names.append(b)
    return names


def navigation_model(
    obstacles: tuple[Obstacle, ...] | list[Obstacle], physics_dt: float
) -> tuple[mujoco.MjModel, np.ndarray, np.ndarray]:
    """The G1 scene of the sim-to-sim runner plus the obstacles as collision geoms.

    Args:
        obstacles: Raw (not inflated) obstacles.
        physics_dt: Physics step (s).

    Returns:
        ``(model, obstacle geom ids (O,), robot collision geom ids (G,))``.
    """
    names: list[str] = []
    robot: list[str] = []

    def edit(spec: mujoco.MjSpec) -> None:
        robot.extend(_robot_geoms(spec))
        for i, ob in enumerate(obstacles):
            names.append(_add_obstacle(spec, i, ob))
            for g in robot:
                pair = spec.add_pair()
                pair.geomname1, pair.geomname2 = names[-1], g

    model = build_model(None, timestep=physics_dt, edit=edit)
    ids = np.array([model.geom(n).id for n in names], dtype=np.int64)
    return model, ids, np.array([model.geom(n).id for n in robot], dtype=np.int64)


# --- the plant ------------------------------------------------------------------------------


class PolicyWalker:
    """The exported policy walking the G1 in MuJoCo among obstacles: a
    :class:`planners.simulation.Plant` whose step is one 50 Hz control step.

    Args:
        onnx_path: ``policy.onnx`` (its sidecar ``policy.json`` lies next to it).
        course: The course (its start pose and raw obstacles build the scene).
        seed: Seed of the start's leg offsets.
        clearance_every: Control steps between clearance measurements (5: the 10 Hz tick).
    """

    def __init__(self, onnx_path, course: Course, seed: int = 0, clearance_every: int = 5):
        spec = load_interface(onnx_path)
        model, self.obstacle_geoms, self.robot_geoms = navigation_model(
            course.raw_obstacles, spec.physics_dt
        )
        self.dep = Deployment(spec, 1, model)
        self.model, self.data = model, mujoco.MjData(model)
        self.dt_s = spec.control_dt
        self.clearance_every = max(1, int(clearance_every))
        self._command = torch.zeros(1, 3)
        start = np.asarray(course.start, dtype=float)[None]
        self.ep, _ = start_episodes(self.dep, self._command, seed, start_pose=start)
        mujoco.mj_setState(model, self.data, self.ep.state[0], _FULL)
        self._cos_tilt = math.cos(spec.max_tilt_rad)
        self._obstacle_of = np.full(model.ngeom, -1, dtype=np.int64)  # geom id -> obstacle
        self._obstacle_of[self.obstacle_geoms] = np.arange(len(self.obstacle_geoms))
        self._raw = list(course.raw_obstacles)
        self.min_clearance_m = np.full(len(self._raw), CLEARANCE_RANGE_M)
        """Smallest measured distance of the robot's geoms to each obstacle [m]."""
        self.contacts = np.zeros(len(self._raw), dtype=np.int64)
        """Robot-obstacle contact events (a contact that was not there a physics step before)
        per obstacle."""
        self.contact_steps = 0
        """Physics steps with any robot-obstacle contact."""
        self._touching = np.zeros(len(self._raw), dtype=bool)
        self._steps = 0
        self.qpos_log: list[np.ndarray] = [self.data.qpos.copy()]
        """``qpos`` after every control step (index 0: the start)."""
        self._fromto = np.zeros(6)

    @property
    def z(self) -> np.ndarray:
        """Pelvis ``[x, y, yaw]``. Shape: (3,)."""
        q = self.data.qpos
        return np.array([q[0], q[1], float(yaw_of(q[3:7]))])

    @property
    def velocity_b(self) -> np.ndarray:
        """Pelvis ``[v_par, v_perp, yaw rate]`` in its yaw frame. Shape: (3,)."""
        q, v = self.data.qpos, self.data.qvel
        yaw = float(yaw_of(q[3:7]))
        c, s = math.cos(yaw), math.sin(yaw)
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, q[3:7])
        wz = float(rot.reshape(3, 3)[2] @ v[3:6])  # free joint: angular velocity in the body
        return np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], wz])

    @property
    def fallen(self) -> bool:
        """The pelvis dropped below the sidecar's fall height or tilted past its limit."""
        return bool(self.ep.fallen[0])

    def step(self, cmd_b: np.ndarray) -> None:
        """One control step under the body-frame command (the sim-to-sim runner's order)."""
        if self.fallen:
            return
        cmd = torch.as_tensor(np.asarray(cmd_b, dtype=np.float32)).reshape(1, 3)
        if not torch.equal(cmd, self._command):
            # The reference (and the leg IK the actions are offset from) follows the command.
            self._command = cmd
            self.ep.ref = self.dep.reference(cmd, self.ep.gait)
        obs = self.dep.obs(self.ep, cmd.numpy())
        action = self.dep.act(obs)
        self._physics(self.dep.targets(action, self.ep.ref)[0])
        self.dep.advance(self.ep, self._command, action, [0])
        self._steps += 1
        self.qpos_log.append(self.data.qpos.copy())
        if self._steps % self.clearance_every == 0:
            self._measure_clearance()

    def _physics(self, ctrl: np.ndarray) -> None:
        m, d, spec = self.model, self.data, self.dep.spec
        d.ctrl[self.dep.idx.ctrl] = ctrl[self.dep.idx.ctrl]
        for _ in range(spec.decimation):
            mujoco.mj_step(m, d)
            self._count_contacts()
            q = d.qpos
            cos_tilt = 1.0 - 2.0 * (q[4] * q[4] + q[5] * q[5])
            if q[2] < spec.fall_height_m or cos_tilt < self._cos_tilt or not np.isfinite(q).all():
                self.ep.fallen[0] = True
                break
        mujoco.mj_getState(m, d, self.ep.state[0], _FULL)

    def _count_contacts(self) -> None:
        n = self.data.ncon
        touching = np.zeros_like(self._touching)
        if n:
            g = np.stack([self.data.contact.geom1[:n], self.data.contact.geom2[:n]], axis=-1)
            hit = self._obstacle_of[g]
            hit = hit[hit >= 0]
            if hit.size:
                touching[hit] = True
                self.contact_steps += 1
        self.contacts += touching & ~self._touching
        self._touching = touching

    def _measure_clearance(self) -> None:
        xy = self.data.qpos[:2]
        for i, ob in enumerate(self._raw):
            # The pelvis' planar distance bounds the geoms' from above by the robot's reach
            # (~1 m): only obstacles that could be within range are measured.
            if float(ob.distance_lower_bound(xy)) > CLEARANCE_RANGE_M + 1.0:
                continue
            g_ob = int(self.obstacle_geoms[i])
            for g in self.robot_geoms:
                dist = mujoco.mj_geomDistance(self.model, self.data, int(g), g_ob,
                                              CLEARANCE_RANGE_M, self._fromto)  # fmt: skip
                if dist < self.min_clearance_m[i]:
                    self.min_clearance_m[i] = dist


# --- the run --------------------------------------------------------------------------------


@dataclass
class NavigationConfig:
    """Settings of a closed-loop navigation run in MuJoCo."""

    tracking: TrackingConfig = field(default_factory=lambda: navigation_tracking())
    """Tracker gains, command limits, filters, rate (10 Hz) and re-plan period (0.8 s)."""
    sim: SimConfig = field(default_factory=lambda: SimConfig(max_time_s=400.0))
    """Time limit, goal tolerances and route densification."""
    solver: str = "osqp"
    """MPC solver (``"osqp"`` or ``"ipopt"``)."""
    mpc_kwargs: dict = field(default_factory=lambda: navigation_cost())
    """Extra :class:`planners.mpc.NavMPC` arguments (default: :func:`navigation_cost`)."""
    seed: int = 0
    """Seed of the start's leg offsets."""
    robot_radius_m: float | None = g1.NAV_RADIUS_M
    """Inflation of the raw obstacles for the planner (the G1's reach around its pelvis); None
    keeps the course's own."""

    def __post_init__(self) -> None:
        if self.robot_radius_m is not None and not 0.0 <= self.robot_radius_m < 5.0:
            raise ConfigError(f"robot_radius_m must be in [0, 5) m, got {self.robot_radius_m}")
        if self.solver not in ("osqp", "ipopt"):
            raise ConfigError(f"solver must be 'osqp' or 'ipopt', got {self.solver!r}")


def _cycle_means(t: np.ndarray, window_s: float, skip_s: float, *series: np.ndarray):
    """Means of each ``(T, 3)`` series over consecutive windows after ``skip_s``; each
    ``(K, 3)`` (K may be 0)."""
    dt = float(t[1] - t[0])
    n = max(1, round(window_s / dt))
    first = round(skip_s / dt)
    k = max(0, (len(t) - first) // n)
    seg = slice(first, first + k * n)
    return tuple(x[seg].reshape(k, n, 3).mean(1) for x in series)


def tracking_error(t: np.ndarray, cmd_b: np.ndarray, vel_b: np.ndarray, window_s: float,
                   skip_s: float = 2.0) -> tuple[float, float, float]:  # fmt: skip
    """Mean ``|mean(cmd) - mean(v)|`` per axis over consecutive windows of ``window_s``.

    A walking body's velocity swings within every step; averaged over one gait cycle it is
    what the command asks for. The first ``skip_s`` (the start from standing) is not scored.

    Args:
        t: Times [s]. Shape: (T,).
        cmd_b: Commands held at each time. Shape: (T, 3).
        vel_b: Measured body velocities. Shape: (T, 3).
        window_s: Window length [s] (one gait cycle).
        skip_s: Unscored start [s].
    """
    c, v = _cycle_means(t, window_s, skip_s, cmd_b, vel_b)
    if len(c) < 1:
        return (math.nan,) * 3
    return tuple(float(e) for e in np.abs(c - v).mean(0))


def tracking_by_command(t: np.ndarray, cmd_b: np.ndarray, vel_b: np.ndarray, window_s: float,
                        axis: int, edges, skip_s: float = 2.0) -> list[dict]:  # fmt: skip
    """Which commands the policy tracks: gait-cycle means binned by the commanded value.

    Args:
        t, cmd_b, vel_b, window_s, skip_s: As :func:`tracking_error`.
        axis: 0 (v_par), 1 (v_perp) or 2 (omega).
        edges: Bin edges of the cycle-mean command. Shape: (E,).

    Returns:
        One row per non-empty bin: ``lo``, ``hi``, ``cycles``, ``command`` and ``achieved``
        (means) and ``abs_err`` (mean ``|command - achieved|``).
    """
    c, v = (x[:, axis] for x in _cycle_means(t, window_s, skip_s, cmd_b, vel_b))
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        m = (c >= lo) & (c < hi)
        if m.any():
            rows.append({"lo": float(lo), "hi": float(hi), "cycles": int(m.sum()),
                         "command": float(c[m].mean()), "achieved": float(v[m].mean()),
                         "abs_err": float(np.abs(c[m] - v[m]).mean())})  # fmt: skip
    return rows


@dataclass
class NavigationRun:
    """A closed-loop run in MuJoCo: the planner's traces and the physical metrics."""

    course: Course
    """The course driven."""
    result: SimResult
    """Traces and planner-model metrics of the loop (pose, commands, plans, statuses)."""
    qpos: np.ndarray
    """MuJoCo ``qpos`` after every control step (index 0: the start). Shape: (T + 1, nq)."""
    min_clearance_m: np.ndarray
    """Smallest distance between the robot's collision geoms and each raw obstacle (MuJoCo;
    :data:`CLEARANCE_RANGE_M` when never nearer). Shape: (O,)."""
    contacts: np.ndarray
    """Robot-obstacle contact events per obstacle. Shape: (O,)."""
    tracking_error: tuple[float, float, float]
    """Mean gait-cycle ``|commanded - achieved|`` body velocity (v_par, v_perp, omega)."""
    wall_s: float = 0.0
    """Wall-clock seconds of the run."""
    plans: list[np.ndarray] = field(default_factory=list)
    """States of every plan. Each shape (N + 1, 3)."""
    cycle_s: float = 0.8
    """Gait cycle (two steps) of the policy [s]."""

    @property
    def path_length_m(self) -> float:
        """Length of the pelvis path averaged over each gait cycle [m] (the raw path also
        counts the sideways sway of every step, ~50 % more on a straight walk)."""
        xy = self.result.z[:, :2]
        dt = float(self.result.t[1] - self.result.t[0])
        n = max(1, round(self.cycle_s / dt))
        if len(xy) <= n:
            return float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))
        c = np.cumsum(np.vstack([np.zeros((1, 2)), xy]), axis=0)
        mean = (c[n:] - c[:-n]) / n
        ends = np.linalg.norm(mean[0] - xy[0]) + np.linalg.norm(xy[-1] - mean[-1])
        return float(np.sum(np.linalg.norm(np.diff(mean, axis=0), axis=1)) + ends)

    def metrics(self) -> dict:
        """The headline numbers (JSON-ready)."""
        r = self.result
        smooth = r.smoothness()
        st = np.asarray(r.solve_times_s)
        return {
            "reached": bool(r.reached_goal),
            "time_s": round(float(r.time_s), 2),
            "path_length_m": round(self.path_length_m, 2),
            "route_length_m": round(self.course.route_length_m, 2),
            "falls": int(r.fell),
            "contacts": int(self.contacts.sum()),
            "min_clearance_m": round(float(self.min_clearance_m.min()), 3),
            "min_h_planner": round(float(r.min_h), 3),
            "statuses": dict(Counter(r.statuses)),
            "solve_ms_mean": round(1e3 * float(st.mean()), 2),
            "solve_ms_max": round(1e3 * float(st.max()), 2),
            "tracking_error": [round(e, 3) for e in self.tracking_error],
            "yaw_flips_per_10s": round(smooth.yaw_flips_per_10s, 2),
            "mean_abs_delta_cmd": [round(d, 4) for d in smooth.mean_abs_delta],
            "wall_s": round(self.wall_s, 1),
        }

    def save_npz(self, path: str | os.PathLike) -> Path:
        """Save traces, plans, metrics and the course (JSON) to one ``.npz`` (the viser
        navigation view replays it)."""
        r = self.result
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        plans = np.stack(self.plans) if self.plans else np.zeros((0, 1, 3))
        np.savez_compressed(
            path,
            t=r.t, z=r.z, cmd=r.cmd, velocity_b=r.velocity_b, qpos=self.qpos.astype(np.float32),
            plan_times_s=r.plan_times_s, plan_states=plans, statuses=np.array(r.statuses),
            solve_times_s=r.solve_times_s, min_clearance_m=self.min_clearance_m,
            contacts=self.contacts, course_json=json.dumps(self.course.to_dict()),
            metrics_json=json.dumps(self.metrics()),
        )  # fmt: skip
        return path


def navigate(onnx_path, course: Course, config: NavigationConfig | None = None) -> NavigationRun:
    """Drive the exported policy through ``course`` with the CBF-MPC and the tracker.

    Args:
        onnx_path: ``policy.onnx`` with its sidecar.
        course: Start, waypoints and raw obstacles (the planner gets them inflated by
            ``config.robot_radius_m``).
        config: Tracker, loop, solver and seed.

    Returns:
        The run.
    """
    cfg = config or NavigationConfig()
    if cfg.robot_radius_m is not None:
        course = course.with_radius(cfg.robot_radius_m)
    t0 = time.perf_counter()
    walker = PolicyWalker(onnx_path, course, seed=cfg.seed)
    mpc = NavMPC(list(course.obstacles), solver=cfg.solver, **cfg.mpc_kwargs)
    sim = dataclasses.replace(cfg.sim, keep_plans_every=1)  # every plan, for the replay
    with torch.inference_mode():
        result = run_closed_loop(mpc, course, walker, cfg.tracking, sim)
    window = 2.0 * walker.dep.spec.reference.T
    walker.dep.close()
    return NavigationRun(
        course=course,
        result=result,
        qpos=np.asarray(walker.qpos_log),
        min_clearance_m=walker.min_clearance_m.copy(),
        contacts=walker.contacts.copy(),
        tracking_error=tracking_error(result.t, result.cmd, result.velocity_b, window),
        wall_s=time.perf_counter() - t0,
        plans=[plan.z for _, plan in result.plans],
        cycle_s=window,
    )


def navigation_tracking(paper: bool = False) -> TrackingConfig:
    """The tracker the MuJoCo loop runs by default, or the paper's memoryless law.

    The walking pelvis sways and yaws at the gait frequency; fed back raw (the paper's law,
    ``paper=True``) it made the yaw-rate command change sign 18.5 times per 10 s on the default
    course. A 0.8 s low-pass on the feedback term and rate limits of 0.5 m/s^2 and 1 rad/s^2
    on the command halve that without losing clearance (docs/planners.md, the smoothness
    table).
    """
    if paper:
        return TrackingConfig()
    return TrackingConfig(feedback_tau_s=0.8, max_rate=(0.5, 0.5, 1.0))


def navigation_cost(paper: bool = False) -> dict:
    """The MPC cost weights the MuJoCo loop plans with (:class:`planners.mpc.NavMPC` keyword
    arguments), or the paper's (``paper=True``: an empty dict, NavMPC's defaults).

    With the paper's weights the plan's yaw rate changes sign between re-plans (5.1 flips per
    10 s on the default course even on the stand-in plant), and each avoidance turns away
    and back. A yaw-rate weight of 10 (paper 0.05) makes the plan sidestep small deviations
    with ``v_perp`` and turn once for large ones; the consistency weight keeps each re-plan's
    executed inputs near the previous plan's (docs/planners.md, the smoothness table).
    """
    if paper:
        return {}
    return {"r": (0.1, 0.1, 10.0), "r_consistency": (0.5, 0.5, 10.0)}
