"""Start states of a reset: a state of the reference bank moved to the spawn, or the nominal
standing pose (pure tensor functions, part of the compiled reset graph)."""

from __future__ import annotations

import torch

from torchref.angles import rotate_xy
from torchref.rotations import quat_mul
from training.step_types import StepConstants


def place_bank_state(bank: dict, k, xy, yaw, ground):
    """Bank states ``k`` moved rigidly: stance frame at (xy, ground) with heading ``yaw``."""
    qpos, qvel = bank["qpos"][k].clone(), bank["qvel"][k].clone()
    qpos[:, :2] = xy + rotate_xy(yaw, qpos[:, :2])
    qpos[:, 2] += ground
    half = 0.5 * yaw
    zero = torch.zeros_like(half)
    qpos[:, 3:7] = quat_mul(torch.stack([half.cos(), zero, zero, half.sin()], -1), qpos[:, 3:7])
    qvel[:, :2] = rotate_xy(yaw, qvel[:, :2])  # world linear velocity; angular is body frame
    return qpos, qvel


def aligned_yaw(u: torch.Tensor, noise_rad: float) -> torch.Tensor:
    """One of the four tile axes, ``k pi/2`` with ``k = floor(4u)``, plus a uniform offset of
    half range ``noise_rad`` from the draw's remainder ``4u - k`` (one draw, two numbers).
    Shape: (B,) -> (B,), in [-pi/2 - noise, pi + noise)."""
    k = torch.floor(4.0 * u).clamp(max=3.0)
    axis = k * (0.5 * torch.pi) - torch.where(k == 3.0, 2.0 * torch.pi, 0.0)
    return axis + (2.0 * (4.0 * u - k) - 1.0) * noise_rad


def start_pose(c: StepConstants, xy, yaw, ground, u_bank, phase, side, u_stand, standing=None):
    """Start qpos/qvel, gait phase/side and the bank's command with where it applies: a bank
    state, or the nominal standing pose at phase 0 for ``standing_start_fraction`` of the
    resets and where ``standing`` (Shape: (B,), bool) is True (and always without a bank, then
    at the sampled phase; the command is None)."""
    stand_q, stand_v = _standing_pose(c, xy, yaw, ground)
    if c.bank is None:
        return stand_q, stand_v, phase, side, None, None
    n = c.bank["phase"].shape[0]
    k = (u_bank * n).long().clamp(max=n - 1)
    qpos, qvel = place_bank_state(c.bank, k, xy, yaw, ground)
    on_bank = u_stand >= c.cfg.standing_start_fraction  # standing starts keep their command
    if standing is not None:
        on_bank = on_bank & ~standing
    return (
        torch.where(on_bank[:, None], qpos, stand_q),
        torch.where(on_bank[:, None], qvel, stand_v),
        torch.where(on_bank, c.bank["phase"][k], torch.zeros_like(phase)),
        torch.where(on_bank, c.bank["side"][k], side),
        c.bank["cmd"][k],
        on_bank,
    )


def _standing_pose(c: StepConstants, xy, yaw, ground):
    """The nominal standing pose on the ground at heading ``yaw``: ``(qpos, qvel)``."""
    qpos = c.default_qpos.expand(xy.shape[0], -1).clone()
    qpos[:, :2] = xy
    qpos[:, 2] = ground + c.standing_height
    qpos[:, 3] = torch.cos(0.5 * yaw)
    qpos[:, 6] = torch.sin(0.5 * yaw)
    qvel = torch.zeros(xy.shape[0], qpos.shape[1] - 1, dtype=qpos.dtype, device=qpos.device)
    return qpos, qvel
