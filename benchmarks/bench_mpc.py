"""Navigation MPC: OSQP SQP vs the paper's CasADi + IPOPT on random scenes, per re-plan.

Each random scene (``planners.course.random_scene``) runs the closed loop (plant with
velocity lag and noise, 10 Hz tracker, re-plan every 0.8 s) driven by the OSQP planner in its
default mode. At every re-plan, from the same measured state (``planners.comparison``):

* warm IPOPT (its own warm-start chain, shifted primal and dual values, the tolerances of
  ``IpoptSettings``) solves as the *timing* baseline, interleaved with OSQP in the same run;
* a fresh IPOPT solve (reset before the solve) is the *accuracy* reference.

Reported: the per re-plan speedup ``t_ipopt_warm / t_osqp`` (median and p5, the slow tail),
both solvers' median and p95 times, the cost ratio ``cost_osqp / cost_ipopt_fresh`` (median
and p95) over plans that pass every ellipse on the same side, the fraction that do not
(different local optima, reported apart from accuracy), executed barrier violations of the
closed loops, and the fraction of ``max_iter`` statuses on the default course. Times are whole
``NavMPC.solve`` calls (safety check included) for both solvers; the first solve of each run
is cold for both and left out.

No torch here (the planners are numpy/scipy/osqp/casadi), so no torch thread setting; numpy's
BLAS is not on the hot path (the matrices are tiny).

Run: ``.venv/bin/python benchmarks/bench_mpc.py [--scenes 200] [--scene-time 15]
[--sqp max_iter=1 ...]`` (``--sqp``: OsqpSqpSettings fields of the OSQP planner)
(~3 min on 2 cores with the defaults).
"""

from __future__ import annotations

import argparse
import ast
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import emit as _emit_json  # noqa: E402

from planners import NavMPC, OsqpSqpSettings  # noqa: E402
from planners.comparison import compare_scene, summarize  # noqa: E402
from planners.course import default_course, random_scene  # noqa: E402
from planners.simulation import SimConfig, run_closed_loop  # noqa: E402

DEVICE = f"cpu ({platform.machine()}, 2 cores)"
MAX_OBS = 8
BASE = "ipopt_warm (CasADi 3.8 nlpsol + IPOPT, primal+dual warm start)"
FRESH = "ipopt_fresh (cold IPOPT solve from the same state)"


def _line(name, value, unit, baseline, baseline_value, speedup, **extra):
    _emit_json(name, value, unit, baseline, baseline_value, speedup, DEVICE, **extra)


# Where one OSQP re-plan's time goes: (label, owner, method). Nested calls are timed inside
# their parents; "other" columns are the parents' remainders.
_PROFILED = (
    ("sqp", "planners.osqp_sqp", "OsqpSqpSolver.solve"),
    ("osqp_setup", "osqp", "OSQP.setup"),
    ("osqp_update", "osqp", "OSQP.update"),
    ("osqp_solve", "osqp", "OSQP.solve"),
    ("osqp_warm_start", "osqp", "OSQP.warm_start"),
    ("active_set", "planners.active_set", "ActiveSetSolver.solve_unchecked"),
    ("daqp_fallback", "planners.qp_backends", "DaqpBackend.solve"),
    ("linearise", "planners.problem", "NavProblem.linearise"),
    ("hessian", "planners.problem", "NavProblem.hessian"),
    ("hessian", "planners.problem", "NavProblem.hessian_matvec"),
    ("line_search", "planners.problem", "NavProblem.line_search"),
    ("line_search", "planners.osqp_sqp", "OsqpSqpSolver.cost_and_violation"),  # start's merit
    ("safety", "planners.safety", "ObstacleSet.verify"),
    ("safety", "planners.safety", "ObstacleSet.start_floor"),
    ("safety", "planners.mpc", "NavMPC._crosses_deep"),
)


def profile(scenes: int, scene_time: float, sqp: OsqpSqpSettings) -> None:
    """Time the parts of every OSQP ``NavMPC.solve`` in closed loops on random scenes and
    emit the mean over the warm solves within 25 % of the median total (the typical solve)."""
    import functools
    import importlib
    from collections import defaultdict

    cur: dict[str, float] = defaultdict(float)
    for label, mod, attr in _PROFILED:
        owner = importlib.import_module(mod)
        parts = attr.split(".")
        for part in parts[:-1]:
            owner = getattr(owner, part)
        fn = getattr(owner, parts[-1])

        @functools.wraps(fn)
        def timed(*a, _fn=fn, _label=label, **k):
            t0 = time.perf_counter()
            try:
                return _fn(*a, **k)
            finally:
                cur[_label] += time.perf_counter() - t0

        setattr(owner, parts[-1], timed)
    rows, iters = [], []
    for s in range(scenes):
        sc = random_scene(np.random.default_rng(1000 + s))
        mpc = NavMPC(list(sc.obstacles), max_obstacles=MAX_OBS, sqp=sqp)
        solve = mpc.solve

        def timed_solve(*a, _solve=solve, **k):
            cur.clear()
            t0 = time.perf_counter()
            plan = _solve(*a, **k)
            cur["total"] = time.perf_counter() - t0
            rows.append(dict(cur))
            iters.append(plan.iterations)
            return plan

        mpc.solve = timed_solve
        run_closed_loop(mpc, sc, sim=SimConfig(max_time_s=scene_time, seed=s, keep_plans_every=0))
    total = np.array([r["total"] for r in rows])
    med = float(np.median(total))
    typical = [r for r in rows if abs(r["total"] - med) < 0.25 * med and "osqp_setup" not in r]
    keys = {k for r in rows for k in r}
    mean = {k: 1e3 * float(np.mean([r.get(k, 0.0) for r in typical])) for k in keys}
    inner = ("osqp_update", "osqp_solve", "osqp_warm_start", "active_set", "daqp_fallback",
             "linearise", "hessian", "line_search")  # fmt: skip
    mean["sqp_other"] = mean["sqp"] - sum(mean.get(k, 0.0) for k in inner)
    mean["navmpc_other"] = mean["total"] - mean["sqp"] - mean.get("safety", 0.0)
    its = float(np.median(iters))
    for key in ("total", *inner, "sqp_other", "safety", "navmpc_other"):
        _line(f"mpc_profile_{key}", round(mean.get(key, 0.0), 4), "ms per typical re-plan", "",
              None, None, solves=len(typical), sqp_iterations_median=its)  # fmt: skip
    setups = [1e3 * r["osqp_setup"] for r in rows if "osqp_setup" in r]
    if setups:  # only with an OSQP back end
        _line("mpc_profile_osqp_setup_cold", round(float(np.median(setups)), 4),
              "ms (first solve of a planner only)", "", None, None)  # fmt: skip
    fallback = [1e3 * r.get("daqp_fallback", 0.0) for r in rows]
    _line(
        "mpc_profile_daqp_fallback_share",
        round(float(np.mean([f > 0 for f in fallback])), 4),
        "fraction of re-plans with a DAQP fallback QP",
        "",
        None,
        None,
        mean_ms_when_used=round(float(np.mean([f for f in fallback if f > 0] or [0.0])), 4),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=200, help="random scenes (seeds 1000..)")
    ap.add_argument("--scene-time", type=float, default=15.0, help="closed-loop seconds each")
    ap.add_argument("--profile", action="store_true",
                    help="instead: where an OSQP re-plan's time goes (OSQP only)")  # fmt: skip
    ap.add_argument("--sqp", nargs="*", default=[], metavar="KEY=VALUE",
                    help="OsqpSqpSettings fields of the OSQP planner (max_iter=1 ...)")  # fmt: skip
    args = ap.parse_args()
    sqp = OsqpSqpSettings(
        **{k: ast.literal_eval(v) for k, v in (a.split("=", 1) for a in args.sqp)}
    )
    if args.profile:
        profile(min(args.scenes, 20), args.scene_time, sqp)
        return
    t_start = time.perf_counter()
    osqp_mpc = NavMPC([], max_obstacles=MAX_OBS, sqp=sqp)
    warm = NavMPC([], max_obstacles=MAX_OBS, solver="ipopt")
    fresh = NavMPC([], max_obstacles=MAX_OBS, solver="ipopt")
    # warm-up (imports, CasADi code generation, OSQP setup) outside the timed loops
    sc0 = random_scene(np.random.default_rng(999))
    for mpc in (osqp_mpc, warm, fresh):
        mpc.set_obstacles(list(sc0.obstacles))
        mpc.solve(sc0.start, sc0.waypoints[0])
    records, violations, reached = [], 0, 0
    for s in range(args.scenes):
        sc = random_scene(np.random.default_rng(1000 + s))
        sim = SimConfig(max_time_s=args.scene_time, seed=s, keep_plans_every=0)
        recs, res = compare_scene(s, sc, osqp_mpc, warm, fresh, sim)
        records += recs
        h_min = np.min([ob.h(res.z[:, :2]) for ob in sc.obstacles], axis=0)
        violations += int(np.sum(h_min < 0.0))
        reached += int(res.reached_goal)
    S = summarize(records)
    _line("mpc_osqp_vs_ipopt", round(S["t_osqp_ms_median"], 3), "ms", BASE,
          round(S["t_ipopt_ms_median"], 3),
          round(S["t_ipopt_ms_median"] / S["t_osqp_ms_median"], 2))  # fmt: skip
    _line("mpc_osqp_vs_ipopt_p95", round(S["t_osqp_ms_p95"], 3), "ms", BASE,
          round(S["t_ipopt_ms_p95"], 3),
          round(S["t_ipopt_ms_p95"] / S["t_osqp_ms_p95"], 2))  # fmt: skip
    _line("mpc_speedup_vs_ipopt", round(S["speedup_median"], 3),
          "x (median per re-plan t_ipopt_warm / t_osqp)", BASE, 1.0,
          round(S["speedup_median"], 3))  # fmt: skip
    _line("mpc_speedup_vs_ipopt_p5", round(S["speedup_p5"], 3),
          "x (5th percentile per re-plan)", BASE, 1.0, round(S["speedup_p5"], 3))  # fmt: skip
    _line("mpc_cost_ratio_median", round(S["cost_ratio_median"], 5),
          "osqp_cost/ipopt_fresh_cost (same side)", FRESH, 1.0,
          round(1.0 / S["cost_ratio_median"], 5))  # fmt: skip
    _line("mpc_cost_ratio_p95", round(S["cost_ratio_p95"], 5),
          "osqp_cost/ipopt_fresh_cost (same side)", FRESH, 1.0,
          round(1.0 / S["cost_ratio_p95"], 5))  # fmt: skip
    _line("mpc_cost_within_1pct_fraction", round(S["within_1pct"], 4), "fraction", FRESH, 1.0,
          None)  # fmt: skip
    _line("mpc_other_side_fraction", round(S["other_side_fraction"], 4),
          "fraction of go pairs passing an ellipse on opposite sides", FRESH, None, None,
          cost_ratio_median=round(S["other_side_cost_ratio_median"], 4))  # fmt: skip
    _line("mpc_executed_violations", violations, "plant samples with h<0 (OSQP-driven loops)",
          "", None, None)  # fmt: skip
    course = default_course()
    mpc = NavMPC(list(course.obstacles), max_obstacles=MAX_OBS, sqp=sqp)
    res = run_closed_loop(mpc, course, sim=SimConfig(max_time_s=200.0, seed=0, keep_plans_every=0))
    frac = float(np.mean([st == "max_iter" for st in res.statuses]))
    _line("mpc_course_max_iter_fraction", round(frac, 4), "fraction of re-plans", "", None, None,
          replans=len(res.statuses), reached_goal=bool(res.reached_goal),
          min_h=round(float(res.min_h), 4))  # fmt: skip
    _line("mpc_solves", S["replans"], "warm re-plans per solver", "scenes", args.scenes, None,
          compared=S["compared"], goals_reached=reached)  # fmt: skip
    _line("mpc_bench_wall_time", round(time.perf_counter() - t_start, 1), "s", "", None, None)


if __name__ == "__main__":
    main()
