"""Foothold polygons and index: planes == heightfield, shapely parity, brute force, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
import shapely.ops
import torch

from torchref.exceptions import EmptyCellError, NonFiniteError, OffMapError, ShapeError
from torchref.rotations import rpy_to_matrix
from torchref.terrain.footholds import Footholds, build_footholds, shrink_convex
from torchref.terrain.generator import TerrainConfig, TerrainType, generate
from torchref.terrain.heightfield import HeightField
from torchref.terrain.index import IndexConfig, build_index, project_brute_force


@pytest.fixture(scope="module")
def terrain():
    grid = generate(TerrainConfig(num_levels=2))
    fh = build_footholds(grid)
    return grid, fh, build_index(fh, grid.heightfield)


def _random_points(grid, n, seed):
    g = torch.Generator().manual_seed(seed)
    x0, y0, x1, y1 = grid.heightfield.bounds
    return torch.stack(
        [torch.rand(n, generator=g) * (x1 - x0) + x0, torch.rand(n, generator=g) * (y1 - y0) + y0],
        dim=-1,
    ).double()


def test_polygons_convex_ccw_and_every_type_present(terrain):
    _, fh, _ = terrain
    v = fh.vertices_xy_w.double()
    e = torch.roll(v, -1, dims=1) - v
    cross = (
        e[:, :, 0] * torch.roll(e, -1, dims=1)[:, :, 1] - e[:, :, 1] * torch.roll(e, -1, 1)[:, :, 0]
    )
    assert (cross >= -1e-9).all()  # left turns only (padding repeats a vertex: 0)
    polys = fh.shapely_polygons()
    assert all(p.is_valid and p.area > 0 and p.exterior.is_ccw for p in polys)
    assert set(fh.kind.tolist()) == {int(t) for t in TerrainType}


def test_heightfield_equals_plane_inside_every_polygon(terrain):
    grid, fh, _ = terrain
    P = fh.num_polygons
    g = torch.Generator().manual_seed(1)
    w = torch.rand(P, 16, 4, generator=g, dtype=torch.float64)
    w[:, :4] = torch.eye(4, dtype=torch.float64)  # the vertices themselves (the margin edge)
    w = w / w.sum(-1, keepdim=True)
    v = fh.vertices_xy_w.double()
    pts = (w[..., None] * v[:, None]).sum(2).reshape(-1, 2)
    pid = torch.arange(P).repeat_interleave(16)
    z_plane = fh.to(dtype=torch.float64).plane_height(pid, pts)
    z_hf = grid.heightfield.to(dtype=torch.float64).height_at(pts)
    # float32 storage of heights and planes: < 1e-5 m; a polygon on a bevel would be off by cm
    assert (z_plane - z_hf).abs().max() <= 1e-5
    n_hf = grid.heightfield.to(dtype=torch.float64).normal_at(pts)
    n_poly = fh.to(dtype=torch.float64).normals_w()[pid]
    inner = w.min(-1).values.reshape(-1) > 0.05  # away from triangle seams of the heightfield
    assert (n_hf - n_poly)[inner].abs().max() <= 1e-4


def test_shrink_convex_golden():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    np.testing.assert_allclose(
        shrink_convex(square, 0.1), [[0.1, 0.1], [0.9, 0.1], [0.9, 0.9], [0.1, 0.9]]
    )
    # right triangle legs 1: inradius (1 + 1 - sqrt 2) / 2 = 0.2929 -> collapses at 0.3
    tri = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    assert shrink_convex(tri, 0.3) is None
    out = shapely.Polygon(shrink_convex(tri, 0.1))
    ref = shapely.Polygon(tri).buffer(-0.1, join_style="mitre")
    assert out.symmetric_difference(ref).area <= 1e-12


def test_projection_matches_shapely_10k(terrain):
    grid, fh, idx = terrain
    idx64 = idx.to(dtype=torch.float64)
    xy = _random_points(grid, 10_000, seed=2)
    pr = idx64.project(xy, torch.zeros(len(xy), dtype=torch.float64))
    assert pr.valid.all()
    polys = fh.shapely_polygons()
    tree = shapely.STRtree(polys)
    pts = shapely.points(xy.numpy())
    j = tree.nearest(pts)
    d_ref = shapely.distance(np.asarray(polys, dtype=object)[j], pts)
    np.testing.assert_allclose(pr.distance.numpy(), d_ref, atol=1e-6, rtol=0)
    ours = shapely.points(pr.pos_w[:, :2].numpy())
    chosen = np.asarray(polys, dtype=object)[pr.poly_id.numpy()]
    assert shapely.distance(chosen, ours).max() <= 1e-6  # our point lies on our polygon
    # nearest points of shapely, where the nearest polygon is unique (else both are nearest)
    near = np.stack(
        [np.asarray(shapely.ops.nearest_points(polys[k], p)[0].coords[0]) for k, p in zip(j, pts)]
    )
    unique = pr.poly_id.numpy() == j
    err = np.abs(near - pr.pos_w[:, :2].numpy())[unique].max()
    assert unique.mean() > 0.99 and err <= 1e-6


def test_inside_points_unchanged_and_index_equals_brute_force(terrain, device):
    grid, fh, idx = terrain
    idx64 = idx.to(device, torch.float64)
    xy = _random_points(grid, 2_500, seed=3).to(device)  # brute force is O(points x polygons)
    pr = idx64.project(xy, torch.zeros(len(xy), dtype=torch.float64, device=device))
    bxy, bd2, binside, _ = project_brute_force(fh.to(device, torch.float64), xy)
    torch.testing.assert_close(pr.distance, bd2.sqrt(), atol=1e-9, rtol=0)
    torch.testing.assert_close(pr.pos_w[:, :2], bxy, atol=1e-6, rtol=0)
    assert torch.equal(pr.inside, binside)
    inside = pr.inside
    assert inside.float().mean() > 0.5
    assert torch.equal(pr.pos_w[inside, :2], xy[inside])


def test_roll_pitch_on_slope_golden(device):
    grid = generate(TerrainConfig(columns=(TerrainType.SLOPE_UP,), num_levels=2))
    fh = build_footholds(grid)
    idx = build_index(fh, grid.heightfield).to(device, torch.float64)
    # level 1 (slope 0.4), right face: z falls along +x with slope 0.4
    cx, cy = grid.sub(1, 0).centre_xy_w
    xy = torch.tensor([[cx + 2.5, cy], [cx + 2.5, cy]], dtype=torch.float64, device=device)
    yaw = torch.tensor([0.0, math.pi / 2], dtype=torch.float64, device=device)
    pr = idx.project_checked(xy, yaw)
    a = math.atan(0.4)
    # heading +x: terrain descends ahead -> pitch = +atan(0.4); heading +y: descends to the
    # foot's right (-y_foot) -> roll = +atan(0.4)
    torch.testing.assert_close(pr.pitch, torch.tensor([a, 0.0], device=device, dtype=torch.float64))
    torch.testing.assert_close(pr.roll, torch.tensor([0.0, a], device=device, dtype=torch.float64))
    rpy = torch.stack([pr.roll, pr.pitch, yaw], dim=-1)
    torch.testing.assert_close(rpy_to_matrix(rpy)[:, :, 2], pr.normal_w)


def test_bad_input_fast_path_flags_and_checked_raises(terrain, device):
    grid, fh, idx = terrain
    idx = idx.to(device)
    x0, y0, x1, y1 = grid.heightfield.bounds
    xy = torch.tensor(
        [[10.0, 4.0], [float("nan"), 3.0], [x1 + 5.0, 4.0], [10.0, float("inf")]], device=device
    )
    yaw = torch.zeros(4, device=device)
    pr = idx.project(xy, yaw)
    assert pr.valid.tolist() == [True, False, False, False]
    for t in (pr.pos_w, pr.roll, pr.pitch, pr.normal_w, pr.distance):
        assert torch.isfinite(t).all()
    assert pr.poly_id[1:].tolist() == [-1, -1, -1]
    with pytest.raises(NonFiniteError):
        idx.project_checked(xy[1:2], yaw[:1])
    with pytest.raises(OffMapError):
        idx.project_checked(xy[2:3], yaw[:1])
    with pytest.raises(ShapeError):
        idx.project_checked(xy[:, 0], yaw)


def test_empty_cell(device):
    # Two small squares 6 m apart with a 0.5 m reach: the cells in between are empty.
    sq = torch.tensor([[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.0, 0.5]])
    fh = Footholds(
        vertices_xy_w=torch.stack([sq, sq + torch.tensor([6.0, 0.0])]),
        num_vertices=torch.tensor([4, 4]),
        plane=torch.tensor([[0.1, 0.0, 0.0], [0.2, 0.0, 0.0]]),
        kind=torch.tensor([0, 0]),
        sub_index=torch.tensor([0, 0]),
    )
    hf = HeightField.from_tensor(torch.zeros(21, 141), (-0.5, -0.5), 0.05)
    idx = build_index(fh, hf, IndexConfig(cell_m=0.25, reach_m=0.5)).to(device)
    assert (idx.num_candidates == 0).any()
    xy = torch.tensor([[3.2, 0.2], [0.7, 0.2]], device=device)
    pr = idx.project(xy, torch.zeros(2, device=device))
    assert pr.valid.tolist() == [False, True]
    # fallback: the point itself on the heightfield (z = 0); the valid one snaps to x = 0.5
    torch.testing.assert_close(pr.pos_w[0], torch.tensor([3.2, 0.2, 0.0], device=device))
    torch.testing.assert_close(pr.pos_w[1], torch.tensor([0.5, 0.2, 0.1], device=device))
    with pytest.raises(EmptyCellError):
        idx.project_checked(xy[:1], torch.zeros(1, device=device))


def test_index_and_config_bounds_are_typed_errors():
    import math

    from torchref.exceptions import ConfigError
    from torchref.render.camera import PinholeCameraConfig
    from torchref.terrain.generator import TerrainConfig
    from torchref.terrain.index import IndexConfig

    with pytest.raises(ConfigError, match="finite"):
        TerrainConfig(size_m=math.inf)
    with pytest.raises(ConfigError, match="cx and cy"):
        PinholeCameraConfig(cx=math.nan)
    with pytest.raises(ConfigError, match="finite"):
        IndexConfig(cell_m=math.nan)


def test_index_refuses_too_many_cells_and_nan_vertices(terrain):
    import dataclasses

    from torchref.exceptions import ConfigError

    grid, fh, _ = terrain
    with pytest.raises(ConfigError, match="max_cells"):
        build_index(fh, grid.heightfield, IndexConfig(cell_m=1e-3))  # would exhaust memory
    v = fh.vertices_xy_w.clone()
    v[3, 1, 0] = float("nan")
    with pytest.raises(NonFiniteError, match="foothold polygon 3"):
        build_index(dataclasses.replace(fh, vertices_xy_w=v), grid.heightfield)


def test_projecting_zero_points_gives_an_empty_projection(terrain):
    _, _, index = terrain
    for project in (index.project, index.project_checked):
        r = project(torch.zeros(0, 2), torch.zeros(0))
        assert r.pos_w.shape == (0, 3) and r.poly_id.shape == (0,) and r.valid.dtype == torch.bool


def test_index_refuses_far_vertices_steep_planes_and_too_many_pairs(terrain):
    """Fuzz finds: a foothold vertex at (0, -1e30) made the float32 projection NaN (squared edge
    lengths overflow); a reach of metres on a large map allocates tens of millions of
    cell-polygon pairs; a cell of 1.8e19 m let 'on the map' points sit where the projection's
    squares overflow. Now: TerrainError, ConfigError (max_pairs), cells clipped to the map."""
    import dataclasses

    from torchref.exceptions import ConfigError, TerrainError

    grid, fh, _ = terrain
    v = fh.vertices_xy_w.clone()
    v[0, 0] = torch.tensor([0.0, -1e30])
    with pytest.raises(TerrainError, match="foothold polygon 0 has a vertex"):
        build_index(dataclasses.replace(fh, vertices_xy_w=v), grid.heightfield)
    plane = fh.plane.clone()
    plane[5, 1] = 1e4
    with pytest.raises(TerrainError, match="foothold polygon 5 has a non-finite plane or a slope"):
        build_index(dataclasses.replace(fh, plane=plane), grid.heightfield)
    with pytest.raises(ConfigError, match="max_pairs"):
        build_index(fh, grid.heightfield, IndexConfig(reach_m=2.0, max_pairs=100_000))
    big = build_index(fh, grid.heightfield, IndexConfig(cell_m=1.8e19, reach_m=1.0))
    assert big.nx == big.ny == 1
    far = torch.tensor([[1.7e19, 1.7e19], [3e38, -3e38]])
    pr = big.project(far, torch.zeros(2))
    assert all(torch.isfinite(t).all() for t in (pr.pos_w, pr.normal_w, pr.distance))
