"""The deployment on terrain: the sidecar's reference source, the height scan and the
terrain-consistent reference rebuilt from the scene match the training env; the fixed-terrain
evaluation runs from the sidecar alone."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from torchref import deploy
from torchref.deploy import terrain_eval
from torchref.exceptions import ConfigError
from training.obs_terms import terrain_policy_terms

FLAT_POLICY = Path(__file__).resolve().parents[1] / "policies" / "g1_flat_walk" / "policy.onnx"


def _terrain_env(policy_reference: str = "reward"):
    from training.config import EnvConfig
    from training.env import G1Env

    cfg = EnvConfig(num_envs=2, device="cpu")
    cfg.terrain.kind, cfg.terrain.num_levels = "stairs_down", 2
    cfg.terrain.step_height_m = (0.15, 0.15)
    cfg.observations.depth = False
    cfg.observations.noise = False
    cfg.observations.policy_terms = terrain_policy_terms()
    cfg.randomization.enabled = False
    cfg.init_on_reference = False
    cfg.compile = False
    cfg.actuated_joints, cfg.action_offset = "legs", "reference"
    cfg.consistent_reference = True
    cfg.policy_reference = policy_reference
    return G1Env(cfg), cfg


def _sidecar_of(env, cfg) -> dict:
    from training.config import TrainConfig
    from training.export_cli import interface_of

    return dataclasses.asdict(interface_of(env, TrainConfig(env=cfg)))


@pytest.fixture(scope="module")
def terrain_env():
    env, cfg = _terrain_env()
    yield env, cfg
    env.close()


def test_sidecar_names_the_reference_and_the_scan(terrain_env):
    env, cfg = terrain_env
    side = _sidecar_of(env, cfg)
    assert side["reference_source"]["kind"] == "terrain_consistent"
    assert side["reference_source"]["consistency"]["com_line"] == "reachable"
    scan = side["observation_layout"][-1]
    assert scan["name"] == "height_scan" and scan["size"] == 187
    assert scan["params"] == {"size": [17, 11], "spacing_m": 0.1, "offset_m": 0.75, "clip_m": 1.0}
    spec = deploy.parse_interface(side)
    assert spec.reference_kind == "terrain_consistent"
    assert spec.consistency == env.consistency


def test_unknown_reference_kinds_are_refused(terrain_env):
    env, cfg = terrain_env
    side = _sidecar_of(env, cfg)
    with pytest.raises(ConfigError, match="reference_source"):
        deploy.parse_interface({**side, "reference_source": {"kind": "learned"}})
    bad = {"kind": "terrain_consistent", "consistency": {"swing_apex": 1.0}}
    with pytest.raises(ConfigError, match="unknown fields"):
        deploy.parse_interface({**side, "reference_source": bad})
    scan = dict(side["observation_layout"][-1], params={"size": [17]})
    with pytest.raises(ConfigError, match="height_scan"):
        deploy.parse_interface({**side, "observation_layout": [*side["observation_layout"][:-1],
                                                                scan]})  # fmt: skip
    spec = deploy.parse_interface(side)
    no_index = deploy.SceneTerrain(env.heightfield.to("cpu"))
    with pytest.raises(ConfigError, match="foothold index"):
        deploy.policy_reference(spec, env.command, env.gait, no_index)


def test_observation_and_targets_match_the_env_on_stairs(terrain_env):
    from training import step_graphs

    env, cfg = terrain_env
    spec = deploy.parse_interface(_sidecar_of(env, cfg))
    terrain = deploy.SceneTerrain(env.heightfield, env.foothold_index)
    model = deploy.scene_model(spec.physics_dt)  # joint addresses only
    datas = [mujoco.MjData(model) for _ in range(env.num_envs)]
    gen = torch.Generator().manual_seed(1)
    for _ in range(6):
        a = 0.3 * torch.randn(env.num_envs, env.num_actions, generator=gen)
        base = env.base_targets
        env.step(a)
        # The reference the deployment rebuilds from the scene is the env's.
        ref = deploy.policy_reference(spec, env.command, env.gait, terrain)
        assert torch.allclose(ref.com_pos_w, env.ref.com_pos_w, atol=1e-6)
        assert torch.allclose(ref.swing_pos_w, env.ref.swing_pos_w, atol=1e-6)
        want_t = step_graphs.joint_targets(env.consts, base, env.actions).numpy()
        assert want_t.shape == (env.num_envs, 29)
        qpos, qvel = env.backend.qpos.numpy(), env.backend.qvel.numpy()
        for d, q, v in zip(datas, qpos, qvel, strict=True):
            d.qpos[:], d.qvel[:] = q, v
        got = deploy.observation(spec, model, datas, env.gait, env.actions, env.command, terrain)
        want = env.get_observations()["policy"].numpy()
        np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)
    # The envs stand on the tile's flat platform, 0.9 m below the plane z = 0 (six 0.15 m
    # risers): the scan reads the pelvis above that platform, not above z = 0.
    assert np.abs(got[:, -187:]).max() < 0.2
    assert float(env.heightfield.height_at(env.backend.qpos[:, :2].float()).max()) < -0.8


def test_reward_only_arm_deploys_on_the_flat_reference():
    """Table III's third arm: the rewards track the terrain-consistent reference, the offset
    and the observations read the flat one, and the sidecar names only the latter."""
    from torchref.reference import flat_reference
    from training import step_graphs

    env, cfg = _terrain_env(policy_reference="flat")
    spec = deploy.parse_interface(_sidecar_of(env, cfg))
    assert spec.reference_kind == "flat"
    model = deploy.scene_model(spec.physics_dt)
    datas = [mujoco.MjData(model) for _ in range(env.num_envs)]
    terrain = deploy.SceneTerrain(env.heightfield, env.foothold_index)
    for _ in range(12):
        env.step(torch.zeros(env.num_envs, env.num_actions))
        flat = flat_reference(env.command, env.gait, env.cfg.reference)
        want_base = step_graphs.base_targets(env.consts, flat)
        assert torch.allclose(env.base_targets, want_base, atol=1e-6)
        qpos, qvel = env.backend.qpos.numpy(), env.backend.qvel.numpy()
        for d, q, v in zip(datas, qpos, qvel, strict=True):
            d.qpos[:], d.qvel[:] = q, v
        got = deploy.observation(spec, model, datas, env.gait, env.actions, env.command, terrain)
        np.testing.assert_allclose(got, env.get_observations()["policy"].numpy(), atol=1e-5,
                                   rtol=0)  # fmt: skip
    # A stance foot 0.15 m before the first 0.15 m riser (1.7 m from the tile centre), walking
    # at it: the reward's reference puts the step on the next tread, the policy's keeps it at
    # the stance sole's height (the measured sole stands ~1 mm above the platform).
    centre = env.consts.origins_w[env.levels, env.consts.cols]
    stance = torch.cat(
        [centre[:, :2] + torch.tensor([1.55, 0.0]), env.gait.stance_pos_w[:, 2:]], -1
    )
    gait = dataclasses.replace(env.gait, phase_time=torch.full((2,), 0.2), stance_pos_w=stance,
                               stance_yaw_w=torch.zeros(2))  # fmt: skip
    cmd = torch.tensor([[0.6, 0.0, 0.0]]).expand(2, -1)
    ours = step_graphs.reference(env.consts, cmd, gait)
    policy = step_graphs.policy_reference(env.consts, cmd, gait, ours)
    rise = ours.step_target_pos_w[:, 2] - policy.step_target_pos_w[:, 2]
    assert torch.allclose(rise, torch.full((2,), 0.15), atol=2e-3)
    flat = flat_reference(cmd, gait, env.cfg.reference)
    assert torch.equal(policy.step_target_pos_w, flat.step_target_pos_w)
    env.close()


def test_terrain_eval_runs_the_flat_policy_on_a_flight():
    results = terrain_eval.evaluate_terrains(FLAT_POLICY, ["stairs_up_0.10"], episodes=2,
                                             duration_s=2.0, nthread=1)  # fmt: skip
    (r,) = results
    assert r.terrain == "stairs_up_0.10" and r.episodes == 2
    assert 0.0 <= r.fall_rate <= 1.0 and r.success_rate == 0.0  # 2 s cannot reach 4.8 m
    assert np.isfinite(r.foot_err_m) or r.falls == 2
    assert "stairs_up_0.10" in terrain_eval.table(results)
    with pytest.raises(ConfigError, match="unknown terrains"):
        terrain_eval.evaluate_terrains(FLAT_POLICY, ["moon"])


TERRAIN_POLICY = FLAT_POLICY.parents[1] / "g1_terrain_scan" / "policy.onnx"
FOUR_STEPS_UP = {"up_0.10": terrain_eval.TerrainCase("stairs_down", step_height_m=0.10, size_m=6.4)}


def test_the_second_error_pair_is_against_the_terrain_consistent_reference():
    """Table III's extra column: a terrain-consistent policy's own reference is the consistent
    one (both pairs equal); a flat-reference policy walking up to a riser is measured against
    a reference that steps onto the tread, which its own does not (the pairs differ)."""
    run = dict(names=["up_0.10"], episodes=2, duration_s=4.0, nthread=1, cases=FOUR_STEPS_UP)
    (ours,) = terrain_eval.evaluate_terrains(TERRAIN_POLICY, **run)
    assert (ours.foot_err_consistent_m, ours.com_err_consistent_m) == (
        ours.foot_err_m, ours.com_err_m)  # fmt: skip
    (flat,) = terrain_eval.evaluate_terrains(FLAT_POLICY, **run)
    assert np.isfinite(flat.foot_err_consistent_m) and np.isfinite(flat.com_err_consistent_m)
    assert abs(flat.foot_err_consistent_m - flat.foot_err_m) > 1e-3  # the footsteps differ
    # The CoM line rises only after the first riser: by 4 s it has barely started to.
    assert flat.com_err_consistent_m != flat.com_err_m


def _yawed(yaw: list[float]) -> np.ndarray:
    y = np.asarray(yaw)
    qpos = np.zeros((len(y), 7))
    qpos[:, 3], qpos[:, 6] = np.cos(y / 2), np.sin(y / 2)  # wxyz about z
    return qpos


def test_heading_command_turns_toward_the_flight_and_saturates():
    # -k wrap(yaw) with k = 0.5: yaw 0.3 -> -0.15, yaw -0.2 -> +0.1; yaw 3.0 -> -1.5, clipped
    # to -0.4; yaw 3.3 wraps to 3.3 - 2 pi = -2.98 -> +1.49, clipped to +0.4 (the short way)
    wz = terrain_eval.heading_command(_yawed([0.3, -0.2, 3.0, 3.3, 0.0]), 0.5, 0.4)
    np.testing.assert_allclose(wz, [-0.15, 0.1, -0.4, 0.4, 0.0], atol=1e-12)
    with pytest.raises(ConfigError, match="heading_gain"):
        terrain_eval.evaluate_terrains(FLAT_POLICY, ["flat"], heading_gain=-1.0)


def test_heading_hold_keeps_the_yaw_rate_command_toward_the_flight():
    """With the heading held, a robot started 0.1 rad off the flight's axis is turned back."""
    run = dict(names=["up_0.10"], episodes=2, duration_s=3.0, nthread=1, cases=FOUR_STEPS_UP,
               seed=3)  # fmt: skip
    recs_free, recs_hold = {}, {}
    terrain_eval.evaluate_terrains(FLAT_POLICY, **run, recordings=recs_free)
    terrain_eval.evaluate_terrains(FLAT_POLICY, **run, recordings=recs_hold, heading_gain=1.0)
    free, hold = recs_free["up_0.10"], recs_hold["up_0.10"]
    assert (free.command_wz == 0).all()
    # Each recorded command is the controller's output at that step's yaw (gain 1, limit: the
    # sidecar's largest yaw rate), and it is not idle: the start is off the axis
    limit = deploy.load_interface(FLAT_POLICY).reference.cmd_max[2]
    want = np.clip(-hold.pelvis_yaw_w[1:], -limit, limit)
    np.testing.assert_allclose(hold.command_wz[1:], want, atol=1e-6)
    assert np.abs(hold.command_wz[1:]).max() > 0.01
    # and it turns the robot back toward the axis: the mean |yaw| over the last second is
    # smaller held than free
    assert np.abs(hold.pelvis_yaw_w[-50:]).mean() < np.abs(free.pelvis_yaw_w[-50:]).mean()
