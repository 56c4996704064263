"""Reward terms: free functions returning ``(num_envs,)``. Weights live in
:class:`training.config.RewardConfig`; the environment sums ``weight * term * dt``.

The CLF tracking terms come from :mod:`torchref.clf` (paper Sec. IV-A); the regularisers are
here.
"""

from __future__ import annotations

import torch

from torchref.gait import stance_of, swing_of
from torchref.proprio import ground_height
from torchref.rotations import quat_to_matrix


def action_rate(action: torch.Tensor, last_action: torch.Tensor) -> torch.Tensor:
    """``||a_t - a_{t-1}||^2``. Shapes: (B, n_a) -> (B,)."""
    return (action - last_action).square().sum(dim=-1)


def action_norm(action: torch.Tensor) -> torch.Tensor:
    """``||a_t||^2``. Shapes: (B, n_a) -> (B,)."""
    return action.square().sum(dim=-1)


def pd_torques(
    target: torch.Tensor,
    q: torch.Tensor,
    qd: torch.Tensor,
    kp: torch.Tensor,
    kd: torch.Tensor,
    limit: torch.Tensor,
) -> torch.Tensor:
    """Torques of the position actuators ``clip(kp (target - q) - kd qd, +/- limit)``.

    Args:
        target, q, qd: Shape: (B, n).
        kp, kd, limit: Shape: (n,) or (B, n).

    Returns:
        Shape: (B, n).
    """
    tau = kp * (target - q) - kd * qd
    return torch.maximum(torch.minimum(tau, limit), -limit)


def torques_sq(tau: torch.Tensor) -> torch.Tensor:
    """``||tau||^2``. Shape: (B, n) -> (B,)."""
    return tau.square().sum(dim=-1)


def joint_limit_violation(
    q: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor, soft: float = 0.95
) -> torch.Tensor:
    """Summed distance (rad) beyond the soft limits (``soft`` of the range about its middle).

    Args:
        q: Joint positions. Shape: (B, n).
        lower, upper: Hard limits. Shape: (n,).
        soft: Fraction of the range that is free.

    Returns:
        Shape: (B,).
    """
    mid, half = 0.5 * (lower + upper), 0.5 * (upper - lower) * soft
    return ((mid - half) - q).clamp(min=0).sum(-1) + (q - (mid + half)).clamp(min=0).sum(-1)


def self_collision(num_self_contacts: torch.Tensor) -> torch.Tensor:
    """Number of contacts inside the robot. Shape: (B,)."""
    return num_self_contacts.to(torch.get_default_dtype())


def termination(terminated: torch.Tensor) -> torch.Tensor:
    """1 where the episode ended by a failure (not a timeout). Shape: (B,)."""
    return terminated.to(torch.get_default_dtype())


def kernel(error: torch.Tensor, sigma: float) -> torch.Tensor:
    """``exp(-||error||^2 / sigma^2)`` in (0, 1]. Shape: (B, k) -> (B,)."""
    return torch.exp(-error.square().sum(-1) / sigma**2)


def stance_position(
    stance_sole_w: torch.Tensor, landed_sole_w: torch.Tensor, sigma_m: float
) -> torch.Tensor:
    """The stance sole stays where it landed: ``exp(-||p - p_landed||^2 / sigma^2)``.

    Args:
        stance_sole_w: Measured stance sole. Shape: (B, 3).
        landed_sole_w: The sole where the stance began (the gait's stance foot). Shape: (B, 3).
        sigma_m: Length scale (m).

    Returns:
        Shape: (B,).
    """
    return kernel(stance_sole_w - landed_sole_w, sigma_m)


def swing_position(
    swing_sole_w: torch.Tensor, reference_swing_w: torch.Tensor, sigma_m: float
) -> torch.Tensor:
    """The swing sole follows its reference: ``exp(-||p - p_ref||^2 / sigma^2)``.

    Args:
        swing_sole_w: Measured swing sole. Shape: (B, 3).
        reference_swing_w: The reference's swing sole at the same phase. Shape: (B, 3).
        sigma_m: Length scale (m).

    Returns:
        Shape: (B,).
    """
    return kernel(swing_sole_w - reference_swing_w, sigma_m)


def landing_position(
    swing_sole_w: torch.Tensor,
    reference_swing_w: torch.Tensor,
    phase_fraction: torch.Tensor,
    start: float,
    sigma_m: float,
) -> torch.Tensor:
    """The swing sole follows its reference in the last part of the step, where it lands:
    ``exp(-||p - p_ref||^2 / sigma^2)`` once ``phase_fraction >= start``, else 0.

    Args:
        swing_sole_w: Measured swing sole. Shape: (B, 3).
        reference_swing_w: The reference's swing sole at the same phase. Shape: (B, 3).
        phase_fraction: Time since the stance switch over the step period. Shape: (B,).
        start: Phase fraction from which the kernel pays.
        sigma_m: Length scale (m); a few centimetres, the room a tread leaves the foot.

    Returns:
        Shape: (B,).
    """
    late = (phase_fraction >= start).to(swing_sole_w.dtype)
    return late * swing_position(swing_sole_w, reference_swing_w, sigma_m)


def toe_stub(
    heightfield,
    sole_pos_w: torch.Tensor,
    sole_quat_w: torch.Tensor,
    toe_m: float,
    heel_m: float,
    tolerance_m: float,
    depth_m: float,
) -> torch.Tensor:
    """A toe or heel stubbed into the terrain (a riser): for the toe and heel points of both
    feet (``toe_m`` ahead of and ``heel_m`` behind the sole point along the sole's x axis),
    ``clamp((h(p_xy) - p_z - tolerance) / depth, 0, 1)`` summed, with ``h`` the terrain under
    the point. On a tread the terrain under the toe is the tread (0); a toe against a riser
    stands past the riser's edge below the next tread (up to 1 per point). Stumbles and
    feet on edges are what rough-terrain recipes penalise (Extreme Parkour: -1 each).

    Args:
        heightfield: The terrain (None: the plane z = 0).
        sole_pos_w: Sole points (left, right). Shape: (B, 2, 3).
        sole_quat_w: Sole orientations, wxyz. Shape: (B, 2, 4).
        toe_m, heel_m: The foot's extent ahead of and behind the sole point (m).
        tolerance_m: Depth below the terrain that counts as resting on it (m).
        depth_m: Depth at which a point's term saturates at 1 (m).

    Returns:
        Shape: (B,), in [0, 4].
    """
    x_axis = quat_to_matrix(sole_quat_w)[..., :, 0]  # (B, 2, 3)
    points = torch.stack([sole_pos_w + toe_m * x_axis, sole_pos_w - heel_m * x_axis], dim=2)
    p = points.reshape(-1, 3)
    below = ground_height(heightfield, p[:, :2]) - p[:, 2] - tolerance_m
    return (below / depth_m).clamp(0.0, 1.0).view(sole_pos_w.shape[0], -1).sum(-1)


def stance_velocity(stance_sole_vel_w: torch.Tensor, sigma: float) -> torch.Tensor:
    """The stance sole does not slip: ``exp(-||v||^2 / sigma^2)``. Shape: (B, 3) -> (B,)."""
    return kernel(stance_sole_vel_w, sigma)


def contact_schedule(
    foot_contact: torch.Tensor,
    stance_left: torch.Tensor,
    phase_fraction: torch.Tensor,
    window: tuple[float, float],
) -> torch.Tensor:
    """Contacts that follow the gait clock, in [0, 1]: 0.5 for the stance sole on the ground,
    0.5 for the swing sole off it while the phase is inside ``window`` (near lift-off and
    touchdown either is fine).

    Args:
        foot_contact: Left, right sole touching the ground. Shape: (B, 2), bool.
        stance_left: Shape: (B,), bool.
        phase_fraction: Time since the stance switch over the step period. Shape: (B,).
        window: ``(start, end)`` phase fractions of the swing's airborne part.

    Returns:
        Shape: (B,).
    """
    stance_down = stance_of(foot_contact, stance_left)
    swing_down = swing_of(foot_contact, stance_left)
    airborne = (phase_fraction > window[0]) & (phase_fraction < window[1])
    swing_ok = ~(airborne & swing_down)
    return 0.5 * stance_down.to(phase_fraction.dtype) + 0.5 * swing_ok.to(phase_fraction.dtype)
