"""Joint-space feedforward of the reference: leg IK that MuJoCo's own kinematics confirms, a
standing pose at a zero command, left/right symmetry, and the env's reference action offset."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest
import torch

from torchref.exceptions import ConfigError
from torchref.feedforward import (
    FeedforwardConfig,
    driven_targets,
    reference_leg_joints,
    zero_action_targets,
)
from torchref.gait import GaitState
from torchref.ik import reference_ik_target
from torchref.kinematics import G1Kinematics
from torchref.reference import ReferenceConfig, flat_reference
from torchref.robots import g1
from torchref.robots.g1_scene import build_model


def _walking_reference(B: int, device, dtype=torch.float32, seed: int = 0):
    """References over the ``cpu_walk`` command box at random phases and stance sides."""
    gen = torch.Generator().manual_seed(seed)
    u = torch.rand(B, 5, generator=gen, dtype=dtype)
    cmd = torch.stack([1.2 * u[:, 0] - 0.4, 0.6 * u[:, 1] - 0.3, 1.2 * u[:, 2] - 0.6], -1)
    cfg = ReferenceConfig()
    gait = GaitState.standing(
        B, cfg, stance_left=u[:, 3] > 0.5, phase_time=0.399 * u[:, 4], dtype=dtype
    )
    gait = GaitState(*(t.to(device) for t in (
        gait.phase_time, gait.stance_left, gait.stance_pos_w, gait.stance_yaw_w,
        gait.swing_start_pos_w, gait.swing_start_yaw_w)))  # fmt: skip
    return flat_reference(cmd.to(device), gait, cfg)


def test_mujoco_kinematics_puts_the_soles_on_the_reference(device):
    ref = _walking_reference(64, device)
    q_legs = reference_leg_joints(G1Kinematics(dtype=torch.float32, device=device), ref)
    assert q_legs.shape == (64, 12) and torch.isfinite(q_legs).all()
    target = reference_ik_target(ref)
    # MuJoCo, not the solver's own chain, re-measures where the soles end up.
    model = build_model()
    data = mujoco.MjData(model)
    sites = [model.site(n).id for n in ("left_sole", "right_sole")]
    lo, hi = model.jnt_range[1:13, 0], model.jnt_range[1:13, 1]
    exact, at_limit = [], []
    for b in range(64):
        data.qpos[:] = model.key("knees_bent").qpos
        data.qpos[:3] = target.pelvis_pos_w[b].cpu().numpy()
        mujoco.mju_mat2Quat(data.qpos[3:7], target.pelvis_rot_w[b].cpu().double().numpy().ravel())
        data.qpos[7:19] = q_legs[b].cpu().numpy()
        data.qpos[19:] = 0.0
        mujoco.mj_kinematics(model, data)
        q = data.qpos[7:19]
        for side, s in enumerate(sites):
            dp = np.linalg.norm(data.site_xpos[s] - target.sole_pos_w[b, side].cpu().numpy())
            R = (
                data.site_xmat[s].reshape(3, 3)
                @ target.sole_rot_w[b, side].cpu().double().numpy().T
            )
            da = np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))
            leg = slice(6 * side, 6 * side + 6)
            limited = np.any(np.minimum(q[leg] - lo[leg], hi[leg] - q[leg]) < 1e-4)
            (at_limit if limited else exact).append((dp, da))
    exact, at_limit = np.array(exact), np.array(at_limit).reshape(-1, 2)
    # Exact wherever no joint is on its limit (float32: 0.1 mm, 1 mrad); a backward-sideways
    # step puts the ankle pitch on its -0.873 rad limit, which leaves that sole ~1 mm and
    # ~0.02 rad short: the closest reachable pose, not a failure.
    assert len(exact) > 0.9 * 128
    assert exact[:, 0].max() < 1e-4 and exact[:, 1].max() < 1e-3
    assert len(at_limit) == 0 or (at_limit[:, 0].max() < 5e-3 and at_limit[:, 1].max() < 0.05)


def test_zero_command_at_phase_zero_is_a_symmetric_stance():
    cfg = ReferenceConfig()
    gait = GaitState.standing(1, cfg)
    ref = flat_reference(torch.zeros(1, 3), gait, cfg)
    q = reference_leg_joints(G1Kinematics(dtype=torch.float32), ref)[0]
    left, right = q[:6], q[6:]
    # Mirror of a leg: pitch-type joints (hip pitch, knee, ankle pitch) equal, roll and yaw
    # negated. Both feet on the ground under a pelvis z0 = 0.75 m up: knees bent.
    mirror = torch.tensor([1.0, -1.0, -1.0, 1.0, 1.0, -1.0])
    assert torch.allclose(left, mirror * right, atol=2e-3)
    assert 0.2 < float(left[3]) < 1.5


def test_mirrored_reference_gives_mirrored_legs():
    """Left stance at (vx, vy, wz) mirrors right stance at (vx, -vy, -wz)."""
    cfg = ReferenceConfig()
    kin = G1Kinematics(dtype=torch.float64)
    cmd = torch.tensor([[0.4, 0.15, 0.3]], dtype=torch.float64)
    phase = torch.tensor([0.13], dtype=torch.float64)
    refs = []
    for sign, left in ((1.0, True), (-1.0, False)):
        gait = GaitState.standing(1, cfg, stance_left=torch.tensor([left]), phase_time=phase,
                                  dtype=torch.float64)  # fmt: skip
        refs.append(
            flat_reference(cmd * torch.tensor([1.0, sign, sign], dtype=cmd.dtype), gait, cfg)
        )
    ff = FeedforwardConfig(iterations=20)
    qa, qb = (reference_leg_joints(kin, r, ff)[0] for r in refs)
    mirror = torch.tensor([1.0, -1.0, -1.0, 1.0, 1.0, -1.0], dtype=torch.float64)
    assert torch.allclose(qa[:6], mirror * qb[6:], atol=1e-4)
    assert torch.allclose(qa[6:], mirror * qb[:6], atol=1e-4)


def test_out_of_reach_pelvis_gives_finite_angles():
    cfg = ReferenceConfig()
    ref = flat_reference(torch.zeros(2, 3), GaitState.standing(2, cfg), cfg)
    ref = dataclasses.replace(ref, com_pos_w=ref.com_pos_w + torch.tensor([0.0, 0.0, 1.0]))
    q = reference_leg_joints(G1Kinematics(dtype=torch.float32), ref)  # the pelvis 1 m too high
    assert torch.isfinite(q).all()


def test_feedforward_config_is_checked():
    cfg = ReferenceConfig()
    ref = flat_reference(torch.zeros(1, 3), GaitState.standing(1, cfg), cfg)
    with pytest.raises(ConfigError, match="iterations"):
        reference_leg_joints(G1Kinematics(), ref, FeedforwardConfig(iterations=0))


def _legs_env(offset: str):
    from training.config import cpu_walk
    from training.env import G1Env

    cfg = cpu_walk().env
    cfg.num_envs, cfg.compile = 4, False
    cfg.sim.num_model_variants, cfg.sim.nthread = 1, 2
    cfg.randomization.enabled, cfg.observations.noise = False, False
    cfg.action_offset = offset
    return G1Env(cfg)


def test_reference_offset_drives_the_legs_from_the_feedforward():
    from training import step_graphs

    env = _legs_env("reference")
    try:
        want = reference_leg_joints(env.kin, env.ref, env.cfg.feedforward)
        assert torch.allclose(env.base_targets[:, :12], want, atol=1e-6)
        a = torch.ones(4, 12)
        targets = step_graphs.joint_targets(env.consts, env.base_targets, a)
        assert torch.allclose(targets[:, :12], want + 0.25 * a, atol=1e-6)
        # The policy observes q_ff - default as its last 12 inputs.
        layout = env.policy_layout()
        assert layout[-1]["name"] == "feedforward_minus_default"
        obs = env.get_observations()["policy"]
        assert obs.shape[1] == 47 + 12
        assert torch.allclose(obs[:, -12:], want - env.default_joint_pos[:12], atol=1e-6)
    finally:
        env.close()


def test_unknown_action_offset_is_refused():
    from training.config import EnvConfig

    with pytest.raises(ConfigError, match="action_offset"):
        EnvConfig(action_offset="ik")
    assert g1.JOINT_NAMES[0] == "left_hip_pitch_joint"  # the IK's output order


def test_zero_action_targets_in_a_permuted_hinge_order(device):
    """The targets of a zero action do not depend on the hinge order they are written in: a
    deployment whose sidecar lists the hinges reversed gets the env's targets, reversed."""
    ref = _walking_reference(8, device)
    kin = G1Kinematics(dtype=torch.float32, device=device)
    default = torch.linspace(-0.5, 0.5, g1.NU, device=device)
    arms = torch.tensor([g1.JOINT_NAMES.index(n) for n in g1.SHOULDER_PITCH_JOINTS], device=device)
    legs = torch.arange(12, device=device)
    q = zero_action_targets(default, ref, kin, FeedforwardConfig(), arms, legs)
    rev = torch.arange(g1.NU - 1, -1, -1, device=device)  # position i holds hinge NU-1-i
    q_rev = zero_action_targets(default[rev], ref, kin, FeedforwardConfig(), rev[arms], rev[legs])
    assert torch.allclose(q_rev, q[:, rev])
    assert torch.allclose(q[:, :12], reference_leg_joints(kin, ref))
    assert torch.allclose(q[:, arms], ref.arm_pitch)
    others = torch.ones(g1.NU, dtype=torch.bool, device=device)
    others[legs], others[arms] = False, False
    assert torch.equal(q[:, others], default[others].expand(8, -1))
    with pytest.raises(ConfigError, match="kinematics"):
        zero_action_targets(default, ref, None, FeedforwardConfig(), arms, legs)


def test_driven_targets_golden():
    base = torch.zeros(1, 4)
    a = torch.tensor([[1.0, -2.0]])
    # driven hinges 1 and 3: 0 + 0.25 * 1 = 0.25 and 0 + 0.5 * (-2) = -1.0; 0 and 2 held at base
    q = driven_targets(base, a, torch.tensor([1, 3]), torch.tensor([0.25, 0.5]))
    assert torch.equal(q, torch.tensor([[0.0, 0.25, 0.0, -1.0]]))
