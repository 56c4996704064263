"""The CPU walking recipe: feet-only physics, the actuated-joint choice, standing starts and the
stance-foot terms."""

from __future__ import annotations

import math

import pytest
import torch

from torchref.exceptions import ConfigError
from torchref.robots import g1
from torchref.robots.g1_scene import build_model, model_info
from torchref.terrain.generator import TerrainType, generate, single_config
from training import rewards, step_graphs
from training.backends.mujoco_rollout import MujocoRolloutBackend
from training.config import ACTUATED_SETS, EnvConfig, cpu_terrain, cpu_walk
from training.env import G1Env
from training.train import apply_override


def test_feet_only_keeps_foot_and_leg_pairs():
    full, feet = build_model(), build_model(contacts="feet_only", iterations=3, ls_iterations=5)
    assert full.npair == 49
    names = [feet.pair(i).name for i in range(feet.npair)]
    # 6 foot-floor, foot-foot, 2 foot-shin, 2 foot-brace, shin-shin, 4 hand-hip/thigh.
    assert len(names) == 16
    assert "left_foot1_floor" in names and "left_shin_right_shin" in names
    assert "pelvis_floor" not in names and "left_hand_floor" not in names
    assert (feet.opt.iterations, feet.opt.ls_iterations) == (3, 5)


@pytest.mark.parametrize("kind", ["flat", "rough"])
def test_feet_only_physics_stable_over_1000_random_steps(kind):
    hf, origin = None, torch.zeros(3)
    if kind == "rough":
        grid = generate(single_config(TerrainType.ROUGH, num_levels=1, size_m=6.0, border_m=0.5))
        hf, origin = grid.heightfield, grid.origins_w[0, 0].double()
    m = build_model(hf, contacts="feet_only", iterations=3, ls_iterations=5)
    info = model_info(m)
    B = 4
    be = MujocoRolloutBackend(m, B, decimation=4, nthread=2)
    q = torch.tensor(info.default_qpos).repeat(B, 1)
    q[:, :2] = origin[:2]
    # Dropped from 5 cm above the ground at the tile centre: the feet contacts must catch it.
    q[:, 2] = origin[2] + info.standing_height + (0.05 if hf is not None else 0.0)
    be.set_state(torch.arange(B), q, torch.zeros(B, 35, dtype=torch.float64))
    g = torch.Generator().manual_seed(0)
    diverged = 0
    for _ in range(1000):
        a = 0.25 * (2 * torch.rand(B, 29, generator=g, dtype=torch.float64) - 1)
        diverged += int(be.step(q[:, 7:] + a).sum())
    assert diverged == 0
    assert torch.isfinite(be.qpos).all() and torch.isfinite(be.qvel).all()
    be.close()


def _legs_env(**kw) -> G1Env:
    cfg = cpu_walk().env
    cfg.num_envs = 4
    cfg.sim.num_model_variants, cfg.sim.nthread = 1, 2
    cfg.reference_bank_size = 2
    for k, v in kw.items():
        setattr(cfg, k, v)
    return G1Env(cfg)


@pytest.fixture(scope="module")
def legs_env():
    env = _legs_env()
    yield env
    env.close()


def test_legs_policy_sizes_and_layout(legs_env):
    env = legs_env
    assert env.num_actions == 12 and env.actuated_joint_names == g1.JOINT_NAMES[:12]
    obs = env.get_observations()
    # 3 + 3 + 12 + 12 + 12 + 3 + 2 + 12 (the leg feedforward) = 59
    assert obs["policy"].shape == (4, 59)
    assert sum(t["size"] for t in env.policy_layout()) == 59
    assert sum(t["size"] for t in env.critic_layout()) == obs["critic"].shape[1]
    assert all({"frame", "formula", "mirror"} <= set(t) for t in env.policy_layout())


def test_held_joints_follow_their_reference(legs_env):
    env = legs_env
    a = torch.ones(4, 12)
    with torch.inference_mode():
        targets = step_graphs.joint_targets(env.consts, env.base_targets, a)
    d = env.default_joint_pos
    # driven: the reference's leg IK + scale * a
    assert torch.allclose(targets[:, :12], env.base_targets[:, :12] + 0.25)
    names = list(g1.JOINT_NAMES)
    lsp, rsp = names.index("left_shoulder_pitch_joint"), names.index("right_shoulder_pitch_joint")
    assert torch.allclose(targets[:, lsp], env.ref.arm_pitch[:, 0])
    assert torch.allclose(targets[:, rsp], env.ref.arm_pitch[:, 1])
    others = [i for i in range(12, 29) if i not in (lsp, rsp)]
    assert torch.allclose(targets[:, others], d[others].expand(4, -1))
    assert torch.allclose(d[12:], torch.zeros(17))  # waist and arms nominally at zero


def test_stance_terms_are_logged_and_pay(legs_env):
    env = legs_env
    for _ in range(5):
        _, r, _, extras = env.step(torch.zeros(4, 12))
    assert {"stance_pos", "stance_vel", "termination"} <= set(env.episode_sums)
    assert torch.isfinite(r).all() and (r > 0).all()  # positive kernels, no fall penalty


def test_standing_starts_begin_at_phase_zero():
    env = _legs_env(standing_start_fraction=1.0)
    assert torch.all(env.gait.phase_time == 0)
    base = env.backend.qpos[:, 7:19].to(torch.float32)
    assert torch.allclose(base, env.default_joint_pos[:12].expand(4, -1), atol=1e-6)
    env.close()


def test_stance_kernels_golden():
    p = torch.tensor([[0.03, 0.04, 0.0]])
    # ||(0.03, 0.04, 0)||^2 = 0.0025; exp(-0.0025 / 0.05^2) = exp(-1) = 0.3679
    assert torch.allclose(rewards.stance_position(p, torch.zeros(1, 3), 0.05),
                          torch.tensor([math.exp(-1.0)]))  # fmt: skip
    v = torch.tensor([[0.2, 0.0, 0.0]])
    # exp(-0.04 / 0.2^2) = exp(-1)
    assert torch.allclose(rewards.stance_velocity(v, 0.2), torch.tensor([math.exp(-1.0)]))


def test_swing_position_kernel_golden():
    p, ref = torch.tensor([[0.1, 0.0, 0.3]]), torch.tensor([[0.0, 0.0, 0.2]])
    # ||(0.1, 0, 0.1)||^2 = 0.02; exp(-0.02 / 0.1^2) = exp(-2) = 0.1353
    assert torch.allclose(rewards.swing_position(p, ref, 0.1), torch.tensor([math.exp(-2.0)]))


def test_landing_kernel_golden_pays_only_late_in_the_step():
    p, ref = torch.tensor([[0.05, 0.0, 0.2]] * 3), torch.tensor([[0.0, 0.0, 0.2]] * 3)
    frac = torch.tensor([0.5, 0.7, 0.95])
    # ||(0.05, 0, 0)||^2 / 0.05^2 = 1: exp(-1) once the phase fraction reaches 0.7, 0 before.
    r = rewards.landing_position(p, ref, frac, 0.7, 0.05)
    assert torch.allclose(r, torch.tensor([0.0, math.exp(-1.0), math.exp(-1.0)]))


def test_swing_term_pays_one_where_the_sole_is_on_its_reference():
    rewards_cfg = cpu_walk().env.rewards
    rewards_cfg.swing_pos = 1.0
    env = _legs_env(standing_start_fraction=1.0, rewards=rewards_cfg)
    # At phase 0 of a standing start the reference's swing sole is the sole at lift-off.
    env.step(torch.zeros(4, 12))
    paid = env.episode_sums["swing_pos"] / env.cfg.control_dt
    assert torch.all(paid > 0.9) and torch.all(paid <= 1.0)
    env.close()


def test_actuated_sets_and_validation():
    assert [len(ACTUATED_SETS[k]) for k in ("legs", "legs_waist", "all")] == [12, 15, 29]
    with pytest.raises(Exception, match="actuated_joints"):
        EnvConfig(actuated_joints="arms")
    with pytest.raises(Exception, match="action_scale"):
        EnvConfig(actuated_joints="legs", action_scale=(0.25,) * 5)


def test_cli_overrides():
    cfg = cpu_walk()
    apply_override(cfg, "policy.init_std=0.8")
    apply_override(cfg, "env.rewards.stance_pos=0.0")
    assert cfg.policy.init_std == 0.8 and cfg.env.rewards.stance_pos == 0.0
    with pytest.raises(Exception, match="no field"):
        apply_override(cfg, "policy.nonsense=1")
    # A frozen section is replaced by a validated copy; its other fields are kept
    terrain = cpu_terrain()
    before = terrain.env.consistency
    apply_override(terrain, "env.consistency.swing_rise_gain=0.5")
    assert terrain.env.consistency.swing_rise_gain == 0.5
    assert terrain.env.consistency.foot_toe_m == before.foot_toe_m > 0
    with pytest.raises(ConfigError, match="swing_rise_gain"):
        apply_override(terrain, "env.consistency.swing_rise_gain=-1.0")
    # A bool field takes true/false in any case and nothing else; a number field a number:
    # `=true` once stored the string "true" (truthy, and "false" too)
    for raw, want in (("true", True), ("False", False), ("TRUE", True)):
        apply_override(terrain, f"env.consistency.com_follows_footsteps={raw}")
        assert terrain.env.consistency.com_follows_footsteps is want
    for bad in ("env.consistency.com_follows_footsteps=yes",
                "env.consistency.com_follows_footsteps=1",
                "env.consistency.swing_rise_gain=high", "env.num_envs=2.5"):  # fmt: skip
        with pytest.raises(ConfigError, match="expects"):
            apply_override(terrain, bad)
    apply_override(terrain, "env.consistency.swing_rise_gain=1")
    assert isinstance(terrain.env.consistency.swing_rise_gain, float)


def test_contact_schedule_golden():
    contact = torch.tensor([[True, True], [True, False], [False, True], [True, True]])
    stance_left = torch.tensor([True, True, True, True])
    frac = torch.tensor([0.5, 0.5, 0.5, 0.05])
    r = rewards.contact_schedule(contact, stance_left, frac, (0.15, 0.85))
    # mid-swing, both down: stance ok 0.5 + swing down 0 = 0.5; textbook step: 1.0;
    # stance foot up, swing down: 0; near lift-off both down is fine: 1.0.
    assert torch.allclose(r, torch.tensor([0.5, 1.0, 0.0, 1.0]))


def _mirror_state(qpos: torch.Tensor, qvel: torch.Tensor, perm, sign):
    """The G1 state reflected in the base's x-z plane (y -> -y): base position and linear
    velocity, quaternion ``(w, -x, y, -z)``, body angular velocity ``(-wx, wy, -wz)``, joints
    by the mirror permutation and signs."""
    q, v = qpos.clone(), qvel.clone()
    q[:, 1] = -q[:, 1]
    q[:, 4], q[:, 6] = -q[:, 4], -q[:, 6]
    v[:, 1] = -v[:, 1]
    v[:, 3], v[:, 5] = -v[:, 3], -v[:, 5]
    q[:, 7:], v[:, 6:] = sign * qpos[:, 7:][:, perm], sign * qvel[:, 6:][:, perm]
    return q, v


def test_observation_of_the_mirrored_state_is_the_mirrored_observation():
    import dataclasses

    from training.symmetry import LayoutMirror, joint_mirror

    env = _legs_env()
    env.cfg.observations.noise = False
    env.cfg.randomization.enabled = False
    with torch.inference_mode():
        for _ in range(7):  # mid-step, moving, with a stance switch behind
            env.step(0.5 * torch.randn(4, 12))
        env.joint_offset.zero_()
        ids = torch.arange(4)
        qpos, qvel = env.backend.qpos.clone(), env.backend.qvel.clone()
        env.set_state(ids, qpos, qvel)  # sensors of exactly this state
        obs = env.observe()["policy"].clone()
        perm, sign = joint_mirror(g1.JOINT_NAMES)
        qm, vm = _mirror_state(qpos, qvel, torch.tensor(perm), torch.tensor(sign).double())
        g = env.gait
        flip = lambda p: p * p.new_tensor([1.0, -1.0, 1.0])  # noqa: E731
        env.gait = dataclasses.replace(
            g, stance_left=~g.stance_left, stance_pos_w=flip(g.stance_pos_w),
            stance_yaw_w=-g.stance_yaw_w, swing_start_pos_w=flip(g.swing_start_pos_w),
            swing_start_yaw_w=-g.swing_start_yaw_w,
        )  # fmt: skip
        env.command = env.command * env.command.new_tensor([1.0, -1.0, -1.0])
        perm_a, sign_a = joint_mirror(env.actuated_joint_names)
        env.actions = torch.tensor(sign_a) * env.actions[:, perm_a]
        env.set_state(ids, qm, vm)  # the outputs and the reference of the mirrored gait
        obs_m = env.observe()["policy"].clone()
    env.close()
    mirror = LayoutMirror(env.policy_layout(), env.actuated_joint_names)
    torch.testing.assert_close(obs_m, mirror(obs), atol=1e-5, rtol=0)


def test_heading_target_integrates_the_command_within_its_lag(legs_env):
    c = legs_env.consts
    dt, lag = c.cfg.control_dt, c.cfg.rewards.heading_lag_rad
    heading = torch.tensor([0.0, 0.0, 3.1])
    command = torch.tensor([[0.0, 0.0, 0.5], [0.0, 0.0, 0.5], [0.0, 0.0, 0.5]])
    # Yaw on target, yaw far behind (a push), and a target across the +-pi seam.
    yaw = torch.tensor([0.0, -2.0, -3.1])
    got = step_graphs.heading_target(c, heading, command, yaw)
    # 0 + 0.5 * 0.02 = 0.01; far behind: pulled to yaw + lag; 3.1 + 0.01 is 0.0932 rad from
    # -3.1 across the seam (2 pi - 6.21), inside the lag: kept as is.
    torch.testing.assert_close(got[:2], torch.tensor([0.5 * dt, -2.0 + lag]))
    torch.testing.assert_close(torch.remainder(got[2], 2 * math.pi), torch.tensor(3.1 + 0.5 * dt))
    assert "track_heading" in legs_env.episode_sums
