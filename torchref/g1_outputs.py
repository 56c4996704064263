"""The G1's CLF outputs (paper Sec. III-A, IV-A): what each tracking objective measures.

:func:`g1_objective_outputs` reads a MuJoCo state through
:class:`~torchref.kinematics.G1Kinematics` and pairs every output with its reference from a
:class:`~torchref.reference.Reference`, as the :class:`~torchref.clf.EuclideanOutput` and
:class:`~torchref.clf.RotationOutput` records that :class:`~torchref.clf.G1CLFReward` scores:

* pelvis: position (the pelvis origin, or the whole-body CoM) and orientation (reference yaw,
  zero roll and pitch);
* swing foot: the sole frame of the non-stance foot, position and orientation;
* joints: waist (3) and arm (14) angles, referenced to zero except the shoulder pitches, which
  follow ``ref.arm_pitch`` (:func:`upper_joint_reference`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from torchref.clf import EuclideanOutput, Output, RotationOutput
from torchref.exceptions import ConfigError, RangeError
from torchref.gait import swing_of
from torchref.robots import g1
from torchref.rotations import rpy_rate_to_omega_w, rpy_to_matrix, yaw_to_matrix
from torchref.validation import check_finite, check_tensor

if TYPE_CHECKING:
    from torchref.kinematics import G1Kinematics
    from torchref.reference import Reference


def _shifted(hinges: slice, start: int) -> slice:
    """A slice of the 29 hinges as a slice of ``qpos`` or ``qvel`` (hinges begin at ``start``)."""
    return slice(start + hinges.start, start + hinges.stop)


_UPPER_QPOS = _shifted(g1.UPPER_SLICE, g1.HINGE_QPOS_START)
_UPPER_QVEL = _shifted(g1.UPPER_SLICE, g1.HINGE_QVEL_START)
_ARM_PITCH_IDX = [i - g1.UPPER_SLICE.start for i in g1.SHOULDER_PITCH_IDX]
"""Columns of the shoulder pitches ``(left, right)`` among the 17 upper joints."""


def upper_joint_reference(ref: Reference) -> tuple[torch.Tensor, torch.Tensor]:
    """Reference angles and rates of the waist and arm joints (``g1.UPPER_JOINTS``).

    Zero except the shoulder pitches, which swing with ``ref.arm_pitch`` (paper III-A).

    Args:
        ref: The reference. ``arm_pitch`` and ``arm_pitch_rate`` Shape: (B, 2).

    Returns:
        ``(q_d, qd_d)``. Shapes: (B, 17), (B, 17).
    """
    zero = ref.arm_pitch.new_zeros(ref.arm_pitch.shape[0], len(g1.UPPER_JOINTS))
    idx = _idx(_ARM_PITCH_IDX, zero)
    return zero.index_copy(1, idx, ref.arm_pitch), zero.index_copy(1, idx, ref.arm_pitch_rate)


def g1_objective_outputs(
    ref: Reference,
    kin: G1Kinematics,
    qpos: torch.Tensor,
    qvel: torch.Tensor,
    *,
    pelvis_position: str = "pelvis",
    check: bool = False,
) -> dict[str, list[Output]]:
    """Outputs of the pelvis, swing-foot and joint objectives from a MuJoCo state.

    Args:
        ref: A :class:`torchref.reference.Reference` (world frame). Pelvis roll/pitch, the waist
            and the arm joints other than shoulder pitch are referenced to zero (paper III-A).
        kin: A :class:`torchref.kinematics.G1Kinematics` of the state's device and dtype.
        qpos: MuJoCo positions. Shape: (B, 36).
        qvel: MuJoCo velocities (world linear, body angular base velocity). Shape: (B, 35).
        pelvis_position: ``"pelvis"`` tracks ``ref.com_pos_w`` with the pelvis origin (the
            reference generator's convention: "CoM (pelvis)", z0 = pelvis height above the
            stance sole); ``"com"`` tracks it with the whole-body centre of mass.
        check: Validate ``qpos`` and ``qvel`` (shapes, finite, a pelvis quaternion with a
            direction; synchronises) instead of letting NaN through to the reward, and raise a
            :class:`~torchref.exceptions.RangeError` where finite but huge values make an
            output overflow.

    Returns:
        ``{"pelvis": [pos, rot], "swing_foot": [pos, rot], "joints": [angles]}``; the swing
        foot is the right sole where ``ref.stance_left``, else the left sole.
    """
    if pelvis_position not in ("pelvis", "com"):
        raise ConfigError(f"pelvis_position must be 'pelvis' or 'com', got {pelvis_position!r}")
    if check:
        kin.check_qpos(qpos)
        check_finite("qvel", check_tensor("qvel", qvel, (qpos.shape[0], g1.NV)))
    R_w, p_w = kin.forward_unchecked(qpos)
    spec = kin.frame_spec(list(g1.SOLE_FRAMES))
    R_s, p_s = kin.frames_unchecked(R_w, p_w, spec)
    J_s = kin.jacobian_unchecked(R_w, p_w, spec)  # (B, 2, 6, 35)
    twist_s = (J_s @ qvel[:, None, :, None]).squeeze(-1)  # (B, 2, 6)
    R_pel = R_w[:, 0]
    if pelvis_position == "com":
        y_pel = kin.com_unchecked(R_w, p_w)
        y_pel_dot = (kin.com_jacobian_unchecked(R_w, p_w) @ qvel.unsqueeze(-1)).squeeze(-1)
    else:
        y_pel, y_pel_dot = p_w[:, 0], qvel[:, 0:3]
    omega_pel_w = (R_pel @ qvel[:, 3:6].unsqueeze(-1)).squeeze(-1)
    zero = torch.zeros_like(ref.pelvis_yaw_rate)
    pelvis = [
        EuclideanOutput(y_pel, ref.com_pos_w, y_pel_dot, ref.com_vel_w),
        RotationOutput(
            R_pel,
            yaw_to_matrix(ref.pelvis_yaw_w),
            omega_pel_w,
            torch.stack([zero, zero, ref.pelvis_yaw_rate], dim=-1),
        ),
    ]
    p_sw, tw_sw, R_sw = (swing_of(x, ref.stance_left) for x in (p_s, twist_s, R_s))
    swing = [
        EuclideanOutput(p_sw, ref.swing_pos_w, tw_sw[:, :3], ref.swing_vel_w),
        RotationOutput(
            R_sw,
            rpy_to_matrix(ref.swing_rpy_w),
            tw_sw[:, 3:],
            rpy_rate_to_omega_w(ref.swing_rpy_w, ref.swing_rpy_rate),
        ),
    ]
    q_d, qd_d = upper_joint_reference(ref)
    joints = [EuclideanOutput(qpos[:, _UPPER_QPOS], q_d, qvel[:, _UPPER_QVEL], qd_d)]
    outputs = {"pelvis": pelvis, "swing_foot": swing, "joints": joints}
    if check:
        _check_outputs_finite(outputs, qpos, qvel)
    return outputs


def _check_outputs_finite(outputs: dict[str, list[Output]], qpos, qvel) -> None:
    """RangeError naming the first output that overflowed from finite ``qpos``/``qvel``."""
    for n, outs in outputs.items():
        for i, o in enumerate(outs):
            for field_name, x in vars(o).items():
                if not bool(torch.isfinite(x).all()):
                    raise RangeError(
                        f"outputs[{n!r}][{i}].{field_name} overflows {x.dtype} for qpos and qvel "
                        f"this large (max |qpos| {float(qpos.abs().max()):.3g}, max |qvel| "
                        f"{float(qvel.abs().max()):.3g})"
                    )


_IDX_CACHE: dict = {}


def _idx(idx: list[int], like: torch.Tensor) -> torch.Tensor:
    """Index tensor on ``like``'s device, made once per device (no copies in the hot path)."""
    key = (tuple(idx), like.device)
    if key not in _IDX_CACHE:
        _IDX_CACHE[key] = torch.tensor(idx, device=like.device)
    return _IDX_CACHE[key]
