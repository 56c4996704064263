"""nan-aware downsampling of a real depth sensor's image to the policy's resolution.

The paper downsamples the ZED Mini's 1080p depth to 26x30 by averaging over valid pixels only.
Output pixel ``(i, j)`` averages the finite input pixels of rows
``[floor(i H / h), ceil((i + 1) H / h))`` and columns ``[floor(j W / w), ceil((j + 1) W / w))``
(the bins of ``torch.nn.functional.adaptive_avg_pool2d``, so sizes need not be multiples; bins
of non-multiples overlap by at most one pixel). A bin without any finite pixel gets
``fill_value``.
"""

from __future__ import annotations

import torch
from torch.nn import functional as nnf

from torchref.exceptions import ConfigError, DTypeError, ShapeError


def nanmean_downsample(
    depth: torch.Tensor,
    out_hw: tuple[int, int] = (26, 30),
    fill_value: float = 0.0,
    *,
    min_valid: float | None = None,
    max_valid: float | None = None,
) -> torch.Tensor:
    """Averages finite (and optionally in-range) pixels into an ``out_hw`` image.

    Args:
        depth: Depth image(s) with NaN / inf holes. Shape: (H, W) or (B, H, W).
        out_hw: Output ``(h, w)``, each at most the input size.
        fill_value: Value of output pixels whose bin holds no valid pixel.
        min_valid: If set, pixels below it are treated as holes too.
        max_valid: If set, pixels above it are treated as holes too.

    Returns:
        Downsampled depth, finite where ``fill_value`` is. Shape: (h, w) or (B, h, w).
    """
    if not isinstance(depth, torch.Tensor) or not depth.is_floating_point():
        raise DTypeError(f"depth must be a floating tensor, got {getattr(depth, 'dtype', depth)}")
    if depth.dim() not in (2, 3):
        raise ShapeError(f"depth must have shape (H, W) or (B, H, W), got {tuple(depth.shape)}")
    h, w = int(out_hw[0]), int(out_hw[1])
    H, W = depth.shape[-2:]
    if not (1 <= h <= H and 1 <= w <= W):
        raise ConfigError(f"out_hw {out_hw} must be within 1..{(H, W)}")
    x = depth if depth.dim() == 3 else depth[None]
    valid = torch.isfinite(x)
    if min_valid is not None:
        valid &= x >= min_valid
    if max_valid is not None:
        valid &= x <= max_valid
    m = valid.to(x.dtype)
    vals = torch.where(valid, x, torch.zeros_like(x))
    # Both pools divide by the same bin size, so their ratio is sum / count over valid pixels.
    s = nnf.adaptive_avg_pool2d(vals[:, None], (h, w))[:, 0]
    c = nnf.adaptive_avg_pool2d(m[:, None], (h, w))[:, 0]
    mean = s / c.clamp(min=torch.finfo(x.dtype).tiny)
    out = torch.where(c > 0, mean, torch.full_like(s, fill_value))
    return out if depth.dim() == 3 else out[0]
