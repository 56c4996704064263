"""Shared helpers for the benchmarks: timing medians and the one-JSON-line-per-case format."""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable

import torch


def median_seconds(fn: Callable[[], object], repeats: int, warmup: int = 3, sync=None) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        if sync:
            sync()
        t0 = time.perf_counter()
        fn()
        if sync:
            sync()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _rounded(x, digits: int):
    return round(x, digits) if isinstance(x, float) else x


def emit(
    name: str,
    value: float,
    unit: str,
    baseline: str | None = None,
    baseline_value: float | None = None,
    speedup: float | None = None,
    device: str = "cpu",
    **extra,
) -> None:
    """Print one benchmark result as a JSON line (speedup > 1 means ours is faster).

    Every benchmark writes its lines through this function, so they share one format:
    ``name, value, unit, baseline, baseline_value, speedup, device`` (+ extra keys).
    """
    row = {
        "name": name,
        "value": _rounded(value, 6),
        "unit": unit,
        "baseline": baseline,
        "baseline_value": _rounded(baseline_value, 6),
        "speedup": _rounded(speedup, 3),
        "device": device,
        **extra,
    }
    print(json.dumps(row), flush=True)


def device_name(device: torch.device) -> str:
    """A human-readable device name for the JSON lines."""
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return f"cpu ({torch.get_num_threads()} threads)"
