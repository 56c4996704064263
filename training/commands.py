"""Commands (paper Sec. IV-C): sample-and-hold SE(2) velocities mixed with PD control to
sampled target positions, and a standing fraction. All envs at once, masks instead of loops.

Modes: ``VELOCITY`` holds a sampled ``[v_x, v_y, omega_z]``; ``POSITION`` recomputes the command
every step from the error to a target point (``v = kp * e`` in the base frame, yaw rate toward the
target's bearing), clipped to the velocity ranges; ``STAND`` is the zero command; ``HEADING``
holds a sampled ``[v_x, v_y]`` and a world heading, the yaw rate recomputed every step from the
heading error (legged_gym's heading command).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch

from torchref.angles import rotate_xy, wrap_to_pi
from training.config import CommandConfig

VELOCITY, POSITION, STAND, HEADING = 0, 1, 2, 3


@dataclass
class CommandState:
    """Per-env command state. The step functions return new states (:func:`updated`,
    :func:`resampled`); only the set-up helper :func:`resample` writes one in place."""

    mode: torch.Tensor
    """VELOCITY, POSITION, STAND or HEADING. Shape: (B,), long."""
    velocity: torch.Tensor
    """Held velocity command [v_x, v_y, omega_z] (base frame). Shape: (B, 3)."""
    target_xy_w: torch.Tensor
    """Target position of POSITION commands, world frame. Shape: (B, 2)."""
    time_left: torch.Tensor
    """Seconds until the next resample. Shape: (B,)."""
    heading_w: torch.Tensor
    """Heading of HEADING commands, world yaw (rad). Shape: (B,)."""

    @staticmethod
    def zeros(num_envs: int, device) -> CommandState:
        z = torch.zeros(num_envs, device=device)
        return CommandState(
            mode=torch.full((num_envs,), STAND, dtype=torch.long, device=device),
            velocity=torch.zeros(num_envs, 3, device=device),
            target_xy_w=torch.zeros(num_envs, 2, device=device),
            time_left=z,
            heading_w=z.clone(),
        )


COMMAND_UNIFORMS = 7
"""Uniform draws a resample uses per env: mode, v_x, v_y, omega_z, bearing, distance, hold."""


def _lerp(lo: float, hi: float, u: torch.Tensor) -> torch.Tensor:
    return lo + (hi - lo) * u


def resampled(
    state: CommandState,
    mask: torch.Tensor,
    base_xy_w: torch.Tensor,
    cfg: CommandConfig,
    u: torch.Tensor,
) -> CommandState:
    """New commands where ``mask`` is True, from uniform draws (pure: no generator inside, so
    the step graph compiles; the env draws ``u`` beforehand).

    Args:
        state: Command buffers.
        mask: Envs to resample. Shape: (B,), bool.
        base_xy_w: Base position, world frame (targets are placed around it). Shape: (B, 2).
        cfg: Command ranges and fractions.
        u: Uniform numbers in [0, 1). Shape: (B, COMMAND_UNIFORMS).

    Returns:
        The updated state.
    """
    um, uvx, uvy, uwz, uang, udist, uhold = u.unbind(-1)
    stand, position = cfg.standing_fraction, cfg.standing_fraction + cfg.position_fraction
    heading = position + cfg.heading_fraction
    mode = torch.where(
        um < stand,
        STAND,
        torch.where(um < position, POSITION, torch.where(um < heading, HEADING, VELOCITY)),
    )
    held = torch.stack([_lerp(*cfg.vx, uvx), _lerp(*cfg.vy, uvy), _lerp(*cfg.wz, uwz)], dim=-1)
    # A heading command holds v_x, v_y; its yaw rate is recomputed each step (:func:`updated`).
    walking = (mode == VELOCITY) | (mode == HEADING)
    vel = held * torch.stack([walking, walking, mode == VELOCITY], dim=-1)
    # One draw: the bearing of a position target, the heading of a heading command.
    ang = _lerp(-math.pi, math.pi, uang)
    target = base_xy_w + _lerp(*cfg.target_distance_m, udist)[:, None] * torch.stack(
        [ang.cos(), ang.sin()], dim=-1
    )
    m = mask
    return CommandState(
        mode=torch.where(m, mode, state.mode),
        velocity=torch.where(m[:, None], vel, state.velocity),
        target_xy_w=torch.where(m[:, None], target, state.target_xy_w),
        time_left=torch.where(m, _lerp(*cfg.resample_s, uhold), state.time_left),
        heading_w=torch.where(m, ang, state.heading_w),
    )


def resample(
    state: CommandState,
    mask: torch.Tensor,
    base_xy_w: torch.Tensor,
    cfg: CommandConfig,
    gen: torch.Generator,
) -> None:
    """Draw new commands where ``mask`` is True (in place; see :func:`resampled`).

    Args:
        state: Command buffers.
        mask: Envs to resample. Shape: (B,), bool.
        base_xy_w: Base position, world frame. Shape: (B, 2).
        cfg: Command ranges and fractions.
        gen: Random generator on the env device.
    """
    u = torch.rand(mask.shape[0], COMMAND_UNIFORMS, generator=gen, device=mask.device)
    _assign(state, resampled(state, mask, base_xy_w, cfg, u))


def held_heading(
    state: CommandState,
    mask: torch.Tensor,
    heading_w: torch.Tensor,
    vx: torch.Tensor,
    hold_s: float,
) -> CommandState:
    """A HEADING command ``(v_x, 0)`` on world heading ``heading_w`` where ``mask`` is True,
    held for ``hold_s`` seconds: the sim-to-sim runner's command (pure).

    Args:
        state: Command buffers.
        mask: Envs to set. Shape: (B,), bool.
        heading_w: World heading (rad). Shape: (B,).
        vx: Forward speed (m/s). Shape: (B,).
        hold_s: Seconds until the next resample (an episode's length holds it throughout).
    """
    vel = torch.stack([vx, torch.zeros_like(vx), torch.zeros_like(vx)], dim=-1)
    return CommandState(
        mode=torch.where(mask, HEADING, state.mode),
        velocity=torch.where(mask[:, None], vel, state.velocity),
        target_xy_w=state.target_xy_w,
        time_left=torch.where(mask, torch.full_like(state.time_left, hold_s), state.time_left),
        heading_w=torch.where(mask, heading_w, state.heading_w),
    )


def _assign(state: CommandState, new: CommandState) -> None:
    state.mode, state.velocity = new.mode, new.velocity
    state.target_xy_w, state.time_left = new.target_xy_w, new.time_left
    state.heading_w = new.heading_w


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


def updated(
    state: CommandState,
    dt: float,
    base_xy_w: torch.Tensor,
    base_yaw_w: torch.Tensor,
    cfg: CommandConfig,
    u: torch.Tensor,
    headings: bool | None = None,
) -> tuple[CommandState, torch.Tensor]:
    """Advance hold timers, resample expired commands from ``u`` (Shape: (B, COMMAND_UNIFORMS))
    and return the new state and the current commands (pure). ``headings`` (static; default:
    ``cfg.heading_fraction > 0``) says whether any env may hold a HEADING command, so a recipe
    without them does no heading work.

    Returns:
        ``(state, command)``; command [v_x, v_y, omega_z] per env (base frame). Shape: (B, 3).
    """
    state = dataclasses.replace(state, time_left=state.time_left - dt)
    state = resampled(state, state.time_left <= 0, base_xy_w, cfg, u)
    pos = position_command(base_xy_w, base_yaw_w, state.target_xy_w, cfg)
    cmd = torch.where((state.mode == POSITION)[:, None], pos, state.velocity)
    if headings is None:
        headings = cfg.heading_fraction > 0.0
    if headings:  # static
        turn = heading_yaw_rate(base_yaw_w, state.heading_w, cfg)
        cmd = torch.where(
            (state.mode == HEADING)[:, None],
            torch.cat([state.velocity[:, :2], turn[:, None]], -1),
            cmd,
        )
    return state, cmd * (state.mode != STAND)[:, None]


def heading_yaw_rate(
    base_yaw_w: torch.Tensor, heading_w: torch.Tensor, cfg: CommandConfig
) -> torch.Tensor:
    """``clip(heading_command_kp wrap(heading - yaw), wz range)``: the yaw rate of a heading
    command. Shape: (B,), (B,) -> (B,)."""
    rate = cfg.heading_command_kp * wrap_to_pi(heading_w - base_yaw_w)
    return rate.clamp(cfg.wz[0], cfg.wz[1])
