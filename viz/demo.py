"""The main job on embedded defaults (`make demo`): every stage of the pipeline writes its
picture into the output folder.

Run: ``python -m viz.demo --out out``.
"""

from __future__ import annotations

import argparse
import importlib
import time
from pathlib import Path

# Pipeline order: flat references -> terrain-consistent references -> G1 kinematics ->
# depth camera -> MPC course -> browser dashboard -> the shipped policy walking -> the terrain
# policy on a flight of stairs -> the policy driven through obstacles by the MPC in MuJoCo.
STAGES = (
    "viz.plots.reference",
    "viz.plots.terrain",
    "viz.plots.kinematics",
    "viz.plots.depth",
    "viz.plots.navigation",
    "viz.plots.dashboard",
    "viz.plots.walk",
    "viz.plots.stairs",
    "viz.plots.walk_navigation",
)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("out"), help="output folder")
    args = parser.parse_args(argv)
    for stage in STAGES:
        t0 = time.perf_counter()
        paths = importlib.import_module(stage).render(args.out)
        for p in paths:
            print(f"[{stage}] wrote {p} ({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
