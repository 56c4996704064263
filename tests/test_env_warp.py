"""MuJoCo Warp backend on warp's CPU device agrees with C MuJoCo (rollout backend).

Both solve the same model with a converged solver (many iterations, tight tolerance) so that
the comparison checks the physics, not two different truncations of the solver. The first run
compiles Warp's kernels (about a minute; cached under ~/.cache/warp afterwards).
"""

from __future__ import annotations

import numpy as np
import torch

from torchref.robots.g1_scene import build_model, model_info, sensor_slices
from training.backends.mujoco_rollout import MujocoRolloutBackend, model_pool
from training.backends.mujoco_warp import MujocoWarpBackend


def test_warp_cpu_matches_c_mujoco():
    m = build_model(iterations=100)
    m.opt.tolerance = 1e-12
    m.opt.ls_iterations = 50
    info = model_info(m)
    B = 2
    q = torch.tensor(info.default_qpos).repeat(B, 1)
    q[:, 2] = info.standing_height + 0.002
    v = torch.zeros(B, 35, dtype=torch.float64)
    v[:, 0] = torch.tensor([0.0, 0.2])
    pool = model_pool(m, 2)
    pool[1].actuator_gainprm[:, 0] *= 1.5  # per-world model parameters
    pool[1].actuator_biasprm[:, 1] *= 1.5
    ref = MujocoRolloutBackend(pool, B, decimation=4, nthread=1)
    wb = MujocoWarpBackend(pool, B, decimation=4, device="cpu")
    for be in (ref, wb):
        be.set_state(torch.arange(B), q, v)
        be.set_model_variant(torch.arange(B), torch.arange(B))
    target = q[:, 7:] + 0.05
    sl = sensor_slices(m)["left_foot_pos"]
    for _ in range(2):
        assert not wb.step(target).any()
        assert not ref.step(target).any()
        np.testing.assert_allclose(wb.qpos.double().numpy(), ref.qpos.numpy(), atol=1e-6)
        np.testing.assert_allclose(wb.qvel.double().numpy(), ref.qvel.numpy(), atol=1e-4)
        np.testing.assert_allclose(
            wb.sensordata[:, sl].double().numpy(), ref.sensordata[:, sl].numpy(), atol=1e-6
        )
    assert torch.allclose(wb.time.double(), ref.time)
    # The two worlds differ (the second has stiffer actuators), in both backends alike.
    assert not torch.allclose(wb.qpos[0], wb.qpos[1])
