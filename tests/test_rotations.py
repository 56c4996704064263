"""Rotation helpers: parity with scipy, round trips, the +/-pi wrap and float64 gradcheck."""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from torchref import rotations as rot


def _random_quat(n: int, dtype=torch.float64, device="cpu") -> torch.Tensor:
    q = torch.randn(n, 4, dtype=dtype, device=device)
    return q / q.norm(dim=-1, keepdim=True)


def test_quat_to_matrix_matches_scipy(device):
    q = _random_quat(500, device=device)
    R = rot.quat_to_matrix(q).cpu().numpy()
    ref = Rotation.from_quat(q.cpu().numpy()[:, [1, 2, 3, 0]]).as_matrix()  # scipy is xyzw
    np.testing.assert_allclose(R, ref, atol=1e-12)


def test_matrix_quat_round_trip_including_near_pi(device):
    q = _random_quat(500, device=device)
    # rotations by exactly pi (w = 0) and close to it, where naive formulas break down
    axes = torch.nn.functional.normalize(
        torch.randn(50, 3, dtype=torch.float64, device=device), dim=-1
    )
    for ang in (math.pi, math.pi - 1e-7):
        q = torch.cat([q, rot.quat_exp(axes * ang)])
    q = rot.quat_normalize(q)
    q2 = rot.matrix_to_quat(rot.quat_to_matrix(q))
    assert torch.all(q2[:, 0] >= 0)
    # q and -q are the same rotation; w = 0 leaves the sign free
    d = torch.minimum((q2 - q).norm(dim=-1), (q2 + q).norm(dim=-1))
    assert torch.all(d < 1e-9)


def test_so3_log_exp_match_scipy_rotvec(device):
    w = torch.randn(400, 3, dtype=torch.float64, device=device)
    w = (
        w
        / w.norm(dim=-1, keepdim=True)
        * torch.rand(400, 1, dtype=torch.float64, device=device)
        * math.pi
    )
    R = rot.so3_exp(w)
    ref = Rotation.from_rotvec(w.cpu().numpy()).as_matrix()
    np.testing.assert_allclose(R.cpu().numpy(), ref, atol=1e-12)
    torch.testing.assert_close(rot.so3_log(R), w, atol=1e-9, rtol=0)
    torch.testing.assert_close(rot.quat_log(rot.quat_exp(w)), w, atol=1e-12, rtol=0)


def test_log_of_tiny_and_zero_rotations():
    w = torch.tensor([[0.0, 0.0, 0.0], [1e-9, -2e-9, 3e-9], [1e-5, 0.0, 0.0]], dtype=torch.float64)
    torch.testing.assert_close(rot.so3_log(rot.so3_exp(w)), w, atol=1e-15, rtol=1e-9)


def test_box_minus_across_the_pi_wrap():
    # yaw +179 deg vs -179 deg: the error is +/-2 deg about z, not 358 deg.
    a = rot.yaw_to_matrix(torch.tensor([math.radians(179.0)], dtype=torch.float64))
    b = rot.yaw_to_matrix(torch.tensor([math.radians(-179.0)], dtype=torch.float64))
    e = rot.box_minus(a, b)
    # log(Rz(179) Rz(-179)^T) = log(Rz(358 deg)) = log(Rz(-2 deg)) = (0, 0, -2 deg)
    torch.testing.assert_close(
        e, torch.tensor([[0.0, 0.0, -math.radians(2.0)]], dtype=torch.float64)
    )
    qa, qb = rot.matrix_to_quat(a), rot.matrix_to_quat(b)
    torch.testing.assert_close(rot.quat_box_minus(qa, qb), e)


def test_box_minus_is_zero_iff_equal_and_antisymmetric():
    R = rot.so3_exp(torch.randn(100, 3, dtype=torch.float64))
    assert rot.box_minus(R, R).abs().max() < 1e-12
    R2 = rot.so3_exp(torch.randn(100, 3, dtype=torch.float64))
    e12, e21 = rot.box_minus(R, R2), rot.box_minus(R2, R)
    small = e12.norm(dim=-1) < 3.0  # away from pi, where the sign of the axis is free
    torch.testing.assert_close(e12[small], -e21[small], atol=1e-10, rtol=0)


def test_rpy_matches_scipy_and_rate_matches_finite_difference():
    rpy = torch.rand(200, 3, dtype=torch.float64) * 2 - 1
    R = rot.rpy_to_matrix(rpy)
    ref = Rotation.from_euler("ZYX", rpy.numpy()[:, ::-1]).as_matrix()  # intrinsic yaw-pitch-roll
    np.testing.assert_allclose(R.numpy(), ref, atol=1e-12)
    rate = torch.randn(200, 3, dtype=torch.float64)
    h = 1e-6
    dR = (rot.rpy_to_matrix(rpy + h * rate) - rot.rpy_to_matrix(rpy - h * rate)) / (2 * h)
    Omega = dR @ R.transpose(-1, -2)  # [omega_w]x = dR R^T
    omega_fd = torch.stack([Omega[:, 2, 1], Omega[:, 0, 2], Omega[:, 1, 0]], dim=-1)
    torch.testing.assert_close(rot.rpy_rate_to_omega_w(rpy, rate), omega_fd, atol=1e-8, rtol=0)
    torch.testing.assert_close(rot.matrix_to_yaw(R), rpy[:, 2])


def test_skew_is_cross_product():
    a, b = torch.randn(10, 3, dtype=torch.float64), torch.randn(10, 3, dtype=torch.float64)
    torch.testing.assert_close(
        (rot.skew(a) @ b.unsqueeze(-1)).squeeze(-1), torch.cross(a, b, dim=-1)
    )


def test_gradcheck_float64():
    w = torch.randn(4, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: rot.so3_log(rot.so3_exp(x)), (w,))
    assert torch.autograd.gradcheck(rot.quat_exp, (w,))
    q = _random_quat(4).requires_grad_(True)
    assert torch.autograd.gradcheck(rot.quat_to_matrix, (q,))
    assert torch.autograd.gradcheck(rot.quat_log, (q,))
    Rb = rot.so3_exp(torch.randn(4, 3, dtype=torch.float64))
    assert torch.autograd.gradcheck(lambda x: rot.box_minus(rot.so3_exp(x), Rb), (w,))
    # gradient at exactly zero rotation is finite (the small-angle branch)
    z = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    rot.so3_log(rot.so3_exp(z)).sum().backward()
    assert torch.isfinite(z.grad).all()
    torch.testing.assert_close(z.grad, torch.ones_like(z))


def test_so3_log_near_and_at_pi():
    axes = torch.nn.functional.normalize(torch.randn(200, 3, dtype=torch.float64), dim=-1)
    for ang in (math.pi - 1e-3, math.pi - 1e-7, math.pi):
        R = rot.so3_exp(axes * ang)
        w = rot.so3_log(R)
        torch.testing.assert_close(w.norm(dim=-1), torch.full((200,), ang, dtype=torch.float64))
        # at pi the axis sign is free: compare rotations, not vectors
        torch.testing.assert_close(rot.so3_exp(w), R, atol=1e-9, rtol=0)


def test_quaternion_without_direction_maps_to_identity_not_nan():
    from torchref.rotations import quat_to_matrix

    q = torch.tensor([[0.0, 0.0, 0.0, 0.0], [1e-30, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 2.0]])
    R = quat_to_matrix(q)
    assert torch.isfinite(R).all()
    assert torch.equal(R[0], torch.eye(3)) and torch.equal(R[1], torch.eye(3))
    # A non-unit quaternion is still normalised: (0, 0, 0, 2) is a half turn about z.
    assert torch.allclose(R[2], torch.diag(torch.tensor([-1.0, -1.0, 1.0])))


def test_quaternion_with_huge_entries_keeps_its_rotation():
    """Fuzz find: (3e38, 1e38, 0, 0) in float32 overflowed the norm to inf and became the
    identity; the norm is now taken after scaling by the largest entry."""
    from torchref.rotations import quat_to_matrix

    R = quat_to_matrix(torch.tensor([[3e38, 1e38, 0.0, 0.0]]))  # float32
    torch.testing.assert_close(R[0], quat_to_matrix(torch.tensor([[3.0, 1.0, 0.0, 0.0]]))[0])
    R64 = quat_to_matrix(torch.tensor([[1.7e308, 0.0, 0.0, 1.7e308]], dtype=torch.float64))
    half_turn = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]).double()
    torch.testing.assert_close(R64[0], half_turn, atol=1e-15, rtol=0)  # 90 deg about z
