"""Reference-level ablation of terrain consistency: unMod-Ref vs terrain-consistent references.

The paper reports the policy-level effect of terrain-consistent references (Table III); this
module measures the reference-level effect it implies: on each terrain type, over many random
commands and start states, how often the swing sole goes through the terrain, how many
footsteps miss a valid foothold, and how far the CoM height is from the terrain-relative
target. Used by ``notebooks/02_terrain_consistency_ablation.ipynb``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch

from torchref.angles import rotate_xy
from torchref.consistency import ConsistencyConfig
from torchref.consistency_metrics import step_metrics
from torchref.gait import GaitState
from torchref.reference import ReferenceConfig
from torchref.terrain.footholds import build_footholds
from torchref.terrain.generator import (
    TerrainConfig,
    TerrainGrid,
    TerrainType,
    generate,
    single_config,
)
from torchref.terrain.index import FootholdIndex, build_index


def random_step_starts(
    grid: TerrainGrid,
    index: FootholdIndex,
    num: int,
    seed: int,
    cfg: ReferenceConfig | None = None,
    level: int | None = None,
    col: int = 0,
) -> tuple[torch.Tensor, GaitState]:
    """Random commands and gait states with both feet on footholds of one sub-terrain.

    Stance feet are drawn on a ring 1-3.2 m around the sub-terrain centre (the slopes, stairs
    or stones around the central platform) with random headings, projected onto footholds;
    the lift-off foot sits one step width beside it, +/- 0.3 m along the heading.

    Args:
        grid: The generated terrain.
        index: Its foothold index.
        num: Number of start states B.
        seed: Seed of the draw.
        cfg: Gait parameters (step width and command limits); default ``ReferenceConfig()``.
        level: Difficulty row of the sub-terrain; default the hardest.
        col: Column (terrain type) of the sub-terrain.

    Returns:
        ``(cmd (B, 3), gait)`` with commands uniform within the configured limits.
    """
    cfg = cfg or ReferenceConfig()
    level = grid.num_levels - 1 if level is None else level
    g = torch.Generator().manual_seed(seed)
    cx, cy = grid.sub(level, col).centre_xy_w
    r = torch.rand(num, generator=g) * 2.2 + 1.0
    th = torch.rand(num, generator=g) * 2 * math.pi
    yaw = torch.rand(num, generator=g) * 2 * math.pi
    p = torch.stack([cx + r * torch.cos(th), cy + r * torch.sin(th)], dim=-1)
    stance = index.project(p, yaw).pos_w
    left = torch.rand(num, generator=g) < 0.5
    side = torch.where(left, -1.0, 1.0) * cfg.step_width
    off = torch.stack([torch.rand(num, generator=g) * 0.6 - 0.3, side], dim=-1)
    swing = index.project(stance[:, :2] + rotate_xy(yaw, off), yaw).pos_w
    gait = GaitState(
        phase_time=torch.zeros(num),
        stance_left=left,
        stance_pos_w=stance,
        stance_yaw_w=yaw,
        swing_start_pos_w=swing,
        swing_start_yaw_w=yaw.clone(),
    )
    lo, hi = torch.tensor(cfg.cmd_min), torch.tensor(cfg.cmd_max)
    cmd = lo + torch.rand(num, 3, generator=g) * (hi - lo)
    return cmd, gait


@dataclass(frozen=True)
class AblationRow:
    """Reference-level consistency of one method on one terrain type."""

    terrain: str
    """Terrain type name."""
    method: str
    """``"unMod-Ref"`` or ``"Ours"`` (terrain-consistent)."""
    penetration_mean_m: float
    """Mean over steps of the maximum swing-sole depth below the terrain."""
    penetration_max_m: float
    """Largest swing-sole depth below the terrain over all steps."""
    penetrating_fraction: float
    """Fraction of steps whose swing sole goes more than 1 mm below the terrain."""
    invalid_foothold_fraction: float
    """Fraction of footsteps not on a valid foothold (riser, gap or wrong height)."""
    com_height_error_m: float
    """Mean over steps of the maximum CoM-height-above-terrain error."""


def reference_ablation(
    kinds: tuple[TerrainType, ...],
    num_steps: int,
    seed: int = 0,
    num_levels: int = 3,
    num_phases: int = 16,
) -> list[AblationRow]:
    """Both methods on the hardest level of each terrain type, same commands and starts.

    Args:
        kinds: Terrain types to evaluate.
        num_steps: Random steps (command + start state) per terrain type.
        seed: Seed of the terrains and the draws.
        num_levels: Difficulty levels generated (the hardest is evaluated).
        num_phases: Phase samples per step for the maximum penetration and CoM error.

    Returns:
        Two rows per terrain type, unMod-Ref first.
    """
    rows = []
    cfg = ReferenceConfig()
    for kind in kinds:
        grid = generate(single_config(kind, num_levels=num_levels, seed=seed))
        index = build_index(build_footholds(grid), grid.heightfield)
        cmd, gait = random_step_starts(grid, index, num_steps, seed + int(kind), cfg)
        for method, modify in (("unMod-Ref", False), ("Ours", True)):
            m = step_metrics(cmd, gait, cfg, index, ConsistencyConfig(modify=modify), num_phases)
            rows.append(
                AblationRow(
                    terrain=kind.name.lower(),
                    method=method,
                    penetration_mean_m=float(m.penetration.mean()),
                    penetration_max_m=float(m.penetration.max()),
                    penetrating_fraction=float((m.penetration > 1e-3).float().mean()),
                    invalid_foothold_fraction=float((~m.valid_foothold).float().mean()),
                    com_height_error_m=float(m.com_height_error.mean()),
                )
            )
    return rows


@dataclass(frozen=True)
class ReachRow:
    """How often the leg IK reaches a reference on one terrain (a walked reference rollout)."""

    terrain: str
    """Case name."""
    com_line: str
    """The CoM line (c) of the reference (:class:`~torchref.consistency.ConsistencyConfig`)."""
    reach_fraction: float
    """Fraction of control steps at which both soles are within ``tol_m`` after the IK."""
    worst_pos_err_m: float
    """Largest sole position error of the IK over the rollout (m)."""


def reach_rates(
    cases: dict[str, TerrainConfig],
    com_lines: tuple[str, ...] = ("phase", "reachable"),
    num: int = 32,
    duration_s: float = 8.0,
    speed_mps: tuple[float, float] = (0.3, 0.6),
    tol_m: float = 0.01,
    seed: int = 0,
    consistency: ConsistencyConfig | None = None,
) -> list[ReachRow]:
    """The leg IK's reach rate on terrain-consistent references walked over each terrain.

    ``num`` references start at the centre of each case's (single) tile facing +x within
    +-0.1 rad, at forward speeds spread over ``speed_mps``, and walk with perfect tracking (each
    swing foot lands on its projected target) for ``duration_s`` at 50 Hz; at every control
    step the 40-iteration IK (:func:`torchref.ik.ik`) solves for the reference's pelvis and
    soles.

    Args:
        cases: Name -> one-tile terrain configuration.
        com_lines: CoM lines to compare.
        num: References per case.
        duration_s: Rollout length (s).
        speed_mps: Range of the forward speed commands.
        tol_m: Sole position error within which the reference counts as reached.
        seed: Seed of the headings.
        consistency: The reference's other settings (the foot, the swing rise gain); each row
            replaces its ``com_line``. None: the paper's sole-point reference.
    """
    from torchref.consistency import consistent_reference
    from torchref.ik import IKConfig, ik, reference_ik_target
    from torchref.kinematics import G1Kinematics

    kin = G1Kinematics(dtype=torch.float32)
    cfg, dt = ReferenceConfig(), 0.02
    rows = []
    g = torch.Generator().manual_seed(seed)
    yaw = (torch.rand(num, generator=g) * 2 - 1) * 0.1
    cmd = torch.zeros(num, 3)
    cmd[:, 0] = torch.linspace(*speed_mps, num)
    for name, tc in cases.items():
        grid = generate(tc)
        index = build_index(build_footholds(grid), grid.heightfield)
        cx, cy = grid.sub(0, 0).centre_xy_w
        xy = torch.tensor([[cx, cy]]).expand(num, 2)
        ground = grid.heightfield.height_at(xy)
        for line in com_lines:
            ccfg = dataclasses.replace(consistency or ConsistencyConfig(), com_line=line)
            gait = GaitState.standing(num, cfg, base_xy_w=xy, base_yaw_w=yaw, ground_z_w=ground)
            ok, worst, n = 0, 0.0, 0
            for _ in range(int(round(duration_s / dt))):
                ref = consistent_reference(cmd, gait, cfg, index, ccfg)
                err = ik(kin, reference_ik_target(ref), IKConfig(seeds=1)).pos_err.amax(-1)
                ok += int((err <= tol_m).sum())
                worst, n = max(worst, float(err.max())), n + num
                gait = gait.advance(dt, cfg, ref.step_target_pos_w, ref.step_target_yaw_w)
            rows.append(ReachRow(name, line, ok / n, worst))
    return rows
