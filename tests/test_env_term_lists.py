"""The reward and observation term lists of the config drive the env: names, logs, episode sums,
the observation vectors and their layouts all follow them."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
import torch

from torchref.exceptions import ConfigError
from training import obs_terms, reward_terms
from training.config import EnvConfig, RewardConfig, TerrainSetup, env_reference
from training.env import G1Env
from training.obs_terms import ObsTerm
from training.reward_terms import RewardTerm


def _cfg() -> EnvConfig:
    cfg = EnvConfig(num_envs=2, compile=False)
    cfg.terrain = TerrainSetup(kind="flat")
    cfg.observations.depth = False
    cfg.observations.noise = False
    cfg.randomization.enabled = False
    cfg.reference_bank_size = 2
    return cfg


def pelvis_height(x: reward_terms.RewardInputs) -> torch.Tensor:
    """A custom term: the pelvis height (m)."""
    return x.out.base_pos_w[:, 2]


def base_height_twice(x: obs_terms.ObsInputs) -> torch.Tensor:
    """A custom observation: the pelvis height, twice."""
    return x.out.base_pos_w[:, 2:3].expand(-1, 2)


@pytest.fixture(scope="module")
def custom_env():
    cfg = _cfg()
    cfg.rewards.terms += (RewardTerm("pelvis_height", pelvis_height, weight=2.0),)
    cfg.rewards.terms += (RewardTerm("never", pelvis_height, weight=0.0),)
    cfg.observations.policy_terms += (ObsTerm("z_twice", base_height_twice, 2, "none", 0.5),)
    env = G1Env(cfg)
    yield env
    env.close()


def test_an_added_reward_term_is_summed_logged_and_weighted(custom_env):
    env = custom_env
    names = list(env.episode_sums)
    assert names[-1] == "pelvis_height" and "never" not in names  # optional and weighted 0
    assert names[:4] == ["action_rate", "torques", "joint_limits", "self_collision"]
    before = env.episode_sums["pelvis_height"].clone()
    _, _, dones, extras = env.step(torch.zeros(2, env.num_actions))
    assert not dones.any()
    z = env.outputs.base_pos_w[:, 2]
    # weight 2 per second times the 0.02 s control period
    got = env.episode_sums["pelvis_height"] - before
    assert torch.allclose(got, 2.0 * z * env.cfg.control_dt, atol=1e-6)


def test_an_added_observation_term_extends_the_vector_and_both_layouts(custom_env):
    env = custom_env
    obs = env.get_observations()
    policy, critic = env.policy_layout(), env.critic_layout()
    assert policy[-1] == {"name": "z_twice", "size": 2, "scale": 0.5, "frame": "", "formula": "",
                          "mirror": "none"}  # fmt: skip
    assert obs["policy"].shape[1] == sum(t["size"] for t in policy) == 98 + 2
    assert obs["critic"].shape[1] == sum(t["size"] for t in critic)
    z = env.outputs.base_pos_w[:, 2]
    in_policy = obs["policy"][:, env.observation_slice("policy", "z_twice")]
    assert torch.allclose(in_policy, 0.5 * z[:, None].expand(-1, 2))
    # the critic sees the noise-free actor terms first, the new one included
    assert env.observation_slice("critic", "z_twice") == slice(98, 100)
    assert torch.allclose(obs["critic"][:, env.observation_slice("critic", "z_twice")], in_policy)


def test_default_lists_give_the_documented_layouts():
    cfg = _cfg()
    names = [t["name"] for t in obs_terms.layout(cfg.observations.policy_terms, cfg, 29)]
    assert names == [
        "base_ang_vel_b", "projected_gravity_b", "joint_pos_minus_default", "joint_vel",
        "last_action", "command_vx_vy_wz", "gait_phase_sin_cos",
    ]  # fmt: skip
    cfg.action_offset = "reference"  # residual actions: the feedforward term appears
    names = [t["name"] for t in obs_terms.layout(cfg.observations.policy_terms, cfg, 12)]
    assert names[-1] == "feedforward_minus_default"
    # noise draws: angular velocity 3, gravity 3, joint positions and velocities 12 each
    assert obs_terms.noise_sizes(cfg, 12) == (3, 3, 12, 12)
    scan = obs_terms.layout(cfg.observations.critic_terms, cfg, 12)[-1]
    assert scan["mirror"] == "scan:11,11" and scan["size"] == 121


def test_default_reward_names_expand_the_clf_objectives():
    rc = _cfg().rewards
    names = reward_terms.reward_names(rc, ("pelvis", "swing_foot", "joints"))
    assert names == ["action_rate", "torques", "joint_limits", "self_collision", "clf_pelvis",
                     "clf_swing_foot", "clf_joints", "termination"]  # fmt: skip
    rc.termination, rc.stance_pos = 0.0, 1.0  # a zeroed built-in stays; a weighted dense one joins
    names = reward_terms.reward_names(rc, ("pelvis",))
    assert names[-2:] == ["stance_pos", "termination"]


def test_env_reference_clips_commands_to_the_sampled_ranges():
    cfg = _cfg()
    cfg.commands.vx, cfg.commands.vy, cfg.commands.wz = (-0.4, 0.8), (-0.3, 0.3), (-0.6, 0.6)
    ref = env_reference(cfg)
    assert ref.cmd_min == (-0.4, -0.3, -0.6) and ref.cmd_max == (0.8, 0.3, 0.6)
    assert ref.T == cfg.reference.T and ref.z0 == cfg.reference.z0


def test_layout_slice_finds_a_term_by_name_and_refuses_unknown_or_repeated_names():
    from training.obs_terms import layout_slice

    entries = [{"name": "a", "size": 3}, {"name": "b", "size": 2}, {"name": "c", "size": 4}]
    assert layout_slice(entries, "a") == slice(0, 3)
    assert layout_slice(entries, "c") == slice(5, 9)  # after a (3) and b (2)
    with pytest.raises(ConfigError, match="'d' found 0 times"):
        layout_slice(entries, "d")
    with pytest.raises(ConfigError, match="'b' found 2 times"):
        layout_slice(entries + [{"name": "b", "size": 1}], "b")


def _velocity_inputs(frame: str) -> SimpleNamespace:
    """One robot yawed 90 deg left of its heading target (0), walking at 0.5 m/s along +x_w
    with the command 0.5 m/s forward."""
    rewards = RewardConfig(track_lin_vel_frame=frame, track_sigma=0.5)
    half = math.pi / 4  # quaternion of a 90 deg yaw: (cos 45, 0, 0, sin 45)
    out = SimpleNamespace(
        base_quat_w=torch.tensor([[math.cos(half), 0.0, 0.0, math.sin(half)]]),
        base_lin_vel_w=torch.tensor([[0.5, 0.0, 0.0]]),
        base_ang_vel_b=torch.zeros(1, 3),
    )
    return SimpleNamespace(
        out=out, command=torch.tensor([[0.5, 0.0, 0.0]]), heading_w=torch.zeros(1),
        c=SimpleNamespace(cfg=SimpleNamespace(rewards=rewards)),
    )  # fmt: skip


def test_velocity_kernel_in_the_heading_frame_pays_progress_where_it_was_sent():
    # Yaw frame: v = (0, -0.5) against (0.5, 0): exp(-(0.25 + 0.25) / 0.25) = exp(-2).
    got_yaw = reward_terms.track_lin_vel(_velocity_inputs("yaw"))
    torch.testing.assert_close(got_yaw, torch.tensor([math.exp(-2.0)]))
    # Heading frame: v = (0.5, 0), the command: exp(0) = 1.
    got_heading = reward_terms.track_lin_vel(_velocity_inputs("heading"))
    torch.testing.assert_close(got_heading, torch.tensor([1.0]))


def test_velocity_frame_is_validated():
    with pytest.raises(ConfigError, match="track_lin_vel_frame"):
        RewardConfig(track_lin_vel_frame="body")
