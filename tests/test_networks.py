"""The paper's actor/critic networks as rsl-rl models: shapes, Table II layout, PPO wiring."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from torchref.exceptions import ShapeError
from training.networks import CrossAttentionModel, DepthMLPModel

DIST = {"class_name": "GaussianDistribution", "init_std": 1.0, "std_type": "scalar"}
GROUPS = {"actor": ["proprio", "depth"], "critic": ["privileged", "depth"]}


def _obs(B: int = 4, n_prop: int = 96, device="cpu") -> TensorDict:
    return TensorDict(
        {
            "proprio": torch.randn(B, n_prop, device=device),
            "depth": torch.rand(B, 1, 26, 30, device=device),
            "privileged": torch.randn(B, 150, device=device),
        },
        batch_size=[B],
        device=device,
    )


def test_mlp_actor_layers_and_shapes(device):
    obs = _obs(device=device)
    m = DepthMLPModel(
        obs, GROUPS, "actor", 29, hidden_dims=[1024, 512, 256, 128], distribution_cfg=DIST
    ).to(device)
    linears = [x for x in m.mlp if isinstance(x, nn.Linear)]
    # Input: 96 proprio + 26 * 30 = 780 depth pixels = 876.
    assert [(x.in_features, x.out_features) for x in linears] == [
        (876, 1024),
        (1024, 512),
        (512, 256),
        (256, 128),
        (128, 29),
    ]
    a = m(obs, stochastic_output=True)
    assert a.shape == (4, 29) and a.device.type == device.type
    assert m.get_output_log_prob(a).shape == (4,)


def test_cross_attention_matches_table_ii(device):
    obs = _obs(device=device)
    m = CrossAttentionModel(obs, GROUPS, "actor", 29, distribution_cfg=DIST).to(device)
    # 26x30 -> (26 + 4 - 5) // 2 + 1 = 13, (30 + 4 - 5) // 2 + 1 = 15 -> 7, 8: 56 tokens of 64.
    assert m.feature_shape == (64, 7, 8)
    convs = [x for x in m.cnn if isinstance(x, nn.Conv2d)]
    assert [(c.in_channels, c.out_channels, c.kernel_size, c.stride, c.padding) for c in convs] == [
        (1, 32, (5, 5), (2, 2), (2, 2)),
        (32, 64, (5, 5), (2, 2), (2, 2)),
    ]
    assert (m.token_proj.in_features, m.token_proj.out_features) == (64, 64)
    q = [x for x in m.query_mlp if isinstance(x, nn.Linear)]
    assert [(x.in_features, x.out_features) for x in q] == [(96, 64), (64, 64)]
    assert m.attn.embed_dim == 64 and m.attn.num_heads == 4
    head = [x for x in m.mlp if isinstance(x, nn.Linear)]
    assert [(x.in_features, x.out_features) for x in head] == [(128, 256), (256, 128), (128, 29)]
    assert m.pos_embed.shape == (1, 56, 64)
    assert m(obs).shape == (4, 29)


def test_cross_attention_uses_depth_and_proprio():
    obs = _obs()
    m = CrossAttentionModel(obs, GROUPS, "actor", 29, distribution_cfg=DIST)
    with torch.no_grad():
        m.pos_embed.normal_()
    base = m(obs)
    d = obs.clone()
    d["depth"] = torch.rand_like(d["depth"])
    p = obs.clone()
    p["proprio"] = torch.randn_like(p["proprio"])
    assert not torch.allclose(m(d), base)
    assert not torch.allclose(m(p), base)
    # Gradients reach the CNN through the attention.
    m(obs).sum().backward()
    assert m.cnn[0].weight.grad.abs().sum() > 0


def test_normalization_updates_only_in_train_mode():
    obs = _obs(B=64)
    m = DepthMLPModel(obs, GROUPS, "critic", 1, hidden_dims=[32], obs_normalization=True)
    m.train()
    m.update_normalization(obs)
    x = torch.cat([obs["privileged"], obs["depth"].flatten(1)], dim=-1)
    assert torch.allclose(m.obs_normalizer.mean, x.mean(0), atol=1e-5)


def test_bad_groups_raise():
    obs = _obs()
    obs["bad"] = torch.zeros(4, 2, 3)
    with pytest.raises(ShapeError, match="bad"):
        DepthMLPModel(obs, {"actor": ["bad"]}, "actor", 29)
    with pytest.raises(ShapeError, match="image group"):
        CrossAttentionModel(obs, {"actor": ["proprio"]}, "actor", 29)


def test_ppo_resolves_models_by_class_name():
    from rsl_rl.algorithms import PPO

    obs = _obs()

    class _Env:
        num_envs, num_actions = 4, 29

    cfg = {
        "algorithm": {"class_name": "PPO"},
        "actor": {
            "class_name": "training.networks:CrossAttentionModel",
            "distribution_cfg": DIST,
        },
        "critic": {"class_name": "training.networks:DepthMLPModel", "hidden_dims": [32]},
        "obs_groups": dict(GROUPS),
        "num_steps_per_env": 2,
        "multi_gpu": None,
    }
    alg = PPO.construct_algorithm(obs, _Env(), cfg, "cpu")
    assert isinstance(alg.get_policy(), CrossAttentionModel)
    assert alg.act(obs).shape == (4, 29)


def test_max_std_caps_a_resumed_std_and_stops_its_entropy_gradient():
    from training.config import TrainConfig, rsl_rl_train_cfg

    cfg = TrainConfig()
    cfg.policy.max_std = 1.5
    dist = rsl_rl_train_cfg(cfg)["actor"]["distribution_cfg"]
    m = DepthMLPModel(_obs(), GROUPS, "actor", 3, hidden_dims=[8], distribution_cfg=dist)
    with torch.no_grad():  # A resumed checkpoint's std: one joint under the cap, two above it.
        m.distribution.std_param.copy_(torch.tensor([0.5, 4.0, 10.0]))
    m(_obs(), stochastic_output=True)
    assert torch.allclose(m.output_std, torch.tensor([0.5, 1.5, 1.5]).expand(4, 3))
    m.output_entropy.sum().backward()
    # d(entropy)/d(std) = 1 / std per joint under the cap (4 rows: 4 / 0.5 = 8), 0 at the cap.
    assert torch.allclose(m.distribution.std_param.grad, torch.tensor([8.0, 0.0, 0.0]))


def test_max_std_below_init_std_is_an_error():
    from torchref.exceptions import ConfigError
    from training.config import PolicyConfig

    with pytest.raises(ConfigError, match="max_std"):
        PolicyConfig(init_std=1.0, max_std=0.5)
