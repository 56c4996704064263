"""The runner's flights in the training env (:mod:`training.flight_check`)."""

from __future__ import annotations

import json

import pytest

from torchref.exceptions import ConfigError
from training import flight_check

SHIPPED = "policies/g1_terrain_scan/model.pt"


def test_a_short_episode_on_the_platform_neither_falls_nor_succeeds(tmp_path):
    # 1 s at <= 0.6 m/s from within 0.5 m of the centre cannot reach the far platform 2.8 m
    # out (6 m tile: 6 / 2 - 0.2), and the shipped policy stands a second on its platform.
    out = tmp_path / "flights.json"
    results = flight_check.main([SHIPPED, "--cases", "stairs_down_0.10", "--size-m", "6",
                                 "--episodes", "2", "--episode-s", "1", "--no-dr",
                                 "--out", str(out)])  # fmt: skip
    (r,) = results
    assert (r.case, r.size_m, r.episodes) == ("stairs_down_0.10", 6.0, 2)
    assert (r.falls, r.success) == (0, 0.0)
    assert json.loads(out.read_text())[0]["falls"] == 0


def test_an_unknown_flight_is_refused_before_anything_loads():
    with pytest.raises(ConfigError, match="unknown flight"):
        flight_check.run_flight("no/such/checkpoint.pt", "stairs_sideways_0.10")


def test_the_shipped_policy_crosses_one_riser_down_to_the_far_platform():
    # Run 6 descends 0.10 m flights (26 of 32 in the runner); a 6 m tile has four risers from
    # its platform's edge 1.6 m out to the ring, the far platform 2.8 m out: <= 3.3 m from a
    # spawn within 0.5 m of the centre at >= 0.3 m/s takes <= 11 s. Deterministic, no DR.
    (r,) = flight_check.main([SHIPPED, "--cases", "stairs_down_0.10", "--size-m", "6",
                              "--episodes", "2", "--episode-s", "12", "--no-dr"])  # fmt: skip
    assert (r.falls, r.success) == (0, 1.0)
