"""What a policy observes of its own body: free functions of a measured state (world frame
unless ``_b``).

The training env's observation and reward terms (:mod:`training.obs_terms`,
:mod:`training.reward_terms`) and a deployment that rebuilds the observation from its own
robot state (:mod:`torchref.deploy`) call these same functions, so the two cannot drift.
"""

from __future__ import annotations

import math

import torch

from torchref.angles import rotate_xy


def quat_rotate_inverse(quat_wxyz: torch.Tensor, v_w: torch.Tensor) -> torch.Tensor:
    """Rotate world vectors into the frame of unit quaternions ``q`` (``R(q)^T v``).

    Args:
        quat_wxyz: Shape: (B, 4).
        v_w: Shape: (B, 3).

    Returns:
        Shape: (B, 3).
    """
    w, u = quat_wxyz[:, :1], quat_wxyz[:, 1:]
    t = 2.0 * torch.cross(u, v_w, dim=-1)
    return v_w - w * t + torch.cross(u, t, dim=-1)


def projected_gravity_b(quat_wxyz: torch.Tensor) -> torch.Tensor:
    """World gravity direction ``(0, 0, -1)`` in the base frame.

    Args:
        quat_wxyz: Base orientation. Shape: (B, 4).

    Returns:
        Shape: (B, 3); ``(0, 0, -1)`` when upright.
    """
    down = torch.zeros_like(quat_wxyz[:, 1:])
    down[:, 2] = -1.0
    return quat_rotate_inverse(quat_wxyz, down)


def base_lin_vel_b(quat_wxyz: torch.Tensor, lin_vel_w: torch.Tensor) -> torch.Tensor:
    """Base linear velocity in the base frame (MuJoCo's free-joint qvel[0:3] is world frame).

    Args:
        quat_wxyz: Shape: (B, 4).
        lin_vel_w: Shape: (B, 3).
    """
    return quat_rotate_inverse(quat_wxyz, lin_vel_w)


def yaw_rate_w(quat_wxyz: torch.Tensor, ang_vel_b: torch.Tensor) -> torch.Tensor:
    """World-frame yaw rate (z of ``R(q) omega_b``) from the body-frame angular velocity.

    Args:
        quat_wxyz: Shape: (B, 4).
        ang_vel_b: Shape: (B, 3).

    Returns:
        Shape: (B,).
    """
    conj = quat_wxyz * quat_wxyz.new_tensor([1.0, -1.0, -1.0, -1.0])
    return quat_rotate_inverse(conj, ang_vel_b)[:, 2]


def base_yaw(quat_wxyz: torch.Tensor) -> torch.Tensor:
    """Yaw of the base x axis in the world (rad). Shape: (B,)."""
    w, x, y, z = quat_wxyz.unbind(-1)
    return torch.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def gait_phase(phase_time: torch.Tensor, stance_left: torch.Tensor, T: float) -> torch.Tensor:
    """Phase of the two-step gait cycle as ``(sin, cos)``: one full turn per left+right step.

    Args:
        phase_time: Time since the stance switch in [0, T). Shape: (B,).
        stance_left: Shape: (B,), bool.
        T: Step period (s).

    Returns:
        Shape: (B, 2).
    """
    phi = (phase_time + T * stance_left.to(phase_time.dtype)) / (2.0 * T)
    a = 2.0 * math.pi * phi
    return torch.stack([a.sin(), a.cos()], dim=-1)


def with_noise(x: torch.Tensor, half_range: float, u: torch.Tensor) -> torch.Tensor:
    """``x`` plus uniform noise in ``[-half_range, half_range]`` from pre-drawn ``u`` in [0, 1)
    of x's shape (pure, so the observation graph compiles)."""
    if half_range == 0.0:
        return x
    return x + (2.0 * u - 1.0) * half_range


def command_frame_velocity(
    quat_wxyz: torch.Tensor, lin_vel_w: torch.Tensor, ang_vel_b: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The base velocity in the command's terms.

    Args:
        quat_wxyz: Base orientation. Shape: (B, 4).
        lin_vel_w: Base linear velocity. Shape: (B, 3).
        ang_vel_b: Base angular velocity, base frame. Shape: (B, 3).

    Returns:
        ``(v_xy, omega_z)``: the xy velocity in the yaw frame (B, 2), the world yaw rate (B,).
    """
    v_yaw = rotate_xy(-base_yaw(quat_wxyz), lin_vel_w[:, :2])
    return v_yaw, yaw_rate_w(quat_wxyz, ang_vel_b)


def to_yaw_frame(p_w: torch.Tensor, base_pos_w: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """World points relative to the base, rotated into its yaw frame (z kept).

    Args:
        p_w: Shape: (B, 3). base_pos_w: Shape: (B, 3). yaw: Base yaw (rad). Shape: (B,).

    Returns:
        Shape: (B, 3).
    """
    d = p_w - base_pos_w
    co, si = yaw.cos(), yaw.sin()
    return torch.stack([co * d[:, 0] + si * d[:, 1], -si * d[:, 0] + co * d[:, 1], d[:, 2]], -1)


def ground_height(heightfield, xy_w: torch.Tensor) -> torch.Tensor:
    """Terrain height under points (z = 0 without a heightfield).

    Args:
        heightfield: A :class:`~torchref.terrain.heightfield.HeightField` or None.
        xy_w: Shape: (N, 2).

    Returns:
        Shape: (N,).
    """
    if heightfield is None:
        return torch.zeros_like(xy_w[:, 0])
    return heightfield.height_at(xy_w)
