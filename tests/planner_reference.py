"""The numpy implementations of the planner's hot paths, kept as the kernels' reference.

These are :mod:`planners.problem`'s functions as they were before they moved into the numba
kernels of :mod:`planners.kernels` (vectorised numpy, one array op per term), written as free
functions of the :class:`~planners.problem.NavProblem`. The linearisation builds its own
COO buffers in the order ``NavProblem.constraint_csc_order`` documents and permutes them with
it, exactly as the method did.
"""

from __future__ import annotations

import numpy as np

from planners.problem import NavProblem
from torchref.exceptions import ShapeError


def rollout(z0: np.ndarray, v: np.ndarray, dt: float) -> np.ndarray:
    """States from ``z0`` under inputs ``v``. Shape: ``(3,), (N, 3) -> (N + 1, 3)``."""
    # The heading does not depend on the position, so Euler integration is two cumsums.
    z = np.empty((v.shape[0] + 1, 3))
    z[0] = z0
    z[1:, 2] = z0[2] + dt * np.cumsum(v[:, 2])
    th = z[:-1, 2]
    c, s = np.cos(th), np.sin(th)
    z[1:, 0] = z0[0] + dt * np.cumsum(c * v[:, 0] - s * v[:, 1])
    z[1:, 1] = z0[1] + dt * np.cumsum(s * v[:, 0] + c * v[:, 1])
    return z


def cost(pb: NavProblem, z, v, goal, s=None, v_ref=None) -> float:
    """Objective ``J`` (plus the slack penalty when ``s`` is given)."""
    cfg = pb.config
    N = cfg.horizon
    r_flat = np.tile(np.asarray(cfg.r), N)
    rc_flat = np.tile(np.asarray(cfg.r_consistency), N)
    dp = (z[:, :2] - goal[:2]).ravel()
    J = cfg.q_xy * float(dp @ dp)
    J += cfg.q_theta * float(np.sum(2.0 - 2.0 * np.cos(z[:, 2] - goal[2])))
    vf = v.ravel()
    J += float((vf * vf) @ r_flat)
    if np.any(rc_flat > 0.0):
        dv = vf if v_ref is None else vf - v_ref.ravel()
        J += float((dv * dv) @ rc_flat)
    if s is not None and cfg.slack_weight is not None:
        J += cfg.slack_weight * float(np.sum(s))
    return J


def dcbf(pb: NavProblem, z, M, w, c0) -> np.ndarray:
    """``h(p_{k+1}) - (1 - alpha) h(p_k) - delta``. Shape: ``(N, K)``."""
    h = NavProblem.barrier_values(z[:, :2], M, w, c0)
    return h[1:] - (1.0 - pb.config.alpha) * h[:-1] - pb.config.delta


def cost_and_violation(pb: NavProblem, z, v, goal, M, w, c0, v_ref=None):
    """``J`` (no slack) and the per-step worst DCBF violation ``(N,)``, as the SQP had it."""
    viol = np.maximum(-np.min(dcbf(pb, z, M, w, c0), axis=1, initial=0.0), 0.0)
    return cost(pb, z, v, goal, v_ref=v_ref), viol


def linearise(pb: NavProblem, z_bar, v_bar, z0, goal, M, w, c0, v_ref=None) -> dict:
    """The SQP subproblem's values: ``q``, ``A_data``, ``l``, ``u``, ``dcbf_scale``."""
    cfg = pb.config
    N, K, dt = cfg.horizon, pb.num_slots, cfg.dt
    if z_bar.shape != (N + 1, 3) or v_bar.shape != (N, 3):
        raise ShapeError(f"z_bar/v_bar must be ({N + 1}, 3)/({N}, 3)")
    th = z_bar[:-1, 2]
    c, s = np.cos(th), np.sin(th)
    vp, vq = v_bar[:, 0], v_bar[:, 1]
    dx, dy = dt * (c * vp - s * vq), dt * (s * vp + c * vq)
    d02, d12 = -dy, dx
    dyn = np.zeros((N, 13))
    dyn[:, 0:3] = 1.0
    dyn[:, 3:6] = -1.0
    dyn[:, 12] = -dt
    dyn[:, 6], dyn[:, 7] = -d02, -d12
    dyn[:, 8], dyn[:, 9], dyn[:, 10], dyn[:, 11] = -dt * c, dt * s, -dt * s, -dt * c
    c_dyn = np.zeros((N, 3))
    c_dyn[:, 0] = -d02 * th
    c_dyn[:, 1] = -d12 * th

    p = z_bar[:, :2]
    h, gh = NavProblem.barrier(p, M, w, c0)
    a1 = 1.0 - cfg.alpha
    lin = h - gh[..., 0] * p[:, 0:1] - gh[..., 1] * p[:, 1:2]
    dcbf_lb = cfg.delta - lin[1:] + a1 * lin[:-1]
    g_next = gh[1:]
    scale = 1.0 / np.maximum(1.0, np.hypot(g_next[..., 0], g_next[..., 1]))
    cb = np.zeros((N, K, 5))
    cb[..., 0:2] = g_next * scale[..., None]
    cb[..., 2:4] = gh[:-1] * (-a1 * scale)[..., None]
    cb[..., 4] = scale
    n_dyn, n_cbf = 13 * N, 5 * N * K
    coo = np.ones(3 + n_dyn + n_cbf + 3 * N + 2 * N)
    coo[3 : 3 + n_dyn] = dyn.ravel()
    coo[3 + n_dyn : 3 + n_dyn + n_cbf] = cb.ravel()
    A_data = coo[pb.constraint_csc_order]

    rb = pb.rows
    l, u = np.empty(pb.m), np.empty(pb.m)
    l[rb["dcbf"]], u[rb["dcbf"]] = -np.inf, np.inf
    l[rb["input"]], u[rb["input"]] = np.tile(cfg.v_min, N), np.tile(cfg.v_max, N)
    l[rb["slack"]] = 0.0
    u[rb["slack"]] = np.inf if cfg.slack_weight is not None else 0.0
    l[rb["heading"]], u[rb["heading"]] = -np.inf, np.inf
    l[rb["init"]] = u[rb["init"]] = z0
    l[rb["dynamics"]] = u[rb["dynamics"]] = c_dyn.ravel()
    l[rb["dcbf"]] = (dcbf_lb * scale).ravel()

    q = np.zeros(pb.n)
    q[pb.n_z + pb.n_v :] = cfg.slack_weight if cfg.slack_weight is not None else 0.0
    qz = q[: pb.n_z].reshape(N + 1, 3)
    qz[:, 0] = -2.0 * cfg.q_xy * goal[0]
    qz[:, 1] = -2.0 * cfg.q_xy * goal[1]
    qz[:, 2] = 2.0 * cfg.q_theta * (np.sin(z_bar[:, 2] - goal[2]) - z_bar[:, 2])
    if v_ref is not None:
        r_c = np.asarray(cfg.r_consistency)
        q[pb.n_z : pb.n_z + pb.n_v] = (-2.0 * r_c * v_ref).ravel()
    return {"q": q, "A_data": A_data, "l": l, "u": u, "dcbf_scale": scale}


def hessian(pb: NavProblem, z_bar, v_bar, y_dyn, diag, floor):
    """``(data, d, blocks)`` of the projected Lagrangian Hessian (``np.linalg.eigh``)."""
    dt = pb.config.dt
    th = z_bar[:-1, 2]
    c, s = np.cos(th), np.sin(th)
    vp, vq = v_bar[:, 0], v_bar[:, 1]
    fx, fy = dt * (c * vp - s * vq), dt * (s * vp + c * vq)
    lx, ly = y_dyn[:, 0], y_dyn[:, 1]
    idx = pb.hessian_block_index
    B = np.zeros((th.size, 3, 3))
    B[:, 0, 0] = diag[idx[:, 0]] + lx * fx + ly * fy
    B[:, 1, 1] = diag[idx[:, 1]]
    B[:, 2, 2] = diag[idx[:, 2]]
    B[:, 0, 1] = B[:, 1, 0] = lx * dt * s - ly * dt * c
    B[:, 0, 2] = B[:, 2, 0] = lx * dt * c + ly * dt * s
    w, V = np.linalg.eigh(B)
    B = (V * np.maximum(w, floor)[:, None, :]) @ V.transpose(0, 2, 1)
    d = diag.copy()
    d[idx[:, 0]], d[idx[:, 1]], d[idx[:, 2]] = B[:, 0, 0], B[:, 1, 1], B[:, 2, 2]
    data = np.concatenate([d, B[:, 0, 1], B[:, 0, 2], B[:, 1, 2]])[pb.hessian_csc_order]
    return data, d, B


def hessian_matvec(pb: NavProblem, d, blocks, x) -> np.ndarray:
    """``H x`` for the Hessian of :func:`hessian`. Shape: ``(n,) -> (n,)``."""
    out = d * x
    idx = pb.hessian_block_index
    xb = x[idx]
    off = blocks.copy()
    off[:, [0, 1, 2], [0, 1, 2]] = 0.0
    out[idx.ravel()] += np.einsum("kij,kj->ki", off, xb).ravel()
    return out
