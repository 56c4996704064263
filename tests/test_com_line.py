"""The CoM height line (c) of the terrain-consistent reference: the paper's phase line and the
reachable default (torchref.consistency.com_line)."""

from __future__ import annotations

import pytest
import torch

from torchref.consistency import ConsistencyConfig, com_line
from torchref.exceptions import ConfigError

T = 0.4
PHASE = ConsistencyConfig(com_line="phase")
REACH = ConsistencyConfig(max_com_rise_m=0.05)


def _line(z_st, z_target, z_lift, s, ccfg):
    t = lambda v: torch.tensor([float(v)])  # noqa: E731
    z, rate = com_line(t(z_st), t(z_target), t(z_lift), t(s), T, ccfg)
    return float(z), float(rate)


@pytest.mark.parametrize("s", [0.0, 0.3, 0.99])
def test_small_rises_are_the_paper_line(s):
    # Flat ground, a slope of 0.04 m per step up (below max_com_rise_m) and any descent.
    for heights in ((0.0, 0.0, 0.0), (0.04, 0.08, 0.0), (0.15, 0.0, 0.30)):
        st, target, lift = heights
        assert _line(st, target, lift, s, REACH) == pytest.approx(_line(st, target, lift, s, PHASE))


def test_stairs_up_lifts_on_the_upper_foot():
    # Stance on the first tread (0.15), lift-off on the ground, target on the second (0.30):
    # start g(0, 0.15) = min(0.15, 0 + 0.05) = 0.05, end g(0.15, 0.30) = min(0.30, 0.20) = 0.20.
    z, rate = _line(0.15, 0.30, 0.0, 0.5, REACH)
    assert z == pytest.approx(0.125) and rate == pytest.approx(0.15 / T)
    # The paper's line is 0.225 there: 0.075 above the stance sole plus the nominal height.
    assert _line(0.15, 0.30, 0.0, 0.5, PHASE)[0] == pytest.approx(0.225)
    # The first step of a flight (stance and lift-off on the ground): 0 -> min(0.15, 0.05).
    assert _line(0.0, 0.15, 0.0, 1.0, REACH)[0] == pytest.approx(0.05)


def test_never_more_than_m_above_the_stance_sole_and_continuous():
    heights = [0.0, 0.0, 0.15, 0.30, 0.45, 0.30, 0.15, 0.15, 0.0, 0.2, 0.0]  # up, down, a bump
    prev_end = None
    for k in range(1, len(heights) - 1):
        lift, st, target = heights[k - 1], heights[k], heights[k + 1]
        if prev_end is not None:  # each step starts where the last one ended
            assert _line(st, target, lift, 0.0, REACH)[0] == pytest.approx(prev_end)
        for s in torch.linspace(0, 1, 11).tolist():
            assert _line(st, target, lift, s, REACH)[0] <= st + 0.05 + 1e-7
        prev_end = _line(st, target, lift, 1.0, REACH)[0]


def test_bad_settings_are_refused():
    with pytest.raises(ConfigError):
        ConsistencyConfig(com_line="linear")
    with pytest.raises(ConfigError):
        ConsistencyConfig(max_com_rise_m=-0.1)
