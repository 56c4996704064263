"""``NavMPC``: the receding-horizon CBF-MPC of the paper (Sec. IV-D) with two solvers.

``solver="osqp"`` is the SQP on OSQP (:mod:`planners.osqp_sqp`), ``solver="ipopt"`` the
paper's CasADi + IPOPT transcription (:mod:`planners.ipopt_solver`). Both solve the same
problem (:mod:`planners.problem`); consecutive :meth:`NavMPC.solve` calls warm start from the
previous plan, shifted to the step nearest the new start state.

Plan status values:

* ``"solved"``: converged, all DCBFs met without slack;
* ``"solved_inaccurate"``: the solver stopped at reduced accuracy;
* ``"max_iter"``: the SQP iteration cap (or deadline) was hit before the step tolerance;
* ``"infeasible_recovered"``: the start violates an obstacle (``h(z0) < 0``) or the DCBFs
  needed slack; the plan is the L1-slack recovery plan that moves back to safety;
* ``"failed"``: the solver returned nothing usable; the plan is a stop (zero inputs).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from torchref.exceptions import ConfigError, NonFiniteError, ShapeError

from .obstacles import Ellipse, HalfPlane, Obstacle
from .osqp_sqp import OsqpSqpSettings, OsqpSqpSolver
from .problem import (
    UNUSED_SLOT_C0,
    NavConfig,
    NavProblem,
    check_state,
    obstacle_quadratic,
    rollout,
    wrap_angle,
)

__all__ = ["NavMPC", "Plan", "initial_guess"]

SLACK_TOL = 1e-2
"""A step slack above this (barrier units) marks the plan ``infeasible_recovered``; smaller
slack is the QP's own tolerance (ADMM stops at eps 1e-4 relative), not infeasibility."""


@dataclass(frozen=True)
class Plan:
    """One MPC solution.

    Attributes:
        z: States, ``z[0] == z0``, re-rolled through the nonlinear dynamics. Shape: ``(N + 1, 3)``.
        v: Body-frame inputs ``[v_par, v_perp, omega]``. Shape: ``(N, 3)``.
        status: See the module docstring.
        cost: ``J(z, v)`` plus ``slack_weight * sum(s)`` of the slack the returned plan needs.
        solve_time_s: Wall time of :meth:`NavMPC.solve` (everything, not only the solver) [s].
        dt: Step of the plan [s].
        slack: Per-step DCBF slack the returned plan needs (``>= 0``). Shape: ``(N,)``.
        iterations: SQP iterations (osqp) or IPOPT iterations (ipopt).
        solver: ``"osqp"`` or ``"ipopt"``.
    """

    z: np.ndarray
    v: np.ndarray
    status: str
    cost: float
    solve_time_s: float
    dt: float
    slack: np.ndarray
    iterations: int
    solver: str


def initial_guess(z0: np.ndarray, goal: np.ndarray, config: NavConfig) -> np.ndarray:
    """Inputs of a go-to-goal unicycle rollout, the cold-start guess. Shape: ``(N, 3)``.

    Turning towards the goal first (rather than a straight line in (x, y, theta)) keeps the
    guess feasible under the narrow ``v_perp`` bounds and away from the heading cost's
    stationary point at ``|e| = pi``, where the Gauss-Newton step would not turn at all.
    """
    N, dt = config.horizon, config.dt
    vmin, vmax = np.asarray(config.v_min), np.asarray(config.v_max)
    v = np.zeros((N, 3))
    z = np.asarray(z0, dtype=float).copy()
    for k in range(N):  # sequential feedback rollout, only for cold starts
        d = goal[:2] - z[:2]
        dist = float(np.hypot(*d))
        if dist > 0.5:
            bearing = math.atan2(d[1], d[0])
            err = float(wrap_angle(bearing - z[2]))
            fwd = dist * max(math.cos(err), 0.0) / (4 * dt)
            cmd = np.array([fwd, 0.0, err / (2 * dt)])
        else:
            c, s = math.cos(z[2]), math.sin(z[2])
            body = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]]) / (4 * dt)
            cmd = np.array([body[0], body[1], float(wrap_angle(goal[2] - z[2])) / (2 * dt)])
        # A start exactly facing away gives err = -pi: nudge it so the turn direction is defined.
        if abs(abs(cmd[2]) * 2 * dt - math.pi) < 1e-9:
            cmd[2] -= 1e-3
        v[k] = np.clip(cmd, vmin, vmax)
        z = rollout(z, v[k : k + 1], dt)[1]
    return v


class NavMPC:
    """CBF-MPC for a single integrator with heading (paper Sec. IV-D).

    Args:
        obstacles: Already inflated obstacles (may be empty).
        horizon, dt, q_xy, q_theta, r, alpha, delta, v_min, v_max: See :class:`NavConfig`.
        solver: ``"osqp"`` (SQP on OSQP) or ``"ipopt"`` (CasADi + IPOPT).
        slack_weight: L1 penalty on DCBF slack; ``None`` for hard DCBFs.
        max_obstacles: Obstacle slots per solve; the nearest ones to the guessed path are
            used. ``None`` uses every obstacle (one slot each).
        sqp: Settings of the OSQP SQP.
        ipopt: Settings of the IPOPT solver (:class:`planners.ipopt_solver.IpoptSettings`).

    Example:
        >>> mpc = NavMPC([Ellipse((2.0, 0.1), (0.5, 0.4))], solver="osqp")
        >>> plan = mpc.solve(np.zeros(3), np.array([4.0, 0.0, 0.0]))
        >>> plan.z.shape, plan.v.shape
        ((26, 3), (25, 3))
    """

    def __init__(
        self,
        obstacles: Sequence[Obstacle] = (),
        horizon: int = 25,
        dt: float = 0.4,
        q_xy: float = 1.0,
        q_theta: float = 0.5,
        r: Sequence[float] = (0.1, 0.1, 0.05),
        alpha: float = 0.2,
        delta: float = 0.05,
        v_min: Sequence[float] = (-0.3, -0.2, -0.8),
        v_max: Sequence[float] = (0.8, 0.2, 0.8),
        solver: str = "osqp",
        *,
        slack_weight: float | None = 1e3,
        max_obstacles: int | None = None,
        sqp: OsqpSqpSettings | None = None,
        ipopt=None,
    ) -> None:
        if solver not in ("osqp", "ipopt"):
            raise ConfigError(f"solver must be 'osqp' or 'ipopt', got {solver!r}")
        if max_obstacles is not None and (int(max_obstacles) != max_obstacles or max_obstacles < 1):
            raise ConfigError(f"max_obstacles must be an integer >= 1 or None, got {max_obstacles}")
        self.config = NavConfig(
            horizon=horizon,
            dt=dt,
            q_xy=q_xy,
            q_theta=q_theta,
            r=tuple(r),
            alpha=alpha,
            delta=delta,
            v_min=tuple(v_min),
            v_max=tuple(v_max),
            slack_weight=slack_weight,
        )
        self.solver_name = solver
        self.max_obstacles = max_obstacles
        self._sqp_settings = sqp
        self._ipopt_settings = ipopt
        self._problem: NavProblem | None = None
        self._solver = None
        self.set_obstacles(obstacles)

    # --- obstacles --------------------------------------------------------------------------

    @property
    def obstacles(self) -> list[Obstacle]:
        """The current (inflated) obstacles."""
        return list(self._obstacles)

    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        """Replace the obstacles; the warm start is kept (slots are re-matched)."""
        if isinstance(obstacles, (Ellipse, HalfPlane)):
            obstacles = [obstacles]
        obs = list(obstacles)
        for i, ob in enumerate(obs):
            if not isinstance(ob, (Ellipse, HalfPlane)):
                raise ShapeError(f"obstacles[{i}] must be an Ellipse or HalfPlane, got {ob!r}")
        self._obstacles = obs
        self._M, self._w, self._c0 = obstacle_quadratic(obs)
        ell = [i for i, ob in enumerate(obs) if isinstance(ob, Ellipse)]
        hp = [i for i, ob in enumerate(obs) if isinstance(ob, HalfPlane)]
        self._ell_idx, self._hp_idx = np.asarray(ell, dtype=int), np.asarray(hp, dtype=int)
        self._ell_c = np.array([obs[i].center for i in ell]).reshape(-1, 2)
        self._ell_r = np.array([max(obs[i].semi_axes) for i in ell])
        hp_n = np.array([obs[i].normal for i in hp]).reshape(-1, 2)
        hp_norm = np.linalg.norm(hp_n, axis=1)
        self._hp_n = hp_n / np.maximum(hp_norm, 1e-300)[:, None]
        self._hp_b = np.array([obs[i].offset for i in hp]) / np.maximum(hp_norm, 1e-300)
        # A replaced list invalidates the slot identities, so duals of new slots start at 0.
        self._slot_ids = [-1] * (
            len(obs) if self.max_obstacles is None else min(len(obs), self.max_obstacles)
        )
        slots = len(obs) if self.max_obstacles is None else min(len(obs), self.max_obstacles)
        if self._problem is None or self._problem.num_slots != slots:
            self._problem = NavProblem(self.config, slots)
            self._solver = None
            self.reset()
        # Otherwise the primal warm start stays.

    def reset(self) -> None:
        """Forget the previous plan (the next solve is a cold start, bit-identical to the
        first solve: the solver object, with OSQP's adapted step size, is rebuilt too)."""
        self._solver = None
        self._prev: Plan | None = None
        self._prev_y: np.ndarray | None = None
        self._prev_xd: np.ndarray | None = None
        self._prev_goal: np.ndarray | None = None
        self._slot_ids = [-1] * self._problem.num_slots

    def _get_solver(self):
        if self._solver is None:
            if self.solver_name == "osqp":
                self._solver = OsqpSqpSolver(self._problem, self._sqp_settings)
            else:
                from .ipopt_solver import IpoptSolver

                self._solver = IpoptSolver(self._problem, self._ipopt_settings)
        return self._solver

    def _select(self, path_w: np.ndarray) -> tuple[list[Obstacle | None], np.ndarray]:
        """Fill the slots with the obstacles nearest to ``path_w``; keep slots stable.

        Returns:
            The obstacle per slot (None = unused) and, per slot, the slot the same obstacle
            held in the previous solve (or -1), for re-slotting dual warm starts.
        """
        K = self._problem.num_slots
        obs = self._obstacles
        if len(obs) == K:
            chosen = list(range(K))
        else:
            # Lower bounds on the distance of every obstacle to every path point, vectorised:
            # ellipses |p - c| - max(a, b), half-planes (n^T p - b) / |n|.
            d_ell = (
                np.linalg.norm(path_w[None] - self._ell_c[:, None], axis=-1) - self._ell_r[:, None]
            )
            d_hp = (path_w @ self._hp_n.T - self._hp_b).T
            dist = np.empty(len(obs))
            dist[self._ell_idx] = d_ell.min(axis=1, initial=np.inf)
            dist[self._hp_idx] = d_hp.min(axis=1, initial=np.inf)
            chosen = np.argsort(dist, kind="stable")[:K].tolist()
        old = self._slot_ids
        new = [-1] * K
        slot_map = np.full(K, -1)
        rest = []
        for i in chosen:
            j = old.index(i) if i in old else -1
            if j >= 0 and new[j] == -1:
                new[j] = i
                slot_map[j] = j
            else:
                rest.append(i)
        free = [j for j in range(K) if new[j] == -1]
        for j, i in zip(free, rest, strict=False):
            new[j] = i
        self._slot_ids = new
        return [obs[i] if i >= 0 else None for i in new], slot_map

    def _quad(self, slots: list[Obstacle | None]):
        ids = np.asarray(self._slot_ids, dtype=int)
        used = ids >= 0
        M = np.zeros((len(ids), 2, 2))
        w = np.zeros((len(ids), 2))
        c0 = np.full(len(ids), UNUSED_SLOT_C0)
        M[used], w[used], c0[used] = self._M[ids[used]], self._w[ids[used]], self._c0[ids[used]]
        return M, w, c0

    # --- solve ------------------------------------------------------------------------------

    def solve(self, z0, goal, *, guess: Plan | None = None) -> Plan:
        """Plan from ``z0`` to ``goal``.

        Args:
            z0: Current pose ``[x, y, theta]`` (world frame). Shape: ``(3,)``.
            goal: Goal pose ``[x_g, y_g, theta_g]``. Shape: ``(3,)``.
            guess: Optional plan to start from instead of this object's previous plan
                (primal values only, shifted like a warm start). Lets two solvers start from
                the same point; the next call warm starts from the returned plan as usual.

        Returns:
            The plan; see :class:`Plan`.
        """
        t0 = time.perf_counter()
        z0 = check_state(z0, "z0")
        goal = check_state(goal, "goal")
        cfg, pb = self.config, self._problem
        N = cfg.horizon
        solver = self._get_solver()
        if guess is not None:
            if not isinstance(guess, Plan) or guess.v.shape != (N, 3):
                raise ShapeError(f"guess must be a Plan with v of shape ({N}, 3)")
            if not (np.isfinite(guess.v).all() and np.isfinite(guess.z).all()):
                raise NonFiniteError("guess holds NaN or inf (its v or z)")
            self._prev, self._prev_y, self._prev_xd = guess, None, None
        warm = self._prev is not None
        if warm:
            prev = self._prev
            d = np.hypot(*(prev.z[:, :2] - z0[:2]).T)
            d = d + 0.1 * np.abs(wrap_angle(prev.z[:, 2] - z0[2]))
            shift = int(np.argmin(d[: N + 1]))
            idx = np.minimum(np.arange(N) + shift, N - 1)
            v_guess = prev.v[idx].copy()
            if shift:
                v_guess[N - shift :] = 0.0  # the new tail comes to rest
            # The previous plan is unwrapped around its own start; keep the new one continuous.
            z0_unwrapped = z0.copy()
            z0_unwrapped[2] = prev.z[shift, 2] + wrap_angle(z0[2] - prev.z[shift, 2])
        else:
            shift = 0
            v_guess = initial_guess(z0, goal, cfg)
            z0_unwrapped = z0
        z_guess = rollout(z0_unwrapped, v_guess, cfg.dt)
        slots, slot_map = self._select(z_guess[:, :2])
        quad = self._quad(slots)
        y_guess = xd_guess = None
        if warm and self._prev_y is not None:
            if self.solver_name == "osqp":
                y_guess = solver.shift_duals(self._prev_y, shift, slot_map)
            else:
                y_guess, xd_guess = solver.shift_duals(self._prev_y, self._prev_xd, shift, slot_map)
        # The goal heading is moved next to the unwrapped start so the cost's sin/cos see the
        # same wrapped error while the plan's theta stays continuous.
        goal_u = goal.copy()
        goal_u[2] = z0_unwrapped[2] + wrap_angle(goal[2] - z0_unwrapped[2])
        # Solve in a frame translated to the start: OSQP's tolerances are relative to the
        # magnitudes of A x, and world coordinates tens of metres out would loosen them.
        origin = np.array([z0[0], z0[1], 0.0])
        M, w, c0 = quad
        o = origin[:2]
        quad_l = (M, w + 2.0 * M @ o, np.einsum("i,kij,j->k", o, M, o) + w @ o + c0)
        # A new goal moves the optimum far from the shifted plan: allow the cold iteration cap.
        same_goal = self._prev_goal is not None and np.array_equal(goal, self._prev_goal)
        res = solver.solve(
            z0_unwrapped - origin,
            goal_u - origin,
            quad_l,
            z_guess - origin,
            v_guess,
            y_guess,
            warm and same_goal,
            xd_guess,
        )
        self._prev_goal = goal.copy()
        if res.failed:
            v = np.zeros((N, 3))
            z = rollout(z0_unwrapped, v, cfg.dt)
        else:
            v, z = res.v, res.z + origin
        if res.failed or res.cost is None:
            slack = np.maximum(-np.min(pb.dcbf(z, *quad), axis=1, initial=0.0), 0.0)
            cost = pb.cost(z, v, goal_u, slack)
        else:  # the SQP already evaluated its final plan (translation-invariant)
            slack = res.violation
            cost = res.cost
            if cfg.slack_weight is not None:
                cost += cfg.slack_weight * float(np.sum(slack))
        h0 = np.min(pb.barrier(z0[None, :2], *quad)[0], initial=np.inf)
        if res.failed:
            status = "failed"
        elif h0 < 0.0 or float(np.max(res.s, initial=0.0)) > SLACK_TOL:
            status = "infeasible_recovered"
        elif res.inaccurate:
            status = "solved_inaccurate"
        elif not res.converged:
            status = "max_iter"
        else:
            status = "solved"
        # Report the plan in the caller's heading convention: z[0] == z0 exactly.
        z = z.copy()
        z[:, 2] += z0[2] - z0_unwrapped[2]
        z[0] = z0
        if res.failed:
            self._prev = None
            self._prev_y = self._prev_xd = None
        else:
            self._prev = Plan(z, v, status, cost, 0.0, cfg.dt, slack, res.iterations, "")
            self._prev_y, self._prev_xd = res.y, res.x_dual
        return Plan(
            z=z,
            v=v,
            status=status,
            cost=float(cost),
            solve_time_s=time.perf_counter() - t0,
            dt=cfg.dt,
            slack=slack,
            iterations=res.iterations,
            solver=self.solver_name,
        )
