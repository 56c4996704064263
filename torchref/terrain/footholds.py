"""Foothold polygons built from the generator's own sub-terrain descriptions.

Every polygon is convex, counter-clockwise in world x-y, and carries the plane of the surface
it lies on (built as ``z = c + g_x x + g_y y``, stored anchored at its first vertex). Polygons
are shrunk inward by a margin: the edge margin (>= one heightfield cell) for stairs, stones,
slopes, platforms and flat ground, so no foothold reaches a riser bevel or a slope ridge the
heightfield cannot represent exactly; the rough margin for rough-ground triangles, whose
surface is continuous. Inside a polygon the heightfield equals the polygon's plane exactly
(checked in ``tests/test_footholds.py``).

The polygons are never guessed back from the heightfield: both are computed from the same
:class:`~torchref.terrain.generator.SubTerrain` description.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

from torchref.exceptions import TerrainError
from torchref.terrain.generator import SubTerrain, TerrainGrid, TerrainType

MAX_VERTICES = 4
"""Every foothold is a triangle or a quadrilateral (padded to 4 vertices)."""


@dataclass(frozen=True)
class Footholds:
    """P convex foothold polygons with their planes (world frame).

    Attributes:
        vertices_xy_w: Counter-clockwise vertices; triangles repeat their last vertex.
            Shape: (P, 4, 2).
        num_vertices: Number of distinct vertices (3 or 4). Shape: (P,), int64.
        plane: Plane ``(z_0, g_x, g_y)``: height ``z_0`` at vertex 0 and slope, so
            ``z = z_0 + g_x (x - x_0) + g_y (y - y_0)`` (anchored at a vertex so float32 keeps
            sub-millimetre accuracy far from the world origin). Shape: (P, 3).
        kind: :class:`~torchref.terrain.generator.TerrainType` of the source. Shape: (P,), int64.
        sub_index: Row-major sub-terrain index, -1 for the outer border. Shape: (P,), int64.
    """

    vertices_xy_w: torch.Tensor
    num_vertices: torch.Tensor
    plane: torch.Tensor
    kind: torch.Tensor
    sub_index: torch.Tensor

    @property
    def num_polygons(self) -> int:
        """Number of polygons P."""
        return int(self.vertices_xy_w.shape[0])

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> Footholds:
        """Copy with floating tensors on ``device``/``dtype`` and integer tensors on ``device``."""
        return dataclasses.replace(
            self,
            vertices_xy_w=self.vertices_xy_w.to(device=device, dtype=dtype),
            plane=self.plane.to(device=device, dtype=dtype),
            num_vertices=self.num_vertices.to(device=device),
            kind=self.kind.to(device=device),
            sub_index=self.sub_index.to(device=device),
        )

    def normals_w(self) -> torch.Tensor:
        """Upward unit plane normals. Shape: (P, 3)."""
        g = self.plane[:, 1:]
        n = torch.cat([-g, torch.ones_like(g[:, :1])], dim=-1)
        return n / n.norm(dim=-1, keepdim=True)

    def plane_height(self, poly_id: torch.Tensor, xy_w: torch.Tensor) -> torch.Tensor:
        """Height of polygon ``poly_id``'s plane at ``xy_w``.

        Args:
            poly_id: Polygon ids. Shape: (B,).
            xy_w: World x, y. Shape: (B, 2).

        Returns:
            Heights. Shape: (B,).
        """
        p = self.plane.index_select(0, poly_id)
        d = xy_w - self.vertices_xy_w[:, 0].index_select(0, poly_id)
        return p[:, 0] + p[:, 1] * d[:, 0] + p[:, 2] * d[:, 1]

    def shapely_polygons(self) -> list:
        """The polygons as shapely objects (tests and plots; host only)."""
        import shapely

        v = self.vertices_xy_w.detach().cpu().double().numpy()
        k = self.num_vertices.cpu().numpy()
        return [shapely.Polygon(v[i, : k[i]]) for i in range(len(k))]


# --- polygon geometry (build time, numpy) ---------------------------------------------------


def shrink_convex(vertices: np.ndarray, margin: float) -> np.ndarray | None:
    """Offsets a counter-clockwise convex polygon inward by ``margin`` (exact for convex input).

    Each edge line moves inward by ``margin``; new vertices are the intersections of consecutive
    moved lines. Returns None if the polygon collapses (an edge would reverse).

    Args:
        vertices: Counter-clockwise vertices. Shape: (k, 2).
        margin: Inward offset in metres (>= 0).

    Returns:
        Shrunk vertices, shape (k, 2), or None.
    """
    v = np.asarray(vertices, dtype=np.float64)
    if margin <= 0:
        return v.copy()
    e = np.roll(v, -1, axis=0) - v
    length = np.linalg.norm(e, axis=1)
    n_in = np.stack([-e[:, 1], e[:, 0]], axis=1) / length[:, None]
    offset = np.einsum("ij,ij->i", n_in, v) + margin  # moved line i: n_i . x = offset_i
    prev = np.roll(np.arange(len(v)), 1)
    a = np.stack([n_in[prev], n_in], axis=1)  # (k, 2, 2): lines (i-1, i) meet at vertex i
    rhs = np.stack([offset[prev], offset], axis=1)
    out = np.linalg.solve(a, rhs[..., None])[..., 0]
    e_new = np.roll(out, -1, axis=0) - out
    if np.any(np.einsum("ij,ij->i", e_new, e) <= 1e-12):
        return None
    return out


def _rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def _ring(cx: float, cy: float, a: float, outer: float, margin: float) -> list[np.ndarray]:
    """The square ring ``a <= cheb <= outer`` (half sides), shrunk, as four rectangles."""
    a, b = a + margin, outer - margin
    if b - a <= 1e-9:
        return []
    if a <= 1e-12:  # a filled square
        return [_rect(cx - b, cy - b, cx + b, cy + b)]
    return [
        _rect(cx - b, cy + a, cx + b, cy + b),
        _rect(cx - b, cy - b, cx + b, cy - a),
        _rect(cx - b, cy - a, cx - a, cy + a),
        _rect(cx + a, cy - a, cx + b, cy + a),
    ]


def _flat(polys: list[np.ndarray], z: float) -> list[tuple[np.ndarray, tuple[float, float, float]]]:
    return [(p, (z, 0.0, 0.0)) for p in polys]


def sub_terrain_polygons(
    sub: SubTerrain, edge_margin: float, rough_margin: float
) -> list[tuple[np.ndarray, tuple[float, float, float]]]:
    """Foothold polygons of one sub-terrain from its description.

    Args:
        sub: The description.
        edge_margin: Shrink at edges, in metres (>= one cell).
        rough_margin: Shrink of rough triangles, in metres.

    Returns:
        ``[(vertices (k, 2) counter-clockwise, (c, g_x, g_y)), ...]`` in the world frame.
    """
    s, m = sub.spacing, edge_margin
    cx, cy = sub.centre_xy_w
    half = 0.5 * sub.n * s
    inner = sub.inner * s
    plat = sub.platform * s
    kind = sub.kind
    out: list = []
    if kind == TerrainType.FLAT:
        return _flat(_ring(cx, cy, 0.0, half, m), 0.0)
    if kind == TerrainType.ROUGH:
        return _rough_polygons(sub, rough_margin)
    ring = _flat(_ring(cx, cy, inner, half, m), 0.0)
    if kind in (TerrainType.STAIRS_UP, TerrainType.STAIRS_DOWN):
        sign = 1.0 if kind == TerrainType.STAIRS_UP else -1.0
        t = sub.tread * s
        for k in range(1, sub.num_levels):
            z = sign * k * sub.step_height
            out += _flat(_ring(cx, cy, inner - k * t, inner - (k - 1) * t, m), z)
        out += _flat(_ring(cx, cy, 0.0, plat, m), sign * sub.num_levels * sub.step_height)
        return ring + out
    if kind in (TerrainType.SLOPE_UP, TerrainType.SLOPE_DOWN):
        sign = 1.0 if kind == TerrainType.SLOPE_UP else -1.0
        k = sign * sub.slope
        a, A = plat, inner
        # Right face, then rotated by 90 degrees: z = k (A - d) with d the distance along the
        # face's outward axis (d = x - cx on the right face).
        base = np.array([[a, -a], [A, -A], [A, A], [a, a]])
        for q in range(4):
            c, sn = np.cos(q * np.pi / 2), np.sin(q * np.pi / 2)
            rot = np.array([[c, -sn], [sn, c]])
            v = base @ rot.T + np.array([cx, cy])
            axis = rot @ np.array([1.0, 0.0])  # outward axis of this face
            gx, gy = -k * axis[0], -k * axis[1]
            c0 = k * A - gx * cx - gy * cy
            shrunk = shrink_convex(v, m)
            if shrunk is not None:
                out.append((shrunk, (c0, gx, gy)))
        out += _flat(_ring(cx, cy, 0.0, plat, m), k * (A - a))
        return ring + out
    if kind == TerrainType.STONES:
        x0, y0 = sub.corner_xy_w
        w = sub.stone_cells * s
        lo_p, hi_p = sub.n // 2 - sub.platform, sub.n // 2 + sub.platform
        for i in sub.stone_starts:
            for j in sub.stone_starts:
                inside_x = i >= lo_p and i + sub.stone_cells <= hi_p
                inside_y = j >= lo_p and j + sub.stone_cells <= hi_p
                if inside_x and inside_y:
                    continue  # entirely on the platform
                xa, ya = x0 + i * s + m, y0 + j * s + m
                if w - 2 * m > 1e-9:
                    out.append((_rect(xa, ya, xa + w - 2 * m, ya + w - 2 * m), (0.0, 0.0, 0.0)))
        out += _flat(_ring(cx, cy, 0.0, plat, m), 0.0)
        return ring + out
    raise TerrainError(f"unknown terrain type {kind}")


def _rough_polygons(sub: SubTerrain, margin: float) -> list:
    """Both planar triangles of every coarse rough cell, split like MuJoCo's cells."""
    q, hz, s = sub.rough_cells, sub.rough_heights, sub.spacing
    Q = q * s
    x0, y0 = sub.corner_xy_w
    m = hz.shape[0] - 1
    out = []
    for r in range(m):
        for c in range(m):
            z00, z01, z10, z11 = hz[r, c], hz[r, c + 1], hz[r + 1, c], hz[r + 1, c + 1]
            xa, ya = x0 + c * Q, y0 + r * Q
            tris = (
                (np.array([[xa, ya], [xa + Q, ya], [xa + Q, ya + Q]]), z01 - z00, z11 - z01),
                (np.array([[xa, ya], [xa + Q, ya + Q], [xa, ya + Q]]), z11 - z10, z10 - z00),
            )
            for v, dzx, dzy in tris:
                gx, gy = dzx / Q, dzy / Q
                plane = (z00 - gx * xa - gy * ya, gx, gy)
                shrunk = shrink_convex(v, margin)
                if shrunk is not None:
                    out.append((shrunk, plane))
    return out


def build_footholds(grid: TerrainGrid) -> Footholds:
    """All foothold polygons of a generated grid, plus the outer border's flat ring.

    Args:
        grid: The generated terrain grid.

    Returns:
        The polygons (float32, CPU).
    """
    cfg = grid.config
    verts, counts, planes, kinds, subs = [], [], [], [], []

    def add(polys, kind: int, sub_id: int) -> None:
        for v, plane in polys:
            k = len(v)
            if k > MAX_VERTICES or k < 3:
                raise TerrainError(f"foothold with {k} vertices; expected 3 or 4")
            pad = np.concatenate([v, np.repeat(v[-1:], MAX_VERTICES - k, axis=0)])
            verts.append(pad)
            counts.append(k)
            c, gx, gy = plane
            planes.append((c + gx * v[0, 0] + gy * v[0, 1], gx, gy))
            kinds.append(kind)
            subs.append(sub_id)

    for i, sub in enumerate(grid.subs):
        add(sub_terrain_polygons(sub, cfg.edge_margin_m, cfg.rough_margin_m), int(sub.kind), i)
    # Outer border: the ring between the grid and the heightfield's edge.
    x0, y0, x1, y1 = grid.heightfield.bounds
    gx1, gy1 = len(cfg.columns) * cfg.size_m, cfg.num_levels * cfg.size_m
    m = cfg.edge_margin_m
    border = [
        _rect(x0 + m, y0 + m, x1 - m, -m),
        _rect(x0 + m, gy1 + m, x1 - m, y1 - m),
        _rect(x0 + m, m, -m, gy1 - m),
        _rect(gx1 + m, m, x1 - m, gy1 - m),
    ]
    add(_flat(border, 0.0), int(TerrainType.FLAT), -1)
    return Footholds(
        vertices_xy_w=torch.from_numpy(np.asarray(verts)).to(torch.float32),
        num_vertices=torch.tensor(counts, dtype=torch.int64),
        plane=torch.from_numpy(np.asarray(planes, dtype=np.float64)).to(torch.float32),
        kind=torch.tensor(kinds, dtype=torch.int64),
        sub_index=torch.tensor(subs, dtype=torch.int64),
    )
