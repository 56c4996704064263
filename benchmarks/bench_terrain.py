"""Terrain benchmarks: foothold projection and the terrain-consistent reference step.

Prints one JSON object per line (name, value, unit, baseline, baseline_value, speedup, device).
Run: ``.venv/bin/python benchmarks/bench_terrain.py``.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np
import shapely
import shapely.ops
import torch
from common import emit as _emit_json  # noqa: E402
from common import median_seconds  # noqa: E402

from torchref.angles import rotate_xy
from torchref.compiling import compiled
from torchref.consistency import ConsistencyConfig, foot_consistency, make_consistent
from torchref.gait import GaitState
from torchref.reference import ReferenceConfig, flat_reference
from torchref.terrain.footholds import build_footholds
from torchref.terrain.generator import TerrainConfig, curriculum_config, generate
from torchref.terrain.index import build_index


def _median_ms(fn, reps: int, warmup: int = 3) -> float:
    return 1e3 * median_seconds(fn, reps, warmup)


def _emit(name, value, unit, baseline, baseline_value, device="cpu"):
    speedup = baseline_value / value if value > 0 else float("nan")
    _emit_json(name, value, unit, baseline, baseline_value, speedup, device)


def _random_states(idx, grid, B, gen):
    x0, y0, x1, y1 = grid.heightfield.bounds
    xy = torch.stack(
        [
            torch.rand(B, generator=gen) * (x1 - x0 - 2) + x0 + 1,
            torch.rand(B, generator=gen) * (y1 - y0 - 2) + y0 + 1,
        ],
        dim=-1,
    )
    yaw = torch.rand(B, generator=gen) * 2 * math.pi
    cfg = ReferenceConfig()
    stance = idx.project(xy, yaw).pos_w
    left = torch.rand(B, generator=gen) < 0.5
    side = torch.where(left, -1.0, 1.0) * cfg.step_width
    off = torch.stack([torch.rand(B, generator=gen) * 0.6 - 0.3, side], dim=-1)
    swing = idx.project(stance[:, :2] + rotate_xy(yaw, off), yaw).pos_w
    gait = GaitState(
        phase_time=torch.rand(B, generator=gen) * cfg.T * 0.999,
        stance_left=left,
        stance_pos_w=stance,
        stance_yaw_w=yaw,
        swing_start_pos_w=swing,
        swing_start_yaw_w=yaw.clone(),
    )
    lo, hi = torch.tensor(cfg.cmd_min), torch.tensor(cfg.cmd_max)
    cmd = lo + torch.rand(B, 3, generator=gen) * (hi - lo)
    return cmd, gait, cfg, xy, yaw


def main() -> None:
    torch.set_num_threads(int(os.environ.get("BENCH_THREADS", 2)))
    gen = torch.Generator().manual_seed(0)

    # Build cost of the full 10 x 20 curriculum (generation, polygons, index).
    t0 = time.perf_counter()
    full = generate(curriculum_config())
    t1 = time.perf_counter()
    fh_full = build_footholds(full)
    t2 = time.perf_counter()
    build_index(fh_full, full.heightfield)
    t3 = time.perf_counter()
    _emit("terrain_build_10x20_s", t3 - t0, "s", "heightfield_only_s", t1 - t0)
    del t2

    grid = generate(TerrainConfig())
    fh = build_footholds(grid)
    idx = build_index(fh, grid.heightfield)
    B = 4096
    cmd, gait, cfg, xy, yaw = _random_states(idx, grid, B, gen)

    # Projection vs a shapely per-point loop (nearest point over the same cell's candidates
    # would favour us less than scanning all polygons, so the baseline uses an STRtree).
    polys = fh.shapely_polygons()
    tree = shapely.STRtree(polys)
    pts_np = xy.double().numpy()

    def shapely_loop():
        out = np.empty((len(pts_np), 2))
        for i, (px, py) in enumerate(pts_np):
            p = shapely.Point(px, py)
            j = tree.nearest(p)
            q = shapely.ops.nearest_points(polys[j], p)[0]
            out[i] = (q.x, q.y)
        return out

    base_ms = _median_ms(shapely_loop, reps=3, warmup=1)
    ccfg = ConsistencyConfig()

    def flat_step():
        return flat_reference(cmd, gait, cfg)

    def consistent_step():
        return make_consistent(flat_reference(cmd, gait, cfg), idx, cfg.T, ccfg)[0]

    # On a shared 2-core machine OpenMP with 2 threads can be far slower than 1 thread (other
    # jobs hold the cores), so the single-thread figures are reported as well.
    for suffix, threads in (("", torch.get_num_threads()), ("_1thread", 1)):
        torch.set_num_threads(threads)
        ours_ms = _median_ms(lambda: idx.project(xy, yaw), reps=30)
        _emit("projection_B4096" + suffix, ours_ms, "ms", "shapely_strtree_loop", base_ms)
        flat_ms = _median_ms(flat_step, reps=30)
        cons_ms = _median_ms(consistent_step, reps=30)
        _emit(
            "reference_consistent_B4096" + suffix,
            cons_ms,
            "ms",
            "reference_flat_B4096" + suffix,
            flat_ms,
        )
    torch.set_num_threads(int(os.environ.get("BENCH_THREADS", 2)))
    # The G1's foot (docs/terrain.md): a second projection for the look-ahead and two more
    # hull paths (toe, heel), against the paper's sole point in the same run.
    foot = foot_consistency()

    def foot_step():
        return make_consistent(flat_reference(cmd, gait, cfg), idx, cfg.T, foot)[0]

    sole_ms = _median_ms(consistent_step, reps=30)
    _emit("reference_consistent_foot_B4096", _median_ms(foot_step, reps=30), "ms",
          "reference_consistent_B4096 (sole point)", sole_ms)  # fmt: skip
    project = compiled(idx.project, device="cpu", batch=B)
    _emit("projection_B4096_compiled", _median_ms(lambda: project(xy, yaw), reps=30), "ms",
          "shapely_strtree_loop", base_ms)  # fmt: skip
    # The same step through torch.compile (one fused graph; how the training env runs it),
    # against the eager step of the same run; at 4096 and at the env's 64 envs.
    for b in (4096, 64):
        c, g, _, _, _ = _random_states(idx, grid, b, gen)

        def eager(c=c, g=g):
            return make_consistent(flat_reference(c, g, cfg), idx, cfg.T, ccfg)[0]

        fast = compiled(eager, device="cpu", batch=b)
        eager_ms = _median_ms(eager, reps=30)
        _emit(f"reference_consistent_B{b}_compiled", _median_ms(fast, reps=30), "ms",
              f"reference_consistent_B{b} eager", eager_ms)  # fmt: skip


if __name__ == "__main__":
    main()
