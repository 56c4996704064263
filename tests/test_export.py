"""ONNX export: onnxruntime output equals torch to 1e-5; the JSON sidecar round-trips."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from training.export import PolicyInterface, export_onnx, onnx_actions
from training.networks import CrossAttentionModel, DepthMLPModel

DIST = {"class_name": "GaussianDistribution", "init_std": 1.0, "std_type": "scalar"}
GROUPS = {"actor": ["proprio", "depth"]}


@pytest.mark.parametrize("cls", [DepthMLPModel, CrossAttentionModel])
def test_onnx_matches_torch(tmp_path, cls):
    B = 6
    obs = TensorDict(
        {"proprio": torch.randn(B, 40), "depth": torch.rand(B, 1, 26, 30)}, batch_size=[B]
    )
    kw = {"hidden_dims": [64, 32]} if cls is DepthMLPModel else {}
    m = cls(obs, GROUPS, "actor", 29, obs_normalization=True, distribution_cfg=DIST, **kw)
    m.train()
    m.update_normalization(obs)  # non-trivial normaliser statistics inside the graph
    m.eval()
    iface = PolicyInterface(
        joint_names=[f"j{i}" for i in range(29)],
        default_joint_pos=[0.0] * 29,
        action_scale=0.25,
        kp=[75.0] * 29,
        kd=[2.0] * 29,
        control_dt=0.02,
        observation_layout=[{"name": "proprio", "size": 40, "scale": 1.0}],
        depth={"shape": [1, 26, 30]},
        variant="test",
    )
    path = export_onnx(m, tmp_path / "policy.onnx", iface)
    with torch.no_grad():
        expected = m(obs).numpy()
    got = onnx_actions(path, obs["proprio"].numpy(), obs["depth"].numpy())
    assert got.shape == (B, 29)
    np.testing.assert_allclose(got, expected, atol=1e-5, rtol=0)
    side = json.loads(path.with_suffix(".json").read_text())
    assert side["joint_names"][3] == "j3" and side["action_scale"] == 0.25
    assert not list(tmp_path.glob("*.tmp"))
