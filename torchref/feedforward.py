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
