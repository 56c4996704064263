"""Exact, batched ray casting against a heightfield triangulated like MuJoCo's ``hfield``.

Algorithm (pure torch, all rays of all envs in one batch):

1. Clip every ray to the heightfield's box: the sampled x-y rectangle and the z slab
   ``[min height, max height]``.
2. Walk the ray cell by cell. In each iteration a ray (a) intersects the two triangles of the
   cell it is in exactly (the surface is linear on each triangle, so the root of
   ``z_ray(t) - z_surface(t)`` on the triangle's segment is closed-form), then (b) skips empty
   space: for each radius ``k`` in ``skip_radii`` a precomputed table holds the maximum height of
   all cells within Chebyshev distance ``k`` of the current cell; while the ray moves ``k`` cells
   it stays inside that neighbourhood, so if it stays above that maximum the whole stretch is
   free. The ray jumps to the farthest free stretch or the current cell's exit, whichever is
   farther. This is a stateless (per ray only ``t``) variant of max-mip ("maximum mipmap")
   traversal: no per-ray level or stack, which keeps the loop branch-free.

Why this design (see ``benchmarks/bench_render.py`` and ``docs/depth_camera.md``): on CPU, torch
elementwise float ops on 400k rays cost ~50 us while a gather costs ~1 ms and ``torch.where`` or
integer arithmetic ~1 ms, so the loop packs the 4 corner heights and the 4 skip maxima of a cell
into one complex128 element each (two gathers per iteration) and selects by clamped arithmetic
instead of masks. The skip tables bring the walk to a few iterations per ray on stairs, slopes
and rough ground. A naive per-cell DDA needs tens of iterations.

The loop runs a fixed number of iterations (CUDA-graph friendly). With ``compact_every > 0``,
finished rays are dropped every that many iterations and the loop ends when none is left (a host
sync per compaction: the CPU default). Rays unresolved after ``max_iters`` report no hit.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as nnf

from torchref.exceptions import ConfigError, ShapeError

# Nudge (in cells) used to pick the cell a ray is entering when it sits on a cell border: above
# the rounding of grid coordinates (~1e3 cells) in float32, negligible in float64. A hit inside
# the skipped sliver is found on the next cell's plane, off by at most slope x nudge x spacing.
_NUDGE = {torch.float32: 1e-4, torch.float64: 1e-9}
# A large finite stand-in for 1/0 (keeps products finite in float32).
_BIG = 1e30
# Slack in barycentric/parameter tests so that rays through shared edges are not lost.
_EDGE_EPS = {torch.float32: 1e-6, torch.float64: 1e-11}


@dataclass(frozen=True)
class HeightfieldGrid:
    """A heightfield prepared for ray casting (build with :func:`build_heightfield_grid`).

    Attributes:
        heights: Heights in metres, world frame. Shape: (nrow, ncol); row index along +y.
        origin_xy_w: World x, y of sample [0, 0]. Shape: (2,).
        spacing: Sample spacing in metres (same along x and y).
        corners: Per cell ``(h[r, c], h[r, c+1], h[r+1, c], h[r+1, c+1])``, cells row-major.
            Shape: ((nrow-1) * (ncol-1), 4).
        skip_max: Per cell, for each radius in ``skip_radii``, the max height over cells within
            that Chebyshev distance. Shape: ((nrow-1) * (ncol-1), 4).
        skip_radii: Four neighbourhood radii in cells, increasing.
        h_min: Lowest height (for the z slab), metres.
        h_max: Highest height, metres.
    """

    heights: torch.Tensor
    origin_xy_w: torch.Tensor
    spacing: float
    corners: torch.Tensor
    skip_max: torch.Tensor
    skip_radii: tuple[int, int, int, int]
    h_min: float
    h_max: float

    @property
    def nrow(self) -> int:
        """Samples along +y."""
        return int(self.heights.shape[0])

    @property
    def ncol(self) -> int:
        """Samples along +x."""
        return int(self.heights.shape[1])


def build_heightfield_grid(
    heights: torch.Tensor,
    origin_xy_w: torch.Tensor | tuple[float, float],
    spacing: float,
    skip_radii: tuple[int, int, int, int] = (1, 3, 8, 24),
) -> HeightfieldGrid:
    """Precomputes the corner and skip tables of a heightfield (one-off; syncs).

    Args:
        heights: Heights in metres. Shape: (nrow, ncol), nrow, ncol >= 2, finite.
        origin_xy_w: World x, y of sample [0, 0]. Shape: (2,).
        spacing: Sample spacing in metres, > 0.
        skip_radii: Four increasing neighbourhood radii in cells for empty-space skipping.

    Returns:
        The prepared grid, on the device and dtype of ``heights``.
    """
    if heights.dim() != 2 or heights.shape[0] < 2 or heights.shape[1] < 2:
        raise ShapeError(f"heights must have shape (nrow>=2, ncol>=2), got {tuple(heights.shape)}")
    if not spacing > 0:
        raise ConfigError(f"spacing must be > 0, got {spacing}")
    if (
        len(skip_radii) != 4
        or any(r < 1 for r in skip_radii)
        or list(skip_radii) != sorted(skip_radii)
    ):
        raise ConfigError(f"skip_radii must be four increasing ints >= 1, got {skip_radii}")
    h = heights.contiguous()
    origin = torch.as_tensor(origin_xy_w, dtype=h.dtype, device=h.device).reshape(2)
    corners = torch.stack([h[:-1, :-1], h[:-1, 1:], h[1:, :-1], h[1:, 1:]], dim=-1)
    cell_max = corners.amax(dim=-1)
    skips = [
        nnf.max_pool2d(cell_max[None, None], kernel_size=2 * k + 1, stride=1, padding=k)[0, 0]
        for k in skip_radii
    ]
    return HeightfieldGrid(
        heights=h,
        origin_xy_w=origin,
        spacing=float(spacing),
        corners=corners.reshape(-1, 4).contiguous(),
        skip_max=torch.stack(skips, dim=-1).reshape(-1, 4).contiguous(),
        skip_radii=tuple(int(k) for k in skip_radii),
        h_min=float(h.min()),
        h_max=float(h.max()),
    )


def _gather4(table: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Rows of a (M, 4) table. float32 rows go through one complex128 gather (4x fewer loads)."""
    if table.dtype == torch.float32:
        packed = table.view(torch.complex128).view(-1)
        return torch.view_as_real(packed[idx]).view(torch.float32)
    return table[idx]


def _safe_inv_abs(x: torch.Tensor) -> torch.Tensor:
    """1 / |x| with 0 -> a large finite number."""
    return 1.0 / x.abs().clamp(min=1.0 / _BIG)


def raycast_heightfield(
    grid: HeightfieldGrid,
    origins_w: torch.Tensor,
    dirs_w: torch.Tensor,
    t_max: torch.Tensor | float,
    *,
    max_iters: int = 96,
    compact_every: int | None = None,
    compiled: bool = False,
) -> torch.Tensor:
    """First hit parameter of rays against the heightfield surface (unchecked fast path).

    The surface is the top of MuJoCo's hfield (two triangles per cell, diagonal from sample
    (r, c) to (r+1, c+1)), hit from either side. The box's sides and base are not part of it:
    rays leaving the sampled rectangle miss.

    Args:
        grid: The prepared heightfield.
        origins_w: Ray origins, world frame. Shape: (R, 3).
        dirs_w: Ray directions, world frame, any nonzero length. Shape: (R, 3).
        t_max: Largest ray parameter of interest. Shape: (R,) or scalar.
        max_iters: Iteration budget per ray (each: one cell test and one skip).
        compact_every: Drop finished rays every this many iterations (host sync); 0 never
            (fixed work, CUDA-graph friendly). ``None``: 4 on CPU, 0 on CUDA.
        compiled: Run the per-iteration step through ``torch.compile`` (compiled once per
            process, ~25 s on this 2-core CPU; 1.6x faster there at B = 512).

    Returns:
        Ray parameter ``t`` of the first hit in ``[0, t_max]``, ``inf`` where there is none
        (also for rays with non-finite origin or direction). Shape: (R,).
    """
    dtype, device = origins_w.dtype, origins_w.device
    R = origins_w.shape[0]
    if compact_every is None:
        compact_every = 0 if device.type == "cuda" else 4
    t_max = torch.as_tensor(t_max, dtype=dtype, device=device).expand(R)
    bad = ~(torch.isfinite(origins_w).all(-1) & torch.isfinite(dirs_w).all(-1))
    o = torch.nan_to_num(origins_w, nan=0.0, posinf=0.0, neginf=0.0)
    d = torch.nan_to_num(dirs_w, nan=0.0, posinf=0.0, neginf=0.0)
    inv_s = 1.0 / grid.spacing
    org = grid.origin_xy_w.to(dtype)
    Gx = (o[:, 0] - org[0]) * inv_s
    Gy = (o[:, 1] - org[1]) * inv_s
    Dx = d[:, 0] * inv_s
    Dy = d[:, 1] * inv_s
    # Huge finite origins or directions (1e37 in float32) overflow in grid units: such rays
    # miss like non-finite ones (a NaN cell index would otherwise be an IndexError).
    over = ~(torch.isfinite(Gx) & torch.isfinite(Gy) & torch.isfinite(Dx) & torch.isfinite(Dy))
    bad = bad | over
    Gx, Gy, Dx, Dy = (torch.where(over, torch.zeros_like(v), v) for v in (Gx, Gy, Dx, Dy))
    oz, dz = o[:, 2].contiguous(), d[:, 2].contiguous()
    ncx, ncy = grid.ncol - 1, grid.nrow - 1

    # Clip to the box [0, ncx] x [0, ncy] x [h_min, h_max] (slab method, no masks).
    t0 = torch.zeros_like(oz)
    t1 = torch.where(bad, torch.zeros_like(oz), t_max.clamp(min=0.0))
    # The slab is padded a little so that float rounding of t at its faces loses no hit (a flat
    # floor at h_min is exactly on the bottom face).
    pz = 1e-4 * (1.0 + abs(grid.h_min) + abs(grid.h_max))
    pxy = 1e-4
    slabs = (
        (Gx, Dx, -pxy, ncx + pxy),
        (Gy, Dy, -pxy, ncy + pxy),
        (oz, dz, grid.h_min - pz, grid.h_max + pz),
    )
    for g, D, lo, hi in slabs:
        inv = 1.0 / torch.where(D == 0, torch.full_like(D, 1.0 / _BIG), D)
        ta = (lo - g) * inv
        tb = (hi - g) * inv
        # An axis-parallel ray outside the slab gets an empty interval through the signs of ta/tb.
        t0 = torch.maximum(t0, torch.minimum(ta, tb))
        t1 = torch.minimum(t1, torch.maximum(ta, tb))
    t1 = torch.minimum(t1, t_max)

    ax = _safe_inv_abs(Dx)
    ay = _safe_inv_abs(Dy)
    sx = torch.sign(Dx)
    sy = torch.sign(Dy)
    # Boundary the ray exits a cell through: c + 1 when moving +x, c when moving -x.
    # An axis-parallel ray (D = 0) gets a boundary >= 1 cell away so its exit is ~_BIG, not 0.
    stx = torch.where(Dx == 0, torch.full_like(Dx, 2.0), (sx + 1.0) * 0.5)
    sty = torch.where(Dy == 0, torch.full_like(Dy, 2.0), (sy + 1.0) * 0.5)
    inv_inf = 1.0 / torch.maximum(Dx.abs(), Dy.abs()).clamp(min=1.0 / _BIG)
    radii = [float(k) for k in grid.skip_radii]

    result = torch.full_like(oz, float("inf"))
    active = torch.arange(R, device=device)
    nudge = _NUDGE.get(dtype, 1e-3)
    state = [Gx, Gy, Dx, Dy, oz, dz, ax, ay, sx * nudge, sy * nudge, stx, sty, inv_inf, t0, t1]
    live = t0 <= t1
    if compact_every > 0:
        keep = live.nonzero().squeeze(1)
        active = active[keep]
        state = [s[keep] for s in state]
    hit = torch.full_like(state[0], float("inf"))

    step = _compiled_step() if compiled else _step
    it = 0
    while it < max_iters:
        n_block = max_iters - it if compact_every <= 0 else min(compact_every, max_iters - it)
        Gx, Gy, Dx, Dy, oz, dz, ax, ay, nx, ny, stx, sty, inv_inf, t, t_end = state
        if Gx.numel() == 0:
            break
        for _ in range(n_block):
            t, h = step(
                grid,
                Gx,
                Gy,
                Dx,
                Dy,
                oz,
                dz,
                ax,
                ay,
                nx,
                ny,
                stx,
                sty,
                inv_inf,
                t,
                t_end,
                radii,
                ncx,
                ncy,
            )
            hit = torch.minimum(hit, h)
        it += n_block
        state[13] = t
        if compact_every > 0:
            done = (hit <= t_end) | (t >= t_end)
            fin = done.nonzero().squeeze(1)
            result[active[fin]] = hit[fin]
            keep = (~done).nonzero().squeeze(1)
            active = active[keep]
            state = [s[keep] for s in state]
            hit = hit[keep]
    if compact_every > 0:
        result[active] = hit
    else:
        result = torch.where(live, hit, result)
    result = torch.where(bad | (result > t_max), torch.full_like(result, float("inf")), result)
    return result


_COMPILED = {}


def _compiled_step():
    """``torch.compile`` of :func:`_step` (dynamic shapes: the batch shrinks with compaction)."""
    if "step" not in _COMPILED:
        _COMPILED["step"] = torch.compile(_step, dynamic=True)
    return _COMPILED["step"]


def _step(
    grid, Gx, Gy, Dx, Dy, oz, dz, ax, ay, nx, ny, stx, sty, inv_inf, t, t_end, radii, ncx, ncy
):
    """One iteration for every ray: exact test of the current cell, then the largest free jump.

    Returns the new ``t`` and the hit parameter found in this cell (inf if none).
    """
    gx = torch.addcmul(Gx, Dx, t)
    gy = torch.addcmul(Gy, Dy, t)
    cx = (gx + nx).floor_().clamp_(0.0, ncx - 1.0)
    cy = (gy + ny).floor_().clamp_(0.0, ncy - 1.0)
    idx = torch.addcmul(cx, cy, torch.full_like(cy, float(ncx))).int()
    C = _gather4(grid.corners, idx)
    M = _gather4(grid.skip_max, idx)

    # Exit of the current cell (|boundary - entry| / |D|; abs keeps rounding from going back).
    tx = ((cx + stx) - Gx).abs_().mul_(ax)
    ty = ((cy + sty) - Gy).abs_().mul_(ay)
    t_exit = torch.minimum(torch.minimum(tx, ty), t_end).clamp_(min=t)
    dt = t_exit - t

    # Local coordinates at the segment ends.
    ua = gx - cx
    va = gy - cy
    ub = torch.addcmul(ua, Dx, dt)
    vb = torch.addcmul(va, Dy, dt)
    za = torch.addcmul(oz, dz, t)
    zb = torch.addcmul(oz, dz, t_exit)
    h00, h10, h01, h11 = C[:, 0], C[:, 1], C[:, 2], C[:, 3]
    # Lower-right triangle (u >= v): z = h00 + (h10 - h00) u + (h11 - h10) v.
    a1 = h10 - h00
    a2 = h11 - h10
    # Upper-left triangle (v >= u): z = h00 + (h11 - h01) u + (h01 - h00) v.
    b1 = h11 - h01
    b2 = h01 - h00
    base_a = za - h00
    base_b = zb - h00
    fa_A = base_a - a1 * ua - a2 * va
    fb_A = base_b - a1 * ub - a2 * vb
    fa_B = base_a - b1 * ua - b2 * va
    fb_B = base_b - b1 * ub - b2 * vb
    wa = ua - va
    dw = (ub - vb) - wa
    cand_A = _root(fa_A, fb_A, wa, dw, t, dt, 1.0)
    cand_B = _root(fa_B, fb_B, wa, dw, t, dt, -1.0)
    hit = torch.fmin(cand_A, cand_B)

    # Empty-space skip: the farthest radius whose neighbourhood the ray clears.
    t_next = t_exit
    for j, k in enumerate(radii):
        step = inv_inf * k
        zk = torch.addcmul(oz, dz, t + step)
        clear = (torch.minimum(za, zk) - M[:, j]).mul_(_BIG).clamp_(0.0, 1.0)
        t_next = torch.maximum(t_next, torch.addcmul(t, clear, step))
    return t_next, hit


def _root(fa, fb, wa, dw, t, dt, side: float) -> torch.Tensor:
    """Hit parameter of the linear f on [t, t + dt] if it lies on the triangle's side of u = v.

    ``side`` is +1 for the triangle u >= v and -1 for v >= u. Invalid roots become inf by
    adding a huge penalty instead of masking (cheaper than ``torch.where`` on CPU).
    """
    s = fa / (fa - fb)
    w = torch.addcmul(wa, s, dw) * side
    eps = _EDGE_EPS.get(s.dtype, 1e-4)
    viol = (-s - eps).clamp_(min=0.0) + (s - 1.0 - eps).clamp_(min=0.0) + (-w - eps).clamp_(min=0.0)
    cand = torch.addcmul(t, s, dt) + viol * _BIG
    return torch.nan_to_num_(cand, nan=float("inf"), posinf=float("inf"), neginf=float("inf"))
