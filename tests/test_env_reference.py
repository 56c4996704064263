"""Reference/sim consistency: episodes start on the reference (IK at a random phase), so the
CLF errors of every objective are ~0 at t = 0, and tracking rewards are near their maximum."""

from __future__ import annotations

import torch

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
