"""One torch intra-op thread while a dashboard lives.

A dashboard's torch work is many small batched ops (a rollout is ~100 time steps of tensors with
B rows; the IK and depth batches hold a few hundred rows). With more than one intra-op thread every
such op opens a parallel region, and on a busy 2-core machine a descheduled worker stalls it:
measured here under load, a 2-env rollout took 3.9 s with 2 threads and 0.7 s with 1, the IK of
160 frames 5.1 s vs 0.56 s. The setting is process-wide, so it is reference-counted: it holds
while at least one dashboard is open and the previous value returns when the last one closes.
"""

from __future__ import annotations

import threading

import torch

_lock = threading.Lock()
_users = 0
_saved: int | None = None


def acquire_single_thread() -> None:
    """Switch torch to one intra-op thread (first caller saves the previous count)."""
    global _users, _saved
    with _lock:
        if _users == 0:
            _saved = torch.get_num_threads()
            torch.set_num_threads(1)
        _users += 1


def release_single_thread() -> None:
    """Undo one :func:`acquire_single_thread`; the last release restores the saved count."""
    global _users, _saved
    with _lock:
        if _users == 0:
            return
        _users -= 1
        if _users == 0 and _saved is not None:
            torch.set_num_threads(_saved)
            _saved = None
