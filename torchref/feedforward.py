"""Joint-space feedforward of a locomotion reference: the leg angles that realise it.

A policy whose actions are residuals on these angles starts from a stepping gait instead of a
standing pose (Xie et al., "Feedback Control for Cassie with Deep Reinforcement Learning",
2018, and most reference-guided biped work since): the reference says where the pelvis and the
soles should be, the leg IK turns that into 12 joint angles, and the policy only has to learn
the corrections that keep the robot balanced on them.

The feedforward is a pure function of the reference (no measured state), so a deployment
recomputes it from the same reference and gets the same PD targets as training.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .exceptions import ConfigError
from .ik import IKConfig, ik_unchecked, reference_ik_target
from .kinematics import G1Kinematics
from .reference import Reference
from .robots import g1


@dataclass
class FeedforwardConfig:
    """Settings of :func:`reference_leg_joints`."""

    iterations: int = 8
    """Levenberg-Marquardt iterations from the crouch seed (the reference stays near it:
    8 reach < 1 mm on the flat reference at every phase and command, tests/test_feedforward.py)."""


def reference_leg_joints(
    kin: G1Kinematics, ref: Reference, cfg: FeedforwardConfig | None = None
) -> torch.Tensor:
    """The 12 leg angles ``[left 6, right 6]`` (``JOINT_NAMES[:12]``) that place the pelvis and
    both soles on the reference.

    Args:
        kin: Kinematics of the reference's device and dtype.
        ref: The reference (world frame).
        cfg: Solver settings.

    Returns:
        Shape: (B, 12). Out-of-reach targets give the least-squares closest angles (within the
        joint limits), never NaN.
    """
    cfg = cfg or FeedforwardConfig()
    if cfg.iterations < 1:
        raise ConfigError(f"FeedforwardConfig.iterations must be >= 1, got {cfg.iterations}")
    ik_cfg = IKConfig(iterations=cfg.iterations, seeds=1)
    return ik_unchecked(kin, reference_ik_target(ref), ik_cfg).qpos[:, g1.HINGE_QPOS_START :][
        :, g1.LEGS_SLICE
    ]


def zero_action_targets(
    default_q: torch.Tensor,
    ref: Reference,
    kin: G1Kinematics | None = None,
    feedforward: FeedforwardConfig | None = None,
    arm_ids: torch.Tensor | None = None,
    leg_ids: torch.Tensor | None = None,
) -> torch.Tensor:
    """The hinge targets of a zero action, in any hinge order (the training env's is
    ``g1.JOINT_NAMES``, a deployment's its sidecar's): the default pose, the held shoulder
    pitch joints on the reference's arm sinusoids, the legs on the reference's leg IK.

    Args:
        default_q: Nominal hinge angles. Shape: (J,).
        ref: The reference (B envs).
        kin: Kinematics for the leg IK (needed with ``feedforward``).
        feedforward: Leg IK settings; None: the legs stay at ``default_q``.
        arm_ids: Positions of the held shoulder pitch joints (left, right) in the hinge order;
            None: the arms are driven (or absent) and stay at ``default_q``. Shape: (2,), long.
        leg_ids: Positions of ``g1.JOINT_NAMES[:12]`` (the IK's output order) in the hinge
            order; needed with ``feedforward``. Shape: (12,), long.

    Returns:
        Shape: (B, J).

    Raises:
        ConfigError: ``feedforward`` without ``kin`` and ``leg_ids``.
    """
    q = default_q.expand(ref.com_pos_w.shape[0], -1)
    if arm_ids is not None:
        q = q.index_copy(1, arm_ids, ref.arm_pitch.to(q.dtype))
    if feedforward is not None:
        if kin is None or leg_ids is None:
            raise ConfigError("the leg feedforward needs the kinematics and the leg positions")
        q = q.index_copy(1, leg_ids, reference_leg_joints(kin, ref, feedforward).to(q.dtype))
    return q


def driven_targets(
    base: torch.Tensor,
    actions: torch.Tensor,
    driven_ids: torch.Tensor,
    action_scale: torch.Tensor | float,
) -> torch.Tensor:
    """The hinge targets of an action: the driven joints at ``base + action_scale * a``, the
    held ones at ``base`` (:func:`zero_action_targets`).

    Args:
        base: Zero-action targets. Shape: (B, J).
        actions: Clipped policy output. Shape: (B, n_a).
        driven_ids: Positions of the driven joints in the hinge order. Shape: (n_a,), long.
        action_scale: Per driven joint (Shape: (n_a,)) or one value (rad).

    Returns:
        Shape: (B, J).
    """
    driven = base[:, driven_ids] + action_scale * actions
    return base.index_copy(1, driven_ids, driven.to(base.dtype))
