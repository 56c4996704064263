"""Batched upper convex hull of terrain samples along a swing path, evaluated in torch.

Paper Sec. III-B: "the height of the terrain is scanned along the trajectory. The z swing height
is modified by adding the height of the upper convex hull of the terrain points on the swing
trajectory."

Samples. The swing x-y path of the paper is the segment from lift-off to the (projected) target,
traversed by the Bezier parameter ``s = b(t)``. Along it the heightfield is piecewise linear with
breakpoints where the segment crosses a sample row, a sample column or a cell diagonal. The
upper hull of a piecewise-linear function is the upper hull of its breakpoints and end points,
so :func:`scan_segment` samples exactly those crossings (a fixed, padded number per env, sized by
the longest path) and the hull is *exact* with respect to the MuJoCo geometry: no riser corner
between samples is missed.

Evaluation. :func:`upper_hull_at` needs the hull only at one parameter per env. With ``a_i =
s_q - s_i`` (left points) and ``c_j = s_j - s_q`` (right points), a height ``y`` lies below the
hull at ``s_q`` iff ``F(y) = max_i (h_i - y)/a_i + max_j (h_j - y)/c_j > 0``. ``F`` is convex,
decreasing and piecewise linear in ``y``, its root is the hull height, and a Newton step from
below lands exactly on the chord of the currently active pair, so the iteration climbs
monotonically and stops exactly on the hull edge after a few steps -- O(N) work per step, no
sort, no O(N^2) pair table, no data-dependent loop. Because ``|F'| >= 1/a + 1/c >= 2`` on
``s in [0, 1]``, ``y + F(y) / 2`` is an upper bound of the hull after *any* number of steps;
that bound is returned, so an unconverged evaluation can only lift the swing foot, never make it
penetrate. The hull slope (for the swing z rate) is the active right slope at the root.

Why not a library: scipy's ConvexHull (qhull) runs one hull per call on the host; a batched
evaluation for 4096 envs per control step must be torch tensor arithmetic (used as the test
oracle instead).
"""

from __future__ import annotations

import math

import torch

from torchref.terrain.heightfield import HeightField

_EXCLUDED = -1.0e9  # score of masked samples: never the active maximum
# Smallest |s_i - s_q| used in a score: keeps float32 scores finite next to the query.
_DIST_FLOOR = {torch.float64: 1e-8}
_DIST_FLOOR_DEFAULT = 1e-5


def _step(x: torch.Tensor) -> torch.Tensor:
    """1.0 where x > 0 else 0.0, as float arithmetic (bool-valued ops are ~6x slower on CPU)."""
    return (x * 1e30).clamp(0.0, 1.0)


def upper_hull_at(
    s: torch.Tensor,
    h: torch.Tensor,
    valid: torch.Tensor,
    s_q: torch.Tensor,
    z0: torch.Tensor,
    z1: torch.Tensor,
    iters: int = 3,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Upper convex hull of ``{(0, z0), (1, z1)} U {(s_i, h_i) : valid}`` evaluated at ``s_q``.

    Args:
        s: Sample parameters in [0, 1], any order. Shape: (B, N).
        h: Sample heights. Shape: (B, N).
        valid: Which samples count (bool, or float 1.0 / 0.0). Shape: (B, N).
        s_q: Query parameter in [0, 1]. Shape: (B,).
        z0: Height at s = 0 (always a hull point). Shape: (B,).
        z1: Height at s = 1 (always a hull point). Shape: (B,).
        iters: Newton steps (each O(N)); on the curriculum terrains 99.9 % of queries converge
            in 3, random point clouds need 5. The result is an upper bound for any count.

    Returns:
        ``(height, slope, residual)``: an upper bound of the hull height at ``s_q`` (exact once
        converged), the hull slope dH/ds there, and ``F / 2`` >= 0, the bound's maximal excess
        (0 when converged). Each (B,).
    """
    # Keep the query strictly inside (0, 1) so both sides are non-empty (the end points).
    sq = s_q.clamp(1e-6, 1.0 - 1e-6)
    ones = torch.ones_like(sq)[:, None]
    s_all = torch.cat([torch.zeros_like(ones), s, ones], dim=1)
    h_all = torch.cat([z0[:, None], h, z1[:, None]], dim=1)
    v_all = torch.cat([ones, valid.to(h.dtype), ones], dim=1)
    a = sq[:, None] - s_all  # > 0 left of the query, <= 0 right of it
    lf = _step(a)
    # The distance floor keeps scores finite next to the query; it can lower the hull by at
    # most |slope| * floor (float32: 1e-5, so < 0.1 mm for terrain slopes along a 1 m path).
    fl = _DIST_FLOOR.get(a.dtype, _DIST_FLOOR_DEFAULT)
    inv = 1.0 / a.abs().clamp_min(fl)  # 1 / distance to the query, either side
    # Additive masks: 0 where a sample counts on that side, -1e9 elsewhere.
    pen_l = (lf * v_all - 1.0) * -_EXCLUDED
    pen_r = ((1.0 - lf) * v_all - 1.0) * -_EXCLUDED

    y = (1.0 - sq) * z0 + sq * z1  # a chord: below (or on) the hull
    for _ in range(iters):
        base = (h_all - y[:, None]) * inv  # (B, N + 2)
        ml, jl = (base + pen_l).max(dim=-1)  # active left sample
        mr, jr = (base + pen_r).max(dim=-1)  # active right sample
        inv_sum = inv.gather(1, jl[:, None])[:, 0] + inv.gather(1, jr[:, None])[:, 0]
        y = y + (ml + mr) / inv_sum
    base = (h_all - y[:, None]) * inv
    ml = (base + pen_l).amax(dim=-1)
    mr = (base + pen_r).amax(dim=-1)
    F = (ml + mr).clamp_min(0.0)
    slope = 0.5 * (mr - ml)
    return y + 0.5 * F, slope, 0.5 * F


def max_crossings(max_length_m: float, spacing: float) -> tuple[int, int]:
    """Padded crossing counts (per axis, diagonal) for paths up to ``max_length_m``."""
    n_axis = int(math.ceil(max_length_m / spacing)) + 1
    n_diag = int(math.ceil(math.sqrt(2.0) * max_length_m / spacing)) + 1
    return n_axis, n_diag


def scan_segment(
    hf: HeightField, p0_xy: torch.Tensor, p1_xy: torch.Tensor, max_length_m: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Heightfield breakpoints along segments: crossings of sample columns, rows, diagonals.

    The heightfield restricted to a segment is linear between consecutive crossings, so these
    samples (plus the end points) determine its upper hull exactly. A crossing lies on a cell
    edge or diagonal, where the height is the linear interpolation of two samples (2 gathers,
    not the 4 of a general query). Crossings beyond the padded capacity (paths longer than
    ``max_length_m``) are dropped; off-map crossings use the clamped border samples.

    Args:
        hf: The heightfield.
        p0_xy: Segment starts (world x, y). Shape: (B, 2).
        p1_xy: Segment ends. Shape: (B, 2).
        max_length_m: Longest segment served exactly.

    Returns:
        ``(s, h, valid)``: parameters in (0, 1), terrain heights, validity (float 1.0 / 0.0).
        Each (B, N) with ``N = 2 n_axis + n_diag`` from :func:`max_crossings`.
    """
    n_axis, n_diag = max_crossings(max_length_m, hf.spacing)
    uv0 = (p0_xy - hf.origin_xy_w) / hf.spacing
    duv = (p1_xy - p0_xy) / hf.spacing
    u0, v0 = uv0[:, 0:1], uv0[:, 1:2]
    du, dv = duv[:, 0:1], duv[:, 1:2]
    ncol, nrow = hf.ncol, hf.nrow
    flat = hf.heights.reshape(-1)
    out_s, out_h, out_ok = [], [], []
    # (line coordinate w0, its change dw, count, neighbour offset in the flat sample array)
    lines = ((u0, du, n_axis, ncol), (v0, dv, n_axis, 1), (u0 - v0, du - dv, n_diag, ncol + 1))
    for axis, (w0, dw, n, nb) in enumerate(lines):
        fwd = dw >= 0
        first = torch.where(fwd, torch.floor(w0) + 1.0, torch.ceil(w0) - 1.0)
        step = torch.where(fwd, 1.0, -1.0).to(dw.dtype)
        k = first + step * torch.arange(n, dtype=dw.dtype, device=dw.device)  # (B, n)
        # A line family the segment runs parallel to gets t ~ 1e11: outside (0, 1), masked.
        t = (k - w0) / torch.copysign(dw.abs().clamp_min(1e-9), dw)
        ok = _step(t * (1.0 - t))  # 0 < t < 1
        t = t * ok
        # Only the coordinate along the line family is needed; the indices stay inside the
        # sample array by the clamps, so the neighbour (offset nb) needs no clamp.
        if axis == 0:  # column u = k: interpolate along v between rows r and r + 1
            v = v0 + t * dv
            c = k.clamp(0, ncol - 1)
            r = torch.floor(v).clamp(0, nrow - 2)
            f = (v - r).clamp(0.0, 1.0)
        elif axis == 1:  # row v = k: interpolate along u between columns c and c + 1
            u = u0 + t * du
            r = k.clamp(0, nrow - 1)
            c = torch.floor(u).clamp(0, ncol - 2)
            f = (u - c).clamp(0.0, 1.0)
        else:  # diagonal u - v = k: interpolate from (r, c) to (r + 1, c + 1)
            u = u0 + t * du
            c = torch.floor(u).clamp(0, ncol - 2)
            r = (c - k).clamp(0, nrow - 2)
            f = (u - c).clamp(0.0, 1.0)
        i0 = (r * ncol + c).long().reshape(-1)
        h0 = flat.index_select(0, i0).view_as(t)
        h1 = flat.index_select(0, i0 + nb).view_as(t)
        out_s.append(t)
        out_h.append(h0 + f * (h1 - h0))
        out_ok.append(ok)
    return torch.cat(out_s, dim=1), torch.cat(out_h, dim=1), torch.cat(out_ok, dim=1)


def segment_hull_at(
    hf: HeightField,
    p0_w: torch.Tensor,
    p1_w: torch.Tensor,
    s_q: torch.Tensor,
    max_length_m: float = 1.0,
    iters: int = 3,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Hull of the terrain under the segment p0 -> p1 (end heights from p0, p1) at ``s_q``.

    Args:
        hf: The heightfield.
        p0_w: Start (lift-off) position; its z is the hull's value at s = 0. Shape: (B, 3).
        p1_w: End (touchdown) position; its z is the value at s = 1. Shape: (B, 3).
        s_q: Path parameter in [0, 1]. Shape: (B,).
        max_length_m: Longest path sampled exactly (sets the padded sample count).
        iters: Newton steps of :func:`upper_hull_at`.

    Returns:
        ``(height, slope dH/ds, residual)``, each (B,).
    """
    s, h, valid = scan_segment(hf, p0_w[:, :2], p1_w[:, :2], max_length_m)
    return upper_hull_at(s, h, valid, s_q, p0_w[:, 2], p1_w[:, 2], iters=iters)
