"""Planar angle helpers shared by the reference generator and the terrain modules."""

from __future__ import annotations

import math

import torch


def wrap_to_pi(angle: torch.Tensor) -> torch.Tensor:
    """Wrap angles to [-pi, pi). Differentiable (gradient 1 away from the cut)."""
    return torch.remainder(angle + math.pi, 2 * math.pi) - math.pi


def rotate_xy(yaw: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
    """Rotate planar vectors by a yaw angle.

    Args:
        yaw: Rotation angles in radians. Shape: (B,).
        xy: Vectors in the rotated frame. Shape: (B, 2).

    Returns:
        The same vectors in the outer frame. Shape: (B, 2).
    """
    c, s = torch.cos(yaw), torch.sin(yaw)
    x, y = xy[..., 0], xy[..., 1]
    return torch.stack([c * x - s * y, s * x + c * y], dim=-1)
