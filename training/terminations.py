"""Termination terms: free functions returning ``(num_envs,)`` bool masks."""

from __future__ import annotations

import torch


def fell(base_height_above_ground: torch.Tensor, min_height: float) -> torch.Tensor:
    """Pelvis below ``min_height`` above the terrain under it.

    Args:
        base_height_above_ground: Shape: (B,).
        min_height: Threshold (m).
    """
    return base_height_above_ground < min_height


def tilted(projected_gravity_b: torch.Tensor, max_tilt_rad: float) -> torch.Tensor:
    """Angle between the base z axis and the world z axis above ``max_tilt_rad``.

    Args:
        projected_gravity_b: Unit gravity in the base frame (-z when upright). Shape: (B, 3).
        max_tilt_rad: Threshold (rad).
    """
    cos_tilt = -projected_gravity_b[:, 2]
    return cos_tilt < torch.cos(torch.tensor(max_tilt_rad, dtype=cos_tilt.dtype))


def non_finite(*tensors: torch.Tensor) -> torch.Tensor:
    """Any non-finite value per env across ``(B, ...)`` tensors."""
    bad = torch.zeros(tensors[0].shape[0], dtype=torch.bool, device=tensors[0].device)
    for t in tensors:
        bad |= ~torch.isfinite(t.reshape(t.shape[0], -1)).all(dim=1)
    return bad


def timed_out(episode_length: torch.Tensor, max_episode_length: int) -> torch.Tensor:
    """Episode reached its length (a time limit, reported as ``time_outs``, not a failure).

    Args:
        episode_length: Control steps since reset. Shape: (B,), long.
        max_episode_length: Limit in control steps.
    """
    return episode_length >= max_episode_length
