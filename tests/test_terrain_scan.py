"""The height scan (torchref.terrain.scan): grid layout, golden values, clip, yaw, errors."""

from __future__ import annotations

import math

import pytest
import torch

from torchref.exceptions import ConfigError
from torchref.terrain.heightfield import HeightField
from torchref.terrain.scan import HeightScanSpec, height_scan, scan_points_b


def _ramp(device) -> HeightField:
    """h(x, y) = 0.1 x on [-2, 2]^2 (0.05 m spacing): bilinear interpolation is exact on it."""
    xs = torch.arange(81, dtype=torch.float32) * 0.05 - 2.0
    heights = (0.1 * xs)[None, :].expand(81, 81).contiguous()  # [row (y), col (x)]
    return HeightField.from_tensor(heights, (-2.0, -2.0), 0.05).to(device)


def test_grid_is_x_major_and_centred():
    pts = scan_points_b(HeightScanSpec(size=(3, 2), spacing_m=0.1))
    # x slow, y fast: (-0.1, -0.05), (-0.1, 0.05), (0, -0.05), ...
    want = torch.tensor([[-0.1, -0.05], [-0.1, 0.05], [0.0, -0.05], [0.0, 0.05],
                         [0.1, -0.05], [0.1, 0.05]])  # fmt: skip
    assert torch.allclose(pts, want, atol=1e-7)
    assert HeightScanSpec().num_points == 187


def test_golden_values_on_a_ramp(device):
    hf = _ramp(device)
    spec = HeightScanSpec(size=(3, 1), spacing_m=0.5, offset_m=0.75, clip_m=1.0)
    base = torch.tensor([[0.0, 0.0, 0.8]], device=device)
    # Points at x = -0.5, 0, 0.5: h = -0.05, 0, 0.05; value = 0.8 - h - 0.75.
    got = height_scan(hf, base, torch.zeros(1, device=device), spec)
    assert torch.allclose(got, torch.tensor([[0.10, 0.05, 0.00]], device=device), atol=1e-6)
    # Yawed by pi/2 the grid's x axis is world +y, along which the ramp is flat: 0.05 each.
    got = height_scan(hf, base, torch.full((1,), math.pi / 2, device=device), spec)
    assert torch.allclose(got, torch.full((1, 3), 0.05, device=device), atol=1e-6)


def test_clip_and_plane(device):
    spec = HeightScanSpec(size=(2, 2), clip_m=0.2)
    base = torch.tensor([[0.0, 0.0, 3.0], [0.0, 0.0, 0.75]], device=device)
    got = height_scan(None, base, torch.zeros(2, device=device), spec)
    # 3.0 - 0 - 0.75 = 2.25 clipped to 0.2; a standing pelvis at 0.75 reads 0.
    assert torch.allclose(got[0], torch.full((4,), 0.2, device=device))
    assert torch.allclose(got[1], torch.zeros(4, device=device))


def test_bad_spec_is_refused():
    with pytest.raises(ConfigError):
        HeightScanSpec(size=(0, 3)).validate()
    with pytest.raises(ConfigError):
        HeightScanSpec(spacing_m=0.0).validate()
