"""OSQP SQP against CasADi + IPOPT on random scenes: per re-plan time and cost ratios.

Used by ``benchmarks/bench_mpc.py`` and ``notebooks/04_navigation_mpc.ipynb`` (one
implementation, so the notebook and the benchmark report the same numbers). Each scene runs
the closed loop driven by the OSQP planner; at every re-plan, from the same measured state:

* a *warm* IPOPT planner (its own warm-start chain, shifted primal and dual values) solves
  as the timing baseline (:func:`planners.simulation.run_closed_loop`'s ``shadow``);
* a *fresh* IPOPT planner (reset before every solve: a cold start from the go-to-goal guess)
  solves as the accuracy reference: the cost of a converged NLP solve that does not inherit
  the OSQP chain's history.

The cost ratio ``cost_osqp / cost_fresh`` is only an accuracy figure when both plans pass
every obstacle on the same side; a plan that goes round an ellipse the other way is a
different local optimum, counted separately (:func:`same_side`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .course import Course
from .mpc import GO_STATUSES, NavMPC
from .obstacles import Ellipse
from .simulation import SimConfig, SimResult, run_closed_loop

__all__ = ["ReplanRecord", "compare_scene", "same_side", "summarize", "swept_angles"]


def swept_angles(path: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Signed angle the path sweeps around each centre (positive: counter-clockwise).

    Args:
        path: Path points. Shape: ``(T, 2)``.
        centers: Ellipse centres. Shape: ``(E, 2)``.

    Returns:
        The swept angle per centre [rad]. Shape: ``(E,)``.
    """
    d = path[:, None, :] - centers[None]  # (T, E, 2)
    ang = np.arctan2(d[..., 1], d[..., 0])
    step = np.diff(ang, axis=0)
    return np.sum((step + np.pi) % (2.0 * np.pi) - np.pi, axis=0)


def same_side(path_a: np.ndarray, path_b: np.ndarray, centers: np.ndarray) -> bool:
    """Whether two paths from the same start pass every centre on the same side.

    Passing a centre on opposite sides makes the swept angles differ by about ``2 pi``; a
    path that stops short of an obstacle differs from one that passes it by about ``pi``,
    so the threshold ``pi`` only separates opposite sides. Shapes: ``(T, 2), (T, 2), (E, 2)``.
    """
    if centers.shape[0] == 0:
        return True
    diff = swept_angles(path_a, centers) - swept_angles(path_b, centers)
    return bool(np.all(np.abs(diff) < np.pi))


@dataclass(frozen=True)
class ReplanRecord:
    """One re-plan of the OSQP-driven loop and the two IPOPT solves from the same state."""

    scene: int
    """Scene index."""
    warm: bool
    """The OSQP solve warm started from its previous plan (False for the first solve)."""
    t_osqp_s: float
    """Wall time of the OSQP planner's whole ``NavMPC.solve`` [s]."""
    t_ipopt_warm_s: float
    """Wall time of the warm IPOPT planner's whole ``NavMPC.solve`` [s]."""
    cost_osqp: float
    """Cost of the OSQP plan."""
    cost_ipopt_fresh: float
    """Cost of the fresh (cold-started) IPOPT plan from the same state."""
    status_osqp: str
    """Status of the OSQP plan."""
    status_ipopt_fresh: str
    """Status of the fresh IPOPT plan."""
    same_side: bool
    """Both plans pass every ellipse on the same side (:func:`same_side`)."""
    both_go: bool
    """Both plans have a go status (a cost comparison is meaningful)."""


def compare_scene(
    index: int,
    course: Course,
    osqp_mpc: NavMPC,
    ipopt_warm: NavMPC,
    ipopt_fresh: NavMPC,
    sim: SimConfig,
) -> tuple[list[ReplanRecord], SimResult]:
    """Run one scene driven by ``osqp_mpc`` with both IPOPT planners as shadows.

    The planners are re-targeted to the scene's obstacles and reset first (IPOPT keeps its
    CasADi functions when the slot count is unchanged, so a scene costs no rebuild).

    Args:
        index: Scene index stored in the records.
        course: The scene.
        osqp_mpc, ipopt_warm, ipopt_fresh: The three planners (same problem settings).
        sim: Closed-loop settings.

    Returns:
        One record per re-plan and the OSQP-driven run.
    """
    obs = list(course.obstacles)
    for mpc in (osqp_mpc, ipopt_warm, ipopt_fresh):
        mpc.set_obstacles(obs)
        mpc.reset()
    res = run_closed_loop(osqp_mpc, course, sim=sim, shadow=ipopt_warm)
    centers = np.array([ob.center for ob in obs if isinstance(ob, Ellipse)]).reshape(-1, 2)
    records = []
    for j, (z, goal, warm_plan, ours) in enumerate(ipopt_warm.log):
        ipopt_fresh.reset()
        ref = ipopt_fresh.solve(z, goal)
        both = ours.status in GO_STATUSES and ref.status in GO_STATUSES
        records.append(
            ReplanRecord(
                scene=index,
                warm=j > 0,
                t_osqp_s=ours.solve_time_s,
                t_ipopt_warm_s=warm_plan.solve_time_s,
                cost_osqp=ours.cost,
                cost_ipopt_fresh=ref.cost,
                status_osqp=ours.status,
                status_ipopt_fresh=ref.status,
                same_side=same_side(ours.z[:, :2], ref.z[:, :2], centers),
                both_go=both,
            )
        )
    return records, res


def summarize(records: list[ReplanRecord]) -> dict[str, float]:
    """Medians and p95s over the warm re-plans (the first solve of a run is cold for all).

    Returns:
        ``speedup_median`` / ``speedup_p5`` (per re-plan ``t_ipopt_warm / t_osqp``; p5 is the
        slow tail of the speedup), ``t_osqp_ms_median`` / ``_p95``, ``t_ipopt_ms_median`` /
        ``_p95``, ``cost_ratio_median`` / ``_p95`` over same-side plans with go statuses,
        ``within_1pct`` (fraction of those <= 1.01), ``other_side_fraction`` (go pairs that
        pass an ellipse on opposite sides), ``other_side_cost_ratio_median``, and the counts
        ``replans`` and ``compared``.
    """
    warm = [r for r in records if r.warm]
    t_o = np.array([r.t_osqp_s for r in warm]) * 1e3
    t_i = np.array([r.t_ipopt_warm_s for r in warm]) * 1e3
    go = [r for r in warm if r.both_go]
    same = np.array([r.cost_osqp / r.cost_ipopt_fresh for r in go if r.same_side])
    other = np.array([r.cost_osqp / r.cost_ipopt_fresh for r in go if not r.same_side])
    speed = t_i / t_o

    def pct(a: np.ndarray, q: float) -> float:
        return float(np.percentile(a, q)) if a.size else float("nan")

    return {
        "replans": len(warm),
        "compared": int(same.size),
        "speedup_median": pct(speed, 50),
        "speedup_p5": pct(speed, 5),
        "t_osqp_ms_median": pct(t_o, 50),
        "t_osqp_ms_p95": pct(t_o, 95),
        "t_ipopt_ms_median": pct(t_i, 50),
        "t_ipopt_ms_p95": pct(t_i, 95),
        "cost_ratio_median": pct(same, 50),
        "cost_ratio_p95": pct(same, 95),
        "within_1pct": float(np.mean(same <= 1.01)) if same.size else float("nan"),
        "other_side_fraction": other.size / max(len(go), 1),
        "other_side_cost_ratio_median": pct(other, 50),
    }
