"""The data of one control step of :class:`~training.env.G1Env`: the measured outputs of the
simulation, the constants the step reads, the buffers it replaces and its results.

Plain dataclasses of tensors, so the step functions of :mod:`training.step_graphs` stay pure
(state in, state out) and ``torch.compile`` takes them whole.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from torchref.clf import G1CLFReward
from torchref.consistency import ConsistencyConfig
from torchref.feedforward import FeedforwardConfig
from torchref.gait import GaitState
from torchref.kinematics import G1Kinematics
from torchref.masking import masked_where
from torchref.reference import Reference, ReferenceConfig
from torchref.robots import g1
from torchref.terrain.heightfield import HeightField
from torchref.terrain.index import FootholdIndex
from training import commands as cmds

if TYPE_CHECKING:  # annotations only
    from training.config import EnvConfig


@dataclass
class SimOutputs:
    """Measured outputs of the simulation after a control step (world frame unless ``_b``)."""

    base_pos_w: torch.Tensor
    """Pelvis position. Shape: (B, 3)."""
    base_quat_w: torch.Tensor
    """Pelvis orientation, wxyz. Shape: (B, 4)."""
    base_lin_vel_w: torch.Tensor
    """Pelvis linear velocity. Shape: (B, 3)."""
    base_ang_vel_b: torch.Tensor
    """Pelvis angular velocity in the pelvis frame. Shape: (B, 3)."""
    joint_pos: torch.Tensor
    """Hinge angles. Shape: (B, 29)."""
    joint_vel: torch.Tensor
    """Hinge rates. Shape: (B, 29)."""
    sole_pos_w: torch.Tensor
    """Sole positions (left, right). Shape: (B, 2, 3)."""
    sole_quat_w: torch.Tensor
    """Sole orientations (left, right), wxyz. Shape: (B, 2, 4)."""
    sole_vel_w: torch.Tensor
    """Sole linear velocities (left, right). Shape: (B, 2, 3)."""
    com_pos_w: torch.Tensor
    """Whole-body CoM. Shape: (B, 3)."""
    com_vel_w: torch.Tensor
    """Whole-body CoM velocity. Shape: (B, 3)."""
    body_pos_w: torch.Tensor
    """Positions of ``g1.FRAME_BODIES`` (torso first). Shape: (B, 9, 3)."""
    body_quat_w: torch.Tensor
    """Orientations of ``g1.FRAME_BODIES``, wxyz. Shape: (B, 9, 4)."""
    foot_contact: torch.Tensor
    """Whether each foot touches the ground (left, right). Shape: (B, 2), bool."""
    self_contacts: torch.Tensor
    """Number of self contacts. Shape: (B,)."""


@dataclass(frozen=True)
class StepConstants:
    """What the step program reads but never changes (one per env)."""

    cfg: EnvConfig
    """The env configuration."""
    kin: G1Kinematics
    """FK of the G1 on the env device (float32)."""
    clf: G1CLFReward
    """The CLF objectives."""
    heightfield: HeightField | None
    """The terrain (None: the plane z = 0)."""
    index: FootholdIndex | None
    """Foothold index for the terrain-consistent reference (None: flat reference)."""
    consistency: ConsistencyConfig
    """Consistency switches."""
    sensor_slices: dict
    """Column slices of the sensor block, by sensor name."""
    default_joint_pos: torch.Tensor
    """Nominal joint angles (action zero). Shape: (29,)."""
    kp: torch.Tensor
    """Actuator stiffness. Shape: (29,)."""
    kd: torch.Tensor
    """Actuator damping. Shape: (29,)."""
    torque_limit: torch.Tensor
    """Actuator torque limits. Shape: (29,)."""
    joint_lower: torch.Tensor
    """Lower joint limits. Shape: (29,)."""
    joint_upper: torch.Tensor
    """Upper joint limits. Shape: (29,)."""
    scan_points_b: torch.Tensor
    """Height-scan points in the yaw frame. Shape: (N, 2)."""
    default_qpos: torch.Tensor
    """Nominal MuJoCo qpos (free joint at the origin). Shape: (36,)."""
    standing_height: float
    """Pelvis height above the soles in the nominal pose (m)."""
    origins_w: torch.Tensor | None
    """Spawn origin of each terrain tile. Shape: (levels, columns, 3); None on the plane."""
    cols: torch.Tensor
    """Terrain column of each env. Shape: (B,), long."""
    platform_side: torch.Tensor | None
    """Where each env's spawn platform lies in its tile: -1 its lowest level (``stairs_down``,
    ``slope_down``: walking out climbs), +1 its highest (``stairs_up``, ``slope_up``), 0 level
    ground (flat, rough, stones); None on the plane. Shape: (B,)."""
    actuated_ids: torch.Tensor
    """Indices of the policy-driven joints among the 29 hinges. Shape: (n_a,), long."""
    action_scale: torch.Tensor
    """Action scale of each driven joint (rad). Shape: (n_a,)."""
    held_shoulder_ids: torch.Tensor | None
    """Hinge indices of the shoulder pitch joints (left, right) when the policy does not drive
    them (they then follow the arm sinusoids); None when it does. Shape: (2,), long."""
    bank: dict | None
    """Start states on the reference (``phase``, ``side``, ``cmd``, ``qpos``, ``qvel``; K
    each), for a stance frame at the origin with zero yaw; None: the nominal standing pose."""
    feedforward: FeedforwardConfig | None
    """Leg IK of the reference as the zero-action targets (``action_offset="reference"``);
    None: the default pose."""


@dataclass
class StepState:
    """Every per-env buffer of the env: what one control step reads and replaces, and what a
    reset restarts by mask (:meth:`reset_where`)."""

    gait: GaitState
    """Gait phase and feet."""
    command_state: cmds.CommandState
    """Command modes, held velocities, targets, timers."""
    command: torch.Tensor
    """Current SE(2) command. Shape: (B, 3)."""
    commanded_xy_w: torch.Tensor
    """Displacement the commands asked for since the reset: the commanded planar velocity
    rotated by the measured yaw, integrated (world frame, m; the curriculum compares the walked
    distance with its norm). Shape: (B, 2)."""
    heading_w: torch.Tensor
    """The commanded yaw rate integrated from the start heading, never more than
    ``RewardConfig.heading_lag_rad`` from the pelvis yaw (rad). Shape: (B,)."""
    episode_length: torch.Tensor
    """Control steps since the reset. Shape: (B,), long."""
    V_prev: dict
    """CLF values of the previous step, by objective. Shape: (B,) each."""
    has_prev: torch.Tensor
    """Whether ``V_prev`` is valid. Shape: (B,), bool."""
    episode_sums: dict
    """Per-term reward sums of the running episodes. Shape: (B,) each."""
    spawn_xy: torch.Tensor
    """Spawn point of the running episode (the curriculum measures the walk from it). Shape:
    (B, 2)."""
    actions: torch.Tensor
    """The action of the last step (clipped). Shape: (B, n_a)."""
    last_actions: torch.Tensor
    """The action before it. Shape: (B, n_a)."""
    joint_offset: torch.Tensor
    """Joint-encoder offsets of the episode (randomisation). Shape: (B, 29)."""
    push_timer: torch.Tensor
    """Seconds to the next push. Shape: (B,)."""
    aligned_start: torch.Tensor
    """The running episode started as the sim-to-sim runner's do
    (:attr:`~training.config.CurriculumConfig.aligned_start_fraction`). Shape: (B,), bool."""

    @staticmethod
    def zeros(
        num_envs: int,
        num_actions: int,
        reference: ReferenceConfig,
        clf_objectives: Sequence[str],
        reward_names: Sequence[str],
        device: torch.device | str,
    ) -> StepState:
        """The buffers before the first reset: standing gaits, zero commands and actions."""
        B = num_envs
        f32 = {"dtype": torch.float32, "device": device}
        return StepState(
            gait=GaitState.standing(B, reference, device=device),
            command_state=cmds.CommandState.zeros(B, device),
            command=torch.zeros(B, 3, **f32),
            commanded_xy_w=torch.zeros(B, 2, **f32),
            heading_w=torch.zeros(B, **f32),
            episode_length=torch.zeros(B, dtype=torch.long, device=device),
            V_prev={k: torch.zeros(B, **f32) for k in clf_objectives},
            has_prev=torch.zeros(B, dtype=torch.bool, device=device),
            episode_sums={k: torch.zeros(B, **f32) for k in reward_names},
            spawn_xy=torch.zeros(B, 2, **f32),
            actions=torch.zeros(B, num_actions, **f32),
            last_actions=torch.zeros(B, num_actions, **f32),
            joint_offset=torch.zeros(B, g1.NU, **f32),
            push_timer=torch.zeros(B, **f32),
            aligned_start=torch.zeros(B, dtype=torch.bool, device=device),
        )

    def reset_where(self, mask: torch.Tensor, **fresh) -> StepState:
        """A copy in which the envs where ``mask`` is True take the ``fresh`` values.

        Args:
            mask: Envs to restart. Shape: (B,), bool.
            **fresh: Field name -> new value: a tensor of the field's shape, a scalar, or (for
                the dict and dataclass fields) a dict or dataclass of those; every other field
                is kept whole.
        """
        return dataclasses.replace(
            self, **{k: masked_where(mask, v, getattr(self, k)) for k, v in fresh.items()}
        )


@dataclass
class PostPhysics:
    """Results of :func:`post_physics`."""

    state: StepState
    """The buffers after this step."""
    out: SimOutputs
    """Measured outputs."""
    ref: Reference
    """Reference at the new phase."""
    reward: torch.Tensor
    """Total reward (0 where the physics diverged). Shape: (B,)."""
    dones: torch.Tensor
    """Episode ended (failure, divergence or timeout). Shape: (B,), bool."""
    time_outs: torch.Tensor
    """Ended by the time limit only. Shape: (B,), bool."""
    bad: torch.Tensor
    """Diverged or non-finite physics. Shape: (B,), bool."""
    tracking_error: torch.Tensor
    """Batch-mean swing-foot and pelvis position errors (m). Shape: (2,)."""
    episode_log: dict
    """Per-term episode sums averaged over the finished envs (scalars)."""
    step_log: dict
    """Per-step means: CLF values and rewards, tracking errors, divergence (scalars)."""


@dataclass
class ResetResult:
    """Results of :func:`reset_state` (every env; only the masked ones changed)."""

    state: StepState
    """Buffers with the reset envs restarted."""
    qpos: torch.Tensor
    """Start positions (the backend takes those of the reset envs). Shape: (B, 36)."""
    qvel: torch.Tensor
    """Start velocities. Shape: (B, 35)."""


def read_outputs(
    c: StepConstants, qpos: torch.Tensor, qvel: torch.Tensor, sensordata: torch.Tensor
) -> SimOutputs:
    """The measured outputs from the backend's state and sensors, as float32.

    Args:
        c: Step constants.
        qpos: Shape: (B, 36). qvel: Shape: (B, 35). sensordata: Shape: (B, nsensordata).
    """
    qpos, qvel = qpos.to(torch.float32), qvel.to(torch.float32)
    s, sl = sensordata.to(torch.float32), c.sensor_slices

    def pair(fmt):
        return torch.stack([s[:, sl[fmt.format(side)]] for side in ("left", "right")], dim=1)

    contact = torch.cat([s[:, sl["left_foot_contact"]], s[:, sl["right_foot_contact"]]], dim=-1)
    return SimOutputs(
        base_pos_w=qpos[:, :3],
        base_quat_w=qpos[:, 3:7],
        base_lin_vel_w=qvel[:, :3],
        base_ang_vel_b=qvel[:, 3:6],
        joint_pos=qpos[:, g1.HINGE_QPOS_START :],
        joint_vel=qvel[:, g1.HINGE_QVEL_START :],
        sole_pos_w=pair("{}_foot_pos"),
        sole_quat_w=pair("{}_foot_quat"),
        sole_vel_w=pair("{}_foot_linvel"),
        com_pos_w=s[:, sl["com_pos"]],
        com_vel_w=s[:, sl["com_linvel"]],
        body_pos_w=torch.stack([s[:, sl[f"{b}_pos"]] for b in g1.FRAME_BODIES], dim=1),
        body_quat_w=torch.stack([s[:, sl[f"{b}_quat"]] for b in g1.FRAME_BODIES], dim=1),
        foot_contact=contact > 0,
        self_contacts=s[:, sl["self_contact"]][:, 0],
    )
