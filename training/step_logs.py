"""Per-step diagnostics of the env: tracking errors against the reference and the command, and
the scalar logs of a control step (pure tensor functions, part of the compiled step graph)."""

from __future__ import annotations

import torch

from torchref import proprio
from torchref.gait import GaitState
from torchref.reference import Reference
from training.step_types import SimOutputs


def tracking_errors(out: SimOutputs, ref: Reference, gait: GaitState) -> torch.Tensor:
    """Position errors (m) of the swing sole and the pelvis against the reference (the paper's
    Table III metric). Shape: (B, 2)."""
    swing = gait.swing_of(out.sole_pos_w)
    return torch.stack(
        [(ref.swing_pos_w - swing).norm(dim=-1), (ref.com_pos_w - out.base_pos_w).norm(dim=-1)],
        dim=-1,
    )


def velocity_errors(out: SimOutputs, command: torch.Tensor):
    """``||v_xy - cmd_xy||`` in the yaw frame (m/s) and ``|omega_z - cmd|`` (rad/s), (B,) each:
    instantaneous, so the LIP's lateral sway is part of them."""
    v_yaw, wz = proprio.command_frame_velocity(
        out.base_quat_w, out.base_lin_vel_w, out.base_ang_vel_b
    )
    return (v_yaw - command[:, :2]).norm(dim=-1), (wz - command[:, 2]).abs()


def step_log(out: SimOutputs, command, bad, clf: dict, err: torch.Tensor) -> dict:
    """Batch means of a step: divergence, CLF values and rewards, tracking errors.

    Args:
        out: Measured outputs. command: Shape: (B, 3). bad: Diverged envs. Shape: (B,), bool.
        clf: :class:`~torchref.clf.CLFTerms` by objective.
        err: Batch-mean swing-foot and pelvis errors (:func:`tracking_errors`). Shape: (2,).

    Returns:
        Log name -> scalar tensor.
    """
    log = {"/diverged": bad.to(torch.float32).mean()}
    for name, t in clf.items():
        log[f"/clf/{name}_V"] = t.V.mean()
        log[f"/clf/{name}_r_v"] = t.r_v.mean()
        log[f"/clf/{name}_r_vdot"] = t.r_vdot.mean()
    log["/clf/r_per_step"] = torch.stack([t.r for t in clf.values()]).sum(0).mean()
    log["/tracking/swing_foot_m"] = err[0]
    log["/tracking/pelvis_m"] = err[1]
    v_err, wz_err = velocity_errors(out, command)
    log["/tracking/vel_xy_mps"] = v_err.mean()
    log["/tracking/yaw_rate_radps"] = wz_err.mean()
    return log
