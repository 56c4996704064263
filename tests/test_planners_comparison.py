"""planners.comparison: the same-side test, the summary statistics, and one compared scene."""

from __future__ import annotations

import numpy as np

from planners import NavMPC
from planners.comparison import ReplanRecord, compare_scene, same_side, summarize, swept_angles
from planners.course import random_scene
from planners.simulation import SimConfig

CENTER = np.zeros((1, 2))


def _line(y0, y1, num=50):
    return np.stack([np.linspace(-10.0, 10.0, num), np.linspace(y0, y1, num)], axis=1)


def test_swept_angle_of_a_straight_pass_is_golden():
    # From (-10, 1) to (10, 1) above the centre: clockwise, pi - 2 atan(1/10).
    expected = -(np.pi - 2.0 * np.arctan(0.1))
    np.testing.assert_allclose(swept_angles(_line(1.0, 1.0), CENTER), [expected], rtol=1e-12)
    np.testing.assert_allclose(swept_angles(_line(-1.0, -1.0), CENTER), [-expected], rtol=1e-12)


def test_same_side_separates_opposite_passes_only():
    above, above2, below = _line(1.0, 1.0), _line(2.0, 0.5), _line(-1.0, -1.0)
    assert same_side(above, above2, CENTER)
    assert not same_side(above, below, CENTER)
    # A path that stops before the obstacle is not "the other side" of one that passes.
    short = above[:20]
    assert same_side(np.vstack([short, short[-1:].repeat(30, 0)]), above, CENTER)
    assert same_side(above, below, np.zeros((0, 2)))  # no ellipses: nothing to disagree on


def _record(t_o, t_i, c_o, c_f, same=True, warm=True, go=True):
    return ReplanRecord(0, warm, t_o, t_i, c_o, c_f, "solved", "solved", same, go)


def test_summary_statistics_are_golden():
    recs = [_record(1e-3, 1e-2, 1.0, 1.0), _record(2e-3, 1e-2, 1.02, 1.0),
            _record(1e-3, 4e-3, 3.0, 1.0, same=False), _record(9.0, 1.0, 9.0, 1.0, warm=False),
            _record(1e-3, 1e-2, 5.0, 1.0, go=False)]  # fmt: skip
    S = summarize(recs)
    assert S["replans"] == 4 and S["compared"] == 2
    np.testing.assert_allclose(S["speedup_median"], 7.5)  # ratios 10, 5, 4, 10
    np.testing.assert_allclose(S["t_osqp_ms_median"], 1.0)
    np.testing.assert_allclose(S["cost_ratio_median"], 1.01)
    np.testing.assert_allclose(S["other_side_fraction"], 1.0 / 3.0)
    np.testing.assert_allclose(S["other_side_cost_ratio_median"], 3.0)
    np.testing.assert_allclose(S["within_1pct"], 0.5)


def test_a_compared_scene_matches_fresh_ipopt():
    sc = random_scene(np.random.default_rng(1000))
    mpcs = [NavMPC([], max_obstacles=8), NavMPC([], max_obstacles=8, solver="ipopt"),
            NavMPC([], max_obstacles=8, solver="ipopt")]  # fmt: skip
    recs, res = compare_scene(3, sc, *mpcs, SimConfig(max_time_s=3.0, seed=0, keep_plans_every=0))
    assert len(recs) == len(res.statuses) >= 3 and recs[0].scene == 3
    assert not recs[0].warm and all(r.warm for r in recs[1:])
    ratios = [r.cost_osqp / r.cost_ipopt_fresh for r in recs if r.same_side and r.both_go]
    # the bounds: median within 1 %, every plan within the p95 bound of 5 %
    assert ratios and np.median(ratios) < 1.01 and max(ratios) < 1.05 and min(ratios) > 0.99
