"""The reward as data: a tuple of :class:`RewardTerm` (name, function, weight), the mjlab way.

:attr:`training.config.RewardConfig.terms` holds the list; the env derives the reward names, the
episode sums and the logs from it, and :func:`weighted_terms` evaluates it inside the step
graph. Each term function takes one :class:`RewardInputs` and returns its unweighted value,
``(num_envs,)`` (or, for the CLF term, one such tensor per objective). The built-in terms read
their weights from the float fields of :class:`~training.config.RewardConfig` (``weight`` names
the field), so the variants' factory functions set plain numbers; an added term may give its
weight as a number.

Add a term: a function at module level (a checkpoint stores it by its importable name,
:mod:`training.function_refs`; a lambda is refused when the run starts)::

    def feet_far(x: RewardInputs) -> torch.Tensor:
        return my_term(x.out)  # (num_envs,)

    cfg.rewards.terms += (RewardTerm("feet_far", feet_far, weight=-0.5),)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from torchref import proprio
from torchref.angles import rotate_xy, wrap_to_pi
from torchref.robots import g1
from training import rewards
from training.terms import RewardTerm

if TYPE_CHECKING:  # annotations only
    from torchref.clf import CLFTerms
    from torchref.gait import GaitState
    from torchref.reference import Reference
    from training.config import RewardConfig
    from training.step_types import SimOutputs, StepConstants


@dataclass(frozen=True)
class RewardInputs:
    """Everything a reward term may read at one control step (after the physics)."""

    c: StepConstants
    """Step constants (``c.cfg.rewards`` holds the kernels' scales)."""
    out: SimOutputs
    """Measured outputs."""
    ref: Reference
    """Reference at the new phase."""
    gait: GaitState
    """Gait state after the step."""
    command: torch.Tensor
    """SE(2) command. Shape: (B, 3)."""
    heading_w: torch.Tensor
    """Integrated yaw-rate command (rad). Shape: (B,)."""
    targets: torch.Tensor
    """Joint position targets of the step. Shape: (B, 29)."""
    actions: torch.Tensor
    """This action. Shape: (B, n_a)."""
    last_actions: torch.Tensor
    """The previous action. Shape: (B, n_a)."""
    failed: torch.Tensor
    """Episode ended by a fall or tilt. Shape: (B,), bool."""
    switched: torch.Tensor
    """The gait switched stance in this step (``gait`` holds the new stance). Shape: (B,), bool."""
    clf: dict[str, CLFTerms]
    """The CLF terms of each objective (:meth:`torchref.clf.G1CLFReward.terms`)."""


def term_weight(term: RewardTerm, rc: RewardConfig) -> float:
    """The weight of ``term`` under ``rc``."""
    return float(getattr(rc, term.weight) if isinstance(term.weight, str) else term.weight)


def active_terms(rc: RewardConfig) -> tuple[RewardTerm, ...]:
    """The terms of ``rc.terms`` that are computed (all but optional ones weighted 0), in order."""
    return tuple(t for t in rc.terms if not t.optional or term_weight(t, rc) != 0.0)


def reward_names(rc: RewardConfig, clf_objectives: Sequence[str]) -> list[str]:
    """Names of the logged reward terms, in summation order."""
    names = []
    for t in active_terms(rc):
        names += [f"{t.name}_{k}" for k in clf_objectives] if t.per_clf_objective else [t.name]
    return names


def weighted_terms(x: RewardInputs) -> dict[str, torch.Tensor]:
    """Every active term times its weight (and the control period where ``per_second``).

    Returns:
        Name -> (B,), in :func:`reward_names` order.
    """
    rc, dt = x.c.cfg.rewards, x.c.cfg.control_dt
    terms = {}
    for t in active_terms(rc):
        w, value = term_weight(t, rc), t.func(x)
        items = value.items() if isinstance(value, dict) else [(None, value)]
        for key, v in items:
            v = w * v
            terms[t.name if key is None else f"{t.name}_{key}"] = v * dt if t.per_second else v
    return terms


# --- the built-in terms -----------------------------------------------------------------------


def _velocity(out: SimOutputs) -> tuple[torch.Tensor, torch.Tensor]:
    return proprio.command_frame_velocity(out.base_quat_w, out.base_lin_vel_w, out.base_ang_vel_b)


def action_rate(x: RewardInputs) -> torch.Tensor:
    """``||a_t - a_{t-1}||^2``."""
    return rewards.action_rate(x.actions, x.last_actions)


def action_norm(x: RewardInputs) -> torch.Tensor:
    """``||a_t||^2``: with the ``reference`` action offset, how far the policy moves the driven
    joints off the reference's leg IK."""
    return rewards.action_norm(x.actions)


def torques(x: RewardInputs) -> torch.Tensor:
    """``||tau||^2`` of the PD torques the step's targets produce at the measured state."""
    c, out = x.c, x.out
    tau = rewards.pd_torques(x.targets, out.joint_pos, out.joint_vel, c.kp, c.kd, c.torque_limit)
    return rewards.torques_sq(tau)


def joint_limits(x: RewardInputs) -> torch.Tensor:
    """Summed distance beyond 95 % of the joint ranges (rad)."""
    return rewards.joint_limit_violation(x.out.joint_pos, x.c.joint_lower, x.c.joint_upper)


def self_collision(x: RewardInputs) -> torch.Tensor:
    """Number of contacts inside the robot."""
    return rewards.self_collision(x.out.self_contacts)


def clf(x: RewardInputs) -> dict[str, torch.Tensor]:
    """``r = w_1 r_V + w_2 r_Vdot`` of each CLF objective (paper Sec. IV-A)."""
    return {name: t.r for name, t in x.clf.items()}


def stance_pos(x: RewardInputs) -> torch.Tensor:
    """The stance sole stays where it landed."""
    p = x.gait.stance_of(x.out.sole_pos_w)
    return rewards.stance_position(p, x.gait.stance_pos_w, x.c.cfg.rewards.stance_pos_sigma_m)


def stance_vel(x: RewardInputs) -> torch.Tensor:
    """The stance sole does not slip."""
    return rewards.stance_velocity(
        x.gait.stance_of(x.out.sole_vel_w), x.c.cfg.rewards.stance_vel_sigma
    )


def swing_pos(x: RewardInputs) -> torch.Tensor:
    """The swing sole follows the reference's swing path (the swing hull on terrain)."""
    p = x.gait.swing_of(x.out.sole_pos_w)
    return rewards.swing_position(p, x.ref.swing_pos_w, x.c.cfg.rewards.swing_pos_sigma_m)


def swing_land(x: RewardInputs) -> torch.Tensor:
    """The swing sole is on the reference's path, to a few centimetres, where it lands."""
    rc = x.c.cfg.rewards
    p = x.gait.swing_of(x.out.sole_pos_w)
    return rewards.landing_position(
        p, x.ref.swing_pos_w, _phase_fraction(x), rc.swing_land_from, rc.swing_land_sigma_m
    )


def toe_stub(x: RewardInputs) -> torch.Tensor:
    """Toes and heels stubbed into risers (:func:`training.rewards.toe_stub`)."""
    rc = x.c.cfg.rewards
    return rewards.toe_stub(
        x.c.heightfield, x.out.sole_pos_w, x.out.sole_quat_w, g1.FOOT_TOE_M, g1.FOOT_HEEL_M,
        rc.toe_stub_tolerance_m, rc.toe_stub_depth_m,
    )  # fmt: skip


def contact_schedule(x: RewardInputs) -> torch.Tensor:
    """Contacts that follow the gait clock."""
    window = x.c.cfg.rewards.swing_clear_window
    return rewards.contact_schedule(
        x.out.foot_contact, x.gait.stance_left, _phase_fraction(x), window
    )


def _phase_fraction(x: RewardInputs) -> torch.Tensor:
    """Time since the stance switch over the step period. Shape: (B,)."""
    return x.gait.phase_time / float(x.c.cfg.reference.T)


def track_lin_vel(x: RewardInputs) -> torch.Tensor:
    """Kernel of the xy velocity error against the command, in the yaw frame or in the heading
    target's (``RewardConfig.track_lin_vel_frame``)."""
    rc = x.c.cfg.rewards
    if rc.track_lin_vel_frame == "heading":
        v_xy = rotate_xy(-x.heading_w, x.out.base_lin_vel_w[:, :2])
    else:
        v_xy, _ = _velocity(x.out)
    return rewards.kernel(v_xy - x.command[:, :2], rc.track_sigma)


def track_yaw_rate(x: RewardInputs) -> torch.Tensor:
    """Kernel of the world yaw-rate error against the command."""
    _, wz = _velocity(x.out)
    return rewards.kernel((wz - x.command[:, 2])[:, None], x.c.cfg.rewards.track_yaw_sigma)


def track_heading(x: RewardInputs) -> torch.Tensor:
    """Kernel of the yaw error against the integrated yaw-rate command: drift shows here even
    where the stepping wobble hides it in the instantaneous yaw rate."""
    err = wrap_to_pi(proprio.base_yaw(x.out.base_quat_w) - x.heading_w)[:, None]
    return rewards.kernel(err, x.c.cfg.rewards.track_heading_sigma)


def _height_gained(x: RewardInputs, platform_side: float) -> torch.Tensor:
    """Terrain height gained from the old to the new stance foot at a stance switch (m), on
    the tiles whose spawn platform is their lowest (``platform_side`` -1) or highest (+1) level
    (:attr:`~training.step_types.StepConstants.platform_side`); 0 elsewhere and between
    switches.

    The gait lands the swing foot where it is measured and the old stance foot becomes the
    swing foot's start, so over an episode the sum telescopes to the terrain height under the
    last stance foot minus the first's, whatever the path.
    """
    c = x.c
    if c.heightfield is None or c.platform_side is None:
        return torch.zeros_like(x.failed, dtype=torch.float32)
    new = proprio.ground_height(c.heightfield, x.gait.stance_pos_w[:, :2])
    old = proprio.ground_height(c.heightfield, x.gait.swing_start_pos_w[:, :2])
    paid = x.switched & (c.platform_side == platform_side)
    return torch.where(paid, new - old, torch.zeros_like(new))


def climb_height(x: RewardInputs) -> torch.Tensor:
    """Height climbed at a stance switch on the tiles whose platform is their lowest level
    (walking out of them climbs; :func:`_height_gained`): it pays the flight climbed once."""
    return _height_gained(x, -1.0)


def descend_height(x: RewardInputs) -> torch.Tensor:
    """Height descended at a stance switch on the tiles whose platform is their highest level
    (walking off them descends; :func:`_height_gained`, negated): the mirror of
    :func:`climb_height`, so that going down a flight is paid as going up one is."""
    return -_height_gained(x, 1.0)


def termination(x: RewardInputs) -> torch.Tensor:
    """1 at a fall (not at a timeout)."""
    return rewards.termination(x.failed)


def default_terms() -> tuple[RewardTerm, ...]:
    """The built-in terms, weights from the :class:`~training.config.RewardConfig` fields of the
    same name (the CLF's from ``clf_scale``): regularisers, the paper's CLF rewards, the dense
    stance and tracking kernels and the climbing and descending rewards (off by default), the
    fall penalty."""
    per_second = (action_rate, torques, joint_limits, self_collision)
    dense = (
        stance_pos, stance_vel, swing_pos, swing_land, toe_stub, contact_schedule,
        track_lin_vel, track_yaw_rate, track_heading, action_norm,
    )  # fmt: skip
    return (
        *(RewardTerm(f.__name__, f, f.__name__, optional=False) for f in per_second),
        RewardTerm("clf", clf, "clf_scale", optional=False, per_clf_objective=True),
        *(RewardTerm(f.__name__, f, f.__name__) for f in dense),
        RewardTerm("climb_height", climb_height, "climb_height", per_second=False),
        RewardTerm("descend_height", descend_height, "descend_height", per_second=False),
        RewardTerm("termination", termination, "termination", optional=False, per_second=False),
    )
