"""``NavMPC``: the receding-horizon CBF-MPC of the paper (Sec. IV-D) with two solvers.

``solver="osqp"`` is the SQP on OSQP (:mod:`planners.osqp_sqp`), ``solver="ipopt"`` the
paper's CasADi + IPOPT transcription (:mod:`planners.ipopt_solver`). Both solve the same
problem (:mod:`planners.problem`); consecutive :meth:`NavMPC.solve` calls warm start from the
previous plan, shifted to the step nearest the new start state.

Safety (:mod:`planners.safety`): every plan is checked with the nonlinear barriers of *all*
obstacles, at every knot and exactly along every segment between knots, before it is
returned as a go plan. A guess through the inner part of an ellipse (where the barrier has
almost no gradient) is replaced before the solve by detour guesses around it on both sides;
a plan that fails the check is repaired (the detour guesses, then the guess brought to rest
before the obstacle; the cheapest verified plan is kept, see
:class:`planners.safety.SafetySettings`). When nothing verifies, a stop plan is returned. A
goal farther than the horizon can reach is replaced by an intermediate goal on the way
(heading kept).

Go statuses (:data:`GO_STATUSES`; the plan passed the check):

* ``"solved"``: converged, all DCBFs met without slack;
* ``"solved_inaccurate"``: the solver stopped at reduced accuracy;
* ``"max_iter"``: the SQP iteration cap (or deadline) was hit before its convergence test;
* ``"infeasible_recovered"``: the start violates an obstacle (``h(z0) < 0``) or the DCBFs
  needed slack; the plan is the L1-slack recovery plan. It never goes deeper into an
  obstacle the start is inside, nor into any other.

Stop statuses (:data:`STOP_STATUSES`; no verified plan exists, the solver failed, or every
plan it found enters an obstacle):

* ``"stop"``: zero inputs; ``z`` repeats ``z0``;
* ``"backoff"``: the start is inside an obstacle or closer than the DCBF steady state
  (``h < delta / alpha``, :attr:`SafetySettings.backoff_level`): the first
  ``backoff_steps`` inputs move straight away from the obstacle with the smallest ``h``
  (also verified), then zero.

A stop plan is a valid :class:`Plan` (``z`` the rollout of the finite ``v`` from ``z0``), so
the tracker follows it unchanged. (The former ``"failed"`` status is now ``"stop"``.)
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from torchref.exceptions import ConfigError, NonFiniteError, ShapeError

from .obstacles import Ellipse, HalfPlane, Obstacle
from .osqp_sqp import OsqpSqpSettings
from .problem import (
    UNUSED_SLOT_C0,
    NavConfig,
    NavProblem,
    check_state,
    obstacle_quadratic,
    rollout,
    wrap_angle,
)
from .safety import (
    ObstacleSet,
    SafetyReport,
    SafetySettings,
    backoff_inputs,
    clip_goal,
    detour_path,
    follow_path,
    segment_safe,
)
from .solvers import PlanSolver, make_plan_solver, plan_solver_names, settings_type

__all__ = ["GO_STATUSES", "STOP_STATUSES", "NavMPC", "Plan", "initial_guess"]

GO_STATUSES = ("solved", "solved_inaccurate", "max_iter", "infeasible_recovered")
"""Statuses of a plan that passed the nonlinear safety check (see the module docstring)."""
STOP_STATUSES = ("stop", "backoff")
"""Statuses of a stop plan: no verified plan was found (see the module docstring)."""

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
        safety: The nonlinear barrier check of the returned plan against all obstacles.
        repairs: Solver runs after the first one (0 on the normal path).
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
    safety: SafetyReport | None = None
    repairs: int = 0


def initial_guess(z0: np.ndarray, goal: np.ndarray, config: NavConfig) -> np.ndarray:
    """Inputs of a go-to-goal unicycle rollout, the cold-start guess. Shape: ``(N, 3)``.

    Turning towards the goal first (rather than a straight line in (x, y, theta)) keeps the
    guess feasible under the narrow ``v_perp`` bounds and away from the heading cost's
    stationary point at ``|e| = pi``, where the Gauss-Newton step would not turn at all.
    """
    goal = np.asarray(goal, dtype=float)
    return follow_path(z0, goal[None, :2], goal, config)


@dataclass
class _Attempt:
    """One solver run turned into a candidate plan (caller's heading convention)."""

    z: np.ndarray
    v: np.ndarray
    status: str
    cost: float
    slack: np.ndarray
    iterations: int
    y: np.ndarray | None
    x_dual: np.ndarray | None
    report: SafetyReport
    slot_ids: list[int]


class NavMPC:
    """CBF-MPC for a single integrator with heading (paper Sec. IV-D).

    Args:
        obstacles: Already inflated obstacles (may be empty).
        horizon, dt, q_xy, q_theta, r, alpha, delta, v_min, v_max, r_consistency: See
            :class:`NavConfig` (``r_consistency`` weighs each input's change from the previous
            plan shifted to the new start; zero, the paper's cost, by default).
        solver: A registered solver (:mod:`planners.solvers`): ``"osqp"`` (the SQP; its QP
            step set by :attr:`OsqpSqpSettings.qp_backend`) or ``"ipopt"`` (CasADi + IPOPT).
        slack_weight: L1 penalty on DCBF slack; ``None`` for hard DCBFs.
        max_obstacles: Obstacle slots per solve; the nearest ones to the guessed path are
            used. ``None`` uses every obstacle (one slot each).
        sqp: Settings of the OSQP SQP.
        ipopt: Settings of the IPOPT solver (:class:`planners.ipopt_solver.IpoptSettings`).
        safety: Verification, repair, far-goal and stop settings
            (:class:`planners.safety.SafetySettings`).
        solver_settings: Settings of the chosen solver, of its registered type (else the
            one of ``sqp`` / ``ipopt`` of that type, else its defaults).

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
        safety: SafetySettings | None = None,
        r_consistency: Sequence[float] = (0.0, 0.0, 0.0),
        solver_settings=None,
    ) -> None:
        if solver not in plan_solver_names():
            names = sorted(plan_solver_names())
            raise ConfigError(f"solver must be one of {names}, got {solver!r}")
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
            r_consistency=tuple(r_consistency),
        )
        self.solver_name = solver
        self.max_obstacles = max_obstacles
        self._solver_settings = _pick_settings(solver, solver_settings, sqp, ipopt)
        self.safety = safety or SafetySettings()
        self._problem: NavProblem | None = None
        self._solver = None
        self.set_obstacles(obstacles)

    # --- obstacles --------------------------------------------------------------------------

    @property
    def obstacles(self) -> list[Obstacle]:
        """The current (inflated) obstacles."""
        return list(self._obstacles)

    @property
    def has_warm_start(self) -> bool:
        """Whether the next solve starts from the previous plan (False after :meth:`reset`, a
        stop or a failed solve)."""
        return self._prev is not None

    @property
    def slot_ids(self) -> list[int]:
        """The index in :attr:`obstacles` of the obstacle each constraint slot held in the last
        solve (-1: unused); a slot keeps its obstacle while it stays among the nearest, so its
        duals warm-start the next solve."""
        return list(self._slot_ids)

    def distance_bounds(self, path_w: np.ndarray) -> np.ndarray:
        """Lower bounds on the distance of every obstacle to a path, the slots' ranking:
        ellipses ``min_t |p_t - c| - max(a, b)``, half-planes ``min_t (n^T p_t - b) / |n|``.

        Args:
            path_w: Planar path. Shape: (T, 2).

        Returns:
            Shape: (len(obstacles),).
        """
        path_w = np.ascontiguousarray(path_w, dtype=np.float64)
        if path_w.ndim != 2 or path_w.shape[1] != 2:
            raise ShapeError(f"path_w must have shape (T, 2), got {path_w.shape}")
        dist = np.empty(len(self._obstacles))
        _distance_bounds(path_w, self._ell_c, self._ell_r, self._ell_idx, self._hp_n,
                         self._hp_b, self._hp_idx, dist)  # fmt: skip
        return dist

    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        """Replace the obstacles; the warm start is kept (slots are re-matched)."""
        if isinstance(obstacles, (Ellipse, HalfPlane)):
            obstacles = [obstacles]
        obs = list(obstacles)
        for i, ob in enumerate(obs):
            if not isinstance(ob, (Ellipse, HalfPlane)):
                raise ShapeError(f"obstacles[{i}] must be an Ellipse or HalfPlane, got {ob!r}")
        self._obstacles = obs
        self._obs = ObstacleSet(obs)
        self._M, self._w, self._c0 = obstacle_quadratic(obs)
        # Repairs solve with ellipses scaled so that knot constraints also bound the segments
        # (thin obstacles can otherwise sit between two knots).
        cfg = self.config
        step = cfg.dt * float(
            np.hypot(max(-cfg.v_min[0], cfg.v_max[0]), max(-cfg.v_min[1], cfg.v_max[1]))
        )
        tight = [segment_safe(ob, step) if isinstance(ob, Ellipse) else ob for ob in obs]
        self._tight = obstacle_quadratic(tight)
        ell = [i for i, ob in enumerate(obs) if isinstance(ob, Ellipse)]
        hp = [i for i, ob in enumerate(obs) if isinstance(ob, HalfPlane)]
        self._ell_idx, self._hp_idx = np.asarray(ell, dtype=int), np.asarray(hp, dtype=int)
        self._ell_c = np.array([obs[i].center for i in ell], dtype=np.float64).reshape(-1, 2)
        self._ell_r = np.array([max(obs[i].semi_axes) for i in ell], dtype=np.float64)
        hp_n = np.array([obs[i].normal for i in hp]).reshape(-1, 2)
        hp_norm = np.linalg.norm(hp_n, axis=1)
        self._hp_n = hp_n / np.maximum(hp_norm, 1e-300)[:, None]
        self._hp_b = np.array([obs[i].offset for i in hp], dtype=np.float64).reshape(-1) / (
            np.maximum(hp_norm, 1e-300)
        )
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
        first solve: the OSQP solver, with its adapted step size, is rebuilt too; IPOPT's
        CasADi functions keep no state between calls and are kept, their build is slow)."""
        if self._solver is not None:
            self._solver.reset()
        self._prev: Plan | None = None
        self._v_ref: np.ndarray | None = None
        self._prev_y: np.ndarray | None = None
        self._prev_xd: np.ndarray | None = None
        self._prev_goal: np.ndarray | None = None
        self._slot_ids = [-1] * self._problem.num_slots

    def _get_solver(self) -> PlanSolver:
        if self._solver is None:
            self._solver = make_plan_solver(self.solver_name, self._problem, self._solver_settings)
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
            chosen = np.argsort(self.distance_bounds(path_w), kind="stable")[:K].tolist()
        old = self._slot_ids
        if sorted(chosen) == sorted(i for i in old if i >= 0) and len(chosen) == K:
            # The same obstacles as before (the common case): every slot keeps its obstacle.
            return [obs[i] for i in old], np.arange(K)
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

    def _quad(self, tight: bool = False):
        """Quadratic forms of the current slots (of the scaled ellipses when ``tight``)."""
        Ms, ws, cs = self._tight if tight else (self._M, self._w, self._c0)
        ids = np.asarray(self._slot_ids, dtype=int)
        used = ids >= 0
        M = np.zeros((len(ids), 2, 2))
        w = np.zeros((len(ids), 2))
        c0 = np.full(len(ids), UNUSED_SLOT_C0)
        M[used], w[used], c0[used] = Ms[ids[used]], ws[ids[used]], cs[ids[used]]
        return M, w, c0

    # --- solve ------------------------------------------------------------------------------

    def solve(self, z0, goal, *, guess: Plan | None = None) -> Plan:
        """Plan from ``z0`` to ``goal``; the returned plan is verified or a stop plan.

        Args:
            z0: Current pose ``[x, y, theta]`` (world frame). Shape: ``(3,)``.
            goal: Goal pose ``[x_g, y_g, theta_g]``. Shape: ``(3,)``. One farther than
                :attr:`SafetySettings.goal_reach_m` is planned to via an intermediate goal
                (``cost`` then refers to that goal).
            guess: Optional plan to start from instead of this object's previous plan
                (primal values only, shifted like a warm start). Lets two solvers start from
                the same point; the next call warm starts from the returned plan as usual.

        Returns:
            The plan; see :class:`Plan` and the module docstring for its status.
        """
        t0 = time.perf_counter()
        z0 = check_state(z0, "z0")
        goal = check_state(goal, "goal")
        self._get_solver()
        if guess is not None:
            self._take_guess(guess)
        warm = self._prev is not None
        shift, v_guess, z0u = self._shifted_guess(z0)
        # The consistency term's reference: what the previous plan would do from here.
        self._v_ref = None if v_guess is None else v_guess.copy()
        goal_u = self._planning_goal(z0, z0u, goal)
        if v_guess is None:
            v_guess = initial_guess(z0, goal_u, self.config)
        # A new goal moves the optimum far from the shifted plan: allow the cold iteration cap.
        rti = warm and self._prev_goal is not None and bool((goal == self._prev_goal).all())
        ctx = (z0, z0u, goal_u, list(self._slot_ids))
        shift_d = shift if warm else None
        first, runs = None, 0
        # A real-time iteration's shifted plan was verified from a nearby state: it is only
        # checked after the solve, like every plan (this keeps the normal path cheap).
        if rti or not self._crosses_deep(ctx, v_guess):
            first, runs = self._attempt(ctx, v_guess, shift_d, rti), 1
        chosen = first
        if first is None or not first.report.safe:
            candidates, more = self._repair(ctx, first, v_guess, shift_d, rti, t0)
            chosen = min(candidates, key=lambda a: a.cost) if candidates else None
            runs += more
        self._prev_goal = goal.copy()
        if chosen is None:
            chosen = self._stop(z0, goal_u, ctx[3])
        self._keep(chosen)
        return Plan(
            z=chosen.z,
            v=chosen.v,
            status=chosen.status,
            cost=float(chosen.cost),
            solve_time_s=time.perf_counter() - t0,
            dt=self.config.dt,
            slack=chosen.slack,
            iterations=chosen.iterations,
            solver=self.solver_name,
            safety=chosen.report,
            repairs=max(runs - 1, 0),
        )

    def _take_guess(self, guess: Plan) -> None:
        N = self.config.horizon
        if not isinstance(guess, Plan) or guess.v.shape != (N, 3):
            raise ShapeError(f"guess must be a Plan with v of shape ({N}, 3)")
        if not (np.isfinite(guess.v).all() and np.isfinite(guess.z).all()):
            raise NonFiniteError("guess holds NaN or inf (its v or z)")
        self._prev, self._prev_y, self._prev_xd = guess, None, None

    def _shifted_guess(self, z0: np.ndarray):
        """``(shift, v_guess (N, 3), z0 unwrapped next to the guess's headings)``; the
        guess is None without a previous plan (a cold start)."""
        N = self.config.horizon
        prev = self._prev
        if prev is None:
            return 0, None, z0
        shift = _nearest_knot(prev.z, z0)
        v_guess = np.zeros((N, 3))
        v_guess[: N - shift] = prev.v[shift:]  # the new tail comes to rest
        # The previous plan is unwrapped around its own start; keep the new one continuous.
        z0u = z0.copy()
        z0u[2] = prev.z[shift, 2] + wrap_angle(z0[2] - prev.z[shift, 2])
        return shift, v_guess, z0u

    def _planning_goal(self, z0: np.ndarray, z0u: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The goal the OCP uses: an intermediate goal for a far one, heading unwrapped."""
        st, cfg = self.safety, self.config
        if st.clip_goal:
            # At full speed in the faster of the two longitudinal directions.
            speed = max(cfg.v_max[0], -cfg.v_min[0])
            reach = st.goal_reach_m or cfg.horizon * cfg.dt * speed
            goal = clip_goal(z0[:2], goal, reach, self._obs, st.detour_level)
        # The goal heading is moved next to the unwrapped start so the cost's sin/cos see the
        # same wrapped error while the plan's theta stays continuous.
        goal_u = goal.copy()
        goal_u[2] = z0u[2] + wrap_angle(goal[2] - z0u[2])
        return goal_u

    def _attempt(
        self, ctx, v_guess: np.ndarray, shift: int | None, rti: bool, tight: bool = False
    ) -> _Attempt | None:
        """One solver run from ``v_guess`` (duals shifted by ``shift``, None: no duals; with
        the scaled ellipses when ``tight``), verified against all obstacles; None when the
        solver returned nothing usable."""
        z0, z0u, goal_u, base_ids = ctx
        cfg, pb = self.config, self._problem
        self._slot_ids = list(base_ids)  # each attempt re-slots from the previous solve's slots
        z_guess = rollout(z0u, v_guess, cfg.dt)
        slot_map = self._select(z_guess[:, :2])[1]
        quad = self._quad(tight)
        y_guess = xd_guess = None
        if shift is not None and self._prev_y is not None:
            y_guess, xd_guess = self._solver.shift_multipliers(
                self._prev_y, self._prev_xd, shift, slot_map
            )
        # Solve in a frame translated to the start: OSQP's tolerances are relative to the
        # magnitudes of A x, and world coordinates tens of metres out would loosen them.
        origin = np.array([z0[0], z0[1], 0.0])
        M, w, c0 = quad
        o = origin[:2]
        quad_l = (M, *_translated(M, w, c0, float(o[0]), float(o[1])))
        res = self._solver.solve(
            z0u - origin, goal_u - origin, quad_l, z_guess - origin, v_guess, y_guess, rti,
            xd_guess, v_ref=self._v_ref,
        )  # fmt: skip
        if res.failed:
            return None
        v, z = res.v, res.z + origin
        if res.cost is None:
            slack = np.maximum(-np.min(pb.dcbf(z, *quad), axis=1, initial=0.0), 0.0)
            cost = pb.cost(z, v, goal_u, slack, v_ref=self._v_ref)
        else:  # the SQP already evaluated its final plan (translation-invariant)
            slack = res.violation
            cost = res.cost
            if cfg.slack_weight is not None:
                cost += cfg.slack_weight * float(slack.sum())
        # The start's barriers: the slots' (for the status) and every obstacle's floor.
        h_start = self._obs.h(z0[None, :2])[0]
        ids = [i for i in self._slot_ids if i >= 0]
        h0 = float(h_start[ids].min()) if ids else np.inf
        if h0 < 0.0 or float(res.s.max(initial=0.0)) > SLACK_TOL:
            status = "infeasible_recovered"
        elif res.inaccurate:
            status = "solved_inaccurate"
        elif not res.converged:
            status = "max_iter"
        else:
            status = "solved"
        # Report the plan in the caller's heading convention: z[0] == z0 exactly (z is
        # already a new array: res.z + origin).
        z[:, 2] += z0[2] - z0u[2]
        z[0] = z0
        report = self._obs.verify(z[:, :2], np.minimum(h_start, 0.0))
        return _Attempt(
            z, v, status, float(cost), slack, res.iterations, res.y, res.x_dual, report,
            list(self._slot_ids),
        )  # fmt: skip

    def _crosses_deep(self, ctx, v_guess: np.ndarray) -> bool:
        """Whether the guess runs through the inner part of an ellipse (below
        :attr:`SafetySettings.guess_repair_level`), where the barrier's gradient is too weak
        to push a linearisation out and the side to pass on is arbitrary."""
        level = self.safety.guess_repair_level
        if level is None or not len(self._obs):
            return False
        z0, z0u, _, _ = ctx
        floor = np.minimum(self._obs.start_floor(z0[:2]), level)
        return bool(self._obs.entered_ellipses(rollout(z0u, v_guess, self.config.dt)[:, :2], floor))

    def _repair(self, ctx, first, v_guess, shift, rti, t0) -> tuple[list[_Attempt], int]:
        """Further solver runs after an unverified or failed first one, or instead of it
        when the guess crosses an ellipse deeply (``first`` is None; the guess itself is then
        tried last).

        Two tiers: the detours around the first ellipse entered (both sides solved, so the
        cheaper way round wins; a longer re-solve of the failed plan's own guess was tried
        first once and kept its basin: a route weaving between two ellipses, 0.7 m longer
        in the MuJoCo short course), then the guess brought to rest before the obstacle. The
        first tier that gives a verified plan ends the repair.

        Returns:
            The verified candidates and the number of runs made.
        """
        st = self.safety
        _, z0u, goal_u, _ = ctx
        # Repairs solve with the segment-safe ellipses: their knot constraints keep the segments
        # out of the real ones (measured: a thin ellipse next to the start otherwise ends 15 of
        # 500 such scenes in a stop, with them 2).
        detours = [follow_path(z0u, path, goal_u, self.config)
                   for path in self._detours(ctx, first, v_guess)]  # fmt: skip
        tiers = [[lambda v=v: self._attempt(ctx, v, None, False, True) for v in detours]]
        last = []
        v_t = self._truncated(ctx, first, v_guess)
        if v_t is not None:
            last.append(lambda: self._attempt(ctx, v_t, None, False, True))
        if first is None:
            last.append(lambda: self._attempt(ctx, v_guess, shift, rti))
        tiers.append(last)
        # Without a first run the first repair takes its place: one run always happens.
        budget = st.max_repair_solves + (first is None)
        found, runs = [], 0
        for tier in tiers:
            for attempt in tier:
                late = st.repair_deadline_s is not None and (
                    time.perf_counter() - t0 > st.repair_deadline_s
                )
                if runs >= budget or (late and (runs or first is not None)):
                    return found, runs
                runs += 1
                cand = attempt()
                if cand is not None and cand.report.safe:
                    found.append(cand)
            if found:
                break
        return found, runs

    def _detours(self, ctx, first, v_guess) -> list[np.ndarray]:
        """Detour paths around the first ellipse the plan (or else the guess) enters, shorter
        side first; empty when neither enters an ellipse."""
        z0, z0u, goal_u, _ = ctx
        floor = self._obs.start_floor(z0[:2])
        hit = [] if first is None else self._obs.entered_ellipses(first.z[:, :2], floor)
        if not hit:
            z_guess = rollout(z0u, v_guess, self.config.dt)
            hit = self._obs.entered_ellipses(z_guess[:, :2], floor)
        if not hit:
            return []
        ell = self._obstacles[hit[0]].inflate(self.safety.detour_margin_m)
        paths = [detour_path(z0[:2], goal_u[:2], ell, side, self.safety.detour_level)
                 for side in (1, -1)]  # fmt: skip
        length = [float(np.sum(np.hypot(*np.diff(np.vstack([z0[:2], p]), axis=0).T)))
                  for p in paths]  # fmt: skip
        return [paths[i] for i in np.argsort(length, kind="stable")]

    def _truncated(self, ctx, first, v_guess) -> np.ndarray | None:
        """The guess (or failed plan) brought to rest before it first goes below its floor:
        a start for the local optimum that waits in front of an obstacle; None if it is
        safe or violates from the first step."""
        z0, z0u, _, _ = ctx
        floor = self._obs.start_floor(z0[:2])
        for v in ([first.v] if first is not None else []) + [v_guess]:
            report = self._obs.verify(rollout(z0u, v, self.config.dt)[:, :2], floor)
            if not report.safe and report.first_violation > 0:
                out = v.copy()
                out[report.first_violation - 1 :] = 0.0
                return out
        return None

    def _stop(self, z0: np.ndarray, goal_u: np.ndarray, base_ids: list[int]) -> _Attempt:
        """The stop plan: a verified back-off when near or inside an obstacle, else rest."""
        cfg, st, obs = self.config, self.safety, self._obs
        level = st.backoff_level if st.backoff_level is not None else cfg.delta / cfg.alpha
        floor = obs.start_floor(z0[:2])
        status, v = "stop", np.zeros((cfg.horizon, 3))
        if len(obs) and float(np.min(obs.h(z0[None, :2])[0])) < level:
            v_b = backoff_inputs(z0, obs, cfg, st.backoff_steps)
            report = obs.verify(rollout(z0, v_b, cfg.dt)[:, :2], floor)
            if report.safe and np.any(v_b != 0.0):
                status, v = "backoff", v_b
        z = rollout(z0, v, cfg.dt)
        report = obs.verify(z[:, :2], floor)
        slack = np.zeros(cfg.horizon)
        if len(obs):
            h = obs.h(z[:, :2])
            g = h[1:] - (1.0 - cfg.alpha) * h[:-1] - cfg.delta
            slack = np.maximum(-np.min(g, axis=1, initial=0.0), 0.0)
        cost = self._problem.cost(z, v, goal_u, slack, v_ref=self._v_ref)
        return _Attempt(z, v, status, cost, slack, 0, None, None, report, [-1] * len(base_ids))

    def _keep(self, chosen: _Attempt) -> None:
        """Make ``chosen`` the warm start of the next solve (none after a stop plan)."""
        self._slot_ids = list(chosen.slot_ids)
        if chosen.status in STOP_STATUSES:
            self._prev = None
            self._prev_y = self._prev_xd = None
            return
        cfg = self.config
        self._prev = Plan(chosen.z, chosen.v, chosen.status, chosen.cost, 0.0, cfg.dt,
                          chosen.slack, chosen.iterations, "")  # fmt: skip
        self._prev_y, self._prev_xd = chosen.y, chosen.x_dual


@njit(cache=True)
def _nearest_knot(z_prev, z0):
    """Index of the previous plan's knot nearest to ``z0``: distance plus 0.1 per radian of
    wrapped heading error (a loop: the numpy form cost ~30 us per re-plan)."""
    best, shift = np.inf, 0
    for k in range(z_prev.shape[0]):
        dx, dy = z_prev[k, 0] - z0[0], z_prev[k, 1] - z0[1]
        dth = (z_prev[k, 2] - z0[2] + np.pi) % (2.0 * np.pi) - np.pi
        d = math.sqrt(dx * dx + dy * dy) + 0.1 * abs(dth)
        if d < best:
            best, shift = d, k
    return shift


@njit(cache=True)
def _translated(M, w, c0, ox, oy):
    """``(w', c0')`` of the quadratic forms in a frame moved by ``o``: ``h(p + o) =
    p^T M p + (w + 2 M o)^T p + (o^T M o + w^T o + c0)``. Shapes ``(K, 2, 2), (K, 2), (K,)``."""
    K = c0.size
    w2 = np.empty((K, 2))
    c2 = np.empty(K)
    for i in range(K):
        mx = M[i, 0, 0] * ox + M[i, 0, 1] * oy
        my = M[i, 1, 0] * ox + M[i, 1, 1] * oy
        w2[i, 0] = w[i, 0] + 2.0 * mx
        w2[i, 1] = w[i, 1] + 2.0 * my
        c2[i] = ox * mx + oy * my + w[i, 0] * ox + w[i, 1] * oy + c0[i]
    return w2, c2


@njit(cache=True)
def _distance_bounds(path, ell_c, ell_r, ell_idx, hp_n, hp_b, hp_idx, out):
    """Lower bounds on each obstacle's distance to the path's points, into ``out``: ellipses
    ``|p - c| - max(a, b)``, half-planes ``n^T p - b`` (unit ``n``)."""
    for j in range(ell_idx.size):
        best = np.inf
        for t in range(path.shape[0]):
            d = math.hypot(path[t, 0] - ell_c[j, 0], path[t, 1] - ell_c[j, 1]) - ell_r[j]
            best = min(best, d)
        out[ell_idx[j]] = best
    for j in range(hp_idx.size):
        best = np.inf
        for t in range(path.shape[0]):
            best = min(best, hp_n[j, 0] * path[t, 0] + hp_n[j, 1] * path[t, 1] - hp_b[j])
        out[hp_idx[j]] = best


def _pick_settings(name: str, settings, sqp, ipopt):
    """The settings for solver ``name``: ``settings``, else whichever of the per-solver
    keywords has its type (``sqp=`` / ``ipopt=`` predate the registry), else None."""
    if settings is not None:
        return settings
    kind = settings_type(name)
    return next((s for s in (sqp, ipopt) if kind is not None and isinstance(s, kind)), None)
