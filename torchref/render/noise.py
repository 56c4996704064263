"""The paper's depth noise model and the policy-side post-processing.

Paper Sec. IV-C: "we first sample a random bias plane which is added to the entire image, and
then add uniform random noise". Per env ``i`` a plane

    bias_i(x, y) = a_i + b_i * x + c_i * y,   x, y in [-1, 1] (normalised pixel centres)

with ``a_i ~ U(-offset, offset)``, ``b_i ~ U(-slope_x, slope_x)``, ``c_i ~ U(-slope_y, slope_y)``
is added to every hit pixel, then i.i.d. ``U(-pixel_noise, pixel_noise)`` per pixel. Optional
extras used by public G1 depth code: a small Gaussian blur (before the noise) and dropout
(pixels set to the no-hit value, after it). Pixels without a hit stay untouched.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as nnf

from torchref.exceptions import ConfigError, ShapeError


@dataclass(frozen=True)
class DepthNoiseConfig:
    """Ranges of the depth noise (all metres unless stated).

    Attributes:
        bias_offset: Half-range of the plane's constant term ``a``.
        bias_slope_x: Half-range of ``b``: the plane's change from the image centre to its
            left/right edge.
        bias_slope_y: Half-range of ``c``: change from the centre to the top/bottom edge.
        pixel_noise: Half-range of the i.i.d. uniform per-pixel noise (public code: 0.015).
        dropout_prob: Probability that a hit pixel is replaced by the no-hit value (0 disables;
            public code: ~0.02).
        blur_sigma: Standard deviation in pixels of a 3x3 Gaussian blur of the hit pixels
            before the noise (0 disables).
    """

    bias_offset: float = 0.02
    bias_slope_x: float = 0.02
    bias_slope_y: float = 0.02
    pixel_noise: float = 0.015
    dropout_prob: float = 0.0
    blur_sigma: float = 0.0

    def __post_init__(self) -> None:
        for name in ("bias_offset", "bias_slope_x", "bias_slope_y", "pixel_noise", "blur_sigma"):
            if not getattr(self, name) >= 0.0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.dropout_prob < 1.0:
            raise ConfigError(f"dropout_prob must be in [0, 1), got {self.dropout_prob}")


def no_noise() -> DepthNoiseConfig:
    """A noise config that leaves the image unchanged."""
    return DepthNoiseConfig(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class DepthPostprocessConfig:
    """Clipping and normalisation of Z-depth for the policy (defaults: public G1 depth env).

    Attributes:
        min_valid: Depths below this (metres) are invalid.
        max_valid: Depths above this (metres) are invalid (so are no-hit pixels at ``far``).
        invalid_value: Depth written for invalid pixels before normalisation.
        offset: Normalisation ``(d - offset) * scale``.
        scale: See ``offset``.
        clip: The normalised value is clipped to ``[-clip, clip]``.
    """

    min_valid: float = 0.2
    max_valid: float = 9.0
    invalid_value: float = 0.0
    offset: float = 0.75
    scale: float = 0.5
    clip: float = 2.0

    def __post_init__(self) -> None:
        if not self.min_valid < self.max_valid:
            raise ConfigError(f"need min_valid < max_valid, got {self.min_valid}, {self.max_valid}")
        if not self.clip > 0:
            raise ConfigError(f"clip must be > 0, got {self.clip}")


def sample_bias_planes(
    cfg: DepthNoiseConfig,
    num_envs: int,
    *,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Per-env plane coefficients ``(a, b, c)``, uniform in the configured ranges.

    Returns:
        Coefficients. Shape: (B, 3).
    """
    half = torch.tensor(
        [cfg.bias_offset, cfg.bias_slope_x, cfg.bias_slope_y], dtype=dtype, device=device
    )
    u = torch.rand(num_envs, 3, generator=generator, dtype=dtype, device=device)
    return (2.0 * u - 1.0) * half


def bias_plane_image(coeffs: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Evaluates bias planes on the pixel grid.

    Args:
        coeffs: ``(a, b, c)`` per env. Shape: (B, 3).
        height: Image rows H.
        width: Image columns W.

    Returns:
        ``a + b x + c y`` with x, y the pixel centres normalised to [-1, 1].
        Shape: (B, 1, H, W).
    """
    x = (torch.arange(width, dtype=coeffs.dtype, device=coeffs.device) + 0.5) / width * 2 - 1
    y = (torch.arange(height, dtype=coeffs.dtype, device=coeffs.device) + 0.5) / height * 2 - 1
    a, b, c = (coeffs[:, i, None, None] for i in range(3))
    return (a + b * x[None, None, :] + c * y[None, :, None])[:, None]


def apply_depth_noise(
    depth: torch.Tensor,
    cfg: DepthNoiseConfig,
    miss_value: float,
    *,
    generator: torch.Generator | None = None,
    coeffs: torch.Tensor | None = None,
) -> torch.Tensor:
    """Adds the paper's noise to Z-depth images (hit pixels only).

    Args:
        depth: Z-depth in metres. Shape: (B, 1, H, W).
        cfg: Noise ranges.
        miss_value: The no-hit value of the camera; such pixels are left alone.
        generator: Random generator on ``depth``'s device (reproducible per seed).
        coeffs: Bias planes to use instead of sampling them (e.g. one per episode).
            Shape: (B, 3).

    Returns:
        Noisy depth. Shape: (B, 1, H, W).
    """
    if depth.dim() != 4 or depth.shape[1] != 1:
        raise ShapeError(f"depth must have shape (B, 1, H, W), got {tuple(depth.shape)}")
    B, _, H, W = depth.shape
    hit = depth != miss_value
    out = depth
    if cfg.blur_sigma > 0:
        out = _blur_hits(out, hit, cfg.blur_sigma)
    if coeffs is None:
        coeffs = sample_bias_planes(
            cfg, B, generator=generator, dtype=depth.dtype, device=depth.device
        )
    noise = bias_plane_image(coeffs, H, W)
    if cfg.pixel_noise > 0:
        u = torch.rand(depth.shape, generator=generator, dtype=depth.dtype, device=depth.device)
        noise = noise + (2.0 * u - 1.0) * cfg.pixel_noise
    out = torch.where(hit, out + noise, depth)
    if cfg.dropout_prob > 0:
        drop = (
            torch.rand(depth.shape, generator=generator, dtype=depth.dtype, device=depth.device)
            < cfg.dropout_prob
        )
        out = torch.where(drop & hit, torch.full_like(out, miss_value), out)
    return out


def _blur_hits(depth: torch.Tensor, hit: torch.Tensor, sigma: float) -> torch.Tensor:
    """3x3 Gaussian blur averaging over hit pixels only (misses neither blur nor get blurred)."""
    r = torch.arange(3, dtype=depth.dtype, device=depth.device) - 1
    k1 = torch.exp(-0.5 * r**2 / sigma**2)
    k = (k1[:, None] * k1[None, :])[None, None]
    k = k / k.sum()
    m = hit.to(depth.dtype)
    num = nnf.conv2d(nnf.pad(depth * m, (1, 1, 1, 1), mode="replicate"), k)
    den = nnf.conv2d(nnf.pad(m, (1, 1, 1, 1), mode="replicate"), k)
    return torch.where(hit, num / den.clamp(min=1e-12), depth)


def postprocess_depth(depth: torch.Tensor, cfg: DepthPostprocessConfig) -> torch.Tensor:
    """Invalid-range masking, then ``(d - offset) * scale`` clipped to ``[-clip, clip]``.

    Args:
        depth: Z-depth in metres (NaN counts as invalid). Shape: (B, 1, H, W) or any.

    Returns:
        Normalised depth, finite. Same shape.
    """
    valid = (depth >= cfg.min_valid) & (depth <= cfg.max_valid)
    d = torch.where(valid, depth, torch.full_like(depth, cfg.invalid_value))
    return ((d - cfg.offset) * cfg.scale).clamp(-cfg.clip, cfg.clip)
