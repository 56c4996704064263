"""The command line shared by the figures drawn from a shipped policy's sim-to-sim run."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path


def run_render(doc: str, render: Callable[[Path, Path], list[Path]], policy: Path) -> None:
    """Parse ``--out`` and ``--policy`` (default ``policy``), call ``render`` and print what it
    wrote."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out"))
    ap.add_argument("--policy", type=Path, default=policy)
    args = ap.parse_args()
    for p in render(args.out, args.policy):
        print(p)
