"""Reward terms: free functions returning ``(num_envs,)``. Weights live in
:class:`training.config.RewardConfig`; the environment sums ``weight * term * dt``.

The CLF tracking terms come from :mod:`torchref.clf` (paper Sec. IV-A); the regularisers are
here.
"""

from __future__ import annotations

import torch


def action_rate(action: torch.Tensor, last_action: torch.Tensor) -> torch.Tensor:
    """``||a_t - a_{t-1}||^2``. Shapes: (B, n_a) -> (B,)."""
    return (action - last_action).square().sum(dim=-1)


def pd_torques(
    target: torch.Tensor,
    q: torch.Tensor,
    qd: torch.Tensor,
    kp: torch.Tensor,
    kd: torch.Tensor,
    limit: torch.Tensor,
) -> torch.Tensor:
    """Torques of the position actuators ``clip(kp (target - q) - kd qd, +/- limit)``.

    Args:
        target, q, qd: Shape: (B, n).
        kp, kd, limit: Shape: (n,) or (B, n).

    Returns:
        Shape: (B, n).
    """
    tau = kp * (target - q) - kd * qd
    return torch.maximum(torch.minimum(tau, limit), -limit)


def torques_sq(tau: torch.Tensor) -> torch.Tensor:
    """``||tau||^2``. Shape: (B, n) -> (B,)."""
    return tau.square().sum(dim=-1)


def joint_limit_violation(
    q: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor, soft: float = 0.95
) -> torch.Tensor:
    """Summed distance (rad) beyond the soft limits (``soft`` of the range about its middle).

    Args:
        q: Joint positions. Shape: (B, n).
        lower, upper: Hard limits. Shape: (n,).
        soft: Fraction of the range that is free.

    Returns:
        Shape: (B,).
    """
    mid, half = 0.5 * (lower + upper), 0.5 * (upper - lower) * soft
    return ((mid - half) - q).clamp(min=0).sum(-1) + (q - (mid + half)).clamp(min=0).sum(-1)


def self_collision(num_self_contacts: torch.Tensor) -> torch.Tensor:
    """Number of contacts inside the robot. Shape: (B,)."""
    return num_self_contacts.to(torch.get_default_dtype())


def termination(terminated: torch.Tensor) -> torch.Tensor:
    """1 where the episode ended by a failure (not a timeout). Shape: (B,)."""
    return terminated.to(torch.get_default_dtype())
