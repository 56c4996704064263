"""Argument checks for public entry points.

Every check raises a typed error from :mod:`torchref.exceptions` whose message names the
argument. Checks that need the tensor's values (finiteness) synchronise with the device, so
they belong in the *checked* entry points only, never in a training hot path.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from torchref.exceptions import DeviceError, DTypeError, NonFiniteError, ShapeError


def check_tensor(
    name: str,
    x: object,
    shape: Sequence[int | None],
    *,
    device: torch.device | None = None,
    dtype: torch.dtype | None = None,
) -> torch.Tensor:
    """Check type, floating dtype, shape and device of a tensor argument (no device sync).

    Args:
        name: Argument name used in error messages.
        x: The value to check.
        shape: Expected shape; ``None`` entries match any size.
        device: Expected device, or ``None`` to accept any.
        dtype: Expected dtype, or ``None`` to accept any floating dtype.

    Returns:
        ``x`` unchanged, typed as a tensor.
    """
    if not isinstance(x, torch.Tensor):
        raise DTypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if dtype is None and not x.is_floating_point():
        raise DTypeError(f"{name} must have a floating dtype, got {x.dtype}")
    if dtype is not None and x.dtype != dtype:
        raise DTypeError(f"{name} must have dtype {dtype}, got {x.dtype}")
    if x.dim() != len(shape) or any(s is not None and s != d for s, d in zip(shape, x.shape)):
        want = "(" + ", ".join("B" if s is None else str(s) for s in shape) + ")"
        raise ShapeError(f"{name} must have shape {want}, got {tuple(x.shape)}")
    if device is not None and x.device != torch.device(device):
        raise DeviceError(f"{name} is on {x.device}, expected {device}")
    return x


def check_same_batch(**tensors: torch.Tensor) -> int:
    """Check that all tensors share their leading batch size and device; return the batch size."""
    items = list(tensors.items())
    first_name, first = items[0]
    for name, t in items[1:]:
        if t.shape[0] != first.shape[0]:
            raise ShapeError(
                f"{name} has batch size {t.shape[0]} but {first_name} has {first.shape[0]}"
            )
        if t.device != first.device:
            raise DeviceError(f"{name} is on {t.device} but {first_name} is on {first.device}")
    return first.shape[0]


def check_finite(name: str, x: torch.Tensor) -> torch.Tensor:
    """Raise :class:`NonFiniteError` if ``x`` holds NaN or inf (synchronises with the device)."""
    if not bool(torch.isfinite(x).all()):
        bad = int((~torch.isfinite(x)).sum())
        raise NonFiniteError(f"{name} holds {bad} non-finite value(s)")
    return x
