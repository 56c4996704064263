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

import torch

from torchref import proprio
from torchref.angles import rotate_xy, wrap_to_pi
from torchref.consistency import make_consistent
from torchref.feedforward import driven_targets, zero_action_targets
from torchref.g1_outputs import g1_objective_outputs
from torchref.gait import GaitState
from torchref.reference import Reference, flat_reference
from torchref.robots import g1
from training import commands as cmds
from training import obs_terms, reward_terms, step_logs, terminations
from training.resets import aligned_yaw, start_pose
from training.step_types import (
    PostPhysics,
    ResetResult,
    SimOutputs,
    StepConstants,
    StepState,
    read_outputs,
)

RESET_DRAWS: tuple[tuple[str, int], ...] = (
    ("xy", 2),  # spawn point in the spawn square
    ("yaw", 1),
    ("phase", 1),  # gait phase of a start on the reference
    ("side", 1),  # which foot stands first
    ("bank", 1),  # index into the bank of reference start states
    ("command", cmds.COMMAND_UNIFORMS),
    ("joint_offset", g1.NU),
    ("push", 1),  # time to the first push
    ("stand", 1),  # standing start or a start on the reference
    ("wide", 1),  # narrow or wide spawn square
    ("aligned", 1),  # a start as the runner's or not
)
"""Named uniform draws per env of a reset and their sizes, in the order of the draw vector."""
RESET_UNIFORMS = sum(n for _, n in RESET_DRAWS)
"""Uniform draws per env of a reset (the sum of :data:`RESET_DRAWS`)."""


def reset_draws(u: torch.Tensor) -> dict[str, torch.Tensor]:
    """Split a reset's uniform draws by name. Shape: (B, RESET_UNIFORMS) -> {name: (B, n)}."""
    names, sizes = zip(*RESET_DRAWS, strict=True)
    return dict(zip(names, u.split(sizes, dim=-1), strict=True))


def _section(timer, name: str):
    return contextlib.nullcontext() if timer is None else timer(name)


def reference(c: StepConstants, command: torch.Tensor, gait: GaitState) -> Reference:
    """The flat LIP reference, made terrain-consistent when the env has a foothold index."""
    ref = flat_reference(command, gait, c.cfg.reference)
    if c.index is not None:
        ref, _ = make_consistent(ref, c.index, c.cfg.reference.T, c.consistency)
    return ref


def policy_reference(
    c: StepConstants, command: torch.Tensor, gait: GaitState, ref: Reference
) -> Reference:
    """The reference the action offset and the observations read: the reward's ``ref``, or
    the flat reference where ``policy_reference`` is ``"flat"`` (``EnvConfig``)."""
    if c.cfg.policy_reference == "flat" and c.index is not None:
        return flat_reference(command, gait, c.cfg.reference)
    return ref


def outputs_and_reference(
    c: StepConstants, qpos, qvel, sensordata, command: torch.Tensor, gait: GaitState
) -> tuple[SimOutputs, Reference]:
    """:func:`read_outputs` and :func:`reference` (after resets)."""
    return read_outputs(c, qpos, qvel, sensordata), reference(c, command, gait)


def _advance(c: StepConstants, s: StepState, out: SimOutputs, u_cmd: torch.Tensor):
    """Gait (a stance switch lands the swing foot where it actually is) and commands."""
    cfg = c.cfg
    swing_pos = s.gait.swing_of(out.sole_pos_w)
    swing_yaw = proprio.base_yaw(s.gait.swing_of(out.sole_quat_w))
    yaw = proprio.base_yaw(out.base_quat_w)
    switched = s.gait.phase_time + cfg.control_dt >= cfg.reference.T
    gait = s.gait.advance(cfg.control_dt, cfg.reference, swing_pos, swing_yaw)
    cstate, command = cmds.updated(
        s.command_state, cfg.control_dt, out.base_pos_w[:, :2], yaw, cfg.commands, u_cmd,
        headings=cfg.commands.heading_fraction > 0 or cfg.curriculum.aligned_start_fraction > 0,
    )  # fmt: skip
    # A vector, not a path length: commands that turn back or reverse ask for less distance
    # from the spawn, and the curriculum compares that distance with the one walked.
    commanded = s.commanded_xy_w + rotate_xy(yaw, command[:, :2]) * cfg.control_dt
    heading = heading_target(c, s.heading_w, command, yaw)
    return gait, cstate, command, commanded, heading, switched


def heading_target(c: StepConstants, heading_w, command, yaw) -> torch.Tensor:
    """The heading target one control step on: ``+ omega_cmd dt``, then pulled back to within
    ``heading_lag_rad`` of the measured yaw (a push that turns the robot is not undone later)."""
    lag = c.cfg.rewards.heading_lag_rad
    target = heading_w + command[:, 2] * c.cfg.control_dt
    err = wrap_to_pi(yaw - target)
    return yaw - err.clamp(-lag, lag)


def _terminations(c: StepConstants, out: SimOutputs, diverged, episode_length):
    cfg = c.cfg
    ground = proprio.ground_height(c.heightfield, out.base_pos_w[:, :2])
    grav_b = proprio.projected_gravity_b(out.base_quat_w)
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
    legs = g1.LEGS_SLICE
    return zero_action_targets(
        c.default_joint_pos, ref, c.kin, c.feedforward, c.held_shoulder_ids,
        torch.arange(legs.start, legs.stop, device=c.default_joint_pos.device),
    )  # fmt: skip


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
    return driven_targets(base, actions, c.actuated_ids, c.action_scale)


def rewards_and_clf(c: StepConstants, s: StepState, x: dict, qpos, qvel, has_prev: torch.Tensor):
    """The CLF terms of the step's outputs, then every weighted reward term of the config's list.

    Args:
        c: Step constants. s: Buffers before the step (its ``V_prev``).
        x: The :class:`~training.reward_terms.RewardInputs` fields but ``c`` and ``clf``.
        qpos, qvel: Backend state, float32. has_prev: Whether ``V_prev`` is valid. Shape: (B,).

    Returns:
        ``(terms, clf)``: weighted terms by name ((B,) each), :class:`~torchref.clf.CLFTerms`
        by objective.
    """
    outputs = g1_objective_outputs(x["ref"], c.kin, qpos, qvel)
    clf = c.clf.terms(outputs, s.V_prev, has_prev)
    inputs = reward_terms.RewardInputs(c=c, clf=clf, **x)
    return reward_terms.weighted_terms(inputs), clf


def post_physics(
    c: StepConstants,
    s: StepState,
    qpos: torch.Tensor,
    qvel: torch.Tensor,
    sensordata: torch.Tensor,
    diverged: torch.Tensor,
    targets: torch.Tensor,
    u_cmd: torch.Tensor,
    timer: Callable | None = None,
) -> PostPhysics:
    """Everything of a control step between the physics and the resets.

    Args:
        c: Step constants.
        s: Buffers before the step (``s.actions`` the action of this step, applied).
        qpos, qvel, sensordata: Backend state after the physics (any float dtype).
        diverged: Backend's divergence flags. Shape: (B,), bool.
        targets: Joint position targets of the step. Shape: (B, 29).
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
        x = {"out": out, "ref": ref, "gait": gait, "command": command, "heading_w": heading,
             "targets": targets, "actions": s.actions, "last_actions": s.last_actions,
             "failed": failed, "switched": switched}  # fmt: skip
        terms, clf = rewards_and_clf(c, s, x, qpos, qvel, has_prev)
    total = torch.stack(list(terms.values())).sum(0)
    reward = torch.where(bad, torch.zeros_like(total), torch.nan_to_num(total))
    sums = {k: (s.episode_sums[k] + v).contiguous() for k, v in terms.items()}
    n_done = dones.to(torch.float32).sum().clamp(min=1.0)
    err = step_logs.tracking_errors(out, ref, gait).mean(0)
    state = dataclasses.replace(
        s,
        gait=gait,
        command_state=cstate,
        command=command,
        commanded_xy_w=commanded,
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
        episode_log={
            **{f"/reward/{k}": (v * dones).sum() / n_done for k, v in sums.items()},
            # Whatever the termination weight (0 in cpu_walk, where no reward shows the falls).
            "/episode/fall_fraction": failed.to(torch.float32).sum() / n_done,
        },
        step_log=step_logs.step_log(out, command, bad, clf, err),
    )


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
        u_noise: Uniform draws for the noise. Shape: (B, sum(obs_terms.noise_sizes)).
        base: Zero-action joint targets (:func:`base_targets`). Shape: (B, 29).

    Returns:
        ``{"policy": (B, 98), "critic": (B, 244)}`` (sizes for the default config; the term
        lists of :class:`~training.config.ObservationConfig` give the layouts).
    """
    x = obs_terms.ObsInputs(c=c, out=out, ref=ref, gait=gait, actions=actions, command=command,
                            base=base)  # fmt: skip
    return obs_terms.policy_and_critic(x, joint_offset, u_noise)


def spawn_height(heightfield, xy: torch.Tensor, clearance_m: float) -> torch.Tensor:
    """Highest terrain on a 3 x 3 stencil of half side ``clearance_m`` around each spawn point
    (the height under it when 0). Shape: (B, 2) -> (B,)."""
    if clearance_m == 0.0 or heightfield is None:
        return proprio.ground_height(heightfield, xy)
    d = torch.tensor([-clearance_m, 0.0, clearance_m], dtype=xy.dtype, device=xy.device)
    offsets = torch.stack(torch.meshgrid(d, d, indexing="ij"), dim=-1).reshape(-1, 2)
    pts = (xy[:, None, :] + offsets[None]).reshape(-1, 2)
    return proprio.ground_height(heightfield, pts).view(xy.shape[0], -1).amax(dim=-1)


def spawn_half_range(spawn, u_wide: torch.Tensor) -> torch.Tensor:
    """Half side of each reset's spawn square (m): the wide one for the ``wide_spawn_fraction``
    of draws below it, the narrow one otherwise. Shape: (B, 1) -> (B, 1)."""
    wide = u_wide < spawn.wide_spawn_fraction
    return torch.where(wide, spawn.wide_spawn_half_range_m, spawn.spawn_half_range_m).to(u_wide)


def reset_state(
    c: StepConstants,
    s: StepState,
    mask: torch.Tensor,
    levels: torch.Tensor,
    u: torch.Tensor,
) -> ResetResult:
    """Restart the envs where ``mask`` is True: spawn on their terrain tile at a random pose, on
    the reference (a bank state at its phase and command) or standing; fresh gait, command,
    randomised joint offsets and push timer; zero actions, cleared episode sums and CLF history.

    Args:
        c: Step constants. s: Buffers before the reset.
        mask: Envs to reset. Shape: (B,), bool.
        levels: Terrain level of each env (after the curriculum update). Shape: (B,), long.
        u: Uniform draws. Shape: (B, RESET_UNIFORMS).
    """
    cfg, B = c.cfg, mask.shape[0]
    d = reset_draws(u)
    if c.origins_w is not None:
        origin_xy = c.origins_w[levels, c.cols][:, :2]
    else:
        origin_xy = torch.zeros(B, 2, dtype=u.dtype, device=u.device)
    spawn = cfg.curriculum
    aligned = d["aligned"][:, 0] < spawn.aligned_start_fraction
    half = torch.where(
        aligned[:, None], spawn.spawn_half_range_m, spawn_half_range(spawn, d["wide"])
    )
    xy = origin_xy + (2.0 * d["xy"] - 1.0) * half
    yaw = torch.where(
        aligned,
        aligned_yaw(d["yaw"][:, 0], spawn.aligned_yaw_noise_rad),
        (2.0 * d["yaw"][:, 0] - 1.0) * math.pi,
    )
    ground = spawn_height(c.heightfield, xy, spawn.spawn_clearance_m)
    qpos, qvel, phase, side, bank_cmd, on_bank = start_pose(
        c, xy, yaw, ground, d["bank"][:, 0], d["phase"][:, 0] * (0.999 * cfg.reference.T),
        d["side"][:, 0] < 0.5, d["stand"][:, 0], standing=aligned,
    )  # fmt: skip
    fresh = GaitState.standing(B, cfg.reference, base_xy_w=xy, base_yaw_w=yaw, ground_z_w=ground,
                               stance_left=side, phase_time=phase, device=u.device)  # fmt: skip
    cstate = cmds.resampled(s.command_state, mask, xy, cfg.commands, d["command"])
    if bank_cmd is not None:
        # The first command of an episode is the one the start state was solved for.
        take = mask & on_bank
        cstate = dataclasses.replace(
            cstate,
            mode=torch.where(take, cmds.VELOCITY, cstate.mode),
            velocity=torch.where(take[:, None], bank_cmd, cstate.velocity),
        )
    if spawn.aligned_start_fraction > 0:  # static
        lo, hi = spawn.aligned_vx
        vx = lo + (hi - lo) * d["command"][:, 1]  # the v_x draw: resampled's is replaced here
        cstate = cmds.held_heading(cstate, mask & aligned, yaw, vx, cfg.episode_s)
    command = torch.where(mask[:, None], cstate.velocity, s.command)
    command = command * (cstate.mode != cmds.STAND)[:, None]
    restarted = {}
    r = cfg.randomization
    if r.enabled:
        lo, hi = r.push_interval_s
        restarted["joint_offset"] = (2.0 * d["joint_offset"] - 1.0) * r.joint_offset
        restarted["push_timer"] = lo + (hi - lo) * d["push"][:, 0]
    state = s.reset_where(
        mask, gait=fresh, commanded_xy_w=0.0, heading_w=proprio.base_yaw(qpos[:, 3:7]),
        episode_length=0, has_prev=False, episode_sums=0.0, spawn_xy=xy, actions=0.0,
        last_actions=0.0, aligned_start=aligned, **restarted,
    )  # fmt: skip
    state = dataclasses.replace(state, command_state=cstate, command=command)
    return ResetResult(state=state, qpos=qpos, qvel=qvel)
