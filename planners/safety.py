"""Plan safety: exact nonlinear barrier checks, guess repair and always-safe stop plans.

The MPC imposes its DCBFs only at the plan's knots, and the OSQP solver only in linearised
form, so a converged plan can still cut into an obstacle: between two knots, or when the
linearisation point sits where the barrier's gradient vanishes (a guess through an
ellipse's centre gives the QP no direction to leave it). :class:`planners.mpc.NavMPC`
therefore checks every plan with :func:`verify_plan` before it is returned as a go plan:

* :class:`ObstacleSet` evaluates the nonlinear barriers ``h_i`` of all obstacles, at the
  knots and *exactly* along every segment ``p_k -> p_{k+1}`` (the path the tracker follows:
  ``z_MPC(t)`` is linear between knots). Along a segment an ellipse's ``h`` is a convex
  quadratic in the segment parameter and a half-plane's is linear, so the minimum is closed
  form: no sampling resolution to choose.
* :func:`detour_path` and :func:`follow_path` build repair guesses that go around an
  ellipse on either side (tangents to an enlarged copy of it, found in the frame where the
  ellipse is the unit circle: affine maps keep lines, tangency and arcs of the ellipse).
* :func:`clip_goal` moves a far goal to a horizon-reachable intermediate goal, so the
  position cost (and the DCBF multipliers it drives) stays bounded.
* :func:`backoff_inputs` is the short move away from the nearest obstacle used when no
  verified plan exists and the start is inside or near one.

Imports numpy, numba and ``torchref.exceptions`` only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from torchref.exceptions import ConfigError, ShapeError

from .obstacles import Ellipse, HalfPlane, Obstacle
from .problem import NavConfig, rollout, wrap_angle

__all__ = [
    "ObstacleSet",
    "SafetyReport",
    "SafetySettings",
    "backoff_inputs",
    "clip_goal",
    "detour_path",
    "follow_path",
    "segment_safe",
    "verify_plan",
]


def _check_int(name: str, value, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ConfigError(f"{name} must be an integer >= {low}, got {value!r}")


@dataclass(frozen=True)
class SafetySettings:
    """How :class:`planners.mpc.NavMPC` verifies, repairs and replaces its plans."""

    max_repair_solves: int = 3
    """Extra solver runs allowed when the first plan fails verification (>= 0). They come in
    tiers, and the first tier that gives a verified plan ends the repair: a detour guess on
    each side of the first ellipse entered (both solved, the cheaper plan kept); the guess
    brought to rest before its first violation. Both use :func:`segment_safe` ellipses. A
    guess that crosses an ellipse deeply (``guess_repair_level``) starts with the detours
    instead of a first run; the guess itself is then tried last."""
    repair_deadline_s: float | None = None
    """No new repair solve starts once ``solve`` has run this long [s] (None: no limit). An
    IPOPT solve can take up to ``IpoptSettings.max_wall_time_s`` each."""
    guess_repair_level: float | None = -0.5
    """A guess that goes below this ``h`` inside an ellipse (the inner part, ``h = -1`` at the
    centre) is replaced by the detour guesses before any solve (< 0; None: guesses are only
    repaired after a plan fails the check). There the barrier's gradient is too weak to push
    a linearisation out (a guess through the centre gives none) and the side is arbitrary."""
    detour_level: float = 0.5
    """Barrier value ``h`` of the enlarged ellipse the detour guesses run along (> 0); above
    the DCBF's steady state ``delta / alpha`` (0.25 by default) so the guess is feasible."""
    detour_margin_m: float = 0.25
    """The detour guesses go around the ellipse inflated by this much first (>= 0) [m]: the
    level set alone leaves almost no room beside a thin ellipse, and the guess's pure
    pursuit cuts corners by up to its lookahead."""
    clip_goal: bool = True
    """Replace a goal farther than ``goal_reach_m`` by an intermediate goal on the way."""
    goal_reach_m: float | None = None
    """Distance of the intermediate goal [m] (> 0); None: ``N * dt * v_max[0]``, the
    distance the horizon can cover at full forward speed (``-v_min[0]`` if faster)."""
    backoff_level: float | None = None
    """Without a verified plan, a start with some ``h < backoff_level`` backs off instead of
    stopping; None: ``delta / alpha``, the level the DCBFs keep in steady state."""
    backoff_steps: int = 2
    """Plan steps of a back-off before it comes to rest (>= 1; 2 = one re-plan period)."""

    def __post_init__(self) -> None:
        _check_int("max_repair_solves", self.max_repair_solves, 0)
        _check_int("backoff_steps", self.backoff_steps, 1)
        if self.repair_deadline_s is not None and not self.repair_deadline_s > 0.0:
            raise ConfigError(
                f"repair_deadline_s must be > 0 or None, got {self.repair_deadline_s}"
            )
        if self.guess_repair_level is not None and not -1.0 < self.guess_repair_level < 0.0:
            raise ConfigError(
                f"guess_repair_level must lie in (-1, 0) or be None, got {self.guess_repair_level}"
            )
        if not (math.isfinite(self.detour_level) and self.detour_level > 0.0):
            raise ConfigError(f"detour_level must be finite and > 0, got {self.detour_level}")
        if not (math.isfinite(self.detour_margin_m) and self.detour_margin_m >= 0.0):
            raise ConfigError(
                f"detour_margin_m must be finite and >= 0, got {self.detour_margin_m}"
            )
        if self.goal_reach_m is not None and not (0.0 < self.goal_reach_m < math.inf):
            raise ConfigError(
                f"goal_reach_m must be finite and > 0 or None, got {self.goal_reach_m}"
            )
        if self.backoff_level is not None and not math.isfinite(self.backoff_level):
            raise ConfigError(f"backoff_level must be finite or None, got {self.backoff_level}")


@dataclass(frozen=True)
class SafetyReport:
    """Result of :func:`verify_plan`.

    Attributes:
        safe: Every obstacle's ``h`` stays at or above its floor along the whole path.
        min_h: Smallest ``h`` over all obstacles, knots and segments (``inf`` without
            obstacles).
        first_violation: First segment ``k`` (``p_k -> p_{k+1}``) that goes below a floor, or
            None; for a single point, 0 when it violates.
        obstacle: Index (in the obstacle list) of the deepest violation on that segment, or
            None.
        min_h_per_obstacle: Smallest ``h`` of each obstacle along the path. Shape: ``(K,)``.
        floor: The floor each obstacle was checked against. Shape: ``(K,)``.
    """

    safe: bool
    min_h: float
    first_violation: int | None
    obstacle: int | None
    min_h_per_obstacle: np.ndarray
    floor: np.ndarray


class ObstacleSet:
    """Vectorised nonlinear barriers of a fixed list of obstacles.

    Ellipses are evaluated relative to their centres (``(p - c)^T M (p - c) - 1``), not as
    the expanded quadratic form, so far from the origin no precision is lost.

    Args:
        obstacles: Ellipses and half-planes, in the order the results use.
    """

    def __init__(self, obstacles: Sequence[Obstacle]) -> None:
        obs = list(obstacles)
        for i, ob in enumerate(obs):
            if not isinstance(ob, (Ellipse, HalfPlane)):
                raise ShapeError(f"obstacles[{i}] must be an Ellipse or HalfPlane, got {ob!r}")
        self.obstacles = obs
        ell = [i for i, ob in enumerate(obs) if isinstance(ob, Ellipse)]
        hp = [i for i, ob in enumerate(obs) if isinstance(ob, HalfPlane)]
        self._ell = np.array(ell, dtype=np.int64)
        M = np.array([obs[i].shape_matrix for i in ell], dtype=np.float64).reshape(-1, 2, 2)
        # The kernels' arguments, one dtype and layout each (each kernel compiles once).
        self._kernel_args = (
            self._ell,
            np.array([obs[i].center for i in ell], dtype=np.float64).reshape(-1, 2),
            *(np.ascontiguousarray(M[:, r, c]) for r, c in ((0, 0), (0, 1), (1, 1))),
            np.array(hp, dtype=np.int64),
            np.array([obs[i].normal for i in hp], dtype=np.float64).reshape(-1, 2),
            np.array([obs[i].offset for i in hp], dtype=np.float64).reshape(-1),
        )

    def __len__(self) -> int:
        return len(self.obstacles)

    def h(self, p: np.ndarray) -> np.ndarray:
        """Barrier values. Shape: ``(T, 2) -> (T, K)``."""
        out = np.empty((p.shape[0], len(self)))
        _barriers(np.ascontiguousarray(p[:, :2], dtype=float), *self._kernel_args, out)
        return out

    def segment_min(self, p: np.ndarray) -> np.ndarray:
        """Exact minimum of ``h`` on each segment ``p_k -> p_{k+1}``. Shape: ``(T, 2) ->
        (T - 1, K)`` (``(1, K)``, the point's own values, for a single point)."""
        if p.shape[0] < 2:
            return self.h(p)
        out = np.empty((p.shape[0] - 1, len(self)))
        _segment_min(np.ascontiguousarray(p[:, :2], dtype=float), *self._kernel_args, out)
        return out

    def verify(self, p: np.ndarray, floor: np.ndarray | None = None) -> SafetyReport:
        """Check a path against per-obstacle floors.

        Args:
            p: Path points (knots; segments between them are checked exactly). Shape:
                ``(T, 2)``.
            floor: Smallest allowed ``h`` per obstacle (default 0). Shape: ``(K,)``.

        Returns:
            The report.
        """
        K = len(self)
        floor = np.zeros(K) if floor is None else np.ascontiguousarray(floor, dtype=np.float64)
        if floor.shape != (K,):
            raise ShapeError(f"floor must have shape ({K},), got {floor.shape}")
        per = np.full(K, np.inf)
        first, obstacle = _first_violation(
            np.ascontiguousarray(p[:, :2], dtype=np.float64), floor, *self._kernel_args, per
        )
        return SafetyReport(
            safe=first < 0,
            min_h=float(per.min(initial=np.inf)),
            first_violation=None if first < 0 else int(first),
            obstacle=None if first < 0 else int(obstacle),
            min_h_per_obstacle=per,
            floor=floor,
        )

    def entered_ellipses(self, p: np.ndarray, floor: np.ndarray) -> list[int]:
        """Indices of the ellipses the path goes below its floor in, earliest entry first
        (the ones a detour can go around; a half-plane cannot be). Shape: ``(T, 2)``."""
        seg = self.segment_min(p)[:, self._ell] < floor[self._ell][None, :]
        hit = np.flatnonzero(seg.any(axis=0))
        first = np.argmax(seg[:, hit], axis=0)
        return [int(self._ell[j]) for j in hit[np.argsort(first, kind="stable")]]

    def start_floor(self, p0: np.ndarray) -> np.ndarray:
        """Floors for a path from ``p0``: 0, or ``h(p0)`` for an obstacle the start is
        already inside (the path may leave it but never go deeper). Shape: ``(2,) -> (K,)``."""
        return np.minimum(self.h(np.asarray(p0, dtype=float)[None, :2])[0], 0.0)


# numba kernels: the check runs on every re-plan with (T, K) ~ (26, 20), where numpy's
# per-call overhead (a dozen (T, E, 2) temporaries) costs ~0.1 ms and the arithmetic ~1 us.


@njit(cache=True)
def _ellipse_h(x, y, c, m00, m01, m11, j):
    dx, dy = x - c[j, 0], y - c[j, 1]
    return m00[j] * dx * dx + 2.0 * m01[j] * dx * dy + m11[j] * dy * dy - 1.0


@njit(cache=True)
def _barriers(p, ell, c, m00, m01, m11, hp, n, b, out):
    """``out[t, k] = h_k(p_t)`` for ellipses ``ell`` and half-planes ``hp`` (their columns)."""
    for t in range(p.shape[0]):
        x, y = p[t, 0], p[t, 1]
        for j in range(ell.size):
            out[t, ell[j]] = _ellipse_h(x, y, c, m00, m01, m11, j)
        for j in range(hp.size):
            out[t, hp[j]] = n[j, 0] * x + n[j, 1] * y - b[j]


@njit(cache=True)
def _segment_min(p, ell, c, m00, m01, m11, hp, n, b, out):
    """``out[t, k] = min over s in [0, 1] of h_k(p_t + s (p_{t+1} - p_t))``: along a segment
    an ellipse's ``h`` is ``a s^2 + b s + c`` with ``a >= 0``, minimised at the clipped
    vertex; a half-plane's is linear, minimised at an end."""
    for t in range(p.shape[0] - 1):
        x0, y0 = p[t, 0], p[t, 1]
        ex, ey = p[t + 1, 0] - x0, p[t + 1, 1] - y0
        for j in range(ell.size):
            dx, dy = x0 - c[j, 0], y0 - c[j, 1]
            a = m00[j] * ex * ex + 2.0 * m01[j] * ex * ey + m11[j] * ey * ey
            bb = 2.0 * (m00[j] * dx * ex + m01[j] * (dx * ey + dy * ex) + m11[j] * dy * ey)
            s = min(max(-bb / (2.0 * a), 0.0), 1.0) if a > 0.0 else 0.0
            out[t, ell[j]] = _ellipse_h(x0 + s * ex, y0 + s * ey, c, m00, m01, m11, j)
        for j in range(hp.size):
            h0 = n[j, 0] * x0 + n[j, 1] * y0 - b[j]
            h1 = n[j, 0] * p[t + 1, 0] + n[j, 1] * p[t + 1, 1] - b[j]
            out[t, hp[j]] = min(h0, h1)


@njit(cache=True)
def _first_violation(p, floor, ell, c, m00, m01, m11, hp, n, b, per):
    """The exact segment minima of :func:`_segment_min` reduced to what a report needs:
    ``per[k]`` the minimum over the path (in place), and the first segment (``-1``: none)
    with some ``h_k`` below ``floor[k]`` with the obstacle furthest below its floor there."""
    K = per.size
    T = p.shape[0]
    seg = np.empty((max(T - 1, 1), K))
    if T < 2:
        _barriers(p, ell, c, m00, m01, m11, hp, n, b, seg)
    else:
        _segment_min(p, ell, c, m00, m01, m11, hp, n, b, seg)
    first, obstacle = -1, -1
    for t in range(seg.shape[0]):
        worst = 0.0
        for k in range(K):
            h = seg[t, k]
            if h < per[k]:
                per[k] = h
            if first < 0 and h - floor[k] < worst:
                worst = h - floor[k]
                obstacle = k
        if first < 0 and obstacle >= 0:
            first = t
    return first, obstacle


def verify_plan(plan, obstacles: Sequence[Obstacle], *, allow_start_inside: bool = True):
    """Check a plan (or a path) with the nonlinear barriers of ``obstacles``.

    Args:
        plan: A :class:`planners.mpc.Plan`, or its states / points. Shape: ``(T, >= 2)``.
        obstacles: Obstacles to check against (all of them, not only the solver's slots).
        allow_start_inside: For an obstacle the start is inside, only require the path never
            to go deeper than the start; otherwise every ``h`` must stay ``>= 0``.

    Returns:
        A :class:`SafetyReport`.
    """
    z = np.asarray(getattr(plan, "z", plan), dtype=float)
    if z.ndim != 2 or z.shape[1] < 2 or z.shape[0] < 1:
        raise ShapeError(f"plan states must have shape (T, >= 2), got {z.shape}")
    obs = obstacles if isinstance(obstacles, ObstacleSet) else ObstacleSet(obstacles)
    p = z[:, :2]
    floor = obs.start_floor(p[0]) if allow_start_inside else None
    return obs.verify(p, floor)


# --- repair geometry -------------------------------------------------------------------------


def _to_circle(ell: Ellipse, p: np.ndarray) -> np.ndarray:
    """World points to the frame where ``ell`` is the unit circle. Shape: ``(..., 2)``."""
    ca, sa = math.cos(ell.angle), math.sin(ell.angle)
    d = np.asarray(p, dtype=float) - np.asarray(ell.center)
    local = np.stack([ca * d[..., 0] + sa * d[..., 1], -sa * d[..., 0] + ca * d[..., 1]], -1)
    return local / np.asarray(ell.semi_axes)


def _from_circle(ell: Ellipse, q: np.ndarray) -> np.ndarray:
    """Inverse of :func:`_to_circle`. Shape: ``(..., 2)``."""
    ca, sa = math.cos(ell.angle), math.sin(ell.angle)
    local = q * np.asarray(ell.semi_axes)
    world = np.stack(
        [ca * local[..., 0] - sa * local[..., 1], sa * local[..., 0] + ca * local[..., 1]], -1
    )
    return world + np.asarray(ell.center)


def _tangent_angle(q: np.ndarray, rho: float, side: int) -> float:
    """Angle of the tangent point on the circle of radius ``rho`` reached from ``q`` when the
    path then runs around it in direction ``side`` (+1 counter-clockwise); the radial angle
    when ``q`` is inside the circle."""
    r = float(np.hypot(*q))
    beta = math.acos(min(rho / r, 1.0)) if r > 0.0 else 0.0
    return math.atan2(q[1], q[0]) + side * beta


def detour_path(start_w, goal_w, ellipse: Ellipse, side: int, level: float, spacing: float = 0.2):
    """A path around ``ellipse`` on one side: tangent, arc of an enlarged copy, tangent.

    The copy is the level set ``h = level`` (the ellipse scaled by ``sqrt(1 + level)``).

    Args:
        start_w: Start point. Shape: ``(2,)``.
        goal_w: Goal point. Shape: ``(2,)``.
        ellipse: The obstacle to go around.
        side: +1 (counter-clockwise around the ellipse) or -1.
        level: Barrier value of the arc (> 0).
        spacing: Largest arc length between consecutive arc points, measured in the frame
            where the ellipse is the unit circle.

    Returns:
        Points from the start (excluded) to the goal (included). Shape: ``(P, 2)``.
    """
    rho = math.sqrt(1.0 + level)
    q0, qg = _to_circle(ellipse, start_w), _to_circle(ellipse, goal_w)
    a_in = _tangent_angle(q0, rho, side)
    a_out = _tangent_angle(qg, rho, -side)
    sweep = side * ((side * (a_out - a_in)) % (2.0 * math.pi))
    num = max(2, int(math.ceil(abs(sweep) * rho / spacing)) + 1)
    ang = a_in + np.linspace(0.0, sweep, num)
    arc = rho * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    return np.vstack([_from_circle(ellipse, arc), np.asarray(goal_w, dtype=float)[None]])


def _goal_command(z, target, goal, dt: float) -> np.ndarray:
    """One step of the go-to-goal unicycle law (unclipped). Shape: ``(3,)``."""
    d = target - z[:2]
    dist = float(np.hypot(*d))
    if dist > 0.5:
        err = float(wrap_angle(math.atan2(d[1], d[0]) - z[2]))
        cmd = np.array([dist * max(math.cos(err), 0.0) / (4 * dt), 0.0, err / (2 * dt)])
    else:
        c, s = math.cos(z[2]), math.sin(z[2])
        body = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]]) / (4 * dt)
        cmd = np.array([body[0], body[1], float(wrap_angle(goal[2] - z[2])) / (2 * dt)])
    # A start exactly facing away gives err = -pi: nudge it so the turn direction is defined.
    if abs(abs(cmd[2]) * 2 * dt - math.pi) < 1e-9:
        cmd[2] -= 1e-3
    return cmd


def _pursuit_command(z, target, remaining: float, config: NavConfig) -> np.ndarray:
    """Pure pursuit towards an intermediate ``target``: the arc through it, slowed so the
    turn rate fits (turn in place when it lies behind). Shape: ``(3,)``."""
    d = target - z[:2]
    err = float(wrap_angle(math.atan2(d[1], d[0]) - z[2]))
    w_max = min(config.v_max[2], -config.v_min[2])
    if abs(err) > 0.5 * math.pi:
        return np.array([0.0, 0.0, math.copysign(w_max, err)])
    kappa = 2.0 * math.sin(err) / max(float(np.hypot(*d)), 1e-9)
    speed = min(config.v_max[0], remaining / (4 * config.dt))
    if abs(kappa) * speed > w_max:
        speed = w_max / abs(kappa)
    return np.array([speed, 0.0, speed * kappa])


def _advance(path: np.ndarray, s_cum: np.ndarray, p: np.ndarray, seg: int) -> tuple[int, float]:
    """Closest point of ``path`` to ``p`` on segment ``seg`` or later (two segments at most
    ahead, so the progress never jumps across the path): ``(segment, arc length)``."""
    best, best_s, best_seg = np.inf, s_cum[seg], seg
    for j in range(seg, min(seg + 3, len(path) - 1)):
        a, e = path[j], path[j + 1] - path[j]
        t = float(np.clip((p - a) @ e / max(float(e @ e), 1e-18), 0.0, 1.0))
        dist = float(np.hypot(*(a + t * e - p)))
        if dist < best:
            best, best_s, best_seg = dist, s_cum[j] + t * (s_cum[j + 1] - s_cum[j]), j
    return best_seg, best_s


def _point_at(path: np.ndarray, s_cum: np.ndarray, s: float) -> np.ndarray:
    """The point at arc length ``s`` along ``path``. Shape: ``(2,)``."""
    return np.array([np.interp(s, s_cum, path[:, 0]), np.interp(s, s_cum, path[:, 1])])


def follow_path(z0, path_w, goal, config: NavConfig, lookahead: float = 0.5) -> np.ndarray:
    """Inputs of a unicycle rollout that follows ``path_w`` and ends at ``goal``.

    Pure pursuit of the point ``lookahead`` ahead of the closest path point, until that
    point is the goal; then the go-to-goal law of the cold-start guess (turn towards the
    goal first, which keeps the guess feasible under the narrow ``v_perp`` bounds and away
    from the heading cost's stationary point at ``|e| = pi``). With a one-point path this is
    exactly the cold-start guess of :func:`planners.mpc.initial_guess`.

    Args:
        z0: Start pose. Shape: ``(3,)``.
        path_w: Points to pass after the start, the last one the goal's position. Shape:
            ``(P, 2)``.
        goal: Goal pose (its heading is used at the end). Shape: ``(3,)``.
        config: Horizon, step and input bounds.
        lookahead: Pure-pursuit lookahead distance [m].

    Returns:
        Inputs. Shape: ``(N, 3)``.
    """
    N, dt = config.horizon, config.dt
    vmin, vmax = np.asarray(config.v_min), np.asarray(config.v_max)
    z = np.asarray(z0, dtype=float).copy()
    path = np.vstack([z[None, :2], np.asarray(path_w, dtype=float).reshape(-1, 2)])
    s_cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    v = np.zeros((N, 3))
    seg, final = 0, len(path) <= 2
    for k in range(N):  # sequential feedback rollout, only for guesses
        if not final:
            seg, s = _advance(path, s_cum, z[:2], seg)
            final = s + lookahead >= s_cum[-1]
        if final:
            cmd = _goal_command(z, path[-1], goal, dt)
        else:
            target = _point_at(path, s_cum, s + lookahead)
            cmd = _pursuit_command(z, target, s_cum[-1] - s, config)
        v[k] = np.clip(cmd, vmin, vmax)
        z = rollout(z, v[k : k + 1], dt)[1]
    return v


def clip_goal(p0, goal, reach: float, obstacles: ObstacleSet, level: float) -> np.ndarray:
    """An intermediate goal at most ``reach`` away on the line to a far goal, heading kept.

    An intermediate goal inside an ellipse (``h < level``) slides on along the line until it
    is out, but never past the real goal.

    Args:
        p0: Start position. Shape: ``(2,)``.
        goal: Goal pose. Shape: ``(3,)``.
        reach: Largest distance of the intermediate goal [m].
        obstacles: The obstacles.
        level: Barrier value the intermediate goal must reach.

    Returns:
        The goal itself when it is within ``reach``, else the intermediate goal. Shape: ``(3,)``.
    """
    d = goal[:2] - p0
    dist = float(np.hypot(*d))
    if dist <= reach:
        return goal
    u = d / dist
    s = reach
    for ob in obstacles.obstacles:  # each ellipse the point is in pushes it past its far side
        if isinstance(ob, Ellipse):
            s = _exit_along(ob, p0, u, s, level)
    out = goal.copy()
    if s < dist:
        out[:2] = p0 + s * u
    return out


def _exit_along(ell: Ellipse, p0, u, s: float, level: float) -> float:
    """The smallest ``s' >= s`` with ``h(p0 + s' u) >= level`` on the ray (``s`` if it holds)."""
    d0 = np.asarray(p0) - np.asarray(ell.center)
    M = ell.shape_matrix
    a, b, c = float(u @ M @ u), 2.0 * float(d0 @ M @ u), float(d0 @ M @ d0) - 1.0 - level
    if a * s * s + b * s + c >= 0.0:
        return s
    return (-b + math.sqrt(max(b * b - 4.0 * a * c, 0.0))) / (2.0 * a)


def segment_safe(ellipse: Ellipse, step: float) -> Ellipse:
    """The ellipse scaled so that any segment of length ``<= step`` between two points
    outside the scaled one stays outside the original (knot constraints on it then bound the
    segments too).

    In the frame where the original is the unit circle a segment is at most
    ``step / min(a, b)`` long, and one of that length with both ends outside the circle of
    radius ``s`` comes no closer than ``sqrt(s^2 - (step / (2 min(a, b)))^2)`` to the centre;
    that is 1 for the scale used.

    Args:
        ellipse: The obstacle.
        step: Longest plan step [m] (``dt`` times the largest planar speed).

    Returns:
        The scaled ellipse (same centre and angle).
    """
    a, b = ellipse.semi_axes
    scale = math.sqrt(1.0 + (step / (2.0 * min(a, b))) ** 2)
    return Ellipse(ellipse.center, (a * scale, b * scale), ellipse.angle)


def backoff_inputs(z0, obstacles: ObstacleSet, config: NavConfig, steps: int) -> np.ndarray:
    """Inputs that move straight away from the obstacle with the smallest ``h`` at ``z0``.

    The direction is that obstacle's barrier gradient (along it an ellipse's ``h`` only
    grows), in the body frame, scaled to the largest speed the input bounds allow; no turn.

    Args:
        z0: Start pose. Shape: ``(3,)``.
        obstacles: The obstacles (at least one).
        config: Horizon, step and input bounds.
        steps: Steps that move; the rest are zero.

    Returns:
        Inputs. Shape: ``(N, 3)``.
    """
    p0 = np.asarray(z0, dtype=float)[:2]
    i = int(np.argmin(obstacles.h(p0[None])[0]))
    ob = obstacles.obstacles[i]
    g = np.asarray(ob.grad(p0), dtype=float)
    if not np.all(np.isfinite(g)) or float(np.hypot(*g)) == 0.0:
        g = p0 - np.asarray(ob.center)  # the centre of an ellipse: any way out is fine
    if float(np.hypot(*g)) == 0.0:
        g = np.array([math.cos(z0[2]), math.sin(z0[2])])
    c, s = math.cos(z0[2]), math.sin(z0[2])
    body = np.array([c * g[0] + s * g[1], -s * g[0] + c * g[1]])
    vmin, vmax = np.asarray(config.v_min[:2]), np.asarray(config.v_max[:2])
    # The speed available in each axis' direction (none where the bounds exclude it).
    bound = np.maximum(np.where(body > 0.0, vmax, -vmin), 0.0)
    scale = float(np.min(np.where(body != 0.0, bound / np.maximum(np.abs(body), 1e-300), np.inf)))
    v = np.zeros((config.horizon, 3))
    v[: min(steps, config.horizon), :2] = body * scale
    return v
