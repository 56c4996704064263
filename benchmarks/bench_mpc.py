"""Navigation MPC: OSQP-SQP vs the paper's CasADi + IPOPT (warm-started), same loops.

Each scene runs the closed loop (plant with velocity lag and noise, 10 Hz tracker, re-plan
every 0.8 s) driven by the OSQP planner; at every re-plan the IPOPT planner (its own warm
start chain, primal and dual) solves from the same state as a shadow. Per-solve wall times of
both, plan-cost ratios at the same states and executed barrier violations are reported. A
second loop per scene is driven by IPOPT to count its executed violations too.

No torch here (the planners are numpy/scipy/osqp/casadi), so no torch thread setting; numpy's
BLAS is not on the hot path (the matrices are tiny).

Run: ``.venv/bin/python benchmarks/bench_mpc.py``
"""

from __future__ import annotations

import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import emit as _emit_json  # noqa: E402

from planners import NavMPC  # noqa: E402
from planners.course import default_course, random_scene  # noqa: E402
from planners.simulation import SimConfig, run_closed_loop  # noqa: E402

DEVICE = f"cpu ({platform.machine()}, 2 cores)"
MAX_OBS = 8


def _line(name, value, unit, baseline, baseline_value, speedup):
    _emit_json(name, value, unit, baseline, baseline_value, speedup, DEVICE)


def main() -> None:
    t_start = time.perf_counter()
    scenes = [("course", default_course(), 200.0)]
    scenes += [(f"rand{s}", random_scene(np.random.default_rng(1000 + s)), 40.0) for s in range(4)]
    t_osqp, t_ipopt, ratios = [], [], []
    viol_osqp = viol_ipopt = 0
    min_h_osqp, min_h_ipopt = np.inf, np.inf
    reached = []
    for _, sc, tmax in scenes:
        obs = list(sc.obstacles)
        osqp_mpc = NavMPC(obs, max_obstacles=MAX_OBS)
        ipopt_mpc = NavMPC(obs, max_obstacles=MAX_OBS, solver="ipopt")
        # warm-up (imports, CasADi code generation, OSQP setup) outside the timed loop
        osqp_mpc.solve(sc.start, sc.waypoints[0])
        ipopt_mpc.solve(sc.start, sc.waypoints[0])
        osqp_mpc.reset()
        ipopt_mpc.reset()
        sim = SimConfig(max_time_s=tmax, seed=0, keep_plans_every=0)
        res = run_closed_loop(osqp_mpc, sc, sim=sim, shadow=ipopt_mpc)
        # the first solve of a run is a cold start for both; the claim is about warm solves
        t_osqp += list(res.solve_times_s[1:])
        t_ipopt += [p.solve_time_s for _, _, p, _ in ipopt_mpc.log[1:]]
        ratios += [ours.cost / ref.cost for _, _, ref, ours in ipopt_mpc.log[1:]]
        h_o = min(float(np.min(ob.h(res.z[:, :2]))) for ob in obs)
        viol_osqp += int(sum(np.sum(ob.h(res.z[:, :2]) < 0) for ob in obs))
        min_h_osqp = min(min_h_osqp, h_o)
        reached.append(res.reached_goal)
        ipopt_only = NavMPC(obs, max_obstacles=MAX_OBS, solver="ipopt")
        res_i = run_closed_loop(ipopt_only, sc, sim=sim)
        viol_ipopt += int(sum(np.sum(ob.h(res_i.z[:, :2]) < 0) for ob in obs))
        min_h_ipopt = min(min_h_ipopt, min(float(np.min(ob.h(res_i.z[:, :2]))) for ob in obs))
    t_osqp_ms, t_ipopt_ms = np.array(t_osqp) * 1e3, np.array(t_ipopt) * 1e3
    ratios = np.array(ratios)
    med_o, med_i = float(np.median(t_osqp_ms)), float(np.median(t_ipopt_ms))
    p95_o, p95_i = float(np.percentile(t_osqp_ms, 95)), float(np.percentile(t_ipopt_ms, 95))
    base = "ipopt_warm (CasADi 3.8 nlpsol + IPOPT, primal+dual warm start)"
    _line("mpc_osqp_vs_ipopt", round(med_o, 3), "ms", base, round(med_i, 3),
          round(med_i / med_o, 2))  # fmt: skip
    _line("mpc_osqp_vs_ipopt_p95", round(p95_o, 3), "ms", base, round(p95_i, 3),
          round(p95_i / p95_o, 2))  # fmt: skip
    _line("mpc_cost_ratio_median", round(float(np.median(ratios)), 5), "osqp_cost/ipopt_cost",
          "ipopt_warm", 1.0, round(1.0 / float(np.median(ratios)), 5))  # fmt: skip
    _line("mpc_cost_ratio_p95", round(float(np.percentile(ratios, 95)), 5), "osqp_cost/ipopt_cost",
          "ipopt_warm", 1.0, round(1.0 / float(np.percentile(ratios, 95)), 5))  # fmt: skip
    within = float(np.mean(ratios <= 1.01))
    _line("mpc_cost_within_1pct_fraction", round(within, 4), "fraction", "ipopt_warm", 1.0, None)
    _line("mpc_executed_violations", viol_osqp, "plant samples with h<0", "ipopt_warm_driven_loop",
          viol_ipopt, None)  # fmt: skip
    _line("mpc_executed_min_h", round(min_h_osqp, 4), "barrier h", "ipopt_warm_driven_loop",
          round(min_h_ipopt, 4), None)  # fmt: skip
    _line("mpc_solves", len(t_osqp), "warm solves per solver", "scenes", len(scenes), None)
    _line("mpc_goals_reached", int(sum(reached)), "scenes", "scenes", len(scenes), None)
    _line("mpc_bench_wall_time", round(time.perf_counter() - t_start, 1), "s", "", None, None)


if __name__ == "__main__":
    main()
