"""The terrain recipe end to end on a tiny scale: a flat checkpoint warm-starts ``cpu_terrain``
on stairs with the consistent reference and the height scan, it trains, exports and deploys
on a fixed flight from its sidecar alone."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest
import torch

from torchref.deploy import terrain_eval
from torchref.exceptions import CheckpointError, ConfigError
from training import checkpoint, reward_terms
from training.config import cpu_terrain, cpu_terrain_unmod, cpu_walk
from training.export_cli import export_checkpoint
from training.train import train

from .test_training import _tiny as _tiny_flat


def _tiny(cfg, terrain: str):
    """``tests.test_training._tiny`` (small networks, 2 envs, 2 iterations) on ``terrain``."""
    cfg = _tiny_flat(cfg)
    cfg.env.terrain = dataclasses.replace(cfg.env.terrain, kind=terrain, num_levels=2)
    return cfg


def test_cpu_terrain_is_ours_on_the_curriculum_with_a_scan():
    cfg = cpu_terrain()
    e = cfg.env
    assert e.consistent_reference and e.action_offset == "reference"
    assert e.terrain.kind == "curriculum" and e.terrain.step_height_m[1] >= 0.15
    assert e.terrain.columns.count("stairs_down") + e.terrain.columns.count("stairs_up") == 4
    assert e.observations.policy_terms[-1].name == "height_scan"
    assert e.sim.contacts == "feet_shins"


def test_warm_start_train_export_deploy_on_stairs(tmp_path):
    flat = train(_tiny(cpu_walk(), "flat"), tmp_path / "flat", quiet=True, progress=False)
    cfg = _tiny(cpu_terrain(), "stairs_down")
    # The optional terrain terms run in the step graph too.
    cfg.env.rewards.toe_stub, cfg.env.rewards.action_norm = -1.0, -0.1
    s = train(cfg, tmp_path / "terrain", init_from=flat["checkpoint"], quiet=True,
              progress=False)  # fmt: skip
    assert (s["start_iteration"], s["last_iteration"]) == (0, 1)
    assert all(math.isfinite(v) for v in s["losses"].values())
    active = [t.name for t in reward_terms.active_terms(cfg.env.rewards)]
    assert "toe_stub" in active and "action_norm" in active
    ckpt = checkpoint.load(s["checkpoint"])
    assert ckpt["actor_state_dict"]["mlp.0.weight"].shape[1] == 59 + 187
    onnx = export_checkpoint(s["checkpoint"], str(tmp_path / "policy.onnx"))
    side = json.loads(onnx.with_suffix(".json").read_text())
    assert side["reference_source"]["kind"] == "terrain_consistent"
    results = terrain_eval.evaluate_terrains(onnx, ["stairs_up_0.10"], episodes=1,
                                             duration_s=1.0, nthread=1)  # fmt: skip
    assert results[0].episodes == 1 and math.isfinite(results[0].edge_contacts_per_step)


def test_the_unmod_arm_exports_and_deploys_on_the_flat_reference(tmp_path):
    """Table III's unMod-Ref arm end to end: its sidecar names the flat reference, and the
    deployment on a flight builds that one (its own errors differ from the consistent ones)."""
    s = train(_tiny(cpu_terrain_unmod(), "stairs_down"), tmp_path, quiet=True, progress=False)
    onnx = export_checkpoint(s["checkpoint"], str(tmp_path / "policy.onnx"))
    side = json.loads(onnx.with_suffix(".json").read_text())
    assert side["reference_source"]["kind"] == "flat"
    assert side["observation_layout"][-1]["name"] == "height_scan"
    (r,) = terrain_eval.evaluate_terrains(onnx, ["stairs_up_0.10"], episodes=1, duration_s=1.0,
                                          nthread=1)  # fmt: skip
    assert r.episodes == 1 and math.isfinite(r.foot_err_consistent_m)


def test_warm_start_refuses_other_hidden_sizes(tmp_path):
    flat = train(_tiny(cpu_walk(), "flat"), tmp_path / "flat", quiet=True, progress=False)
    cfg = _tiny(cpu_terrain(), "stairs_down")
    cfg.policy.actor_hidden = (16,)
    with pytest.raises(CheckpointError, match="warm start"):
        train(cfg, tmp_path / "t", init_from=flat["checkpoint"], quiet=True, progress=False)
    torch.manual_seed(0)


def test_checkpoints_from_before_the_foot_model_keep_the_sole_point_reference():
    """Checkpoints written before ``EnvConfig.consistency`` existed were trained on the
    sole-point reference; today's ``cpu_terrain`` factory has the foot model, and loading them
    must not hand it over."""
    from pathlib import Path

    from torchref.consistency import ConsistencyConfig, foot_consistency
    from training.policy_io import config_from_checkpoint

    path = Path(__file__).resolve().parents[1] / "policies" / "g1_terrain_scan" / "model.pt"
    ckpt = checkpoint.load(path)
    assert ckpt["variant"] == "cpu_terrain"
    env = {k: v for k, v in ckpt["config"]["env"].items() if k != "consistency"}
    old = {**ckpt, "config": {**ckpt["config"], "env": env}}
    assert config_from_checkpoint(old).env.consistency == ConsistencyConfig()
    new = {**ckpt, "config": {**ckpt["config"], "env": {**env,
           "consistency": dataclasses.asdict(foot_consistency())}}}  # fmt: skip
    assert config_from_checkpoint(new).env.consistency == foot_consistency()


def test_reward_terms_newer_than_a_checkpoint_join_its_term_list():
    """A stored term list replaces the defaults; a built-in term whose weight field the
    checkpoint predates must still be there (at weight 0 unless set), after its default
    predecessor, or setting its weight on that config would silently compute nothing."""
    from pathlib import Path

    from training.policy_io import config_from_checkpoint

    path = Path(__file__).resolve().parents[1] / "policies" / "g1_terrain_scan" / "model.pt"
    ckpt = checkpoint.load(path)
    rewards = dict(ckpt["config"]["env"]["rewards"])
    rewards.pop("swing_land", None)
    rewards["terms"] = [t for t in rewards["terms"] if _term_name(t) != "swing_land"]
    env = {**ckpt["config"]["env"], "rewards": rewards}
    old = {**ckpt, "config": {**ckpt["config"], "env": env}}
    rc = config_from_checkpoint(old).env.rewards
    names = [t.name for t in rc.terms]
    assert names.index("swing_land") == names.index("swing_pos") + 1
    assert rc.swing_land == 0.0 and names.count("swing_land") == 1
    # A stored config that has the field keeps its own list, as trained.
    rewards["swing_land"] = 0.0
    kept = config_from_checkpoint({**old, "config": {**old["config"], "env": {**env,
                                   "rewards": rewards}}}).env.rewards  # fmt: skip
    assert "swing_land" not in [t.name for t in kept.terms]


def _term_name(term) -> str:
    return term["name"] if isinstance(term, dict) else term.name


def test_a_spawn_across_a_riser_stands_on_the_upper_tread():
    """With a spawn clearance the start height is the highest terrain around the spawn point,
    so an env spawned on a flight does not start with a foot inside a step."""
    from torchref.terrain.generator import TerrainType, generate, single_config
    from training.config import CurriculumConfig
    from training.step_graphs import spawn_height

    grid = generate(single_config(TerrainType.STAIRS_UP, size_m=10.0, step_height_m=(0.1, 0.1)))
    hf = grid.heightfield
    cx, cy = grid.sub(0, 0).centre_xy_w
    # A stairs_up tile descends from its platform: 0.1 m lower per 0.3 m tread outward. A point
    # 0.1 m outside a riser (on the lower tread) with a 0.25 m clearance reaches the upper one.
    x_riser = cx + 1.5 + 0.3 * 2  # two treads out from the 3 m platform's edge (cells of 5 cm)
    xy = torch.tensor([[x_riser + 0.1, cy], [cx, cy]])
    under = spawn_height(hf, xy, 0.0)
    high = spawn_height(hf, xy, 0.25)
    assert torch.allclose(high[0] - under[0], torch.tensor(0.1), atol=1e-5), (under, high)
    assert torch.allclose(high[1], under[1])  # the flat platform: unchanged
    with pytest.raises(ConfigError, match="spawn_half_range_m"):
        CurriculumConfig(spawn_half_range_m=0.0)
    with pytest.raises(ConfigError, match="spawn_clearance_m"):
        CurriculumConfig(spawn_clearance_m=-0.1)


def test_a_wide_spawn_fraction_mixes_platform_and_flight_starts():
    """Draws below ``wide_spawn_fraction`` take the wide square, the rest the narrow one; 0 is
    the narrow square for every reset and 1 the wide one."""
    from training.config import CurriculumConfig
    from training.step_graphs import spawn_half_range

    u = torch.tensor([[0.0], [0.29], [0.3], [0.99]])
    mixed = spawn_half_range(CurriculumConfig(wide_spawn_fraction=0.3), u)
    assert torch.equal(mixed, torch.tensor([[3.0], [3.0], [0.5], [0.5]]))
    never = spawn_half_range(CurriculumConfig(), u)
    assert torch.equal(never, torch.full((4, 1), 0.5))
    always = spawn_half_range(CurriculumConfig(wide_spawn_fraction=1.0), u)
    assert torch.equal(always, torch.full((4, 1), 3.0))
    for bad in ({"wide_spawn_fraction": 1.5}, {"wide_spawn_half_range_m": 0.0}):
        with pytest.raises(ConfigError, match="wide_spawn"):
            CurriculumConfig(**bad)


def test_reset_draws_split_the_draw_vector_by_name_in_order():
    from training.step_graphs import RESET_DRAWS, RESET_UNIFORMS, reset_draws

    u = torch.arange(float(RESET_UNIFORMS))[None]
    d = reset_draws(u)
    assert list(d) == [name for name, _ in RESET_DRAWS]
    assert torch.equal(d["xy"], torch.tensor([[0.0, 1.0]]))  # the first two columns
    assert torch.equal(d["wide"], torch.tensor([[RESET_UNIFORMS - 1.0]]))  # the last one
    assert torch.equal(torch.cat(list(d.values()), dim=-1), u)  # nothing dropped or repeated
