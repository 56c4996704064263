"""The shipped flat-ground policy in the sim-to-sim runner (plain MuJoCo, ONNX, sidecar only,
full contacts, standing start): nobody tuned it for this loop. It stays upright and walks."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from torchref.deploy import evaluate, load_interface

POLICY = Path(__file__).resolve().parents[1] / "policies" / "g1_flat_walk" / "policy.onnx"


@pytest.fixture(scope="module")
def walk_0p3():
    """Two 5 s episodes at v_x = 0.3 m/s from a standing start."""
    report = evaluate(POLICY, {"vx0.3": (0.3, 0.0, 0.0)}, episodes=2, duration_s=5.0, seed=3)
    return report.results[0]


def test_shipped_policy_stays_upright_for_5_s(walk_0p3):
    assert walk_0p3.falls == 0, f"fell: survival {walk_0p3.survival_time_s:.2f} s"


def test_shipped_policy_walks_forward_for_5_s(walk_0p3):
    # 0.3 m/s for 5 s is 1.5 m; at least 1 m of it from a standing start.
    assert walk_0p3.forward_distance_m >= 1.0, walk_0p3.forward_distance_m


def test_shipped_sidecar_lists_the_driven_joints():
    spec = load_interface(POLICY)
    side = json.loads(POLICY.with_suffix(".json").read_text())
    assert side["joint_names"] == list(spec.joint_names) and len(spec.joint_names) == 12
    assert all("knee" in j or "hip" in j or "ankle" in j for j in side["joint_names"])
    # 47 proprioceptive terms + the 12 leg angles of the reference's leg IK the actions add to.
    assert sum(t["size"] for t in side["observation_layout"]) == 59
    assert side["action_offset"]["kind"] == "reference" and spec.feedforward_iterations == 8
    files = [POLICY, POLICY.with_suffix(".json"), POLICY.parent / "model.pt"]
    assert sum(f.stat().st_size for f in files) < 20e6
