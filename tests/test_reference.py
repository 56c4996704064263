"""Flat LIP reference: continuity, landing, Bezier conditions, symmetry, gradients, validation."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from torchref.exceptions import ConfigError, DeviceError, DTypeError, NonFiniteError, ShapeError
from torchref.gait import GaitState
from torchref.reference import ReferenceConfig, flat_reference
from torchref.swing import cubic_blend, swing_lift

F64 = torch.float64


def random_gait(n: int, cfg: ReferenceConfig, gen: torch.Generator, device) -> GaitState:
    def rnd(*shape, scale=1.0):
        return ((torch.rand(*shape, generator=gen, dtype=F64) - 0.5) * 2 * scale).to(device)

    return GaitState(
        phase_time=(torch.rand(n, generator=gen, dtype=F64) * cfg.T).to(device),
        stance_left=(torch.rand(n, generator=gen) > 0.5).to(device),
        stance_pos_w=rnd(n, 3, scale=3.0),
        stance_yaw_w=rnd(n, scale=math.pi),
        swing_start_pos_w=rnd(n, 3, scale=3.0),
        swing_start_yaw_w=rnd(n, scale=math.pi),
    )


def random_commands(n: int, cfg: ReferenceConfig, gen: torch.Generator, device) -> torch.Tensor:
    lo, hi = torch.tensor(cfg.cmd_min, dtype=F64), torch.tensor(cfg.cmd_max, dtype=F64)
    return (lo + (hi - lo) * torch.rand(n, 3, generator=gen, dtype=F64)).to(device)


def test_com_continuous_across_stance_switch(device):
    cfg = ReferenceConfig()
    gen = torch.Generator().manual_seed(3)
    n, eps = 2000, 1e-9
    cmd = random_commands(n, cfg, gen, device)
    gait = replace(
        random_gait(n, cfg, gen, device),
        phase_time=torch.full((n,), cfg.T - eps, dtype=F64, device=device),
    )
    before = flat_reference(cmd, gait, cfg)
    after_gait = gait.advance(eps, cfg, before.step_target_pos_w, before.step_target_yaw_w)
    assert bool((after_gait.stance_left != gait.stance_left).all())
    after = flat_reference(cmd, after_gait, cfg)
    # Velocities are O(1) m/s, so eps of time moves the CoM by ~1e-9 m.
    assert torch.allclose(before.com_pos_w, after.com_pos_w, atol=1e-8, rtol=0)
    assert torch.allclose(before.com_vel_w, after.com_vel_w, atol=1e-7, rtol=0)
    assert torch.allclose(before.pelvis_yaw_w, after.pelvis_yaw_w, atol=1e-8, rtol=0)


def test_swing_lands_on_target_with_zero_velocity(device):
    cfg = ReferenceConfig()
    gen = torch.Generator().manual_seed(4)
    n = 1000
    cmd = random_commands(n, cfg, gen, device)
    gait = random_gait(n, cfg, gen, device)
    end = flat_reference(
        cmd, replace(gait, phase_time=torch.full((n,), cfg.T, dtype=F64, device=device)), cfg
    )
    assert torch.allclose(end.swing_pos_w, end.step_target_pos_w, atol=1e-12)
    assert torch.allclose(end.swing_vel_w, torch.zeros_like(end.swing_vel_w), atol=1e-12)
    assert torch.allclose(end.swing_rpy_w[:, 2], end.step_target_yaw_w, atol=1e-12)
    start = flat_reference(
        cmd, replace(gait, phase_time=torch.zeros(n, dtype=F64, device=device)), cfg
    )
    assert torch.allclose(start.swing_pos_w, gait.swing_start_pos_w, atol=1e-12)
    assert torch.allclose(start.swing_vel_w, torch.zeros_like(start.swing_vel_w), atol=1e-12)


def test_bezier_boundary_conditions_and_apex():
    T = 0.4
    t = torch.tensor([0.0, T, 0.5 * T], dtype=F64)
    b, b_dot = cubic_blend(t, T)
    assert torch.allclose(b, torch.tensor([0.0, 1.0, 0.5], dtype=F64), atol=1e-15)
    assert torch.allclose(b_dot[:2], torch.zeros(2, dtype=F64), atol=1e-15)
    # b'(T/2) = 6 * 0.5 * 0.5 / T = 1.5 / 0.4 = 3.75.
    assert torch.allclose(b_dot[2], torch.tensor(3.75, dtype=F64))
    z, z_dot = swing_lift(torch.tensor([0.0, 0.5 * T, T, 0.1], dtype=F64), T, 0.1)
    # Lift at t = 0.1 = T/4: 0.1 * b(0.2) = 0.1 * (3 * 0.25 - 2 * 0.125) = 0.05.
    assert torch.allclose(z, torch.tensor([0.0, 0.1, 0.0, 0.05], dtype=F64), atol=1e-15)
    assert torch.allclose(z_dot[:3], torch.zeros(3, dtype=F64), atol=1e-15)
    # Continuity of the lift at T/2 from both sides.
    zl, _ = swing_lift(torch.tensor([0.5 * T - 1e-9, 0.5 * T + 1e-9], dtype=F64), T, 0.1)
    assert torch.allclose(zl[0], zl[1], atol=1e-9)


def test_straight_walk_is_symmetric_about_heading(device):
    cfg = ReferenceConfig()
    n = 64
    t = torch.linspace(0, cfg.T, n, dtype=F64, device=device)
    cmd = torch.tensor([[0.6, 0.0, 0.0]], dtype=F64, device=device).expand(n, 3)
    right = GaitState.standing(n, cfg, phase_time=t, device=device, dtype=F64)
    left = GaitState.standing(
        n,
        cfg,
        phase_time=t,
        stance_left=torch.ones(n, dtype=torch.bool, device=device),
        device=device,
        dtype=F64,
    )
    r, l = flat_reference(cmd, right, cfg), flat_reference(cmd, left, cfg)
    mirror = torch.tensor([1.0, -1.0, 1.0], dtype=F64, device=device)
    assert torch.allclose(r.com_pos_w, l.com_pos_w * mirror, atol=1e-12)
    assert torch.allclose(r.step_target_pos_w, l.step_target_pos_w * mirror, atol=1e-12)
    assert torch.allclose(r.swing_pos_w, l.swing_pos_w * mirror, atol=1e-12)
    # Standing start: the CoM starts midway between the feet (p_y = +/- w/2).
    assert torch.allclose(
        r.com_pos_w[0, 1], torch.tensor(0.0, dtype=F64, device=device), atol=1e-12
    )


def test_zero_command_steps_in_place(device):
    cfg = ReferenceConfig()
    n, dt = 8, 0.02
    gait = GaitState.standing(n, cfg, device=device, dtype=F64)
    cmd = torch.zeros(n, 3, dtype=F64, device=device)
    feet = {gait.stance_pos_w.clone(), gait.swing_start_pos_w.clone()}
    for _ in range(int(3 * cfg.T / dt)):
        ref = flat_reference(cmd, gait, cfg)
        assert torch.allclose(ref.swing_pos_w[:, :2], gait.swing_start_pos_w[:, :2], atol=1e-12)
        assert torch.allclose(
            ref.com_pos_w[:, 0], torch.zeros(n, dtype=F64, device=device), atol=1e-12
        )
        assert bool((ref.swing_pos_w[:, 2] >= -1e-12).all())
        gait = gait.advance(dt, cfg, ref.step_target_pos_w, ref.step_target_yaw_w)
    positions = torch.stack([gait.stance_pos_w, gait.swing_start_pos_w])
    assert any(torch.allclose(positions[0], f) for f in feet)
    assert torch.allclose(gait.stance_yaw_w, torch.zeros(n, dtype=F64, device=device))


def test_gait_switches_every_period_and_walks_the_command(device):
    cfg = ReferenceConfig()
    n, dt = 4, 0.01
    gait = GaitState.standing(n, cfg, device=device, dtype=F64)
    cmd = torch.tensor([[0.5, 0.1, 0.0]], dtype=F64, device=device).expand(n, 3)
    switches = 0
    for _ in range(200):  # 2 s = 5 steps
        ref = flat_reference(cmd, gait, cfg)
        new = gait.advance(dt, cfg, ref.step_target_pos_w, ref.step_target_yaw_w)
        switches += int((new.stance_left != gait.stance_left)[0])
        gait = new
    assert switches == 5
    # After 5 steps of u_x = 0.2 m the stance foot has advanced 1.0 m; lateral 5 * 0.04 m
    # of drift on top of the +/- w alternation (ends on the left foot: +w/2 + 0.2 m).
    assert torch.allclose(
        gait.stance_pos_w[:, 0], torch.full((n,), 1.0, dtype=F64, device=device), atol=1e-9
    )
    assert torch.allclose(
        gait.stance_pos_w[:, 1], torch.full((n,), 0.12 + 0.2, dtype=F64, device=device), atol=1e-9
    )


def test_turning_rotates_the_stance_frame(device):
    cfg = ReferenceConfig()
    n, dt = 2, 0.02
    gait = GaitState.standing(n, cfg, device=device, dtype=F64)
    cmd = torch.tensor([[0.0, 0.0, 0.5]], dtype=F64, device=device).expand(n, 3)
    for _ in range(100):  # 2 s = 5 steps of 0.2 rad
        ref = flat_reference(cmd, gait, cfg)
        gait = gait.advance(dt, cfg, ref.step_target_pos_w, ref.step_target_yaw_w)
    assert torch.allclose(
        gait.stance_yaw_w, torch.full((n,), 1.0, dtype=F64, device=device), atol=1e-9
    )


def test_com_height_and_arm_golden():
    cfg = ReferenceConfig(z0=0.75, com_amplitude=0.02, arm_amplitude=0.3, vx_max=1.0)
    gait = GaitState.standing(1, cfg, phase_time=torch.tensor([0.1], dtype=F64), dtype=F64)
    ref = flat_reference(torch.tensor([[0.5, 0.0, 0.0]], dtype=F64), gait, cfg)
    # t = T/4: sin(2 pi / 4 + pi) = -1 -> z = 0.75 + 0.02 * 0.5 * (-2) = 0.73.
    assert torch.allclose(ref.com_height, torch.tensor([0.73], dtype=F64), atol=1e-15)
    # Arms: 0.3 * 0.5 * sin(pi/2 + theta0): left 0.15, right sin(pi/2 + pi) = -1 -> -0.15.
    assert torch.allclose(ref.arm_pitch, torch.tensor([[0.15, -0.15]], dtype=F64), atol=1e-15)


def test_commands_are_clipped_to_limits():
    cfg = ReferenceConfig()
    gait = GaitState.standing(1, cfg, dtype=F64)
    ref = flat_reference(torch.tensor([[5.0, -3.0, 9.0]], dtype=F64), gait, cfg)
    assert torch.equal(ref.command, torch.tensor([[1.0, -0.4, 1.0]], dtype=F64))


def test_gradcheck_reference_wrt_command_and_width():
    cfg = ReferenceConfig()
    gen = torch.Generator().manual_seed(5)
    gait = random_gait(6, cfg, gen, "cpu")
    cmd = (random_commands(6, cfg, gen, "cpu") * 0.9).requires_grad_(True)

    def outputs(c, w):
        ref = flat_reference(c, gait, replace(cfg, step_width=w))
        return (
            ref.com_pos_w,
            ref.com_vel_w,
            ref.swing_pos_w,
            ref.swing_vel_w,
            ref.swing_rpy_w,
            ref.arm_pitch,
        )

    w = torch.tensor(0.24, dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(outputs, (cmd, w))


def test_reset_with_mask(device):
    cfg = ReferenceConfig()
    gen = torch.Generator().manual_seed(6)
    gait = random_gait(5, cfg, gen, device)
    fresh = GaitState.standing(5, cfg, device=device, dtype=F64)
    mask = torch.tensor([True, False, True, False, False], device=device)
    out = gait.reset(mask, fresh)
    assert torch.equal(out.stance_pos_w[mask], fresh.stance_pos_w[mask])
    assert torch.equal(out.stance_pos_w[~mask], gait.stance_pos_w[~mask])
    assert torch.equal(out.phase_time[~mask], gait.phase_time[~mask])


@pytest.mark.parametrize(
    "kwargs",
    [{"z0": 0.0}, {"z0": -0.7}, {"T": 0.0}, {"step_width": -0.1}, {"swing_height": float("nan")}],
)
def test_bad_config_raises(kwargs):
    with pytest.raises(ConfigError):
        ReferenceConfig(**kwargs)


def test_bad_inputs_raise_typed_errors():
    cfg = ReferenceConfig()
    gait = GaitState.standing(3, cfg, dtype=F64)
    with pytest.raises(ShapeError, match="cmd"):
        flat_reference(torch.zeros(3, 2, dtype=F64), gait, cfg, check=True)
    with pytest.raises(DTypeError, match="cmd"):
        flat_reference(torch.zeros(3, 3, dtype=torch.float32), gait, cfg, check=True)
    with pytest.raises(NonFiniteError, match="cmd"):
        flat_reference(torch.tensor([[float("nan"), 0, 0]] * 3, dtype=F64), gait, cfg, check=True)
    with pytest.raises(ConfigError, match="dt"):
        gait.advance(0.5, cfg, gait.stance_pos_w, gait.stance_yaw_w)
    with pytest.raises(ShapeError, match="mask"):
        gait.reset(torch.ones(2, dtype=torch.bool), gait)
    if torch.cuda.is_available():
        with pytest.raises(DeviceError):
            flat_reference(torch.zeros(3, 3, dtype=F64, device="cuda"), gait, cfg, check=True)


def test_checked_reference_refuses_nan_yaws_and_phase_out_of_range():
    import dataclasses

    from torchref.exceptions import ConfigError, DTypeError, NonFiniteError, RangeError

    cfg = ReferenceConfig()
    gait = GaitState.standing(2, cfg)
    cmd = torch.zeros(2, 3)
    for field in ("stance_yaw_w", "swing_start_yaw_w"):
        bad = dataclasses.replace(gait, **{field: torch.tensor([0.0, float("nan")])})
        with pytest.raises(NonFiniteError, match=field):
            flat_reference(cmd, bad, cfg, check=True)
    late = dataclasses.replace(gait, phase_time=torch.tensor([0.1, 1e6]))
    with pytest.raises(RangeError, match="phase_time"):
        flat_reference(cmd, late, cfg, check=True)
    ints = dataclasses.replace(gait, phase_time=torch.tensor([0, 0]))
    with pytest.raises(DTypeError, match="gait.phase_time"):  # not blamed on cmd
        flat_reference(cmd, ints, cfg, check=True)
    with pytest.raises(ConfigError, match="step period"):
        ReferenceConfig(T=1e-300)
    with pytest.raises(ConfigError, match="finite"):
        ReferenceConfig(cmd_min=(float("nan"),) * 3)


def test_checked_reference_blames_an_odd_phase_time_dtype():
    """Fuzz find: a float64 phase_time with everything else float32 was reported as
    'cmd must have dtype torch.float64'; phase_time, the odd one, is now named."""
    cfg = ReferenceConfig()
    gait = GaitState.standing(2, cfg)
    odd = replace(gait, phase_time=gait.phase_time.double())
    with pytest.raises(DTypeError, match="gait.phase_time has dtype torch.float64 but cmd"):
        flat_reference(torch.zeros(2, 3), odd, cfg, check=True)
    # one other tensor off: that one is named
    with pytest.raises(DTypeError, match="gait.stance_yaw_w must have dtype torch.float32"):
        flat_reference(
            torch.zeros(2, 3), replace(gait, stance_yaw_w=gait.stance_yaw_w.double()), cfg,
            check=True,
        )  # fmt: skip


def test_checked_reference_refuses_yaws_and_feet_whose_differences_overflow():
    """Fuzz find: a float32 stance yaw of 3.4e38 rad with a swing start yaw of -1e31 rad gave a
    NaN swing yaw (their difference overflows to -inf); foot positions of opposite huge signs
    would give a NaN swing foot the same way. Both are RangeErrors naming the argument now."""
    from torchref.exceptions import RangeError

    cfg = ReferenceConfig()
    gait = GaitState.standing(1, cfg)
    cmd = torch.tensor([[1.0, 0.4, 1.0]])
    huge_yaw = replace(
        gait,
        stance_yaw_w=torch.tensor([3.4028234e38]),
        swing_start_yaw_w=torch.tensor([-1.0141204e31]),
    )
    with pytest.raises(RangeError, match="gait.stance_yaw_w must lie within"):
        flat_reference(cmd, huge_yaw, cfg, check=True)
    far = replace(gait, swing_start_pos_w=torch.tensor([[-3e38, 0.0, 0.0]]))
    with pytest.raises(RangeError, match="gait.swing_start_pos_w must lie within"):
        flat_reference(cmd, far, cfg, check=True)
    turned = replace(gait, stance_yaw_w=torch.tensor([1e5]), swing_start_yaw_w=torch.tensor([-3.0]))
    ref = flat_reference(cmd, turned, cfg, check=True)  # many turns: still a direction
    assert torch.isfinite(ref.swing_rpy_w).all()


def test_config_refuses_sizes_and_limits_whose_rates_overflow():
    """Fuzz find: ReferenceConfig(cmd_max=(1, 0.4, 1.2e308)) was accepted and a command at that
    limit gave swing_rpy_rate = inf (the Bezier rate times omega T). Command limits, sizes and
    vx_max are bounded by MAX_GAIT_SIZE now; arm_phase must be finite."""
    from torchref.reference import MAX_GAIT_SIZE

    with pytest.raises(ConfigError, match="cmd_min and cmd_max must lie within"):
        ReferenceConfig(cmd_max=(1.0, 0.4, 1.1984620899082105e308))
    with pytest.raises(ConfigError, match="vx_max must lie in"):
        ReferenceConfig(vx_max=5e-324)  # ratio v_x / vx_max = inf
    with pytest.raises(ConfigError, match="swing_height must be <="):
        ReferenceConfig(swing_height=1e308)
    with pytest.raises(ConfigError, match="arm_phase"):
        ReferenceConfig(arm_phase=(0.0, math.nan))
    cfg = ReferenceConfig(cmd_min=(-MAX_GAIT_SIZE,) * 3, cmd_max=(MAX_GAIT_SIZE,) * 3)
    gait = GaitState.standing(1, cfg, phase_time=torch.tensor([0.5 * cfg.T]))
    ref = flat_reference(torch.full((1, 3), MAX_GAIT_SIZE), gait, cfg, check=True)
    assert all(torch.isfinite(v).all() for v in vars(ref).values() if v.is_floating_point())


def test_swing_and_stance_pick_opposite_feet():
    pair = torch.tensor([[[1.0], [2.0]], [[3.0], [4.0]]])  # (B=2, left/right, 1)
    gait = replace(
        GaitState.standing(2, ReferenceConfig()), stance_left=torch.tensor([True, False])
    )
    # left stance -> the right foot swings
    assert gait.swing_of(pair).flatten().tolist() == [2.0, 3.0]
    assert gait.stance_of(pair).flatten().tolist() == [1.0, 4.0]
