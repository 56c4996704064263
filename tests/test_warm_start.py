"""Warm starts across observation layouts (training.warm_start): the flat policy inside the
terrain policy's networks computes the same actions and values at iteration 0."""

from __future__ import annotations

import pytest
import torch
from rsl_rl.modules.normalization import EmpiricalNormalization

from torchref.exceptions import CheckpointError
from training.config import cpu_terrain, cpu_walk
from training.warm_start import input_layouts, remap_state_dict, warm_start


def _mlp_state(n_in: int, seed: int) -> dict:
    g = torch.Generator().manual_seed(seed)
    norm = EmpiricalNormalization(n_in)
    norm.update(torch.randn(64, n_in, generator=g) * 2.0 + 1.0)
    state = {f"obs_normalizer.{k}": v for k, v in norm.state_dict().items()}
    state["mlp.0.weight"] = torch.randn(8, n_in, generator=g)
    state["mlp.0.bias"] = torch.randn(8, generator=g)
    return state


def _first_layer(state: dict, x: torch.Tensor) -> torch.Tensor:
    x = (x - state["obs_normalizer._mean"]) / (state["obs_normalizer._std"] + 1e-2)
    return x @ state["mlp.0.weight"].T + state["mlp.0.bias"]


def test_remap_keeps_the_function_of_shared_terms():
    old = [("a", 2), ("b", 3)]
    new = [("a", 2), ("scan", 4), ("b", 3)]
    state = _mlp_state(5, 0)
    out = remap_state_dict(state, old, new)
    x_old = torch.randn(16, 5)
    scan = torch.randn(16, 4)
    x_new = torch.cat([x_old[:, :2], scan, x_old[:, 2:]], dim=-1)
    # Whatever the new term reads, its zero weights leave the first layer's output unchanged.
    assert torch.allclose(_first_layer(out, x_new), _first_layer(state, x_old), atol=1e-5)
    assert torch.equal(out["obs_normalizer._mean"][0, 2:6], torch.zeros(4))
    assert torch.equal(out["obs_normalizer._var"][0, 2:6], torch.ones(4))


def test_terms_match_by_name_and_width():
    # A term of the same name but another width (the critic's 11 x 11 scan against the actor's
    # 17 x 11) is a new term; the one of the same width maps.
    old = [("height_scan", 3)]
    new = [("height_scan", 5), ("height_scan", 3)]
    state = _mlp_state(3, 1)
    out = remap_state_dict(state, old, new)
    assert torch.equal(out["mlp.0.weight"][:, :5], torch.zeros(8, 5))
    assert torch.equal(out["mlp.0.weight"][:, 5:], state["mlp.0.weight"])


def test_flat_to_terrain_layouts():
    old, new = cpu_walk(), cpu_terrain()
    lo, ln = input_layouts(old), input_layouts(new)
    assert ln["actor"][: len(lo["actor"])] == lo["actor"]
    assert ln["actor"][-1] == ("height_scan", 187)
    state = {"actor_state_dict": _mlp_state(sum(s for _, s in lo["actor"]), 2),
             "critic_state_dict": _mlp_state(sum(s for _, s in lo["critic"]), 3)}  # fmt: skip
    out = warm_start(state, old, new)
    assert out["actor_state_dict"]["mlp.0.weight"].shape[1] == sum(s for _, s in ln["actor"])
    assert out["critic_state_dict"]["mlp.0.weight"].shape[1] == sum(s for _, s in ln["critic"])


def test_warm_start_refuses_other_networks():
    old, new = cpu_walk(), cpu_terrain()
    new.policy.actor_hidden = (64,)
    with pytest.raises(CheckpointError):
        warm_start({}, old, new)
    with pytest.raises(CheckpointError):
        remap_state_dict({"mlp.0.weight": torch.zeros(2, 4)}, [("a", 3)], [("a", 3)])
