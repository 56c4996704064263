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
    assert torch.equal(d["wide"], torch.tensor([[RESET_UNIFORMS - 2.0]]))
    assert torch.equal(d["aligned"], torch.tensor([[RESET_UNIFORMS - 1.0]]))  # the last one
    assert torch.equal(torch.cat(list(d.values()), dim=-1), u)  # nothing dropped or repeated


def test_aligned_yaw_picks_a_tile_axis_and_an_offset_from_one_draw():
    from training.resets import aligned_yaw

    u = torch.tensor([0.0, 0.125, 0.375, 0.625, 0.875, 0.99])
    # k = floor(4u) = 0, 0, 1, 2, 3, 3; offset (2 (4u - k) - 1) 0.1 = -0.1, 0, 0, 0, 0, 0.092;
    # the fourth axis is -pi/2, not 3 pi/2, so every yaw lies within pi + 0.1 of zero.
    want = torch.tensor([-0.1, 0.0, math.pi / 2, math.pi, -math.pi / 2, -math.pi / 2 + 0.092])
    assert torch.allclose(aligned_yaw(u, 0.1), want, atol=1e-5)
    axes = torch.tensor([0.0, 0.0, math.pi / 2, math.pi, -math.pi / 2, -math.pi / 2])
    assert torch.allclose(aligned_yaw(u, 0.0), axes)


def test_held_heading_sets_the_runner_command_where_asked_only():
    from training import commands as cmds

    s = cmds.CommandState.zeros(3, "cpu")
    mask = torch.tensor([True, False, True])
    new = cmds.held_heading(s, mask, torch.tensor([0.5, 0.6, -1.0]), torch.full((3,), 0.4), 20.0)
    assert new.mode.tolist() == [cmds.HEADING, cmds.STAND, cmds.HEADING]
    assert torch.equal(new.velocity, torch.tensor([[0.4, 0.0, 0.0], [0.0] * 3, [0.4, 0.0, 0.0]]))
    assert new.time_left.tolist() == [20.0, 0.0, 20.0]
    assert torch.allclose(new.heading_w, torch.tensor([0.5, 0.0, -1.0]))
    # Its yaw rate is the heading command's (k wrap(heading - yaw)), recomputed each step.
    _, cmd = cmds.updated(new, 0.02, torch.zeros(3, 2), torch.zeros(3), cpu_terrain().env.commands,
                          torch.full((3, cmds.COMMAND_UNIFORMS), 0.5), headings=True)  # fmt: skip
    assert torch.allclose(cmd[:, 2], torch.tensor([0.25, 0.0, -0.4]))  # 0.5 * 0.5; -0.5 clipped


def test_aligned_starts_stand_on_the_platform_facing_an_axis_with_the_heading_held():
    from torchref.angles import wrap_to_pi
    from training import commands as cmds
    from training.env import G1Env

    e = cpu_terrain().env
    e.num_envs, e.sim.num_model_variants, e.sim.nthread, e.reference_bank_size = 8, 1, 2, 2
    e.compile = False
    e.curriculum.aligned_start_fraction = 1.0
    env = G1Env(e)
    try:
        s, c = env.state, env.consts
        yaw = s.heading_w  # the reset's base yaw
        axis = torch.round(yaw / (math.pi / 2)) * (math.pi / 2)
        assert ((yaw - axis).abs() <= 0.1 + 1e-6).all(), yaw
        cs = s.command_state
        assert (cs.mode == cmds.HEADING).all()
        turn = wrap_to_pi(cs.heading_w - yaw)
        assert torch.allclose(turn, torch.zeros(8), atol=1e-5)  # facing its heading
        assert ((cs.velocity[:, 0] >= 0.3) & (cs.velocity[:, 0] <= 0.6)).all()
        assert torch.equal(cs.velocity[:, 1:], torch.zeros(8, 2))
        assert (cs.time_left > e.episode_s - 0.1).all()  # held for the episode
        origin = c.origins_w[env.levels, c.cols][:, :2]
        assert ((s.spawn_xy - origin).abs() <= e.curriculum.spawn_half_range_m + 1e-6).all()
        assert torch.equal(s.gait.phase_time, torch.zeros(8))  # standing starts
    finally:
        env.close()
    with pytest.raises(ConfigError, match="aligned_start_fraction"):
        dataclasses.replace(e.curriculum, aligned_vx=(0.6, 0.3))
    with pytest.raises(ConfigError, match="aligned_yaw_noise_rad"):
        dataclasses.replace(e.curriculum, aligned_yaw_noise_rad=1.0)
    with pytest.raises(ConfigError, match="promotion_metric"):
        dataclasses.replace(e.curriculum, promotion_metric="manhattan")


def _knock_over_env_0(env) -> torch.Tensor:
    """Env 0 on its side with the pelvis 0.6 m lower (a fall at the next step); its qpos."""
    qpos = env.backend.qpos.clone()
    qpos[0, 2] -= 0.6
    qpos[0, 3:7] = torch.tensor([0.7071068, 0.7071068, 0.0, 0.0], dtype=qpos.dtype)
    env.backend.set_state(torch.tensor([0]), qpos[:1], env.backend.qvel[:1].clone())
    return qpos[0]


def test_outcomes_are_logged_per_episode_and_terrain_type():
    from training.env import G1Env

    e = cpu_terrain().env
    e.num_envs, e.sim.num_model_variants, e.sim.nthread, e.reference_bank_size = 8, 1, 2, 2
    e.compile, e.episode_s = False, 0.1  # 5 control steps of 0.02 s
    e.randomization.enabled = False
    env = G1Env(e)
    try:
        levels = env.levels.clone()
        zero = torch.zeros(8, env.num_actions)
        for _ in range(4):
            env.step(zero)
        # Env 0 falls (on its side, pelvis 0.6 m lower) in the step the others time out.
        _knock_over_env_0(env)
        _, _, dones, extras = env.step(zero)
        assert dones.all() and extras["time_outs"].tolist() == [False] + [True] * 7
        log = extras["log"]
        types = env._envs_by_type
        for name, envs in types.items():
            falls = log[f"/episode/fall_{name}"]
            assert falls.shape == (envs.numel(),)  # one entry per ended episode of the type
            assert falls.tolist() == [float(i == 0) for i in envs.tolist()]
            # Each type's episodes, in env order, with their own level change (none past the top).
            change = log[f"/curriculum/level_change_{name}"]
            assert change.tolist() == (env.levels - levels)[envs].float().tolist()
        moved = torch.cat([log[f"/curriculum/level_change_{n}"] for n in types])
        assert set(moved.tolist()) <= {-1.0, 0.0, 1.0} and moved.numel() == 8
        assert not any(k.startswith("/aligned/") for k in log)  # no aligned starts here
    finally:
        env.close()


def test_aligned_starts_are_remembered_and_logged_apart():
    from training.env import G1Env

    e = cpu_terrain().env
    e.num_envs, e.sim.num_model_variants, e.sim.nthread, e.reference_bank_size = 16, 1, 2, 2
    e.compile, e.episode_s = False, 0.1
    e.randomization.enabled = False
    e.curriculum.aligned_start_fraction = 0.5
    env = G1Env(e)
    try:
        aligned = env.state.aligned_start.clone()
        assert aligned.dtype == torch.bool and 0 < int(aligned.sum()) < 16
        # The aligned envs face a tile axis (the others any yaw).
        yaw = env.state.heading_w
        off_axis = (yaw - torch.round(yaw / (math.pi / 2)) * (math.pi / 2)).abs()
        assert (off_axis[aligned] <= 0.1 + 1e-6).all()
        levels = env.levels.clone()
        zero = torch.zeros(16, env.num_actions)
        for _ in range(5):
            _, _, dones, extras = env.step(zero)
        assert dones.all()
        log = extras["log"]
        for name, envs in env._envs_by_type.items():
            mine = envs[aligned[envs]]
            assert (f"/aligned/fall_{name}" in log) == (mine.numel() > 0)
            if mine.numel():
                assert log[f"/aligned/fall_{name}"].tolist() == [0.0] * mine.numel()  # timed out
                change = log[f"/aligned/level_change_{name}"]
                assert change.tolist() == (env.levels - levels)[mine].float().tolist()
        # The new episodes drew their own starts.
        assert not torch.equal(env.state.aligned_start, aligned)
    finally:
        env.close()


@pytest.mark.parametrize("fall_demotes", [False, True])
def test_fall_demotes_wires_the_env_falls_into_the_curriculum(fall_demotes):
    from training.env import G1Env

    e = cpu_terrain().env
    e.num_envs, e.sim.num_model_variants, e.sim.nthread, e.reference_bank_size = 4, 1, 2, 2
    e.compile, e.episode_s = False, 0.1  # 5 control steps of 0.02 s
    e.randomization.enabled = False
    e.curriculum.fall_demotes = fall_demotes
    env = G1Env(e)
    try:
        zero = torch.zeros(4, env.num_actions)
        for _ in range(4):
            env.step(zero)
        env.levels = torch.full_like(env.levels, 4)
        env.level_floor = torch.zeros_like(env.levels)
        qpos = _knock_over_env_0(env)  # a fall...
        # ... 6 m along x from its spawn, more than half the 8 m tile: the distance rule
        # promotes it.
        spawn = env.spawn_xy.clone()
        spawn[0] = qpos[:2].to(spawn.dtype) - torch.tensor([6.0, 0.0])
        env.spawn_xy = spawn
        _, _, dones, extras = env.step(zero)
        assert dones.all() and extras["time_outs"].tolist() == [False, True, True, True]
        assert env.levels[0] == (3 if fall_demotes else 5)
        assert (env.levels[1:] <= 4).all()  # the timeouts walked ~0 m: never up
    finally:
        env.close()
