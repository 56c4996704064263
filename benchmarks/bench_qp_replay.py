"""The SQP's QP step: record closed-loop QPs, replay them through every QP back end.

Records the QPs the navigation SQP (``solver="osqp"``, its default back end) solves in closed
loops (plant with lag and noise, 10 Hz tracker, re-plans every 0.8 s): random scenes, the
default course (goal changes at its waypoints), scenes with an obstacle dead ahead of the
start and scenes with two ellipses leaving a narrow gap (near-conflicting barrier rows). Then
every back end of ``planners.qp_backends`` solves the same QPs in the same order from the
same warm starts (``planners.qp_record.replay``): our active set with its OSQP fallback (the
baseline), warm OSQP alone, DAQP and ProxQP (dense, on the condensed QP).

Per back end: wall time per QP including the Python marshalling (median, p99, max), per
re-plan (the sum of its QPs: median, p95, p99), iterations, failures and reduced-accuracy
results, KKT residuals, and agreement of the inputs with DAQP's (exact) solution: for the
back end's exact solutions and for its approximate ones apart. ``speedup`` > 1: the back end
is faster than ours.

Run: ``.venv/bin/python benchmarks/bench_qp_replay.py [--scenes 30] [--table]``
(~1-2 min on 2 cores; ``--table`` prints the markdown table of docs/planners.md).
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import emit as _emit_json  # noqa: E402

from planners import Ellipse, HalfPlane, NavMPC, OsqpSqpSettings  # noqa: E402
from planners.course import Course, default_course, random_scene  # noqa: E402
from planners.qp_backends import QP_BACKENDS  # noqa: E402
from planners.qp_record import QPRecording, replay  # noqa: E402
from planners.simulation import SimConfig, run_closed_loop  # noqa: E402

DEVICE = f"cpu ({platform.machine()}, 2 cores)"
MAX_OBS = 8
BASE = "active_set"


def _scene(obstacles, start, goal, radius=0.3) -> Course:
    raw = tuple(obstacles)
    return Course(raw, tuple(o.inflate(radius) for o in raw), np.asarray(start, float),
                  np.asarray(goal, float)[None], radius)  # fmt: skip


def hard_scenes(rng: np.random.Generator, count: int) -> list[Course]:
    """Obstacles dead ahead of the start, and narrow gaps between two ellipses."""
    out = []
    for i in range(count):
        wall = HalfPlane((0.0, -1.0), -rng.uniform(3.0, 4.0))
        if i % 2 == 0:  # dead ahead: an ellipse on the straight line, just in front
            ell = [Ellipse((rng.uniform(1.6, 2.5), rng.uniform(-0.1, 0.1)),
                           tuple(rng.uniform(0.5, 1.0, 2)), rng.uniform(0, np.pi))]  # fmt: skip
        else:  # a gap barely wider than the robot: both barriers active at once
            gap = rng.uniform(0.7, 1.0)
            ell = [Ellipse((3.0, side * (0.6 + gap / 2)), (0.8, 0.6), 0.0) for side in (-1, 1)]
        goal = (rng.uniform(6.0, 8.0), rng.uniform(-0.5, 0.5), rng.uniform(-1, 1))
        out.append(_scene([wall, *ell], (0.0, 0.0, rng.uniform(-0.5, 0.5)), goal))
    return out


def record(scenes: int, scene_time: float) -> QPRecording:
    rec = QPRecording()
    courses = [random_scene(np.random.default_rng(1000 + s)) for s in range(scenes)]
    courses += hard_scenes(np.random.default_rng(7), max(scenes // 3, 2))
    runs = [(c, scene_time) for c in courses] + [(default_course(), 120.0)]
    for i, (course, t) in enumerate(runs):
        mpc = NavMPC(list(course.obstacles), max_obstacles=MAX_OBS, sqp=OsqpSqpSettings())
        rec.attach(mpc)
        run_closed_loop(mpc, course, sim=SimConfig(max_time_s=t, seed=i, keep_plans_every=0))
    return rec


def _pct(a, q) -> float:
    return float(np.percentile(a, q)) if len(a) else float("nan")


def summarize(rec: QPRecording, rows, ref_rows) -> dict:
    """Timing, outcomes and agreement of one back end's replay; ``ref_rows`` is DAQP's
    (exact where it solves: KKT residuals ~1e-12)."""
    t = np.array([r.seconds for r in rows]) * 1e3
    per_replan: dict[int, float] = {}
    for r, k in zip(rows, rec.replan, strict=True):
        per_replan[k] = per_replan.get(k, 0.0) + r.seconds * 1e3
    rp = np.array(list(per_replan.values()))
    ok = [r for r in rows if r.status in ("solved", "inaccurate")]
    pb = next(iter(rec.problems.values()))  # one horizon: the same state and input layout
    v = slice(pb.n_z, pb.n_z + pb.n_v)
    pairs = [(r, b) for r, b in zip(rows, ref_rows, strict=True) if b.status == "solved"]
    exact = [float(np.abs(r.x[v] - b.x[v]).max()) for r, b in pairs if r.exact]
    approx = [float(np.abs(r.x[v] - b.x[v]).max()) for r, b in pairs
              if r.status in ("solved", "inaccurate") and not r.exact]  # fmt: skip
    return {
        "qps": len(rows),
        "replans": len(rp),
        "median_ms": _pct(t, 50), "p99_ms": _pct(t, 99), "max_ms": float(t.max()),
        "replan_median_ms": _pct(rp, 50), "replan_p95_ms": _pct(rp, 95),
        "replan_p99_ms": _pct(rp, 99),
        "iterations_median": _pct([r.iterations for r in rows], 50),
        # Failed where DAQP solved it; infeasible: the slack-free QPs the SQP then makes elastic.
        "failed": sum(r.status in ("failed", "infeasible") for r, _ in pairs),
        "infeasible": sum(r.status == "infeasible" for r in rows),
        "inaccurate": sum(r.status == "inaccurate" for r in rows),
        "exact": len(exact),
        "by_active_set": sum(r.detail == "active_set" for r in rows),
        "primal_p99": _pct([r.primal for r in ok], 99),
        "dual_p99": _pct([r.dual for r in ok], 99),
        "v_diff_exact_max": max(exact, default=float("nan")),
        "v_diff_approx_p99": _pct(approx, 99),
    }  # fmt: skip


def table(stats: dict[str, dict]) -> str:
    cols = ("median_ms", "p99_ms", "max_ms", "replan_median_ms", "replan_p95_ms",
            "replan_p99_ms", "iterations_median", "failed", "infeasible", "inaccurate", "exact",
            "by_active_set", "primal_p99", "dual_p99", "v_diff_exact_max",
            "v_diff_approx_p99")  # fmt: skip
    head = "| back end | " + " | ".join(cols) + " |"
    lines = [head, "|" + " --- |" * (len(cols) + 1)]
    for name, s in stats.items():
        cells = [f"{s[c]:.3g}" if isinstance(s[c], float) else str(s[c]) for c in cols]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=30, help="random scenes (seeds 1000..)")
    ap.add_argument("--scene-time", type=float, default=15.0, help="closed-loop seconds each")
    ap.add_argument("--backends", nargs="*", default=list(QP_BACKENDS))
    ap.add_argument("--table", action="store_true", help="print the markdown table too")
    args = ap.parse_args()
    t_start = time.perf_counter()
    rec = record(args.scenes, args.scene_time)
    print(f"# recorded {len(rec)} QPs in {time.perf_counter() - t_start:.1f} s", file=sys.stderr)
    settings = OsqpSqpSettings()
    for name in args.backends:  # warm-up: numba compilation, imports, first setups
        replay(_head(rec, 20), name, settings)
    rows = {}
    for name in args.backends:
        t0 = time.perf_counter()
        rows[name] = replay(rec, name, settings)
        print(f"# {name}: {len(rec)} QPs replayed in {time.perf_counter() - t0:.1f} s",
              file=sys.stderr)  # fmt: skip
    ref = rows["daqp"] if "daqp" in rows else replay(rec, "daqp", settings)
    stats = {name: summarize(rec, r, ref) for name, r in rows.items()}
    b = stats.get(BASE)
    for name, s in stats.items():
        extra = {k: (round(v, 6) if isinstance(v, float) else v) for k, v in s.items()}
        for key in ("median_ms", "p99_ms", "replan_p95_ms"):
            base = b[key] if b else None
            _emit_json(f"qp_replay_{name}_{key}", round(s[key], 4), "ms", BASE,
                       None if base is None else round(base, 4),
                       None if base is None else round(base / s[key], 3), DEVICE,
                       **(extra if key == "median_ms" else {}))  # fmt: skip
    _emit_json("qp_replay_wall_time", round(time.perf_counter() - t_start, 1), "s", "", None,
               None, DEVICE, qps=len(rec), replans=len(set(rec.replan)))  # fmt: skip
    if args.table:
        print(table(stats))


def _head(rec: QPRecording, n: int) -> QPRecording:
    return QPRecording(rec.qps[:n], rec.replan[:n], rec.stream[:n], rec.live[:n], rec.problems)


if __name__ == "__main__":
    main()
