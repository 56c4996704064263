"""Batched preview of references on a terrain: every env's gait rolled forward in one torch batch.

The dashboards never compute references inside a GUI callback frame by frame: a command, terrain
or start change calls :func:`roll_out` once (all envs, all frames, the nominal and the
terrain-consistent reference together), and playback only indexes the resulting numpy arrays.

Two references per env and frame:

* **nominal** (the paper's unMod-Ref): :func:`torchref.reference.flat_reference`, blind to the
  terrain (swing and CoM heights relative to the stance sole);
* **terrain-consistent**: :func:`torchref.consistency.make_consistent` applied to that nominal
  reference (projected footstep, swing over the upper hull of the terrain, CoM raised by the
  stance-to-step line).

The gait advances on the reference selected by ``mode``. A foot of the nominal reference lands at
the nominal x, y on the terrain surface (the robot cannot stand inside a step), which is exactly
where an unMod-Ref swing curve and the terrain disagree.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
import torch

from torchref.consistency import ConsistencyConfig, make_consistent
from torchref.exceptions import ConfigError
from torchref.gait import GaitState
from torchref.reference import Reference, ReferenceConfig, clip_command, flat_reference
from torchref.terrain.index import terrain_roll_pitch


class ReferenceMode(str, enum.Enum):
    """Which reference the gait follows (and which the scene shows)."""

    CONSISTENT = "terrain-consistent"
    UNMOD = "unMod-Ref"
    BOTH = "both"


MAX_FRAMES = 2000
"""Upper bound on frames per rollout (duration / dt), keeping GUI input from exhausting memory."""


@dataclass(frozen=True)
class RolloutConfig:
    """Sizes of a preview rollout."""

    duration: float = 3.2
    """Previewed time in seconds (8 steps of T = 0.4 s)."""
    steps_per_period: int = 20
    """Frames per step period T; dt = T / steps_per_period."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ConfigError(f"duration must be finite and > 0, got {self.duration}")
        if self.steps_per_period < 2:
            raise ConfigError(f"steps_per_period must be >= 2, got {self.steps_per_period}")


@dataclass(frozen=True)
class ReferenceRollout:
    """Per-frame references of B envs over N frames (world frame, numpy float64).

    Attributes:
        t: Frame times in seconds. Shape: (N,).
        command: Clipped commands [v_x, v_y, omega_z]. Shape: (B, 3).
        consistent: Whether the consistent reference differs from the nominal one (False
            when it was computed with ``ConsistencyConfig(modify=False)``).
        stance_left: Left foot is the stance foot. Shape: (B, N), bool.
        step_index: Number of stance switches before each frame. Shape: (B, N), int.
        stance_pos_w: Stance sole. Shape: (B, N, 3).
        stance_yaw_w: Stance foot yaw. Shape: (B, N).
        com_nominal_w: Nominal CoM (pelvis) path. Shape: (B, N, 3).
        com_consistent_w: Terrain-consistent CoM path. Shape: (B, N, 3).
        swing_nominal_w: Nominal swing sole. Shape: (B, N, 3).
        swing_consistent_w: Terrain-consistent swing sole. Shape: (B, N, 3).
        swing_yaw_w: Swing foot yaw. Shape: (B, N).
        swing_rpy_w: Terrain-consistent swing foot roll, pitch, yaw. Shape: (B, N, 3).
        stance_rpy_w: Stance foot roll, pitch (of its foothold) and yaw. Shape: (B, N, 3).
        hull_w: Consistent swing x, y with the upper-hull height of the terrain under the swing
            path at the current path parameter. Shape: (B, N, 3).
        pelvis_yaw_w: Pelvis yaw. Shape: (B, N).
        arm_pitch: Shoulder pitch [left, right]. Shape: (B, N, 2).
        target_nominal_w: Nominal footstep u^d of the current step. Shape: (B, N, 3).
        target_projected_w: Projected footstep u^d_* of the current step. Shape: (B, N, 3).
    """

    t: np.ndarray
    command: np.ndarray
    consistent: bool
    stance_left: np.ndarray
    step_index: np.ndarray
    stance_pos_w: np.ndarray
    stance_yaw_w: np.ndarray
    com_nominal_w: np.ndarray
    com_consistent_w: np.ndarray
    swing_nominal_w: np.ndarray
    swing_consistent_w: np.ndarray
    swing_yaw_w: np.ndarray
    swing_rpy_w: np.ndarray
    stance_rpy_w: np.ndarray
    hull_w: np.ndarray
    pelvis_yaw_w: np.ndarray
    arm_pitch: np.ndarray
    target_nominal_w: np.ndarray
    target_projected_w: np.ndarray

    @property
    def num_envs(self) -> int:
        return int(self.command.shape[0])

    @property
    def num_frames(self) -> int:
        return int(self.t.shape[0])

    def step_starts(self) -> np.ndarray:
        """Frames where a new step begins (a stance switch), per env. Shape: (B, N), bool."""
        starts = np.zeros_like(self.stance_left)
        starts[:, 0] = True
        starts[:, 1:] = self.step_index[:, 1:] != self.step_index[:, :-1]
        return starts

    def com_w(self, mode: ReferenceMode) -> np.ndarray:
        """CoM path of the reference ``mode`` (BOTH gives the consistent one). Shape: (B, N, 3)."""
        return self.com_nominal_w if mode == ReferenceMode.UNMOD else self.com_consistent_w

    def swing_w(self, mode: ReferenceMode) -> np.ndarray:
        """Swing sole of the reference ``mode`` (BOTH gives the consistent one)."""
        return self.swing_nominal_w if mode == ReferenceMode.UNMOD else self.swing_consistent_w


def sanitize_command(cmd: object, cfg: ReferenceConfig) -> torch.Tensor:
    """A GUI command as a clipped float64 tensor: non-finite entries become 0.

    Args:
        cmd: Sequence of [v_x, v_y, omega_z], or (B, 3).
        cfg: Gives the command limits.

    Returns:
        Commands. Shape: (B, 3).
    """
    c = torch.as_tensor(np.asarray(cmd, dtype=np.float64)).reshape(-1, 3)
    c = torch.nan_to_num(c, nan=0.0, posinf=0.0, neginf=0.0)
    return clip_command(c, cfg)


@dataclass(frozen=True)
class _Frame:
    ref: Reference
    ref_c: Reference
    hull: torch.Tensor
    stance_rpy: torch.Tensor
    land_pos: torch.Tensor
    land_yaw: torch.Tensor


def _step(cmd, gait, cfg, index, ccfg: ConsistencyConfig, mode: ReferenceMode) -> _Frame:
    hf = index.heightfield
    ref = flat_reference(cmd, gait, cfg)
    ref_c, info = make_consistent(ref, index, cfg.T, ccfg)
    if info is None:  # unMod-Ref configuration: no hull, the swing path is the nominal one
        hull = torch.full_like(ref.swing_pos_w, float("nan"))
    else:
        hull = torch.cat([ref_c.swing_pos_w[:, :2], info.hull_height[:, None]], dim=-1)
    roll, pitch = terrain_roll_pitch(hf.normal_at(gait.stance_pos_w[:, :2]), gait.stance_yaw_w)
    stance_rpy = torch.stack([roll, pitch, gait.stance_yaw_w], dim=-1)
    if mode == ReferenceMode.UNMOD:
        # The nominal foot lands at its flat x, y on the ground there.
        land, yaw = _on_ground(ref.step_target_pos_w, hf), ref.step_target_yaw_w
    else:
        land, yaw = ref_c.step_target_pos_w, ref_c.step_target_yaw_w
    return _Frame(ref, ref_c, hull, stance_rpy, land, yaw)


def roll_out(
    cmd: torch.Tensor,
    start_xy_w: torch.Tensor,
    start_yaw_w: torch.Tensor,
    terrain,
    cfg: ReferenceConfig,
    rollout: RolloutConfig | None = None,
    mode: ReferenceMode = ReferenceMode.CONSISTENT,
    ccfg: ConsistencyConfig | None = None,
) -> ReferenceRollout:
    """Roll B envs forward from standing at their starts and record both references per frame.

    Args:
        cmd: Commands [v_x, v_y, omega_z] (clipped to ``cfg``'s limits). Shape: (B, 3).
        start_xy_w: Midpoint between the feet at the start. Shape: (B, 2).
        start_yaw_w: Heading at the start. Shape: (B,).
        terrain: A :class:`viz.dashboard_terrain.DashboardTerrain` (its foothold index and
            heightfield are queried).
        cfg: Gait parameters.
        rollout: Duration and frame rate.
        mode: The reference the gait follows (BOTH follows the consistent one).
        ccfg: Consistency settings of the consistent reference.

    Returns:
        The :class:`ReferenceRollout`.
    """
    rollout = rollout or RolloutConfig()
    dtype = torch.float64
    cmd = clip_command(cmd.to(dtype), cfg)
    B = cmd.shape[0]
    n_frames = int(round(rollout.duration / cfg.T * rollout.steps_per_period))
    if not 1 <= n_frames <= MAX_FRAMES:
        raise ConfigError(f"a rollout needs 1..{MAX_FRAMES} frames, got {n_frames}")
    dt = cfg.T / rollout.steps_per_period
    ccfg = ccfg or ConsistencyConfig()
    xy = start_xy_w.to(dtype)
    index = terrain.index.to(dtype=dtype)
    hf = index.heightfield
    gait = GaitState.standing(B, cfg, base_xy_w=xy, base_yaw_w=start_yaw_w.to(dtype), dtype=dtype)
    # Each foot starts on the ground under it.
    gait = GaitState(
        phase_time=gait.phase_time,
        stance_left=gait.stance_left,
        stance_pos_w=_on_ground(gait.stance_pos_w, hf),
        stance_yaw_w=gait.stance_yaw_w,
        swing_start_pos_w=_on_ground(gait.swing_start_pos_w, hf),
        swing_start_yaw_w=gait.swing_start_yaw_w,
    )
    keys = (
        "stance_left", "stance_pos_w", "stance_yaw_w", "com_nominal_w", "com_consistent_w",
        "swing_nominal_w", "swing_consistent_w", "swing_yaw_w", "swing_rpy_w", "stance_rpy_w",
        "hull_w", "pelvis_yaw_w",
        "arm_pitch", "target_nominal_w", "target_projected_w", "phase_time",
    )  # fmt: skip
    hist: dict[str, list[torch.Tensor]] = {k: [] for k in keys}
    for _ in range(n_frames):
        f = _step(cmd, gait, cfg, index, ccfg, mode)
        r, c = f.ref, f.ref_c
        values = (
            gait.stance_left, gait.stance_pos_w, gait.stance_yaw_w, r.com_pos_w, c.com_pos_w,
            r.swing_pos_w, c.swing_pos_w, r.swing_rpy_w[:, 2], c.swing_rpy_w, f.stance_rpy,
            f.hull, r.pelvis_yaw_w, r.arm_pitch, r.step_target_pos_w, c.step_target_pos_w,
            gait.phase_time,
        )  # fmt: skip
        for k, v in zip(keys, values):
            hist[k].append(v)
        gait = gait.advance(dt, cfg, f.land_pos, f.land_yaw)
    out = {k: torch.stack(v, dim=1).numpy() for k, v in hist.items()}
    phase = out.pop("phase_time")
    # A stance switch resets the phase: count them for the step index.
    switches = np.zeros(phase.shape, dtype=np.int64)
    switches[:, 1:] = (phase[:, 1:] < phase[:, :-1]).astype(np.int64)
    return ReferenceRollout(
        t=np.arange(n_frames) * dt,
        command=cmd.numpy(),
        consistent=bool(ccfg.modify),
        step_index=np.cumsum(switches, axis=1),
        **out,
    )


def _on_ground(pos_w: torch.Tensor, hf) -> torch.Tensor:
    return torch.cat([pos_w[:, :2], hf.height_at(pos_w[:, :2])[:, None]], dim=-1)


FOOT_SIZE_M = (0.22, 0.09)
"""Drawn footprint (length, width) of a G1 sole, metres."""


def footprint_segments(pos_w: np.ndarray, yaw: np.ndarray, lift: float = 0.01) -> np.ndarray:
    """Outlines of sole rectangles at footstep positions.

    Args:
        pos_w: Footstep centres. Shape: (K, 3).
        yaw: Footstep headings. Shape: (K,).
        lift: Height above the footstep at which the outline is drawn, metres.

    Returns:
        Four segments per footstep. Shape: (4K, 2, 3).
    """
    hl, hw = 0.5 * FOOT_SIZE_M[0], 0.5 * FOOT_SIZE_M[1]
    corners = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])  # (4, 2)
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x = pos_w[:, None, 0] + c * corners[None, :, 0] - s * corners[None, :, 1]
    y = pos_w[:, None, 1] + s * corners[None, :, 0] + c * corners[None, :, 1]
    z = np.broadcast_to(pos_w[:, None, 2] + lift, x.shape)
    p = np.stack([x, y, z], axis=-1)  # (K, 4, 3)
    return np.stack([p, np.roll(p, -1, axis=1)], axis=2).reshape(-1, 2, 3)


def polyline_segments(points: np.ndarray, breaks: np.ndarray | None = None) -> np.ndarray:
    """Consecutive-point segments of polylines, skipping segments across ``breaks``.

    Args:
        points: Polyline vertices. Shape: (B, N, 3).
        breaks: True at a frame that starts a new polyline (no segment into it). Shape: (B, N).

    Returns:
        Segments. Shape: (M, 2, 3).
    """
    seg = np.stack([points[:, :-1], points[:, 1:]], axis=2)  # (B, N-1, 2, 3)
    keep = np.isfinite(seg).all(axis=(-1, -2))
    if breaks is not None:
        keep &= ~breaks[:, 1:]
    return seg[keep].reshape(-1, 2, 3)
