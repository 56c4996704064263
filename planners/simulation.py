"""Closed-loop navigation: MPC + tracking controller driving a plant.

The loop re-plans every ``replan_period_s`` from the measured pose, recomputes the command at
``rate_hz`` and steps the plant at ``1 / plant.dt_s``. Any object with the :class:`Plant`
interface is driven: :class:`SE2Plant` stands in for the walking robot under its locomotion
policy (the body velocity follows the command through a first-order lag (time constant
``tau_s``) plus Gaussian noise, and the pose integrates the body velocity rotated into the
world frame); ``training.navigation.PolicyWalker`` is the real thing, the exported policy
walking in MuJoCo. Everything random in the stand-in draws from one
``numpy.random.Generator`` seeded by ``SimConfig.seed``, so a run is deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.spatial import cKDTree

from torchref.exceptions import ConfigError, RangeError, ShapeError

from .course import Course
from .mpc import NavMPC, Plan
from .obstacles import Ellipse, HalfPlane, Obstacle
from .problem import check_state, wrap_angle
from .tracking import PlanTrajectory, Tracker, TrackingConfig

__all__ = [
    "YAW_DEADBAND_RAD_S",
    "CommandSmoothness",
    "Plant",
    "PlantConfig",
    "SE2Plant",
    "SimConfig",
    "SimResult",
    "densify_route",
    "clearance",
    "command_smoothness",
    "run_closed_loop",
]

MAX_COMMAND = 1e6
"""Largest command entry :func:`command_smoothness` accepts (larger ones are no velocities,
and differences of values near 1e308 overflow)."""

YAW_DEADBAND_RAD_S = 0.05
"""Yaw-rate commands smaller than this do not count as a sign in the flip count (a walking
policy does not resolve them; without the band, noise around zero would count)."""


class Plant(Protocol):
    """What the closed loop drives: a robot that takes body-frame SE(2) velocity commands."""

    dt_s: float
    """Step of :meth:`step` [s]."""

    @property
    def z(self) -> np.ndarray:
        """Measured pose ``[x, y, theta]`` (world frame). Shape: ``(3,)``."""

    @property
    def velocity_b(self) -> np.ndarray:
        """Measured body-frame velocity ``[v_par, v_perp, omega]``. Shape: ``(3,)``."""

    @property
    def fallen(self) -> bool:
        """The robot fell (the run stops)."""

    def step(self, cmd_b: np.ndarray) -> None:
        """Advance ``dt_s`` under the body-frame command ``cmd_b`` (shape ``(3,)``)."""


@dataclass(frozen=True)
class PlantConfig:
    """The SE(2) stand-in for robot + locomotion policy."""

    tau_s: float = 0.2
    """Time constant of the first-order velocity lag [s] (> 0)."""
    noise_std: tuple[float, float, float] = (0.03, 0.03, 0.03)
    """Std of the additive body-velocity noise per plant step [m/s, m/s, rad/s]."""
    plant_dt_s: float = 0.02
    """Plant integration step [s] (the policy's 50 Hz)."""

    def __post_init__(self) -> None:
        if self.tau_s <= 0 or self.plant_dt_s <= 0:
            raise ConfigError("tau_s and plant_dt_s must be > 0")
        if np.any(np.asarray(self.noise_std) < 0) or len(self.noise_std) != 3:
            raise ConfigError(f"noise_std must be 3 values >= 0, got {self.noise_std}")


@dataclass(frozen=True)
class SimConfig:
    """Closed-loop run settings."""

    max_time_s: float = 300.0
    """Time limit of the run [s]."""
    goal_tol_m: float = 0.25
    """Final goal reached when the position is within this [m] ..."""
    goal_tol_rad: float = 0.3
    """... and the heading within this [rad]."""
    waypoint_tol_m: float = 1.5
    """Intermediate waypoints are passed when within this [m]."""
    seed: int = 0
    """Seed of the plant noise."""
    keep_plans_every: int = 10
    """Keep every n-th plan in the result (for pictures); 0 keeps none."""
    waypoint_spacing_m: float | None = 6.0
    """The route is densified so consecutive goals are at most this far apart: the MPC's
    cost and multipliers stay bounded (so the L1 slack penalty stays exact) and each goal is
    fixed for several solves (so warm starts stay good); None keeps the course's waypoints."""

    def __post_init__(self) -> None:
        if self.max_time_s <= 0 or self.goal_tol_m <= 0 or self.waypoint_tol_m <= 0:
            raise ConfigError("max_time_s, goal_tol_m and waypoint_tol_m must be > 0")


class SE2Plant:
    """Pose ``z = [x, y, theta]`` with a lagged, noisy body velocity.

    Args:
        z0: Initial pose. Shape: ``(3,)``.
        config: Lag and noise.
        rng: Random generator for the noise.
    """

    fallen = False
    """The stand-in never falls."""

    def __init__(self, z0, config: PlantConfig, rng: np.random.Generator) -> None:
        self.z = check_state(z0, "z0").copy()
        self.v_b = np.zeros(3)
        self.config = config
        self.rng = rng

    @property
    def dt_s(self) -> float:
        """The plant step [s]."""
        return self.config.plant_dt_s

    @property
    def velocity_b(self) -> np.ndarray:
        """The lagged body velocity (without the noise). Shape: ``(3,)``."""
        return self.v_b.copy()

    def step(self, cmd_b: np.ndarray) -> None:
        """Advance one plant step under the body-frame command ``cmd_b`` (shape ``(3,)``)."""
        cfg = self.config
        dt = cfg.plant_dt_s
        self.v_b += (dt / cfg.tau_s) * (cmd_b - self.v_b)
        v = self.v_b + self.rng.normal(0.0, 1.0, 3) * np.asarray(cfg.noise_std)
        c, s = math.cos(self.z[2]), math.sin(self.z[2])
        self.z += dt * np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])
        self.z[2] = float(wrap_angle(self.z[2]))


def clearance(obstacles: list[Obstacle], p_w: np.ndarray, samples: int = 720):
    """Barrier minimum and Euclidean clearance of points to obstacles.

    Args:
        obstacles: Obstacles (inflated ones give the clearance of the robot's disk).
        p_w: Points. Shape: ``(T, 2)``.
        samples: Boundary samples per ellipse for the distance (error <= ~pi a / samples).

    Returns:
        ``(h_min, d_min)``: the smallest ``h`` over obstacles per point (``(T,)``) and the
        smallest signed distance to any boundary per point (negative inside), ``(T,)``.
    """
    p = np.asarray(p_w, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ShapeError(f"p_w must have shape (T, 2), got {p.shape}")
    h_min = np.full(p.shape[0], np.inf)
    d_min = np.full(p.shape[0], np.inf)
    bnd, owner = [], []
    for i, ob in enumerate(obstacles):
        h = ob.h(p)
        h_min = np.minimum(h_min, h)
        if isinstance(ob, HalfPlane):
            d_min = np.minimum(d_min, ob.distance_lower_bound(p))
        elif isinstance(ob, Ellipse):
            bnd.append(ob.boundary(samples))
            owner.append(np.full(samples, i))
    if bnd:
        tree = cKDTree(np.vstack(bnd))
        own = np.concatenate(owner)
        dist, idx = tree.query(p)
        inside = np.array([obstacles[j].h(q) < 0 for j, q in zip(own[idx], p, strict=True)])
        d_min = np.minimum(d_min, np.where(inside, -dist, dist))
    return h_min, d_min


def densify_route(start_w: np.ndarray, waypoints_w: np.ndarray, spacing_m: float | None):
    """Insert goals so consecutive ones are at most ``spacing_m`` apart.

    Inserted goals face along their segment; the course's own waypoints keep their heading.

    Args:
        start_w: Start pose. Shape: ``(3,)``.
        waypoints_w: Goal poses. Shape: ``(W, 3)``.
        spacing_m: Largest gap [m], or None to return the waypoints unchanged.

    Returns:
        Goal poses. Shape: ``(W', 3)``, ``W' >= W``.
    """
    if spacing_m is None:
        return np.asarray(waypoints_w, dtype=float).copy()
    if spacing_m <= 0:
        raise ConfigError(f"spacing_m must be > 0, got {spacing_m}")
    out = []
    prev = np.asarray(start_w, dtype=float)[:2]
    for wp in np.asarray(waypoints_w, dtype=float):
        d = wp[:2] - prev
        dist = float(np.hypot(*d))
        n = int(math.ceil(dist / spacing_m))
        heading = math.atan2(d[1], d[0])
        for j in range(1, n):
            p = prev + d * (j / n)
            out.append([p[0], p[1], heading])
        out.append(wp.tolist())
        prev = wp[:2]
    return np.array(out)


@dataclass
class SimResult:
    """Outcome and traces of one closed-loop run."""

    t: np.ndarray
    """Plant times [s]. Shape: ``(T,)``."""
    z: np.ndarray
    """Plant poses. Shape: ``(T, 3)``."""
    cmd: np.ndarray
    """Commands held at each plant step. Shape: ``(T, 3)``."""
    reached_goal: bool
    """The final waypoint was reached within tolerance."""
    time_s: float
    """Time to the goal (or the time limit) [s]."""
    path_length_m: float
    """Distance travelled [m]."""
    min_h: float
    """Smallest barrier value along the executed path (>= 0 means never inside)."""
    min_clearance_m: float
    """Smallest Euclidean distance to an inflated obstacle along the path [m]."""
    solve_times_s: np.ndarray
    """Wall time of every MPC solve [s]."""
    statuses: list[str]
    """Status of every MPC solve."""
    plan_costs: np.ndarray
    """Cost of every plan."""
    plan_states: list[np.ndarray]
    """Start state of every solve. Each shape ``(3,)``."""
    plans: list[tuple[float, Plan]] = field(default_factory=list)
    """Kept ``(time, plan)`` pairs (every ``keep_plans_every``-th)."""
    velocity_b: np.ndarray | None = None
    """Measured body velocity at each plant step. Shape: ``(T, 3)``."""
    plan_times_s: np.ndarray | None = None
    """Time of every MPC solve [s]. Shape: ``(P,)``."""
    fell: bool = False
    """The plant fell (the run stopped there)."""
    command_period_s: float = 0.1
    """Period of the tracker's command [s] (``1 / rate_hz``)."""

    def smoothness(self) -> CommandSmoothness:
        """:func:`command_smoothness` of the tracker's commands."""
        every = max(1, round(self.command_period_s / float(self.t[1] - self.t[0])))
        return command_smoothness(self.cmd[::every], self.command_period_s)


@dataclass(frozen=True)
class CommandSmoothness:
    """How jerky a command sequence is."""

    yaw_flips_per_10s: float
    """Sign changes of the yaw-rate command per 10 s (commands within +-
    :data:`YAW_DEADBAND_RAD_S` carry no sign)."""
    mean_abs_delta: tuple[float, float, float]
    """Mean ``|cmd_k - cmd_{k-1}|`` per tick for ``(v_par, v_perp, omega)``."""
    duration_s: float
    """Length of the sequence [s]."""


def command_smoothness(cmd_b: np.ndarray, period_s: float,
                       deadband: float = YAW_DEADBAND_RAD_S) -> CommandSmoothness:  # fmt: skip
    """Yaw-rate sign flips and mean command change per tick of a command sequence.

    Args:
        cmd_b: The commands, one per tick. Shape: ``(K, 3)``.
        period_s: Tick period [s].
        deadband: Yaw rates within +- this carry no sign.
    """
    cmd = np.asarray(cmd_b, dtype=float)
    if cmd.ndim != 2 or cmd.shape[1] != 3 or cmd.shape[0] < 2:
        raise ShapeError(f"cmd_b must have shape (K >= 2, 3), got {cmd.shape}")
    if not np.isfinite(cmd).all() or float(np.abs(cmd).max()) > MAX_COMMAND:
        raise RangeError(f"cmd_b must be finite velocities within +-{MAX_COMMAND:g}")
    if not (math.isfinite(float(period_s)) and 1e-6 <= float(period_s) <= 1e6):
        raise RangeError(f"period_s must lie in [1e-6, 1e6] s, got {period_s}")
    if not (math.isfinite(float(deadband)) and float(deadband) >= 0.0):
        raise RangeError(f"deadband must be finite and >= 0, got {deadband}")
    w = cmd[:, 2]
    signs = np.sign(w[np.abs(w) > deadband])
    flips = int(np.count_nonzero(signs[1:] != signs[:-1]))
    duration = cmd.shape[0] * period_s
    delta = np.abs(np.diff(cmd, axis=0)).mean(axis=0)
    return CommandSmoothness(10.0 * flips / duration, tuple(float(d) for d in delta), duration)


def run_closed_loop(
    mpc: NavMPC,
    course: Course,
    plant: PlantConfig | Plant | None = None,
    tracking: TrackingConfig | None = None,
    sim: SimConfig | None = None,
    shadow: NavMPC | None = None,
) -> SimResult:
    """Drive the plant through the course with ``mpc`` and the tracking controller.

    Args:
        mpc: The planner (its obstacles should be ``course.obstacles``).
        course: Start, waypoints and obstacles (metrics use the inflated ones).
        plant: Plant lag and noise.
        tracking: Tracker gains, rates and command limits.
        sim: Run length, tolerances and seed.
        shadow: Optional second planner solved from the same states (e.g. IPOPT, for
            timing and cost comparisons); its plans are not executed. Its results are in
            ``shadow.log`` as ``(state, goal, plan)`` triples.

    Returns:
        The run's traces and metrics.
    """
    trk = tracking or TrackingConfig()
    sim_cfg = sim or SimConfig()
    if plant is None or isinstance(plant, PlantConfig):
        rng = np.random.default_rng(sim_cfg.seed)
        body: Plant = SE2Plant(course.start, plant or PlantConfig(), rng)
    else:
        body = plant
    dt = body.dt_s
    steps_per_cmd = max(1, round(1.0 / (trk.rate_hz * dt)))
    cmds_per_plan = max(1, round(trk.replan_period_s * trk.rate_hz))
    n_steps = int(math.ceil(sim_cfg.max_time_s / dt))
    wp = 0
    route = densify_route(course.start, course.waypoints, sim_cfg.waypoint_spacing_m)
    ts, zs, cs, vs = [], [], [], []
    solve_times, statuses, costs, starts, kept, plan_t = [], [], [], [], [], []
    traj: PlanTrajectory | None = None
    cmd = np.zeros(3)
    tracker = Tracker(trk)
    reached = False
    n_solves = 0
    if shadow is not None:
        shadow.log = []
    for i in range(n_steps):
        t = i * dt
        goal = route[wp]
        if i % (steps_per_cmd * cmds_per_plan) == 0:
            plan = mpc.solve(body.z, goal)
            if shadow is not None:
                shadow.log.append((body.z.copy(), goal.copy(), shadow.solve(body.z, goal), plan))
            solve_times.append(plan.solve_time_s)
            statuses.append(plan.status)
            costs.append(plan.cost)
            starts.append(body.z.copy())
            plan_t.append(t)
            if sim_cfg.keep_plans_every and n_solves % sim_cfg.keep_plans_every == 0:
                kept.append((t, plan))
            n_solves += 1
            traj = PlanTrajectory(plan, t)
        if i % steps_per_cmd == 0:
            cmd = tracker(traj, t, body.z)
        ts.append(t)
        zs.append(body.z.copy())
        cs.append(cmd.copy())
        vs.append(body.velocity_b)
        body.step(cmd)
        if body.fallen:
            break
        d = float(np.hypot(*(body.z[:2] - goal[:2])))
        if wp < len(route) - 1:
            if d < sim_cfg.waypoint_tol_m:
                wp += 1
        elif d < sim_cfg.goal_tol_m and abs(wrap_angle(body.z[2] - goal[2])) < sim_cfg.goal_tol_rad:
            reached = True
            ts.append(t + dt)
            zs.append(body.z.copy())
            cs.append(cmd.copy())
            vs.append(body.velocity_b)
            break
    z = np.array(zs)
    h_min, d_min = clearance(list(course.obstacles), z[:, :2])
    return SimResult(
        t=np.array(ts),
        z=z,
        cmd=np.array(cs),
        reached_goal=reached,
        time_s=float(ts[-1]),
        path_length_m=float(np.sum(np.linalg.norm(np.diff(z[:, :2], axis=0), axis=1))),
        min_h=float(np.min(h_min)),
        min_clearance_m=float(np.min(d_min)),
        solve_times_s=np.array(solve_times),
        statuses=statuses,
        plan_costs=np.array(costs),
        plan_states=starts,
        plans=kept,
        velocity_b=np.array(vs),
        plan_times_s=np.array(plan_t),
        fell=bool(body.fallen),
        command_period_s=1.0 / trk.rate_hz,
    )
