"""Reference/sim consistency: episodes start on the reference (IK at a random phase), so the
CLF errors of every objective are ~0 at t = 0, and tracking rewards are near their maximum."""

from __future__ import annotations

import torch

from torchref.consistency import make_consistent
from torchref.reference import flat_reference
from training.config import EnvConfig, TerrainSetup
from training.env import G1Env


def test_clf_errors_vanish_at_reset():
    cfg = EnvConfig(num_envs=4)
    cfg.terrain = TerrainSetup(kind="flat")
    cfg.observations.depth = False
    cfg.sim.num_model_variants = 1
    cfg.reference_bank_size = 4
    env = G1Env(cfg)
    terms = env.clf.terms(env.clf_outputs(), env.V_prev, env.has_prev)
    for name, t in terms.items():
        # V of a 5 cm / 0.1 rad error is ~1 per coordinate: 1e-6 is micrometres.
        assert (t.V < 1e-6).all(), (name, t.V)
        assert torch.allclose(t.r_v, torch.ones(4), atol=1e-6)
    # The spawn is rigidly moved from the bank: the stance sole sits where the gait says.
    outs = env.clf_outputs()
    assert torch.allclose(outs["swing_foot"][0].y, env.ref.swing_pos_w, atol=1e-4)
    # Different envs start at different phases, sides and headings.
    assert env.gait.phase_time.unique().numel() > 1
    env.close()


def test_variants_wire_the_reference():
    """ours: flat reference made terrain-consistent; unMod-Ref: the flat reference itself."""
    for consistent in (True, False):
        cfg = EnvConfig(num_envs=3, consistent_reference=consistent)
        cfg.terrain = TerrainSetup(
            kind="stairs_up", num_levels=2, size_m=4.0, platform_m=1.0, border_m=1.0
        )
        cfg.observations.depth = False
        cfg.reference_bank_size = 2
        env = G1Env(cfg)
        for _ in range(3):
            env.step(torch.zeros(3, 29))
        # Walk toward the stairs: targets off the platform must land on treads when consistent.
        env.command = torch.tensor([[1.0, 0.0, 0.0]]).repeat(3, 1)
        flat = flat_reference(env.command, env.gait, cfg.reference)
        ref = env.reference()
        if consistent:
            expect = make_consistent(flat, env.foothold_index, cfg.reference.T)[0]
            assert torch.allclose(ref.step_target_pos_w, expect.step_target_pos_w)
            assert torch.allclose(ref.swing_pos_w, expect.swing_pos_w)
        else:
            assert env.foothold_index is None
            assert torch.equal(ref.step_target_pos_w, flat.step_target_pos_w)
            assert torch.equal(ref.com_pos_w, flat.com_pos_w)
        env.close()
