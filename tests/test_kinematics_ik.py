"""Batched leg IK: reaches FK-generated targets, flags unreachable ones, never NaN."""

from __future__ import annotations

import pytest
import torch

from torchref.exceptions import ConfigError, NonFiniteError, ShapeError
from torchref.ik import IKConfig, IKTarget, ik, velocity_ik
from torchref.kinematics import G1Kinematics
from torchref.robots import g1

# A walking workspace per leg (left; the right leg mirrors roll and yaw): hip pitch, hip roll,
# hip yaw, knee, ankle pitch, ankle roll (rad). Every value lies inside the MJCF limits.
BOX_LO = torch.tensor([-1.2, -0.3, -0.5, 0.0, -0.8, -0.26], dtype=torch.float64)
BOX_HI = torch.tensor([0.8, 0.4, 0.5, 2.0, 0.5, 0.26], dtype=torch.float64)
MIRROR = torch.tensor([1.0, -1.0, -1.0, 1.0, 1.0, -1.0], dtype=torch.float64)


@pytest.fixture(scope="module")
def kin() -> G1Kinematics:
    return G1Kinematics(dtype=torch.float64)


def random_walking_qpos(kin: G1Kinematics, n: int) -> torch.Tensor:
    q = kin.default_qpos.repeat(n, 1)
    q[:, 0:3] = torch.randn(n, 3, dtype=torch.float64)
    quat = torch.randn(n, 4, dtype=torch.float64)
    q[:, 3:7] = quat / quat.norm(dim=-1, keepdim=True)
    r = torch.rand(n, 2, 6, dtype=torch.float64)
    q[:, 7:13] = BOX_LO + (BOX_HI - BOX_LO) * r[:, 0]
    q[:, 13:19] = (BOX_LO + (BOX_HI - BOX_LO) * r[:, 1]) * MIRROR
    lo, hi = kin.joint_lower[12:], kin.joint_upper[12:]
    q[:, 19:] = lo + (hi - lo) * torch.rand(n, 17, dtype=torch.float64)
    assert torch.all(q[:, 7:] >= kin.joint_lower) and torch.all(q[:, 7:] <= kin.joint_upper)
    return q


def target_from_qpos(kin: G1Kinematics, qpos: torch.Tensor) -> IKTarget:
    R, p = kin.forward_unchecked(qpos)
    Rs, ps = kin.frames_unchecked(R, p, kin.frame_spec(list(g1.SOLE_FRAMES)))
    return IKTarget(p[:, 0], R[:, 0], ps, Rs, qpos[:, 19:])


def sole_errors(kin: G1Kinematics, qpos: torch.Tensor, target: IKTarget):
    """Errors of the solution re-measured by forward kinematics (independent of the solver)."""
    R, p = kin.forward_unchecked(qpos)
    Rs, ps = kin.frames_unchecked(R, p, kin.frame_spec(list(g1.SOLE_FRAMES)))
    dp = (ps - target.sole_pos_w).norm(dim=-1)
    from torchref.rotations import so3_log

    da = so3_log(Rs @ target.sole_rot_w.transpose(-1, -2)).norm(dim=-1)
    return dp, da


def test_ik_reaches_1000_random_reachable_targets(kin):
    qpos = random_walking_qpos(kin, 1000)
    target = target_from_qpos(kin, qpos)
    res = ik(kin, target, IKConfig(iterations=40, seeds=1))
    dp, da = sole_errors(kin, res.qpos, target)
    assert torch.isfinite(res.qpos).all()
    assert res.converged.all(), f"{int((~res.converged).sum())} of 1000 did not converge"
    assert dp.max() <= 1e-3 and da.max() <= 1e-3, (dp.max(), da.max())
    # the solver's own error report agrees with FK
    torch.testing.assert_close(res.pos_err, dp, atol=1e-9, rtol=0)
    # pelvis pose and upper-body joints are copied from the target
    torch.testing.assert_close(res.qpos[:, 0:3], target.pelvis_pos_w)
    torch.testing.assert_close(res.qpos[:, 19:], target.upper_joints)
    R, _ = kin.forward_unchecked(res.qpos)
    torch.testing.assert_close(R[:, 0], target.pelvis_rot_w)
    assert torch.all(res.qpos[:, 7:] >= kin.joint_lower) and torch.all(
        res.qpos[:, 7:] <= kin.joint_upper
    )


def test_unreachable_targets_are_masked_not_nan(kin):
    qpos = random_walking_qpos(kin, 32)
    target = target_from_qpos(kin, qpos)
    far = torch.zeros(32, dtype=torch.bool)
    far[::2] = True
    # every other env: the left sole 2 m below the pelvis, beyond the 0.75 m leg
    drop = torch.tensor([0.0, 0.0, 2.0], dtype=torch.float64)
    target.sole_pos_w[far, 0] = target.pelvis_pos_w[far] - drop
    res = ik(kin, target, IKConfig(seeds=2))
    assert torch.isfinite(res.qpos).all() and torch.isfinite(res.pos_err).all()
    assert not res.converged[far].any()
    assert res.converged[~far].all()
    assert torch.all(res.pos_err[far, 0] > 1.0)
    # the mask is truthful: converged iff FK-measured errors are within tolerance
    dp, da = sole_errors(kin, res.qpos, target)
    ok = ((dp <= 1e-3) & (da <= 1e-3)).all(-1)
    assert torch.equal(ok, res.converged)


def test_full_joint_range_mask_is_truthful(kin):
    """Uniform joints over the whole MJCF range (legs folded, at limits): multi-start LM gets
    most of them, and ``converged`` reports exactly which."""
    n = 64
    qpos = kin.default_qpos.repeat(n, 1)
    qpos[:, 7:] = kin.joint_lower + (kin.joint_upper - kin.joint_lower) * torch.rand(
        n, 29, dtype=torch.float64
    )
    target = target_from_qpos(kin, qpos)
    res = ik(kin, target, IKConfig(iterations=40, seeds=8))
    dp, da = sole_errors(kin, res.qpos, target)
    assert torch.equal(((dp <= 1e-3) & (da <= 1e-3)).all(-1), res.converged)
    assert res.converged.float().mean() > 0.85


def test_ik_q_init_and_device(device):
    kin = G1Kinematics(device=device, dtype=torch.float64)
    qpos = kin.default_qpos.repeat(4, 1)
    qpos[:, 7:19] = torch.tensor(
        [-0.4, 0.05, 0.1, 0.8, -0.4, 0.02] * 2, dtype=torch.float64, device=device
    )
    target = target_from_qpos(kin, qpos)
    res = ik(kin, target, IKConfig(iterations=10, seeds=1), q_init=qpos[:, 7:19] + 0.01)
    assert res.converged.all() and res.qpos.device.type == device.type
    torch.testing.assert_close(res.qpos[:, 7:19], qpos[:, 7:19], atol=1e-6, rtol=0)


def test_ik_bad_inputs(kin):
    target = target_from_qpos(kin, kin.default_qpos.repeat(2, 1))
    with pytest.raises(ConfigError):
        ik(kin, target, IKConfig(iterations=0))
    with pytest.raises(ConfigError):
        ik(kin, target, IKConfig(seeds=0))
    bad = IKTarget(
        target.pelvis_pos_w,
        target.pelvis_rot_w,
        target.sole_pos_w[:, :1],
        target.sole_rot_w,
        target.upper_joints,
    )
    with pytest.raises(ShapeError, match="sole_pos_w"):
        ik(kin, bad)
    nan = target.upper_joints.clone()
    nan[0, 0] = float("nan")
    with pytest.raises(NonFiniteError, match="upper_joints"):
        ik(
            kin,
            IKTarget(
                target.pelvis_pos_w, target.pelvis_rot_w, target.sole_pos_w, target.sole_rot_w, nan
            ),
        )
    with pytest.raises(ShapeError, match="batch"):
        ik(
            kin,
            IKTarget(
                target.pelvis_pos_w[:1],
                target.pelvis_rot_w,
                target.sole_pos_w,
                target.sole_rot_w,
                target.upper_joints,
            ),
        )


def test_velocity_ik_reproduces_sole_twists(kin):
    qpos = random_walking_qpos(kin, 50)
    qpos[:, 10] = qpos[:, 10].clamp(min=0.3)  # left knee bent: away from the straight-leg
    qpos[:, 16] = qpos[:, 16].clamp(min=0.3)  # singularity, where the twist is exact
    base = torch.randn(50, 6, dtype=torch.float64)
    twist = torch.randn(50, 2, 6, dtype=torch.float64) * 0.3
    upper = torch.randn(50, 17, dtype=torch.float64)
    qvel = velocity_ik(kin, qpos, base, twist, upper)
    v, w = kin.frame_velocities(qpos, qvel, list(g1.SOLE_FRAMES))
    torch.testing.assert_close(torch.cat([v, w], dim=-1), twist, atol=1e-6, rtol=0)
    torch.testing.assert_close(qvel[:, :6], base)
    torch.testing.assert_close(qvel[:, 18:], upper)


def test_problem_and_solver_compose_to_ik(kin):
    """The problem has zero residual at the joints that generated its target; LM started
    there stays there; ik is build_leg_problem + solve_lm + best start per leg."""
    from torchref.ik import build_leg_problem, solve_lm

    qpos = random_walking_qpos(kin, 16)
    target = target_from_qpos(kin, qpos)
    q_true = torch.stack([qpos[:, g1.HINGE_QPOS_START :][:, s] for s in g1.LEG_SLICES], dim=1)
    cfg = IKConfig(iterations=5, seeds=2)
    problem = build_leg_problem(kin, target, cfg, q_init=q_true.reshape(16, 12))
    assert problem.starts == 3 and problem.q_start.shape == (16 * 3, 2, 6)
    r, J = problem.residual(problem.q_start)
    assert J.shape == (16 * 3, 2, 6, 6)
    assert r[::3].abs().max() < 1e-12  # each env's first start is q_init
    sol = solve_lm(problem, cfg)
    assert torch.all(sol.cost >= 0) and torch.isfinite(sol.q).all()
    torch.testing.assert_close(sol.q[::3], q_true, atol=1e-9, rtol=0)
    res = ik(kin, target, cfg, q_init=q_true.reshape(16, 12))
    assert res.converged.all()
    torch.testing.assert_close(
        res.qpos[:, g1.HINGE_QPOS_START :][:, :12], q_true.reshape(16, 12), atol=1e-9, rtol=0
    )
