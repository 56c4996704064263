"""The navigation optimal control problem (paper Sec. IV-D), built separately from its solvers.

State ``z = [x, y, theta]`` (world frame), input ``v = [v_par, v_perp, omega]`` (body frame),
explicit Euler at ``dt``::

    z_{k+1} = z_k + dt * [R(theta_k) [v_par, v_perp]; omega]

Cost (every stage and the terminal state)::

    c(z) = q_xy |p - p_g|^2 + q_theta (sin^2 e + (1 - cos e)^2),   e = theta - theta_g
    J = c(z_N) + sum_k c(z_k) + v_k^T R v_k + (v_k - v_ref_k)^T R_c (v_k - v_ref_k)

``v_ref`` is the previous plan's inputs shifted to the new start (zero for a cold solve) and
``R_c = diag(r_consistency)`` (zero by default: the paper's cost). Re-planning from a moved
state otherwise changes the first inputs -- the ones executed -- from one plan to the next
even where the plans agree on the route, and the tracker sends that jitter to the robot.

Discrete-time CBFs for every obstacle slot ``i`` and step ``k = 0..N-1``, each step with one
non-negative slack ``s_k`` shared by its obstacles (an exact L1 penalty ``rho * s_k``; with
``slack_weight=None`` the slacks are fixed to 0 and the constraints are hard)::

    g_ik = h_i(p_{k+1}) - (1 - alpha) h_i(p_k) + s_k >= delta

Every obstacle is stored as a quadratic form ``h(p) = p^T M p + w^T p + c0`` (ellipses have
``M != 0``, half-planes ``M = 0``, an unused slot ``M = 0, w = 0, c0 = 1e3`` which is always
satisfied), so one sparsity pattern serves any mix of obstacles.

The SQP's quadratic program over ``x = [z_0..z_N, v_0..v_{N-1}, s_0..s_{N-1}]`` is
``min 1/2 x^T P x + q^T x  s.t.  l <= A x <= u`` with

* ``P`` constant: the position cost is quadratic and the heading cost uses the Gauss-Newton
  Hessian of the residuals ``(sin e, 1 - cos e)``, which is ``2 q_theta`` for every ``e``
  (the exact Hessian ``2 q_theta cos e`` is indefinite past 90 degrees);
* ``A`` with a fixed sparsity pattern, built explicitly (values can be exactly zero, e.g. the
  heading coupling at zero speed, and scipy would drop them), so OSQP can update its values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from torchref.exceptions import ConfigError, NonFiniteError, ShapeError

from .obstacles import Ellipse, HalfPlane, Obstacle

__all__ = [
    "UNUSED_SLOT_C0",
    "NavConfig",
    "NavProblem",
    "QPData",
    "dynamics",
    "obstacle_quadratic",
    "rollout",
    "wrap_angle",
]

UNUSED_SLOT_C0 = 1e3
"""Constant barrier value of an unused obstacle slot (its DCBF is always satisfied)."""


def wrap_angle(a):
    """Wrap angles to ``[-pi, pi)``. Shape: any."""
    return (np.asarray(a, dtype=float) + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class NavConfig:
    """Parameters of the navigation OCP (defaults: the paper's, Sec. IV-D and V-B)."""

    horizon: int = 25
    """Number of steps N (>= 1)."""
    dt: float = 0.4
    """Discretisation step [s] (> 0)."""
    q_xy: float = 1.0
    """Weight of the squared position error [1/m^2] (>= 0)."""
    q_theta: float = 0.5
    """Weight of the heading term sin^2 e + (1 - cos e)^2 (>= 0)."""
    r: tuple[float, float, float] = (0.1, 0.1, 0.05)
    """Diagonal of the input weight R for (v_par, v_perp, omega) (each > 0)."""
    alpha: float = 0.2
    """DCBF decay rate in (0, 1]."""
    delta: float = 0.05
    """DCBF margin (>= 0)."""
    v_min: tuple[float, float, float] = (-0.3, -0.2, -0.8)
    """Lower input bounds [m/s, m/s, rad/s]."""
    v_max: tuple[float, float, float] = (0.8, 0.2, 0.8)
    """Upper input bounds [m/s, m/s, rad/s]; each > the matching v_min."""
    slack_weight: float | None = 1e3
    """L1 penalty rho on the per-step DCBF slack; None makes the DCBFs hard (paper's form)."""
    r_consistency: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Diagonal of R_c, the weight of the squared change of each input from the previous
    plan's (shifted to the new start) for (v_par, v_perp, omega) (each >= 0; 0: off)."""

    def __post_init__(self) -> None:
        if isinstance(self.horizon, bool) or int(self.horizon) != self.horizon:
            raise ConfigError(f"horizon must be an integer >= 1, got {self.horizon!r}")
        if self.horizon < 1:
            raise ConfigError(f"horizon must be >= 1, got {self.horizon}")
        object.__setattr__(self, "horizon", int(self.horizon))
        for name in ("dt", "q_xy", "q_theta", "alpha", "delta"):
            val = float(getattr(self, name))
            if not math.isfinite(val):
                raise ConfigError(f"{name} must be finite, got {val}")
            object.__setattr__(self, name, val)
        if self.dt <= 0.0:
            raise ConfigError(f"dt must be > 0, got {self.dt}")
        if self.q_xy < 0.0 or self.q_theta < 0.0:
            raise ConfigError(f"q_xy and q_theta must be >= 0, got {self.q_xy}, {self.q_theta}")
        if not 0.0 < self.alpha <= 1.0:
            raise ConfigError(f"alpha must be in (0, 1], got {self.alpha}")
        if self.delta < 0.0:
            raise ConfigError(f"delta must be >= 0, got {self.delta}")
        for name in ("r", "v_min", "v_max", "r_consistency"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.shape != (3,):
                raise ConfigError(f"{name} must have 3 entries, got shape {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ConfigError(f"{name} must be finite, got {arr.tolist()}")
            object.__setattr__(self, name, tuple(float(x) for x in arr))
        if min(self.r) <= 0.0:
            raise ConfigError(f"r must be > 0, got {self.r}")
        if min(self.r_consistency) < 0.0:
            raise ConfigError(f"r_consistency must be >= 0, got {self.r_consistency}")
        if np.any(np.asarray(self.v_max) <= np.asarray(self.v_min)):
            raise ConfigError(f"v_max must exceed v_min, got {self.v_min} and {self.v_max}")
        if self.slack_weight is not None:
            w = float(self.slack_weight)
            if not math.isfinite(w) or w <= 0.0:
                raise ConfigError(f"slack_weight must be > 0 or None, got {self.slack_weight}")
            object.__setattr__(self, "slack_weight", w)


def dynamics(z: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
    """One Euler step of the single integrator with heading.

    Args:
        z: States. Shape: ``(..., 3)``.
        v: Body-frame inputs. Shape: ``(..., 3)``.
        dt: Step [s].

    Returns:
        Next states. Shape: ``(..., 3)``.
    """
    c, s = np.cos(z[..., 2]), np.sin(z[..., 2])
    dx = c * v[..., 0] - s * v[..., 1]
    dy = s * v[..., 0] + c * v[..., 1]
    return z + dt * np.stack([dx, dy, v[..., 2]], axis=-1)


def rollout(z0: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
    """States from ``z0`` under inputs ``v``. Shape: ``(3,), (N, 3) -> (N + 1, 3)``."""
    # The heading does not depend on the position, so Euler integration is two cumsums.
    z = np.empty((v.shape[0] + 1, 3))
    z[0] = z0
    z[1:, 2] = z0[2] + dt * np.cumsum(v[:, 2])
    th = z[:-1, 2]
    c, s = np.cos(th), np.sin(th)
    z[1:, 0] = z0[0] + dt * np.cumsum(c * v[:, 0] - s * v[:, 1])
    z[1:, 1] = z0[1] + dt * np.cumsum(s * v[:, 0] + c * v[:, 1])
    return z


def obstacle_quadratic(obstacles: list[Obstacle | None]) -> tuple[np.ndarray, ...]:
    """Stack obstacles as quadratic forms ``h(p) = p^T M p + w^T p + c0``.

    ``None`` marks an unused slot (``h = UNUSED_SLOT_C0`` everywhere).

    Returns:
        ``(M, w, c0)`` with shapes ``(K, 2, 2), (K, 2), (K,)``.
    """
    k = len(obstacles)
    M = np.zeros((k, 2, 2))
    w = np.zeros((k, 2))
    c0 = np.full(k, UNUSED_SLOT_C0)
    for i, ob in enumerate(obstacles):
        if isinstance(ob, Ellipse):
            m = ob.shape_matrix
            c = np.asarray(ob.center)
            M[i] = m
            w[i] = -2.0 * m @ c
            c0[i] = c @ m @ c - 1.0
        elif isinstance(ob, HalfPlane):
            w[i] = ob.normal
            c0[i] = -ob.offset
        elif ob is not None:
            raise ShapeError(f"obstacles[{i}] must be Ellipse, HalfPlane or None, got {ob!r}")
    return M, w, c0


@dataclass
class QPData:
    """Values of one SQP subproblem (the pattern lives in :class:`NavProblem`)."""

    q: np.ndarray
    """Linear cost. Shape: ``(n,)``."""
    A_data: np.ndarray
    """Constraint matrix values in the fixed CSC order of ``NavProblem.A_pattern``."""
    l: np.ndarray
    """Lower bounds. Shape: ``(m,)``."""
    u: np.ndarray
    """Upper bounds. Shape: ``(m,)``."""
    dcbf_scale: np.ndarray
    """Factor each DCBF row was multiplied by (its multiplier times this is the multiplier
    of the unscaled constraint). Shape: ``(N, K)``."""


@dataclass
class NavProblem:
    """The OCP for ``num_slots`` obstacle slots: nonlinear functions and the QP structure.

    Attributes:
        config: The OCP parameters.
        num_slots: Number of obstacle slots K (DCBF rows per step).
    """

    config: NavConfig
    num_slots: int
    P: sp.csc_matrix = field(init=False, repr=False)
    A_pattern: sp.csc_matrix = field(init=False, repr=False)
    _perm: np.ndarray = field(init=False, repr=False)
    _rows: dict[str, slice] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.num_slots < 0:
            raise ConfigError(f"num_slots must be >= 0, got {self.num_slots}")
        # Built once: the SQP looks the blocks up several times per iteration.
        self._rows = self._row_blocks()
        self._build_structure()
        self._build_hessian_pattern()

    # --- layout ---------------------------------------------------------------------------

    @property
    def n_z(self) -> int:
        return 3 * (self.config.horizon + 1)

    @property
    def n_v(self) -> int:
        return 3 * self.config.horizon

    @property
    def n(self) -> int:
        """Number of QP variables."""
        return self.n_z + self.n_v + self.config.horizon

    @property
    def m(self) -> int:
        """Number of QP constraint rows."""
        N, K = self.config.horizon, self.num_slots
        return 3 + 3 * N + N * K + 3 * N + N + N

    @property
    def rows(self) -> dict[str, slice]:
        """Row blocks: init, dynamics, dcbf, input, slack, heading (trust region on theta_1..N)."""
        return self._rows

    def _row_blocks(self) -> dict[str, slice]:
        N, K = self.config.horizon, self.num_slots
        r0 = 3
        r1 = r0 + 3 * N
        r2 = r1 + N * K
        r3 = r2 + 3 * N
        return {
            "init": slice(0, r0),
            "dynamics": slice(r0, r1),
            "dcbf": slice(r1, r2),
            "input": slice(r2, r3),
            "slack": slice(r3, r3 + N),
            "heading": slice(r3 + N, r3 + 2 * N),
        }

    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``x -> (z (N+1, 3), v (N, 3), s (N,))``."""
        N = self.config.horizon
        z = x[: self.n_z].reshape(N + 1, 3)
        v = x[self.n_z : self.n_z + self.n_v].reshape(N, 3)
        s = x[self.n_z + self.n_v :]
        return z, v, s

    def join(self, z: np.ndarray, v: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`split`."""
        return np.concatenate([z.ravel(), v.ravel(), s.ravel()])

    # --- structure ------------------------------------------------------------------------

    def _build_structure(self) -> None:
        cfg = self.config
        N, K = cfg.horizon, self.num_slots
        zi = lambda k, j: 3 * k + j  # noqa: E731
        vi = lambda k, j: self.n_z + 3 * k + j  # noqa: E731
        si = lambda k: self.n_z + self.n_v + k  # noqa: E731
        rows, cols = [], []

        def add(r, c):
            rows.append(r)
            cols.append(c)

        rb = self.rows
        for j in range(3):
            add(j, zi(0, j))
        for k in range(N):  # per step: +z_{k+1}, -A_k z_k (diag + heading column), -B_k v_k
            r = rb["dynamics"].start + 3 * k
            for j in range(3):
                add(r + j, zi(k + 1, j))
            for j in range(3):
                add(r + j, zi(k, j))
            add(r + 0, zi(k, 2))
            add(r + 1, zi(k, 2))
            add(r + 0, vi(k, 0))
            add(r + 0, vi(k, 1))
            add(r + 1, vi(k, 0))
            add(r + 1, vi(k, 1))
            add(r + 2, vi(k, 2))
        for k in range(N):  # per (step, slot): grad h at p_{k+1}, -(1-alpha) grad h at p_k, s_k
            for i in range(K):
                r = rb["dcbf"].start + k * K + i
                add(r, zi(k + 1, 0))
                add(r, zi(k + 1, 1))
                add(r, zi(k, 0))
                add(r, zi(k, 1))
                add(r, si(k))
        for k in range(N):
            for j in range(3):
                add(rb["input"].start + 3 * k + j, vi(k, j))
        for k in range(N):
            add(rb["slack"].start + k, si(k))
        for k in range(N):
            add(rb["heading"].start + k, zi(k + 1, 2))
        rows_a, cols_a = np.asarray(rows), np.asarray(cols)
        nnz = rows_a.size
        tag = sp.coo_matrix(
            (np.arange(1, nnz + 1, dtype=float), (rows_a, cols_a)), shape=(self.m, self.n)
        ).tocsc()
        if tag.nnz != nnz:
            raise ConfigError("internal: duplicate entries in the QP pattern")
        self._perm = tag.data.astype(np.int64) - 1  # CSC slot -> COO entry
        self.A_pattern = sp.csc_matrix(
            (np.ones(nnz), tag.indices.copy(), tag.indptr.copy()), shape=(self.m, self.n)
        )
        self._coo_rows, self._coo_cols = rows_a, cols_a
        p = np.concatenate(
            [
                np.tile([2 * cfg.q_xy, 2 * cfg.q_xy, 2 * cfg.q_theta], N + 1),
                np.tile(2.0 * (np.asarray(cfg.r) + np.asarray(cfg.r_consistency)), N),
                np.zeros(N),
            ]
        )
        # Zero diagonal entries are kept explicitly so OSQP's P pattern never changes.
        idx = np.arange(self.n)
        self.P = sp.csc_matrix((p, idx, np.arange(self.n + 1)), shape=(self.n, self.n))
        # Buffers and constant parts of the linearisation (only some values change per call).
        self._dyn_buf = np.zeros((N, 13))
        self._dyn_buf[:, 0:3] = 1.0
        self._dyn_buf[:, 3:6] = -1.0
        self._dyn_buf[:, 12] = -cfg.dt
        self._cbf_buf = np.zeros((N, K, 5))
        n_dyn, n_cbf = 13 * N, 5 * N * K
        self._coo_buf = np.ones(3 + n_dyn + n_cbf + 3 * N + 2 * N)
        self._coo_dyn = slice(3, 3 + n_dyn)
        self._coo_cbf = slice(3 + n_dyn, 3 + n_dyn + n_cbf)
        rb = self.rows
        lo, hi = np.empty(self.m), np.empty(self.m)
        lo[rb["dcbf"]], hi[rb["dcbf"]] = -np.inf, np.inf
        lo[rb["input"]], hi[rb["input"]] = np.tile(cfg.v_min, N), np.tile(cfg.v_max, N)
        lo[rb["slack"]] = 0.0
        hi[rb["slack"]] = np.inf if cfg.slack_weight is not None else 0.0
        lo[rb["heading"]], hi[rb["heading"]] = -np.inf, np.inf  # the SQP's trust region goes here
        self._l_static, self._u_static = lo, hi
        self._r_flat = np.tile(np.asarray(cfg.r), N)
        self._rc_flat = np.tile(np.asarray(cfg.r_consistency), N)
        self._has_consistency = bool(np.any(self._rc_flat > 0.0))
        self._q_static = np.zeros(self.n)
        self._q_static[self.n_z + self.n_v :] = (
            cfg.slack_weight if cfg.slack_weight is not None else 0.0
        )

    # --- nonlinear functions ----------------------------------------------------------------

    def stage_cost(self, z: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """``c(z)`` per state. Shape: ``(..., 3), (3,) -> (...)``."""
        cfg = self.config
        e = z[..., 2] - goal[2]
        dp = z[..., :2] - goal[:2]
        # sin^2 e + (1 - cos e)^2 == 2 - 2 cos e: one transcendental instead of two.
        return cfg.q_xy * np.sum(dp**2, axis=-1) + cfg.q_theta * (2.0 - 2.0 * np.cos(e))

    def cost(self, z: np.ndarray, v: np.ndarray, goal: np.ndarray, s=None, v_ref=None) -> float:
        """Objective ``J`` (plus the slack penalty when ``s`` is given; ``v_ref`` (``(N, 3)``)
        is the consistency term's reference, None: zero)."""
        cfg = self.config
        # Flat dot products: this runs once per line-search trial, and numpy's per-call
        # overhead (not the arithmetic) dominates at N = 25.
        dp = (z[:, :2] - goal[:2]).ravel()
        J = cfg.q_xy * float(dp @ dp)
        J += cfg.q_theta * float(np.sum(2.0 - 2.0 * np.cos(z[:, 2] - goal[2])))
        vf = v.ravel()
        J += float((vf * vf) @ self._r_flat)
        if self._has_consistency:
            dv = vf if v_ref is None else vf - v_ref.ravel()
            J += float((dv * dv) @ self._rc_flat)
        if s is not None and cfg.slack_weight is not None:
            J += cfg.slack_weight * float(np.sum(s))
        return J

    @staticmethod
    def barrier(p: np.ndarray, M, w, c0) -> tuple[np.ndarray, np.ndarray]:
        """``h`` and ``dh/dp`` for every slot at every point.

        Args:
            p: Points. Shape: ``(T, 2)``.
            M, w, c0: Quadratic forms from :func:`obstacle_quadratic`.

        Returns:
            ``h`` of shape ``(T, K)`` and its gradient of shape ``(T, K, 2)``.
        """
        x, y = p[:, 0:1], p[:, 1:2]  # (T, 1) against (K,) broadcasts to (T, K)
        m00, m01, m11 = M[:, 0, 0], M[:, 0, 1], M[:, 1, 1]
        gx = m00 * x + m01 * y
        gy = m01 * x + m11 * y
        h = (gx + w[:, 0]) * x + (gy + w[:, 1]) * y + c0
        grad = np.empty(h.shape + (2,))
        grad[..., 0] = 2.0 * gx + w[:, 0]
        grad[..., 1] = 2.0 * gy + w[:, 1]
        return h, grad

    @staticmethod
    def barrier_values(p: np.ndarray, M, w, c0) -> np.ndarray:
        """``h`` alone (no gradient) for every slot at every point. Shape: ``(T, 2) -> (T, K)``."""
        x, y = p[:, 0:1], p[:, 1:2]
        return (
            (M[:, 0, 0] * x + 2.0 * M[:, 0, 1] * y + w[:, 0]) * x
            + (M[:, 1, 1] * y + w[:, 1]) * y
            + c0
        )

    def dcbf(self, z: np.ndarray, M, w, c0) -> np.ndarray:
        """``g_ik - delta = h(p_{k+1}) - (1 - alpha) h(p_k) - delta``. Shape: ``(N, K)``."""
        h = self.barrier_values(z[:, :2], M, w, c0)
        return h[1:] - (1.0 - self.config.alpha) * h[:-1] - self.config.delta

    # --- linearisation ----------------------------------------------------------------------

    def linearise(
        self,
        z_bar: np.ndarray,
        v_bar: np.ndarray,
        z0: np.ndarray,
        goal: np.ndarray,
        M: np.ndarray,
        w: np.ndarray,
        c0: np.ndarray,
        v_ref: np.ndarray | None = None,
    ) -> QPData:
        """The SQP subproblem around ``(z_bar, v_bar)``, in absolute variables.

        Args:
            z_bar: Linearisation states. Shape: ``(N + 1, 3)``.
            v_bar: Linearisation inputs. Shape: ``(N, 3)``.
            z0: Initial state. Shape: ``(3,)``.
            goal: Goal pose. Shape: ``(3,)``.
            M, w, c0: Slot quadratic forms, ``(K, 2, 2), (K, 2), (K,)``.
            v_ref: Reference of the consistency term. Shape: ``(N, 3)``; None: zero.

        Returns:
            ``q``, ``A`` values (CSC order of :attr:`A_pattern`), ``l``, ``u``.
        """
        cfg = self.config
        N, dt = cfg.horizon, cfg.dt
        if z_bar.shape != (N + 1, 3) or v_bar.shape != (N, 3):
            raise ShapeError(f"z_bar/v_bar must be ({N + 1}, 3)/({N}, 3)")
        th = z_bar[:-1, 2]
        c, s = np.cos(th), np.sin(th)
        vp, vq = v_bar[:, 0], v_bar[:, 1]
        dx, dy = dt * (c * vp - s * vq), dt * (s * vp + c * vq)
        d02, d12 = -dy, dx  # d(x_{k+1}, y_{k+1}) / d(theta_k)
        # Dynamics values in the order of _build_structure; the constant columns are cached.
        dyn = self._dyn_buf
        dyn[:, 6], dyn[:, 7] = -d02, -d12
        dyn[:, 8], dyn[:, 9], dyn[:, 10], dyn[:, 11] = -dt * c, dt * s, -dt * s, -dt * c
        # z_{k+1} - A z_k - B v_k = c_k with f = z + [dx, dy, dt om] and B v_bar = f - z:
        # c_k = f - (z + coupling * theta) - (f - z) = -coupling * theta
        c_dyn = np.zeros((N, 3))
        c_dyn[:, 0] = -d02 * th
        c_dyn[:, 1] = -d12 * th

        p = z_bar[:, :2]
        h, gh = self.barrier(p, M, w, c0)  # (N+1, K), (N+1, K, 2)
        a1 = 1.0 - cfg.alpha
        lin = h - gh[..., 0] * p[:, 0:1] - gh[..., 1] * p[:, 1:2]  # h - grad . p
        dcbf_lb = cfg.delta - lin[1:] + a1 * lin[:-1]
        # Each row (slack coefficient included) is divided by its gradient norm: the same
        # constraint, but ellipse barriers grow quadratically and far rows would otherwise
        # dominate OSQP's conditioning (measured: ADMM stalls at 4000 iterations without it).
        g_next = gh[1:]
        scale = 1.0 / np.maximum(1.0, np.hypot(g_next[..., 0], g_next[..., 1]))  # (N, K)
        cb = self._cbf_buf
        cb[..., 0:2] = g_next * scale[..., None]
        cb[..., 2:4] = gh[:-1] * (-a1 * scale)[..., None]
        cb[..., 4] = scale
        coo = self._coo_buf
        coo[self._coo_dyn] = dyn.ravel()
        coo[self._coo_cbf] = cb.ravel()
        A_data = coo[self._perm]

        l = self._l_static.copy()
        u = self._u_static.copy()
        rb = self.rows
        l[rb["init"]] = u[rb["init"]] = z0
        l[rb["dynamics"]] = u[rb["dynamics"]] = c_dyn.ravel()
        l[rb["dcbf"]] = (dcbf_lb * scale).ravel()

        q = self._q_static.copy()
        qz = q[: self.n_z].reshape(N + 1, 3)
        qz[:, 0] = -2.0 * cfg.q_xy * goal[0]
        qz[:, 1] = -2.0 * cfg.q_xy * goal[1]
        qz[:, 2] = 2.0 * cfg.q_theta * (np.sin(z_bar[:, 2] - goal[2]) - z_bar[:, 2])
        if v_ref is not None:
            r_c = np.asarray(cfg.r_consistency)
            q[self.n_z : self.n_z + self.n_v] = (-2.0 * r_c * v_ref).ravel()
        return QPData(q=q, A_data=A_data, l=l, u=u, dcbf_scale=scale)

    def _build_hessian_pattern(self) -> None:
        """Upper-triangular pattern of the full Hessian: the diagonal plus, per step, the
        (theta_k, v_par_k), (theta_k, v_perp_k) and (v_par_k, v_perp_k) couplings."""
        N = self.config.horizon
        k = np.arange(N)
        self._h_idx = np.stack([3 * k + 2, self.n_z + 3 * k, self.n_z + 3 * k + 1], axis=1)
        th, vp, vq = self._h_idx.T
        rows = np.concatenate([np.arange(self.n), th, th, vp])
        cols = np.concatenate([np.arange(self.n), vp, vq, vq])
        nnz = rows.size
        tag = sp.coo_matrix(
            (np.arange(1, nnz + 1, dtype=float), (rows, cols)), shape=(self.n, self.n)
        ).tocsc()
        self._hperm = tag.data.astype(np.int64) - 1
        self.H_pattern = sp.csc_matrix(
            (np.ones(nnz), tag.indices.copy(), tag.indptr.copy()), shape=(self.n, self.n)
        )

    def hessian(
        self,
        z_bar: np.ndarray,
        v_bar: np.ndarray,
        y_dyn: np.ndarray,
        diag: np.ndarray,
        floor: float,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The Lagrangian Hessian: ``diag`` (Gauss-Newton cost Hessian plus any proximal term)
        plus the dynamics' curvature in ``(theta_k, v_par_k, v_perp_k)`` weighted by the
        multipliers ``y_dyn`` (``(N, 3)``), each 3x3 block projected to eigenvalues
        ``>= floor`` so the QP stays convex. (Raising only the heading entry to the Schur
        bound is cheaper but measured 2 % worse plans; the eigen projection keeps the model.)

        Returns:
            ``(data, d, blocks)``: values in the CSC order of :attr:`H_pattern`, the diagonal
            ``(n,)`` and the projected blocks ``(N, 3, 3)`` (for :meth:`hessian_matvec`).
        """
        dt = self.config.dt
        th = z_bar[:-1, 2]
        c, s = np.cos(th), np.sin(th)
        vp, vq = v_bar[:, 0], v_bar[:, 1]
        fx, fy = dt * (c * vp - s * vq), dt * (s * vp + c * vq)
        lx, ly = y_dyn[:, 0], y_dyn[:, 1]
        # constraint z_{k+1} - z_k - dt F(z_k, v_k) = 0 with multiplier y: curvature -y^T d2F
        idx = self._h_idx
        B = np.zeros((th.size, 3, 3))
        B[:, 0, 0] = diag[idx[:, 0]] + lx * fx + ly * fy
        B[:, 1, 1] = diag[idx[:, 1]]
        B[:, 2, 2] = diag[idx[:, 2]]
        B[:, 0, 1] = B[:, 1, 0] = lx * dt * s - ly * dt * c
        B[:, 0, 2] = B[:, 2, 0] = lx * dt * c + ly * dt * s
        w, V = np.linalg.eigh(B)
        B = (V * np.maximum(w, floor)[:, None, :]) @ V.transpose(0, 2, 1)
        d = diag.copy()
        d[idx[:, 0]], d[idx[:, 1]], d[idx[:, 2]] = B[:, 0, 0], B[:, 1, 1], B[:, 2, 2]
        data = np.concatenate([d, B[:, 0, 1], B[:, 0, 2], B[:, 1, 2]])[self._hperm]
        return data, d, B

    def hessian_matvec(self, d: np.ndarray, blocks: np.ndarray, x: np.ndarray) -> np.ndarray:
        """``H x`` for the Hessian returned by :meth:`hessian`. Shape: ``(n,) -> (n,)``."""
        out = d * x
        idx = self._h_idx
        xb = x[idx]  # (N, 3)
        off = blocks.copy()
        off[:, [0, 1, 2], [0, 1, 2]] = 0.0  # the diagonal is already in d * x
        out[idx.ravel()] += np.einsum("kij,kj->ki", off, xb).ravel()
        return out

    def A_matrix(self, data: QPData) -> sp.csc_matrix:
        """The constraint matrix with ``data``'s values (explicit zeros kept)."""
        return sp.csc_matrix(
            (data.A_data, self.A_pattern.indices, self.A_pattern.indptr), shape=(self.m, self.n)
        )


def check_state(z, name: str) -> np.ndarray:
    """Validate a pose argument. Shape: ``(3,)``."""
    arr = np.asarray(z, dtype=float)
    if arr.shape != (3,):
        raise ShapeError(f"{name} must have shape (3,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise NonFiniteError(f"{name} must be finite, got {arr.tolist()}")
    return arr
