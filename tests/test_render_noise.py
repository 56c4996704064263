"""Depth noise (bias plane + uniform), post-processing and nan-aware downsampling."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchref.exceptions import ConfigError, ShapeError
from torchref.render import (
    DepthNoiseConfig,
    DepthPostprocessConfig,
    apply_depth_noise,
    bias_plane_image,
    nanmean_downsample,
    no_noise,
    postprocess_depth,
    sample_bias_planes,
)

MISS = 10.0


def _gen(device, seed):
    return torch.Generator(device=device).manual_seed(seed)


def test_bias_plane_is_a_plane_within_its_ranges(device):
    cfg = DepthNoiseConfig(bias_offset=0.05, bias_slope_x=0.03, bias_slope_y=0.02, pixel_noise=0)
    B = 4000
    depth = torch.full((B, 1, 26, 30), 2.0, device=device, dtype=torch.float64)
    out = apply_depth_noise(depth, cfg, MISS, generator=_gen(device, 0)) - 2.0
    # Refit a + b x + c y per env by least squares: residual 0 (a plane), coefficients in range.
    x = (torch.arange(30, dtype=torch.float64, device=device) + 0.5) / 30 * 2 - 1
    y = (torch.arange(26, dtype=torch.float64, device=device) + 0.5) / 26 * 2 - 1
    Y, X = torch.meshgrid(y, x, indexing="ij")
    A = torch.stack([torch.ones_like(X), X, Y], -1).reshape(-1, 3)
    coef = torch.linalg.lstsq(A[None].expand(B, -1, -1), out.reshape(B, -1, 1)).solution[..., 0]
    torch.testing.assert_close((coef @ A.T).reshape(out.shape), out, atol=1e-12, rtol=0)
    half = torch.tensor([0.05, 0.03, 0.02], dtype=torch.float64, device=device)
    assert bool((coef.abs() <= half).all())
    # Uniform on [-h, h]: mean 0, variance h^2 / 3 (4000 samples: ~3 % standard error).
    torch.testing.assert_close(coef.mean(0), torch.zeros_like(half), atol=0.05 * 0.05, rtol=0)
    torch.testing.assert_close(coef.var(0), half**2 / 3, rtol=0.08, atol=0)
    # Per-env independence: the coefficients of neighbouring envs are uncorrelated.
    c = torch.corrcoef(torch.stack([coef[:-1, 0], coef[1:, 0], coef[:-1, 1], coef[:-1, 2]]))
    assert float((c - torch.eye(4, dtype=c.dtype, device=device)).abs().max()) < 0.06


def test_pixel_noise_range_and_moments(device):
    cfg = DepthNoiseConfig(0.0, 0.0, 0.0, pixel_noise=0.015)
    depth = torch.full((64, 1, 26, 30), 3.0, device=device, dtype=torch.float64)
    n = apply_depth_noise(depth, cfg, MISS, generator=_gen(device, 1)) - 3.0
    assert float(n.abs().max()) <= 0.015
    assert float(n.abs().max()) > 0.0149  # the range is used
    torch.testing.assert_close(
        n.mean(), torch.zeros((), dtype=n.dtype, device=device), atol=2e-4, rtol=0
    )
    # Variance of U(-h, h) is h^2 / 3 = 7.5e-5.
    torch.testing.assert_close(
        n.var(), torch.tensor(7.5e-5, dtype=n.dtype, device=device), rtol=0.03, atol=0
    )


def test_noise_is_reproducible_per_seed_and_leaves_misses(device):
    cfg = DepthNoiseConfig()
    depth = torch.full((8, 1, 26, 30), 1.5, device=device)
    depth[:, :, :3] = MISS
    a = apply_depth_noise(depth, cfg, MISS, generator=_gen(device, 7))
    b = apply_depth_noise(depth, cfg, MISS, generator=_gen(device, 7))
    c = apply_depth_noise(depth, cfg, MISS, generator=_gen(device, 8))
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    assert bool((a[:, :, :3] == MISS).all())
    # Different envs get different images from the same input.
    assert float((a[0] - a[1]).abs().max()) > 1e-4
    assert torch.equal(apply_depth_noise(depth, no_noise(), MISS), depth)


def test_dropout_and_blur(device):
    cfg = DepthNoiseConfig(0.0, 0.0, 0.0, 0.0, dropout_prob=0.02, blur_sigma=0.8)
    depth = torch.full((200, 1, 26, 30), 2.0, device=device)
    out = apply_depth_noise(depth, cfg, MISS, generator=_gen(device, 3))
    dropped = out == MISS
    assert 0.015 < float(dropped.double().mean()) < 0.025
    # Blurring a constant image leaves it constant.
    torch.testing.assert_close(out[~dropped], torch.full_like(out[~dropped], 2.0))


def test_noise_config_and_shape_errors():
    with pytest.raises(ConfigError):
        DepthNoiseConfig(pixel_noise=-1.0)
    with pytest.raises(ConfigError):
        DepthNoiseConfig(dropout_prob=1.0)
    with pytest.raises(ShapeError):
        apply_depth_noise(torch.zeros(2, 26, 30), DepthNoiseConfig(), MISS)


def test_bias_plane_golden():
    # a = 0.1, b = 0.2, c = -0.3 at the top-left pixel centre x = -29/30, y = -25/26:
    # 0.1 + 0.2 * (-29/30) - 0.3 * (-25/26) = 0.1 - 0.193333 + 0.288462 = 0.195128.
    img = bias_plane_image(torch.tensor([[0.1, 0.2, -0.3]], dtype=torch.float64), 26, 30)
    assert float(img[0, 0, 0, 0]) == pytest.approx(0.1 - 0.2 * 29 / 30 + 0.3 * 25 / 26)
    assert sample_bias_planes(DepthNoiseConfig(), 5).shape == (5, 3)


def test_postprocess_matches_public_recipe():
    # < 0.2 m or > 9 m -> 0, then (d - 0.75) * 0.5 clipped to +/-2.
    d = torch.tensor([0.1, 0.2, 0.75, 4.0, 8.9, 9.5, 10.0, float("nan")])
    out = postprocess_depth(d, DepthPostprocessConfig())
    expect = torch.tensor([-0.375, -0.275, 0.0, 1.625, 2.0, -0.375, -0.375, -0.375])
    torch.testing.assert_close(out, expect)


def _numpy_reference(img: np.ndarray, h: int, w: int, fill: float) -> np.ndarray:
    """Loop reference with adaptive-pool bins [floor(i H / h), ceil((i + 1) H / h))."""
    H, W = img.shape
    out = np.empty((h, w))
    for i in range(h):
        r0, r1 = (i * H) // h, -((-(i + 1) * H) // h)
        for j in range(w):
            c0, c1 = (j * W) // w, -((-(j + 1) * W) // w)
            block = img[r0:r1, c0:c1]
            block = block[np.isfinite(block)]
            out[i, j] = block.mean() if block.size else fill
    return out


@pytest.mark.parametrize("shape", [(52, 60), (100, 97), (1080, 1920), (27, 31)])
def test_nanmean_downsample_matches_numpy(device, shape):
    rng = np.random.default_rng(shape[0])
    img = rng.uniform(0.3, 5.0, (2, *shape))
    holes = rng.uniform(size=img.shape) < 0.3
    img[holes] = np.nan
    img[0, : shape[0] // 3, : shape[1] // 3] = np.inf  # a large invalid region
    out = nanmean_downsample(torch.from_numpy(img).to(device), (26, 30), fill_value=-1.0).cpu()
    for b in range(2):
        ref = _numpy_reference(img[b], 26, 30, -1.0)
        torch.testing.assert_close(out[b], torch.from_numpy(ref), atol=1e-9, rtol=1e-9)
    assert bool(out[0, 0, 0] == -1.0) and bool(torch.isfinite(out).all())
    single = nanmean_downsample(torch.from_numpy(img[1]).to(device), (26, 30), fill_value=-1.0)
    torch.testing.assert_close(single.cpu(), out[1])


def test_nanmean_downsample_range_and_errors():
    img = torch.tensor([[0.1, 1.0], [2.0, 20.0]])
    out = nanmean_downsample(img, (1, 1), min_valid=0.2, max_valid=10.0)
    torch.testing.assert_close(out, torch.tensor([[1.5]]))
    with pytest.raises(ShapeError):
        nanmean_downsample(torch.zeros(2, 2, 4, 4))
    with pytest.raises(ConfigError):
        nanmean_downsample(torch.zeros(10, 10), (26, 30))
