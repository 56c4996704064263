"""Plan tracking (paper Sec. V-B): the continuous MPC trajectory and the feedback law.

The MPC's discrete plan ``(z_k, v_k)`` becomes a continuous trajectory: ``z_MPC(t)`` linearly
interpolated between the ``z_k`` and ``v_MPC(t)`` sample-and-hold of the ``v_k``. The
command sent to the locomotion policy at 10 Hz is::

    v(t) = R(t) (v_MPC(t) + K (z_MPC(t) - Pi(x(t))))

read as: the plan's world-frame velocity ``[R(theta_MPC) [v_par, v_perp]; omega]`` plus a
proportional correction of the world-frame pose error (heading error wrapped to
``[-pi, pi)``), rotated into the robot's body frame by ``R(t) = R(theta(t))^T`` (angular
part unchanged), then clipped to the policy's command limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from torchref.exceptions import ConfigError, NonFiniteError

from .mpc import Plan
from .problem import check_state, wrap_angle

__all__ = ["PlanTrajectory", "TrackingConfig", "tracking_command"]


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

    def __post_init__(self) -> None:
        for name in ("k_xy", "k_theta", "rate_hz", "replan_period_s"):
            val = float(getattr(self, name))
            if not math.isfinite(val) or val < 0.0:
                raise ConfigError(f"{name} must be finite and >= 0, got {val}")
        if self.rate_hz <= 0.0 or self.replan_period_s <= 0.0:
            raise ConfigError("rate_hz and replan_period_s must be > 0")
        lo, hi = np.asarray(self.v_min, float), np.asarray(self.v_max, float)
        finite = lo.shape == hi.shape == (3,) and np.isfinite(lo).all() and np.isfinite(hi).all()
        if not finite or np.any(hi <= lo):
            raise ConfigError(
                f"v_min/v_max must be 3 finite entries with v_max > v_min, got {lo}, {hi}"
            )


@dataclass(frozen=True)
class PlanTrajectory:
    """A plan started at time ``t0``, as continuous functions of time.

    Attributes:
        plan: The MPC plan (``z`` continuous in heading, i.e. not wrapped).
        t0: Time the plan's first state refers to [s].
    """

    plan: Plan
    t0: float

    def _index(self, t: float) -> tuple[int, float]:
        s = (t - self.t0) / self.plan.dt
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


def tracking_command(
    traj: PlanTrajectory, t: float, z_w, config: TrackingConfig | None = None
) -> np.ndarray:
    """The body-frame velocity command at time ``t``.

    Args:
        traj: The current plan as a continuous trajectory.
        t: Time [s].
        z_w: Measured pose ``Pi(x(t)) = [x, y, theta]`` in the world frame. Shape: ``(3,)``.
        config: Gains and command limits.

    Returns:
        ``[v_par, v_perp, omega]`` in the robot's body frame, clipped to the limits.
        Shape: ``(3,)``.
    """
    cfg = config or TrackingConfig()
    z = check_state(z_w, "z_w")
    if not math.isfinite(float(t)):
        raise NonFiniteError(f"t must be finite, got {t}")
    z_ref = traj.state(t)
    v_ff = traj.input(t)
    if not (np.isfinite(z_ref).all() and np.isfinite(v_ff).all()):
        # A failed plan's NaN states must never reach the robot as a command.
        raise NonFiniteError(f"the plan is not finite at t = {t} (state {z_ref}, input {v_ff})")
    c, s = math.cos(z_ref[2]), math.sin(z_ref[2])
    ff_w = np.array([c * v_ff[0] - s * v_ff[1], s * v_ff[0] + c * v_ff[1], v_ff[2]])
    err = z_ref - z
    err[2] = wrap_angle(err[2])
    cmd_w = ff_w + np.array([cfg.k_xy, cfg.k_xy, cfg.k_theta]) * err
    cr, sr = math.cos(z[2]), math.sin(z[2])
    cmd_b = np.array([cr * cmd_w[0] + sr * cmd_w[1], -sr * cmd_w[0] + cr * cmd_w[1], cmd_w[2]])
    return np.clip(cmd_b, cfg.v_min, cfg.v_max)
