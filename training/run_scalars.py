"""A finished run's TensorBoard scalars as plain data (for reports, plots and tests).

Kept apart from the entry points that write runs (``train.py``, ``gpu_run.py``), so the
experiments and the plots that read runs import no training loop.
"""

from __future__ import annotations

from pathlib import Path


def export_scalars(run_dir: Path) -> dict:
    """Every scalar of the tensorboard events in ``run_dir`` as ``{tag: [[step, value]]}``."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out: dict[str, list] = {}
    for ev in sorted(Path(run_dir).glob("events.out.tfevents.*")):
        acc = EventAccumulator(str(ev), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            out.setdefault(tag, []).extend([e.step, e.value] for e in acc.Scalars(tag))
    return out
