"""The G1 environment: observation groups, stability on every terrain type, per-env resets of
diverged physics, terminations and time-outs."""

from __future__ import annotations

import pytest
import torch

from torchref.terrain.generator import TerrainType
from training.config import EnvConfig, TerrainSetup
from training.env import G1Env


def small_cfg(kind: str = "flat", num_envs: int = 3, **kw) -> EnvConfig:
    cfg = EnvConfig(num_envs=num_envs, **kw)
    cfg.terrain = TerrainSetup(
        kind=kind, num_levels=2, size_m=4.0, platform_m=1.0, border_m=1.0, max_init_level=1
    )
    cfg.sim.num_model_variants = 2
    cfg.sim.nthread = 2
    cfg.observations.depth = False
    cfg.reference_bank_size = 2
    return cfg


@pytest.fixture(scope="module")
def flat_env():
    env = G1Env(small_cfg())
    yield env
    env.close()


def test_observation_groups_shapes_and_dtypes(flat_env):
    env = flat_env
    obs = env.get_observations()
    # policy: ang vel 3 + gravity 3 + joint pos 29 + joint vel 29 + last action 29
    #         + command 3 + phase 2 = 98
    assert obs["policy"].shape == (3, 98)
    # critic: 98 + lin vel 3 + height 1 + ref CoM 3 + ref swing 3 + swing 3 + yaw err 1
    #         + arm ref 2 + arm 2 + desired contact 2 + contact 2 + stance sole 3
    #         + scan 11 * 11 = 244
    assert obs["critic"].shape == (3, 244)
    for v in obs.values():
        assert v.dtype == torch.float32 and v.device == env.device
    obs2, rew, dones, extras = env.step(torch.zeros(3, 29))
    assert rew.shape == (3,) and rew.dtype == torch.float32
    assert dones.shape == (3,) and dones.dtype == torch.bool
    assert extras["time_outs"].shape == (3,) and extras["time_outs"].dtype == torch.bool
    assert set(obs2.keys()) == {"policy", "critic"}
    # Upright at reset: projected gravity ~ (0, 0, -1); the phase is on the unit circle.
    gravity = obs2["critic"][:, env.observation_slice("critic", "projected_gravity_b")]
    phase = obs2["critic"][:, env.observation_slice("critic", "gait_phase_sin_cos")]
    assert torch.allclose(gravity, torch.tensor([0.0, 0.0, -1.0]), atol=0.1)
    assert torch.allclose(phase.norm(dim=-1), torch.ones(3), atol=1e-5)


def test_no_nan_over_200_random_steps_on_every_terrain_type():
    # One env per terrain type: column i of the grid is type i, env i starts in column i.
    types = tuple(t.name.lower() for t in TerrainType)
    cfg = small_cfg("curriculum", num_envs=len(types))
    cfg.terrain.columns = types
    # Every env floored at the top of the two levels: falls do not demote it.
    cfg.curriculum.floor_fraction, cfg.curriculum.floor_level = 1.0, 1
    env = G1Env(cfg)
    assert env.cols.tolist() == list(range(len(types)))
    assert (env.levels == 1).all()
    g = torch.Generator().manual_seed(1)
    resets = torch.zeros(len(types), dtype=torch.long)
    for _ in range(200):
        obs, rew, dones, extras = env.step(torch.randn(len(types), 29, generator=g))
        assert torch.isfinite(rew).all()
        assert all(torch.isfinite(v).all() for v in obs.values())
        resets += dones.long()
    # Random actions make the robot fall: episodes end and restart on every terrain.
    assert (resets > 0).all(), resets
    assert (env.levels == 1).all()
    env.close()


def test_diverging_env_resets_alone(flat_env):
    env = flat_env
    for _ in range(3):
        env.step(torch.zeros(3, 29))
    lengths = env.episode_length_buf.clone()
    qpos = env.backend.qpos[1:2].clone()
    qvel = env.backend.qvel[1:2].clone()
    qvel[:, 6:] = 1e12
    env.backend.set_state(torch.tensor([1]), qpos, qvel)
    _, rew, dones, extras = env.step(torch.zeros(3, 29))
    assert dones.tolist() == [False, True, False]
    assert not extras["time_outs"][1]
    assert rew[1] == 0.0
    assert env.episode_length_buf.tolist() == [lengths[0] + 1, 0, lengths[2] + 1]
    assert torch.isfinite(env.backend.qvel).all()


def test_time_outs_and_falls():
    cfg = small_cfg(num_envs=2, episode_s=0.1)  # 5 control steps of 0.02 s
    cfg.randomization.enabled = False
    env = G1Env(cfg)
    for i in range(4):
        _, _, dones, extras = env.step(torch.zeros(2, 29))
        assert not dones.any(), i
    _, _, dones, extras = env.step(torch.zeros(2, 29))
    assert dones.all() and extras["time_outs"].all()
    assert float(extras["log"]["/episode/fall_fraction"]) == 0.0  # two time-outs
    # A fallen robot (lying on its side, pelvis 0.15 m up) terminates with the penalty and is
    # no time-out.
    qpos = env.backend.qpos.clone()
    qpos[0, 2] = 0.15
    qpos[0, 3:7] = torch.tensor([0.7071068, 0.7071068, 0.0, 0.0], dtype=qpos.dtype)
    env.backend.set_state(torch.tensor([0]), qpos[:1], env.backend.qvel[:1].clone())
    _, rew, dones, extras = env.step(torch.zeros(2, 29))
    assert dones.tolist() == [True, False] and not extras["time_outs"].any()
    assert rew[0] < cfg.rewards.termination * 0.9
    assert float(extras["log"]["/episode/fall_fraction"]) == 1.0  # the one episode ended fell
    env.close()


def test_depth_groups():
    cfg = small_cfg("flat", num_envs=2)
    cfg.observations.depth = True
    env = G1Env(cfg)
    obs, _, _, _ = env.step(torch.zeros(2, 29))
    for key in ("depth", "depth_clean"):
        d = obs[key]
        assert d.shape == (2, 1, 26, 30) and d.dtype == torch.float32
        # Post-processed: (d - 0.75) * 0.5 clipped to +/-2; invalid pixels (0 m) at -0.375.
        assert ((d >= -2.0) & (d <= 2.0)).all()
    clean = obs["depth_clean"]
    # The chest camera looks down at flat ground 0.8-1.5 m away: the image top is farther than
    # the rows just below the centre, and the legs (self-scan) are nearer than the ground.
    top, mid = clean[:, 0, 0].mean(), clean[:, 0, 12].mean()
    assert top > mid > -0.375
    assert (clean[:, 0, -4:] < mid).any()
    # The actor's image is the clean one plus bias plane and pixel noise (a few cm).
    diff = (obs["depth"] - clean).abs()
    assert diff.max() > 0 and diff.mean() < 0.05
    env.close()
