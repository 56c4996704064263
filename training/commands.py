"""Commands (paper Sec. IV-C): sample-and-hold SE(2) velocities mixed with PD control to
sampled target positions, and a standing fraction. All envs at once, masks instead of loops.

Modes: ``VELOCITY`` holds a sampled ``[v_x, v_y, omega_z]``; ``POSITION`` recomputes the command
every step from the error to a target point (``v = kp * e`` in the base frame, yaw rate toward the
target's bearing), clipped to the velocity ranges; ``STAND`` is the zero command.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchref.angles import rotate_xy, wrap_to_pi
from training.config import CommandConfig

VELOCITY, POSITION, STAND = 0, 1, 2


@dataclass
class CommandState:
    """Per-env command state (mutable buffers, updated in place)."""

    mode: torch.Tensor
    """VELOCITY, POSITION or STAND. Shape: (B,), long."""
    velocity: torch.Tensor
    """Held velocity command [v_x, v_y, omega_z] (base frame). Shape: (B, 3)."""
    target_xy_w: torch.Tensor
    """Target position of POSITION commands, world frame. Shape: (B, 2)."""
    time_left: torch.Tensor
    """Seconds until the next resample. Shape: (B,)."""

    @staticmethod
    def zeros(num_envs: int, device) -> CommandState:
        z = torch.zeros(num_envs, device=device)
        return CommandState(
            mode=torch.full((num_envs,), STAND, dtype=torch.long, device=device),
            velocity=torch.zeros(num_envs, 3, device=device),
            target_xy_w=torch.zeros(num_envs, 2, device=device),
            time_left=z,
        )


def _uniform(lo: float, hi: float, n: int, gen: torch.Generator, device) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand(n, generator=gen, device=device)


def resample(
    state: CommandState,
    mask: torch.Tensor,
    base_xy_w: torch.Tensor,
    cfg: CommandConfig,
    gen: torch.Generator,
) -> None:
    """Draw new commands where ``mask`` is True (in place).

    Args:
        state: Command buffers.
        mask: Envs to resample. Shape: (B,), bool.
        base_xy_w: Base position, world frame (targets are placed around it). Shape: (B, 2).
        cfg: Command ranges and fractions.
        gen: Random generator on the env device.
    """
    B, dev = mask.shape[0], mask.device
    u = torch.rand(B, generator=gen, device=dev)
    mode = torch.where(
        u < cfg.standing_fraction,
        STAND,
        torch.where(u < cfg.standing_fraction + cfg.position_fraction, POSITION, VELOCITY),
    )
    vel = (
        torch.stack([_uniform(*r, B, gen, dev) for r in (cfg.vx, cfg.vy, cfg.wz)], dim=-1)
        * (mode == VELOCITY)[:, None]
    )
    ang = _uniform(-math.pi, math.pi, B, gen, dev)
    dist = _uniform(*cfg.target_distance_m, B, gen, dev)
    target = base_xy_w + dist[:, None] * torch.stack([ang.cos(), ang.sin()], dim=-1)
    hold = _uniform(*cfg.resample_s, B, gen, dev)
    m = mask
    state.mode = torch.where(m, mode, state.mode)
    state.velocity = torch.where(m[:, None], vel, state.velocity)
    state.target_xy_w = torch.where(m[:, None], target, state.target_xy_w)
    state.time_left = torch.where(m, hold, state.time_left)


def position_command(
    base_xy_w: torch.Tensor, base_yaw_w: torch.Tensor, target_xy_w: torch.Tensor, cfg: CommandConfig
) -> torch.Tensor:
    """PD-to-position velocity command (the navigation interface, at its simplest).

    Args:
        base_xy_w: Base position. Shape: (B, 2).
        base_yaw_w: Base yaw (rad). Shape: (B,).
        target_xy_w: Target position. Shape: (B, 2).
        cfg: Gains and ranges.

    Returns:
        [v_x, v_y, omega_z] in the base frame, clipped to the ranges. Shape: (B, 3).
    """
    err_w = target_xy_w - base_xy_w
    err_b = rotate_xy(-base_yaw_w, err_w)
    bearing = torch.atan2(err_b[:, 1], err_b[:, 0])
    # Turn toward the target only when it is not already close (avoids spinning on arrival).
    far = (err_w.norm(dim=-1) > 0.3).to(err_w.dtype)
    cmd = torch.stack(
        [
            cfg.position_kp * err_b[:, 0],
            cfg.position_kp * err_b[:, 1],
            cfg.heading_kp * wrap_to_pi(bearing) * far,
        ],
        dim=-1,
    )
    lo = torch.tensor([cfg.vx[0], cfg.vy[0], cfg.wz[0]], dtype=cmd.dtype, device=cmd.device)
    hi = torch.tensor([cfg.vx[1], cfg.vy[1], cfg.wz[1]], dtype=cmd.dtype, device=cmd.device)
    return torch.clamp(cmd, lo, hi)


def update(
    state: CommandState,
    dt: float,
    base_xy_w: torch.Tensor,
    base_yaw_w: torch.Tensor,
    cfg: CommandConfig,
    gen: torch.Generator,
) -> torch.Tensor:
    """Advance hold timers, resample expired commands and return the current commands.

    Returns:
        [v_x, v_y, omega_z] per env (base frame). Shape: (B, 3).
    """
    state.time_left = state.time_left - dt
    resample(state, state.time_left <= 0, base_xy_w, cfg, gen)
    pos = position_command(base_xy_w, base_yaw_w, state.target_xy_w, cfg)
    cmd = torch.where((state.mode == POSITION)[:, None], pos, state.velocity)
    return cmd * (state.mode != STAND)[:, None]
