"""Atomic, resumable checkpoints: write to a temporary file in the same folder, then rename."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import torch

from torchref.exceptions import CheckpointError


def save_atomic(obj: dict, path: str | os.PathLike) -> Path:
    """``torch.save`` through a temporary file and ``os.replace`` (never a partial file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    os.close(fd)
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def load(path: str | os.PathLike, map_location: str | torch.device | None = "cpu") -> dict:
    """Load a checkpoint written by :func:`save_atomic`.

    Raises:
        CheckpointError: The file is missing or unreadable, or lacks the model states.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as err:  # torch raises several unrelated types for a corrupt file
        raise CheckpointError(f"cannot read checkpoint {path}: {err}") from err
    for key in ("actor_state_dict", "critic_state_dict", "iter"):
        if key not in ckpt:
            raise CheckpointError(f"checkpoint {path} lacks {key!r}")
    return ckpt


def latest(log_dir: str | os.PathLike) -> Path:
    """The checkpoint with the highest iteration in ``log_dir`` (``model_<it>.pt``)."""
    files = sorted(Path(log_dir).glob("model_*.pt"), key=lambda p: int(p.stem.split("_")[1]))
    if not files:
        raise CheckpointError(f"no model_*.pt checkpoint in {log_dir}")
    return files[-1]
