"""Atomic, verified, resumable checkpoints.

A checkpoint is written to a temporary file in the same folder and renamed over the target, so
a reader never sees a partial file; temporaries a killed writer left behind are removed at the
next save. The file is a short header (magic, SHA-256 of the payload) followed by the
``torch.save`` payload, so a corrupted byte is an error at load instead of silently wrong
weights.

Formats: ``TRCKPT02`` (written today) holds tensors and plain data only (the run config stores
its term functions by name, :mod:`training.function_refs`) and loads with
``torch.load(..., weights_only=True)``, so opening one runs no pickled code. ``TRCKPT01`` and
files without a header (earlier sessions) hold the term functions pickled; they load with full
unpickling, as trusted files of this project, and
:func:`training.policy_io.upgrade_checkpoint` rewrites one in today's format.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import re
import tempfile
from pathlib import Path

import torch

from torchref.exceptions import CheckpointError

MAGIC = b"TRCKPT02"
"""First bytes of a verified, data-only checkpoint; the SHA-256 digest (32 bytes) follows."""
LEGACY_MAGIC = b"TRCKPT01"
"""First bytes of a verified checkpoint of the earlier format (term functions pickled)."""
TMP_PREFIX = ".ckpt-"
"""Name prefix of the temporaries of :func:`save_atomic` (``.ckpt-<name>-<random>.tmp``)."""
NAME = re.compile(r"model_(\d+)\.pt")
"""Names of the iteration checkpoints :func:`latest` chooses from."""


def save_atomic(obj: dict, path: str | os.PathLike) -> Path:
    """Serialise ``obj`` with a checksum header through a temporary file and ``os.replace``
    (never a partial file); stale temporaries of earlier, killed saves in the folder go."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save(obj, buf)
    payload = buf.getvalue()
    try:  # what is written must load without unpickling code
        torch.load(io.BytesIO(payload), weights_only=True)
    except Exception as err:  # torch's UnpicklingError and friends
        raise CheckpointError(f"a checkpoint holds only tensors and plain data: {err}") from err
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f"{TMP_PREFIX}{path.name}-", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(MAGIC + hashlib.sha256(payload).digest() + payload)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    _remove_stale_temporaries(path.parent)
    return path


def _remove_stale_temporaries(folder: Path) -> None:
    """Temporaries left by a writer killed mid-save (one process saves per run folder)."""
    for stale in folder.glob(f"{TMP_PREFIX}*.tmp"):
        # Gone already, or not ours to remove: harmless either way.
        with contextlib.suppress(OSError):
            stale.unlink()


def load(path: str | os.PathLike, map_location: str | torch.device | None = "cpu") -> dict:
    """Load a checkpoint written by :func:`save_atomic` (verifying its checksum).

    Raises:
        CheckpointError: The file is missing, fails its checksum, is unreadable, is not a
            dict, or lacks the model states.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    data = path.read_bytes()
    data_only = data.startswith(MAGIC)
    for magic in (MAGIC, LEGACY_MAGIC):
        if data.startswith(magic):
            digest, data = data[len(magic) : len(magic) + 32], data[len(magic) + 32 :]
            if hashlib.sha256(data).digest() != digest:
                raise CheckpointError(f"checkpoint {path} fails its checksum (corrupted file)")
    try:
        ckpt = torch.load(io.BytesIO(data), map_location=map_location, weights_only=data_only)
    except Exception as err:  # torch raises several unrelated types for a corrupt file
        raise CheckpointError(f"cannot read checkpoint {path}: {err}") from err
    if not isinstance(ckpt, dict):
        raise CheckpointError(f"checkpoint {path} holds a {type(ckpt).__name__}, not a dict")
    for key in ("actor_state_dict", "critic_state_dict", "iter"):
        if key not in ckpt:
            raise CheckpointError(f"checkpoint {path} lacks {key!r}")
    return ckpt


def latest(log_dir: str | os.PathLike) -> Path:
    """The checkpoint with the highest iteration in ``log_dir`` (``model_<it>.pt``; other
    names, e.g. ``model_best.pt``, are not iteration checkpoints and are ignored)."""
    found = [(int(m.group(1)), p) for p in Path(log_dir).glob("model_*.pt")
             if (m := NAME.fullmatch(p.name))]  # fmt: skip
    if not found:
        raise CheckpointError(f"no model_<iteration>.pt checkpoint in {log_dir}")
    return max(found)[1]


def is_legacy(path: str | os.PathLike) -> bool:
    """Whether ``path`` is of the earlier format (pickled term functions; see
    :func:`training.policy_io.upgrade_checkpoint`)."""
    with open(path, "rb") as f:
        return f.read(len(MAGIC)) != MAGIC
