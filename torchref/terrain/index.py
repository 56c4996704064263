"""Grid index of foothold polygons and the batched projection of footsteps onto them.

Paper Sec. III-B: "the terrain is divided into a grid, and each grid cell stores an array of
possible polygons to project to from within its grid cell. To query the projection operation,
the desired foothold is projected onto every polygon in its corresponding grid cell, and the
shortest projection is taken."

Build time (numpy, once per terrain): a polygon ``P`` is a candidate of cell ``C`` iff
``dist(C, P) <= min(U_C, reach)`` where ``U_C = min_P max_{corner} dist(corner, P)`` bounds the
distance from any point of the cell to its nearest polygon (distance to a convex set is convex, so
its maximum over the cell is at a corner). Hence, for every point whose nearest polygon lies
within ``reach``, that polygon is among its cell's candidates and the projection is exact (equal
to brute force over all polygons; tested). Candidate lists are padded to a common length K by
repeating a candidate (harmless for a minimum), so a query is dense tensor arithmetic.

Query time (torch, any device, no Python loop over points or polygons, no sync): for each point,
over its cell's K candidates and their 4 edges: point-in-convex-polygon by edge cross products,
else the nearest point on the edges; the nearest over all candidates wins.

Bad input (fast path :meth:`FootholdIndex.project`): never NaN. A point that is non-finite, off
the map, in an empty cell (no polygon within ``reach``) gets ``valid = False`` and the fallback
"stay where you are": its (map-clamped, NaN -> map origin) x, y with the heightfield's height and
slope. The checked entry point :meth:`FootholdIndex.project_checked` raises typed errors instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from torchref.exceptions import (
    ConfigError,
    DeviceError,
    EmptyCellError,
    NonFiniteError,
    OffMapError,
    ShapeError,
    TerrainError,
)
from torchref.terrain.footholds import Footholds
from torchref.terrain.heightfield import HeightField

MAX_SLOPE = 1e3
"""Steepest foothold plane ``|dz/dx|``, ``|dz/dy|`` :func:`build_index` accepts (a foothold
is walkable: 1e3 is 89.9 degrees; larger gradients are corrupted planes whose heights
overflow)."""


@dataclass(frozen=True)
class IndexConfig:
    """Foothold grid-index parameters."""

    cell_m: float = 0.2
    """Side of an index cell in metres. 0.2 m divides the 0.4 m rough patches (the map origin
    is patch-aligned), so a cell meets at most one patch diagonal: at most 8 candidates on the
    default terrains, vs 16 with 0.25 m cells."""
    reach_m: float = 0.6
    """Largest projection distance served exactly; a cell with no polygon this close is empty."""
    pair_chunk: int = 400_000
    """Cell-polygon pairs evaluated per numpy chunk at build time (bounds build memory)."""

    max_cells: int = 4_000_000
    """Largest cell count of an index (build memory grows with it): a map and ``cell_m`` that
    need more are refused instead of exhausting memory."""
    max_pairs: int = 20_000_000
    """Largest number of cell-polygon pairs the build examines (~100 bytes each): a ``reach_m``
    of metres on the full curriculum needs tens of millions (3.8 M at the default 0.6 m) and is
    refused instead of exhausting memory."""

    def __post_init__(self) -> None:
        values = (self.cell_m, self.reach_m, self.pair_chunk, self.max_cells, self.max_pairs)
        if not all(math.isfinite(v) and v > 0 for v in values):
            raise ConfigError(
                "cell_m, reach_m, pair_chunk, max_cells and max_pairs must be finite and > 0, "
                f"got {values}"
            )


@dataclass(frozen=True)
class Projection:
    """Result of projecting B points onto the footholds.

    Attributes:
        pos_w: Projected point on the foothold plane (world). Shape: (B, 3).
        roll: Terrain roll at the projection in the stance-yaw frame (rad). Shape: (B,).
        pitch: Terrain pitch at the projection in the stance-yaw frame (rad); positive when the
            terrain descends along the stance heading. Shape: (B,).
        normal_w: Upward unit normal of the foothold plane. Shape: (B, 3).
        poly_id: Chosen polygon, -1 where the fallback was used. Shape: (B,), int64.
        distance: Horizontal projection distance in metres (0 inside a polygon). Shape: (B,).
        inside: The point was already inside its polygon (returned unchanged). Shape: (B,), bool.
        valid: Finite, on the map and in a non-empty cell; False means the fallback (the
            point itself on the heightfield) was returned. Shape: (B,), bool.
    """

    pos_w: torch.Tensor
    roll: torch.Tensor
    pitch: torch.Tensor
    normal_w: torch.Tensor
    poly_id: torch.Tensor
    distance: torch.Tensor
    inside: torch.Tensor
    valid: torch.Tensor


def terrain_roll_pitch(normal_w: torch.Tensor, yaw: torch.Tensor):
    """Roll and pitch (intrinsic Z-Y-X after ``yaw``) that align a foot's z axis with a normal.

    With ``R = Rz(yaw) Ry(pitch) Rx(roll)``, ``R e_z = normal``: in the yaw frame the normal is
    ``(cos(roll) sin(pitch), -sin(roll), cos(roll) cos(pitch))``.

    Args:
        normal_w: Unit normals (world). Shape: (B, 3).
        yaw: Stance yaw. Shape: (B,).

    Returns:
        ``(roll, pitch)``, each (B,).
    """
    c, s = torch.cos(yaw), torch.sin(yaw)
    nx = c * normal_w[:, 0] + s * normal_w[:, 1]
    ny = -s * normal_w[:, 0] + c * normal_w[:, 1]
    nz = normal_w[:, 2]
    pitch = torch.atan2(nx, nz)
    roll = torch.atan2(-ny, torch.sqrt(nx * nx + nz * nz))
    return roll, pitch


@dataclass(frozen=True)
class FootholdIndex:
    """Padded per-cell candidate lists over the map, plus per-edge data for the projection.

    Attributes:
        footholds: The polygons.
        heightfield: The terrain (for the fallback of invalid queries).
        origin_xy_w: World x, y of the (-x, -y) corner of cell (0, 0). Shape: (2,).
        cell_m: Cell side in metres.
        nx: Cells along x.
        ny: Cells along y.
        reach_m: Projection reach used at build time.
        candidates: Candidate polygon ids per cell (row-major, ``iy * nx + ix``), padded by
            repetition. Shape: (ny * nx, K), int64.
        num_candidates: Distinct candidates per cell (0 = empty). Shape: (ny * nx,), int64.
        cell_valid: 1.0 where the cell has a candidate, else 0.0. Shape: (ny * nx,).
        edge_start: First vertex of every polygon edge. Shape: (P, 4, 2).
        edge_vec: Edge vectors (zero for padding). Shape: (P, 4, 2).
        edge_inv_len2: 1 / squared edge length (0 for padding). Shape: (P, 4).
        edge_table: The three above, field-major (:func:`pack_edges`). Shape: (5, P, 4).
    """

    footholds: Footholds
    heightfield: HeightField
    origin_xy_w: torch.Tensor
    cell_m: float
    nx: int
    ny: int
    reach_m: float
    candidates: torch.Tensor
    num_candidates: torch.Tensor
    cell_valid: torch.Tensor
    edge_start: torch.Tensor
    edge_vec: torch.Tensor
    edge_inv_len2: torch.Tensor
    edge_table: torch.Tensor

    @property
    def max_candidates(self) -> int:
        """The padded candidate count K."""
        return int(self.candidates.shape[1])

    @property
    def device(self) -> torch.device:
        """Device of the index tensors."""
        return self.candidates.device

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> FootholdIndex:
        """Copy on ``device`` with floating tensors in ``dtype``."""
        f = {"device": device, "dtype": dtype}
        footholds = self.footholds.to(device, dtype)
        # Edge data are recomputed from the vertices in the new dtype (a float32 -> float64
        # cast of 1/|d|^2 would keep float32 rounding).
        start, vec, inv = _edge_data(footholds.vertices_xy_w)
        return FootholdIndex(
            footholds=footholds,
            heightfield=self.heightfield.to(device, dtype),
            origin_xy_w=self.origin_xy_w.to(**f),
            cell_m=self.cell_m,
            nx=self.nx,
            ny=self.ny,
            reach_m=self.reach_m,
            candidates=self.candidates.to(device=device),
            num_candidates=self.num_candidates.to(device=device),
            cell_valid=self.cell_valid.to(**f),
            edge_start=start,
            edge_vec=vec,
            edge_inv_len2=inv,
            edge_table=pack_edges(start, vec, inv),
        )

    # --- queries -------------------------------------------------------------------------

    def cell_of(self, xy_w: torch.Tensor):
        """Cell ids of points (clamped to the map; NaN -> cell 0) and an on-map mask.

        Args:
            xy_w: World x, y. Shape: (B, 2).

        Returns:
            ``(cell_id (B,) int64, on_map (B,) bool)``.
        """
        uv = (xy_w - self.origin_xy_w) / self.cell_m
        finite = torch.isfinite(uv).all(dim=-1)
        uv = torch.nan_to_num(uv, nan=0.0, posinf=0.0, neginf=0.0)
        ix = uv[:, 0].floor()
        iy = uv[:, 1].floor()
        on_map = finite & (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny)
        ix = ix.clamp(0, self.nx - 1).long()
        iy = iy.clamp(0, self.ny - 1).long()
        return iy * self.nx + ix, on_map

    def project(self, xy_w: torch.Tensor, yaw: torch.Tensor) -> Projection:
        """Projects points onto the nearest foothold (fast path: no validation, no sync).

        Args:
            xy_w: Desired footstep x, y (world). Shape: (B, 2).
            yaw: Stance yaw, the frame of the returned roll and pitch. Shape: (B,).

        Returns:
            The :class:`Projection`; invalid points get the documented fallback.
        """
        if xy_w.shape[0] == 0:  # a static shape: no sync, and no 0-row reshape below
            return _empty_projection(xy_w)
        cell, on_map = self.cell_of(xy_w)
        q = torch.nan_to_num(xy_w, nan=0.0, posinf=0.0, neginf=0.0)
        q = torch.where(on_map[:, None], q, self._clamp_to_map(q))
        cand = self.candidates.index_select(0, cell)  # (B, K)
        proj_xy, dist2, inside, pid = _project_candidates(q, cand, self.edge_table)
        valid = on_map & (self.cell_valid.index_select(0, cell) > 0)
        vf = valid.to(q.dtype)[:, None]
        xy = vf * proj_xy + (1 - vf) * q
        n_poly = _plane_normal(self.footholds.plane.index_select(0, pid))
        z_poly = self.footholds.plane_height(pid, proj_xy)
        z_hf, n_hf = self.heightfield.height_and_normal_at(q)
        z = vf[:, 0] * z_poly + (1 - vf[:, 0]) * z_hf
        normal = vf * n_poly + (1 - vf) * n_hf
        roll, pitch = terrain_roll_pitch(normal, yaw)
        return Projection(
            pos_w=torch.cat([xy, z[:, None]], dim=-1),
            roll=roll,
            pitch=pitch,
            normal_w=normal,
            poly_id=torch.where(valid, pid, torch.full_like(pid, -1)),
            distance=dist2.sqrt() * vf[:, 0],
            inside=inside & valid,
            valid=valid,
        )

    def project_checked(self, xy_w: torch.Tensor, yaw: torch.Tensor) -> Projection:
        """Like :meth:`project`, but validates the input and raises instead of falling back.

        Raises:
            ShapeError: ``xy_w`` is not (B, 2) or ``yaw`` not (B,).
            DeviceError: an input is on another device than the index.
            NonFiniteError: an input holds NaN or inf.
            OffMapError: a point lies outside the indexed map.
            EmptyCellError: a point's cell has no foothold within ``reach_m``.
        """
        if not isinstance(xy_w, torch.Tensor) or xy_w.dim() != 2 or xy_w.shape[1] != 2:
            raise ShapeError(f"xy_w must have shape (B, 2), got {getattr(xy_w, 'shape', None)}")
        if not isinstance(yaw, torch.Tensor) or yaw.shape != xy_w.shape[:1]:
            raise ShapeError(f"yaw must have shape ({xy_w.shape[0]},)")
        for name, t in (("xy_w", xy_w), ("yaw", yaw)):
            if t.device != self.device:
                raise DeviceError(f"{name} is on {t.device}, the index on {self.device}")
            if not bool(torch.isfinite(t).all()):
                raise NonFiniteError(f"{name} holds NaN or inf")
        cell, on_map = self.cell_of(xy_w)
        if not bool(on_map.all()):
            bad = xy_w[~on_map][0].tolist()
            raise OffMapError(f"xy_w has points off the foothold map, e.g. {bad}")
        empty = self.cell_valid[cell] <= 0
        if bool(empty.any()):
            bad = xy_w[empty][0].tolist()
            raise EmptyCellError(
                f"xy_w point {bad} lies in a cell with no foothold within {self.reach_m} m"
            )
        return self.project(xy_w, yaw)

    def _clamp_to_map(self, q: torch.Tensor) -> torch.Tensor:
        lo = self.origin_xy_w
        size = torch.tensor([self.nx, self.ny], dtype=q.dtype, device=q.device) * self.cell_m
        return torch.minimum(torch.maximum(q, lo), lo + size * (1 - 1e-6))


def _edge_data(v: torch.Tensor):
    """Edge starts, vectors and inverse squared lengths (0 for padded edges) of (P, 4, 2)."""
    d = torch.roll(v, -1, dims=1) - v
    len2 = (d * d).sum(-1)
    inv = torch.where(len2 > 1e-18, 1.0 / len2.clamp_min(1e-18), torch.zeros_like(len2))
    return v, d, inv


def _plane_normal(plane: torch.Tensor) -> torch.Tensor:
    g = plane[:, 1:]
    n = torch.cat([-g, torch.ones_like(g[:, :1])], dim=-1)
    return n / n.norm(dim=-1, keepdim=True)


def pack_edges(edge_start, edge_vec, edge_inv_len2) -> torch.Tensor:
    """Edge tables ``[a_x, a_y, d_x, d_y, 1/|d|^2]``, one contiguous (P, 4) plane each.

    Field-major storage keeps every gathered block contiguous, so the arithmetic after the
    gather runs on dense tensors (2x faster on the CPU than unbinding a packed row).

    Returns:
        Shape: (5, P, 4).
    """
    t = torch.cat([edge_start, edge_vec, edge_inv_len2[..., None]], dim=-1)
    return t.permute(2, 0, 1).contiguous()


def _project_candidates(q, cand, table):
    """Nearest point over candidate polygons (B, K) of each point q (B, 2).

    Args:
        q: Points. Shape: (B, 2).
        cand: Candidate polygon ids. Shape: (B, K).
        table: Edge tables from :func:`pack_edges`. Shape: (5, P, 4).

    Returns ``(xy (B, 2), dist2 (B,), inside (B,), poly_id (B,))``.
    """
    B, K = cand.shape
    flat = cand.reshape(-1)
    ax, ay, dx, dy, il = (table[i].index_select(0, flat).view(B, K, 4) for i in range(5))
    rx = q[:, 0, None, None] - ax
    ry = q[:, 1, None, None] - ay
    t = ((rx * dx + ry * dy) * il).clamp(0.0, 1.0)
    ex, ey = rx - t * dx, ry - t * dy  # q minus the nearest point of the edge
    dist2 = ex * ex + ey * ey  # (B, K, 4)
    cross = dx * ry - dy * rx  # >= 0 on the inner side of a counter-clockwise edge
    outside = (cross.amin(dim=-1) < 0).to(q.dtype)  # (B, K)
    key = (dist2 * outside[..., None]).reshape(B, K * 4)
    d2, j = key.min(dim=-1)  # (B,)
    k = torch.div(j, 4, rounding_mode="floor")
    ex_b = ex.reshape(B, -1).gather(1, j[:, None])[:, 0]
    ey_b = ey.reshape(B, -1).gather(1, j[:, None])[:, 0]
    out_b = outside.gather(1, k[:, None])[:, 0]
    xy = q - torch.stack([ex_b, ey_b], dim=-1) * out_b[:, None]
    pid = cand.gather(1, k[:, None])[:, 0]
    return xy, d2, out_b == 0, pid


# --- build ------------------------------------------------------------------------------


def _point_polygon_dist(px, py, ax, ay, dx, dy, il):
    """Distance from points to convex polygons; arrays broadcast to (..., 4) edges."""
    rx, ry = px[..., None] - ax, py[..., None] - ay
    t = np.clip((rx * dx + ry * dy) * il, 0.0, 1.0)
    ex, ey = rx - t * dx, ry - t * dy
    d = np.sqrt(ex * ex + ey * ey).min(axis=-1)
    inside = (dx * ry - dy * rx).min(axis=-1) >= 0
    return np.where(inside, 0.0, d)


def _cell_polygon_distances(cx0, cy0, c, v, d, il, lo, hi):
    """For cells ``[cx0, cx0 + c] x [cy0, cy0 + c]`` and convex polygons, pairwise (n,):
    the largest corner-to-polygon distance and the exact cell-to-polygon distance."""
    ax, ay, dx, dy = v[:, :, 0], v[:, :, 1], d[:, :, 0], d[:, :, 1]
    corners = [(cx0, cy0), (cx0 + c, cy0), (cx0, cy0 + c), (cx0 + c, cy0 + c)]
    cd = np.stack([_point_polygon_dist(px, py, ax, ay, dx, dy, il) for px, py in corners], 1)
    # Exact cell-polygon distance: 0 if they overlap (separating axes), else the nearest
    # corner-to-polygon or vertex-to-cell distance (disjoint convex sets).
    gx = np.maximum(np.maximum(cx0[:, None] - ax, ax - (cx0[:, None] + c)), 0.0)
    gy = np.maximum(np.maximum(cy0[:, None] - ay, ay - (cy0[:, None] + c)), 0.0)
    vd = np.sqrt(gx * gx + gy * gy).min(axis=1)
    overlap = (lo[:, 0] <= cx0 + c) & (hi[:, 0] >= cx0) & (lo[:, 1] <= cy0 + c)
    overlap &= hi[:, 1] >= cy0
    nxe, nye = -dy, dx  # inward normals of the polygon edges
    cxs = np.stack([k[0] for k in corners], 1)
    cys = np.stack([k[1] for k in corners], 1)
    proj_c = nxe[:, :, None] * cxs[:, None, :] + nye[:, :, None] * cys[:, None, :]
    proj_v = nxe * ax + nye * ay  # each edge's own line offset
    sep = (proj_c.max(axis=2) < proj_v - 1e-12) & (il > 0)
    overlap &= ~sep.any(axis=1)
    return cd.max(axis=1), np.where(overlap, 0.0, np.minimum(cd.min(axis=1), vd))


def _empty_projection(like: torch.Tensor) -> Projection:
    """The :class:`Projection` of zero points."""
    f = like.new_zeros((0,))
    mask = torch.zeros(0, dtype=torch.bool, device=like.device)
    return Projection(
        pos_w=like.new_zeros((0, 3)), roll=f, pitch=f.clone(), normal_w=like.new_zeros((0, 3)),
        poly_id=torch.zeros(0, dtype=torch.int64, device=like.device), distance=f.clone(),
        inside=mask, valid=mask.clone(),
    )  # fmt: skip


def build_index(
    footholds: Footholds, heightfield: HeightField, cfg: IndexConfig | None = None
) -> FootholdIndex:
    """Builds the grid index over the heightfield's rectangle (numpy, host).

    Args:
        footholds: The polygons.
        heightfield: The terrain; its bounds define the map.
        cfg: Index parameters.

    Returns:
        The index on the footholds' device and dtype.
    """
    cfg = cfg or IndexConfig()
    x0, y0, x1, y1 = heightfield.bounds
    # A cell larger than the map is one cell either way; clipped to the map's size, "on the
    # map" cannot reach 1e19 m out (where the float32 projection's squares overflow).
    c, reach = min(cfg.cell_m, max(x1 - x0, y1 - y0)), cfg.reach_m
    nx, ny = max(1, math.ceil((x1 - x0) / c - 1e-9)), max(1, math.ceil((y1 - y0) / c - 1e-9))
    if nx * ny > cfg.max_cells:
        raise ConfigError(
            f"an index of {nx} x {ny} cells of {c} m exceeds IndexConfig.max_cells "
            f"{cfg.max_cells}: use larger cells"
        )
    v = footholds.vertices_xy_w.detach().cpu().double().numpy()  # (P, 4, 2)
    if not np.isfinite(v).all():
        bad = int(np.flatnonzero(~np.isfinite(v).reshape(len(v), -1).all(-1))[0])
        raise NonFiniteError(f"foothold polygon {bad} has a non-finite vertex: {v[bad].tolist()}")
    # A vertex far off the map is a corrupted polygon, and squared edge lengths of 1e30 m
    # overflow float32 (the projection would return NaN): the map grown by its own size.
    grow = max(x1 - x0, y1 - y0)
    far = (v[..., 0] < x0 - grow) | (v[..., 0] > x1 + grow) | (v[..., 1] < y0 - grow)
    far |= v[..., 1] > y1 + grow
    if far.any():
        bad = int(np.flatnonzero(far.any(-1))[0])
        raise TerrainError(
            f"foothold polygon {bad} has a vertex more than {grow:.3g} m outside the map "
            f"{heightfield.bounds}: {v[bad].tolist()}"
        )
    plane = footholds.plane.detach().cpu().double().numpy()  # (P, 3): z0, dz/dx, dz/dy
    ok = np.isfinite(plane).all(-1) & (np.abs(plane[:, 1:]) <= MAX_SLOPE).all(-1)
    if not ok.all():
        bad = int(np.flatnonzero(~ok)[0])
        raise TerrainError(
            f"foothold polygon {bad} has a non-finite plane or a slope above {MAX_SLOPE}: "
            f"{plane[bad].tolist()}"
        )
    P = v.shape[0]
    d = np.roll(v, -1, axis=1) - v
    len2 = (d**2).sum(-1)
    il = np.where(len2 > 1e-18, 1.0 / np.maximum(len2, 1e-18), 0.0)

    # Cells each polygon's bbox (grown by reach) touches: all candidate pairs.
    lo = v.min(axis=1)
    hi = v.max(axis=1)
    ix0 = np.clip(np.floor((lo[:, 0] - reach - x0) / c), 0, nx - 1).astype(np.int64)
    ix1 = np.clip(np.floor((hi[:, 0] + reach - x0) / c), 0, nx - 1).astype(np.int64)
    iy0 = np.clip(np.floor((lo[:, 1] - reach - y0) / c), 0, ny - 1).astype(np.int64)
    iy1 = np.clip(np.floor((hi[:, 1] + reach - y0) / c), 0, ny - 1).astype(np.int64)
    wx, wy = ix1 - ix0 + 1, iy1 - iy0 + 1
    counts = wx * wy
    if counts.sum() > cfg.max_pairs:
        raise ConfigError(
            f"reach_m {reach} m over {P} polygons needs {counts.sum():.3g} cell-polygon pairs, "
            f"more than IndexConfig.max_pairs {cfg.max_pairs}: use a smaller reach or larger cells"
        )
    pair_poly = np.repeat(np.arange(P), counts)
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    pair_ix = ix0[pair_poly] + local % wx[pair_poly]
    pair_iy = iy0[pair_poly] + local // wx[pair_poly]

    n_pairs = len(pair_poly)
    maxcorner = np.full(n_pairs, np.inf)
    celldist = np.full(n_pairs, np.inf)

    def evaluate(sel: np.ndarray) -> None:
        for s in range(0, len(sel), cfg.pair_chunk):
            q = sel[s : s + cfg.pair_chunk]
            maxcorner[q], celldist[q] = _cell_polygon_distances(
                x0 + pair_ix[q] * c,
                y0 + pair_iy[q] * c,
                c,
                v[pair_poly[q]],
                d[pair_poly[q]],
                il[pair_poly[q]],
                lo[pair_poly[q]],
                hi[pair_poly[q]],
            )

    cell_id = pair_iy * nx + pair_ix
    ncell = nx * ny
    # Two passes keep the build cheap: most cells (rough ground, treads) have a polygon within
    # one cell, so their bound U is settled by the polygons whose box lies that close; only the
    # cells left with U > near (gaps) look at every polygon within reach.
    near = min(c, reach)
    gx = np.maximum(
        np.maximum(lo[pair_poly, 0] - (x0 + (pair_ix + 1) * c), 0.0),
        x0 + pair_ix * c - hi[pair_poly, 0],
    )
    gy = np.maximum(
        np.maximum(lo[pair_poly, 1] - (y0 + (pair_iy + 1) * c), 0.0),
        y0 + pair_iy * c - hi[pair_poly, 1],
    )
    close = np.hypot(np.maximum(gx, 0.0), np.maximum(gy, 0.0)) <= near
    evaluate(np.nonzero(close)[0])
    upper = np.full(ncell, np.inf)
    np.minimum.at(upper, cell_id, maxcorner)
    evaluate(np.nonzero(~close & (upper[cell_id] > near))[0])
    np.minimum.at(upper, cell_id, maxcorner)

    cap = np.minimum(upper, reach)
    keep = celldist <= cap[cell_id] + 1e-9
    kc, kp = cell_id[keep], pair_poly[keep]
    order = np.lexsort((kp, kc))
    kc, kp = kc[order], kp[order]
    num = np.bincount(kc, minlength=ncell)
    K = max(1, int(num.max()) if len(num) else 1)
    start = np.cumsum(num) - num
    slot = np.arange(len(kc)) - start[kc]
    cand = np.zeros((ncell, K), dtype=np.int64)
    cand[kc, slot] = kp
    # Pad by repeating each cell's first candidate (a duplicate cannot change a minimum).
    first = np.where(num > 0, cand[:, 0], 0)
    pad = np.arange(K)[None, :] >= num[:, None]
    cand = np.where(pad, first[:, None], cand)

    dev, dt = footholds.vertices_xy_w.device, footholds.vertices_xy_w.dtype
    f = {"device": dev, "dtype": dt}
    start, vec, inv = _edge_data(footholds.vertices_xy_w)
    return FootholdIndex(
        footholds=footholds,
        heightfield=heightfield.to(dev, dt),
        origin_xy_w=torch.tensor([x0, y0], **f),
        cell_m=c,
        nx=nx,
        ny=ny,
        reach_m=reach,
        candidates=torch.from_numpy(cand).to(dev),
        num_candidates=torch.from_numpy(num.astype(np.int64)).to(dev),
        cell_valid=torch.from_numpy((num > 0).astype(np.float64)).to(**f),
        edge_start=start,
        edge_vec=vec,
        edge_inv_len2=inv,
        edge_table=pack_edges(start, vec, inv),
    )


def project_brute_force(footholds: Footholds, xy_w: torch.Tensor, chunk: int = 256):
    """Nearest point over *all* polygons (reference for tests; chunks of ``chunk`` points).

    Args:
        footholds: The polygons.
        xy_w: Points. Shape: (B, 2).

    Returns:
        ``(xy (B, 2), dist2 (B,), inside (B,), poly_id (B,))``.
    """
    v, d, il = _edge_data(footholds.vertices_xy_w.to(xy_w))
    ids = torch.arange(v.shape[0], device=xy_w.device)[None]
    table = pack_edges(v, d, il)
    parts = [
        _project_candidates(q, ids.expand(q.shape[0], -1).contiguous(), table)
        for q in xy_w.split(chunk)
    ]
    return tuple(torch.cat(p) for p in zip(*parts))
