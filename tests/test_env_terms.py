"""Reward, termination, command, curriculum and observation terms on mock data (golden values)."""

from __future__ import annotations

import math

import pytest
import torch

from torchref import proprio
from torchref.exceptions import ConfigError
from torchref.terrain import scan as terrain_scan
from training import commands as cmds
from training import curriculum, rewards, terminations
from training.config import CommandConfig


def test_action_rate_and_torques_golden():
    a = torch.tensor([[1.0, 2.0], [0.0, 0.0]])
    b = torch.tensor([[0.0, 0.0], [0.5, -0.5]])
    # (1^2 + 2^2, 0.5^2 + 0.5^2) = (5, 0.5)
    assert torch.allclose(rewards.action_rate(a, b), torch.tensor([5.0, 0.5]))
    # ||a||^2: (1 + 4, 0) and (0, 0.25 + 0.25).
    assert torch.equal(rewards.action_norm(a), torch.tensor([5.0, 0.0]))
    assert torch.equal(rewards.action_norm(b), torch.tensor([0.0, 0.5]))
    tau = rewards.pd_torques(
        target=torch.tensor([[0.1, 0.0]]),
        q=torch.tensor([[0.0, 0.0]]),
        qd=torch.tensor([[0.0, 2.0]]),
        kp=torch.tensor([75.0, 20.0]),
        kd=torch.tensor([2.0, 2.0]),
        limit=torch.tensor([5.0, 50.0]),
    )
    # 75 * 0.1 = 7.5 clipped to 5; 20 * 0 - 2 * 2 = -4.
    assert torch.allclose(tau, torch.tensor([[5.0, -4.0]]))
    assert torch.allclose(rewards.torques_sq(tau), torch.tensor([41.0]))  # 25 + 16


def test_joint_limit_violation_golden():
    lower, upper = torch.tensor([-1.0, 0.0]), torch.tensor([1.0, 2.0])
    # soft 0.9: joint 0 free in [-0.9, 0.9], joint 1 in [0.1, 1.9].
    q = torch.tensor([[0.95, 0.0], [0.0, 1.0], [-1.2, 2.2]])
    v = rewards.joint_limit_violation(q, lower, upper, soft=0.9)
    # rows: 0.05 + 0.1; 0; 0.3 + 0.3
    assert torch.allclose(v, torch.tensor([0.15, 0.0, 0.6]), atol=1e-6)


def test_terminations_golden():
    assert terminations.fell(torch.tensor([0.5, 0.2]), 0.35).tolist() == [False, True]
    g = torch.tensor([[0.0, 0.0, -1.0], [math.sin(1.2), 0.0, -math.cos(1.2)]])
    assert terminations.tilted(g, 1.0).tolist() == [False, True]
    assert terminations.timed_out(torch.tensor([999, 1000]), 1000).tolist() == [False, True]
    x = torch.tensor([[0.0, float("nan")], [1.0, 2.0]])
    assert terminations.non_finite(x).tolist() == [True, False]


def test_position_command_golden():
    cfg = CommandConfig(position_kp=0.5, heading_kp=1.0)
    # Target 1 m ahead and 1 m to the left of a robot facing +y at the origin: in the base frame
    # the error is (1, -1)... facing +y means base x = world y: world error (-1, 1) -> (1, 1).
    cmd = cmds.position_command(
        torch.zeros(1, 2), torch.tensor([math.pi / 2]), torch.tensor([[-1.0, 1.0]]), cfg
    )
    # v = 0.5 * (1, 1) = (0.5, 0.5) -> v_y clipped to 0.3; bearing 45 deg -> omega = 0.785 clipped
    # to 0.8 (not reached).
    assert torch.allclose(cmd, torch.tensor([[0.5, 0.3, math.pi / 4]]), atol=1e-6)


def test_commands_resample_fractions():
    cfg = CommandConfig(standing_fraction=0.2, position_fraction=0.3)
    st = cmds.CommandState.zeros(4000, "cpu")
    g = torch.Generator().manual_seed(0)
    cmds.resample(st, torch.ones(4000, dtype=torch.bool), torch.zeros(4000, 2), cfg, g)
    frac = torch.bincount(st.mode, minlength=3).float() / 4000
    assert torch.allclose(frac, torch.tensor([0.5, 0.3, 0.2]), atol=0.03)
    assert (st.velocity[st.mode != cmds.VELOCITY] == 0).all()
    lo, hi = cfg.resample_s
    assert ((st.time_left >= lo) & (st.time_left <= hi)).all()


def test_resampled_from_uniforms_golden():
    cfg = CommandConfig()  # stand 0.1, position 0.3, vx (-0.5, 1), vy +/-0.3, wz +/-0.8
    state = cmds.CommandState.zeros(2, "cpu")
    # Env 0: u_mode 0.99 >= 0.1 + 0.3 -> VELOCITY at the range midpoints (0.25, 0, 0); bearing
    # u 0.25 -> -pi/2, distance u 0 -> 1 m: target (0, -1) + base (1, 1) = (1, 0); hold u 1 -> 8 s.
    # Env 1: u_mode 0.2 in [0.1, 0.4) -> POSITION, zero held velocity; not in the mask.
    u = torch.tensor([[0.99, 0.5, 0.5, 0.5, 0.25, 0.0, 1.0], [0.2, 0.5, 0.5, 0.5, 0.0, 0.0, 0.0]])
    new = cmds.resampled(state, torch.tensor([True, False]), torch.ones(2, 2), cfg, u)
    assert new.mode.tolist() == [cmds.VELOCITY, cmds.STAND]  # env 1 keeps its mode
    assert torch.allclose(new.velocity[0], torch.tensor([0.25, 0.0, 0.0]))
    assert torch.allclose(new.target_xy_w[0], torch.tensor([1.0, 0.0]), atol=1e-6)
    assert new.time_left.tolist() == [8.0, 0.0]
    # The in-place API draws from a generator and gives the same as resampled on those draws.
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    st = cmds.CommandState.zeros(5, "cpu")
    cmds.resample(st, torch.ones(5, dtype=torch.bool), torch.zeros(5, 2), cfg, g1)
    u = torch.rand(5, cmds.COMMAND_UNIFORMS, generator=g2)
    ref = cmds.resampled(cmds.CommandState.zeros(5, "cpu"), torch.ones(5, dtype=torch.bool),
                         torch.zeros(5, 2), cfg, u)  # fmt: skip
    assert torch.equal(st.mode, ref.mode) and torch.allclose(st.velocity, ref.velocity)


def test_curriculum_rule_golden():
    g = torch.Generator().manual_seed(0)
    levels = torch.tensor([0, 3, 3, 9, 5])
    walked = torch.tensor([5.0, 1.0, 3.0, 6.0, 0.0])
    commanded = torch.tensor([4.0, 4.0, 4.0, 4.0, 0.0])
    mask = torch.tensor([True, True, True, True, False])
    new = curriculum.update_levels(levels, walked, commanded, mask, 8.0, 10, g)
    # env0 walked 5 > 4: up; env1 walked 1 < 0.5 * 4: down; env2 stays; env3 past the top:
    # random level; env4 not reset.
    assert new[:3].tolist() == [1, 2, 3] and new[4] == 5
    assert 0 <= new[3] < 10


def test_a_level_floor_stops_demotion_and_bounds_the_past_top_draw():
    g = torch.Generator().manual_seed(0)
    levels = torch.tensor([3, 3, 4, 7, 0])
    walked = torch.tensor([0.0, 0.0, 0.0, 6.0, 0.0])
    commanded = torch.full((5,), 4.0)
    mask = torch.ones(5, dtype=torch.bool)
    floor = torch.tensor([3, 0, 3, 5, 3])
    new = curriculum.update_levels(levels, walked, commanded, mask, 8.0, 8, g, min_level=floor)
    # env0 at its floor 3 demotes to 3; env1 (floor 0) to 2; env2 to 3; env4 starts under its
    # floor (a resumed run's levels) and is lifted to it; env3 past the top draws in 5..7.
    assert new[[0, 1, 2, 4]].tolist() == [3, 2, 3, 3]
    draws = curriculum.update_levels(
        torch.full((2000,), 7), torch.full((2000,), 6.0), torch.full((2000,), 4.0),
        torch.ones(2000, dtype=torch.bool), 8.0, 8, g, min_level=5,
    )  # fmt: skip
    assert set(draws.tolist()) == {5, 6, 7}


def test_chebyshev_promotion_needs_the_walk_along_a_tile_axis():
    g = torch.Generator().manual_seed(0)
    # A 4 m diagonal walk (2.83 m along each axis), 4.2 m along x, and 1.5 m back the same way.
    disp = torch.tensor([[2.83, 2.83], [4.2, 0.1], [-1.5, -0.2]])
    cheb = curriculum.promotion_distance(disp, "chebyshev")
    euc = curriculum.promotion_distance(disp, "euclidean")
    assert torch.allclose(cheb, torch.tensor([2.83, 4.2, 1.5]))
    levels, commanded = torch.full((3,), 4), torch.full((3,), 4.0)
    mask = torch.ones(3, dtype=torch.bool)
    by_norm = curriculum.update_levels(levels, euc, commanded, mask, 8.0, 8, g)
    by_axis = curriculum.update_levels(levels, euc, commanded, mask, 8.0, 8, g,
                                       promote_walked_m=cheb)  # fmt: skip
    # Half an 8 m tile is 4 m: the diagonal's 4.0 m norm promotes, its 2.83 m along an axis
    # does not; neither stays under 0.5 * 4 m commanded, so it keeps level 4. The 1.51 m walk
    # demotes by its Euclidean norm either way.
    assert by_norm.tolist() == [5, 5, 3] and by_axis.tolist() == [4, 5, 3]
    with pytest.raises(ValueError):
        curriculum.promotion_distance(disp, "manhattan")


def test_a_fall_demotes_and_never_promotes():
    g = torch.Generator().manual_seed(0)
    levels = torch.full((4,), 4)
    # A 6 m walk that ended in a fall, a 3 m fall, a 6 m timeout, a 3 m timeout; 4 m commanded.
    walked = torch.tensor([6.0, 3.0, 6.0, 3.0])
    fell = torch.tensor([True, True, False, False])
    commanded, mask = torch.full((4,), 4.0), torch.ones(4, dtype=torch.bool)
    by_distance = curriculum.update_levels(levels, walked, commanded, mask, 8.0, 8, g)
    with_falls = curriculum.update_levels(levels, walked, commanded, mask, 8.0, 8, g, fell=fell)
    # Distance alone: 6 > 4 promotes, 3 is neither > 4 nor < 0.5 * 4 = 2 (stays). With falls
    # both fallen episodes go down one; the timeouts keep the distance rule.
    assert by_distance.tolist() == [5, 4, 5, 4] and with_falls.tolist() == [3, 3, 5, 4]
    # An env not being reset keeps its level whatever its fall flag says.
    kept = curriculum.update_levels(levels, walked, commanded, ~mask, 8.0, 8, g, fell=fell)
    assert kept.tolist() == [4, 4, 4, 4]


def test_floor_levels_take_the_same_rows_of_every_column():
    floor = curriculum.floor_levels(20, 4, 0.4, 3, "cpu")
    # 20 envs in 4 columns are 5 rows; 0.4 of them are rows 0-1: envs 0-7.
    assert floor.tolist() == [3] * 8 + [0] * 12
    assert curriculum.floor_levels(20, 4, 0.0, 3, "cpu").sum() == 0


def test_commanded_displacement_is_the_rotated_command_integrated():
    """The curriculum's commanded distance: a reversal asks for no distance from the spawn."""
    from training.config import EnvConfig
    from training.env import G1Env

    cfg = EnvConfig(num_envs=2, device="cpu")
    cfg.terrain.kind, cfg.observations.depth, cfg.randomization.enabled = "flat", False, False
    cfg.init_on_reference, cfg.compile = False, False
    env = G1Env(cfg)
    try:
        want = torch.zeros(2, 2)
        for _ in range(10):
            env.step(torch.zeros(2, env.num_actions))
            yaw = proprio.base_yaw(env.backend.qpos[:, 3:7].float())
            c, s = yaw.cos(), yaw.sin()
            vx, vy = env.command[:, 0], env.command[:, 1]
            want += torch.stack([c * vx - s * vy, s * vx + c * vy], -1) * cfg.control_dt
        assert torch.allclose(env.commanded_xy_w, want, atol=1e-6)
    finally:
        env.close()


def test_gravity_gait_phase_and_scan():
    q = torch.tensor([[1.0, 0.0, 0.0, 0.0], [math.cos(0.25), math.sin(0.25), 0.0, 0.0]])
    g = proprio.projected_gravity_b(q)
    # Rolled by 0.5 rad about x: gravity in the base frame is (0, -sin 0.5, -cos 0.5).
    expect = torch.tensor([[0.0, 0.0, -1.0], [0.0, -math.sin(0.5), -math.cos(0.5)]])
    assert torch.allclose(g, expect, atol=1e-6)
    ph = proprio.gait_phase(torch.tensor([0.1, 0.1]), torch.tensor([False, True]), 0.4)
    # phi = 0.1 / 0.8 and (0.1 + 0.4) / 0.8 of a turn.
    a = torch.tensor([0.125, 0.625]) * 2 * math.pi
    assert torch.allclose(ph, torch.stack([a.sin(), a.cos()], -1), atol=1e-6)
    pts = terrain_scan.grid_points_b((3, 1), 0.5, "cpu", torch.float32)
    assert torch.allclose(pts, torch.tensor([[-0.5, 0.0], [0.0, 0.0], [0.5, 0.0]]))
    scan = terrain_scan.heights_below(None, torch.tensor([[1.0, 2.0, 0.8]]), torch.zeros(1), pts)
    assert torch.allclose(scan, torch.full((1, 3), 0.8))


def test_heading_command_holds_a_world_heading_and_turns_back_toward_it():
    cfg = CommandConfig(standing_fraction=0.1, position_fraction=0.2, heading_fraction=0.5)
    # u_mode 0.5 in [0.3, 0.8) -> HEADING: v_x 0.25, v_y 0 at the midpoints, held yaw rate 0;
    # the bearing draw 0.75 is its heading: -pi + 0.75 * 2 pi = pi / 2.
    u = torch.tensor([[0.5, 0.5, 0.5, 0.5, 0.75, 0.0, 1.0]])
    st = cmds.resampled(cmds.CommandState.zeros(1, "cpu"), torch.ones(1, dtype=torch.bool),
                        torch.zeros(1, 2), cfg, u)  # fmt: skip
    assert st.mode.tolist() == [cmds.HEADING]
    assert torch.allclose(st.velocity, torch.tensor([[0.25, 0.0, 0.0]]))
    assert torch.allclose(st.heading_w, torch.tensor([math.pi / 2]))
    yaw = torch.tensor([math.pi / 2 - 0.4])
    _, cmd = cmds.updated(st, 0.02, torch.zeros(1, 2), yaw, cfg, u)
    # 0.5 * wrap(pi/2 - (pi/2 - 0.4)) = 0.2 rad/s back toward the heading; v_x, v_y held.
    assert torch.allclose(cmd, torch.tensor([[0.25, 0.0, 0.2]]), atol=1e-6)
    # Facing away (yaw = heading + pi - 0.1): 0.5 * wrap(-(pi - 0.1)) = -1.52, clipped to -0.8.
    _, cmd = cmds.updated(st, 0.02, torch.zeros(1, 2), st.heading_w + math.pi - 0.1, cfg, u)
    assert torch.allclose(cmd[:, 2], torch.tensor([-0.8]))


def test_command_fractions_are_validated():
    with pytest.raises(ConfigError, match="fractions"):
        CommandConfig(standing_fraction=0.2, position_fraction=0.5, heading_fraction=0.5)
