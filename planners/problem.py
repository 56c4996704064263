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

The per-iteration functions (rollout, cost, DCBF residuals, linearisation, Hessian) run as
compiled loops in :mod:`planners.kernels` (at N = 25 numpy's per-call overhead, not the
arithmetic, dominated them); the methods here call them. The kernels take C-contiguous
float64 arrays only and raise TypeError for anything else, so each wrapper calls the kernel
directly and converts its arguments (:func:`_f64`) only when that happens.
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


class _LazyKernels:
    """Stands in for :mod:`planners.kernels` until a wrapper first calls a kernel: importing
    it compiles every kernel (~5 s on 2 cores) or loads them from numba's cache (~0.3 s),
    which only a process that plans needs. The first attribute access replaces the module
    global ``_k`` with the module itself, so later calls look kernels up directly."""

    def __getattr__(self, name: str):
        global _k
        from . import kernels

        _k = kernels
        return getattr(kernels, name)


_k = _LazyKernels()


def _f64(a) -> np.ndarray:
    """``a`` as a kernel argument: a C-contiguous, aligned, writable float64 array (a copy
    only where ``a`` is not one, e.g. an int, strided or read-only array, or a list)."""
    return np.require(a, dtype=np.float64, requirements=("C", "A", "W"))


def rollout(z0: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
    """States from ``z0`` under inputs ``v``. Shape: ``(3,), (N, 3) -> (N + 1, 3)``."""
    try:
        return _k.rollout(z0, v, dt)
    except TypeError:  # not float64 C-contiguous arrays: convert once and retry
        return _k.rollout(_f64(z0), _f64(v), float(dt))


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

    @property
    def constraint_csc_order(self) -> np.ndarray:
        """For each stored entry of ``A`` in CSC order, its position in the COO value vector
        the linearisation fills (``[init 3, dynamics 13 N, dcbf 5 N K, input 3 N, slack and
        heading 2 N]``): ``A.data = coo[constraint_csc_order]``. Shape: (nnz(A),), int64."""
        return self._perm

    @property
    def hessian_block_index(self) -> np.ndarray:
        """Variable indices ``(theta_k, v_par_k, v_perp_k)`` of the Hessian's 3 x 3 coupling
        block of each step k (the rest is diagonal). Shape: (N, 3), int64."""
        return self._h_idx

    @property
    def hessian_csc_order(self) -> np.ndarray:
        """For each stored entry of the upper-triangular Hessian in CSC order, its position in
        ``[diagonal n, (theta, v_par) N, (theta, v_perp) N, (v_par, v_perp) N]``. Shape:
        (nnz(H),), int64."""
        return self._hperm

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
        iperm = np.empty(nnz, dtype=np.int64)  # COO entry -> CSC slot
        iperm[self._perm] = np.arange(nnz, dtype=np.int64)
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
        # The linearisation's constant values in CSC order, and the CSC slots of the values
        # that change per call (the kernel writes only those): per step entries 6..11 of the
        # 13 dynamics entries above (heading coupling of x and y, the rotation entries of B),
        # per DCBF row all five (grad h at p_{k+1}, -(1 - alpha) grad h at p_k, slack).
        n_dyn, n_cbf = 13 * N, 5 * N * K
        coo = np.ones(nnz)
        dyn = np.zeros((N, 13))
        dyn[:, 0:3] = 1.0
        dyn[:, 3:6] = -1.0
        dyn[:, 12] = -cfg.dt
        coo[3 : 3 + n_dyn] = dyn.ravel()
        coo[3 + n_dyn : 3 + n_dyn + n_cbf] = 0.0
        self._A_static = coo[self._perm]
        self._slot_dyn = np.ascontiguousarray(iperm[3 : 3 + n_dyn].reshape(N, 13)[:, 6:12])
        self._slot_cbf = iperm[3 + n_dyn : 3 + n_dyn + n_cbf].reshape(N, K, 5).copy()
        rb = self.rows
        lo, hi = np.empty(self.m), np.empty(self.m)
        lo[rb["dcbf"]], hi[rb["dcbf"]] = -np.inf, np.inf
        lo[rb["input"]], hi[rb["input"]] = np.tile(cfg.v_min, N), np.tile(cfg.v_max, N)
        lo[rb["slack"]] = 0.0
        hi[rb["slack"]] = np.inf if cfg.slack_weight is not None else 0.0
        lo[rb["heading"]], hi[rb["heading"]] = -np.inf, np.inf  # the SQP's trust region goes here
        self._l_static, self._u_static = lo, hi
        self._q_static = np.zeros(self.n)
        self._q_static[self.n_z + self.n_v :] = (
            cfg.slack_weight if cfg.slack_weight is not None else 0.0
        )
        # The kernels' constant arguments, typed once (float64 arrays, Python floats and ints
        # match their signatures) and packed once (a re-plan calls them dozens of times).
        r, r_c = np.array(cfg.r, dtype=np.float64), np.array(cfg.r_consistency, dtype=np.float64)
        self._cost_par = (cfg.q_xy, cfg.q_theta, r, r_c)
        self._lin_par = (cfg.dt, cfg.q_xy, cfg.q_theta, cfg.alpha, cfg.delta, r_c)
        self._lin_par += (self._A_static, self._slot_dyn, self._slot_cbf, lo, hi, self._q_static)
        self._lin_par += (int(rb["dynamics"].start), int(rb["dcbf"].start))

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
        is the consistency term's reference, None: zero). Shape: ``(N + 1, 3), (N, 3), (3,),
        (N,), (N, 3) -> ()``."""
        cfg = self.config
        has_s = s is not None and cfg.slack_weight is not None
        weight = cfg.slack_weight if has_s else 0.0
        has_ref = v_ref is not None
        ref = v_ref if has_ref else v  # placeholders the kernel does not read
        s = s if has_s else goal
        par = self._cost_par
        try:
            return _k.cost(z, v, goal, *par, ref, has_ref, s, weight)
        except TypeError:
            z, v, goal, ref, s = (_f64(x) for x in (z, v, goal, ref, s))
            return _k.cost(z, v, goal, *par, ref, has_ref, s, weight)

    def cost_and_violation(self, z, v, goal, M, w, c0, v_ref=None) -> tuple[float, np.ndarray]:
        """``J`` without the slack penalty (:meth:`cost` with ``s=None``) and the per-step
        worst DCBF violation ``max(0, -min_i dcbf[k, i])`` (0 without slots), in one kernel
        call: the SQP's line search evaluates both per trial step.

        Args:
            z: States. Shape: ``(N + 1, 3)``.
            v: Inputs. Shape: ``(N, 3)``.
            goal: Goal pose. Shape: ``(3,)``.
            M, w, c0: Slot quadratic forms, ``(K, 2, 2), (K, 2), (K,)``.
            v_ref: Reference of the consistency term. Shape: ``(N, 3)``; None: zero.

        Returns:
            ``(J, violation)``, the violation of shape ``(N,)`` and ``>= 0``.
        """
        cfg = self.config
        has_ref = v_ref is not None
        ref = v_ref if has_ref else v  # a placeholder the kernel does not read
        par = self._cost_par
        try:
            return _k.cost_and_violation(
                z, v, goal, M, w, c0, *par, ref, has_ref, cfg.alpha, cfg.delta
            )
        except TypeError:
            z, v, goal, M, w, c0, ref = (_f64(x) for x in (z, v, goal, M, w, c0, ref))
            return _k.cost_and_violation(
                z, v, goal, M, w, c0, *par, ref, has_ref, cfg.alpha, cfg.delta
            )

    def line_search(self, z0, v_bar, dv, phi, rho, steps, goal, M, w, c0, v_ref=None):
        """Backtracking on the exact L1 merit along ``dv`` (:func:`planners.kernels.line_search`,
        one kernel call for all trials).

        Args:
            z0: Initial state. Shape: ``(3,)``.
            v_bar: Current inputs. Shape: ``(N, 3)``.
            dv: Step. Shape: ``(N, 3)``.
            phi: Merit to beat.
            rho: Penalty weight of the violations.
            steps: Trials (``tau = 1, 1/2, ...``).
            goal: Goal pose. Shape: ``(3,)``.
            M, w, c0: Slot quadratic forms, ``(K, 2, 2), (K, 2), (K,)``.
            v_ref: Reference of the consistency term. Shape: ``(N, 3)``; None: zero.

        Returns:
            ``(tau, accepted, phi_full, phi_try, J_try, z_try, v_try, viol_try)``, see the
            kernel.
        """
        cfg = self.config
        has_ref = v_ref is not None
        ref = v_ref if has_ref else v_bar  # a placeholder the kernel does not read
        args = (float(phi), float(rho), int(steps), cfg.dt)
        tail = (*self._cost_par, ref, has_ref, cfg.alpha, cfg.delta)
        try:
            return _k.line_search(z0, v_bar, dv, *args, goal, M, w, c0, *tail)
        except TypeError:
            z0, v_bar, dv, goal, M, w, c0 = (_f64(x) for x in (z0, v_bar, dv, goal, M, w, c0))
            tail = (*self._cost_par, _f64(ref), has_ref, cfg.alpha, cfg.delta)
            return _k.line_search(z0, v_bar, dv, *args, goal, M, w, c0, *tail)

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
        cfg = self.config
        try:
            return _k.dcbf(z, M, w, c0, cfg.alpha, cfg.delta)
        except TypeError:
            return _k.dcbf(_f64(z), _f64(M), _f64(w), _f64(c0), cfg.alpha, cfg.delta)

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
        N = cfg.horizon
        if z_bar.shape != (N + 1, 3) or v_bar.shape != (N, 3):
            raise ShapeError(f"z_bar/v_bar must be ({N + 1}, 3)/({N}, 3)")
        # The kernel writes the values that change into copies of the constant parts (A's
        # straight into CSC order through the slots from _build_structure); q, l and u are
        # fresh arrays (the SQP sets its trust region in them).
        has_ref = v_ref is not None
        args = (z_bar, v_bar, z0, goal, M, w, c0, v_ref if has_ref else v_bar)
        try:
            q, A_data, l, u, scale = _k.linearise(*args, has_ref, *self._lin_par)
        except TypeError:
            args = (_f64(x) for x in args)
            q, A_data, l, u, scale = _k.linearise(*args, has_ref, *self._lin_par)
        return QPData(q=q, A_data=A_data, l=l, u=u, dcbf_scale=scale)

    def _build_hessian_pattern(self) -> None:
        """Upper-triangular pattern of the full Hessian: the diagonal plus, per step, the
        (theta_k, v_par_k), (theta_k, v_perp_k) and (v_par_k, v_perp_k) couplings."""
        N = self.config.horizon
        k = np.arange(N, dtype=np.int64)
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
        ``>= floor`` so the QP stays convex (the eigenvalues below it raised to it; a block
        already above it is kept exactly; ``floor=-inf``: no projection). (Raising only the
        heading entry to the Schur bound is cheaper but measured 2 % worse plans; the eigen
        projection keeps the model.)

        Returns:
            ``(data, d, blocks)``: values in the CSC order of :attr:`H_pattern`, the diagonal
            ``(n,)`` and the projected blocks ``(N, 3, 3)`` (for :meth:`hessian_matvec`).
        """
        dt, idx, perm = self.config.dt, self._h_idx, self._hperm
        try:
            return _k.hessian(z_bar, v_bar, y_dyn, diag, floor, dt, idx, perm)
        except TypeError:  # not float64 C-contiguous arrays (or an int floor): convert
            a = [_f64(x) for x in (z_bar, v_bar, y_dyn, diag)]
            return _k.hessian(*a, float(floor), dt, idx, perm)

    def hessian_matvec(self, d: np.ndarray, blocks: np.ndarray, x: np.ndarray) -> np.ndarray:
        """``H x`` for the Hessian returned by :meth:`hessian`. Shape: ``(n,) -> (n,)``."""
        try:
            return _k.hessian_matvec(d, blocks, x, self._h_idx)
        except TypeError:
            return _k.hessian_matvec(_f64(d), _f64(blocks), _f64(x), self._h_idx)

    def A_matrix(self, data) -> sp.csc_matrix:
        """The constraint matrix with ``data.A_data``'s values (explicit zeros kept; ``data``:
        a :class:`QPData` or a :class:`~planners.qp_backends.QPInstance`)."""
        return sp.csc_matrix(
            (data.A_data, self.A_pattern.indices, self.A_pattern.indptr), shape=(self.m, self.n)
        )


def check_state(z, name: str) -> np.ndarray:
    """Validate a pose argument. Shape: ``(3,)``."""
    arr = np.asarray(z, dtype=float)
    if arr.shape != (3,):
        raise ShapeError(f"{name} must have shape (3,), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise NonFiniteError(f"{name} must be finite, got {arr.tolist()}")
    return arr
