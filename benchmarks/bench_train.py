"""Training throughput (env steps per second including the PPO update) of the CPU walking
recipe against the paper's ``ours`` settings at the CPU scale used before it (64 envs, depth
camera, paper-size networks), and of the terrain recipe (``cpu_terrain``: the curriculum, the
terrain-consistent reference and the height scan in the loop) against ``cpu_walk``, measured
in the same run.

Each case trains a few PPO iterations with :func:`training.train.train` (compiled env step,
as ``torchref-train`` runs it) and reports the steady rate after the first iteration (which
compiles the step graphs).

    python benchmarks/bench_train.py [--iterations 6]
"""

from __future__ import annotations

import argparse
import tempfile

import torch
from common import emit

from training.config import cpu_terrain, cpu_walk, ours
from training.train import train


def steady_rate(cfg, iterations: int) -> float:
    """Env steps per second of ``iterations`` PPO iterations after the first."""
    cfg.max_iterations = iterations + 1
    cfg.env.compile = True
    with tempfile.TemporaryDirectory() as d:
        s = train(cfg, d, quiet=True, progress=False)
    return float(s["steady_env_steps_per_s"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=6)
    args = ap.parse_args()
    torch.set_num_threads(2)
    walk = steady_rate(cpu_walk(), args.iterations)
    base = ours()
    base.env.num_envs = 64
    paper = steady_rate(base, args.iterations)
    emit("train_throughput_cpu_walk", walk, "env_steps/s", "ours_64envs_depth", paper,
         walk / paper, num_envs=cpu_walk().env.num_envs)  # fmt: skip
    terrain = steady_rate(cpu_terrain(), args.iterations)
    # The baseline is the flat recipe: the ratio (< 1) is what the terrain costs.
    emit("train_throughput_cpu_terrain", terrain, "env_steps/s", "cpu_walk", walk,
         terrain / walk, num_envs=cpu_terrain().env.num_envs)  # fmt: skip


if __name__ == "__main__":
    main()
