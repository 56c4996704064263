"""The toe-stub term on a synthetic 0.1 m riser: golden values with their arithmetic."""

from __future__ import annotations

import torch

from torchref.terrain.heightfield import HeightField
from training import reward_terms
from training.config import RewardConfig
from training.rewards import toe_stub

TOE, HEEL, TOL, DEPTH = 0.13, 0.05, 0.01, 0.05


def _riser() -> HeightField:
    # 5 cm cells over x in [0, 2] m: 0 before x = 1.0, 0.1 m from x = 1.0 on.
    heights = torch.zeros(5, 41)
    heights[:, 20:] = 0.1
    return HeightField(heights, torch.zeros(2), 0.05)


def _stub(hf, left_xyz, right_xyz) -> float:
    soles = torch.tensor([[left_xyz, right_xyz]])
    quats = torch.tensor([[[1.0, 0.0, 0.0, 0.0]] * 2])  # both soles facing +x
    return float(toe_stub(hf, soles, quats, TOE, HEEL, TOL, DEPTH)[0])


def test_a_toe_against_the_riser_is_penalised_and_a_foot_on_a_tread_is_not():
    hf = _riser()
    back = (0.5, -0.1, 0.0)  # the other foot well before the riser: 0
    # Toe at x = 0.9 + 0.13 = 1.03 under the 0.1 m tread: (0.1 - 0 - 0.01) / 0.05 = 1.8 -> 1;
    # heel at 0.85 on the lower tread: (0 - 0 - 0.01) < 0 -> 0.
    assert _stub(hf, (0.9, 0.1, 0.0), back) == 1.0
    # The same foot lifted 0.07 m: (0.1 - 0.07 - 0.01) / 0.05 = 0.4.
    assert abs(_stub(hf, (0.9, 0.1, 0.07), back) - 0.4) < 1e-5
    # A foot flat on the upper tread (heel at 1.15, toe at 1.33, both at 0.1): 0.
    assert _stub(hf, (1.2, 0.1, 0.1), back) == 0.0
    # Walking on a plane (no height field) never stubs.
    assert _stub(None, (0.9, 0.1, 0.0), back) == 0.0


def test_the_term_joins_the_reward_only_when_weighted():
    rc = RewardConfig()
    assert "toe_stub" not in [t.name for t in reward_terms.active_terms(rc)]
    rc.toe_stub = -1.0
    assert "toe_stub" in [t.name for t in reward_terms.active_terms(rc)]
