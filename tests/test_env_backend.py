"""C MuJoCo rollout backend: parity with mj_step, divergence flagged per env, model variants."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from torchref.exceptions import ConfigError, ShapeError
from torchref.robots.g1_scene import build_model, model_info, sensor_slices
from torchref.terrain.generator import TerrainType, generate, single_config
from training.backends.mujoco_rollout import MujocoRolloutBackend, model_pool


@pytest.fixture(scope="module")
def flat():
    m = build_model()
    return m, model_info(m)


def _start(info, B):
    q = torch.tensor(info.default_qpos).repeat(B, 1)
    q[:, 2] = info.standing_height
    return q, torch.zeros(B, 35, dtype=torch.float64)


def test_matches_plain_mj_step(flat):
    m, info = flat
    B = 3
    be = MujocoRolloutBackend(m, B, decimation=4, nthread=2)
    q, v = _start(info, B)
    v[:, 0] = torch.tensor([0.0, 0.3, -0.2])
    be.set_state(torch.arange(B), q, v)
    target = q[:, 7:] + 0.05
    for _ in range(2):
        assert not be.step(target).any()
    # Independent path: one MjData per env stepped by mj_step with the same held control.
    sl = sensor_slices(m)["left_foot_pos"]
    for i in range(B):
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:] = q[i].numpy(), v[i].numpy()
        d.ctrl[:] = target[i].numpy()
        for _ in range(2):
            # rollout starts every call from the full-physics state alone: no solver warm start.
            d.qacc_warmstart[:] = 0.0
            for _ in range(4):
                mujoco.mj_step(m, d)
        np.testing.assert_allclose(be.qpos[i].numpy(), d.qpos, atol=1e-9)
        np.testing.assert_allclose(be.qvel[i].numpy(), d.qvel, atol=1e-7)
        np.testing.assert_allclose(be.sensordata[i, sl].numpy(), d.sensordata[sl], atol=1e-9)
    assert torch.allclose(be.time, torch.full((B,), 8 * 0.005, dtype=torch.float64))


def test_diverging_env_is_flagged_alone(flat):
    m, info = flat
    B = 4
    be = MujocoRolloutBackend(m, B, decimation=4, nthread=2)
    q, v = _start(info, B)
    be.set_state(torch.arange(B), q, v)
    be.step(q[:, 7:])
    before = be.qpos.clone()
    bad_v = torch.zeros(1, 35, dtype=torch.float64)
    bad_v[0, 6:] = 1e12  # MuJoCo's acceleration check fails at once
    be.set_state(torch.tensor([2]), q[2:3], bad_v)
    diverged = be.step(q[:, 7:])
    assert diverged.tolist() == [False, False, True, False]
    # The others advanced; the flagged env kept its (reset) state for the env to handle.
    assert torch.allclose(be.time[[0, 1, 3]], torch.full((3,), 0.04, dtype=torch.float64))
    assert not torch.allclose(be.qpos[[0, 1, 3]], before[[0, 1, 3]])
    assert be.time[2] == 0.0
    # After the env resets it, it steps normally again.
    be.set_state(torch.tensor([2]), q[2:3], v[2:3])
    assert not be.step(q[:, 7:]).any()


def test_model_variants_change_dynamics(flat):
    m, info = flat
    pool = model_pool(m, 2)
    pool[1].actuator_gainprm[:, 0] *= 3.0
    pool[1].actuator_biasprm[:, 1] *= 3.0
    be = MujocoRolloutBackend(pool, 2, decimation=4, nthread=2)
    q, v = _start(info, 2)
    be.set_state(torch.arange(2), q, v)
    be.set_model_variant(torch.tensor([1]), torch.tensor([1]))
    be.step(q[:, 7:] + 0.2)
    assert not torch.allclose(be.qpos[0], be.qpos[1])
    with pytest.raises(ConfigError):
        be.set_model_variant(torch.tensor([0]), torch.tensor([5]))
    with pytest.raises(ShapeError):
        be.step(torch.zeros(3, 29))


def test_feet_touch_the_heightfield():
    grid = generate(single_config(TerrainType.STAIRS_UP, num_levels=1, size_m=6.0, border_m=0.5))
    m = build_model(grid.heightfield)
    info = model_info(m)
    be = MujocoRolloutBackend(m, 1, decimation=4, nthread=1)
    q, v = _start(info, 1)
    # Stand on the stairs' top platform: without hfield contacts the robot would fall through.
    q[0, :3] = grid.origins_w[0, 0].double()
    q[0, 2] += info.standing_height
    be.set_state(torch.arange(1), q, v)
    for _ in range(5):
        be.step(q[:, 7:])
    sl = sensor_slices(m)
    assert be.sensordata[0, sl["left_foot_contact"]] > 0
    assert be.sensordata[0, sl["right_foot_contact"]] > 0
    # The soles rest on the platform, not below it.
    top = float(grid.origins_w[0, 0, 2])
    for side in ("left", "right"):
        z = float(be.sensordata[0, sl[f"{side}_foot_pos"]][2])
        assert abs(z - top) < 0.01
