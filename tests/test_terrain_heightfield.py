"""HeightField: golden values on MuJoCo's triangles, parity with mj_ray, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchref.exceptions import NonFiniteError, OffMapError, ShapeError, TerrainError
from torchref.terrain.heightfield import HeightField
from torchref.terrain.mujoco_terrain import heightfield_model, ray_heights


def _small(device):
    # heights[r, c]: row along +y, column along +x.
    h = torch.tensor([[0.0, 1.0], [2.0, 4.0]], device=device)
    return HeightField.from_tensor(h, (1.0, 2.0), 0.5)


def test_golden_triangles(device):
    hf = _small(device)
    xy = torch.tensor([[1.25, 2.1], [1.1, 2.25], [1.5, 2.5], [1.0, 2.5]], device=device)
    # (1.25, 2.1): fu=0.5 >= fv=0.2 -> lower triangle: 0 + 0.5*(1-0) + 0.2*(4-1) = 1.1
    # (1.1, 2.25): fu=0.2 < fv=0.5 -> upper triangle: 0 + 0.5*(2-0) + 0.2*(4-2) = 1.4
    # corners (r=1, c=1) -> 4 and (r=1, c=0) -> 2
    want = torch.tensor([1.1, 1.4, 4.0, 2.0], device=device)
    torch.testing.assert_close(hf.height_at(xy), want)
    # lower triangle gradient: dz/dx = (1-0)/0.5 = 2, dz/dy = (4-1)/0.5 = 6
    g = hf.gradient_at(xy[:1])
    torch.testing.assert_close(g, torch.tensor([[2.0, 6.0]], device=device))
    n = hf.normal_at(xy[:1])
    torch.testing.assert_close(n, torch.tensor([[-2.0, -6.0, 1.0]], device=device) / 41**0.5)


def test_off_map_and_nan_fast_path_is_finite(device):
    hf = _small(device)
    xy = torch.tensor([[-5.0, -5.0], [9.0, 9.0], [float("nan"), 2.0], [1.0, float("inf")]])
    z = hf.height_at(xy.to(device))
    assert torch.isfinite(z).all()
    # off-map clamps to the nearest border sample: (-5,-5) -> sample (0,0)=0, (9,9) -> (1,1)=4
    torch.testing.assert_close(z[:2], torch.tensor([0.0, 4.0], device=device))
    assert hf.contains(xy.to(device)).tolist() == [False, False, False, False]


def test_checked_entry_point_raises(device):
    hf = _small(device)
    with pytest.raises(OffMapError):
        hf.height_at_checked(torch.tensor([[0.0, 0.0]], device=device))
    with pytest.raises(NonFiniteError):
        hf.height_at_checked(torch.tensor([[float("nan"), 2.1]], device=device))
    with pytest.raises(ShapeError):
        hf.height_at_checked(torch.zeros(3, device=device))
    with pytest.raises(TerrainError):
        HeightField.from_tensor(torch.zeros(2, 2), (0.0, 0.0), 0.0)
    with pytest.raises(ShapeError):
        HeightField.from_tensor(torch.zeros(1, 5), (0.0, 0.0), 0.1)


def test_to_device_dtype(device):
    hf = _small("cpu").to(device, torch.float64)
    assert hf.heights.dtype == torch.float64 and hf.origin_xy_w.device.type == device.type
    assert hf.bounds == (1.0, 2.0, 1.5, 2.5)


def test_matches_mujoco_ray_random_heights():
    # Random heights make both diagonals distinguishable: a wrong diagonal is off by ~0.1 m.
    g = torch.Generator().manual_seed(1)
    h = torch.rand(23, 31, generator=g, dtype=torch.float64) * 0.8 - 0.3
    hf = HeightField.from_tensor(h, (-1.3, 0.7), 0.1)
    model = heightfield_model(hf)
    rng = np.random.default_rng(2)
    x0, y0, x1, y1 = hf.bounds
    xy = np.stack([rng.uniform(x0, x1, 3000), rng.uniform(y0, y1, 3000)], axis=1)
    z_mj = ray_heights(model, xy, z_start=5.0)
    z_t = hf.height_at(torch.from_numpy(xy)).numpy()
    assert np.isfinite(z_mj).all()
    assert np.abs(z_mj - z_t).max() <= 1e-3
    # the opposite diagonal would disagree: this parity check can fail
    hf_t = HeightField.from_tensor(h.flip(1), (-1.3, 0.7), 0.1)
    xm = torch.from_numpy(np.stack([x0 + x1 - xy[:, 0], xy[:, 1]], axis=1))
    assert np.abs(hf_t.height_at(xm).numpy() - z_mj).max() > 1e-2


def test_flat_heightfield_compiles_at_its_height():
    # constant heights: MuJoCo cannot normalise a zero range; the geom sits at the height
    hf = HeightField.from_tensor(torch.full((5, 6), 0.3, dtype=torch.float64), (0.0, 0.0), 0.1)
    z = ray_heights(heightfield_model(hf), np.array([[0.12, 0.13], [0.3, 0.2]]), z_start=5.0)
    assert np.abs(z - 0.3).max() <= 1e-6


def test_height_and_normal_at_matches_separate_queries(device):
    g = torch.Generator().manual_seed(3)
    hf = HeightField.from_tensor(torch.rand(7, 9, generator=g), (0.0, 0.0), 0.1).to(device)
    xy = (torch.rand(500, 2, generator=g) * torch.tensor([0.8, 0.6])).to(device)
    z, n = hf.height_and_normal_at(xy)
    torch.testing.assert_close(z, hf.height_at(xy))
    torch.testing.assert_close(n, hf.normal_at(xy))


def test_spacing_and_heights_outside_float32_range_are_refused():
    """Fuzz finds: a float32 heightfield with spacing 5e-324 m (0 in float32) gave NaN normals
    from finite points, heights of 3e38 m overflowed the slopes; both are TerrainErrors now. An
    infinitely far point clamps to the far border (it went to the first sample)."""
    with pytest.raises(TerrainError, match="spacing"):
        HeightField.from_tensor(torch.zeros(3, 4), (0.0, 0.0), 5e-324)
    with pytest.raises(TerrainError, match="spacing"):
        HeightField.from_tensor(torch.zeros(3, 4), (0.0, 0.0), 1e300)
    with pytest.raises(TerrainError, match="heights"):
        HeightField.from_tensor(torch.tensor([[3e38, -3e38], [0.0, 0.0]]), (0.0, 0.0), 0.1)
    with pytest.raises(NonFiniteError, match="origin_xy_w"):
        HeightField.from_tensor(torch.zeros(2, 2), (float("nan"), 0.0), 0.1)
    hf = _small("cpu")
    z, n = hf.height_and_normal_at(torch.tensor([[float("inf"), float("inf")], [1e38, 1e38]]))
    torch.testing.assert_close(z, torch.tensor([4.0, 4.0]))  # sample (1, 1)
    assert torch.isfinite(n).all()
