"""Terrain-consistent reference (paper III-B) vs unMod-Ref: penetration, footholds, goldens."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from torchref.ablation import random_step_starts
from torchref.consistency import (
    ConsistencyConfig,
    consistent_reference,
    foot_consistency,
    make_consistent,
)
from torchref.consistency_metrics import step_metrics
from torchref.exceptions import ConfigError
from torchref.gait import GaitState
from torchref.reference import ReferenceConfig, flat_reference
from torchref.terrain.footholds import build_footholds
from torchref.terrain.generator import TerrainType, generate, single_config
from torchref.terrain.index import build_index


def _terrain(kind, levels=2):
    grid = generate(single_config(kind, num_levels=levels))
    return grid, build_index(build_footholds(grid), grid.heightfield)


def _random_starts(grid, idx, B, seed, level=1):
    """Stance and lift-off feet on footholds around the sub-terrain's platform."""
    cfg = ReferenceConfig()
    cmd, gait = random_step_starts(grid, idx, B, seed, cfg, level=level)
    return cmd, gait, cfg


@pytest.mark.parametrize(
    "kind", [TerrainType.STAIRS_UP, TerrainType.STAIRS_DOWN, TerrainType.STONES]
)
def test_consistent_has_no_penetration_and_valid_footholds_unmod_fails(kind):
    grid, idx = _terrain(kind)
    cmd, gait, cfg = _random_starts(grid, idx, 10_000, seed=int(kind))
    cons = step_metrics(cmd, gait, cfg, idx, ConsistencyConfig(), num_phases=8)
    flat = step_metrics(cmd, gait, cfg, idx, ConsistencyConfig(modify=False), num_phases=8)
    # paper's reference: never below the MuJoCo terrain, always on a foothold at its height
    assert cons.penetration.max() <= 1e-3
    assert cons.valid_foothold.all()
    assert cons.landing_height_error.max() <= 1e-4
    # unMod-Ref on the same envs: misses footholds (risers, wrong tread height, gaps)...
    assert flat.valid_foothold.float().mean() < 0.8
    # ...and on stairs its swing foot goes through the treads
    if kind != TerrainType.STONES:
        assert (flat.penetration > 1e-2).float().mean() > 0.1


def test_unmod_switch_returns_flat_reference(device):
    grid, idx = _terrain(TerrainType.STAIRS_UP)
    cmd, gait, cfg = _random_starts(grid, idx.to("cpu"), 64, seed=7)
    cmd, idx = cmd.to(device), idx.to(device)
    gait = GaitState(**{f.name: getattr(gait, f.name).to(device) for f in dataclasses.fields(gait)})
    ref_flat = flat_reference(cmd, gait, cfg)
    ref = consistent_reference(cmd, gait, cfg, idx, ConsistencyConfig(modify=False))
    for f in dataclasses.fields(ref):
        assert torch.equal(getattr(ref, f.name), getattr(ref_flat, f.name))
    ref_c = consistent_reference(cmd, gait, cfg, idx, ConsistencyConfig(), check=True)
    assert not torch.equal(ref_c.step_target_pos_w, ref_flat.step_target_pos_w)


def test_flat_terrain_leaves_reference_unchanged():
    grid, idx = _terrain(TerrainType.FLAT, levels=1)
    cmd, gait, cfg = _random_starts(grid, idx, 256, seed=3, level=0)
    cmd = cmd * 0.5  # keep every step well inside the flat polygon
    ref_flat = flat_reference(cmd, gait, cfg)
    ref, info = make_consistent(ref_flat, idx, cfg.T)
    assert info.projection.inside.all()
    for name in ("step_target_pos_w", "swing_pos_w", "swing_vel_w", "com_pos_w", "com_vel_w"):
        torch.testing.assert_close(getattr(ref, name), getattr(ref_flat, name), atol=1e-5, rtol=0)
    torch.testing.assert_close(ref.swing_rpy_w, ref_flat.swing_rpy_w, atol=1e-6, rtol=0)


def _one_step_up(device, phase, ccfg=None, vx=0.75):
    """Straight step from tread 1 onto tread 2 of the hardest pyramid (0.23 m risers), +x."""
    grid, idx = _terrain(TerrainType.STAIRS_UP)
    sub = grid.sub(1, 0)
    cx, cy = sub.centre_xy_w
    # on the -x side the stairs rise towards +x; tread k spans 0.3 m; ring inner edge at 3.5 m
    x_tread1 = cx - 3.5 + 0.15  # centre of tread 1 (height 0.23)
    stance = torch.tensor([[x_tread1, cy + 0.12, 0.23]], device=device)
    swing0 = torch.tensor([[x_tread1 - 0.15, cy - 0.12, 0.23]], device=device)
    gait = GaitState(
        phase_time=torch.tensor([phase], device=device),
        stance_left=torch.tensor([True], device=device),
        stance_pos_w=stance,
        stance_yaw_w=torch.zeros(1, device=device),
        swing_start_pos_w=swing0,
        swing_start_yaw_w=torch.zeros(1, device=device),
    )
    cfg = ReferenceConfig(step_width=0.24)
    cmd = torch.tensor([[vx, 0.0, 0.0]], device=device)  # 0.75: u_x = 0.3 m, onto tread 2
    return consistent_reference(cmd, gait, cfg, idx.to(device), ccfg, check=True), cfg


def test_golden_step_up(device):
    ref, cfg = _one_step_up(device, phase=0.2)
    # target: 0.3 m ahead of the stance foot, 0.24 m to the right, on tread 2 (2 x 0.23 m)
    tgt = ref.step_target_pos_w[0]
    assert abs(tgt[2].item() - 0.46) <= 1e-6
    # mid-swing (b = 0.5): the 0.45 m path starts at the tread-1 edge (0.23 m) and meets the
    # riser top (0.46 m) 0.3 m along (s = 2/3); the hull is the line between them, so
    # H(0.5) = 0.23 + 0.23 * 0.5 / (2/3) = 0.4025 and z = 0.4025 + apex 0.1
    assert abs(ref.swing_pos_w[0, 2].item() - 0.5025) <= 1e-5
    # touchdown: the hull ends on the target (0.46), the lift is 0
    end, _ = _one_step_up(device, phase=0.4 - 1e-6)
    assert abs(end.swing_pos_w[0, 2].item() - 0.46) <= 1e-5
    # CoM, the default reachable line: lift-off and stance on tread 1 (0.23), target 0.46; it
    # starts at min(0.23, 0.23 + 0.05) = 0.23 and ends at min(0.46, 0.23 + 0.05) = 0.28, so at
    # t = T/2 it is at 0.255 and rises at 0.05 / T
    want_com = 0.255 + ref.com_height[0].item()
    assert abs(ref.com_pos_w[0, 2].item() - want_com) <= 1e-5
    torch.testing.assert_close(
        ref.com_vel_w[0, 2], ref.com_height_rate[0] + torch.tensor(0.05 / cfg.T, device=device)
    )
    # The paper's line: at t = T/2 the line from stance (0.23) to target (0.46) is at 0.345
    paper, _ = _one_step_up(device, phase=0.2, ccfg=ConsistencyConfig(com_line="phase"))
    want_com = 0.345 + paper.com_height[0].item()
    assert abs(paper.com_pos_w[0, 2].item() - want_com) <= 1e-5
    torch.testing.assert_close(
        paper.com_vel_w[0, 2], paper.com_height_rate[0] + torch.tensor(0.23 / cfg.T, device=device)
    )


def test_rise_gain_grows_the_apex_on_risers_only(device):
    # Same step as the golden above: the rise is 0.46 - 0.23 = 0.23 m, so gain 0.5 adds
    # 0.115 m at the apex (mid-swing): z = 0.5025 + 0.115 = 0.6175
    ccfg = ConsistencyConfig(swing_rise_gain=0.5)
    ref, cfg = _one_step_up(device, phase=0.2, ccfg=ccfg)
    assert abs(ref.swing_pos_w[0, 2].item() - 0.6175) <= 1e-5
    # At lift-off and touchdown the profile is 0: the extra apex leaves both ends in place
    for phase in (1e-6, 0.4 - 1e-6):
        grown, _ = _one_step_up(device, phase=phase, ccfg=ccfg)
        paper, _ = _one_step_up(device, phase=phase)
        assert abs(grown.swing_pos_w[0, 2].item() - paper.swing_pos_w[0, 2].item()) <= 1e-4
    # Its rate is the time derivative of its height (finite differences over the swing)
    h = 1e-4
    for phase in (0.07, 0.15, 0.28, 0.35):
        zp = _one_step_up(device, phase=phase + h, ccfg=ccfg)[0].swing_pos_w[0, 2].item()
        zm = _one_step_up(device, phase=phase - h, ccfg=ccfg)[0].swing_pos_w[0, 2].item()
        vz = _one_step_up(device, phase=phase, ccfg=ccfg)[0].swing_vel_w[0, 2].item()
        assert abs((zp - zm) / (2 * h) - vz) <= 2e-2 * max(1.0, abs(vz))
    # A level or descending step keeps the paper's apex
    grid, idx = _terrain(TerrainType.STAIRS_DOWN)
    cmd, gait, cfg = _random_starts(grid, idx, 256, seed=5)
    base = consistent_reference(cmd, gait, cfg, idx)
    grown = consistent_reference(cmd, gait, cfg, idx, ccfg)
    rise = (base.step_target_pos_w[:, 2] - gait.swing_start_pos_w[:, 2]).clamp(min=0)
    same = rise == 0
    assert same.any() and (~same).any()
    torch.testing.assert_close(grown.swing_pos_w[same], base.swing_pos_w[same])
    assert (grown.swing_pos_w[~same, 2] >= base.swing_pos_w[~same, 2] - 1e-6).all()


def test_com_shift_golden(device):
    """The CoM shift of ``com_follows_footsteps`` on the golden step up (x: stance sole 0.65,
    lift-off 0.50, treads 0.50-0.80 and 0.80-1.10, footholds 0.05 m inside them)."""
    follow = ConsistencyConfig(com_follows_footsteps=True)
    # vx 0.75: u_x = 0.3. The last flat footstep was lift-off + (0.3, 0.24) = (0.80, 12.12), the
    # stance foot stands 0.15 m behind it: e0 = +0.075. The flat target 0.95 lies on tread 2's
    # foothold (e1 = 0). At t = T/2 the shift is (0.075 + 0) / 2, its rate (0 - 0.075) / 0.4.
    for vx, e0, e1 in ((0.75, 0.075, 0.0), (0.45, 0.015, 0.01)):
        # vx 0.45: u_x = 0.18, the last flat footstep 0.68 (e0 = (0.68 - 0.65) / 2); the flat
        # target 0.83 falls between tread 1's foothold (to 0.75) and tread 2's (from 0.85):
        # projected to 0.85, e1 = 0.02 / 2
        paper, cfg = _one_step_up(device, phase=0.2, vx=vx)
        ref, _ = _one_step_up(device, phase=0.2, ccfg=follow, vx=vx)
        shift = (ref.com_pos_w - paper.com_pos_w)[0].cpu()
        rate = (ref.com_vel_w - paper.com_vel_w)[0].cpu()
        want_shift = torch.tensor([0.5 * (e0 + e1), 0.0, 0.0])
        want_rate = torch.tensor([(e1 - e0) / cfg.T, 0.0, 0.0])
        torch.testing.assert_close(shift, want_shift, atol=1e-5, rtol=0)
        torch.testing.assert_close(rate, want_rate, atol=1e-4, rtol=0)
        assert torch.equal(ref.swing_pos_w, paper.swing_pos_w)


def _switch_jumps(ccfg: ConsistencyConfig, speeds, seconds: float = 8.0):
    """Largest jump of the CoM reference's x, y (m) at a stance switch on the flight, and the
    swing travel (m) of every footstep, walking :func:`_walk`'s 0.10 m flight up with perfect
    tracking."""
    _, idx, cfg, gait, cmd = _flight_start(ccfg, TerrainType.STAIRS_DOWN, speeds)
    n = len(speeds)
    jump, travel, prev = torch.zeros(n), [], None
    for k in range(int(round(seconds / 0.02))):
        ref = consistent_reference(cmd, gait, cfg, idx, ccfg)
        com = ref.com_pos_w[:, :2]
        # the first step from standing starts off the orbit by construction
        if prev is not None and k > 25:
            switched = gait.phase_time < 0.01
            step = (com - prev).norm(dim=-1)
            jump = torch.where(switched, torch.maximum(jump, step), jump)
        prev = com
        nxt = gait.advance(0.02, cfg, ref.step_target_pos_w, ref.step_target_yaw_w)
        landed = nxt.phase_time < gait.phase_time
        travel += (ref.step_target_pos_w - ref.swing_start_pos_w)[landed, 0].tolist()
        gait = nxt
    return jump, torch.tensor(travel)


def test_capped_travel_and_footstep_com_climb_step_to_without_jumps():
    """The paper's nearest foothold sends a 0.45-0.6 m/s swing two treads (0.6 m) at a time and
    its flat CoM orbit jumps by ~0.1 m at every switch of the flight; capped at 0.35 m every
    speed climbs step-to (0.30 m swings) and the shifted orbit moves by at most one control
    step's travel (0.6 m/s x 0.02 s = 0.012 m, + the orbit's own speed-up within a step)."""
    speeds = [0.3, 0.45, 0.6]
    jump, travel = _switch_jumps(foot_consistency(), speeds)
    assert travel.max() >= 0.55 and jump.max() >= 0.09, (travel.max(), jump)
    fixed = foot_consistency(max_projected_travel_m=0.35, com_follows_footsteps=True)
    jump, travel = _switch_jumps(fixed, speeds)
    # Only the steps from the platform onto the flight travel more (0.40 m: no foothold lies
    # nearer); every other swing is one tread or a level step
    assert travel.max() <= 0.40 + 1e-4 and (travel > 0.35 + 1e-4).sum() <= 2 * len(speeds)
    assert (travel > 0.25).sum() >= 15 * len(speeds), travel
    assert jump.max() <= 0.02, jump
    # ... and it still climbs: nine of the ten 0.10 m risers in 8 s at every speed
    rise, _ = _walk(fixed, TerrainType.STAIRS_DOWN, speeds)
    assert torch.all(rise >= 0.9 - 1e-4), rise


def test_travel_cap_leaves_open_ground_unchanged():
    """Where the projection moves nothing the cap does nothing, however long the swing."""
    grid, idx = _terrain(TerrainType.FLAT, levels=1)
    cmd, gait, cfg = _random_starts(grid, idx, 256, seed=3, level=0)
    cmd = cmd * 0.5
    base = consistent_reference(cmd, gait, cfg, idx, foot_consistency())
    short_cap = foot_consistency(max_projected_travel_m=0.05)
    capped = consistent_reference(cmd, gait, cfg, idx, short_cap)
    travel = (base.step_target_pos_w - gait.swing_start_pos_w)[:, :2].norm(dim=-1)
    assert (travel > 0.05).float().mean() > 0.9
    torch.testing.assert_close(capped.step_target_pos_w, base.step_target_pos_w, atol=0, rtol=0)
    with pytest.raises(ConfigError, match="max_projected_travel_m"):
        ConsistencyConfig(max_projected_travel_m=-0.1)


def test_negative_rise_gain_is_rejected():
    with pytest.raises(ConfigError, match="swing_rise_gain"):
        ConsistencyConfig(swing_rise_gain=-0.1)


@pytest.mark.parametrize("follow", [False, True])
def test_rates_match_finite_differences(follow):
    # swing and CoM velocities are the time derivatives of the positions (chain rule through b;
    # with com_follows_footsteps, the shift's linear rate on the orbit's)
    h = 1e-4
    ccfg = ConsistencyConfig(com_follows_footsteps=follow)
    grid, idx = _terrain(TerrainType.SLOPE_UP)
    cmd, gait, cfg = _random_starts(grid, idx, 512, seed=11)
    t = torch.rand(512, generator=torch.Generator().manual_seed(1)) * 0.3 + 0.05
    idx = idx.to(dtype=torch.float64)
    g64 = GaitState(
        **{
            f.name: (v.double() if v.is_floating_point() else v)
            for f in dataclasses.fields(gait)
            for v in [getattr(gait, f.name)]
        }
    )

    def at(tt):
        gait_t = dataclasses.replace(g64, phase_time=tt)
        return consistent_reference(cmd.double(), gait_t, cfg, idx, ccfg)

    r0, rp, rm = at(t.double()), at(t.double() + h), at(t.double() - h)
    fd_swing = (rp.swing_pos_w - rm.swing_pos_w) / (2 * h)
    fd_com = (rp.com_pos_w - rm.com_pos_w) / (2 * h)
    fd_rpy = (rp.swing_rpy_w - rm.swing_rpy_w) / (2 * h)
    # away from hull vertices the hull is linear in b, so the derivative is exact up to O(h^2)
    ok = (r0.swing_pos_w[:, 2] - r0.swing_lift).isfinite()
    err = (fd_swing - r0.swing_vel_w).abs().amax(-1)
    assert (err[ok] <= 1e-3).float().mean() > 0.97
    torch.testing.assert_close(fd_com, r0.com_vel_w, atol=1e-4, rtol=0)
    torch.testing.assert_close(fd_rpy, r0.swing_rpy_rate, atol=1e-4, rtol=0)


def test_metric_goldens():
    from torchref.consistency_metrics import com_height_error, foothold_valid, swing_penetration

    grid, idx = _terrain(TerrainType.STAIRS_UP)
    sub = grid.sub(1, 0)
    cx, cy = sub.centre_xy_w
    cmd, gait, cfg = _random_starts(grid, idx, 3, seed=1)
    ref = flat_reference(cmd, gait, cfg)
    x1 = cx - 3.35  # centre of tread 1 (0.23 m), 0.15 m from both edges
    xr = cx - 3.2 - 0.02  # on the riser bevel between tread 1 and tread 2
    pos = torch.tensor([[x1, cy, 0.13], [x1, cy, 0.30], [xr, cy, 0.23]])
    ref = dataclasses.replace(
        ref,
        swing_pos_w=pos,
        step_target_pos_w=pos.clone(),
        com_pos_w=pos + torch.tensor([0.0, 0.0, 0.7]),
        com_height=torch.full((3,), 0.7),
    )
    # ground 0.23 under the first two: 0.10 m below, 0.07 m above (0 penetration)
    pen = swing_penetration(ref, idx.heightfield)[:2]
    torch.testing.assert_close(pen, torch.tensor([0.1, 0.0]))
    # target 1 sinks 0.1 m into tread 1 (invalid), target 2 floats 0.07 m (invalid), target 3
    # is at the right height of tread 1 but 2 cm from the riser: outside the shrunk polygon
    assert foothold_valid(ref, idx).tolist() == [False, False, False]
    ok = dataclasses.replace(ref, step_target_pos_w=torch.tensor([[x1, cy, 0.23]] * 3))
    assert foothold_valid(ok, idx).tolist() == [True, True, True]
    # CoM 0.7 above the sole height: 0.6 / 0.77 above tread 1 -> errors 0.1 and 0.07
    err = com_height_error(ref, idx.heightfield)[:2]
    torch.testing.assert_close(err, torch.tensor([0.1, 0.07]))


@pytest.mark.parametrize("kind", [TerrainType.STAIRS_UP, TerrainType.STAIRS_DOWN])
def test_foot_model_keeps_heel_and_toe_on_the_tread_and_over_the_terrain(kind):
    """With the G1's foot (toe 0.13 m, heel 0.05 m about the sole) the landed heel and toe
    stand on the target's tread, and at every phase the swing's heel and toe (at the sole's
    height) are above the terrain, up and down the flights, from every lift-off pose whose
    foot stands on its tread (the random starts also put toes inside risers)."""
    ccfg = foot_consistency()
    grid = generate(single_config(kind, num_levels=2, edge_margin_m=ccfg.foothold_margin_m))
    idx = build_index(build_footholds(grid), grid.heightfield)
    cmd, gait, cfg = _random_starts(grid, idx, 4_000, seed=11)
    hf = grid.heightfield
    yaw_0 = gait.swing_start_yaw_w
    fwd_0 = torch.stack([yaw_0.cos(), yaw_0.sin()], -1)
    standing = torch.ones_like(yaw_0, dtype=torch.bool)
    for reach in (ccfg.foot_toe_m, -ccfg.foot_heel_m):
        under = hf.height_at(gait.swing_start_pos_w[:, :2] + reach * fwd_0)
        standing &= (under - gait.swing_start_pos_w[:, 2]).abs() <= 1e-3
    assert standing.float().mean() > 0.5
    keep = standing.nonzero()[:, 0]
    cmd = cmd[keep]
    gait = GaitState(**{f.name: getattr(gait, f.name)[keep] for f in dataclasses.fields(gait)})
    for phase in torch.linspace(0.0, 0.999 * cfg.T, 9):
        gait = dataclasses.replace(gait, phase_time=torch.full_like(gait.phase_time, phase))
        ref = consistent_reference(cmd, gait, cfg, idx, ccfg, check=True)
        tgt, yaw_t = ref.step_target_pos_w, ref.step_target_yaw_w
        fwd_t = torch.stack([yaw_t.cos(), yaw_t.sin()], -1)
        for reach in (ccfg.foot_toe_m, -ccfg.foot_heel_m):
            under = hf.height_at(tgt[:, :2] + reach * fwd_t)
            assert (under - tgt[:, 2]).abs().max() <= 1e-3  # the whole foot on one tread
        # The swing foot's x-y path from lift-off to touchdown, as the hull scans it
        b = ref.bezier[:, None]
        fwd_0 = torch.stack([ref.swing_start_yaw_w.cos(), ref.swing_start_yaw_w.sin()], -1)
        sole_z = ref.swing_pos_w[:, 2] - ref.swing_lift
        for reach in (ccfg.foot_toe_m, -ccfg.foot_heel_m):
            p0 = ref.swing_start_pos_w[:, :2] + reach * fwd_0
            p1 = tgt[:, :2] + reach * fwd_t
            under = hf.height_at(p0 + b * (p1 - p0))
            assert (under - sole_z).max() <= 1e-3  # hull >= terrain along the heel and toe


def test_foot_model_defaults_to_the_paper_sole_point():
    # Both lengths 0: the foot centre is the sole point, no extra hull paths (the paper).
    assert ConsistencyConfig().foot_centre_m == 0.0
    ccfg = foot_consistency()
    # (0.13 - 0.05) / 2 = 0.04 ahead of the sole; margin 0.05 + 0.18 / 2 = 0.14
    assert abs(ccfg.foot_centre_m - 0.04) <= 1e-12
    assert abs(ccfg.foothold_margin_m - 0.14) <= 1e-12
    with pytest.raises(ConfigError, match="foot_toe_m"):
        ConsistencyConfig(foot_toe_m=-0.1)


def _flight_start(ccfg: ConsistencyConfig, kind, speeds):
    """A tile with a flight of ten 0.10 m risers and standing gaits 0.3 m before it facing +x,
    one per forward speed: ``(grid, index, cfg, gait, cmd)``."""
    tc = single_config(kind, size_m=10.0, step_height_m=(0.1, 0.1),
                       edge_margin_m=ccfg.foothold_margin_m)  # fmt: skip
    grid = generate(tc)
    idx = build_index(build_footholds(grid), grid.heightfield)
    cx, cy = grid.sub(0, 0).centre_xy_w
    n, cfg = len(speeds), ReferenceConfig()
    xy = torch.tensor([[cx + 1.2, cy]]).expand(n, 2)
    gait = GaitState.standing(n, cfg, base_xy_w=xy, base_yaw_w=torch.zeros(n),
                              ground_z_w=grid.heightfield.height_at(xy))  # fmt: skip
    cmd = torch.zeros(n, 3)
    cmd[:, 0] = torch.tensor(speeds)
    return grid, idx, cfg, gait, cmd


def _walk(ccfg: ConsistencyConfig, kind, speeds, seconds: float = 8.0, landing_noise_m=0.0):
    """Stance-sole rise and advance after walking the reference with perfect tracking (every
    swing foot lands on its target; with ``landing_noise_m``, off it along x by up to that,
    uniform, on the terrain) from 0.3 m before a flight of ten 0.10 m risers, along +x."""
    grid, idx, cfg, gait, cmd = _flight_start(ccfg, kind, speeds)
    n = len(speeds)
    start = gait.stance_pos_w.clone()
    rng = torch.Generator().manual_seed(0)
    for _ in range(int(round(seconds / 0.02))):
        ref = consistent_reference(cmd, gait, cfg, idx, ccfg)
        target = ref.step_target_pos_w
        if landing_noise_m:
            target = target.clone()
            target[:, 0] += landing_noise_m * (2 * torch.rand(n, generator=rng) - 1)
            target[:, 2] = grid.heightfield.height_at(target[:, :2])
        gait = gait.advance(0.02, cfg, target, ref.step_target_yaw_w)
    return gait.stance_pos_w[:, 2] - start[:, 2], gait.stance_pos_w[:, 0] - start[:, 0]


@pytest.mark.parametrize(
    "kind, sign", [(TerrainType.STAIRS_DOWN, 1.0), (TerrainType.STAIRS_UP, -1.0)]
)
def test_the_foot_reference_climbs_at_slow_commands_where_the_nearest_foothold_stalls(kind, sign):
    speeds = [0.2, 0.3, 0.5]
    # The foot centre's window on a 0.3 m tread is 0.02 m wide: at 0.2-0.3 m/s the flat step
    # (0.08-0.12 m) rounds to the stance foot's tread and the nearest rule steps in place.
    rise, advance = _walk(foot_consistency(step_progress_m=0.0), kind, speeds)
    assert torch.all(rise[:2] == 0.0) and torch.all(advance[:2] < 0.2)
    # With the look-ahead it climbs step-to: in 8 s (20 steps) nine risers at every speed
    # (0.3 m before the flight: 9 treads x 0.3 m + 0.3 m = 3.0 m of which the stance foot
    # covers 2.8 m).
    rise, advance = _walk(foot_consistency(), kind, speeds)
    assert torch.all(sign * rise >= 0.9 - 1e-4) and torch.all(advance > 2.7)


def test_the_foot_reference_climbs_when_the_landings_miss_their_footsteps():
    """A policy lands 0.05-0.1 m off the reference's footsteps on stairs (docs/training.md,
    run 7a); the reference re-anchors on where each foot landed and still climbs: twenty walks
    at 0.2-0.6 m/s with every landing off by up to +-0.1 m along x rise 0.9 m of the 1.0 m
    flight on average in 8 s (measured 0.96), none stays on the ground."""
    rise, _ = _walk(foot_consistency(), TerrainType.STAIRS_DOWN, [0.2, 0.3, 0.4, 0.5, 0.6] * 4,
                    landing_noise_m=0.1)  # fmt: skip
    assert rise.mean() >= 0.9 and rise.min() >= 0.3, rise
