"""Inverse kinematics of the G1 in torch: leg IK, velocity IK and a state on a reference.

The problem is built separately from its solution, as in mink
(https://github.com/kevinzakka/mink), where tasks supply errors and Jacobians and one solver
turns them into a step:

* :func:`build_leg_problem` turns an :class:`IKTarget` (pelvis pose, both sole poses and the
  waist/arm angles, world frame) into a :class:`LegIKProblem`: weighted sole-pose residuals of
  the 12 leg joints with their Jacobians, the joint box and the start configurations;
* :func:`solve_lm` runs batched, projected Levenberg-Marquardt on such a problem;
* :func:`ik` checks its inputs and composes the two (best start per leg, full ``qpos``, a
  converged mask); :func:`ik_unchecked` skips the checks for hot loops.

The pelvis pose and the waist/arm joints do not move the soles, so they are copied from the
target; the legs hang from the pelvis, so they are solved in the pelvis frame, each leg on its
own. :func:`velocity_ik` gives the leg rates of desired sole twists, :func:`reference_state` a
full MuJoCo state exactly on a locomotion reference (episode starts, dashboards).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from torchref.exceptions import ConfigError
from torchref.g1_outputs import upper_joint_reference
from torchref.gait import per_foot
from torchref.robots import g1
from torchref.rotations import (
    matrix_to_quat,
    rpy_rate_to_omega_w,
    rpy_to_matrix,
    so3_log,
    yaw_to_matrix,
)
from torchref.validation import check_finite, check_same_batch, check_tensor

if TYPE_CHECKING:
    from torchref.kinematics import G1Kinematics
    from torchref.reference import Reference

# Leg joints are handled as a (2, 6) block [left, right] and qpos/qvel are rebuilt as
# [base, legs, upper]: both rely on g1's hinge order (left leg, right leg, waist and arms).
_LEG_QVEL = tuple(
    slice(g1.HINGE_QVEL_START + s.start, g1.HINGE_QVEL_START + s.stop) for s in g1.LEG_SLICES
)
"""``qvel`` (and Jacobian) columns of the leg hinges ``(left, right)``."""


@dataclass
class IKTarget:
    """Task-space target of the leg IK (world frame).

    Attributes:
        pelvis_pos_w: Pelvis origin. Shape: (B, 3).
        pelvis_rot_w: Pelvis orientation. Shape: (B, 3, 3).
        sole_pos_w: Sole origins ``[left, right]``. Shape: (B, 2, 3).
        sole_rot_w: Sole orientations ``[left, right]``. Shape: (B, 2, 3, 3).
        upper_joints: Waist (3) then arm (14) joint angles, ``g1.UPPER_JOINTS``. Shape: (B, 17).
    """

    pelvis_pos_w: torch.Tensor
    pelvis_rot_w: torch.Tensor
    sole_pos_w: torch.Tensor
    sole_rot_w: torch.Tensor
    upper_joints: torch.Tensor


@dataclass
class IKConfig:
    """Settings of the batched Levenberg-Marquardt leg IK."""

    iterations: int = 40
    """Fixed number of LM iterations (one FK + Jacobian each); no early exit, no host sync."""
    pos_tol: float = 1e-3
    """Sole position error (m) at or below which an env counts as converged."""
    rot_tol: float = 1e-3
    """Sole orientation error (rad) at or below which an env counts as converged."""
    rot_weight: float = 0.3
    """Weight (m/rad) of orientation residuals against position residuals in the LM cost."""
    damping: float = 1e-3
    """Initial Levenberg damping lambda (added to J^T J as lambda * I)."""
    damping_min: float = 1e-9
    """Lower bound on lambda; keeps every normal-equation matrix positive definite."""
    damping_max: float = 1e3
    """Upper bound on lambda."""
    max_step: float = 0.5
    """Largest joint change per iteration (rad, infinity norm per leg)."""
    seeds: int = 8
    """Start configurations solved in parallel per env (best one kept per leg); >= 1."""


@dataclass
class IKResult:
    """Output of :func:`ik`.

    Attributes:
        qpos: Full configuration (MuJoCo order); legs solved, rest copied from the target.
            Shape: (B, 36).
        converged: Both soles within tolerance. Shape: (B,).
        pos_err: Sole position error norms ``[left, right]`` (m). Shape: (B, 2).
        rot_err: Sole orientation error angles ``[left, right]`` (rad). Shape: (B, 2).
    """

    qpos: torch.Tensor
    converged: torch.Tensor
    pos_err: torch.Tensor
    rot_err: torch.Tensor


# --- the problem ------------------------------------------------------------------------


@dataclass
class LegIKProblem:
    """Box-constrained weighted least squares of the leg joints, one per (env, start) and leg.

    Minimise ``||weights * r(q)||^2`` over ``lower <= q <= upper``, with ``r(q)`` the sole
    position and orientation errors ``[p_t - p(q), log(R_t R(q)^T)]`` in the pelvis frame.

    Attributes:
        pos_target: Sole positions ``p_t`` in the pelvis frame, env-major then start
            (``N = B * starts``). Shape: (N, 2, 3).
        rot_target: Sole orientations ``R_t`` in the pelvis frame. Shape: (N, 2, 3, 3).
        weights: Residual weights: 1 on positions, ``IKConfig.rot_weight`` on orientations.
            Shape: (6,).
        lower: Joint lower limits ``[left, right]``. Shape: (2, 6).
        upper: Joint upper limits. Shape: (2, 6).
        q_start: Start configurations (projected into the box by the solver). Shape: (N, 2, 6).
        starts: Start configurations per env.
        chain: Sole poses and Jacobians of leg joints,
            :meth:`~torchref.kinematics.G1Kinematics.leg_chain_unchecked`.
    """

    pos_target: torch.Tensor
    rot_target: torch.Tensor
    weights: torch.Tensor
    lower: torch.Tensor
    upper: torch.Tensor
    q_start: torch.Tensor
    starts: int
    chain: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]

    def residual(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Sole-pose residuals at ``q`` and the Jacobian of the poses they measure.

        Args:
            q: Leg joints. Shape: (N, 2, 6).

        Returns:
            ``(r, J)`` with ``r = target - y(q)`` and ``J = dy/dq``, so a Gauss-Newton step
            solves ``J dq = r``. Shapes: (N, 2, 6), (N, 2, 6, 6).
        """
        R_s, p_s, J = self.chain(q)
        rot = so3_log(self.rot_target @ R_s.transpose(-1, -2))
        return torch.cat([self.pos_target - p_s, rot], dim=-1), J


def build_leg_problem(
    kin: G1Kinematics, target: IKTarget, cfg: IKConfig, q_init: torch.Tensor | None = None
) -> LegIKProblem:
    """The leg IK problem of ``target`` (no input checks).

    Args:
        kin: Kinematics of the target's device and dtype.
        target: Task-space target, see :class:`IKTarget`.
        cfg: ``rot_weight`` and ``seeds`` are read here.
        q_init: Extra start ``[left 6, right 6]``, tried before the ``cfg.seeds`` fixed ones.
            Shape: (B, 12).

    Returns:
        :class:`LegIKProblem` with ``starts = cfg.seeds`` (+ 1 with ``q_init``).
    """
    B = target.pelvis_pos_w.shape[0]
    R_pel = target.pelvis_rot_w
    # Sole targets in the pelvis frame: the legs hang from the pelvis only.
    p_t = (
        R_pel.transpose(-1, -2)[:, None]
        @ (target.sole_pos_w - target.pelvis_pos_w[:, None]).unsqueeze(-1)
    ).squeeze(-1)
    R_t = R_pel.transpose(-1, -2)[:, None] @ target.sole_rot_w
    seeds = _ik_seeds(kin, cfg.seeds)  # (S, 2, 6)
    if q_init is not None:
        seeds = torch.cat([q_init.reshape(B, 1, 2, 6), seeds.expand(B, -1, -1, -1)], dim=1)
    else:
        seeds = seeds.expand(B, -1, -1, -1)
    S = seeds.shape[1]
    lo, hi = _leg_box(kin)
    w = torch.ones(6, dtype=kin.dtype, device=kin.device)
    w[3:] = cfg.rot_weight
    return LegIKProblem(
        pos_target=p_t.repeat_interleave(S, 0),
        rot_target=R_t.repeat_interleave(S, 0),
        weights=w,
        lower=lo,
        upper=hi,
        q_start=seeds.reshape(B * S, 2, 6),
        starts=S,
        chain=kin.leg_chain_unchecked,
    )


# --- the solver -------------------------------------------------------------------------


@dataclass
class LMSolution:
    """Best iterate of :func:`solve_lm` per problem row and leg.

    Attributes:
        q: Joints. Shape: (N, 2, 6).
        residual: Unweighted residual at ``q``. Shape: (N, 2, 6).
        cost: Weighted squared residual norm at ``q``. Shape: (N, 2).
    """

    q: torch.Tensor
    residual: torch.Tensor
    cost: torch.Tensor


def solve_lm(problem: LegIKProblem, cfg: IKConfig) -> LMSolution:
    """Projected Levenberg-Marquardt, batched, a fixed ``cfg.iterations`` steps.

    Each step solves ``(J_w^T J_w + lambda I) dq = J_w^T r_w`` (``_w``: weighted), clamps
    ``dq`` to ``cfg.max_step`` (infinity norm) and projects ``q + dq`` into the joint box. A row
    and leg keeps the step only where it lowers the cost, with its own damping (/3 on accept,
    x4 on reject, within ``[damping_min, damping_max]``). No Python branch depends on tensor
    values, so the solve never synchronises with the device; a singular or NaN step is a zero
    step (``solve_ex`` + ``nan_to_num``), so the result is never NaN.

    Args:
        problem: The problem, see :class:`LegIKProblem`.
        cfg: ``iterations``, ``damping``, ``damping_min``, ``damping_max`` and ``max_step``.

    Returns:
        :class:`LMSolution`.
    """
    w, lo, hi = problem.weights, problem.lower, problem.upper
    q_best = torch.minimum(torch.maximum(problem.q_start, lo), hi)
    eye = torch.eye(q_best.shape[-1], dtype=q_best.dtype, device=q_best.device)
    err_best, J_best = problem.residual(q_best)
    cost_best = ((err_best * w) ** 2).sum(-1)  # (N, 2): legs are solved independently
    lam = torch.full_like(cost_best, cfg.damping)
    for _ in range(cfg.iterations):
        Jw = J_best * w[:, None]
        A = Jw.transpose(-1, -2) @ Jw + lam[..., None, None] * eye
        g = (Jw.transpose(-1, -2) @ (err_best * w).unsqueeze(-1)).squeeze(-1)
        dq = torch.nan_to_num(torch.linalg.solve_ex(A, g)[0], nan=0.0, posinf=0.0, neginf=0.0)
        scale = (cfg.max_step / dq.abs().amax(-1, keepdim=True).clamp_min(1e-12)).clamp(max=1.0)
        q_new = torch.minimum(torch.maximum(q_best + dq * scale, lo), hi)
        err_new, J_new = problem.residual(q_new)
        cost_new = ((err_new * w) ** 2).sum(-1)
        better = cost_new < cost_best  # per row and leg; NaN never counts as better
        q_best = torch.where(better[..., None], q_new, q_best)
        err_best = torch.where(better[..., None], err_new, err_best)
        J_best = torch.where(better[..., None, None], J_new, J_best)
        cost_best = torch.where(better, cost_new, cost_best)
        lam = torch.where(better, lam / 3.0, lam * 4.0).clamp(cfg.damping_min, cfg.damping_max)
    return LMSolution(q=q_best, residual=err_best, cost=cost_best)


# --- leg IK -----------------------------------------------------------------------------


def ik(
    kin: G1Kinematics,
    target: IKTarget,
    cfg: IKConfig | None = None,
    q_init: torch.Tensor | None = None,
) -> IKResult:
    """Leg IK: joint angles placing both soles at their targets (checked entry point).

    The pelvis pose and the waist/arm joints are taken from ``target`` as they are; the 12 leg
    joints come from :func:`solve_lm` on :func:`build_leg_problem`, the best start kept per
    leg. Never synchronises with the device after the input checks.

    Args:
        kin: Kinematics of the target's device and dtype.
        target: Task-space target, see :class:`IKTarget`.
        cfg: Solver settings.
        q_init: Initial leg joints ``[left 6, right 6]``, tried besides the fixed starts (a
            slight crouch and draws over the joint box). Shape: (B, 12).

    Returns:
        :class:`IKResult`; ``converged`` is False where a target is out of reach.

    Raises:
        ConfigError: ``cfg`` has iterations < 1, seeds < 1, damping_min <= 0 or max_step <= 0.
        ShapeError, DTypeError, DeviceError, NonFiniteError: a target field or ``q_init``.
    """
    cfg = cfg or IKConfig()
    if cfg.iterations < 1 or cfg.seeds < 1 or cfg.damping_min <= 0 or cfg.max_step <= 0:
        raise ConfigError(
            "IKConfig needs iterations >= 1, seeds >= 1, damping_min > 0, max_step > 0"
        )
    _check(kin, "target.pelvis_pos_w", target.pelvis_pos_w, (None, 3))
    _check(kin, "target.pelvis_rot_w", target.pelvis_rot_w, (None, 3, 3))
    _check(kin, "target.sole_pos_w", target.sole_pos_w, (None, 2, 3))
    _check(kin, "target.sole_rot_w", target.sole_rot_w, (None, 2, 3, 3))
    _check(kin, "target.upper_joints", target.upper_joints, (None, 17))
    check_same_batch(
        pelvis_pos_w=target.pelvis_pos_w,
        pelvis_rot_w=target.pelvis_rot_w,
        sole_pos_w=target.sole_pos_w,
        sole_rot_w=target.sole_rot_w,
        upper_joints=target.upper_joints,
    )
    if q_init is not None:
        _check(kin, "q_init", q_init, (target.pelvis_pos_w.shape[0], 12))
    return ik_unchecked(kin, target, cfg, q_init)


def ik_unchecked(
    kin: G1Kinematics, target: IKTarget, cfg: IKConfig, q_init: torch.Tensor | None = None
) -> IKResult:
    """:func:`ik` without input checks."""
    B = target.pelvis_pos_w.shape[0]
    problem = build_leg_problem(kin, target, cfg, q_init)
    sol = solve_lm(problem, cfg)
    S = problem.starts
    pick = sol.cost.view(B, S, 2).argmin(dim=1)  # best start per env and leg, (B, 2)
    at = pick[:, None, :, None].expand(B, 1, 2, 6)
    q_legs = torch.gather(sol.q.view(B, S, 2, 6), 1, at)[:, 0]
    err = torch.gather(sol.residual.view(B, S, 2, 6), 1, at)[:, 0]
    quat = matrix_to_quat(target.pelvis_rot_w)
    qpos = torch.cat([target.pelvis_pos_w, quat, q_legs.reshape(B, 12), target.upper_joints], 1)
    pos_err = err[..., :3].norm(dim=-1)
    rot_err = err[..., 3:].norm(dim=-1)
    converged = ((pos_err <= cfg.pos_tol) & (rot_err <= cfg.rot_tol)).all(-1)
    return IKResult(qpos=qpos, converged=converged, pos_err=pos_err, rot_err=rot_err)


def velocity_ik(
    kin: G1Kinematics,
    qpos: torch.Tensor,
    base_qvel: torch.Tensor,
    sole_twist_w: torch.Tensor,
    upper_qvel: torch.Tensor,
    damping: float = 1e-10,
) -> torch.Tensor:
    """Leg joint rates giving both soles a desired world twist (checked entry point).

    Solves ``J_leg qd_leg = twist - J_base base_qvel`` per leg by damped least squares
    (exact away from singularities, finite at them).

    Args:
        kin: Kinematics of the inputs' device and dtype.
        qpos: Configuration. Shape: (B, 36).
        base_qvel: ``qvel[0:6]``: world linear, BODY angular pelvis velocity. Shape: (B, 6).
        sole_twist_w: Desired ``[v_w, omega_w]`` of ``[left, right]`` soles. Shape: (B, 2, 6).
        upper_qvel: Waist and arm joint rates. Shape: (B, 17).
        damping: Levenberg damping of the 6x6 solves.

    Returns:
        Full MuJoCo ``qvel``. Shape: (B, 35).
    """
    kin.check_qpos(qpos)
    _check(kin, "base_qvel", base_qvel, (None, 6))
    _check(kin, "sole_twist_w", sole_twist_w, (None, 2, 6))
    _check(kin, "upper_qvel", upper_qvel, (None, 17))
    check_same_batch(
        qpos=qpos, base_qvel=base_qvel, sole_twist_w=sole_twist_w, upper_qvel=upper_qvel
    )
    R_w, p_w = kin.forward_unchecked(qpos)
    J = kin.jacobian_unchecked(R_w, p_w, kin.frame_spec(list(g1.SOLE_FRAMES)))
    J_base = J[..., : g1.HINGE_QVEL_START]
    rhs = sole_twist_w - (J_base @ base_qvel[:, None, :, None]).squeeze(-1)
    J_leg = torch.stack([J[:, side, :, cols] for side, cols in enumerate(_LEG_QVEL)], dim=1)
    Jt = J_leg.transpose(-1, -2)  # (B, 2, 6, 6)
    eye = torch.eye(6, dtype=kin.dtype, device=kin.device)
    A = Jt @ J_leg + damping * eye
    qd = torch.linalg.solve_ex(A, (Jt @ rhs.unsqueeze(-1)).squeeze(-1))[0]
    return torch.cat([base_qvel, qd.reshape(-1, 12), upper_qvel], dim=1)


# --- a state on a reference -------------------------------------------------------------


def reference_ik_target(ref: Reference, upper_joints: torch.Tensor | None = None) -> IKTarget:
    """The task-space target of a reference: pelvis at ``com_pos_w`` with the reference yaw and
    zero roll and pitch, the stance sole flat at ``stance_pos_w`` with ``stance_yaw_w``, the
    swing sole at ``swing_pos_w`` with ``swing_rpy_w``.

    Args:
        ref: The reference.
        upper_joints: Waist and arm angles (they do not move the soles); None: zero.
            Shape: (B, 17).
    """
    if upper_joints is None:
        upper_joints = ref.com_pos_w.new_zeros(ref.com_pos_w.shape[0], len(g1.UPPER_JOINTS))
    R_stance = yaw_to_matrix(ref.stance_yaw_w)
    R_swing = rpy_to_matrix(ref.swing_rpy_w)
    return IKTarget(
        pelvis_pos_w=ref.com_pos_w,
        pelvis_rot_w=yaw_to_matrix(ref.pelvis_yaw_w),
        sole_pos_w=per_foot(ref.stance_pos_w, ref.swing_pos_w, ref.stance_left),
        sole_rot_w=per_foot(R_stance, R_swing, ref.stance_left),
        upper_joints=upper_joints,
    )


def reference_state(
    kin: G1Kinematics, ref: Reference, ik_cfg: IKConfig | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A G1 state that tracks ``ref`` exactly: for episode initialisation and dashboards.

    Pelvis at ``ref.com_pos_w`` with the reference yaw (zero roll and pitch), the stance sole at
    ``ref.stance_pos_w``/``stance_yaw_w``, the swing sole at the swing pose, waist and arms at
    their references (:func:`~torchref.g1_outputs.upper_joint_reference`); legs by :func:`ik`,
    leg rates by :func:`velocity_ik` so that output rates match too (stance sole at rest).
    Uses the ``pelvis_position="pelvis"`` convention of
    :func:`~torchref.g1_outputs.g1_objective_outputs`.

    Args:
        kin: :class:`torchref.kinematics.G1Kinematics` in the reference's dtype and device.
        ref: :class:`torchref.reference.Reference`.
        ik_cfg: :class:`IKConfig` or None for the defaults.

    Returns:
        ``(qpos, qvel, converged)``. Shapes: (B, 36), (B, 35), (B,) bool.
    """
    upper, upper_rate = upper_joint_reference(ref)
    target = reference_ik_target(ref, upper)
    R_pel = target.pelvis_rot_w
    res = ik(kin, target, ik_cfg or IKConfig())
    zero3 = torch.zeros_like(ref.com_pos_w)
    yaw_rate_w = torch.stack([zero3[:, 0], zero3[:, 0], ref.pelvis_yaw_rate], dim=-1)
    omega_pel_b = (R_pel.transpose(-1, -2) @ yaw_rate_w.unsqueeze(-1)).squeeze(-1)
    base = torch.cat([ref.com_vel_w, omega_pel_b], dim=-1)
    tw_sw = torch.cat(
        [ref.swing_vel_w, rpy_rate_to_omega_w(ref.swing_rpy_w, ref.swing_rpy_rate)], -1
    )
    twists = per_foot(torch.zeros_like(tw_sw), tw_sw, ref.stance_left)  # stance sole at rest
    qvel = velocity_ik(kin, res.qpos, base, twists, upper_rate)
    return res.qpos, qvel, res.converged


# --- helpers ----------------------------------------------------------------------------


def _check(kin: G1Kinematics, name: str, x, shape) -> torch.Tensor:
    """Shape, ``kin``'s dtype and device, finite (typed errors naming ``name``)."""
    check_tensor(name, x, shape, device=kin.device, dtype=kin.dtype)
    return check_finite(name, x)


def _leg_box(kin: G1Kinematics) -> tuple[torch.Tensor, torch.Tensor]:
    """Joint limits of the legs ``(lower, upper)``, ``[left, right]``. Shapes: (2, 6), (2, 6)."""
    return _cached(kin, "leg_box", lambda: _stack_leg_box(kin))


def _stack_leg_box(kin: G1Kinematics) -> tuple[torch.Tensor, torch.Tensor]:
    lo = torch.stack([kin.joint_lower[s] for s in g1.LEG_SLICES])
    hi = torch.stack([kin.joint_upper[s] for s in g1.LEG_SLICES])
    return lo, hi


def _ik_seeds(kin: G1Kinematics, n: int) -> torch.Tensor:
    """``n`` deterministic leg start configurations ``(n, 2, 6)``, the first a slight crouch.

    The others are spread over the joint box (a fixed-seed uniform draw, so results are
    reproducible); several starts are what gets LM past joint-limit local minima.
    """
    return _cached(kin, ("seeds", n), lambda: _draw_seeds(kin, n))


def _draw_seeds(kin: G1Kinematics, n: int) -> torch.Tensor:
    lo, hi = (b.cpu() for b in _leg_box(kin))
    crouch = torch.tensor([-0.2, 0.0, 0.0, 0.4, -0.2, 0.0], dtype=lo.dtype).expand(1, 2, 6)
    gen = torch.Generator().manual_seed(0)
    rand = lo + (hi - lo) * torch.rand(max(n - 1, 0), 2, 6, generator=gen, dtype=lo.dtype)
    return torch.cat([crouch, rand], 0)[:n].to(kin.device)


def _cached(kin: G1Kinematics, key, make: Callable):
    """``make()`` once per kinematics model and ``key``: the feedforward solves the leg IK at
    every control step, and drawing the starts on the host and copying them to the device each
    time was work (and a host-to-device copy) per step. Made outside inference mode, so a later
    differentiated call may use them."""
    cache = kin.__dict__.setdefault("_ik_cache", {})
    if key not in cache:
        with torch.inference_mode(False):
            cache[key] = make()
    return cache[key]
