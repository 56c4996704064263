"""The climbing and descending rewards on a synthetic flight: golden values, and the sum over an
episode is the height climbed whatever the path (stepping up and back down earns nothing)."""

from __future__ import annotations

from types import SimpleNamespace

import torch

from torchref.gait import GaitState
from torchref.reference import ReferenceConfig
from torchref.terrain.heightfield import HeightField
from training import reward_terms

T, DT = 0.4, 0.02
TREADS_X = (0.5, 1.15, 1.5)
"""Sole x on the floor (0 m), the first tread (0.1 m) and the second (0.2 m)."""


def _flight() -> HeightField:
    # 5 cm cells over x in [0, 2] m: 0 before x = 1.0, 0.1 m on [1.0, 1.3), 0.2 m from 1.3 on.
    heights = torch.zeros(5, 41)
    heights[:, 20:26] = 0.1
    heights[:, 26:] = 0.2
    return HeightField(heights, torch.zeros(2), 0.05)


def _consts(hf: HeightField | None) -> SimpleNamespace:
    # Env 0 on a climbing tile (its platform the lowest level), env 1 on level ground.
    return SimpleNamespace(heightfield=hf, platform_side=torch.tensor([-1.0, 0.0]))


def _gait(stance_x: float) -> GaitState:
    """Both envs standing on the left foot at ``stance_x``, one control step before a switch."""
    return GaitState(
        phase_time=torch.full((2,), T - 0.5 * DT),
        stance_left=torch.ones(2, dtype=torch.bool),
        stance_pos_w=torch.tensor([[stance_x, 0.1, 0.0]] * 2),
        stance_yaw_w=torch.zeros(2),
        swing_start_pos_w=torch.tensor([[stance_x, -0.1, 0.0]] * 2),
        swing_start_yaw_w=torch.zeros(2),
    )


def _step(c, gait: GaitState, landing_x: float) -> tuple[GaitState, torch.Tensor]:
    """One switching step landing the swing foot at ``landing_x``; the term's value."""
    landing = torch.tensor([[landing_x, -0.1, 0.0]] * 2)
    new = gait.advance(DT, ReferenceConfig(T=T), landing, torch.zeros(2))
    switched = torch.ones(2, dtype=torch.bool)
    x = SimpleNamespace(c=c, gait=new, switched=switched, failed=torch.zeros(2, dtype=torch.bool))
    new = GaitState(**{**vars(new), "phase_time": torch.full((2,), T - 0.5 * DT)})
    return new, reward_terms.climb_height(x)


def test_a_step_onto_the_next_tread_pays_its_riser_on_climbing_columns_only():
    c = _consts(_flight())
    _, r = _step(c, _gait(TREADS_X[0]), TREADS_X[1])
    # From the floor (0 m) onto the first tread (0.1 m): 0.1 - 0 on the climbing column, 0 on
    # the level one.
    torch.testing.assert_close(r, torch.tensor([0.1, 0.0]))
    _, r = _step(c, _gait(TREADS_X[2]), TREADS_X[1])
    torch.testing.assert_close(r, torch.tensor([-0.1, 0.0]))  # down one riser: 0.1 - 0.2


def test_no_switch_or_no_terrain_pays_nothing():
    c = _consts(_flight())
    new, _ = _step(c, _gait(TREADS_X[0]), TREADS_X[1])
    x = SimpleNamespace(c=c, gait=new, switched=torch.zeros(2, dtype=torch.bool),
                        failed=torch.zeros(2, dtype=torch.bool))  # fmt: skip
    assert torch.equal(reward_terms.climb_height(x), torch.zeros(2))
    plane = _consts(None)
    _, r = _step(plane, _gait(TREADS_X[0]), TREADS_X[1])
    assert torch.equal(r, torch.zeros(2))


def test_an_episode_sums_to_the_height_climbed_whatever_the_path():
    c = _consts(_flight())
    # Up both treads, back down to the floor, up again to the first, with a step in place.
    path = (1, 2, 2, 1, 0, 1)
    gait, total = _gait(TREADS_X[0]), torch.zeros(2)
    for k in path:
        gait, r = _step(c, gait, TREADS_X[k])
        total += r
    # Telescopes: h(first tread) - h(floor) = 0.1 on the climbing column.
    torch.testing.assert_close(total, torch.tensor([0.1, 0.0]))
    # Stepping up and down one riser ten times: 0.
    gait, total = _gait(TREADS_X[0]), torch.zeros(2)
    for k in (1, 0) * 10:
        gait, r = _step(c, gait, TREADS_X[k])
        total += r
    torch.testing.assert_close(total, torch.zeros(2), atol=1e-6, rtol=0.0)


def test_the_descending_term_mirrors_the_climbing_one_on_tiles_above_the_rim():
    c = _consts(_flight())
    c.platform_side[1] = 1.0  # env 1's platform the highest level: a descending tile
    gait = _gait(TREADS_X[2])
    landing = torch.tensor([[TREADS_X[1], -0.1, 0.0]] * 2)
    new = gait.advance(DT, ReferenceConfig(T=T), landing, torch.zeros(2))
    x = SimpleNamespace(c=c, gait=new, switched=torch.ones(2, dtype=torch.bool),
                        failed=torch.zeros(2, dtype=torch.bool))  # fmt: skip
    # Down one riser (0.2 -> 0.1): the climbing tile (env 0) pays -0.1 to the climbing term
    # and nothing to this one; the descending tile (env 1) pays 0.2 - 0.1 = 0.1 here only.
    torch.testing.assert_close(reward_terms.descend_height(x), torch.tensor([0.0, 0.1]))
    torch.testing.assert_close(reward_terms.climb_height(x), torch.tensor([-0.1, 0.0]))
