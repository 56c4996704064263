"""Batched gait state: phase, stance side and foot poses, advancing with time.

The state is an immutable dataclass of tensors; :meth:`GaitState.advance` and
:meth:`GaitState.reset` return new states, so a rollout stays differentiable and an env's
state can be replaced with a mask without in-place writes.

Stance-side convention: a gait with ``stance_left = False`` (right foot on the ground) is the
paper's first lateral step ``u_{y,1} = v_y T + w`` (the left foot swings to the left); with
``stance_left = True`` the right foot swings by ``u_{y,2} = v_y T - w``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from torchref.angles import rotate_xy
from torchref.exceptions import ConfigError, ShapeError
from torchref.masking import masked_where

if TYPE_CHECKING:
    from torchref.reference import ReferenceConfig


@dataclass(frozen=True)
class GaitState:
    """Gait state of B environments (world frame)."""

    phase_time: torch.Tensor
    """Time since the last stance switch in seconds, in [0, T). Shape: (B,)."""
    stance_left: torch.Tensor
    """True where the left foot is the stance foot. Shape: (B,), bool."""
    stance_pos_w: torch.Tensor
    """Stance sole position in the world. Shape: (B, 3)."""
    stance_yaw_w: torch.Tensor
    """Stance foot yaw in the world in radians. Shape: (B,)."""
    swing_start_pos_w: torch.Tensor
    """Sole position of the swing foot at lift-off. Shape: (B, 3)."""
    swing_start_yaw_w: torch.Tensor
    """Swing foot yaw at lift-off. Shape: (B,)."""

    @property
    def num_envs(self) -> int:
        return self.phase_time.shape[0]

    @property
    def device(self) -> torch.device:
        return self.phase_time.device

    @property
    def dtype(self) -> torch.dtype:
        return self.phase_time.dtype

    def swing_of(self, pair: torch.Tensor) -> torch.Tensor:
        """The swing foot's entry of per-foot values (:func:`swing_of`): (B, 2, ...) -> (B, ...)."""
        return swing_of(pair, self.stance_left)

    def stance_of(self, pair: torch.Tensor) -> torch.Tensor:
        """The stance foot's entry of per-foot values (:func:`stance_of`)."""
        return stance_of(pair, self.stance_left)

    @staticmethod
    def standing(
        num_envs: int,
        cfg: ReferenceConfig,
        *,
        base_xy_w: torch.Tensor | None = None,
        base_yaw_w: torch.Tensor | None = None,
        ground_z_w: torch.Tensor | None = None,
        stance_left: torch.Tensor | None = None,
        phase_time: torch.Tensor | None = None,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> GaitState:
        """Feet side by side, ``cfg.step_width`` apart, centred on ``base_xy_w``.

        Args:
            num_envs: Number of environments B.
            cfg: Reference configuration (uses ``step_width``).
            base_xy_w: Midpoint between the feet. Shape: (B, 2). Default: origin.
            base_yaw_w: Heading of both feet. Shape: (B,). Default: 0.
            ground_z_w: Sole height of both feet. Shape: (B,). Default: 0.
            stance_left: Which foot is the stance foot. Shape: (B,), bool. Default: right.
            phase_time: Initial phase time in [0, T). Shape: (B,). Default: 0.
            device: Device of the new state.
            dtype: Floating dtype of the new state.
        """
        kw = {"device": device, "dtype": dtype}
        base_xy_w = torch.zeros(num_envs, 2, **kw) if base_xy_w is None else base_xy_w
        base_yaw_w = torch.zeros(num_envs, **kw) if base_yaw_w is None else base_yaw_w
        ground_z_w = torch.zeros(num_envs, **kw) if ground_z_w is None else ground_z_w
        if stance_left is None:
            stance_left = torch.zeros(num_envs, dtype=torch.bool, device=device)
        phase_time = torch.zeros(num_envs, **kw) if phase_time is None else phase_time
        side = torch.where(stance_left, 0.5, -0.5).to(base_xy_w.dtype) * cfg.step_width
        offset = torch.stack([torch.zeros_like(side), side], dim=-1)
        stance_xy = base_xy_w + rotate_xy(base_yaw_w, offset)
        swing_xy = base_xy_w - rotate_xy(base_yaw_w, offset)
        z = ground_z_w[:, None]
        return GaitState(
            phase_time=phase_time,
            stance_left=stance_left,
            stance_pos_w=torch.cat([stance_xy, z], dim=-1),
            stance_yaw_w=base_yaw_w,
            swing_start_pos_w=torch.cat([swing_xy, z], dim=-1),
            swing_start_yaw_w=base_yaw_w.clone(),
        )

    def advance(
        self,
        dt: float,
        cfg: ReferenceConfig,
        landing_pos_w: torch.Tensor,
        landing_yaw_w: torch.Tensor,
    ) -> GaitState:
        """Advance the phase by ``dt``; where it reaches T, switch stance.

        At a switch the swing foot lands at ``landing_pos_w`` / ``landing_yaw_w`` and
        becomes the stance foot; the old stance foot becomes the new swing foot.

        Args:
            dt: Time step in seconds, 0 < dt < T (a Python float: checked without a sync).
            cfg: Reference configuration (uses ``T``).
            landing_pos_w: Where the swing foot lands: the reference's step target (flat or
                terrain-projected) or the measured foot. Shape: (B, 3).
            landing_yaw_w: Landing yaw. Shape: (B,).
        """
        if not 0.0 < dt < float(cfg.T):
            raise ConfigError(f"dt must lie in (0, T={float(cfg.T)}), got {dt}")
        if landing_pos_w.shape != self.stance_pos_w.shape:
            raise ShapeError(
                f"landing_pos_w must have shape {tuple(self.stance_pos_w.shape)}, "
                f"got {tuple(landing_pos_w.shape)}"
            )
        t = self.phase_time + dt
        switch = t >= cfg.T
        s1 = switch[:, None]
        return GaitState(
            phase_time=torch.where(switch, t - cfg.T, t),
            stance_left=self.stance_left ^ switch,
            stance_pos_w=torch.where(s1, landing_pos_w, self.stance_pos_w),
            stance_yaw_w=torch.where(switch, landing_yaw_w, self.stance_yaw_w),
            swing_start_pos_w=torch.where(s1, self.stance_pos_w, self.swing_start_pos_w),
            swing_start_yaw_w=torch.where(switch, self.stance_yaw_w, self.swing_start_yaw_w),
        )

    def reset(self, mask: torch.Tensor, fresh: GaitState) -> GaitState:
        """Replace the envs where ``mask`` is True by those of ``fresh``.

        Args:
            mask: Envs to reset. Shape: (B,), bool.
            fresh: A state of the same batch size (e.g. from :meth:`standing`).
        """
        if mask.shape != (self.num_envs,) or mask.dtype != torch.bool:
            raise ShapeError(f"mask must be a bool tensor of shape ({self.num_envs},)")
        return masked_where(mask, fresh, self)


def swing_of(pair: torch.Tensor, stance_left: torch.Tensor) -> torch.Tensor:
    """The swing foot's entry of per-foot ``(left, right)`` values: in left stance the right
    foot swings.

    Args:
        pair: Shape: (B, 2, ...).
        stance_left: Shape: (B,), bool.

    Returns:
        Shape: (B, ...).
    """
    right = stance_left.reshape(-1, *([1] * (pair.dim() - 2)))
    return torch.where(right, pair[:, 1], pair[:, 0])


def stance_of(pair: torch.Tensor, stance_left: torch.Tensor) -> torch.Tensor:
    """The stance foot's entry of per-foot ``(left, right)`` values. (B, 2, ...) -> (B, ...)."""
    return swing_of(pair, ~stance_left)


def per_foot(stance: torch.Tensor, swing: torch.Tensor, stance_left: torch.Tensor) -> torch.Tensor:
    """``(left, right)`` values from stance-foot and swing-foot ones (the inverse of
    :func:`swing_of` / :func:`stance_of`).

    Args:
        stance: The stance foot's values. Shape: (B, ...).
        swing: The swing foot's values. Shape: (B, ...).
        stance_left: Shape: (B,), bool.

    Returns:
        Shape: (B, 2, ...).
    """
    left = stance_left.reshape(-1, *([1] * (stance.dim() - 1)))
    return torch.stack([torch.where(left, stance, swing), torch.where(left, swing, stance)], 1)
