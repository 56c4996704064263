"""Table III's aggregation and verdict on synthetic terrain results (the arithmetic in the
comments); the evaluation itself is tested in tests/test_sim2sim_terrain.py."""

from __future__ import annotations

import json
import math

import pytest

from torchref.deploy import table3
from torchref.deploy.terrain_eval import TerrainResult
from torchref.exceptions import ConfigError


def _result(name: str, foot: float, com: float, falls: int = 0, success: float = 1.0,
            edges: float = 0.0, episodes: int = 4) -> TerrainResult:  # fmt: skip
    return TerrainResult(terrain=name, episodes=episodes, falls=falls, fall_rate=falls / episodes,
                         success_rate=success, foot_err_m=foot, com_err_m=com,
                         foot_err_consistent_m=foot + 0.01, com_err_consistent_m=com + 0.01,
                         edge_contacts_per_step=edges, mean_time_to_goal_s=10.0,
                         commands_mps=(0.3, 0.6), wall_s=1.0)  # fmt: skip


def _method(stairs_foot: float, stairs_com: float) -> list[TerrainResult]:
    rs = [_result("flat", 0.04, 0.02), _result("slope_up_15", 0.05, 0.03),
          _result("slope_down_15", 0.05, 0.03)]  # fmt: skip
    rs += [_result(n, stairs_foot, stairs_com) for n in table3.COLUMNS["stairs"]]
    return rs


def test_a_cell_is_the_mean_of_its_case_means_without_all_fallen_cases():
    c = table3.cell([
        _result("a", 0.10, 0.05, falls=1, success=0.5, edges=0.2),
        _result("b", 0.20, 0.07, falls=0, success=1.0, edges=0.4),
        _result("c", math.nan, math.nan, falls=4, success=0.0, edges=0.6),  # all fell
    ])  # fmt: skip
    assert math.isclose(c.foot_err_m, 0.15) and math.isclose(c.com_err_m, 0.06)  # (0.1+0.2)/2
    assert math.isclose(c.foot_err_consistent_m, 0.16)  # each case +0.01
    assert (c.falls, c.episodes) == (5, 12)
    assert math.isclose(c.success_rate, (0.5 * 4 + 1.0 * 4) / 12)
    assert math.isclose(c.edge_contacts_per_step, 0.4)  # (0.2 + 0.4 + 0.6) / 3


def test_the_verdict_follows_the_stairs_factor_and_the_flat_and_slopes_tolerance():
    unmod = _method(0.14, 0.08)
    good = table3.table({"unMod-Ref": unmod, "Ours": _method(0.07, 0.04)})  # 0.5x, 0.5x
    assert "reproduces the paper's claim" in table3.conclusion(good)
    assert "0.50x (foot) and 0.50x (CoM)" in table3.conclusion(good)
    weak = table3.table({"unMod-Ref": unmod, "Ours": _method(0.112, 0.064)})  # 0.8x
    assert "does not reproduce" in table3.conclusion(weak)
    assert "No comparison" in table3.conclusion({"Ours": good["Ours"]})
    md = table3.markdown(good)
    assert "| unMod-Ref (paper) | 0.037 | 0.055 | 0.142 | 0.020 | 0.027 | 0.083 |" in md
    assert "| Ours (measured) | 0.040 | 0.050 | 0.070 |" in md


def test_a_method_without_a_column_case_is_refused():
    with pytest.raises(ConfigError, match="no results on"):
        table3.table({"Ours": _method(0.07, 0.04)[:-1]})


def test_saved_evaluations_tabulate_as_the_results_they_came_from(tmp_path):
    """A ``torchref-eval --terrain --out`` JSON (NaN written as null) loads back to the same
    results, so the table can be built from saved evaluations without re-running them."""
    rs = _method(0.07, 0.04) + [_result("rough", math.nan, math.nan, falls=4, success=0.0)]
    path = tmp_path / "eval.json"
    path.write_text(json.dumps({"policy": "p.onnx", "results": [r.to_dict() for r in rs]}))
    back = table3.load_results(path)
    assert back[:-1] == rs[:-1] and math.isnan(back[-1].foot_err_m)
    assert back[-1].commands_mps == (0.3, 0.6)
    assert table3.table({"Ours": back}) == table3.table({"Ours": rs})
    path.write_text(json.dumps({"results": [{"terrain": "flat"}]}))
    with pytest.raises(ConfigError, match="needs"):
        table3.load_results(path)
    with pytest.raises(ConfigError, match="not a torchref-eval"):
        table3.load_results(tmp_path / "missing.json")
