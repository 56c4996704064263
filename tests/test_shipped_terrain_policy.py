"""The shipped terrain policy in plain MuJoCo from its ONNX and sidecar alone (full contacts,
standing start, a flight it was not trained on): it should climb four 0.10 m steps (it does not
yet: strict xfail), and its sidecar states what a deployment needs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from torchref.deploy import load_interface
from torchref.deploy.terrain_eval import TerrainCase, evaluate_terrains

POLICY = Path(__file__).resolve().parents[1] / "policies" / "g1_terrain_scan" / "policy.onnx"
SHORT_FLIGHT = {
    # A 6.4 m tile: four 0.3 m treads between the 3 m platform and the 0.5 m ring.
    "four_steps_up_0.10": TerrainCase("stairs_down", step_height_m=0.10, size_m=6.4),
}

pytestmark = pytest.mark.skipif(not POLICY.is_file(), reason="no shipped terrain policy yet")


# Strict: the day the shipped policy climbs, this xfail turns into a failure that asks for the
# marker to go (issue 24's goal; the shipped checkpoint is run 6 at iteration 800).
@pytest.mark.xfail(strict=True, reason="issue 24 is open: the shipped checkpoint (run 6, "
                   "iteration 800) climbs no flight, 24 of 32 fall at 0.10 m up (policies/"
                   "g1_terrain_scan/eval.md), and no later checkpoint climbs well enough to "
                   "ship (run 10 at the recipe's 4 h: 14 of 32 fall, none reach the top; "
                   "docs/training.md)")  # fmt: skip
def test_shipped_policy_climbs_a_four_step_flight():
    (r,) = evaluate_terrains(POLICY, episodes=2, duration_s=15.0, cases=SHORT_FLIGHT, nthread=1)
    assert r.falls == 0, r
    assert r.success_rate == 1.0, r  # both reached the top platform


def test_shipped_sidecar_states_the_reference_and_the_scan():
    spec = load_interface(POLICY)
    side = json.loads(POLICY.with_suffix(".json").read_text())
    assert spec.reference_kind == side["reference_source"]["kind"] == "terrain_consistent"
    assert [t.name for t in spec.observation_layout][-1] == "height_scan"
    files = [POLICY, POLICY.with_suffix(".json"), POLICY.parent / "model.pt"]
    assert sum(f.stat().st_size for f in files) < 20e6
