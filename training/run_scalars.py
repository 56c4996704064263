"""A finished run's TensorBoard scalars as plain data (for reports, plots and tests), and
one curve from the folders of a run resumed into new ones.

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


def merge_segments(segments: list[dict]) -> tuple[dict, list[int]]:
    """One run's scalars from the folders of its resumed segments, in order.

    Args:
        segments: ``{tag: [[iteration, value]]}`` per segment (:func:`export_scalars`).

    Returns:
        The merged scalars (per tag, an earlier segment's points from the next segment's first
        iteration on are dropped: a resume continues from its checkpoint; the wall-clock
        ``/time`` tags are left out) and the first iteration of every segment after the first.
    """
    merged: dict[str, list] = {}
    starts = []
    for k, seg in enumerate(segments):
        # rsl-rl's "/time" tags are stepped by wall-clock seconds, not iterations.
        seg = {tag: rows for tag, rows in seg.items() if not tag.endswith("/time") and rows}
        first = min((row[0] for rows in seg.values() for row in rows), default=None)
        if first is None:
            continue
        if k:
            starts.append(int(first))
        for tag in merged:
            merged[tag] = [row for row in merged[tag] if row[0] < first]
        for tag, rows in seg.items():
            merged.setdefault(tag, []).extend(sorted(rows))
    return merged, starts
