"""Terrain generator: determinism, difficulty scaling, cell alignment, configs, mesh, MuJoCo."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from torchref.exceptions import ConfigError
from torchref.terrain.generator import (
    TerrainConfig,
    TerrainType,
    curriculum_config,
    describe,
    generate,
    rasterize,
    single_config,
)
from torchref.terrain.mesh import heightfield_mesh
from torchref.terrain.mujoco_terrain import heightfield_model, ray_heights


def test_deterministic_and_seeded():
    a = generate(TerrainConfig(seed=3)).heightfield.heights
    b = generate(TerrainConfig(seed=3)).heightfield.heights
    c = generate(TerrainConfig(seed=4)).heightfield.heights
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    # only the rough column (x in [8, 16] m -> columns 200..360 of the 5 cm grid) changes
    diff = (a != c).any(dim=0).nonzero().flatten()
    assert diff.min() >= 40 + 160 and diff.max() <= 40 + 320


def test_shape_and_origins():
    grid = generate(TerrainConfig())
    # 3 levels x 7 types of 160 cells + 2 x 40 border cells + 1 sample
    assert grid.heightfield.heights.shape == (3 * 160 + 81, 7 * 160 + 81)
    assert grid.heightfield.bounds == (-2.0, -2.0, 7 * 8.0 + 2.0, 3 * 8.0 + 2.0)
    # stairs-up platform: 7 levels x step height 0.05 / 0.14 / 0.23 m (difficulty 0, 0.5, 1)
    col = TerrainConfig().columns.index(TerrainType.STAIRS_UP)
    torch.testing.assert_close(
        grid.origins_w[:, col, 2], torch.tensor([0.35, 0.98, 1.61]), atol=1e-6, rtol=0
    )
    # the env origin stands on the platform: heightfield there equals the origin height
    z = grid.heightfield.height_at(grid.origins_w[:, :, :2].reshape(-1, 2))
    torch.testing.assert_close(z, grid.origins_w[:, :, 2].reshape(-1), atol=1e-6, rtol=0)


def test_difficulty_scales_parameters():
    cfg = TerrainConfig(num_levels=3)
    d = [describe(cfg, r, cfg.columns.index(TerrainType.SLOPE_UP)).slope for r in range(3)]
    assert d == pytest.approx([0.0, 0.2, 0.4])
    st = [describe(cfg, r, cfg.columns.index(TerrainType.STONES)) for r in range(3)]
    # 0.6 -> 0.475 -> 0.35 m at 5 cm; 0.475 / 0.05 is 9.4999... in floating point -> 9 cells
    assert [s.stone_cells for s in st] == [12, 9, 7]
    assert [s.stone_gap for s in st] == [2, 4, 6]  # 0.1 -> 0.2 -> 0.3 m
    rough = [describe(cfg, r, cfg.columns.index(TerrainType.ROUGH)) for r in range(3)]
    amp = [np.abs(s.rough_heights).max() for s in rough]
    assert amp[0] <= 0.02 and amp[2] <= 0.10 and amp[2] > 0.05


def test_stair_risers_on_sample_lines():
    sub = describe(single_config(TerrainType.STAIRS_UP), 0, 0)
    h = rasterize(sub)
    row = h[sub.n // 2]  # through the centre along +x
    jumps = np.nonzero(np.abs(np.diff(row)) > 1e-12)[0]
    # edges every 6 cells (0.3 m) from the ring (10 cells) inward; each jump spans one cell
    assert list(jumps[:7]) == [9, 15, 21, 27, 33, 39, 45]
    assert np.allclose(np.abs(np.diff(row))[jumps], 0.05)
    assert np.allclose(row / 0.05, np.round(row / 0.05))


def test_config_errors():
    with pytest.raises(ConfigError):
        TerrainConfig(spacing=0.07)  # 0.3 m treads are not a multiple of 7 cm
    with pytest.raises(ConfigError):
        TerrainConfig(edge_margin_m=0.02)  # below one cell: footholds would touch bevels
    with pytest.raises(ConfigError):
        TerrainConfig(num_levels=0)


def test_full_curriculum_heightfield_builds():
    cfg = curriculum_config()
    grid = generate(cfg)
    assert grid.heightfield.heights.shape == (10 * 160 + 81, 20 * 160 + 81)
    assert grid.origins_w.shape == (10, 20, 3)
    assert torch.isfinite(grid.heightfield.heights).all()


def test_mesh_matches_heightfield():
    g = torch.Generator().manual_seed(0)
    from torchref.terrain.heightfield import HeightField

    hf = HeightField.from_tensor(
        torch.rand(9, 12, generator=g, dtype=torch.float64), (0.3, -0.2), 0.1
    )
    mesh = heightfield_mesh(hf)
    assert (mesh.face_normals[:, 2] > 0).all()
    rng = np.random.default_rng(0)
    x0, y0, x1, y1 = hf.bounds
    xy = np.stack([rng.uniform(x0, x1, 300), rng.uniform(y0, y1, 300)], axis=1)
    tri = mesh.triangles
    flat = tri.copy()
    flat[:, :, 2] = 0
    P, F = len(xy), len(tri)
    pts = np.concatenate([np.repeat(xy, F, axis=0), np.zeros((P * F, 1))], axis=1)
    bc = trimesh.triangles.points_to_barycentric(np.tile(flat, (P, 1, 1)), pts).reshape(P, F, 3)
    inside = (bc >= -1e-9).all(-1)
    z = np.where(inside, (bc * tri[None, :, :, 2]).sum(-1), -np.inf).max(axis=1)
    assert inside.any(axis=1).all()
    assert np.abs(z - hf.height_at(torch.from_numpy(xy)).numpy()).max() <= 1e-9


@pytest.mark.parametrize("kind", [TerrainType.STAIRS_UP, TerrainType.STONES, TerrainType.ROUGH])
def test_generated_terrain_matches_mujoco(kind):
    grid = generate(single_config(kind, num_levels=2, border_m=0.5))
    hf = grid.heightfield
    model = heightfield_model(hf)
    rng = np.random.default_rng(5)
    x0, y0, x1, y1 = hf.bounds
    xy = np.stack([rng.uniform(x0, x1, 1500), rng.uniform(y0, y1, 1500)], axis=1)
    z_mj = ray_heights(model, xy, z_start=10.0)
    z = hf.height_at(torch.from_numpy(xy).float()).double().numpy()
    assert np.isfinite(z_mj).all()
    assert np.abs(z_mj - z).max() <= 1e-3


def test_config_sizes_that_overflow_or_exhaust_memory_are_typed_errors():
    """Fuzz finds: TerrainConfig(size_m=9e306) raised OverflowError (round(inf) in the
    multiple-of-spacing check); a spacing of 1e-300 m was accepted and would make generate()
    allocate ~1e602 samples. Both are ConfigErrors now (max_samples bounds the heightfield)."""
    with pytest.raises(ConfigError, match="multiple of spacing"):
        TerrainConfig(size_m=8.98846567431158e306)
    with pytest.raises(ConfigError, match="multiple of spacing"):
        TerrainConfig(spacing=5e-324, edge_margin_m=0.05)
    with pytest.raises(ConfigError, match="max_samples"):
        TerrainConfig(spacing=1e-300, edge_margin_m=0.05)
    with pytest.raises(ConfigError, match="max_samples"):
        TerrainConfig(num_levels=10**6)
    full = curriculum_config()  # accepted: 5.5 M samples, well inside the default bound
    assert full.max_samples >= (10 * 160 + 81) * (20 * 160 + 81)
