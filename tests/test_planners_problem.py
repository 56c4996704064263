"""NavProblem: linearisation vs finite differences, QP vs an independent cvxpy formulation."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from planners import Ellipse, HalfPlane, NavConfig, NavProblem, dynamics, rollout
from planners.problem import obstacle_quadratic
from torchref.exceptions import ConfigError

OBS = [
    Ellipse((2.0, 0.3), (0.6, 0.4), 0.5),
    Ellipse((3.5, -1.0), (0.5, 0.9), -0.2),
    HalfPlane((0.0, -1.0), -2.5),
]


def _random_point(rng, N=8):
    cfg = NavConfig(horizon=N)
    v = rng.uniform(cfg.v_min, cfg.v_max, size=(N, 3))
    z0 = np.array([0.1, -0.2, 0.4])
    z = rollout(z0, v, cfg.dt) + rng.normal(0, 0.05, (N + 1, 3))  # off the dynamics on purpose
    z[0] = z0
    return cfg, z0, z, v


def test_dynamics_golden():
    # theta = pi/2, v = (1, 0.5, 0.2), dt = 0.4: world velocity R(pi/2) [1, 0.5] = [-0.5, 1]
    # -> z1 = [0, 0, pi/2] + 0.4 * [-0.5, 1, 0.2] = [-0.2, 0.4, pi/2 + 0.08]
    z1 = dynamics(np.array([0.0, 0.0, np.pi / 2]), np.array([1.0, 0.5, 0.2]), 0.4)
    np.testing.assert_allclose(z1, [-0.2, 0.4, np.pi / 2 + 0.08], atol=1e-12)
    v = np.array([[1.0, 0.5, 0.2], [0.3, -0.1, -0.5]])
    z = rollout(np.array([0.0, 0.0, np.pi / 2]), v, 0.4)
    np.testing.assert_allclose(z[1], z1, atol=1e-12)
    np.testing.assert_allclose(z[2], dynamics(z1, v[1], 0.4), atol=1e-12)


def test_linearisation_matches_finite_differences():
    rng = np.random.default_rng(0)
    cfg, z0, z_bar, v_bar = _random_point(rng)
    N = cfg.horizon
    pb = NavProblem(cfg, len(OBS))
    quad = obstacle_quadratic(OBS)
    data = pb.linearise(z_bar, v_bar, z0, np.array([5.0, 1.0, 0.3]), *quad)
    A = pb.A_matrix(data).toarray()
    rb = pb.rows
    x_bar = pb.join(z_bar, v_bar, np.zeros(N))

    def dyn_residual(x):  # nonlinear: z_{k+1} - f(z_k, v_k)
        z, v, _ = pb.split(x)
        return (z[1:] - dynamics(z[:-1], v, cfg.dt)).ravel()

    def dcbf_rows(x):  # nonlinear: h(p_{k+1}) - (1 - alpha) h(p_k) + s_k, per (k, obstacle)
        z, _, s = pb.split(x)
        h = np.stack([ob.h(z[:, :2]) for ob in OBS], axis=1)
        return (h[1:] - (1 - cfg.alpha) * h[:-1] + s[:, None]).ravel()

    eps = 1e-6
    J_dyn = np.empty((3 * N, pb.n))
    J_cbf = np.empty((N * len(OBS), pb.n))
    for j in range(pb.n):
        e = np.zeros(pb.n)
        e[j] = eps
        J_dyn[:, j] = (dyn_residual(x_bar + e) - dyn_residual(x_bar - e)) / (2 * eps)
        J_cbf[:, j] = (dcbf_rows(x_bar + e) - dcbf_rows(x_bar - e)) / (2 * eps)
    np.testing.assert_allclose(A[rb["dynamics"]], J_dyn, atol=1e-7)
    # DCBF rows are divided by max(1, |grad h(p_{k+1})|): undo it before comparing
    scale = (
        1.0
        / np.maximum(
            1.0, np.linalg.norm(np.stack([ob.grad(z_bar[1:, :2]) for ob in OBS], axis=1), axis=2)
        ).ravel()
    )
    np.testing.assert_allclose(A[rb["dcbf"]] / scale[:, None], J_cbf, atol=1e-6)
    # The constant terms: at x_bar, the linear rows reproduce the nonlinear values.
    lin_dyn = A[rb["dynamics"]] @ x_bar - data.l[rb["dynamics"]]
    np.testing.assert_allclose(lin_dyn, dyn_residual(x_bar), atol=1e-10)
    lin_cbf = (A[rb["dcbf"]] @ x_bar - data.l[rb["dcbf"]]) / scale
    np.testing.assert_allclose(lin_cbf, dcbf_rows(x_bar) - cfg.delta, atol=1e-9)


def test_pattern_keeps_explicit_zeros():
    cfg = NavConfig(horizon=5)
    pb = NavProblem(cfg, 2)
    quad = obstacle_quadratic([OBS[0], None])  # an unused slot has an all-zero gradient
    z = np.zeros((6, 3))
    v = np.zeros((5, 3))  # zero speed: the heading coupling entries are exactly 0
    data = pb.linearise(z, v, z[0], np.array([1.0, 0.0, 0.0]), *quad)
    A = pb.A_matrix(data)
    assert A.nnz == pb.A_pattern.nnz
    assert np.sum(data.A_data == 0.0) > 0
    np.testing.assert_array_equal(A.indices, pb.A_pattern.indices)


def _cvxpy_qp(cfg, z0, goal, z_bar, v_bar, obstacles):
    """The SQP subproblem written from scratch with cvxpy (FD Jacobians of the dynamics)."""
    N, dt, a1 = cfg.horizon, cfg.dt, 1 - cfg.alpha
    z = cp.Variable((N + 1, 3))
    v = cp.Variable((N, 3))
    s = cp.Variable(N)
    cons = [z[0] == z0, s >= 0, v >= np.array(cfg.v_min)[None], v <= np.array(cfg.v_max)[None]]
    eps = 1e-7
    for k in range(N):
        f = dynamics(z_bar[k], v_bar[k], dt)
        zk, vk = z_bar[k], v_bar[k]
        Az = np.stack(
            [(dynamics(zk + eps * e, vk, dt) - dynamics(zk - eps * e, vk, dt)) / (2 * eps)
             for e in np.eye(3)],
            axis=1,
        )  # fmt: skip
        Bv = np.stack(
            [(dynamics(zk, vk + eps * e, dt) - dynamics(zk, vk - eps * e, dt)) / (2 * eps)
             for e in np.eye(3)],
            axis=1,
        )  # fmt: skip
        cons.append(z[k + 1] == f + Az @ (z[k] - z_bar[k]) + Bv @ (v[k] - v_bar[k]))
        for ob in obstacles:
            hn, gn = ob.h(z_bar[k + 1, :2]), ob.grad(z_bar[k + 1, :2])
            hp, gp = ob.h(z_bar[k, :2]), ob.grad(z_bar[k, :2])
            lin_next = hn + gn @ (z[k + 1, :2] - z_bar[k + 1, :2])
            g_lin = lin_next - a1 * (hp + gp @ (z[k, :2] - z_bar[k, :2]))
            cons.append(g_lin + s[k] >= cfg.delta)
    e_bar = z_bar[:, 2] - goal[2]
    dth = z[:, 2] - z_bar[:, 2]
    # Gauss-Newton model of q_th (sin^2 e + (1 - cos e)^2) = 2 q_th (1 - cos e) around e_bar:
    # gradient 2 q_th sin e_bar, Hessian J^T J of residuals (sin e, 1 - cos e) -> 2 q_th.
    cost = cfg.q_xy * cp.sum_squares(z[:, :2] - goal[None, :2])
    cost += cfg.q_theta * cp.sum(2 * np.sin(e_bar) @ dth + cp.sum_squares(dth))
    cost += cp.sum(cp.multiply(np.array(cfg.r)[None], cp.square(v)))
    cost += cfg.slack_weight * cp.sum(s)
    return cp.Problem(cp.Minimize(cost), cons), z, v, s


def test_qp_matches_cvxpy():
    rng = np.random.default_rng(1)
    cfg, z0, z_bar, v_bar = _random_point(rng, N=6)
    goal = np.array([4.0, 0.5, 2.8])
    pb = NavProblem(cfg, len(OBS))
    data = pb.linearise(z_bar, v_bar, z0, goal, *obstacle_quadratic(OBS))
    prob, z, v, s = _cvxpy_qp(cfg, z0, goal, z_bar, v_bar, OBS)

    # 1) same objective up to a constant at random points
    diffs = []
    for _ in range(3):
        x = rng.normal(size=pb.n)
        zx, vx, sx = pb.split(x)
        z.value, v.value, s.value = zx, vx, sx
        ours = 0.5 * x @ (pb.P @ x) + data.q @ x
        diffs.append(prob.objective.value - ours)
    np.testing.assert_allclose(diffs, diffs[0], rtol=0, atol=1e-8)

    # 2) same optimum
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL
    solver = osqp.OSQP()
    solver.setup(pb.P, data.q, pb.A_matrix(data), data.l, data.u, verbose=False,
                 eps_abs=1e-9, eps_rel=1e-9, max_iter=200000, polishing=True)  # fmt: skip
    res = solver.solve(raise_error=False)
    assert res.info.status == "solved"
    zo, vo, so = pb.split(res.x)
    np.testing.assert_allclose(zo, z.value, atol=1e-5)
    np.testing.assert_allclose(vo, v.value, atol=1e-5)
    np.testing.assert_allclose(so, s.value, atol=1e-5)


def test_config_errors():
    with pytest.raises(ConfigError, match="horizon"):
        NavConfig(horizon=0)
    with pytest.raises(ConfigError, match="dt"):
        NavConfig(dt=-1.0)
    with pytest.raises(ConfigError, match="alpha"):
        NavConfig(alpha=1.5)
    with pytest.raises(ConfigError, match="v_max"):
        NavConfig(v_min=(0.0, 0.0, 0.0), v_max=(0.0, 1.0, 1.0))
    with pytest.raises(ConfigError, match="r must"):
        NavConfig(r=(0.1, 0.0, 0.1))


def test_lagrangian_hessian_matches_finite_differences():
    rng = np.random.default_rng(3)
    cfg, z0, z_bar, v_bar = _random_point(rng, N=5)
    pb = NavProblem(cfg, 1)
    y = rng.normal(size=(5, 3)) * 10.0
    diag = pb.P.diagonal()
    data, d, blocks = pb.hessian(z_bar, v_bar, y, diag, -np.inf)  # no projection

    def lagrangian(x):  # GN cost part 1/2 x^T P x plus y^T (z_{k+1} - f(z_k, v_k))
        z, v, _ = pb.split(x)
        return 0.5 * x @ (pb.P @ x) + np.sum(y * (z[1:] - dynamics(z[:-1], v, cfg.dt)))

    x0 = pb.join(z_bar, v_bar, np.zeros(5))
    H_full = _dense_hessian(pb, data)
    eps = 1e-4
    for j in rng.choice(pb.n, 12, replace=False):
        ej = np.zeros(pb.n)
        ej[j] = eps
        for i in range(pb.n):
            ei = np.zeros(pb.n)
            ei[i] = eps
            fd = (
                lagrangian(x0 + ei + ej) - lagrangian(x0 + ei - ej)
                - lagrangian(x0 - ei + ej) + lagrangian(x0 - ei - ej)
            ) / (4 * eps * eps)  # fmt: skip
            assert abs(H_full[i, j] - fd) < 1e-5, (i, j, H_full[i, j], fd)
    # the projected Hessian is convex and its fast product equals the matrix product
    data, d, blocks = pb.hessian(z_bar, v_bar, y, diag + 0.1, 0.05)
    H = _dense_hessian(pb, data)
    assert np.linalg.eigvalsh(H).min() >= 0.05 - 1e-9
    x = rng.normal(size=pb.n)
    np.testing.assert_allclose(pb.hessian_matvec(d, blocks, x), H @ x, atol=1e-12)


def _dense_hessian(pb, data):
    """Dense symmetric matrix from upper-triangular CSC values on ``pb.H_pattern``."""
    U = sp.csc_matrix((data, pb.H_pattern.indices, pb.H_pattern.indptr), shape=pb.H_pattern.shape)
    U = U.toarray()
    return U + U.T - np.diag(np.diag(U))
