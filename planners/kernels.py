"""Compiled (numba) kernels of the navigation problem's per-iteration functions.

Why numba: at the planner's sizes (N = 25 steps, K = 8 obstacle slots, arrays of 25-200
entries) numpy's per-call overhead, not the arithmetic, dominates. The vectorised rollout,
cost, DCBF, linearisation and Hessian were 10-60 small array operations each (20-120 us per
call, about half of an SQP re-plan); as plain loops, compiled, each is one call of 1-10 us.

Conventions: array arguments are C-contiguous, writable float64 arrays (index maps int64),
scalars float64. The signatures are explicit (see ``_F1`` etc. below), so each kernel is
compiled once, when this module is imported (:mod:`planners.problem` imports it at its first
kernel call), and ``cache=True`` makes later processes load the machine code from
``__pycache__`` instead (all kernels: ~5 s cold compile on the 2-core CI machine, ~0.3 s
warm load). A call with other argument types raises TypeError instead of
compiling a second version; :mod:`planners.problem`'s wrappers then convert and retry, so the
fast path has no per-call checks. The kernels check the shapes they index with (ShapeError):
numba does not bounds-check.

The arithmetic follows the numpy expressions it replaced term by term (numba does not
contract into FMAs without ``fastmath``), so results agree to rounding; sums run in loop order
(numpy's dot products in BLAS order), and the Hessian's eigen projection uses Jacobi instead
of LAPACK's eigh (agreeing to ~1e-15 relative to the block's size).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba import types as nt

from torchref.exceptions import ShapeError

__all__ = [
    "cost",
    "cost_and_violation",
    "dcbf",
    "hessian",
    "hessian_matvec",
    "line_search",
    "linearise",
    "rollout",
]

_JACOBI_SWEEPS = 32
"""Cap on the cyclic Jacobi sweeps of one 3x3 block (measured: 3-4 reach machine zero)."""

# Argument types of the public kernels (see the module docstring): compiled or loaded once, at
# import; other argument types raise TypeError instead of compiling another version.
_F, _B, _I = nt.float64, nt.boolean, nt.int64
_F1, _F2, _F3 = _F[::1], _F[:, ::1], _F[:, :, ::1]
_I1, _I2, _I3 = _I[::1], _I[:, ::1], _I[:, :, ::1]
_SIG_LINEARISE = (
    (_F2, _F2, _F1, _F1, _F3, _F2, _F1, _F2, _B)  # z_bar, v_bar, z0, goal, M, w, c0, v_ref, has_ref
    + (_F, _F, _F, _F, _F, _F1)  # dt, q_xy, q_theta, alpha, delta, r_c
    + (_F1, _I2, _I3, _F1, _F1, _F1, _I, _I)  # A_static, slots, l/u/q constants, first rows
)


@njit((_F1, _F2, _F), cache=True)
def rollout(z0, v, dt):
    """States from ``z0`` under body-frame inputs ``v`` (explicit Euler).

    Args:
        z0: Initial state ``[x, y, theta]``.
        v: Inputs ``[v_par, v_perp, omega]`` per step.
        dt: Step [s].

    Returns:
        The states, ``z[0] = z0``.

    Shape:
        ``(3,), (N, 3) -> (N + 1, 3)``.
    """
    if z0.shape[0] != 3 or v.shape[1] != 3:
        raise ShapeError("rollout: z0 must have shape (3,) and v shape (N, 3)")
    n = v.shape[0]
    z = np.empty((n + 1, 3))
    z[0, 0], z[0, 1], z[0, 2] = z0[0], z0[1], z0[2]
    # Running sums as in the cumsums this replaced: z_k = z_0 + dt * sum_{j<k} f_j.
    sx = sy = sth = 0.0
    th = z0[2]
    for k in range(n):
        c, s = math.cos(th), math.sin(th)
        sx += c * v[k, 0] - s * v[k, 1]
        sy += s * v[k, 0] + c * v[k, 1]
        sth += v[k, 2]
        z[k + 1, 0] = z0[0] + dt * sx
        z[k + 1, 1] = z0[1] + dt * sy
        z[k + 1, 2] = z0[2] + dt * sth
        th = z[k + 1, 2]
    return z


@njit(cache=True)
def _check_slots(M, w, c0, K):
    """Raise ShapeError unless ``M, w, c0`` are ``(K, 2, 2), (K, 2), (K,)``."""
    if M.shape[0] != K or M.shape[1] != 2 or M.shape[2] != 2 or w.shape[0] != K:
        raise ShapeError("M, w, c0 must have shapes (K, 2, 2), (K, 2), (K,)")
    if w.shape[1] != 2 or c0.shape[0] != K:
        raise ShapeError("M, w, c0 must have shapes (K, 2, 2), (K, 2), (K,)")


@njit(cache=True)
def _check_plan(z, v, goal, v_ref, has_ref):
    """Raise ShapeError unless ``z, v, goal`` are ``(N + 1, 3), (N, 3), (3,)`` (and
    ``v_ref`` is ``(N, 3)`` when ``has_ref``)."""
    if z.shape[1] != 3 or v.shape[1] != 3 or z.shape[0] != v.shape[0] + 1 or goal.shape[0] != 3:
        raise ShapeError("z, v, goal must have shapes (N + 1, 3), (N, 3), (3,)")
    if has_ref and (v_ref.shape[0] != v.shape[0] or v_ref.shape[1] != 3):
        raise ShapeError("v_ref must have shape (N, 3)")


@njit(cache=True)
def _barrier_value(M, w, c0, i, x, y):
    """``h_i(x, y) = p^T M_i p + w_i^T p + c0_i`` (``M_i`` symmetric). Shape: scalars."""
    return (
        (M[i, 0, 0] * x + 2.0 * M[i, 0, 1] * y + w[i, 0]) * x
        + (M[i, 1, 1] * y + w[i, 1]) * y
        + c0[i]
    )


@njit((_F2, _F3, _F2, _F1, _F, _F), cache=True)
def dcbf(z, M, w, c0, alpha, delta):
    """DCBF residuals ``h_i(p_{k+1}) - (1 - alpha) h_i(p_k) - delta``.

    Args:
        z: States (positions in the first two columns).
        M, w, c0: Slot quadratic forms.
        alpha: DCBF decay rate.
        delta: DCBF margin.

    Returns:
        The residuals, one row per step and one column per slot.

    Shape:
        ``(N + 1, 3), (K, 2, 2), (K, 2), (K,) -> (N, K)``.
    """
    n, K = max(z.shape[0] - 1, 0), c0.shape[0]
    _check_slots(M, w, c0, K)
    if z.shape[1] < 2:
        raise ShapeError("z must have shape (T, 2) or (T, 3)")
    a1 = 1.0 - alpha
    out = np.empty((n, K))
    for i in range(K):
        h_prev = _barrier_value(M, w, c0, i, z[0, 0], z[0, 1])
        for k in range(n):
            h_next = _barrier_value(M, w, c0, i, z[k + 1, 0], z[k + 1, 1])
            out[k, i] = h_next - a1 * h_prev - delta
            h_prev = h_next
    return out


@njit((_F2, _F2, _F1, _F, _F, _F1, _F1, _F2, _B, _F1, _F), cache=True)
def cost(z, v, goal, q_xy, q_theta, r, r_c, v_ref, has_ref, s, slack_weight):
    """Objective ``J`` of a plan (see :mod:`planners.problem` for its terms).

    Args:
        z: States.
        v: Inputs.
        goal: Goal pose.
        q_xy, q_theta: Position and heading weights.
        r: Diagonal of the input weight R.
        r_c: Diagonal of the consistency weight R_c (all zero: the term is skipped).
        v_ref: Consistency reference (read only when ``has_ref``; else zero).
        has_ref: Whether ``v_ref`` is given.
        s: Per-step slacks, weighted by ``slack_weight`` (0.0: not added).
        slack_weight: L1 slack weight rho.

    Returns:
        ``J`` as a float.

    Shape:
        ``(N + 1, 3), (N, 3), (3,), ..., (3,), (3,), (N, 3), -, (N,) -> ()``.
    """
    _check_plan(z, v, goal, v_ref, has_ref)
    if r.shape[0] != 3 or r_c.shape[0] != 3:
        raise ShapeError("r and r_c must have shape (3,)")
    # Per term as in the numpy version (it took dot products of the flattened terms).
    jp = 0.0
    jth = 0.0
    for k in range(z.shape[0]):
        dx, dy = z[k, 0] - goal[0], z[k, 1] - goal[1]
        jp += dx * dx + dy * dy
        jth += 2.0 - 2.0 * math.cos(z[k, 2] - goal[2])
    J = q_xy * jp + q_theta * jth
    jv = 0.0
    for k in range(v.shape[0]):
        for j in range(3):
            jv += v[k, j] * v[k, j] * r[j]
    J += jv
    if r_c[0] > 0.0 or r_c[1] > 0.0 or r_c[2] > 0.0:
        jc = 0.0
        for k in range(v.shape[0]):
            for j in range(3):
                dv = v[k, j] - v_ref[k, j] if has_ref else v[k, j]
                jc += dv * dv * r_c[j]
        J += jc
    if slack_weight != 0.0:
        ss = 0.0
        for k in range(s.shape[0]):
            ss += s[k]
        J += slack_weight * ss
    return J


@njit((_F2, _F2, _F1, _F3, _F2, _F1, _F, _F, _F1, _F1, _F2, _B, _F, _F), cache=True)
def cost_and_violation(z, v, goal, M, w, c0, q_xy, q_theta, r, r_c, v_ref, has_ref, alpha, delta):
    """``J`` without the slack penalty and the per-step worst DCBF violation, in one call.

    Args:
        z, v, goal, q_xy, q_theta, r, r_c, v_ref, has_ref: As for :func:`cost`.
        M, w, c0, alpha, delta: As for :func:`dcbf`.

    Returns:
        ``(J, viol)``: ``viol[k] = max(0, -min_i g_ik)`` (0 without slots; NaN propagates).

    Shape:
        ``-> (), (N,)``.
    """
    J = cost(z, v, goal, q_xy, q_theta, r, r_c, v_ref, has_ref, goal, 0.0)
    n, K = z.shape[0] - 1, c0.shape[0]
    _check_slots(M, w, c0, K)
    a1 = 1.0 - alpha
    viol = np.zeros(n)
    for i in range(K):
        h_prev = _barrier_value(M, w, c0, i, z[0, 0], z[0, 1])
        for k in range(n):
            h_next = _barrier_value(M, w, c0, i, z[k + 1, 0], z[k + 1, 1])
            g = h_next - a1 * h_prev - delta
            if -g > viol[k] or g != g:  # NaN sticks, as in numpy's min/maximum
                viol[k] = -g
            h_prev = h_next
    return J, viol


@njit(
    (_F1, _F2, _F2, _F, _F, _I, _F)  # z0, v_bar, dv, phi, rho, steps, dt
    + (_F1, _F3, _F2, _F1, _F, _F, _F1, _F1, _F2, _B, _F, _F),  # as for cost_and_violation
    cache=True,
)
def line_search(
    z0, v_bar, dv, phi, rho, steps, dt, goal, M, w, c0, q_xy, q_theta, r, r_c, v_ref, has_ref,
    alpha, delta,
):  # fmt: skip
    """Backtracking on the exact L1 merit ``J + rho sum_k viol_k`` of the re-rolled plan:
    trial steps ``tau = 1, 1/2, ...`` (``steps`` of them) along ``dv``, stopping at the first
    below ``phi``.

    Returns:
        ``(tau, accepted, phi_full, phi_try, J_try, z_try, v_try, viol_try)``: the last
        trial (the accepted one when ``accepted``) and the merit of the full step.

    Shape:
        ``(3,), (N, 3), (N, 3) -> ..., (N + 1, 3), (N, 3), (N,)``.
    """
    tau = 1.0
    phi_full = np.inf
    phi_try = np.inf
    J_try = np.inf
    v_try = v_bar.copy()
    z_try = rollout(z0, v_try, dt)
    viol = np.zeros(v_bar.shape[0])
    for _ in range(steps):
        for k in range(v_bar.shape[0]):
            for j in range(3):
                v_try[k, j] = v_bar[k, j] + tau * dv[k, j]
        z_try = rollout(z0, v_try, dt)
        J_try, viol = cost_and_violation(z_try, v_try, goal, M, w, c0, q_xy, q_theta, r, r_c,
                                         v_ref, has_ref, alpha, delta)  # fmt: skip
        total = 0.0
        for k in range(viol.shape[0]):
            total += viol[k]
        phi_try = J_try + rho * total
        if tau == 1.0:
            phi_full = phi_try
        if phi_try < phi:
            return tau, True, phi_full, phi_try, J_try, z_try, v_try, viol
        tau *= 0.5
    return tau, False, phi_full, phi_try, J_try, z_try, v_try, viol


# fmt: off
@njit(_SIG_LINEARISE, cache=True)
def linearise(z_bar, v_bar, z0, goal, M, w, c0, v_ref, has_ref,  # the point, slots, reference
              dt, q_xy, q_theta, alpha, delta, r_c,  # the problem's scalars, R_c's diagonal
              A_static, slot_dyn, slot_cbf, l_static, u_static, q_static, row_dyn, row_dcbf):
    """Values of the SQP subproblem around ``(z_bar, v_bar)`` (see ``NavProblem.linearise``).

    The constraint values are written straight into CSC order: ``A_static`` holds the
    constant entries, ``slot_dyn[k]`` the CSC slots of step ``k``'s six varying dynamics
    entries (heading coupling of x, y; the four rotation entries of B) and ``slot_cbf[k, i]``
    those of DCBF row ``(k, i)`` (grad at p_{k+1}, grad at p_k, slack).

    Args:
        z_bar, v_bar: Linearisation point.
        z0, goal: Initial state and goal pose.
        M, w, c0: Slot quadratic forms.
        v_ref, has_ref: Consistency reference (read only when ``has_ref``).
        dt, q_xy, q_theta, alpha, delta: The problem's scalars.
        r_c: Diagonal of the consistency weight.
        A_static, slot_dyn, slot_cbf: Constant CSC values and the slots of the varying ones.
        l_static, u_static, q_static: Constant bounds and linear cost (copied).
        row_dyn, row_dcbf: First rows of the dynamics and DCBF blocks.

    Returns:
        Fresh ``(q, A_data, l, u, dcbf_scale)``.

    Shape:
        ``(N + 1, 3), (N, 3), (3,), (3,), (K, 2, 2), (K, 2), (K,), (N, 3), ...,
        (nnz,), (N, 6), (N, K, 5), (m,), (m,), (n,) -> (n,), (nnz,), (m,), (m,), (N, K)``.
    """
    N, K = slot_dyn.shape[0], slot_cbf.shape[1]
    _check_plan(z_bar, v_bar, goal, v_ref, has_ref)
    _check_slots(M, w, c0, K)
    if v_bar.shape[0] != N or z0.shape[0] != 3:
        raise ShapeError("linearise: v_bar must have shape (N, 3) and z0 shape (3,)")
    A = A_static.copy()
    l = l_static.copy()
    u = u_static.copy()
    q = q_static.copy()
    l[0], l[1], l[2] = z0[0], z0[1], z0[2]
    u[0], u[1], u[2] = z0[0], z0[1], z0[2]
    for k in range(N):
        th = z_bar[k, 2]
        c, s = math.cos(th), math.sin(th)
        vp, vq = v_bar[k, 0], v_bar[k, 1]
        dx, dy = dt * (c * vp - s * vq), dt * (s * vp + c * vq)
        d02, d12 = -dy, dx  # d(x_{k+1}, y_{k+1}) / d(theta_k)
        sl = slot_dyn[k]
        A[sl[0]], A[sl[1]] = -d02, -d12
        A[sl[2]], A[sl[3]], A[sl[4]], A[sl[5]] = -dt * c, dt * s, -dt * s, -dt * c
        # z_{k+1} - A z_k - B v_k = c_k with f = z + [dx, dy, dt om] and B v_bar = f - z:
        # c_k = f - (z + coupling * theta) - (f - z) = -coupling * theta
        r = row_dyn + 3 * k
        l[r], l[r + 1], l[r + 2] = -d02 * th, -d12 * th, 0.0
        u[r], u[r + 1], u[r + 2] = l[r], l[r + 1], 0.0
    a1 = 1.0 - alpha
    scale = np.empty((N, K))
    gp0 = gp1 = lin_prev = 0.0
    for i in range(K):
        m00, m01, m11 = M[i, 0, 0], M[i, 0, 1], M[i, 1, 1]
        w0, w1 = w[i, 0], w[i, 1]
        for k in range(N + 1):
            # h, its gradient and h - grad . p at p_k, as NavProblem.barrier has them
            x, y = z_bar[k, 0], z_bar[k, 1]
            gx = m00 * x + m01 * y
            gy = m01 * x + m11 * y
            h = (gx + w0) * x + (gy + w1) * y + c0[i]
            g0, g1 = 2.0 * gx + w0, 2.0 * gy + w1
            lin = h - g0 * x - g1 * y
            if k > 0:
                # Each row (slack coefficient included) is divided by its gradient norm: the
                # same constraint, but ellipse barriers grow quadratically and far rows would
                # otherwise dominate OSQP's conditioning (measured: ADMM stalls at 4000
                # iterations without it).
                hyp = math.hypot(g0, g1)
                sc = 1.0 / (1.0 if hyp <= 1.0 else hyp)  # NaN propagates, as np.maximum
                scale[k - 1, i] = sc
                sl = slot_cbf[k - 1, i]
                A[sl[0]], A[sl[1]] = g0 * sc, g1 * sc
                A[sl[2]], A[sl[3]] = gp0 * (-a1 * sc), gp1 * (-a1 * sc)
                A[sl[4]] = sc
                l[row_dcbf + (k - 1) * K + i] = (delta - lin + a1 * lin_prev) * sc
            gp0, gp1, lin_prev = g0, g1, lin
    qx, qy, qt = -2.0 * q_xy * goal[0], -2.0 * q_xy * goal[1], 2.0 * q_theta
    for k in range(N + 1):
        q[3 * k] = qx
        q[3 * k + 1] = qy
        q[3 * k + 2] = qt * (math.sin(z_bar[k, 2] - goal[2]) - z_bar[k, 2])
    if has_ref:
        nz = 3 * (N + 1)
        for k in range(N):
            for j in range(3):
                q[nz + 3 * k + j] = -2.0 * r_c[j] * v_ref[k, j]
    return q, A, l, u, scale


# fmt: on


@njit(cache=True)
def _rotate(a, V, p, q):
    """One Jacobi rotation zeroing ``a[p, q]`` of the symmetric 3x3 ``a``; ``V`` accumulates.

    Shape: ``(3, 3), (3, 3) -> None`` (in place).
    """
    apq = a[p, q]
    theta = (a[q, q] - a[p, p]) / (2.0 * apq)
    if abs(theta) > 1e150:  # theta^2 would overflow; t -> 1 / (2 theta)
        t = 0.5 / theta
    else:
        t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
        if theta < 0.0:
            t = -t
    c = 1.0 / math.sqrt(t * t + 1.0)
    s = t * c
    a[p, p] -= t * apq
    a[q, q] += t * apq
    a[p, q] = a[q, p] = 0.0
    r = 3 - p - q
    arp, arq = a[r, p], a[r, q]
    a[r, p] = a[p, r] = c * arp - s * arq
    a[r, q] = a[q, r] = s * arp + c * arq
    for i in range(3):
        vip, viq = V[i, p], V[i, q]
        V[i, p] = c * vip - s * viq
        V[i, q] = s * vip + c * viq


@njit(cache=True)
def _turn_arrow(a, V):
    """Rotate the (1, 2) plane of the symmetric 3x3 ``a`` so that ``a[0, 2] = 0``.

    The Hessian blocks are arrowheads (``a[1, 2] = 0``: theta couples to v_par and v_perp,
    which do not couple) with equal input weights ``a[1, 1] = a[2, 2]`` by default; then this
    rotation leaves a 2x2 problem that one Jacobi rotation solves, where plain cyclic Jacobi
    takes ~9 rotations (measured: the Hessian kernel 13 -> 6 us at N = 25). Other blocks only
    start the Jacobi sweeps from a rotated basis.

    Shape: ``(3, 3), (3, 3) -> None`` (in place; ``V`` accumulates the rotation).
    """
    if a[0, 2] == 0.0:
        return
    rho = math.hypot(a[0, 1], a[0, 2])
    c, s = a[0, 1] / rho, a[0, 2] / rho  # new axes: e1' = c e1 + s e2, e2' = -s e1 + c e2
    a11, a12, a22 = a[1, 1], a[1, 2], a[2, 2]
    a[1, 1] = c * c * a11 + 2.0 * c * s * a12 + s * s * a22
    a[2, 2] = s * s * a11 - 2.0 * c * s * a12 + c * c * a22
    a[1, 2] = a[2, 1] = c * s * (a22 - a11) + (c * c - s * s) * a12
    a[0, 1] = a[1, 0] = rho
    a[0, 2] = a[2, 0] = 0.0
    for i in range(3):
        v1, v2 = V[i, 1], V[i, 2]
        V[i, 1] = c * v1 + s * v2
        V[i, 2] = -s * v1 + c * v2


@njit(cache=True)
def _project_block(B, floor, a, V):
    """Raise the eigenvalues of the symmetric 3x3 ``B`` below ``floor`` to ``floor``.

    ``B + sum_{lambda_j < floor} (floor - lambda_j) v_j v_j^T`` with the eigenpairs from
    :func:`_turn_arrow` and cyclic Jacobi (no LAPACK call per block); a block already above
    the floor (a Cholesky factorisation of ``B - floor I`` succeeds) is left exactly as is.

    Shape: ``(3, 3), -, (3, 3), (3, 3) -> None`` (``B`` in place; ``a``, ``V`` scratch).
    """
    if not floor > -math.inf:
        return
    # Cholesky of B - floor I: success means every eigenvalue is above the floor.
    d0 = B[0, 0] - floor
    if d0 > 0.0:
        l10, l20 = B[1, 0] / math.sqrt(d0), B[2, 0] / math.sqrt(d0)
        d1 = B[1, 1] - floor - l10 * l10
        if d1 > 0.0:
            l21 = (B[2, 1] - l20 * l10) / math.sqrt(d1)
            if B[2, 2] - floor - l20 * l20 - l21 * l21 > 0.0:
                return
    for i in range(3):
        for j in range(3):
            a[i, j] = B[i, j]
            V[i, j] = 1.0 if i == j else 0.0
    _turn_arrow(a, V)
    for _ in range(_JACOBI_SWEEPS):
        if a[0, 1] == 0.0 and a[0, 2] == 0.0 and a[1, 2] == 0.0:
            break
        for p, q in ((0, 1), (0, 2), (1, 2)):
            # An entry below rounding against both diagonals is zero (Numerical Recipes'
            # test): rotating it would only add noise and the sweeps would not terminate.
            apq = 1e3 * abs(a[p, q])
            if abs(a[p, p]) + apq == abs(a[p, p]) and abs(a[q, q]) + apq == abs(a[q, q]):
                a[p, q] = a[q, p] = 0.0
            elif apq != 0.0:
                _rotate(a, V, p, q)
    for j in range(3):
        gap = floor - a[j, j]
        if gap > 0.0:
            for r in range(3):
                for c in range(3):
                    B[r, c] += gap * V[r, j] * V[c, j]


@njit((_F2, _F2, _F2, _F1, _F, _F, _I2, _I1), cache=True)
def hessian(z_bar, v_bar, y_dyn, diag, floor, dt, h_idx, hperm):
    """Lagrangian Hessian with the dynamics' curvature, blocks projected to ``>= floor``.

    Args:
        z_bar, v_bar: Linearisation point.
        y_dyn: Dynamics multipliers per step.
        diag: Diagonal (cost Hessian plus any proximal term).
        floor: Smallest eigenvalue of each 3x3 block (-inf: no projection).
        dt: Step [s].
        h_idx: Per step the indices of ``(theta_k, v_par_k, v_perp_k)`` in ``x``.
        hperm: CSC slot of ``H_pattern`` -> entry of ``[d, B01, B02, B12]``.

    Returns:
        Fresh ``(data, d, blocks)``: CSC values, diagonal and the projected blocks.

    Shape:
        ``(N + 1, 3), (N, 3), (N, 3), (n,), -, -, (N, 3), (n + 3 N,)
        -> (n + 3 N,), (n,), (N, 3, 3)``.
    """
    N, n = h_idx.shape[0], diag.shape[0]
    ok = z_bar.shape[0] == N + 1 and v_bar.shape[0] == N and y_dyn.shape[0] == N
    ok = ok and z_bar.shape[1] == 3 and v_bar.shape[1] == 3 and y_dyn.shape[1] == 3
    if not ok or hperm.shape[0] != n + 3 * N:
        raise ShapeError("hessian: z_bar (N + 1, 3), v_bar and y_dyn (N, 3), diag (n,)")
    blocks = np.zeros((N, 3, 3))
    d = diag.copy()
    a = np.empty((3, 3))
    V = np.empty((3, 3))
    for k in range(N):
        th = z_bar[k, 2]
        c, s = math.cos(th), math.sin(th)
        vp, vq = v_bar[k, 0], v_bar[k, 1]
        fx, fy = dt * (c * vp - s * vq), dt * (s * vp + c * vq)
        lx, ly = y_dyn[k, 0], y_dyn[k, 1]
        # constraint z_{k+1} - z_k - dt F(z_k, v_k) = 0 with multiplier y: curvature -y^T d2F
        B = blocks[k]
        B[0, 0] = diag[h_idx[k, 0]] + lx * fx + ly * fy
        B[1, 1] = diag[h_idx[k, 1]]
        B[2, 2] = diag[h_idx[k, 2]]
        B[0, 1] = B[1, 0] = lx * dt * s - ly * dt * c
        B[0, 2] = B[2, 0] = lx * dt * c + ly * dt * s
        _project_block(B, floor, a, V)
        for j in range(3):
            d[h_idx[k, j]] = B[j, j]
    data = np.empty(hperm.shape[0])
    for e in range(hperm.shape[0]):
        src = hperm[e]
        if src < n:
            data[e] = d[src]
        elif src < n + N:
            data[e] = blocks[src - n, 0, 1]
        elif src < n + 2 * N:
            data[e] = blocks[src - n - N, 0, 2]
        else:
            data[e] = blocks[src - n - 2 * N, 1, 2]
    return data, d, blocks


@njit((_F1, _F3, _F1, _I2), cache=True)
def hessian_matvec(d, blocks, x, h_idx):
    """``H x`` for the Hessian of :func:`hessian`: ``d * x`` plus the blocks' off-diagonals.

    Args:
        d: Diagonal.
        blocks: Per-step 3x3 blocks (their diagonals are in ``d`` and not read).
        x: Vector.
        h_idx: Per step the indices of the block's rows in ``x``.

    Returns:
        Fresh ``H x``.

    Shape:
        ``(n,), (N, 3, 3), (n,), (N, 3) -> (n,)``.
    """
    if x.shape[0] != d.shape[0] or blocks.shape[0] != h_idx.shape[0]:
        raise ShapeError("hessian_matvec: d, x must have shape (n,) and blocks (N, 3, 3)")
    if blocks.shape[1] != 3 or blocks.shape[2] != 3:
        raise ShapeError("hessian_matvec: d, x must have shape (n,) and blocks (N, 3, 3)")
    out = d * x
    for k in range(blocks.shape[0]):
        i0, i1, i2 = h_idx[k, 0], h_idx[k, 1], h_idx[k, 2]
        x0, x1, x2 = x[i0], x[i1], x[i2]
        B = blocks[k]
        out[i0] += B[0, 1] * x1 + B[0, 2] * x2
        out[i1] += B[1, 0] * x0 + B[1, 2] * x2
        out[i2] += B[2, 0] * x0 + B[2, 1] * x1
    return out
