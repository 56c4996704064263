"""The per-control-step tensor program of :class:`~training.env.G1Env`, as pure functions that
``torch.compile`` turns into a few fused graphs.

Why: at 64 envs on the CPU the eager step is ~900 small torch ops (FK and Jacobians, CLF,
reference, footstep projection, swing-path hull, observations) whose dispatch overhead (~5-10 us
each) costs about as much as the physics itself. Inductor fuses each graph into a handful of C++
(CPU) or Triton (CUDA) kernels. The functions are pure - state in, state out, random numbers
drawn by the env beforehand and passed in - so the compiled and the eager program are the same
code, and a test compares them.

Graphs (each one ``torch.compile`` call when ``EnvConfig.compile``):

* :func:`post_physics`: simulated outputs -> gait and commands -> reference -> terminations,
  tracking errors, rewards and the per-step logs;
* :func:`reset_state`: the masked restart of the finished envs (the backend then takes the
  reset envs' start states);
* :func:`outputs_and_reference`: the same outputs and reference after some envs were reset;
* :func:`observe`: the observation groups (without the depth images, rendered separately).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from torchref.angles import rotate_xy, wrap_to_pi
from torchref.clf import G1CLFReward, g1_objective_outputs
from torchref.consistency import ConsistencyConfig, make_consistent
from torchref.feedforward import FeedforwardConfig, reference_leg_joints
from torchref.gait import GaitState
from torchref.kinematics import G1Kinematics
from torchref.reference import Reference, flat_reference
from torchref.rotations import quat_mul
from torchref.terrain.heightfield import HeightField
from torchref.terrain.index import FootholdIndex
from training import commands as cmds
from training import observations, rewards, terminations
from training.backends.model import FRAME_BODIES
from training.config import EnvConfig

SHOULDER_PITCH = (15, 22)
"""Indices of the left/right shoulder-pitch joints among the 29 hinges."""

RESET_UNIFORMS = 6 + cmds.COMMAND_UNIFORMS + 29 + 1 + 1
"""Uniform draws per env of a reset: spawn x, y, yaw, phase, side, bank index, the
command, joint offsets, push timer, standing-or-bank start."""


def obs_noise_sizes(num_actuated: int) -> tuple[int, int, int, int]:
    """Uniform draws per env for the noised actor terms: angular velocity, gravity, joint
    positions and joint velocities of the actuated joints."""
    return (3, 3, num_actuated, num_actuated)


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
    """Positions of ``FRAME_BODIES`` (torso first). Shape: (B, 9, 3)."""
    body_quat_w: torch.Tensor
    """Orientations of ``FRAME_BODIES``, wxyz. Shape: (B, 9, 4)."""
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
    """The env buffers one control step reads and replaces."""

    gait: GaitState
    """Gait phase and feet."""
    command_state: cmds.CommandState
    """Command modes, held velocities, targets, timers."""
    command: torch.Tensor
    """Current SE(2) command. Shape: (B, 3)."""
    commanded_m: torch.Tensor
    """Distance commanded since the reset (curriculum). Shape: (B,)."""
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


def _section(timer, name: str):
    return contextlib.nullcontext() if timer is None else timer(name)


def quat_yaw(quat_wxyz: torch.Tensor) -> torch.Tensor:
    """Yaw of wxyz quaternions of any leading shape (rad)."""
    w, x, y, z = quat_wxyz.unbind(-1)
    return torch.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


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
        joint_pos=qpos[:, 7:],
        joint_vel=qvel[:, 6:],
        sole_pos_w=pair("{}_foot_pos"),
        sole_quat_w=pair("{}_foot_quat"),
        sole_vel_w=pair("{}_foot_linvel"),
        com_pos_w=s[:, sl["com_pos"]],
        com_vel_w=s[:, sl["com_linvel"]],
        body_pos_w=torch.stack([s[:, sl[f"{b}_pos"]] for b in FRAME_BODIES], dim=1),
        body_quat_w=torch.stack([s[:, sl[f"{b}_quat"]] for b in FRAME_BODIES], dim=1),
        foot_contact=contact > 0,
        self_contacts=s[:, sl["self_contact"]][:, 0],
    )


def reference(c: StepConstants, command: torch.Tensor, gait: GaitState) -> Reference:
    """The flat LIP reference, made terrain-consistent when the env has a foothold index."""
    ref = flat_reference(command, gait, c.cfg.reference)
    if c.index is not None:
        ref, _ = make_consistent(ref, c.index, c.cfg.reference.T, c.consistency)
    return ref


def outputs_and_reference(
    c: StepConstants, qpos, qvel, sensordata, command: torch.Tensor, gait: GaitState
) -> tuple[SimOutputs, Reference]:
    """:func:`read_outputs` and :func:`reference` (after resets)."""
    return read_outputs(c, qpos, qvel, sensordata), reference(c, command, gait)


def ground_height(c: StepConstants, xy_w: torch.Tensor) -> torch.Tensor:
    """Terrain height under points. Shape: (N, 2) -> (N,)."""
    if c.heightfield is None:
        return torch.zeros_like(xy_w[:, 0])
    return c.heightfield.height_at(xy_w)


def tracking_errors(out: SimOutputs, ref: Reference, gait: GaitState) -> torch.Tensor:
    """Position errors (m) of the swing sole and the pelvis against the reference (the paper's
    Table III metric). Shape: (B, 2)."""
    ar = torch.arange(out.base_pos_w.shape[0], device=out.base_pos_w.device)
    swing = out.sole_pos_w[ar, gait.stance_left.long()]
    return torch.stack(
        [(ref.swing_pos_w - swing).norm(dim=-1), (ref.com_pos_w - out.base_pos_w).norm(dim=-1)],
        dim=-1,
    )


def command_frame_velocity(out: SimOutputs) -> tuple[torch.Tensor, torch.Tensor]:
    """The base velocity in the command's terms: ``v_xy`` in the yaw frame (B, 2) and the
    world yaw rate (B,)."""
    v_yaw = rotate_xy(-quat_yaw(out.base_quat_w), out.base_lin_vel_w[:, :2])
    return v_yaw, observations.yaw_rate_w(out.base_quat_w, out.base_ang_vel_b)


def velocity_errors(out: SimOutputs, command: torch.Tensor):
    """``||v_xy - cmd_xy||`` in the yaw frame (m/s) and ``|omega_z - cmd|`` (rad/s), (B,) each:
    instantaneous, so the LIP's lateral sway is part of them."""
    v_yaw, wz = command_frame_velocity(out)
    return (v_yaw - command[:, :2]).norm(dim=-1), (wz - command[:, 2]).abs()


def _advance(c: StepConstants, s: StepState, out: SimOutputs, u_cmd: torch.Tensor):
    """Gait (a stance switch lands the swing foot where it actually is) and commands."""
    cfg = c.cfg
    ar = torch.arange(out.base_pos_w.shape[0], device=out.base_pos_w.device)
    swing_idx = s.gait.stance_left.long()  # left stance -> the right foot (1) swings
    swing_pos = out.sole_pos_w[ar, swing_idx]
    swing_yaw = quat_yaw(out.sole_quat_w[ar, swing_idx])
    switched = s.gait.phase_time + cfg.control_dt >= cfg.reference.T
    gait = s.gait.advance(cfg.control_dt, cfg.reference, swing_pos, swing_yaw)
    cstate, command = cmds.updated(
        s.command_state, cfg.control_dt, out.base_pos_w[:, :2], quat_yaw(out.base_quat_w),
        cfg.commands, u_cmd,
    )  # fmt: skip
    commanded = s.commanded_m + command[:, :2].norm(dim=-1) * cfg.control_dt
    heading = _heading_target(c, s.heading_w, command, quat_yaw(out.base_quat_w))
    return gait, cstate, command, commanded, heading, switched


def _heading_target(c: StepConstants, heading_w, command, yaw) -> torch.Tensor:
    """The heading target one control step on: ``+ omega_cmd dt``, then pulled back to within
    ``heading_lag_rad`` of the measured yaw (a push that turns the robot is not undone later)."""
    lag = c.cfg.rewards.heading_lag_rad
    target = heading_w + command[:, 2] * c.cfg.control_dt
    err = wrap_to_pi(yaw - target)
    return yaw - err.clamp(-lag, lag)


def _terminations(c: StepConstants, out: SimOutputs, diverged, episode_length):
    cfg = c.cfg
    ground = ground_height(c, out.base_pos_w[:, :2])
    grav_b = observations.projected_gravity_b(out.base_quat_w)
    bad = diverged | terminations.non_finite(out.base_pos_w, out.joint_vel)
    failed = (
        terminations.fell(out.base_pos_w[:, 2] - ground, cfg.fall_height_m)
        | terminations.tilted(grav_b, cfg.max_tilt_rad)
    ) & ~bad
    time_outs = terminations.timed_out(episode_length, cfg.max_episode_length)
    time_outs = time_outs & ~(failed | bad)
    return failed, bad, time_outs


def base_targets(c: StepConstants, ref: Reference) -> torch.Tensor:
    """PD targets of all 29 hinges at a zero action: the shoulder pitch joints on the arm
    sinusoids where the policy does not drive them, the legs on the reference's leg IK with
    the ``"reference"`` action offset, every other hinge at its default.

    Args:
        c: Step constants. ref: Reference of the step (its ``arm_pitch``, (B, 2)).

    Returns:
        Shape: (B, 29).
    """
    base = c.default_joint_pos.expand(ref.com_pos_w.shape[0], -1)
    if c.held_shoulder_ids is not None:
        base = base.index_copy(1, c.held_shoulder_ids, ref.arm_pitch)
    if c.feedforward is not None:
        legs = reference_leg_joints(c.kin, ref, c.feedforward)
        base = torch.cat([legs, base[:, 12:]], dim=1)
    return base


def joint_targets(c: StepConstants, base: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """PD targets of all 29 hinges: the driven joints at ``base + scale * a``, the held ones at
    ``base`` (:func:`base_targets`).

    Args:
        c: Step constants.
        base: Zero-action targets. Shape: (B, 29).
        actions: Clipped policy actions. Shape: (B, n_a).

    Returns:
        Shape: (B, 29).
    """
    driven = base[:, c.actuated_ids] + c.action_scale * actions
    return base.index_copy(1, c.actuated_ids, driven)


def _stance_and_tracking(
    c: StepConstants, out: SimOutputs, gait: GaitState, command, heading_w: torch.Tensor
):
    """Stance-foot hold and no-slip kernels, velocity and heading kernels (unweighted, (B,))."""
    rc = c.cfg.rewards
    ar = torch.arange(out.base_pos_w.shape[0], device=out.base_pos_w.device)
    stance_idx = (~gait.stance_left).long()  # left stance -> the left sole (0)
    terms = {}
    if rc.stance_pos != 0.0:
        p = out.sole_pos_w[ar, stance_idx]
        terms["stance_pos"] = rewards.stance_position(p, gait.stance_pos_w, rc.stance_pos_sigma_m)
    if rc.stance_vel != 0.0:
        v = out.sole_vel_w[ar, stance_idx]
        terms["stance_vel"] = rewards.stance_velocity(v, rc.stance_vel_sigma)
    if rc.contact_schedule != 0.0:
        frac = gait.phase_time / float(c.cfg.reference.T)
        terms["contact_schedule"] = rewards.contact_schedule(
            out.foot_contact, gait.stance_left, frac, rc.swing_clear_window
        )
    if rc.track_lin_vel != 0.0 or rc.track_yaw_rate != 0.0:
        v_yaw, wz = command_frame_velocity(out)
        if rc.track_lin_vel != 0.0:
            terms["track_lin_vel"] = rewards.kernel(v_yaw - command[:, :2], rc.track_sigma)
        if rc.track_yaw_rate != 0.0:
            wz_err = (wz - command[:, 2])[:, None]
            terms["track_yaw_rate"] = rewards.kernel(wz_err, rc.track_yaw_sigma)
    if rc.track_heading != 0.0:
        # The integrated yaw-rate command: drift shows here even where the stepping wobble
        # hides it in the instantaneous yaw rate.
        err = wrap_to_pi(quat_yaw(out.base_quat_w) - heading_w)[:, None]
        terms["track_heading"] = rewards.kernel(err, rc.track_heading_sigma)
    return terms


def reward_terms(
    c: StepConstants,
    out: SimOutputs,
    ref: Reference,
    qpos: torch.Tensor,
    qvel: torch.Tensor,
    targets: torch.Tensor,
    actions: torch.Tensor,
    last_actions: torch.Tensor,
    failed: torch.Tensor,
    V_prev: dict,
    has_prev: torch.Tensor,
    gait: GaitState,
    command: torch.Tensor,
    heading_w: torch.Tensor,
):
    """Weighted reward terms (each (B,), times dt) and the CLF diagnostics.

    Returns:
        ``(terms, clf)``: dict of weighted terms, dict of :class:`~torchref.clf.CLFTerms`.
    """
    rc = c.cfg.rewards
    tau = rewards.pd_torques(targets, out.joint_pos, out.joint_vel, c.kp, c.kd, c.torque_limit)
    terms = {
        "action_rate": rc.action_rate * rewards.action_rate(actions, last_actions),
        "torques": rc.torques * rewards.torques_sq(tau),
        "joint_limits": rc.joint_limits
        * rewards.joint_limit_violation(out.joint_pos, c.joint_lower, c.joint_upper),
        "self_collision": rc.self_collision * rewards.self_collision(out.self_contacts),
    }
    outputs = g1_objective_outputs(ref, c.kin, qpos, qvel)
    clf = c.clf.terms(outputs, V_prev, has_prev)
    for name, t in clf.items():
        terms[f"clf_{name}"] = rc.clf_scale * t.r
    for name, t in _stance_and_tracking(c, out, gait, command, heading_w).items():
        terms[name] = getattr(rc, name) * t
    terms = {k: v * c.cfg.control_dt for k, v in terms.items()}
    terms["termination"] = rc.termination * rewards.termination(failed)
    return terms, clf


def post_physics(
    c: StepConstants,
    s: StepState,
    qpos: torch.Tensor,
    qvel: torch.Tensor,
    sensordata: torch.Tensor,
    diverged: torch.Tensor,
    targets: torch.Tensor,
    actions: torch.Tensor,
    last_actions: torch.Tensor,
    u_cmd: torch.Tensor,
    timer: Callable | None = None,
) -> PostPhysics:
    """Everything of a control step between the physics and the resets.

    Args:
        c: Step constants.
        s: Buffers before the step.
        qpos, qvel, sensordata: Backend state after the physics (any float dtype).
        diverged: Backend's divergence flags. Shape: (B,), bool.
        targets: Joint position targets of the step. Shape: (B, 29).
        actions, last_actions: This and the previous action. Shape: (B, n_a).
        u_cmd: Uniform draws for command resampling. Shape: (B, COMMAND_UNIFORMS).
        timer: ``timer(name)`` context manager for per-section timings (eager only):
            ``outputs``, ``reference`` (gait, commands, reference), ``rewards`` (FK, CLF and
            regularisers).
    """
    qpos, qvel = qpos.to(torch.float32), qvel.to(torch.float32)
    with _section(timer, "outputs"):
        out = read_outputs(c, qpos, qvel, sensordata)
    with _section(timer, "reference"):
        gait, cstate, command, commanded, heading, switched = _advance(c, s, out, u_cmd)
        ref = reference(c, command, gait)
    episode_length = s.episode_length + 1
    failed, bad, time_outs = _terminations(c, out, diverged, episode_length)
    dones = failed | bad | time_outs
    # The reference jumps at a stance switch: no backward difference across it.
    has_prev = s.has_prev & ~switched
    with _section(timer, "rewards"):
        terms, clf = reward_terms(
            c, out, ref, qpos, qvel, targets, actions, last_actions, failed, s.V_prev, has_prev,
            gait, command, heading,
        )  # fmt: skip
    total = torch.stack(list(terms.values())).sum(0)
    reward = torch.where(bad, torch.zeros_like(total), torch.nan_to_num(total))
    sums = {k: (s.episode_sums[k] + v).contiguous() for k, v in terms.items()}
    n_done = dones.to(torch.float32).sum().clamp(min=1.0)
    err = tracking_errors(out, ref, gait).mean(0)
    step_log = {"/diverged": bad.to(torch.float32).mean()}
    for name, t in clf.items():
        step_log[f"/clf/{name}_V"] = t.V.mean()
        step_log[f"/clf/{name}_r_v"] = t.r_v.mean()
        step_log[f"/clf/{name}_r_vdot"] = t.r_vdot.mean()
    step_log["/clf/r_per_step"] = torch.stack([t.r for t in clf.values()]).sum(0).mean()
    step_log["/tracking/swing_foot_m"] = err[0]
    step_log["/tracking/pelvis_m"] = err[1]
    v_err, wz_err = velocity_errors(out, command)
    step_log["/tracking/vel_xy_mps"] = v_err.mean()
    step_log["/tracking/yaw_rate_radps"] = wz_err.mean()
    state = StepState(
        gait=gait,
        command_state=cstate,
        command=command,
        commanded_m=commanded,
        heading_w=heading,
        episode_length=episode_length,
        # Contiguous like the buffers they replace: a stride change would recompile the graph.
        V_prev={name: t.V.contiguous() for name, t in clf.items()},
        has_prev=torch.ones_like(has_prev),
        episode_sums=sums,
    )
    return PostPhysics(
        state=state,
        out=out,
        ref=ref,
        reward=reward,
        dones=dones,
        time_outs=time_outs,
        bad=bad,
        tracking_error=err,
        episode_log={f"/reward/{k}": (v * dones).sum() / n_done for k, v in sums.items()},
        step_log=step_log,
    )


def _to_yaw_frame(p_w: torch.Tensor, base_pos_w: torch.Tensor, yaw: torch.Tensor):
    d = p_w - base_pos_w
    co, si = yaw.cos(), yaw.sin()
    return torch.stack([co * d[:, 0] + si * d[:, 1], -si * d[:, 0] + co * d[:, 1], d[:, 2]], -1)


def _actor_terms(c: StepConstants, out: SimOutputs, actions, command, phase, offset, u_noise, base):
    """Clean and noised actor terms (the ``policy`` layout of :meth:`G1Env.policy_layout`)."""
    oc = c.cfg.observations
    grav = observations.projected_gravity_b(out.base_quat_w)
    ids = c.actuated_ids
    jpos = (out.joint_pos - c.default_joint_pos)[:, ids]
    jvel = out.joint_vel[:, ids]
    clean = [out.base_ang_vel_b * oc.ang_vel_scale, grav, jpos,
             jvel * oc.joint_vel_scale, actions, command, phase]  # fmt: skip
    # The feedforward is computed, not measured: no noise on it.
    feedforward = [(base - c.default_joint_pos)[:, ids]] if c.feedforward is not None else []
    clean = clean + feedforward
    if not oc.noise:
        return clean, clean
    u_w, u_g, u_q, u_qd = u_noise.split(obs_noise_sizes(ids.shape[0]), dim=-1)
    noisy = [
        observations.with_noise(out.base_ang_vel_b, oc.ang_vel_noise, u_w) * oc.ang_vel_scale,
        observations.with_noise(grav, oc.gravity_noise, u_g),
        observations.with_noise(jpos + offset[:, ids], oc.joint_pos_noise, u_q),
        observations.with_noise(jvel, oc.joint_vel_noise, u_qd) * oc.joint_vel_scale,
        actions,
        command,
        phase,
    ] + feedforward
    return clean, noisy


def observe(
    c: StepConstants,
    out: SimOutputs,
    ref: Reference,
    gait: GaitState,
    actions: torch.Tensor,
    command: torch.Tensor,
    joint_offset: torch.Tensor,
    u_noise: torch.Tensor,
    base: torch.Tensor,
) -> dict:
    """The ``policy`` (noised) and ``critic`` (noise-free + privileged) observation vectors.

    Args:
        c: Step constants.
        out: Measured outputs. ref: The reference. gait: Gait state.
        actions: Last action. Shape: (B, n_a). command: Shape: (B, 3).
        joint_offset: Per-env joint-encoder offsets (randomisation). Shape: (B, 29).
        u_noise: Uniform draws for the noise. Shape: (B, sum(obs_noise_sizes(n_a))).
        base: Zero-action joint targets (:func:`base_targets`). Shape: (B, 29).

    Returns:
        ``{"policy": (B, 98), "critic": (B, 244)}`` (sizes for the default config; the layouts
        are :meth:`G1Env.policy_layout` and :meth:`G1Env.critic_layout`).
    """
    phase = observations.gait_phase(gait.phase_time, gait.stance_left, float(c.cfg.reference.T))
    clean, noisy = _actor_terms(c, out, actions, command, phase, joint_offset, u_noise, base)
    base_yaw = quat_yaw(out.base_quat_w)
    ar = torch.arange(out.base_pos_w.shape[0], device=out.base_pos_w.device)
    swing_idx = gait.stance_left.long()  # left stance -> right (1) swings
    desired_contact = torch.stack([gait.stance_left, ~gait.stance_left], -1)
    ground = ground_height(c, out.base_pos_w[:, :2])
    scan = observations.height_scan(c.heightfield, out.base_pos_w, base_yaw, c.scan_points_b)
    critic = clean + [
        observations.base_lin_vel_b(out.base_quat_w, out.base_lin_vel_w),
        (out.base_pos_w[:, 2] - ground)[:, None],
        _to_yaw_frame(ref.com_pos_w, out.base_pos_w, base_yaw),
        _to_yaw_frame(ref.swing_pos_w, out.base_pos_w, base_yaw),
        _to_yaw_frame(out.sole_pos_w[ar, swing_idx], out.base_pos_w, base_yaw),
        wrap_to_pi(ref.pelvis_yaw_w - base_yaw)[:, None],
        ref.arm_pitch,
        out.joint_pos[:, list(SHOULDER_PITCH)],
        desired_contact.to(torch.float32),
        out.foot_contact.to(torch.float32),
        _to_yaw_frame(out.sole_pos_w[ar, 1 - swing_idx], out.base_pos_w, base_yaw),
        scan,
    ]
    return {"policy": torch.cat(noisy, -1), "critic": torch.cat(critic, -1)}


@dataclass
class ResetResult:
    """Results of :func:`reset_state` (every env; only the masked ones changed)."""

    state: StepState
    """Buffers with the reset envs restarted."""
    qpos: torch.Tensor
    """Start positions (the backend takes those of the reset envs). Shape: (B, 36)."""
    qvel: torch.Tensor
    """Start velocities. Shape: (B, 35)."""
    spawn_xy: torch.Tensor
    """Spawn positions (curriculum). Shape: (B, 2)."""
    actions: torch.Tensor
    """Actions (zero for the reset envs). Shape: (B, 29)."""
    last_actions: torch.Tensor
    """Previous actions (zero for the reset envs). Shape: (B, 29)."""
    joint_offset: torch.Tensor
    """Joint-encoder offsets. Shape: (B, 29)."""
    push_timer: torch.Tensor
    """Seconds to the next push. Shape: (B,)."""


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


def _start_pose(c: StepConstants, xy, yaw, ground, u_bank, phase, side, u_stand):
    """Start qpos/qvel, gait phase/side and the bank's command with where it applies: a bank
    state, or the nominal standing pose at phase 0 for ``standing_start_fraction`` of the
    resets (and always without a bank, then at the sampled phase; the command is None)."""
    stand_q, stand_v = _standing_pose(c, xy, yaw, ground)
    if c.bank is None:
        return stand_q, stand_v, phase, side, None, None
    n = c.bank["phase"].shape[0]
    k = (u_bank * n).long().clamp(max=n - 1)
    qpos, qvel = place_bank_state(c.bank, k, xy, yaw, ground)
    on_bank = u_stand >= c.cfg.standing_start_fraction  # standing starts keep their command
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


def reset_state(
    c: StepConstants,
    s: StepState,
    mask: torch.Tensor,
    levels: torch.Tensor,
    spawn_xy: torch.Tensor,
    actions: torch.Tensor,
    last_actions: torch.Tensor,
    joint_offset: torch.Tensor,
    push_timer: torch.Tensor,
    u: torch.Tensor,
) -> ResetResult:
    """Restart the envs where ``mask`` is True: spawn on their terrain tile at a random pose, on
    the reference (a bank state at its phase and command) or standing; fresh gait, command,
    randomised joint offsets and push timer; cleared episode sums and CLF history.

    Args:
        c: Step constants. s: Buffers before the reset.
        mask: Envs to reset. Shape: (B,), bool.
        levels: Terrain level of each env (after the curriculum update). Shape: (B,), long.
        spawn_xy, actions, last_actions, joint_offset, push_timer: Per-env buffers (see
            :class:`ResetResult`).
        u: Uniform draws. Shape: (B, RESET_UNIFORMS).
    """
    cfg, B = c.cfg, mask.shape[0]
    u_xy, u_yaw, u_phase, u_side, u_bank, u_cmd, u_off, u_push, u_stand = u.split(
        (2, 1, 1, 1, 1, cmds.COMMAND_UNIFORMS, 29, 1, 1), dim=-1
    )
    if c.origins_w is not None:
        origin_xy = c.origins_w[levels, c.cols][:, :2]
    else:
        origin_xy = torch.zeros(B, 2, dtype=u.dtype, device=u.device)
    xy = origin_xy + (2.0 * u_xy - 1.0) * 0.5
    yaw = (2.0 * u_yaw[:, 0] - 1.0) * math.pi
    ground = ground_height(c, xy)
    qpos, qvel, phase, side, bank_cmd, on_bank = _start_pose(
        c, xy, yaw, ground, u_bank[:, 0], u_phase[:, 0] * (0.999 * cfg.reference.T),
        u_side[:, 0] < 0.5, u_stand[:, 0],
    )  # fmt: skip
    fresh = GaitState.standing(B, cfg.reference, base_xy_w=xy, base_yaw_w=yaw, ground_z_w=ground,
                               stance_left=side, phase_time=phase, device=u.device)  # fmt: skip
    cstate = cmds.resampled(s.command_state, mask, xy, cfg.commands, u_cmd)
    if bank_cmd is not None:
        # The first command of an episode is the one the start state was solved for.
        take = mask & on_bank
        cstate = dataclasses.replace(
            cstate,
            mode=torch.where(take, cmds.VELOCITY, cstate.mode),
            velocity=torch.where(take[:, None], bank_cmd, cstate.velocity),
        )
    command = torch.where(mask[:, None], cstate.velocity, s.command)
    command = command * (cstate.mode != cmds.STAND)[:, None]
    m1, r = mask[:, None], cfg.randomization
    if r.enabled:
        joint_offset = torch.where(m1, (2.0 * u_off - 1.0) * r.joint_offset, joint_offset)
        lo, hi = r.push_interval_s
        push_timer = torch.where(mask, lo + (hi - lo) * u_push[:, 0], push_timer)
    state = StepState(
        gait=s.gait.reset(mask, fresh),
        command_state=cstate,
        command=command,
        commanded_m=torch.where(mask, 0.0, s.commanded_m),
        heading_w=torch.where(mask, quat_yaw(qpos[:, 3:7]), s.heading_w),
        episode_length=torch.where(mask, 0, s.episode_length),
        V_prev=s.V_prev,
        has_prev=s.has_prev & ~mask,
        episode_sums={k: torch.where(mask, 0.0, v) for k, v in s.episode_sums.items()},
    )
    return ResetResult(
        state=state,
        qpos=qpos,
        qvel=qvel,
        spawn_xy=torch.where(m1, xy, spawn_xy),
        actions=torch.where(m1, 0.0, actions),
        last_actions=torch.where(m1, 0.0, last_actions),
        joint_offset=joint_offset,
        push_timer=push_timer,
    )
