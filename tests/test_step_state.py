"""The env's per-env buffers in one container: a reset by mask restarts exactly the masked envs,
through the tensor, dict and dataclass fields alike."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from torchref.gait import GaitState
from torchref.masking import masked_where
from torchref.reference import ReferenceConfig
from training.step_types import StepState

B, N_A = 3, 4


def _state() -> StepState:
    s = StepState.zeros(
        B, N_A, ReferenceConfig(), ("pelvis",), ("clf_pelvis", "termination"), "cpu"
    )
    g = torch.Generator().manual_seed(0)
    return dataclasses.replace(
        s,
        actions=torch.rand(B, N_A, generator=g),
        episode_length=torch.tensor([5, 6, 7]),
        episode_sums={k: torch.rand(B, generator=g) for k in s.episode_sums},
        has_prev=torch.ones(B, dtype=torch.bool),
    )


def test_zeros_has_the_documented_shapes_and_no_history():
    s = StepState.zeros(B, N_A, ReferenceConfig(), ("pelvis",), ("termination",), "cpu")
    assert s.actions.shape == s.last_actions.shape == (B, N_A)
    assert s.joint_offset.shape == (B, 29) and s.spawn_xy.shape == (B, 2)
    assert s.episode_length.dtype == torch.long and not bool(s.has_prev.any())
    assert list(s.episode_sums) == ["termination"] and list(s.V_prev) == ["pelvis"]


def test_reset_where_restarts_the_masked_envs_and_keeps_the_others():
    s = _state()
    mask = torch.tensor([True, False, True])
    fresh_gait = GaitState.standing(B, ReferenceConfig(), phase_time=torch.full((B,), 0.1))
    r = s.reset_where(mask, actions=0.0, episode_length=0, has_prev=False, episode_sums=0.0,
                      gait=fresh_gait)  # fmt: skip
    assert torch.equal(r.episode_length, torch.tensor([0, 6, 0]))
    assert torch.equal(r.has_prev, torch.tensor([False, True, False]))
    assert torch.equal(r.actions[1], s.actions[1]) and not bool(r.actions[[0, 2]].any())
    for k, v in r.episode_sums.items():
        assert torch.equal(v, torch.where(mask, 0.0, s.episode_sums[k]))
    torch.testing.assert_close(r.gait.phase_time, torch.tensor([0.1, 0.0, 0.1]))
    # Unnamed fields are the same objects; the input state is unchanged.
    assert r.joint_offset is s.joint_offset and r.command_state is s.command_state
    assert torch.equal(s.episode_length, torch.tensor([5, 6, 7]))


def test_masked_where_broadcasts_the_mask_and_refuses_other_types():
    old = torch.zeros(2, 3, 2)
    got = masked_where(torch.tensor([False, True]), torch.ones(2, 3, 2), old)
    assert torch.equal(got[0], old[0]) and bool((got[1] == 1).all())
    with pytest.raises(TypeError, match="tensors, dicts and dataclasses"):
        masked_where(torch.tensor([True]), 1.0, [0.0])
