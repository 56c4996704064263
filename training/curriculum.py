"""Terrain-level curriculum (legged_gym, Isaac Lab and mjlab use the same rule).

At reset an env moves one level up if it walked farther than half a sub-terrain side, one level
down if it walked less than half the distance its commands asked for; envs past the top level
go to a random level (so the hardest terrain keeps being revisited without saturating).

"The distance its commands asked for" is the norm of the commanded displacement (the commanded
planar velocity rotated by the robot's yaw, integrated over the episode), not the commanded
path length: with commands resampled every few seconds (turns, reversals) a robot that tracks
them perfectly ends far less than its path length from the spawn, and the path-length rule
demoted it (the first ``cpu_terrain`` run's levels fell on flat ground, docs/training.md).

"Walked" is the Euclidean displacement from the spawn by default. A pyramid tile's flights run
along its axes, so a diagonal walk of half a tile crosses only ~60 % of the risers from the
platform to the edge (4 of an 8 m tile's 7); :func:`promotion_distance` with ``"chebyshev"``
measures the displacement along the farther tile axis instead, so a promotion means the robot
crossed the flight whichever way it walked.
"""

from __future__ import annotations

import torch

PROMOTION_METRICS = ("euclidean", "chebyshev")
"""Norms of the spawn displacement the promotion rule can compare with half a tile."""


def promotion_distance(disp_xy_w: torch.Tensor, metric: str) -> torch.Tensor:
    """Distance the promotion rule compares with ``promote_fraction * sub_size_m``.

    Args:
        disp_xy_w: Displacement from the spawn in the world (= tile) axes (m). Shape: (B, 2).
        metric: ``"euclidean"`` (the public rule) or ``"chebyshev"`` (the larger of
            ``|dx|`` and ``|dy|``: the walk along one tile axis).

    Returns:
        Distance (m). Shape: (B,).
    """
    if metric == "euclidean":
        return disp_xy_w.norm(dim=-1)
    if metric == "chebyshev":
        return disp_xy_w.abs().amax(dim=-1)
    raise ValueError(f"metric must be one of {PROMOTION_METRICS}, got {metric!r}")


def update_levels(
    levels: torch.Tensor,
    walked_m: torch.Tensor,
    commanded_m: torch.Tensor,
    mask: torch.Tensor,
    sub_size_m: float,
    num_levels: int,
    gen: torch.Generator,
    promote_fraction: float = 0.5,
    demote_fraction: float = 0.5,
    min_level: torch.Tensor | int = 0,
    promote_walked_m: torch.Tensor | None = None,
    fell: torch.Tensor | None = None,
) -> torch.Tensor:
    """New terrain levels of the envs in ``mask`` (others unchanged).

    Args:
        levels: Current levels. Shape: (B,), long.
        walked_m: Distance from the episode's spawn point (m). Shape: (B,).
        commanded_m: Norm of the displacement the episode's commands asked for (m). Shape: (B,).
        mask: Envs being reset. Shape: (B,), bool.
        sub_size_m: Sub-terrain side (m).
        num_levels: Number of levels.
        gen: Random generator (for envs past the top level).
        promote_fraction: Level up beyond ``promote_fraction * sub_size_m``.
        demote_fraction: Level down below ``demote_fraction * commanded_m``.
        min_level: Lowest level of each env (:func:`floor_levels`); envs past the top level
            draw from ``min_level..num_levels - 1``. Shape: (B,), long, or one int.
        promote_walked_m: Distance the promotion rule reads (:func:`promotion_distance`);
            ``None``: ``walked_m``. The demotion rule always reads ``walked_m``, the norm the
            commanded displacement is measured in. Shape: (B,).
        fell: Envs whose episode ended in a fall; ``None``: the distance rule alone. A fall
            never promotes and always demotes, so a robot that walked half a tile and then
            fell does not rise a level for it. Shape: (B,), bool.

    Returns:
        Levels. Shape: (B,), long.
    """
    promote_m = walked_m if promote_walked_m is None else promote_walked_m
    up = mask & (promote_m > promote_fraction * sub_size_m)
    down = mask & ~up & (walked_m < demote_fraction * commanded_m)
    if fell is not None:
        up = up & ~fell
        down = mask & (down | fell)
    new = levels + up.long() - down.long()
    floor = torch.as_tensor(min_level, device=levels.device).clamp(0, num_levels - 1)
    floor = floor.expand_as(levels)
    u = torch.rand(levels.shape, generator=gen, device=levels.device)
    rand = floor + (u * (num_levels - floor)).long().clamp(max=num_levels - 1 - floor)
    new = torch.where(new >= num_levels, rand, new)
    return torch.maximum(new, floor)


def floor_levels(
    num_envs: int, num_columns: int, fraction: float, level: int, device: torch.device | str
) -> torch.Tensor:
    """Lowest level of every env: ``level`` for the first ``round(fraction * rows)`` rows of
    the env-by-column grid (env ``i`` is in column ``i % num_columns``, row
    ``i // num_columns``), 0 for the rest, so every column floors the same share of its envs.

    Returns:
        Levels. Shape: (num_envs,), long.
    """
    rows = -(-num_envs // max(1, num_columns))
    floored_rows = round(fraction * rows)
    row = torch.arange(num_envs, device=device) // max(1, num_columns)
    return torch.where(row < floored_rows, level, 0).long()
