"""Sim-to-sim runner: sidecar parsing, observation terms, a zero-action rollout and parity of
the observation (and joint targets) with the training env on the same state."""

from __future__ import annotations

import dataclasses
import json
import math

import mujoco
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchref import deploy
from torchref.exceptions import CheckpointError, ConfigError
from torchref.gait import GaitState
from torchref.robots.g1_scene import model_info
from training.export import export_onnx
from training.networks import DepthMLPModel

DIST = {"class_name": "GaussianDistribution", "init_std": 1.0, "std_type": "scalar"}


def _layout(n: int) -> list[dict]:
    return [
        {"name": "base_ang_vel_b", "size": 3, "scale": 0.25},
        {"name": "projected_gravity_b", "size": 3, "scale": 1.0},
        {"name": "joint_pos_minus_default", "size": n, "scale": 1.0},
        {"name": "joint_vel", "size": n, "scale": 0.05},
        {"name": "last_action", "size": n, "scale": 1.0},
        {"name": "command_vx_vy_wz", "size": 3, "scale": 1.0},
        {"name": "gait_phase_sin_cos", "size": 2, "scale": 1.0},
    ]


@pytest.fixture(scope="module")
def model():
    return deploy.scene_model(0.005)


@pytest.fixture(scope="module")
def new_sidecar(model) -> dict:
    """The new-format sidecar of a legs-only policy (waist and arms held)."""
    info = model_info(model)
    names = list(info.joint_names)
    default = info.default_qpos[7:].copy()
    default[12:] = 0.0  # the env's nominal upper body
    return {
        "variant": "test",
        "joint_names": names[:12],
        "all_joint_names": names,
        "default_joint_pos": default.tolist(),
        "action_scale": [0.25] * 12,
        "kp": info.kp.tolist(),
        "kd": info.kd.tolist(),
        "control_dt": 0.02,
        "physics_dt": 0.005,
        "decimation": 4,
        "held_joints": {
            "names": names[12:],
            "rule": "default; shoulder pitch on the reference arm_pitch",
            "arm_pitch_joints": list(deploy.ARM_PITCH_JOINTS),
        },
        "observation_layout": _layout(12),
        "action_clip": 10.0,
        "gait": {"T": 0.4, "first_stance_left": False, "clock": "..."},
        "reference": {"z0": 0.75, "T": 0.4, "step_width": 0.24, "cmd_min": [-0.5, -0.4, -1.0]},
        "terminations": {"fall_height_m": 0.5, "max_tilt_rad": 0.8},
        "depth": {"enabled": False},
    }


@pytest.fixture(scope="module")
def old_sidecar(model) -> dict:
    """What the exporter wrote before the joint subset: all 29 joints, a scalar scale."""
    info = model_info(model)
    return {
        "joint_names": list(info.joint_names),
        "default_joint_pos": info.default_qpos[7:].tolist(),
        "action_scale": 0.25,
        "kp": info.kp.tolist(),
        "kd": info.kd.tolist(),
        "control_dt": 0.02,
        "observation_layout": _layout(29),
        "depth": {"shape": [1, 26, 30], "enabled": False},
        "variant": "old",
    }


def _zero_policy(path, sidecar: dict):
    """A zero-weight MLP actor (action 0: the default pose PD-held) exported with its sidecar."""
    n_prop = sum(e["size"] for e in sidecar["observation_layout"])
    obs = TensorDict({"proprio": torch.zeros(2, n_prop)}, batch_size=[2])
    n_a = len(sidecar["joint_names"])
    kw = {"hidden_dims": [16], "obs_normalization": True, "distribution_cfg": DIST}
    actor = DepthMLPModel(obs, {"actor": ["proprio"]}, "actor", n_a, **kw)
    with torch.no_grad():
        for p in actor.mlp.parameters():
            p.zero_()
    export_onnx(actor.eval(), path)
    path.with_suffix(".json").write_text(json.dumps(sidecar))
    return path


@pytest.fixture(scope="module")
def zero_policy(tmp_path_factory, new_sidecar):
    return _zero_policy(tmp_path_factory.mktemp("zero") / "policy.onnx", new_sidecar)


# --- 1. sidecar parsing ---------------------------------------------------------------------


def test_parse_new_and_old_sidecar(new_sidecar, old_sidecar):
    new = deploy.parse_interface(new_sidecar)
    assert new.num_actions == 12 and new.num_proprio == 3 + 3 + 3 * 12 + 3 + 2
    assert len(new.held_joint_names) == 17 and new.arm_pitch_joint_names == deploy.ARM_PITCH_JOINTS
    assert (new.decimation, new.physics_dt, new.reference.T) == (4, 0.005, 0.4)
    assert new.reference.cmd_min == (-0.5, -0.4, -1.0)  # JSON lists become tuples
    assert (new.fall_height_m, new.max_tilt_rad) == (0.5, 0.8)
    old = deploy.parse_interface(old_sidecar)
    assert old.num_actions == 29 and old.all_joint_names == old.joint_names
    np.testing.assert_array_equal(old.action_scale, np.full(29, 0.25))
    assert old.held_joint_names == () and old.arm_pitch_joint_names == ()
    assert (old.decimation, old.physics_dt, old.reference.T, old.first_stance_left) == (
        4, 0.005, 0.4, False,
    )  # fmt: skip


def _edited(d: dict, **changes) -> dict:
    d = json.loads(json.dumps(d))
    d.update(changes)
    return d


def test_bad_sidecars_raise_typed_errors(tmp_path, new_sidecar, zero_policy):
    lay = _layout(12)
    with pytest.raises(ConfigError, match="unknown observation term 'base_lin_vel'"):
        deploy.parse_interface(
            _edited(new_sidecar, observation_layout=[{"name": "base_lin_vel", "size": 3}, *lay])
        )
    lay[2] = {"name": "joint_pos_minus_default", "size": 29, "scale": 1.0}
    with pytest.raises(ConfigError, match="size 29, expected 12"):
        deploy.parse_interface(_edited(new_sidecar, observation_layout=lay))
    with pytest.raises(ConfigError, match="depth"):
        deploy.parse_interface(_edited(new_sidecar, depth={"enabled": True}))
    with pytest.raises(ConfigError, match="unknown fields"):
        deploy.parse_interface(_edited(new_sidecar, reference={"z_0": 0.7}))
    with pytest.raises(ConfigError, match="decimation"):
        deploy.parse_interface(_edited(new_sidecar, decimation=5))
    with pytest.raises(CheckpointError, match="no ONNX"):
        deploy.load_interface(tmp_path / "missing.onnx")
    # Layout sizes that do not add up to the ONNX input: drop the command term.
    short = _edited(new_sidecar, observation_layout=_layout(12)[:5] + _layout(12)[6:])
    path = tmp_path / "policy.onnx"
    path.write_bytes(zero_policy.read_bytes())
    path.with_suffix(".json").write_text(json.dumps(short))
    with pytest.raises(CheckpointError, match="adds up to 44 but the ONNX input has 47"):
        deploy.load_interface(path)
    path.with_suffix(".json").unlink()
    with pytest.raises(CheckpointError, match="no sidecar"):
        deploy.load_interface(path)
    model = deploy.scene_model(0.005)
    bad_joint = _edited(
        new_sidecar, joint_names=["left_hip_pitch"] + new_sidecar["joint_names"][1:]
    )
    with pytest.raises(ConfigError):
        deploy.observation(deploy.parse_interface(bad_joint), model, mujoco.MjData(model),
                            GaitState.standing(1, deploy.parse_interface(new_sidecar).reference),
                            np.zeros((1, 12)), np.zeros(3))  # fmt: skip


# --- 2. observation terms -------------------------------------------------------------------


def test_observation_terms_golden(model, new_sidecar):
    spec = deploy.parse_interface(new_sidecar)
    datas = [mujoco.MjData(model) for _ in range(4)]
    legs = [int(model.joint(j).qposadr[0]) for j in spec.joint_names]
    leg_dofs = [int(model.joint(j).dofadr[0]) for j in spec.joint_names]
    for d in datas:
        mujoco.mj_resetDataKeyframe(model, d, model.key("knees_bent").id)
        d.qpos[legs] = spec.default_joint_pos[:12] + 0.1
        d.qvel[leg_dofs] = 2.0
        d.qvel[3:6] = (0.4, -0.8, 1.2)  # body-frame angular velocity
    th = 0.3  # pitch of episode 1 about y: R^T (0, 0, -1) = (sin th, 0, -cos th)
    datas[1].qpos[3:7] = (math.cos(th / 2), 0.0, math.sin(th / 2), 0.0)
    datas[2].qpos[3:7] = (math.cos(1.0), 0.0, 0.0, math.sin(1.0))  # pure yaw: still (0, 0, -1)
    for d in datas:
        mujoco.mj_forward(model, d)
    T = 0.4
    gait = GaitState.standing(
        4, spec.reference,
        stance_left=torch.tensor([False, True, False, True]),
        phase_time=torch.tensor([0.0, 0.0, T / 2, T / 2]),
    )  # fmt: skip
    last = np.tile(np.linspace(-1, 1, 12, dtype=np.float32), (4, 1))
    o = deploy.observation(spec, model, datas, gait, last, np.array([0.3, -0.1, 0.5]))
    assert o.shape == (4, 47) and o.dtype == np.float32
    np.testing.assert_allclose(o[:, 0:3], np.tile([0.1, -0.2, 0.3], (4, 1)), atol=1e-6)  # x 0.25
    np.testing.assert_allclose(o[[0, 2, 3], 3:6], np.tile([0.0, 0.0, -1.0], (3, 1)), atol=1e-6)
    np.testing.assert_allclose(o[1, 3:6], [math.sin(th), 0.0, -math.cos(th)], atol=1e-6)
    np.testing.assert_allclose(o[:, 6:18], 0.1, atol=1e-6)
    np.testing.assert_allclose(o[:, 18:30], 2.0 * 0.05, atol=1e-6)
    np.testing.assert_allclose(o[:, 30:42], last)
    np.testing.assert_allclose(o[:, 42:45], np.tile([0.3, -0.1, 0.5], (4, 1)), atol=1e-7)
    # a = 2 pi (t + T s) / (2 T), T = 0.4:
    #   t = 0,   right stance: a = 0        -> (sin, cos) = (0, 1)
    #   t = 0,   left stance:  a = 2 pi 0.4 / 0.8 = pi       -> (0, -1)
    #   t = T/2, right stance: a = 2 pi 0.2 / 0.8 = pi / 2   -> (1, 0)
    #   t = T/2, left stance:  a = 2 pi 0.6 / 0.8 = 3 pi / 2 -> (-1, 0)
    np.testing.assert_allclose(o[:, 45:47], [[0, 1], [0, -1], [1, 0], [-1, 0]], atol=1e-6)
    # The same state given as (qpos, qvel) arrays.
    qpos, qvel = np.stack([d.qpos for d in datas]), np.stack([d.qvel for d in datas])
    o2 = deploy.observation(spec, model, (qpos, qvel), gait, last, np.array([0.3, -0.1, 0.5]))
    np.testing.assert_array_equal(o, o2)


# --- 3. a zero-action policy from the standing start ----------------------------------------


def test_zero_policy_stands_for_a_second_and_clock_switches(zero_policy, tmp_path):
    report = deploy.evaluate(zero_policy, {"vx0": (0.0, 0.0, 0.0)}, episodes=2, duration_s=1.0,
                              record=True, nthread=1)  # fmt: skip
    (r,) = report.results
    assert r.fall_rate == 0.0 and r.survival_time_s == pytest.approx(1.0)
    assert r.num_cycles == 0 and math.isnan(r.abs_err_v[0])  # no cycle after the 2 s warm-up
    assert 0.0 < r.swing_foot_err_m < 0.2 and 0.0 < r.com_err_m < 0.3
    rec = report.recordings["vx0"]
    assert rec.qpos.shape == (51, 36) and rec.actions.shape == (50, 12)
    np.testing.assert_array_equal(rec.actions, 0.0)
    # Upright: pelvis above the fall height, tilt below the limit at every recorded step.
    assert (rec.qpos[:, 2] > 0.5).all()
    x, y = rec.qpos[:, 4], rec.qpos[:, 5]
    assert (np.arccos(1 - 2 * (x * x + y * y)) < 0.8).all()
    # The stance flips every T = 20 control steps, right stance first.
    switches = np.flatnonzero(rec.stance_left[1:] != rec.stance_left[:-1]) + 1
    np.testing.assert_array_equal(switches, [20, 40])
    assert not rec.stance_left[0] and rec.stance_left[20] and not rec.stance_left[40]
    np.testing.assert_allclose(rec.phase_time[[0, 10, 20, 30]], [0.0, 0.2, 0.0, 0.2], atol=1e-5)
    assert "| vx0 (0.0, 0.0, 0.0) | 0.00 |" in report.table()
    d = json.loads(json.dumps(report.to_dict(), allow_nan=False))
    assert d["results"][0]["abs_err_v"] == [None, None, None]
    npz = np.load(report.save_npz(tmp_path / "run.npz"))
    np.testing.assert_array_equal(npz["vx0/qpos"], rec.qpos)


def test_cli_writes_json_and_record(zero_policy, tmp_path):
    from training.eval_cli import EvalArgs, run

    out, rec = tmp_path / "eval.json", tmp_path / "run.npz"
    run(EvalArgs(policy=str(zero_policy), episodes=1, duration_s=0.2, commands="vx0.3,0:0:0.2",
                 threads=1, out=str(out), record=str(rec)))  # fmt: skip
    d = json.loads(out.read_text())
    assert [r["name"] for r in d["results"]] == ["vx0.3", "0:0:0.2"]
    assert d["results"][1]["command"] == [0.0, 0.0, 0.2]
    assert set(np.load(rec).files) >= {"vx0.3/time", "0:0:0.2/ref_com_pos_w"}
    with pytest.raises(ConfigError, match="unknown command set"):
        deploy.parse_commands("vx9")


# --- 4. parity with the training env --------------------------------------------------------


def _env(actuated: str, offset: str = "default"):
    from training.config import EnvConfig
    from training.env import G1Env

    cfg = EnvConfig(num_envs=2, device="cpu")
    cfg.terrain.kind = "flat"
    cfg.observations.depth = False
    cfg.observations.noise = False
    cfg.randomization.enabled = False
    cfg.init_on_reference = False
    cfg.compile = False
    cfg.actuated_joints = actuated
    cfg.action_offset = offset
    return G1Env(cfg), cfg


def _sidecar_of(env, cfg) -> dict:
    """The sidecar ``torchref-export`` writes for ``env`` (the exporter's own code path)."""
    from training.config import TrainConfig
    from training.export_cli import interface_of

    return dataclasses.asdict(interface_of(env, TrainConfig(env=cfg)))


@pytest.mark.parametrize(
    ("actuated", "offset"), [("all", "default"), ("legs", "default"), ("legs", "reference")]
)
def test_observation_and_targets_match_training_env(actuated, offset):
    from training import step_graphs

    env, cfg = _env(actuated, offset)
    try:
        spec = deploy.parse_interface(_sidecar_of(env, cfg))
        model = deploy.scene_model(spec.physics_dt)
        datas = [mujoco.MjData(model) for _ in range(env.num_envs)]
        gen = torch.Generator().manual_seed(1)
        for _ in range(8):
            a = 0.3 * torch.randn(env.num_envs, env.num_actions, generator=gen)
            ref, base = env.ref, env.base_targets
            env.step(a)
            # The joint targets of this step, from the reference before it.
            want_t = step_graphs.joint_targets(env.consts, base, env.actions).numpy()
            got_t = deploy.joint_targets(spec, model, env.actions, ref)
            np.testing.assert_allclose(got_t, want_t, atol=1e-6)
            qpos, qvel = env.backend.qpos.numpy(), env.backend.qvel.numpy()
            for d, q, v in zip(datas, qpos, qvel):
                d.qpos[:], d.qvel[:] = q, v
                mujoco.mj_forward(model, d)
            got = deploy.observation(spec, model, datas, env.gait, env.actions, env.command)
            want = env.get_observations()["policy"].numpy()
            assert got.shape == want.shape == (env.num_envs, spec.num_proprio)
            np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)
    finally:
        env.close()
