"""The shipped flat-ground policy walks in the sim-to-sim runner (plain MuJoCo, ONNX, sidecar
only, full contacts, standing start): nobody tuned it for this loop."""

from __future__ import annotations

import json
from pathlib import Path

from training.sim2sim import evaluate, load_interface

POLICY = Path(__file__).resolve().parents[1] / "policies" / "g1_flat_walk" / "policy.onnx"


def test_shipped_policy_walks_forward_for_5_s():
    report = evaluate(POLICY, {"vx0.3": (0.3, 0.0, 0.0)}, episodes=2, duration_s=5.0, seed=3)
    r = report.results[0]
    assert r.falls == 0, f"fell: survival {r.survival_time_s:.2f} s"
    # 0.3 m/s for 5 s is 1.5 m; at least 1 m of it from a standing start.
    assert r.forward_distance_m >= 1.0, r.forward_distance_m


def test_shipped_sidecar_lists_the_driven_joints():
    spec = load_interface(POLICY)
    side = json.loads(POLICY.with_suffix(".json").read_text())
    assert side["joint_names"] == list(spec.joint_names) and len(spec.joint_names) == 12
    assert all("knee" in j or "hip" in j or "ankle" in j for j in side["joint_names"])
    assert sum(t["size"] for t in side["observation_layout"]) == 47
    files = [POLICY, POLICY.with_suffix(".json"), POLICY.parent / "model.pt"]
    assert sum(f.stat().st_size for f in files) < 20e6
