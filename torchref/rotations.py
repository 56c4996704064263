"""Batched, differentiable rotation helpers: quaternions (wxyz), matrices and SO(3) log/exp.

Conventions:
    * Quaternions are scalar-first ``(w, x, y, z)`` like MuJoCo (scipy uses xyzw).
    * Rotation matrices map frame-local vectors to the outer frame: ``v_w = R_wb @ v_b``.
    * Rotation vectors ("axis * angle") live in the tangent space; ``so3_log`` returns angles in
      ``[0, pi]`` so its result is correct across the +/-pi wrap.
    * ``box_minus(R_a, R_b) = log(R_a R_b^T)`` is the error of ``R_a`` relative to ``R_b``
      expressed in the outer (world) frame; it is zero iff ``R_a == R_b``.
    * Euler angles ``rpy = (roll, pitch, yaw)`` are intrinsic Z-Y-X:
      ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

Every function takes arbitrary leading batch dimensions ``(...)`` and follows the input's
dtype and device. Small-angle and near-pi branches use ``torch.where`` on *safe* arguments so
gradients stay finite everywhere (checked by gradcheck in the tests).
"""

from __future__ import annotations

import torch

_SMALL = 1e-6  # below this rotation angle (rad) Taylor series replace sin(x)/x-type ratios


QUAT_EPS = 1e-12
"""Quaternion norms at or below this count as zero (:func:`quat_to_matrix`)."""


def skew(v: torch.Tensor) -> torch.Tensor:
    """Cross-product matrix ``[v]x`` with ``[v]x @ u == v x u``.

    Args:
        v: Vectors. Shape: (..., 3).

    Returns:
        Skew-symmetric matrices. Shape: (..., 3, 3).
    """
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(*v.shape[:-1], 3, 3)


def quat_normalize(q: torch.Tensor) -> torch.Tensor:
    """Unit quaternion with non-negative ``w`` (the same rotation). Shape: (..., 4) -> (..., 4)."""
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a * b`` of wxyz quaternions. Shape: (..., 4), (..., 4) -> (..., 4)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def quat_conj(q: torch.Tensor) -> torch.Tensor:
    """Conjugate (inverse of a unit quaternion). Shape: (..., 4) -> (..., 4)."""
    return q * q.new_tensor([1.0, -1.0, -1.0, -1.0])


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrix of a wxyz quaternion (normalised first, so any non-zero q works).

    A quaternion of norm below ``QUAT_EPS`` (zero, denormal) has no direction: it maps to the
    identity instead of NaN, so the unchecked training path cannot produce NaN from it
    (the checked entry points refuse such input). The norm is taken after scaling by the
    largest entry, so huge entries (1e30 in float32) give their rotation, not an overflowed
    norm and the identity.

    Args:
        q: Quaternions ``(w, x, y, z)``. Shape: (..., 4).

    Returns:
        Rotation matrices. Shape: (..., 3, 3).
    """
    s = q.abs().amax(dim=-1, keepdim=True).clamp_min(QUAT_EPS)
    q = q / s  # entries in [-1, 1] (or tiny): the norm below cannot overflow
    n = q.norm(dim=-1, keepdim=True)
    identity = torch.zeros_like(q)
    identity[..., 0] = 1.0
    q = torch.where(n * s > QUAT_EPS, q / n.clamp_min(QUAT_EPS), identity)
    w, x, y, z = q.unbind(-1)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    m = [
        1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
        2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
        2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
    ]  # fmt: skip
    return torch.stack(m, dim=-1).reshape(*q.shape[:-1], 3, 3)


def matrix_to_quat(R: torch.Tensor) -> torch.Tensor:
    """Unit wxyz quaternion (``w >= 0``) of a rotation matrix, by Shepperd's method.

    All four candidate formulas are evaluated on clamped (safe) square roots and the best
    conditioned one is selected per element, which keeps the map branch-free on the device
    and its gradient finite.

    Args:
        R: Rotation matrices. Shape: (..., 3, 3).

    Returns:
        Quaternions. Shape: (..., 4).
    """
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    eps = torch.finfo(R.dtype).tiny ** 0.5
    d = torch.stack([tr, m00, m11, m22], dim=-1)  # which of w, x, y, z is largest
    s = 2.0 * torch.sqrt((1.0 + 2.0 * d - tr.unsqueeze(-1)).clamp_min(eps))  # 4|component|
    a21, a12 = R[..., 2, 1], R[..., 1, 2]
    a02, a20 = R[..., 0, 2], R[..., 2, 0]
    a10, a01 = R[..., 1, 0], R[..., 0, 1]
    s0, s1, s2, s3 = s.unbind(-1)
    cand = torch.stack(
        [
            torch.stack([0.25 * s0, (a21 - a12) / s0, (a02 - a20) / s0, (a10 - a01) / s0], -1),
            torch.stack([(a21 - a12) / s1, 0.25 * s1, (a01 + a10) / s1, (a02 + a20) / s1], -1),
            torch.stack([(a02 - a20) / s2, (a01 + a10) / s2, 0.25 * s2, (a12 + a21) / s2], -1),
            torch.stack([(a10 - a01) / s3, (a02 + a20) / s3, (a12 + a21) / s3, 0.25 * s3], -1),
        ],
        dim=-2,
    )  # (..., 4 candidates, 4)
    best = d.argmax(dim=-1, keepdim=True)
    q = torch.gather(cand, -2, best.unsqueeze(-1).expand(*best.shape[:-1], 1, 4)).squeeze(-2)
    return quat_normalize(q)


def so3_exp(w: torch.Tensor) -> torch.Tensor:
    """Rotation matrix ``exp([w]x)`` of a rotation vector (Rodrigues).

    Args:
        w: Rotation vectors (axis * angle, rad). Shape: (..., 3).

    Returns:
        Rotation matrices. Shape: (..., 3, 3).
    """
    th2 = (w * w).sum(-1, keepdim=True).unsqueeze(-1)  # (..., 1, 1)
    small = th2 < _SMALL**2
    th2s = torch.where(small, torch.ones_like(th2), th2)
    ths = th2s.sqrt()
    a = torch.where(small, 1.0 - th2 / 6.0, torch.sin(ths) / ths)
    b = torch.where(small, 0.5 - th2 / 24.0, (1.0 - torch.cos(ths)) / th2s)
    K = skew(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand_as(K)
    return eye + a * K + b * (K @ K)


def quat_log(q: torch.Tensor) -> torch.Tensor:
    """Rotation vector of a unit wxyz quaternion, angle in ``[0, pi]`` (shortest arc).

    Args:
        q: Unit quaternions. Shape: (..., 4).

    Returns:
        Rotation vectors. Shape: (..., 3).
    """
    q = torch.where(q[..., :1] < 0, -q, q)  # q and -q are the same rotation: take |angle| <= pi
    w, v = q[..., :1], q[..., 1:]
    n2 = (v * v).sum(-1, keepdim=True)
    small = n2 < _SMALL**2
    ns = torch.where(small, torch.ones_like(n2), n2).sqrt()
    # 2 atan2(|v|, w) / |v|; near |v| = 0 its series 2/w (1 - |v|^2 / (3 w^2)).
    ws = torch.where(small, w.clamp_min(0.5), w)
    ratio = torch.where(
        small, 2.0 / ws * (1.0 - n2 / (3.0 * ws * ws)), 2.0 * torch.atan2(ns, w) / ns
    )
    return ratio * v


def quat_exp(w: torch.Tensor) -> torch.Tensor:
    """Unit wxyz quaternion of a rotation vector. Shape: (..., 3) -> (..., 4)."""
    th2 = (w * w).sum(-1, keepdim=True)
    small = th2 < _SMALL**2
    ths = torch.where(small, torch.ones_like(th2), th2).sqrt()
    half_sinc = torch.where(small, 0.5 - th2 / 48.0, torch.sin(0.5 * ths) / ths)
    cos_half = torch.where(small, 1.0 - th2 / 8.0, torch.cos(0.5 * ths))
    return torch.cat([cos_half, half_sinc * w], dim=-1)


def so3_log(R: torch.Tensor) -> torch.Tensor:
    """Rotation vector of a rotation matrix, angle in ``[0, pi]``; robust near 0 and pi.

    ``acos((tr R - 1) / 2)`` loses all precision near pi, so we go through an *unnormalised*
    quaternion: column k of the symmetric matrix K (Bar-Itzhack) equals ``4 q_k q``; taking
    the column with the largest diagonal is well conditioned everywhere, and the log
    ``2 atan2(|v|, w) v / |v|`` is invariant to the positive scale, so no square root or
    normalisation is needed (fewer device ops than :func:`matrix_to_quat` + :func:`quat_log`).

    Args:
        R: Rotation matrices. Shape: (..., 3, 3).

    Returns:
        Rotation vectors. Shape: (..., 3).
    """
    m = R.reshape(*R.shape[:-2], 9)
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m.unbind(-1)
    k00 = 1.0 + m00 + m11 + m22
    k11 = 1.0 + m00 - m11 - m22
    k22 = 1.0 - m00 + m11 - m22
    k33 = 1.0 - m00 - m11 + m22
    k01, k02, k03 = m21 - m12, m02 - m20, m10 - m01
    k12, k13, k23 = m01 + m10, m02 + m20, m12 + m21
    K = torch.stack(
        [k00, k01, k02, k03, k01, k11, k12, k13, k02, k12, k22, k23, k03, k13, k23, k33], dim=-1
    ).reshape(*R.shape[:-2], 4, 4)
    best = torch.stack([k00, k11, k22, k33], dim=-1).argmax(dim=-1, keepdim=True)
    col = torch.gather(K, -1, best.unsqueeze(-2).expand(*best.shape[:-1], 4, 1)).squeeze(-1)
    col = torch.where(col[..., :1] < 0, -col, col)  # same rotation, w >= 0: angle <= pi
    w, v = col[..., :1], col[..., 1:]
    n2 = (v * v).sum(-1, keepdim=True)
    small = n2 < (_SMALL * w) ** 2  # |v| / w = tan(angle / 2)
    ns = torch.where(small, torch.ones_like(n2), n2).sqrt()
    ws = torch.where(small, w, torch.ones_like(w))
    ratio = torch.where(
        small, 2.0 / ws * (1.0 - n2 / (3.0 * ws * ws)), 2.0 * torch.atan2(ns, w) / ns
    )
    return ratio * v


def box_minus(R_a: torch.Tensor, R_b: torch.Tensor) -> torch.Tensor:
    """World-frame orientation error ``R_a [-] R_b = log(R_a R_b^T)``.

    To first order its time derivative is ``omega_a_w - omega_b_w`` (world angular velocities),
    exactly so at zero error.

    Args:
        R_a: Actual rotations. Shape: (..., 3, 3).
        R_b: Reference rotations. Shape: (..., 3, 3).

    Returns:
        Rotation vectors in the outer frame. Shape: (..., 3).
    """
    return so3_log(R_a @ R_b.transpose(-1, -2))


def quat_box_minus(q_a: torch.Tensor, q_b: torch.Tensor) -> torch.Tensor:
    """World-frame error ``log(q_a q_b^*)`` of wxyz quaternions. Shape: (..., 4) x2 -> (..., 3)."""
    return quat_log(quat_mul(q_a, quat_conj(q_b)))


def rpy_to_matrix(rpy: torch.Tensor) -> torch.Tensor:
    """Rotation ``Rz(yaw) Ry(pitch) Rx(roll)`` of Z-Y-X Euler angles.

    Args:
        rpy: ``(roll, pitch, yaw)`` in rad. Shape: (..., 3).

    Returns:
        Rotation matrices. Shape: (..., 3, 3).
    """
    r, p, y = rpy.unbind(-1)
    cr, sr, cp, sp, cy, sy = r.cos(), r.sin(), p.cos(), p.sin(), y.cos(), y.sin()
    m = [
        cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
        sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
        -sp, cp * sr, cp * cr,
    ]  # fmt: skip
    return torch.stack(m, dim=-1).reshape(*rpy.shape[:-1], 3, 3)


def yaw_to_matrix(yaw: torch.Tensor) -> torch.Tensor:
    """Rotation about world z. Shape: (...,) -> (..., 3, 3)."""
    z = torch.zeros_like(yaw)
    return rpy_to_matrix(torch.stack([z, z, yaw], dim=-1))


def rpy_rate_to_omega_w(rpy: torch.Tensor, rpy_rate: torch.Tensor) -> torch.Tensor:
    """World-frame angular velocity of Z-Y-X Euler angles moving at ``rpy_rate``.

    ``omega_w = yaw_dot e_z + pitch_dot Rz(yaw) e_y + roll_dot Rz(yaw) Ry(pitch) e_x``.

    Args:
        rpy: ``(roll, pitch, yaw)``. Shape: (..., 3).
        rpy_rate: Their time derivatives. Shape: (..., 3).

    Returns:
        Angular velocity in the outer frame. Shape: (..., 3).
    """
    _, p, y = rpy.unbind(-1)
    dr, dp, dy = rpy_rate.unbind(-1)
    cp, sp, cy, sy = p.cos(), p.sin(), y.cos(), y.sin()
    return torch.stack(
        [cy * cp * dr - sy * dp, sy * cp * dr + cy * dp, -sp * dr + dy],
        dim=-1,
    )


def matrix_to_yaw(R: torch.Tensor) -> torch.Tensor:
    """Heading of the rotated x axis projected on the xy plane. Shape: (..., 3, 3) -> (...)."""
    return torch.atan2(R[..., 1, 0], R[..., 0, 0])
