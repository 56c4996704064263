"""Per-env selection by mask through the batched containers of the library and the env.

A reset replaces the finished envs' entries of every buffer: tensors, dicts of tensors (episode
sums, CLF history) and dataclasses of tensors (the gait state). :func:`masked_where` is that one
operation, so each container does not write its own loop of ``torch.where``.
"""

from __future__ import annotations

import dataclasses

import torch


def masked_where(mask: torch.Tensor, new, old):
    """``new`` where ``mask`` is True, ``old`` elsewhere, through dicts and dataclasses of
    tensors (``new`` may be a scalar, also for every entry of a dict or dataclass).

    Args:
        mask: Shape: (B,), bool; broadcast over the trailing dimensions of each tensor.
        new: Like ``old``, or a scalar.
        old: A tensor with leading dimension B, or a dict or dataclass of those.

    Raises:
        TypeError: ``old`` is none of these.
    """
    if isinstance(old, torch.Tensor):
        return torch.where(mask.view(-1, *([1] * (old.dim() - 1))), new, old)
    if isinstance(old, dict):
        return {k: masked_where(mask, new[k] if isinstance(new, dict) else new, v)
                for k, v in old.items()}  # fmt: skip
    if dataclasses.is_dataclass(old):
        return dataclasses.replace(old, **{
            f.name: masked_where(
                mask, new if isinstance(new, (int, float)) else getattr(new, f.name),
                getattr(old, f.name),
            )
            for f in dataclasses.fields(old)
        })  # fmt: skip
    raise TypeError(f"masked_where takes tensors, dicts and dataclasses, got {type(old)}")
