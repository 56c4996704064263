"""The torch reference equals an independent per-env numpy implementation."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from numpy_reference import reference_one  # noqa: E402

from tests.test_reference import random_commands, random_gait  # noqa: E402
from torchref.reference import ReferenceConfig, flat_reference  # noqa: E402


def test_matches_numpy_reference():
    cfg = ReferenceConfig()
    gen = torch.Generator().manual_seed(7)
    n = 300
    cmd = random_commands(n, cfg, gen, "cpu") * 1.2  # some beyond the limits: clipping too
    gait = random_gait(n, cfg, gen, "cpu")
    ref = flat_reference(cmd, gait, cfg)
    for i in range(n):
        want = reference_one(
            cmd[i].numpy(),
            float(gait.phase_time[i]),
            bool(gait.stance_left[i]),
            gait.stance_pos_w[i].numpy(),
            float(gait.stance_yaw_w[i]),
            gait.swing_start_pos_w[i].numpy(),
            float(gait.swing_start_yaw_w[i]),
            cfg,
        )
        assert np.allclose(ref.com_pos_w[i].numpy(), want["com"], atol=1e-10)
        assert np.allclose(ref.com_vel_w[i, :2].numpy(), want["com_vel_xy"], atol=1e-10)
        assert np.allclose(ref.step_target_pos_w[i].numpy(), want["target"], atol=1e-12)
        assert np.allclose(ref.swing_pos_w[i].numpy(), want["swing"], atol=1e-12)
        assert np.allclose(float(ref.swing_rpy_w[i, 2]), want["swing_yaw"], atol=1e-12)
        assert np.allclose(ref.arm_pitch[i].numpy(), want["arms"], atol=1e-12)
