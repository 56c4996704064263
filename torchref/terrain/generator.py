"""Curriculum terrain generator: typed descriptions of sub-terrains and their heightfield.

A terrain is a grid of 8 m x 8 m sub-terrains (rows = difficulty levels along +y, columns =
terrain types along +x) surrounded by a flat border. Each sub-terrain is first *described*
(:class:`SubTerrain`: its type, difficulty and the parameters derived from it, in whole
heightfield cells); the heightfield (:func:`rasterize`) and the foothold polygons
(:mod:`torchref.terrain.footholds`) are both computed from that description, never from each
other.

Resolution choice. A heightfield bevels every vertical riser over one cell. The default spacing
of 5 cm is chosen so that (i) every edge of the description (riser, stone side, platform rim,
slope crease) lies exactly on a sample line: treads 0.30 m = 6 cells, borders 0.5 m = 10 cells,
sub-terrains 8 m = 160 cells; (ii) the bevel of a riser stays inside one 5 cm cell on the *lower*
side of the edge (samples on an edge take the higher of the two levels); (iii) foothold polygons
are shrunk by an edge margin of at least one cell, so no foothold touches a bevel, and a 0.3 m
tread keeps a 0.2 m wide valid strip. A full 10 x 20 grid plus a 2 m border is 1681 x 3281
samples (22 MB in float32).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np
import torch

from torchref.exceptions import ConfigError
from torchref.terrain.heightfield import HeightField


class TerrainType(enum.IntEnum):
    """Sub-terrain types (the integer is stored with every foothold polygon)."""

    FLAT = 0
    ROUGH = 1
    SLOPE_UP = 2
    SLOPE_DOWN = 3
    STAIRS_UP = 4
    STAIRS_DOWN = 5
    STONES = 6


ALL_TYPES: tuple[TerrainType, ...] = tuple(TerrainType)


@dataclass(frozen=True)
class TerrainConfig:
    """Curriculum terrain parameters. Ranges ``(lo, hi)`` are interpolated by difficulty."""

    columns: tuple[TerrainType, ...] = ALL_TYPES
    """Terrain type of each grid column (columns run along +x)."""
    num_levels: int = 3
    """Number of difficulty levels (grid rows along +y); difficulty = level / (levels - 1)."""
    size_m: float = 8.0
    """Side of a square sub-terrain in metres."""
    spacing: float = 0.05
    """Heightfield sample spacing in metres (see the module docstring for why 5 cm)."""
    border_m: float = 2.0
    """Width of the flat border around the whole grid, in metres."""
    sub_border_m: float = 0.5
    """Width of the flat ring at height 0 inside every sub-terrain's edge, in metres."""
    platform_m: float = 3.0
    """Minimum side of the central flat platform (stairs, slopes, stones), in metres."""
    step_height_m: tuple[float, float] = (0.05, 0.23)
    """Stair riser height range in metres (Isaac Lab's pyramid stairs)."""
    tread_m: float = 0.30
    """Stair tread depth in metres."""
    slope: tuple[float, float] = (0.0, 0.4)
    """Pyramid slope range (rise over run)."""
    rough_amplitude_m: tuple[float, float] = (0.02, 0.10)
    """Random-rough half range: coarse vertex heights are uniform in [-a, a]."""
    rough_patch_m: float = 0.4
    """Side of a coarse rough cell; each splits into two planar triangles (the footholds)."""
    stone_size_m: tuple[float, float] = (0.6, 0.35)
    """Stepping-stone side length, from the easiest to the hardest level."""
    stone_gap_m: tuple[float, float] = (0.10, 0.30)
    """Gap between stepping stones, from the easiest to the hardest level."""
    stone_depth_m: float = 0.6
    """Depth of the gaps between stepping stones, in metres."""
    edge_margin_m: float = 0.05
    """Inward shrink of foothold polygons at edges (>= spacing, so no foothold is on a bevel)."""
    rough_margin_m: float = 0.0
    """Inward shrink of rough-ground triangles (the rough surface is continuous, so 0 is exact)."""
    seed: int = 0
    """Seed of the random parts (rough heights); each sub-terrain draws from (seed, row, col)."""
    max_samples: int = 20_000_000
    """Largest heightfield (samples, including the border) a configuration may describe: the
    full 10 x 20 curriculum at 5 cm has 5.5 M; sizes or spacings that need more are refused
    instead of exhausting memory in :func:`generate`."""

    def __post_init__(self) -> None:
        s = self.spacing
        if not (s > 0 and math.isfinite(s)):
            raise ConfigError(f"spacing must be finite and > 0, got {s}")
        for name in ("size_m", "border_m", "sub_border_m", "platform_m", "tread_m"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"{name} must be finite, got {getattr(self, name)}")
        if self.num_levels < 1 or len(self.columns) < 1:
            raise ConfigError("num_levels and the number of columns must be >= 1")
        names = ("size_m", "border_m", "sub_border_m", "platform_m", "tread_m", "rough_patch_m")
        for name in names:
            v = getattr(self, name)
            if not _is_multiple(v, s) or v <= 0:
                raise ConfigError(f"{name}={v} must be a positive multiple of spacing={s}")
        if not _is_multiple(self.size_m, self.rough_patch_m):
            raise ConfigError("size_m must be a multiple of rough_patch_m")
        for name in ("stone_size_m", "stone_gap_m"):
            for v in getattr(self, name):
                if not _is_multiple(v, s) or v <= 0:
                    raise ConfigError(f"{name}={v} must hold positive multiples of spacing")
        if min(self.stone_gap_m) < 2 * s:
            raise ConfigError("stone gaps must span >= 2 cells, else the gap is not sampled")
        if self.edge_margin_m < s - 1e-9:
            raise ConfigError(
                f"edge_margin_m={self.edge_margin_m} must be >= spacing={s}: risers bevel over one "
                "cell and footholds must not reach the bevel"
            )
        if self.rough_margin_m < 0 or self.stone_depth_m <= 0:
            raise ConfigError("rough_margin_m must be >= 0 and stone_depth_m > 0")
        free = self.size_m / 2 - self.sub_border_m - self.platform_m / 2
        if free < self.tread_m:
            raise ConfigError("size_m is too small for the sub-border, platform and one tread")
        n, b = self.cells_per_sub, self.border_cells  # Python ints: no overflow
        samples = (self.num_levels * n + 2 * b + 1) * (len(self.columns) * n + 2 * b + 1)
        if samples > self.max_samples:
            count = f"{samples:.3g}" if samples < 10**300 else f"~1e{len(str(samples)) - 1}"
            raise ConfigError(
                f"a heightfield of {count} samples ({self.num_levels} x "
                f"{len(self.columns)} sub-terrains of {self.size_m} m, border {self.border_m} m, "
                f"spacing {s} m) exceeds TerrainConfig.max_samples {self.max_samples}"
            )

    @property
    def cells_per_sub(self) -> int:
        """Heightfield cells along one sub-terrain side."""
        return _cells(self.size_m, self.spacing)

    @property
    def border_cells(self) -> int:
        """Heightfield cells in the outer border."""
        return _cells(self.border_m, self.spacing)

    def difficulty(self, level: int) -> float:
        """Difficulty in [0, 1] of a level (row)."""
        return 0.0 if self.num_levels == 1 else level / (self.num_levels - 1)


def curriculum_config(num_levels: int = 10, seed: int = 0, **overrides) -> TerrainConfig:
    """Full curriculum: 10 levels x 20 columns mixed like Isaac Lab's rough-terrain set.

    Columns: 4 stairs up, 4 stairs down, 4 random rough, 2 slopes up, 2 slopes down, 2 stepping
    stones, 2 flat (Isaac Lab's 20 % stairs each, 20 % rough, 10 % slopes each; its random boxes
    are replaced by stepping stones and flat ground).
    """
    T = TerrainType
    cols = (
        (T.STAIRS_UP, T.STAIRS_DOWN, T.ROUGH, T.SLOPE_UP, T.STAIRS_UP, T.STAIRS_DOWN, T.ROUGH)
        + (T.SLOPE_DOWN, T.STONES, T.FLAT, T.STAIRS_UP, T.STAIRS_DOWN, T.ROUGH, T.SLOPE_UP)
        + (T.STAIRS_UP, T.STAIRS_DOWN, T.ROUGH, T.SLOPE_DOWN, T.STONES, T.FLAT)
    )
    return TerrainConfig(columns=cols, num_levels=num_levels, seed=seed, **overrides)


def single_config(kind: TerrainType, num_levels: int = 1, **kw) -> TerrainConfig:
    """One column of a single type (tests, demos); ``num_levels`` rows of rising difficulty."""
    return TerrainConfig(columns=(kind,), num_levels=num_levels, **kw)


@dataclass(frozen=True)
class SubTerrain:
    """Description of one sub-terrain; lengths are whole heightfield cells from its corner.

    Attributes:
        kind: The terrain type.
        row: Grid row (difficulty level).
        col: Grid column.
        difficulty: In [0, 1].
        corner_xy_w: World x, y of the sub-terrain's (-x, -y) corner.
        n: Cells per side.
        spacing: Metres per cell.
        inner: Chebyshev distance in cells from the centre to the inner edge of the flat ring.
        platform: Half side in cells of the central platform.
        step_height: Riser height in metres (stairs).
        num_levels: Number of stair levels above the ring (stairs; the platform is the last).
        tread: Tread depth in cells (stairs).
        slope: Rise over run (slopes).
        stone_cells: Stone side in cells; ``stone_starts`` lists stone corners (cells) along
            one axis; a stone is every pair of starts.
        stone_gap: Gap in cells between stones.
        stone_depth: Gap depth in metres.
        rough_heights: Coarse vertex heights in metres, shape (m+1, m+1), [row(y), col(x)].
        rough_cells: Cells per coarse rough patch.
    """

    kind: TerrainType
    row: int
    col: int
    difficulty: float
    corner_xy_w: tuple[float, float]
    n: int
    spacing: float
    inner: int
    platform: int
    step_height: float = 0.0
    num_levels: int = 0
    tread: int = 0
    slope: float = 0.0
    stone_cells: int = 0
    stone_gap: int = 0
    stone_starts: tuple[int, ...] = ()
    stone_depth: float = 0.0
    rough_heights: np.ndarray | None = field(default=None, repr=False)
    rough_cells: int = 0

    @property
    def centre_xy_w(self) -> tuple[float, float]:
        """World x, y of the sub-terrain centre."""
        h = 0.5 * self.n * self.spacing
        return (self.corner_xy_w[0] + h, self.corner_xy_w[1] + h)

    @property
    def platform_height(self) -> float:
        """Height of the central platform (the env origin stands there)."""
        if self.kind == TerrainType.STAIRS_UP:
            return self.num_levels * self.step_height
        if self.kind == TerrainType.STAIRS_DOWN:
            return -self.num_levels * self.step_height
        run = (self.inner - self.platform) * self.spacing
        if self.kind == TerrainType.SLOPE_UP:
            return self.slope * run
        if self.kind == TerrainType.SLOPE_DOWN:
            return -self.slope * run
        return 0.0


def _is_multiple(v: float, s: float) -> bool:
    q = v / s
    return math.isfinite(q) and abs(q - round(q)) < 1e-6  # v / 5e-324 is inf: not a multiple


def _cells(v: float, s: float) -> int:
    return int(round(v / s))


def _lerp(rng: tuple[float, float], d: float) -> float:
    return rng[0] + d * (rng[1] - rng[0])


def _snap(v: float, s: float) -> int:
    return max(1, int(round(v / s)))


def describe(cfg: TerrainConfig, row: int, col: int) -> SubTerrain:
    """Describes sub-terrain (row, col): difficulty-scaled, cell-aligned parameters.

    Args:
        cfg: The terrain configuration.
        row: Difficulty level in [0, num_levels).
        col: Column in [0, len(columns)).
    """
    s, n = cfg.spacing, cfg.cells_per_sub
    d = cfg.difficulty(row)
    kind = cfg.columns[col]
    corner = (col * cfg.size_m, row * cfg.size_m)
    half = n // 2
    inner = half - _cells(cfg.sub_border_m, s)
    platform = _cells(cfg.platform_m / 2, s)
    base = {
        "kind": kind,
        "row": row,
        "col": col,
        "difficulty": d,
        "corner_xy_w": corner,
        "n": n,
        "spacing": s,
        "inner": inner,
        "platform": platform,
    }
    if kind in (TerrainType.STAIRS_UP, TerrainType.STAIRS_DOWN):
        tread = _cells(cfg.tread_m, s)
        treads = (inner - platform) // tread  # full treads between the ring and the platform
        return SubTerrain(
            **{**base, "platform": inner - treads * tread},
            step_height=_lerp(cfg.step_height_m, d),
            num_levels=treads + 1,
            tread=tread,
        )
    if kind in (TerrainType.SLOPE_UP, TerrainType.SLOPE_DOWN):
        return SubTerrain(**base, slope=_lerp(cfg.slope, d))
    if kind == TerrainType.STONES:
        w = _snap(_lerp(cfg.stone_size_m, d), s)
        g = max(2, _snap(_lerp(cfg.stone_gap_m, d), s))
        # Stones tile the band between the flat ring and the platform, a gap from each.
        lo = half - inner + g
        starts = tuple(range(lo, n - (half - inner) - g - w + 1, w + g))
        return SubTerrain(
            **base,
            stone_cells=w,
            stone_gap=g,
            stone_starts=starts,
            stone_depth=cfg.stone_depth_m,
        )
    if kind == TerrainType.ROUGH:
        q = _cells(cfg.rough_patch_m, s)
        m = n // q
        rng = np.random.default_rng([cfg.seed, row, col])
        a = _lerp(cfg.rough_amplitude_m, d)
        hz = rng.uniform(-a, a, size=(m + 1, m + 1))
        # Zero on the edge keeps the surface continuous with the neighbouring sub-terrains.
        hz[0, :] = hz[-1, :] = hz[:, 0] = hz[:, -1] = 0.0
        return SubTerrain(**base, rough_heights=hz, rough_cells=q)
    return SubTerrain(**base)


def rasterize(sub: SubTerrain) -> np.ndarray:
    """Heights of a sub-terrain's (n+1) x (n+1) samples from its description.

    Samples on an edge between two flat levels take the higher level, so the one-cell bevel of
    every riser lies on the lower side and both treads stay exactly flat up to the edge region
    the foothold margin excludes.

    Returns:
        Heights in metres, [row (y), col (x)]. Shape: (n+1, n+1).
    """
    n, s = sub.n, sub.spacing
    idx = np.arange(n + 1)
    half = n // 2
    cheb = np.maximum(np.abs(idx[None, :] - half), np.abs(idx[:, None] - half))
    e = sub.inner - cheb  # cells inward from the inner edge of the flat ring
    kind = sub.kind
    if kind == TerrainType.FLAT:
        return np.zeros((n + 1, n + 1))
    if kind == TerrainType.STAIRS_UP:
        level = np.where(e < 0, 0, np.minimum(e // sub.tread + 1, sub.num_levels))
        return level * sub.step_height
    if kind == TerrainType.STAIRS_DOWN:
        level = np.where(e <= 0, 0, np.minimum(-((-e) // sub.tread), sub.num_levels))
        return -level * sub.step_height
    if kind in (TerrainType.SLOPE_UP, TerrainType.SLOPE_DOWN):
        run = np.clip(e, 0, sub.inner - sub.platform) * s * sub.slope
        return run if kind == TerrainType.SLOPE_UP else -run
    if kind == TerrainType.STONES:
        on = np.zeros(n + 1, dtype=bool)
        for a in sub.stone_starts:
            on[a : a + sub.stone_cells + 1] = True
        stone = on[None, :] & on[:, None]
        keep = (e <= 0) | (cheb <= sub.platform) | stone
        return np.where(keep, 0.0, -sub.stone_depth)
    if kind == TerrainType.ROUGH:
        return _rough_samples(sub)
    raise ConfigError(f"unknown terrain type {kind}")


def _rough_samples(sub: SubTerrain) -> np.ndarray:
    """Coarse triangles interpolated at the fine samples with MuJoCo's cell diagonal.

    The coarse cells split along the same (r, c)-(r+1, c+1) diagonal as MuJoCo's fine cells, and
    the coarse diagonal passes through fine sample points, so the fine triangulation refines the
    coarse one: the compiled hfield is exactly the coarse piecewise-planar surface.
    """
    q, hz = sub.rough_cells, sub.rough_heights
    idx = np.arange(sub.n + 1)
    ci = np.minimum(idx // q, hz.shape[1] - 2)
    fu = (idx - ci * q) / q
    cc, rr = np.meshgrid(ci, ci)  # cc: column cell per sample column, rr: row cell
    fu_x, fv_y = np.meshgrid(fu, fu)
    z00 = hz[rr, cc]
    z01 = hz[rr, cc + 1]
    z10 = hz[rr + 1, cc]
    z11 = hz[rr + 1, cc + 1]
    lower = fu_x >= fv_y
    zl = z00 + fu_x * (z01 - z00) + fv_y * (z11 - z01)
    zu = z00 + fv_y * (z10 - z00) + fu_x * (z11 - z10)
    return np.where(lower, zl, zu)


@dataclass(frozen=True)
class TerrainGrid:
    """Descriptions and heights of the whole curriculum grid.

    Attributes:
        config: The configuration it was generated from.
        subs: Sub-terrain descriptions, row-major: ``subs[row * num_cols + col]``.
        heightfield: The one geometry (float32, CPU).
        origins_w: Env spawn points: sub-terrain centres at platform height.
            Shape: (num_levels, num_cols, 3).
    """

    config: TerrainConfig
    subs: tuple[SubTerrain, ...]
    heightfield: HeightField
    origins_w: torch.Tensor

    @property
    def num_levels(self) -> int:
        """Rows of the grid."""
        return self.config.num_levels

    @property
    def num_cols(self) -> int:
        """Columns of the grid."""
        return len(self.config.columns)

    def sub(self, row: int, col: int) -> SubTerrain:
        """Description of sub-terrain (row, col)."""
        return self.subs[row * self.num_cols + col]


def generate(cfg: TerrainConfig) -> TerrainGrid:
    """Generates the grid: descriptions first, then the heightfield from them.

    World frame: the (-x, -y) corner of sub-terrain (0, 0) is the world origin; the border extends
    to negative coordinates. Deterministic in ``cfg`` (including ``cfg.seed``).
    """
    n, b, s = cfg.cells_per_sub, cfg.border_cells, cfg.spacing
    rows, cols = cfg.num_levels, len(cfg.columns)
    heights = np.zeros((rows * n + 2 * b + 1, cols * n + 2 * b + 1))
    subs = []
    origins = np.zeros((rows, cols, 3))
    for r in range(rows):
        for c in range(cols):
            sub = describe(cfg, r, c)
            subs.append(sub)
            h = rasterize(sub)
            r0, c0 = b + r * n, b + c * n
            # Shared edge samples are 0 on both sides (flat ring, rough edge): overwriting is exact.
            heights[r0 : r0 + n + 1, c0 : c0 + n + 1] = h
            cx, cy = sub.centre_xy_w
            origins[r, c] = (cx, cy, h[n // 2, n // 2])  # the centre sample (rough: random)
    hf = HeightField.from_tensor(
        torch.from_numpy(heights).to(torch.float32), (-cfg.border_m, -cfg.border_m), s
    )
    return TerrainGrid(
        config=cfg,
        subs=tuple(subs),
        heightfield=hf,
        origins_w=torch.from_numpy(origins).to(torch.float32),
    )


def grid_extent_m(cfg: TerrainConfig) -> tuple[float, float]:
    """World size (x, y) of the whole grid including the border."""
    return (
        len(cfg.columns) * cfg.size_m + 2 * cfg.border_m,
        cfg.num_levels * cfg.size_m + 2 * cfg.border_m,
    )


__all__ = [
    "ALL_TYPES",
    "SubTerrain",
    "TerrainConfig",
    "TerrainGrid",
    "TerrainType",
    "curriculum_config",
    "describe",
    "generate",
    "grid_extent_m",
    "rasterize",
    "single_config",
]
