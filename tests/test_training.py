"""Smoke training of every variant: 2 PPO iterations on CPU, finite losses, checkpoint written,
resume continues the iteration count. Network sizes are shrunk through the config for speed
(the variants themselves keep the paper's sizes: checked separately)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from torchref.exceptions import CheckpointError, ConfigError
from training import checkpoint
from training.config import (
    TerrainSetup,
    cpu_walk,
    ours,
    ours_attn,
    rsl_rl_train_cfg,
    unmod_ref,
    variant,
)
from training.export import onnx_actions
from training.export_cli import export_checkpoint
from training.policy_io import load_actor
from training.run_scalars import export_scalars
from training.train import TrainArgs, configure, train

pytestmark = pytest.mark.slow


def test_variants_keep_paper_sizes():
    assert ours().policy.actor == "mlp" and ours().env.consistent_reference
    assert list(ours().policy.actor_hidden) == [1024, 512, 256, 128]
    assert not unmod_ref().env.consistent_reference and unmod_ref().policy.actor == "mlp"
    a = ours_attn()
    assert a.policy.actor == "attention" and a.env.consistent_reference
    d = rsl_rl_train_cfg(a)
    assert d["actor"]["class_name"] == "training.networks:CrossAttentionModel"
    assert d["actor"]["hidden_dims"] == [256, 128] and d["actor"]["embed_dim"] == 64
    assert d["obs_groups"]["actor"] == ["policy", "depth"]
    with pytest.raises(ConfigError):
        variant("nope")


def _tiny(cfg):
    cfg.env.num_envs = 2
    cfg.env.terrain = TerrainSetup(kind="flat")
    cfg.env.sim.num_model_variants = 2
    cfg.env.sim.nthread = 2
    cfg.env.reference_bank_size = 2
    cfg.env.observations.depth = cfg.policy.actor == "attention"
    cfg.policy.actor_hidden = (32, 32)
    cfg.policy.attention_head = (32, 32)
    cfg.policy.critic_hidden = (32,)
    cfg.ppo.num_steps_per_env = 4
    cfg.ppo.num_mini_batches = 1
    cfg.ppo.num_learning_epochs = 1
    cfg.max_iterations = 2
    return cfg


def cpu_walk_symmetric():
    """The CPU recipe with the mirror augmentation (PPO's update goes through it)."""
    cfg = cpu_walk()
    cfg.ppo.symmetry = True
    return cfg


@pytest.mark.parametrize("factory", [ours, unmod_ref, ours_attn, cpu_walk_symmetric])
def test_smoke_train_and_resume(tmp_path, factory):
    cfg = _tiny(factory())
    s1 = train(cfg, tmp_path, quiet=True, progress=False)
    assert (s1["start_iteration"], s1["last_iteration"], s1["iterations"]) == (0, 1, 2)
    assert s1["losses"] and all(math.isfinite(v) for v in s1["losses"].values())
    ck = checkpoint.load(tmp_path / "model_1.pt")
    assert ck["iter"] == 1 and ck["variant"] == cfg.variant
    assert all(torch.isfinite(v).all() for v in ck["actor_state_dict"].values())
    s2 = train(cfg, tmp_path, resume="latest", quiet=True, progress=False)
    assert (s2["start_iteration"], s2["last_iteration"]) == (2, 3)
    assert checkpoint.load(tmp_path / "model_3.pt")["iter"] == 3
    assert json.loads((tmp_path / "summary.json").read_text())["last_iteration"] == 3
    assert list(tmp_path.glob("events.out.tfevents.*"))
    assert not list(tmp_path.glob("*.tmp"))
    # The GPU script's scalar export reads the same events: 4 iterations of every loss.
    scalars = export_scalars(tmp_path)
    assert [step for step, _ in scalars["Loss/surrogate"]] == [0, 1, 2, 3]
    assert "/clf/pelvis_V" in scalars and "/tracking/swing_foot_m" in scalars
    # torchref-export of the resumed checkpoint: ONNX matches the actor on env observations.
    onnx_path = export_checkpoint(str(tmp_path / "model_3.pt"), str(tmp_path / "p.onnx"))
    actor, env, _ = load_actor(tmp_path / "model_3.pt")
    obs = env.get_observations()
    depth = obs["depth"].numpy() if "depth" in obs else None
    got = onnx_actions(onnx_path, obs["policy"].numpy(), depth)
    with torch.no_grad():
        np.testing.assert_allclose(got, actor(obs).numpy(), atol=1e-5, rtol=0)
    side = json.loads(onnx_path.with_suffix(".json").read_text())
    assert len(side["joint_names"]) == env.num_actions and side["control_dt"] == 0.02
    assert side["joint_names"] == list(env.actuated_joint_names)
    assert sum(t["size"] for t in side["observation_layout"]) == obs["policy"].shape[1]
    env.close()
    # A torchref-train checkpoint stores compile=True; play/export envs still run eagerly.
    ck = checkpoint.load(tmp_path / "model_3.pt")
    ck["config"]["env"]["compile"] = True
    checkpoint.save_atomic(ck, tmp_path / "compiled_cfg.pt")
    _, env, cfg = load_actor(tmp_path / "compiled_cfg.pt")
    assert not cfg.env.compile and not env.cfg.compile
    env.close()


def test_checkpoint_errors(tmp_path):
    with pytest.raises(CheckpointError):
        checkpoint.load(tmp_path / "missing.pt")
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError):
        checkpoint.load(tmp_path / "bad.pt")
    with pytest.raises(CheckpointError):
        checkpoint.latest(tmp_path)


def test_cli_configure_under_torchrun(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setenv("WORLD_SIZE", "4")
    monkeypatch.setenv("LOCAL_RANK", "2")
    cfg = configure(TrainArgs(device="cuda"))
    assert cfg.env.device == "cuda:2" and cfg.env.sim.warp_device == "cuda:2"
    assert cfg.env.sim.backend == "warp"


def test_cli_configure():
    cfg = configure(TrainArgs(variant="unmod_ref", num_envs=8, device="cpu", terrain="flat"))
    assert cfg.env.sim.backend == "rollout" and cfg.env.num_envs == 8
    assert cfg.env.terrain.kind == "flat" and not cfg.env.consistent_reference
    assert cfg.env.compile  # the CLI trains with the compiled step; --no-compile turns it off
    assert not configure(TrainArgs(compile=False)).env.compile
    with pytest.raises(ConfigError):
        configure(TrainArgs(variant="ours_attn", depth=False))


def pelvis_height_m(x):
    """A custom reward term at module level: importable by name, so a checkpoint stores it."""
    return x.out.base_pos_w[:, 2]


def test_a_custom_variant_with_a_custom_term_saves_loads_exports_and_upgrades(tmp_path):
    import hashlib
    import io
    import warnings

    from training.config import to_dict
    from training.policy_io import config_from_checkpoint, upgrade_checkpoint
    from training.reward_terms import RewardTerm

    cfg = _tiny(cpu_walk())
    cfg.variant = "my_variant"  # no factory of that name: the config rebuilds from data alone
    cfg.env.rewards.terms += (RewardTerm("pelvis_z", pelvis_height_m, weight=0.5),)
    cfg.max_iterations = 1
    train(cfg, tmp_path, quiet=True, progress=False)
    path = tmp_path / "model_0.pt"
    assert path.read_bytes().startswith(checkpoint.MAGIC) and not checkpoint.is_legacy(path)
    ck = checkpoint.load(path)  # weights_only=True: it holds no code
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # every field is stored: no default fills in
        loaded = config_from_checkpoint(ck)
    assert loaded.variant == "my_variant"
    assert loaded.env.rewards.terms[-1].func is pelvis_height_m
    assert to_dict(loaded) == to_dict(cfg)
    export_checkpoint(str(path), str(tmp_path / "p.onnx"))
    assert (tmp_path / "p.onnx").is_file() and (tmp_path / "p.json").is_file()
    # The earlier format: the same checkpoint with the term functions pickled in its config.
    legacy = {**ck, "config": dataclasses.asdict(loaded)}
    buf = io.BytesIO()
    torch.save(legacy, buf)
    payload = buf.getvalue()
    old = tmp_path / "legacy.pt"
    old.write_bytes(checkpoint.LEGACY_MAGIC + hashlib.sha256(payload).digest() + payload)
    assert checkpoint.is_legacy(old)
    assert to_dict(config_from_checkpoint(checkpoint.load(old))) == to_dict(cfg)
    upgrade_checkpoint(old)
    assert not checkpoint.is_legacy(old)
    up = checkpoint.load(old)
    assert to_dict(config_from_checkpoint(up)) == to_dict(cfg) and up["iter"] == ck["iter"]
    for k, v in ck["actor_state_dict"].items():
        assert torch.equal(up["actor_state_dict"][k], v)


def test_a_lambda_term_is_refused_before_training_starts(tmp_path):
    from training.reward_terms import RewardTerm

    cfg = _tiny(cpu_walk())
    cfg.env.rewards.terms += (RewardTerm("z", lambda x: x.out.base_pos_w[:, 2], weight=0.5),)
    with pytest.raises(ConfigError, match="no importable name"):
        train(cfg, tmp_path, quiet=True, progress=False)
    assert not list(tmp_path.glob("model_*.pt"))


def test_max_std_projects_the_std_parameter_so_it_can_fall_again(tmp_path):
    # A clamp in the forward pass alone leaves a parameter pushed above the cap with no
    # gradient for the rest of the run; the projection after every optimiser step keeps it at
    # most the cap. A heavy entropy bonus pushes every joint's std up each step.
    cfg = _tiny(cpu_walk())
    cfg.policy.init_std, cfg.policy.max_std = 0.5, 0.5
    cfg.ppo.entropy_coef = 1.0
    train(cfg, tmp_path, quiet=True, progress=False)
    std = checkpoint.load(tmp_path / "model_1.pt")["actor_state_dict"]["distribution.std_param"]
    assert float(std.max()) <= 0.5
