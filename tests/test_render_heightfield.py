"""Heightfield ray casting: analytic scenes, step discontinuity, exactness, bad input."""

from __future__ import annotations

import math

import pytest
import torch

from torchref.render import (
    DepthScene,
    PinholeCameraConfig,
    build_heightfield_grid,
    pixel_directions_c,
    raycast_heightfield,
)
from torchref.terrain.heightfield import HeightField

CAM = PinholeCameraConfig()


def _pose(pos, R) -> torch.Tensor:
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = torch.as_tensor(R, dtype=torch.float64)
    T[:3, 3] = torch.as_tensor(pos, dtype=torch.float64)
    return T


# Optical frame looking straight down: z_c = -z_w, x_c = +x_w, y_c = -y_w (right-handed).
DOWN = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]


def _pitched(deg: float) -> list[list[float]]:
    """Optical frame looking along +x_w, pitched ``deg`` below the horizon."""
    p = math.radians(deg)
    c, s = math.cos(p), math.sin(p)
    return [[0.0, -s, c], [-1.0, 0.0, 0.0], [0.0, -c, -s]]


def _plane_field(a, b, c, n=121, spacing=0.05, origin=(-3.0, -3.0), dtype=torch.float64):
    x = origin[0] + spacing * torch.arange(n, dtype=dtype)
    y = origin[1] + spacing * torch.arange(n, dtype=dtype)
    Y, X = torch.meshgrid(y, x, indexing="ij")  # heights[r, c]: r along y, c along x
    return HeightField.from_tensor(a + b * X + c * Y, origin, spacing)


def _closed_form_depth(pos, R, a, b, c):
    """Z-depth of every pixel on the plane z = a + b x + c y, straight from the pinhole model.

    A pixel's world ray is o + t R d_c with d_c = ((u + .5 - cx)/fx, (v + .5 - cy)/fy, 1), so
    t = (a + b o_x + c o_y - o_z) / (d_z - b d_x - c d_y), and t is the Z-depth.
    """
    R = torch.as_tensor(R, dtype=torch.float64)
    v, u = torch.meshgrid(
        torch.arange(CAM.height, dtype=torch.float64) + 0.5,
        torch.arange(CAM.width, dtype=torch.float64) + 0.5,
        indexing="ij",
    )
    dc = torch.stack([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, torch.ones_like(u)], -1)
    dw = dc @ R.T
    ox, oy, oz = pos
    return (a + b * ox + c * oy - oz) / (dw[..., 2] - b * dw[..., 0] - c * dw[..., 1])


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-9), (torch.float32, 1e-5)])
def test_flat_plane_straight_down_is_constant_depth(device, dtype, tol):
    # Looking straight down from z = 1.7 at a floor at z = 0.3: every pixel's Z-depth is 1.4.
    hf = _plane_field(0.3, 0.0, 0.0).to(device, dtype)
    scene = DepthScene(CAM, hf)
    depth = scene.render(_pose((0.1, 0.2, 1.7), DOWN)[None].to(device, dtype))
    assert depth.shape == (1, 1, 26, 30)
    torch.testing.assert_close(depth, torch.full_like(depth, 1.4), atol=tol, rtol=0)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_tilted_plane_matches_closed_form(device, dtype):
    a, b, c = 0.2, 0.15, -0.1
    hf = _plane_field(a, b, c).to(device, dtype)
    scene = DepthScene(CAM, hf)
    poses = [((-1.0, 0.3, 1.5), _pitched(65.0)), ((0.5, -0.4, 1.2), DOWN)]
    T = torch.stack([_pose(p, R) for p, R in poses]).to(device, dtype)
    depth = scene.render(T)[:, 0].double().cpu()
    for i, (p, R) in enumerate(poses):
        expect = _closed_form_depth(p, R, a, b, c)
        assert bool((expect > 0).all()) and bool((expect < CAM.far).all())
        torch.testing.assert_close(depth[i], expect, atol=1e-5, rtol=0)


def test_box_step_discontinuity_column(device):
    # Floor z = 0 for x < 1.0, a 0.2 m box top for x >= 1.0 (sample at x = 1.0 is the first high
    # one, so the riser bevels over the cell [0.99, 1.0]). Camera 1.5 m up, straight down at
    # x = 1.0: a column whose ray lands left of 0.99 on the floor (depth 1.5) sees the floor,
    # one whose ray lands right of 1.0 on the top (depth 1.3) sees the top.
    s = 0.01
    n = 301
    x = -0.5 + s * torch.arange(n, dtype=torch.float64)
    H = (x >= 1.0 - 1e-9).double()[None, :].expand(n, n) * 0.2
    hf = HeightField.from_tensor(H.contiguous(), (-0.5, -0.5), s).to(device)
    depth = DepthScene(CAM, hf).render(_pose((1.0, 1.0, 1.5), DOWN)[None].to(device))[0, 0]
    u = torch.arange(CAM.width, dtype=torch.float64) + 0.5
    x_floor = 1.0 + 1.5 * (u - CAM.cx) / CAM.fx
    x_top = 1.0 + 1.3 * (u - CAM.cx) / CAM.fx
    col = depth[CAM.height // 2].cpu()
    floor_cols = x_floor < 1.0 - s
    top_cols = x_top >= 1.0
    assert int(floor_cols.sum()) + int(top_cols.sum()) >= CAM.width - 1
    torch.testing.assert_close(col[floor_cols], torch.full_like(col[floor_cols], 1.5))
    torch.testing.assert_close(col[top_cols], torch.full_like(col[top_cols], 1.3))
    # The step is at column 15 (x_top(15) = 1.0 + 1.3 * 0.51 / 25.99 > 1.0 > x_floor(14)).
    assert int(torch.nonzero(top_cols)[0]) == 15
    # Every image row is the same (the step runs along y).
    torch.testing.assert_close(depth.cpu(), col.expand(CAM.height, -1))


def _random_field(seed=0, n=60, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    H = torch.rand(n, n, generator=g, dtype=dtype) * 0.3
    H[20:35, 10:40] += 0.5  # a block with vertical-ish (one-cell) risers
    H[40:, 40:] = -0.4  # a deep gap
    return HeightField.from_tensor(H, (-1.5, -1.0), 0.05)


def _brute_force(hf: HeightField, o: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
    """Nearest hit over every triangle of the field (Moller-Trumbore, float64, no culling)."""
    h = hf.heights.double()
    n_r, n_c = h.shape
    s = hf.spacing
    x0, y0 = hf.origin_xy_w.double().tolist()
    r, c = torch.meshgrid(torch.arange(n_r - 1), torch.arange(n_c - 1), indexing="ij")
    r, c = r.reshape(-1), c.reshape(-1)

    def P(rr, cc):
        return torch.stack([x0 + s * cc.double(), y0 + s * rr.double(), h[rr, cc]], -1)

    p00, p10, p01, p11 = P(r, c), P(r, c + 1), P(r + 1, c), P(r + 1, c + 1)
    tris = torch.cat([torch.stack([p00, p10, p11], 1), torch.stack([p00, p11, p01], 1)])
    v0, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    out = torch.full((o.shape[0],), float("inf"), dtype=torch.float64)
    for i in range(0, o.shape[0], 64):
        oo, dd = o[i : i + 64, None].double(), d[i : i + 64, None].double()
        pv = torch.cross(dd.expand(-1, len(e2), -1), e2[None].expand(len(oo), -1, -1), dim=-1)
        det = (e1[None] * pv).sum(-1)
        inv = 1.0 / det
        tv = oo - v0[None]
        uu = (tv * pv).sum(-1) * inv
        qv = torch.cross(tv, e1[None].expand(len(oo), -1, -1), dim=-1)
        vv = (dd * qv).sum(-1) * inv
        tt = (e2[None] * qv).sum(-1) * inv
        ok = (uu >= -1e-9) & (vv >= -1e-9) & (uu + vv <= 1 + 1e-9) & (tt >= 0) & (det.abs() > 0)
        out[i : i + 64] = torch.where(ok, tt, torch.full_like(tt, float("inf"))).amin(-1)
    return out


def test_matches_brute_force_triangles(device):
    hf = _random_field()
    g = torch.Generator().manual_seed(1)
    R = 600
    o = torch.stack(
        [
            torch.empty(R, dtype=torch.float64).uniform_(-1.4, 1.4, generator=g),
            torch.empty(R, dtype=torch.float64).uniform_(-0.9, 1.9, generator=g),
            torch.empty(R, dtype=torch.float64).uniform_(0.9, 1.5, generator=g),
        ],
        -1,
    )
    d = torch.randn(R, 3, generator=g, dtype=torch.float64)
    d[:, 2] = -(d[:, 2].abs() + 0.2)
    ref = _brute_force(hf, o, d)
    ref = torch.where(ref <= 10.0, ref, torch.full_like(ref, float("inf")))
    cases = ((torch.float64, 1e-10, 0), (torch.float64, 1e-10, 3), (torch.float32, 2e-5, 4))
    for dtype, tol, compact_every in cases:
        grid = build_heightfield_grid(
            hf.heights.to(device, dtype), hf.origin_xy_w.to(device, dtype), hf.spacing
        )
        t = (
            raycast_heightfield(
                grid, o.to(device, dtype), d.to(device, dtype), 10.0, compact_every=compact_every
            )
            .double()
            .cpu()
        )
        hit, hit_ref = torch.isfinite(t), torch.isfinite(ref)
        assert int(hit_ref.sum()) > R // 3
        assert float((hit == hit_ref).double().mean()) >= 0.999
        both = hit & hit_ref
        err = (t - ref)[both].abs() * d[both].norm(dim=-1)
        assert float(err.max()) <= tol
        # Every hit lies on the surface as HeightField.height_at defines it.
        p = o[hit] + t[hit, None] * d[hit]
        resid = p[:, 2] - hf.height_at(p[:, :2])
        assert float(resid.abs().max()) <= tol * 10


def test_fixed_budget_and_compaction_agree(device):
    hf = _random_field(seed=3).to(device, torch.float32)
    grid = build_heightfield_grid(hf.heights, hf.origin_xy_w, hf.spacing)
    g = torch.Generator().manual_seed(2)
    o = (
        torch.rand(2000, 3, generator=g) * torch.tensor([2.8, 2.8, 0.5])
        + torch.tensor([-1.4, -0.9, 1.0])
    ).to(device)
    d = torch.randn(2000, 3, generator=g).to(device)
    t_fixed = raycast_heightfield(grid, o, d, 10.0, compact_every=0)
    t_comp = raycast_heightfield(grid, o, d, 10.0, compact_every=3)
    torch.testing.assert_close(t_fixed, t_comp)
    # A budget of one iteration resolves fewer rays, never different ones.
    t_one = raycast_heightfield(grid, o, d, 10.0, max_iters=1, compact_every=0)
    done = torch.isfinite(t_one)
    assert int(done.sum()) < int(torch.isfinite(t_fixed).sum())
    torch.testing.assert_close(t_one[done], t_fixed[done])


def test_parallel_and_degenerate_rays(device):
    # Flat floor at 0.25: rays lying in its plane, along grid lines and diagonals, vertical rays
    # through samples, zero-length directions, upward rays and rays from below the floor.
    hf = _plane_field(0.25, 0.0, 0.0, n=41, spacing=0.1, origin=(0.0, 0.0)).to(device)
    grid = build_heightfield_grid(hf.heights, hf.origin_xy_w, hf.spacing)
    o = torch.tensor(
        [
            [0.5, 0.5, 0.25],  # in the plane, along +x
            [0.5, 0.5, 0.25],  # in the plane, along the cell diagonal
            [1.0, 2.0, 1.0],  # vertical, exactly through a sample
            [1.05, 2.0, 1.0],  # vertical, exactly on a grid line
            [1.0, 1.0, 1.0],  # zero direction
            [1.0, 1.0, 1.0],  # upward
            [1.0, 1.0, -0.5],  # below the floor, looking down
            [1.0, 1.0, -0.5],  # below the floor, looking up: hits it from below
            [0.0, 0.0, 1.0],  # grazing down the diagonal to the far corner
        ],
        dtype=torch.float64,
        device=device,
    )
    d = torch.tensor(
        [
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 0.0, -1.0],
            [0.0, 0.0, -1.0],
            [0.0, 0.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.0, 0.0, -1.0],
            [0.0, 0.0, 1.0],
            [1.0, 1.0, -0.1875],
        ],
        dtype=torch.float64,
        device=device,
    )
    t = raycast_heightfield(grid, o, d, 10.0).cpu()
    assert not bool(torch.isnan(t).any())
    inf = float("inf")
    # Rows 0-1 lie in the surface: any answer is defined (first contact at 0 or a miss).
    assert bool(((t[:2] == 0) | (t[:2] == inf)).all())
    torch.testing.assert_close(t[2:4], torch.tensor([0.75, 0.75], dtype=torch.float64))
    assert t[4] == inf and t[5] == inf and t[6] == inf
    torch.testing.assert_close(t[7], torch.tensor(0.75, dtype=torch.float64))
    # z = 1 - 0.1875 t reaches 0.25 at t = 4 (x = y = 4: the far corner sample).
    torch.testing.assert_close(t[8], torch.tensor(4.0, dtype=torch.float64))


def test_non_finite_rays_miss(device):
    hf = _plane_field(0.0, 0.0, 0.0, n=11).to(device)
    grid = build_heightfield_grid(hf.heights, hf.origin_xy_w, hf.spacing)
    nan = float("nan")
    o = torch.tensor(
        [[nan, 0.0, 1.0], [-2.9, -2.9, 1.0], [0.0, 0.0, float("inf")]],
        device=device,
        dtype=torch.float64,
    )
    d = torch.tensor(
        [[0.0, 0.0, -1.0], [0.0, nan, -1.0], [0.0, 0.0, -1.0]], device=device, dtype=torch.float64
    )
    t = raycast_heightfield(grid, o, d, 10.0)
    assert bool(torch.isinf(t).all())


def test_rays_that_overflow_grid_units_miss_instead_of_raising(device):
    """Fuzz find: a checked render with intrinsics_scale 1.2e-38 (float32 directions ~1e38,
    x 1 / spacing = inf) gave a NaN cell index and an IndexError; an origin 3e38 m out the
    same. Such rays now miss like non-finite ones."""
    hf = _plane_field(0.0, 0.0, 0.0, n=11, origin=(-0.25, -0.25), dtype=torch.float32)
    hf = hf.to(device)
    grid = build_heightfield_grid(hf.heights, hf.origin_xy_w, hf.spacing)
    o = torch.tensor([[0.0, 0.0, 1.0], [3e38, -3e38, 1.0], [0.0, 0.0, 1.0]], device=device)
    d = torch.tensor([[1e38, -1e38, -1.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0]], device=device)
    t = raycast_heightfield(grid, o, d, 10.0)
    assert bool(torch.isinf(t[:2]).all())
    torch.testing.assert_close(t[2], torch.tensor(1.0, device=device))  # a normal ray still hits
    scene = DepthScene(CAM, hf)
    T = _pose((0.0, 0.0, 0.5), DOWN).float()[None].to(device)
    depth = scene.render(T, intrinsics_scale=torch.tensor([1.175494351e-38], device=device))
    assert bool(torch.isfinite(depth).all())


def test_camera_below_terrain_gives_defined_values(device):
    hf = _plane_field(0.5, 0.1, 0.0).to(device)
    scene = DepthScene(CAM, hf)
    T = torch.stack([_pose((0.0, 0.0, -0.2), DOWN), _pose((0.0, 0.0, 0.3), _pitched(10.0))])
    depth = scene.render(T.to(device))
    assert bool(torch.isfinite(depth).all())
    assert bool((depth[0] == CAM.miss_value).all())  # looking away from the surface above
    # Pitched 10 deg down from below the plane: upper rows see the plane's underside.
    assert bool((depth[1] < CAM.far).any()) and bool((depth[1] >= CAM.near).all())


def test_pixel_directions_give_z_depth():
    # Unnormalised directions have z = 1, so t along them is the Z-depth (not the ray length).
    d = pixel_directions_c(CAM, dtype=torch.float64)
    torch.testing.assert_close(d[..., 2], torch.ones_like(d[..., 2]))
