"""Plan tracking (paper Sec. V-B): the continuous MPC trajectory and the feedback law.

The MPC's discrete plan ``(z_k, v_k)`` becomes a continuous trajectory: ``z_MPC(t)`` linearly
interpolated between the ``z_k`` and ``v_MPC(t)`` sample-and-hold of the ``v_k``. The
command sent to the locomotion policy at 10 Hz is::

    v(t) = R(t) (v_MPC(t) + K (z_MPC(t) - Pi(x(t))))

read as: the plan's world-frame velocity ``[R(theta_MPC) [v_par, v_perp]; omega]`` plus a
proportional correction of the world-frame pose error (heading error wrapped to
``[-pi, pi)``), rotated into the robot's body frame by ``R(t) = R(theta(t))^T`` (angular
part unchanged), then clipped to the policy's command limits.

:class:`Tracker` is the stateful form the closed loop runs: the same law, with an optional
first-order low-pass on the feedback term (a walking body's measured pose sways at the gait
frequency; proportional feedback on that sway would command a yaw rate that changes sign every
step), an optional low-pass on the whole command and a rate limit on its changes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from torchref.exceptions import ConfigError, NonFiniteError, RangeError

from .mpc import Plan
from .problem import check_state, wrap_angle

__all__ = [
    "MAX_GAIN",
    "MAX_POSITION_M",
    "MAX_SPEED",
    "MAX_STEP_S",
    "PlanTrajectory",
    "Tracker",
    "TrackingConfig",
    "tracking_command",
]

MAX_STEP_S = 1e6
"""Longest time between two :class:`Tracker` calls its filters integrate over [s] (a longer
gap is as good as a restart: the filters have settled)."""
MAX_GAIN = 1e3
"""Largest feedback gain [1/s] (and, as MAX_STEP_S, the largest filter time constant [s] is
1e6): bounds that keep every product of the law finite."""
MAX_POSITION_M = 1e9
"""Largest plan or pose coordinate the law accepts [m]."""
MAX_SPEED = 1e3
"""Largest command limit and plan input [m/s, rad/s]."""


@dataclass(frozen=True)
class TrackingConfig:
    """Parameters of the tracking controller (paper Sec. V-B)."""

    k_xy: float = 1.0
    """Position feedback gain [1/s] (the x and y diagonal of K)."""
    k_theta: float = 1.0
    """Heading feedback gain [1/s]."""
    rate_hz: float = 10.0
    """Rate at which the command is recomputed [Hz]."""
    replan_period_s: float = 0.8
    """Time between MPC solves [s] (two plan steps of 0.4 s)."""
    v_min: tuple[float, float, float] = (-0.3, -0.2, -0.8)
    """Lower command limits of the locomotion policy [m/s, m/s, rad/s]."""
    v_max: tuple[float, float, float] = (0.8, 0.2, 0.8)
    """Upper command limits of the locomotion policy [m/s, m/s, rad/s]."""
    feedback_tau_s: float = 0.0
    """:class:`Tracker` only: time constant of the low-pass on the feedback term
    ``K (z_MPC - Pi(x))`` [s]; 0 feeds the raw pose error back (the paper's law)."""
    command_tau_s: float = 0.0
    """:class:`Tracker` only: time constant of the low-pass on the sent command [s]; 0: off."""
    max_rate: tuple[float, float, float] | None = None
    """:class:`Tracker` only: largest change of the sent command per second
    [m/s^2, m/s^2, rad/s^2]; None: unlimited."""

    def __post_init__(self) -> None:
        for name in ("k_xy", "k_theta", "rate_hz", "replan_period_s", "feedback_tau_s",
                     "command_tau_s"):  # fmt: skip
            val = float(getattr(self, name))
            if not math.isfinite(val) or val < 0.0:
                raise ConfigError(f"{name} must be finite and >= 0, got {val}")
        if self.rate_hz <= 0.0 or self.replan_period_s <= 0.0:
            raise ConfigError("rate_hz and replan_period_s must be > 0")
        if max(self.k_xy, self.k_theta) > MAX_GAIN:
            raise ConfigError(f"k_xy and k_theta must be <= {MAX_GAIN:g} 1/s")
        if max(self.feedback_tau_s, self.command_tau_s) > MAX_STEP_S:
            raise ConfigError(f"feedback_tau_s and command_tau_s must be <= {MAX_STEP_S:g} s")
        lo, hi = np.asarray(self.v_min, float), np.asarray(self.v_max, float)
        finite = lo.shape == hi.shape == (3,) and np.isfinite(lo).all() and np.isfinite(hi).all()
        if not finite or np.any(hi <= lo) or max(np.abs(lo).max(), np.abs(hi).max()) > MAX_SPEED:
            raise ConfigError(
                f"v_min/v_max must be 3 finite entries within +-{MAX_SPEED:g} with v_max > v_min, "
                f"got {lo}, {hi}"
            )
        if self.max_rate is not None:
            rate = np.asarray(self.max_rate, float)
            if rate.shape != (3,) or not np.isfinite(rate).all() or np.any(rate <= 0):
                raise ConfigError(f"max_rate must be 3 finite entries > 0, got {self.max_rate}")


@dataclass(frozen=True)
class PlanTrajectory:
    """A plan started at time ``t0``, as continuous functions of time.

    Attributes:
        plan: The MPC plan (``z`` continuous in heading, i.e. not wrapped).
        t0: Time the plan's first state refers to [s].
    """

    plan: Plan
    t0: float

    def __post_init__(self) -> None:
        dt = float(self.plan.dt)
        if not (math.isfinite(dt) and dt > 0.0):
            raise RangeError(f"plan.dt must be finite and > 0, got {self.plan.dt}")
        if not math.isfinite(float(self.t0)):
            raise NonFiniteError(f"t0 must be finite, got {self.t0}")

    def _index(self, t: float) -> tuple[int, float]:
        s = (t - self.t0) / self.plan.dt  # +-inf when t is ~1e308 away: clamped below
        n = self.plan.v.shape[0]
        if s <= 0.0:
            return 0, 0.0
        if s >= n:
            return n, 0.0
        k = int(s)
        return k, s - k

    def state(self, t: float) -> np.ndarray:
        """``z_MPC(t)``: linear interpolation of the plan states. Shape: ``(3,)``."""
        k, frac = self._index(t)
        z = self.plan.z
        if k >= z.shape[0] - 1:
            return z[-1].copy()
        return (1.0 - frac) * z[k] + frac * z[k + 1]

    def input(self, t: float) -> np.ndarray:
        """``v_MPC(t)``: sample-and-hold of the plan inputs (zero past the horizon)."""
        k, _ = self._index(t)
        if k >= self.plan.v.shape[0]:
            return np.zeros(3)
        return self.plan.v[k].copy()


def _feedforward_and_error(traj: PlanTrajectory, t: float, z: np.ndarray):
    """``(v_MPC(t) in the world frame (3,), z_MPC(t) - z with the heading wrapped (3,))``."""
    if not math.isfinite(float(t)):
        raise NonFiniteError(f"t must be finite, got {t}")
    z_ref = traj.state(t)
    v_ff = traj.input(t)
    if not (np.isfinite(z_ref).all() and np.isfinite(v_ff).all()):
        # A failed plan's NaN states must never reach the robot as a command.
        raise NonFiniteError(f"the plan is not finite at t = {t} (state {z_ref}, input {v_ff})")
    _check_bounded(z_ref, v_ff, z)
    c, s = math.cos(z_ref[2]), math.sin(z_ref[2])
    ff_w = np.array([c * v_ff[0] - s * v_ff[1], s * v_ff[0] + c * v_ff[1], v_ff[2]])
    err = z_ref - z
    err[2] = wrap_angle(err[2])
    return ff_w, err


def _check_bounded(z_ref: np.ndarray, v_ff: np.ndarray, z: np.ndarray) -> None:
    if max(abs(z_ref[0]), abs(z_ref[1]), abs(z[0]), abs(z[1])) > MAX_POSITION_M:
        raise RangeError(f"plan and pose positions must lie within +-{MAX_POSITION_M:g} m")
    if max(abs(z_ref[2]), abs(z[2])) > 1e6:
        raise RangeError("plan and pose headings must lie within +-1e6 rad")
    if float(np.abs(v_ff).max()) > MAX_SPEED:
        raise RangeError(f"the plan's inputs must lie within +-{MAX_SPEED:g}, got {v_ff}")


def _to_body(cmd_w: np.ndarray, theta: float) -> np.ndarray:
    cr, sr = math.cos(theta), math.sin(theta)
    return np.array([cr * cmd_w[0] + sr * cmd_w[1], -sr * cmd_w[0] + cr * cmd_w[1], cmd_w[2]])


def _gains(cfg: TrackingConfig) -> np.ndarray:
    return np.array([cfg.k_xy, cfg.k_xy, cfg.k_theta])


def tracking_command(
    traj: PlanTrajectory, t: float, z_w, config: TrackingConfig | None = None
) -> np.ndarray:
    """The body-frame velocity command at time ``t`` (the paper's memoryless law).

    Args:
        traj: The current plan as a continuous trajectory.
        t: Time [s].
        z_w: Measured pose ``Pi(x(t)) = [x, y, theta]`` in the world frame. Shape: ``(3,)``.
        config: Gains and command limits (the :class:`Tracker`-only fields are ignored).

    Returns:
        ``[v_par, v_perp, omega]`` in the robot's body frame, clipped to the limits.
        Shape: ``(3,)``.
    """
    cfg = config or TrackingConfig()
    z = check_state(z_w, "z_w")
    ff_w, err = _feedforward_and_error(traj, t, z)
    cmd_b = _to_body(ff_w + _gains(cfg) * err, z[2])
    return np.clip(cmd_b, cfg.v_min, cfg.v_max)


class Tracker:
    """The tracking law with memory: low-passed feedback, low-passed and rate-limited output.

    With ``feedback_tau_s = command_tau_s = 0`` and ``max_rate = None`` every call equals
    :func:`tracking_command`. The filters are discrete first-order lags at the call period
    ``dt`` (the time since the previous call): ``y += dt / (tau + dt) * (u - y)``, which is
    stable for every ``dt``.

    Args:
        config: Gains, limits and filters.
    """

    def __init__(self, config: TrackingConfig | None = None) -> None:
        self.config = config or TrackingConfig()
        self.reset()

    def reset(self) -> None:
        """Forget the filter states (the next call starts from its raw command)."""
        self._t: float | None = None
        self._feedback_w: np.ndarray | None = None
        self._cmd_b: np.ndarray | None = None

    def __call__(self, traj: PlanTrajectory, t: float, z_w) -> np.ndarray:
        """The body-frame command at time ``t`` (see :func:`tracking_command`). Shape: (3,)."""
        cfg = self.config
        z = check_state(z_w, "z_w")
        ff_w, err = _feedforward_and_error(traj, t, z)
        fb = _gains(cfg) * err
        # Capped: two finite times 1e308 apart differ by inf, and inf / (tau + inf) is NaN.
        dt = 0.0 if self._t is None else min(max(float(t) - self._t, 0.0), MAX_STEP_S)
        self._feedback_w = _lag(self._feedback_w, fb, cfg.feedback_tau_s, dt)
        cmd = np.clip(_to_body(ff_w + self._feedback_w, z[2]), cfg.v_min, cfg.v_max)
        if self._cmd_b is not None:
            cmd = _lag(self._cmd_b, cmd, cfg.command_tau_s, dt)
            if cfg.max_rate is not None:
                step = np.asarray(cfg.max_rate) * dt
                cmd = self._cmd_b + np.clip(cmd - self._cmd_b, -step, step)
        self._t, self._cmd_b = float(t), cmd
        return cmd.copy()


def _lag(y: np.ndarray | None, u: np.ndarray, tau: float, dt: float) -> np.ndarray:
    if y is None or tau <= 0.0:
        return u.copy()
    return y + dt / (tau + dt) * (u - y)
