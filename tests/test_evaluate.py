"""Table III evaluation: a briefly trained checkpoint is evaluated per terrain."""

from __future__ import annotations

import math

import pytest

from training.evaluate import TABLE_TERRAINS, brief_train, evaluate_checkpoint, latest_checkpoint


def test_latest_checkpoint_of_an_empty_folder_is_none(tmp_path):
    assert latest_checkpoint(tmp_path) is None


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    run = tmp_path_factory.mktemp("run")
    path = brief_train("ours", run, iterations=1, num_envs=3, small_nets=True)
    assert latest_checkpoint(run) == path
    return path


@pytest.mark.parametrize("terrain", ["flat", "stairs"])
def test_evaluate_checkpoint_reports_finite_errors(tiny_checkpoint, terrain):
    res = evaluate_checkpoint(tiny_checkpoint, terrain, num_envs=2, steps=20, num_levels=2)
    assert res.variant == "ours" and res.terrain == terrain
    assert math.isfinite(res.foot_error_m) and res.foot_error_m > 0
    assert math.isfinite(res.com_error_m) and res.com_error_m > 0
    # (32, 32) MLP on 98 + 780 inputs with 29 outputs: 878*32+32 + 32*32+32 + 32*29+29 (+ std)
    assert res.actor_parameters >= 878 * 32 + 32 + 32 * 32 + 32 + 32 * 29 + 29


def test_table_terrains_are_the_paper_columns():
    assert list(TABLE_TERRAINS) == ["flat", "slopes", "stairs"]
