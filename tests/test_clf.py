"""CLF-RL rewards: CARE solution, Lyapunov function, rewards, V_dot, wrap, gradients, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import torch

from torchref import clf
from torchref.exceptions import ConfigError, ShapeError
from torchref.rotations import box_minus, so3_exp, yaw_to_matrix


def all_configs() -> list[clf.ObjectiveConfig]:
    custom = clf.ObjectiveConfig(
        dim=3, q_pos=(1.0, 10.0, 100.0), q_vel=(0.5, 2.0, 0.0), r=(1.0, 0.1, 3.0)
    )
    return [*clf.CLFConfig().objectives().values(), custom]


@pytest.mark.parametrize("cfg", all_configs())
def test_P_solves_the_care_and_is_positive_definite(cfg):
    obj = clf.CLFObjective(cfg, dtype=torch.float64)
    A, B, Q, R = clf.care_system(cfg)
    P = obj.P
    residual = A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T @ P) + Q
    assert np.abs(residual).max() <= 1e-9
    assert np.linalg.eigvalsh(P).min() > 0
    # the feedback gain stabilises the error dynamics
    assert np.linalg.eigvals(A - B @ obj.K).real.max() < 0


def test_double_integrator_golden_P():
    # q_pos = q_vel = r = 1: P = [[a, b], [b, c]] with b^2 = 1, a = b c, c^2 = 2 b + 1
    # -> b = 1, c = a = sqrt(3)
    obj = clf.CLFObjective(clf.ObjectiveConfig(dim=1), dtype=torch.float64)
    np.testing.assert_allclose(obj.P, [[math.sqrt(3), 1.0], [1.0, math.sqrt(3)]], atol=1e-12)
    np.testing.assert_allclose(obj.K, [[1.0, math.sqrt(3)]], atol=1e-12)


@pytest.mark.parametrize("cfg", all_configs())
def test_V_is_the_quadratic_form_nonnegative_and_zero_at_zero(cfg):
    obj = clf.CLFObjective(cfg, dtype=torch.float64)
    e, ed = (
        torch.randn(500, cfg.dim, dtype=torch.float64),
        torch.randn(500, cfg.dim, dtype=torch.float64),
    )
    V = obj.value(e, ed)
    eta = torch.cat([e, ed], dim=-1)
    P = torch.from_numpy(obj.P)
    torch.testing.assert_close(V, torch.einsum("bi,ij,bj->b", eta, P, eta))
    assert torch.all(V >= 0)
    z = torch.zeros(3, cfg.dim, dtype=torch.float64)
    assert torch.equal(obj.value(z, z), torch.zeros(3, dtype=torch.float64))


def test_identical_outputs_give_zero_error():
    R = so3_exp(torch.randn(8, 3, dtype=torch.float64))
    y = torch.randn(8, 3, dtype=torch.float64)
    w = torch.randn(8, 3, dtype=torch.float64)
    e, ed = clf.output_errors([clf.EuclideanOutput(y, y, w, w), clf.RotationOutput(R, R, w, w)])
    assert torch.equal(e[:, :3], torch.zeros_like(y)) and torch.equal(
        ed, torch.zeros(8, 6, dtype=torch.float64)
    )
    assert e.abs().max() < 1e-15  # log(R R^T) in floating point


def test_rewards_in_unit_interval_and_golden():
    V = torch.tensor([0.0, 1.0, 1e3, 1e8], dtype=torch.float32)
    r = clf.reward_v(V, sigma1=2.0)
    # exp(-0 / 4) = 1, exp(-1 / 4) = 0.7788; huge V stays > 0 (exponent capped at 80)
    torch.testing.assert_close(r[:2], torch.tensor([1.0, math.exp(-0.25)]))
    assert torch.all(r > 0) and torch.all(r <= 1)
    rd = clf.reward_vdot(torch.tensor([1e9, -5.0, 0.0]), torch.tensor([1.0, 1.0, 1.0]), 2.0, 1.0)
    assert torch.all(rd > 0) and torch.all(rd <= 1)
    # [V_dot + alpha V]_+ = [-5 + 2]_+ = 0 -> 1; [0 + 2]_+ = 2 -> exp(-2)
    torch.testing.assert_close(rd[1:], torch.tensor([1.0, math.exp(-2.0)]))
    total = clf.clf_reward(r, r, 0.5, 1.5)
    assert torch.all(total > 0) and torch.all(total <= 2.0)


def test_r_vdot_is_one_when_V_decays_at_least_at_alpha():
    alpha, dt = 2.0, 0.02
    V_prev = torch.rand(100, dtype=torch.float64) * 10 + 0.1
    has = torch.ones(100, dtype=torch.bool)
    for rate in (alpha, 1.5 * alpha, 10 * alpha):
        V = V_prev * math.exp(-rate * dt)
        Vd = clf.lyapunov_rate(V, V_prev, has, dt)
        assert torch.all(clf.reward_vdot(Vd, V, alpha, 0.5) == 1.0)
    V = V_prev * math.exp(-0.5 * alpha * dt)  # too slow a decay is penalised
    assert torch.all(clf.reward_vdot(clf.lyapunov_rate(V, V_prev, has, dt), V, alpha, 0.5) < 1.0)
    # no valid previous value: V_dot = 0
    Vd = clf.lyapunov_rate(V, V_prev, torch.zeros(100, dtype=torch.bool), dt)
    assert torch.equal(Vd, torch.zeros_like(V))


def test_backward_difference_converges_to_the_exact_rate():
    cfg = clf.pelvis_objective_config()
    obj = clf.CLFObjective(cfg, dtype=torch.float64)
    A, B, Q, R = clf.care_system(cfg)
    Acl = A - B @ obj.K
    eta0 = np.random.default_rng(0).normal(size=2 * cfg.dim) * 0.05
    t = 0.3
    n = cfg.dim

    def V_at(tt):
        eta = scipy.linalg.expm(Acl * tt) @ eta0
        return torch.tensor([eta @ obj.P @ eta])

    eta = scipy.linalg.expm(Acl * t) @ eta0
    e_ddot = (Acl @ eta)[n:]
    to_t = lambda x: torch.from_numpy(np.asarray(x))[None]  # noqa: E731
    exact = clf.lyapunov_rate_exact(
        to_t(eta[:n]), to_t(eta[n:]), to_t(e_ddot), obj.p11, obj.p12, obj.p22
    )
    # along the LQR closed loop dV/dt = -eta^T (Q + K^T R K) eta (the CARE identity)
    golden = -eta @ (Q + obj.K.T @ R @ obj.K) @ eta
    torch.testing.assert_close(
        exact, torch.tensor([golden], dtype=torch.float64), rtol=1e-9, atol=0
    )
    has = torch.ones(1, dtype=torch.bool)
    errs = [
        abs(float(clf.lyapunov_rate(V_at(t), V_at(t - dt), has, dt) - exact)) for dt in (1e-2, 1e-3)
    ]
    assert errs[1] < errs[0] / 5  # first-order convergence
    assert errs[1] < 1e-2 * abs(golden)


def test_orientation_error_across_the_wrap():
    obj = clf.CLFObjective(clf.ObjectiveConfig(dim=3), dtype=torch.float64)
    z = torch.zeros(1, 3, dtype=torch.float64)
    yaw = lambda deg: yaw_to_matrix(torch.tensor([math.radians(deg)], dtype=torch.float64))  # noqa: E731
    e_wrap, _ = clf.output_errors([clf.RotationOutput(yaw(179.0), yaw(-179.0), z, z)])
    e_small, _ = clf.output_errors([clf.RotationOutput(yaw(1.0), yaw(3.0), z, z)])
    torch.testing.assert_close(e_wrap, e_small)  # both -2 deg about z
    torch.testing.assert_close(obj.value(e_wrap, z), obj.value(e_small, z))
    # V of a 2 deg error: p11 * (2 deg)^2 with p11 = sqrt(3) (unit weights)
    torch.testing.assert_close(
        obj.value(e_wrap, z),
        torch.tensor([math.sqrt(3) * math.radians(2.0) ** 2], dtype=torch.float64),
    )


def test_gradcheck_float64():
    obj = clf.CLFObjective(clf.ObjectiveConfig(dim=6), dtype=torch.float64)
    R_d = so3_exp(torch.randn(3, 3, dtype=torch.float64))
    y_d = torch.randn(3, 3, dtype=torch.float64)
    w_d = torch.randn(3, 3, dtype=torch.float64)

    def f(y, rv, v, w):
        outs = [clf.EuclideanOutput(y, y_d, v, w_d), clf.RotationOutput(so3_exp(rv), R_d, w, w_d)]
        e, ed = clf.output_errors(outs)
        V = obj.value(e, ed)
        return torch.stack([V, clf.reward_v(V, 3.0), clf.reward_vdot(-0.1 * V, V, 0.05, 2.0)])

    args = tuple(torch.randn(3, 3, dtype=torch.float64, requires_grad=True) * 0.3 for _ in range(4))
    args = tuple(a.detach().requires_grad_(True) for a in args)
    assert torch.autograd.gradcheck(f, args)


def test_g1_clf_reward_runs_on_device(device):
    reward = clf.G1CLFReward(device=device, dtype=torch.float32)
    B = 5
    outs = {
        name: [clf.EuclideanOutput(*(torch.randn(B, o.dim, device=device) for _ in range(4)))]
        for name, o in reward.cfg.objectives().items()
    }
    V_prev = {k: torch.zeros(B, device=device) for k in outs}
    terms = reward.terms(outs, V_prev, torch.ones(B, dtype=torch.bool, device=device))
    for name, t in terms.items():
        assert t.r.shape == (B,) and t.r.device.type == device.type
        assert torch.all(t.r > 0) and torch.all(
            t.r <= reward.cfg.objectives()[name].w1 + reward.cfg.objectives()[name].w2
        )


def test_bad_configs_and_shapes():
    with pytest.raises(ConfigError, match="sigma1"):
        clf.ObjectiveConfig(dim=2, sigma1=0.0)
    with pytest.raises(ConfigError, match="r"):
        clf.ObjectiveConfig(dim=2, r=0.0)
    with pytest.raises(ConfigError, match="q_pos"):
        clf.ObjectiveConfig(dim=2, q_pos=(1.0, 2.0, 3.0))
    with pytest.raises(ConfigError, match="alpha"):
        clf.ObjectiveConfig(dim=2, alpha=-1.0)
    with pytest.raises(ConfigError, match="dim"):
        clf.ObjectiveConfig(dim=0)
    with pytest.raises(ConfigError, match="dt"):
        clf.CLFConfig(dt=0.0)
    obj = clf.CLFObjective(clf.ObjectiveConfig(dim=2))
    with pytest.raises(ShapeError, match="errors"):
        obj.value(torch.zeros(4, 3), torch.zeros(4, 3))


def test_output_errors_batch_rotations_in_order():
    """Several rotation outputs share one batched SO(3) log; each keeps its place."""
    B, d = 6, torch.float64
    R = [so3_exp(torch.randn(B, 3, dtype=d)) for _ in range(4)]
    y, y_d, w = (torch.randn(B, 5, dtype=d) for _ in range(3))
    om = [torch.randn(B, 3, dtype=d) for _ in range(4)]
    e, ed = clf.output_errors(
        [
            clf.RotationOutput(R[0], R[1], om[0], om[1]),
            clf.EuclideanOutput(y, y_d, w, y),
            clf.RotationOutput(R[2], R[3], om[2], om[3]),
        ]
    )
    torch.testing.assert_close(
        e, torch.cat([box_minus(R[0], R[1]), y - y_d, box_minus(R[2], R[3])], -1)
    )
    torch.testing.assert_close(ed, torch.cat([om[0] - om[1], w - y, om[2] - om[3]], -1))


def test_free_functions_broadcast_over_objectives():
    """Objectives side by side, (B, n_objectives) with one setting per objective (the layout
    of G1CLFReward.terms), give each objective's own (B,) values."""
    B, d = 32, torch.float64
    cfgs = [
        clf.ObjectiveConfig(dim=6, sigma1=2.0, sigma2=3.0, alpha=1.0, w1=0.5, w2=1.5),
        clf.ObjectiveConfig(dim=2, q_pos=4.0, sigma1=0.7, sigma2=1.1, alpha=0.0),
        clf.ObjectiveConfig(dim=17, r=0.2, sigma1=4.5, sigma2=6.5, alpha=2.0, w1=2.0),
    ]
    objs = [clf.CLFObjective(c, dtype=d) for c in cfgs]
    bounds = np.cumsum([0] + [c.dim for c in cfgs])
    segments = list(zip(bounds[:-1].tolist(), bounds[1:].tolist()))
    e, ed = torch.randn(B, bounds[-1], dtype=d) * 0.3, torch.randn(B, bounds[-1], dtype=d)
    V_prev, has = torch.rand(B, 3, dtype=d) * 20, torch.rand(B) < 0.5
    per = lambda name: torch.cat([getattr(o, name) for o in objs])  # noqa: E731
    V = clf.lyapunov_value(e, ed, per("p11"), per("p12"), per("p22"), segments)
    V_dot = clf.lyapunov_rate(V, V_prev, has[:, None], 0.02)
    t = lambda vals: torch.tensor(vals, dtype=d)  # noqa: E731
    r_v = clf.reward_v(V, t([c.sigma1 for c in cfgs]))
    r_vdot = clf.reward_vdot(V_dot, V, t([c.alpha for c in cfgs]), t([c.sigma2 for c in cfgs]))
    r = clf.clf_reward(r_v, r_vdot, t([c.w1 for c in cfgs]), t([c.w2 for c in cfgs]))
    assert V.shape == V_dot.shape == r.shape == (B, 3)
    for k, ((a, b), o, c) in enumerate(zip(segments, objs, cfgs)):
        V_k = o.value(e[:, a:b], ed[:, a:b])
        Vd_k = clf.lyapunov_rate(V_k, V_prev[:, k], has, 0.02)
        rv_k = clf.reward_v(V_k, c.sigma1)
        rvd_k = clf.reward_vdot(Vd_k, V_k, c.alpha, c.sigma2)
        torch.testing.assert_close(V[:, k], V_k)
        torch.testing.assert_close(V_dot[:, k], Vd_k)
        torch.testing.assert_close(r_v[:, k], rv_k)
        torch.testing.assert_close(r_vdot[:, k], rvd_k)
        torch.testing.assert_close(r[:, k], clf.clf_reward(rv_k, rvd_k, c.w1, c.w2))


def test_fused_g1_terms_match_per_objective_terms():
    reward = clf.G1CLFReward(dtype=torch.float64)
    B = 16
    d = torch.float64

    def rnd(k):
        return torch.randn(B, k, dtype=d)

    outs = {
        "pelvis": [clf.EuclideanOutput(rnd(3), rnd(3), rnd(3), rnd(3)),
                   clf.RotationOutput(so3_exp(rnd(3)), so3_exp(rnd(3)), rnd(3), rnd(3))],
        "swing_foot": [clf.EuclideanOutput(rnd(3), rnd(3), rnd(3), rnd(3)),
                       clf.RotationOutput(so3_exp(rnd(3)), so3_exp(rnd(3)), rnd(3), rnd(3))],
        "joints": [clf.EuclideanOutput(rnd(17), rnd(17), rnd(17), rnd(17))],
    }  # fmt: skip
    V_prev = {k: torch.rand(B, dtype=d) * 50 for k in outs}
    has = torch.rand(B) < 0.7
    fused = reward.terms(outs, V_prev, has)
    for name, obj in reward.objectives.items():
        ref = obj.terms(outs[name], V_prev[name], has, reward.cfg.dt)
        for field in ("V", "V_dot", "r_v", "r_vdot", "r"):
            torch.testing.assert_close(getattr(fused[name], field), getattr(ref, field))
