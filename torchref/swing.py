"""Swing-foot timing laws of paper Sec. III-A: the cubic blend b(t) and the swing lift z_sw(t)."""

from __future__ import annotations

import torch


def cubic_blend(t: torch.Tensor, T: float | torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The unique cubic with b(0) = 0, b'(0) = 0, b(T) = 1, b'(T) = 0, and its rate.

    ``b(t) = 3 s^2 - 2 s^3`` with ``s = t / T``, so ``b'(t) = 6 s (1 - s) / T``.

    Args:
        t: Time since the start of the step in seconds. Shape: (B,).
        T: Step period in seconds.

    Returns:
        ``(b, b_dot)``, each of shape (B,).
    """
    s = t / T
    return s * s * (3.0 - 2.0 * s), 6.0 * s * (1.0 - s) / T


def swing_lift(
    t: torch.Tensor, T: float | torch.Tensor, height: float | torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Swing height profile: ``height * b(2t)`` on [0, T/2), ``height * b(2(T - t))`` after.

    The apex ``height`` is reached at mid-swing with zero vertical velocity, and the foot
    leaves and touches the ground with zero vertical velocity.

    Args:
        t: Time since the start of the step in seconds. Shape: (B,).
        T: Step period in seconds.
        height: Apex height in metres (float or broadcastable tensor).

    Returns:
        ``(z_sw, z_sw_dot)``, each of shape (B,).
    """
    return blend_and_lift(t, T, height)[2:]


def blend_and_lift(
    t: torch.Tensor, T: float | torch.Tensor, height: float | torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``b(t), b'(t)`` and the swing lift ``z_sw(t), z_sw'(t)`` from one blend evaluation
    (the reference's hot path: half the tensor ops of two separate calls).

    Args:
        t: Time since the start of the step in seconds. Shape: (B,).
        T: Step period in seconds.
        height: Apex height in metres (float or broadcastable tensor).

    Returns:
        ``(b, b_dot, z_sw, z_sw_dot)``, each of shape (B,).
    """
    rising = t < 0.5 * T
    tau = torch.where(rising, 2.0 * t, 2.0 * (T - t))
    blend, rate = cubic_blend(torch.stack([t, tau], dim=-1), T)
    sign = torch.where(rising, 2.0, -2.0).to(t.dtype)
    return blend[:, 0], rate[:, 0], height * blend[:, 1], height * sign * rate[:, 1]
