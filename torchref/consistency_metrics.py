"""Reference-level terrain-consistency metrics (for the unMod-Ref ablation and tests).

Per sample (one reference at one phase) and per step (a whole step sampled at ``M`` phases):

* swing-sole penetration: how far the reference swing sole lies below the terrain (the MuJoCo
  heightfield), ``max(0, h(x_sw, y_sw) - z_sw)``; per step, the maximum over the path;
* valid foothold: the step target lies inside a foothold polygon (so not on a riser bevel, a
  ridge or in a gap) and at the height of its plane (so the foot neither floats nor sinks);
* CoM-height-above-terrain error: ``|z_com - h(x_com, y_com) - z^d(t)|``, the deviation of the
  reference CoM from the nominal height above the terrain under it; per step, the maximum.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

from torchref.consistency import ConsistencyConfig, consistent_reference
from torchref.gait import GaitState
from torchref.reference import Reference, ReferenceConfig
from torchref.terrain.heightfield import HeightField
from torchref.terrain.index import FootholdIndex


def swing_penetration(ref: Reference, hf: HeightField) -> torch.Tensor:
    """Depth of the swing sole below the terrain, 0 when above. Shape: (B,)."""
    ground = hf.height_at(ref.swing_pos_w[:, :2])
    return (ground - ref.swing_pos_w[:, 2]).clamp_min(0.0)


def foothold_valid(
    ref: Reference, index: FootholdIndex, xy_tol: float = 1e-4, z_tol: float = 0.01
) -> torch.Tensor:
    """Whether each step target is on a foothold polygon and at its plane height. (B,) bool.

    Args:
        ref: The reference.
        index: The foothold index.
        xy_tol: Largest distance to a polygon still counted as inside, in metres.
        z_tol: Largest |target z - plane z|, in metres.
    """
    tgt = ref.step_target_pos_w
    proj = index.project(tgt[:, :2], ref.step_target_yaw_w)
    on_polygon = proj.valid & (proj.distance <= xy_tol)
    return on_polygon & ((tgt[:, 2] - proj.pos_w[:, 2]).abs() <= z_tol)


def com_height_error(ref: Reference, hf: HeightField) -> torch.Tensor:
    """|CoM z - terrain under the CoM - z^d(t)| in metres. Shape: (B,)."""
    ground = hf.height_at(ref.com_pos_w[:, :2])
    return (ref.com_pos_w[:, 2] - ground - ref.com_height).abs()


@dataclass(frozen=True)
class StepMetrics:
    """Per-step consistency metrics of B envs.

    Attributes:
        penetration: Max swing-sole depth below the terrain over the step, metres. Shape: (B,).
        valid_foothold: The step target is a valid foothold. Shape: (B,), bool.
        com_height_error: Max CoM-height-above-terrain error over the step. Shape: (B,).
        landing_height_error: |target z - terrain height at the target|. Shape: (B,).
    """

    penetration: torch.Tensor
    valid_foothold: torch.Tensor
    com_height_error: torch.Tensor
    landing_height_error: torch.Tensor


def _repeat_gait(gait: GaitState, phases: torch.Tensor) -> GaitState:
    """Every env at each of the M phases: batch B * M, env-major."""
    M = phases.shape[0]
    out = {}
    for f in fields(gait):
        v = getattr(gait, f.name)
        out[f.name] = v.repeat_interleave(M, dim=0)
    out["phase_time"] = phases.repeat(gait.num_envs)
    return GaitState(**out)


def step_metrics(
    cmd: torch.Tensor,
    gait: GaitState,
    cfg: ReferenceConfig,
    index: FootholdIndex,
    ccfg: ConsistencyConfig | None = None,
    num_phases: int = 32,
    z_tol: float = 0.01,
) -> StepMetrics:
    """Evaluates one whole step (``num_phases`` phases in [0, T)) of every env.

    Args:
        cmd: Commands. Shape: (B, 3).
        gait: Gait states at the start of the step (their phase is ignored).
        cfg: Gait parameters.
        index: Foothold index with the heightfield.
        ccfg: Consistency switches (``modify=False``: unMod-Ref).
        num_phases: Phase samples per step (includes t = 0, excludes t = T).
        z_tol: Height tolerance of a valid foothold.

    Returns:
        The :class:`StepMetrics`.
    """
    B, M = gait.num_envs, num_phases
    phases = torch.arange(M, dtype=gait.dtype, device=gait.device) * (cfg.T / M)
    g = _repeat_gait(gait, phases)
    ref = consistent_reference(cmd.repeat_interleave(M, dim=0), g, cfg, index, ccfg)
    hf = index.heightfield
    pen = swing_penetration(ref, hf).view(B, M).amax(dim=1)
    com = com_height_error(ref, hf).view(B, M).amax(dim=1)
    first = torch.arange(B, device=gait.device) * M
    valid = foothold_valid(ref, index, z_tol=z_tol)[first]
    tgt = ref.step_target_pos_w[first]
    land = (tgt[:, 2] - hf.height_at(tgt[:, :2])).abs()
    return StepMetrics(pen, valid, com, land)
