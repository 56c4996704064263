"""The terrain a dashboard shows: one curriculum sub-terrain as a height-coloured mesh plus the
outlines of its foothold polygons.

Terrains come from :mod:`torchref.terrain.generator` (a one-column grid of the chosen type with
``NUM_LEVELS`` difficulty rows, cached per type, so switching type or difficulty costs one
generation at most). Envs stand on the chosen row; the mesh shows that row's sub-terrain only, so
the browser gets ~51k triangles rather than the whole column.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import matplotlib
import numpy as np
import torch
import trimesh

from torchref.exceptions import ConfigError
from torchref.terrain.footholds import Footholds, build_footholds
from torchref.terrain.generator import SubTerrain, TerrainGrid, TerrainType, generate, single_config
from torchref.terrain.heightfield import HeightField
from torchref.terrain.index import FootholdIndex, build_index
from torchref.terrain.mesh import heightfield_arrays

NUM_LEVELS = 5
"""Difficulty rows of each cached grid: difficulty d is shown on row round(d (NUM_LEVELS - 1))."""

TERRAIN_NAMES: dict[str, TerrainType] = {t.name.lower(): t for t in TerrainType}
"""GUI names of the terrain types (``"stairs_up"`` etc.)."""

DISPLAY_FACES = 6000
"""Triangles of the shown mesh after quadric decimation. The sub-terrains are piecewise planar
(treads, slopes, stones, 0.4 m rough patches), so 51k cell triangles decimate to 6k with the
surface within 0.2 mm of the heightfield (measured on every type at difficulty 1); software
WebGL draws the page several times faster."""

OUTLINE_LIFT_M = 0.006
"""Foothold outlines float this far above their plane so the mesh never hides them."""


@dataclass(frozen=True)
class DashboardTerrain:
    """One sub-terrain ready for the scene, with the grid its queries run on.

    Attributes:
        kind: Terrain type.
        level: Difficulty row in [0, NUM_LEVELS).
        difficulty: In [0, 1].
        grid: The generated one-column grid (its heightfield answers height queries).
        footholds: All foothold polygons of the grid.
        index: Their grid index (footstep projection), float32 on the CPU.
        sub: Description of the shown sub-terrain.
        vertices_w: Display-mesh vertices of the shown sub-terrain. Shape: (V, 3).
        faces: Display-mesh triangles (the heightfield's MuJoCo triangles, decimated to
            ``DISPLAY_FACES``). Shape: (F, 3).
        vertex_colors: RGBA per vertex (height colour map). Shape: (V, 4), uint8.
        outline_segments_w: Foothold polygon edges of the shown sub-terrain. Shape: (M, 2, 3).
    """

    kind: TerrainType
    level: int
    difficulty: float
    grid: TerrainGrid
    footholds: Footholds
    index: FootholdIndex
    sub: SubTerrain
    vertices_w: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray
    outline_segments_w: np.ndarray

    @property
    def heightfield(self) -> HeightField:
        """The grid's heightfield (world frame, float32, CPU)."""
        return self.grid.heightfield

    @property
    def origin_w(self) -> np.ndarray:
        """Spawn point of the shown sub-terrain: its centre at platform height. Shape: (3,)."""
        return self.grid.origins_w[self.level, 0].numpy().astype(np.float64)

    def trimesh(self) -> trimesh.Trimesh:
        """The shown sub-terrain as a vertex-coloured trimesh."""
        return trimesh.Trimesh(
            vertices=self.vertices_w,
            faces=self.faces,
            vertex_colors=self.vertex_colors,
            process=False,
        )


def parse_terrain_name(name: str) -> TerrainType:
    """GUI name (case-insensitive) to :class:`TerrainType`.

    Raises:
        ConfigError: an unknown name (the message lists the known ones).
    """
    key = str(name).strip().lower()
    if key not in TERRAIN_NAMES:
        raise ConfigError(f"terrain must be one of {sorted(TERRAIN_NAMES)}, got {name!r}")
    return TERRAIN_NAMES[key]


def difficulty_level(difficulty: float) -> int:
    """Row of a difficulty in [0, 1] (clamped; NaN counts as 0)."""
    d = float(difficulty)
    d = 0.0 if not np.isfinite(d) else min(1.0, max(0.0, d))
    return int(round(d * (NUM_LEVELS - 1)))


@functools.lru_cache(maxsize=len(TerrainType))
def _grid(kind: TerrainType, seed: int) -> tuple[TerrainGrid, Footholds, FootholdIndex]:
    grid = generate(single_config(kind, num_levels=NUM_LEVELS, seed=seed))
    footholds = build_footholds(grid)
    return grid, footholds, build_index(footholds, grid.heightfield)


def _height_colors(z: np.ndarray) -> np.ndarray:
    lo, hi = float(z.min()), float(z.max())
    s = (z - lo) / (hi - lo) if hi - lo > 1e-6 else np.full_like(z, 0.5)
    rgba = matplotlib.colormaps["terrain"](0.22 + 0.5 * s)
    return (rgba * 255).astype(np.uint8)


def _outlines(footholds: Footholds, sub_index: int) -> np.ndarray:
    keep = (footholds.sub_index == sub_index).numpy()
    v = footholds.vertices_xy_w.numpy()[keep].astype(np.float64)  # (P, 4, 2)
    n = footholds.num_vertices.numpy()[keep]
    plane = footholds.plane.numpy()[keep].astype(np.float64)
    if v.shape[0] == 0:
        return np.zeros((0, 2, 3))
    z = (
        plane[:, :1]
        + plane[:, 1:2] * (v[..., 0] - v[:, :1, 0])
        + plane[:, 2:3] * (v[..., 1] - v[:, :1, 1])
    )
    p = np.concatenate([v, z[..., None] + OUTLINE_LIFT_M], axis=-1)  # (P, 4, 3)
    k = np.arange(4)[None, :]
    nxt = (k + 1) % n[:, None]  # a triangle closes 3 -> 1 and skips its padded 4th vertex
    rows = np.arange(len(n))[:, None]
    seg = np.stack([p, p[rows, nxt]], axis=2)  # (P, 4, 2, 3)
    return seg[k.repeat(len(n), 0) < n[:, None]]


def build_terrain(kind: TerrainType | str, difficulty: float, seed: int = 0) -> DashboardTerrain:
    """The sub-terrain of ``kind`` at ``difficulty`` (clamped to [0, 1]), ready for the scene.

    Args:
        kind: Terrain type or its GUI name.
        difficulty: In [0, 1]; mapped to one of ``NUM_LEVELS`` rows.
        seed: Seed of the random parts (rough ground).
    """
    kind = parse_terrain_name(kind) if isinstance(kind, str) else TerrainType(kind)
    return _build(kind, difficulty_level(difficulty), int(seed))


@functools.lru_cache(maxsize=2 * NUM_LEVELS)
def _build(kind: TerrainType, level: int, seed: int) -> DashboardTerrain:
    grid, footholds, index = _grid(kind, seed)
    sub = grid.sub(level, 0)
    hf = grid.heightfield
    b = grid.config.border_cells
    r0, c0 = b + level * sub.n, b
    patch = hf.heights[r0 : r0 + sub.n + 1, c0 : c0 + sub.n + 1]
    origin = hf.origin_xy_w + hf.spacing * torch.tensor([c0, r0], dtype=hf.dtype)
    verts, faces = heightfield_arrays(HeightField(patch, origin, hf.spacing))
    mesh = trimesh.Trimesh(verts, faces, process=False)
    if len(faces) > DISPLAY_FACES:
        mesh = mesh.simplify_quadric_decimation(face_count=DISPLAY_FACES, aggression=2)
    verts, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    return DashboardTerrain(
        kind=kind,
        level=level,
        difficulty=grid.config.difficulty(level),
        grid=grid,
        footholds=footholds,
        index=index,
        sub=sub,
        vertices_w=verts,
        faces=faces,
        vertex_colors=_height_colors(verts[:, 2]),
        outline_segments_w=_outlines(footholds, level * grid.num_cols),
    )


def terrain_height(terrain: DashboardTerrain, xy_w: torch.Tensor) -> torch.Tensor:
    """Terrain height under points (MuJoCo's triangles; off-map points take the border's).

    Args:
        terrain: The dashboard terrain.
        xy_w: World x, y. Shape: (B, 2).

    Returns:
        Heights in metres, in ``xy_w``'s dtype. Shape: (B,).
    """
    hf = terrain.heightfield.to(dtype=xy_w.dtype)
    return hf.height_at(xy_w)
