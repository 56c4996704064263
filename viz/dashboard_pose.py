"""Poses the G1 on a reference rollout: leg IK for every env and frame in one batch, then FK.

Targets per frame (world frame): the pelvis at the reference CoM with the reference yaw, the
stance sole on the stance foothold, the swing sole on the swing curve, the arms at the standing
pose with the reference's shoulder-pitch sinusoids added, the waist straight. Sole orientations:
yaw only for unMod-Ref (its reference is flat); for the consistent reference the swing sole
takes the reference's roll, pitch, yaw and the stance sole its foothold's roll and pitch.
All B x N frames go through :func:`torchref.ik.ik` as one batch (fixed iteration count, no
per-frame Python work), warm-started from a crouch.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch

from torchref.robots import g1
from torchref.rotations import rpy_to_matrix, yaw_to_matrix
from viz.dashboard_robot import matrices_to_wxyz_xyz
from viz.dashboard_rollout import ReferenceMode, ReferenceRollout


@dataclass(frozen=True)
class RobotTrajectory:
    """World poses of the G1's bodies along a rollout.

    Attributes:
        stride: Frame ``k`` here is rollout frame ``k * stride``.
        bodies: Body names, in the order of the pose arrays.
        wxyz: Body orientations. Shape: (B, N, nb, 4).
        xyz: Body positions. Shape: (B, N, nb, 3).
        converged: IK reached both soles. Shape: (B, N), bool.
        camera_pose_w: Depth-camera optical frame poses (OpenCV axes). Shape: (B, N, 4, 4).
        body_pose_w: Homogeneous body poses, in the order of ``bodies``.
            Shape: (B, N, nb, 4, 4).
    """

    stride: int
    bodies: tuple[str, ...]
    wxyz: np.ndarray
    xyz: np.ndarray
    converged: np.ndarray
    camera_pose_w: np.ndarray
    body_pose_w: np.ndarray

    def index(self, frame: int) -> int:
        """Posed frame nearest to rollout frame ``frame``."""
        return min(self.wxyz.shape[1] - 1, max(0, int(round(frame / self.stride))))

    def poses_of(self, env: int, names: tuple[str, ...]) -> np.ndarray:
        """Poses of the named bodies of one env at every posed frame. Shape: (N, L, 4, 4)."""
        idx = [self.bodies.index(n) for n in names]
        return self.body_pose_w[env][:, idx]

    def frame(self, env: int, frame: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Body name to (wxyz, xyz) dictionaries of one env at rollout frame ``frame``."""
        k = self.index(frame)
        q, p = self.wxyz[env, k], self.xyz[env, k]
        return (
            {b: q[i] for i, b in enumerate(self.bodies)},
            {b: p[i] for i, b in enumerate(self.bodies)},
        )


@functools.lru_cache(maxsize=1)
def _kinematics():
    from torchref.kinematics import G1Kinematics

    return G1Kinematics(device="cpu", dtype=torch.float32)


IK_ITERATIONS = 20
"""LM iterations per IK solve: reference poses are reachable and smooth, so fewer than the
library default suffice (``RobotTrajectory.converged`` reports the frames that did not)."""


def pose_rollout(
    rollout: ReferenceRollout, mode: ReferenceMode, stride: int = 1
) -> RobotTrajectory:
    """IK + FK of every env and every ``stride``-th frame of ``rollout`` for ``mode``.

    Args:
        rollout: The reference rollout.
        mode: Which reference the robot follows (BOTH: the consistent one).
        stride: Pose every ``stride``-th frame (frame ``k`` of the result is rollout frame
            ``k * stride``); playback shows the nearest posed frame.

    Returns:
        The :class:`RobotTrajectory`.
    """
    from torchref.ik import IKConfig, IKTarget, ik

    kin = _kinematics()
    dt = kin.dtype
    B = rollout.num_envs
    frames = np.arange(0, rollout.num_frames, max(1, int(stride)))
    N = len(frames)

    def flat(a: np.ndarray) -> torch.Tensor:
        a = a[:, frames]
        return torch.as_tensor(a.reshape(B * N, *a.shape[2:]), dtype=dt)

    com = flat(rollout.com_w(mode))
    swing = flat(rollout.swing_w(mode))
    stance = flat(rollout.stance_pos_w)
    left = flat(rollout.stance_left.astype(np.float32))[:, None] > 0.5
    sole_left = torch.where(left, stance, swing)
    sole_right = torch.where(left, swing, stance)
    if mode == ReferenceMode.UNMOD:
        rot_st = yaw_to_matrix(flat(rollout.stance_yaw_w))
        rot_sw = yaw_to_matrix(flat(rollout.swing_yaw_w))
    else:
        rot_st = rpy_to_matrix(flat(rollout.stance_rpy_w))
        rot_sw = rpy_to_matrix(flat(rollout.swing_rpy_w))
    l3 = left[:, :, None]
    rot_left = torch.where(l3, rot_st, rot_sw)
    rot_right = torch.where(l3, rot_sw, rot_st)
    hinges = g1.default_qpos()[g1.HINGE_QPOS_START :]
    upper = torch.as_tensor(hinges[g1.UPPER_SLICE], dtype=dt).expand(B * N, 17).clone()
    arm = flat(rollout.arm_pitch)
    i_l, i_r = (i - g1.UPPER_SLICE.start for i in g1.SHOULDER_PITCH_IDX)
    upper[:, i_l] += arm[:, 0]
    upper[:, i_r] += arm[:, 1]
    target = IKTarget(
        pelvis_pos_w=com,
        pelvis_rot_w=yaw_to_matrix(flat(rollout.pelvis_yaw_w)),
        sole_pos_w=torch.stack([sole_left, sole_right], dim=1),
        sole_rot_w=torch.stack([rot_left, rot_right], dim=1),
        upper_joints=upper,
    )
    with torch.no_grad():
        res = ik(kin, target, IKConfig(iterations=IK_ITERATIONS))
        poses = kin.forward(res.qpos)
    bodies = tuple(b for b in g1.BODY_NAMES if b in poses)
    T = torch.stack([poses[b] for b in bodies], dim=1).reshape(B, N, len(bodies), 4, 4)
    wxyz, xyz = matrices_to_wxyz_xyz(T.double().numpy())
    T_wc = kin.frame_poses(res.qpos, [g1.CAMERA_OPTICAL_FRAME])[g1.CAMERA_OPTICAL_FRAME]
    return RobotTrajectory(
        stride=max(1, int(stride)),
        bodies=bodies,
        wxyz=wxyz,
        xyz=xyz,
        converged=res.converged.reshape(B, N).numpy(),
        camera_pose_w=T_wc.double().reshape(B, N, 4, 4).numpy(),
        body_pose_w=T.double().numpy(),
    )
