"""LIP orbits: fixed points, period-two closure, golden values, turning, gradients."""

from __future__ import annotations

import math

import pytest
import torch

from torchref.exceptions import ConfigError, ShapeError
from torchref.lip import LIP

pytestmark = pytest.mark.slow

F64 = torch.float64


def test_golden_sagittal_and_lateral(device):
    # Paper Sec. III-A H-LIP with z0 = 0.7, T = 0.4, g = 9.81, v_x = 0.5 -> u = v_x T = 0.2 m.
    # lam = sqrt(9.81 / 0.7) = 3.74357; lam T = 1.49743.
    # p = -u/2 = -0.1; v = (lam u / 2) coth(lam T / 2) = 0.374357 / tanh(0.748714)
    #   = 0.374357 / 0.634377 = 0.59011 m/s.
    lip = LIP(z0=0.7, T=0.4)
    x = lip.sagittal_orbit(torch.tensor([0.2], dtype=F64, device=device))
    assert torch.allclose(x, torch.tensor([[-0.1, 0.59011]], dtype=F64, device=device), atol=1e-5)
    # Lateral, v_y = 0, w = 0.2: u1 = +0.2, u2 = -0.2 -> x1 = [0.1, -0.23748], x2 = -x1.
    x1, x2 = lip.lateral_orbit(
        torch.tensor([0.2], dtype=F64, device=device),
        torch.tensor([-0.2], dtype=F64, device=device),
    )
    assert torch.allclose(x1, torch.tensor([[0.1, -0.23748]], dtype=F64, device=device), atol=1e-5)
    assert torch.allclose(x2, -x1, atol=1e-15)


def test_step_matrices_closed_form():
    lip = LIP(z0=0.7, T=0.4)
    A, B = lip.step_matrices()
    lam = math.sqrt(9.81 / 0.7)
    c, s = math.cosh(lam * 0.4), math.sinh(lam * 0.4)
    want = torch.tensor([[c, s / lam], [lam * s, c]], dtype=F64)
    assert torch.allclose(A, want, atol=1e-14)
    assert torch.equal(B, torch.tensor([-1.0, 0.0], dtype=F64))
    # The step map is the flow over T followed by the reset p -= u.
    x0 = torch.tensor([[0.03, 0.4]], dtype=F64)
    flowed = lip.flow(x0, torch.tensor([0.4], dtype=F64))
    assert torch.allclose(flowed[0], A @ x0[0], atol=1e-14)


def test_orbits_are_fixed_points_over_random_commands(device):
    gen = torch.Generator().manual_seed(1)
    lip = LIP(z0=0.78, T=0.4)
    A, B = lip.step_matrices(device=device)
    u = (torch.rand(1000, generator=gen, dtype=F64) - 0.5).to(device)
    x = lip.sagittal_orbit(u)
    assert torch.allclose(x @ A.T + u[:, None] * B, x, atol=1e-12, rtol=0)
    u1 = (torch.rand(1000, generator=gen, dtype=F64) * 0.3).to(device)
    u2 = -(torch.rand(1000, generator=gen, dtype=F64) * 0.3).to(device)
    x1, x2 = lip.lateral_orbit(u1, u2)
    assert torch.allclose(x1 @ A.T + u1[:, None] * B, x2, atol=1e-12, rtol=0)
    assert torch.allclose(x2 @ A.T + u2[:, None] * B, x1, atol=1e-12, rtol=0)


def _rot(psi: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(psi), torch.sin(psi)
    return torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)


def test_turning_orbit_closes_with_rotation_and_reduces_without(device):
    gen = torch.Generator().manual_seed(2)
    lip = LIP(z0=0.75, T=0.4)
    A, _ = lip.step_matrices(device=device)
    n = 500
    u1 = (torch.rand(n, 2, generator=gen, dtype=F64) * 0.3).to(device)
    u2 = (torch.rand(n, 2, generator=gen, dtype=F64) * 0.3 - 0.3).to(device)
    dpsi = ((torch.rand(n, generator=gen, dtype=F64) - 0.5) * 0.8).to(device)
    x1, x2 = lip.turning_orbit(u1, u2, dpsi)

    def step(x, u):
        p, v = x[:, :2], x[:, 2:]
        p_new = A[0, 0] * p + A[0, 1] * v - u
        v_new = A[1, 0] * p + A[1, 1] * v
        R = _rot(-dpsi)
        return torch.cat([(R @ p_new[..., None])[..., 0], (R @ v_new[..., None])[..., 0]], -1)

    assert torch.allclose(step(x1, u1), x2, atol=1e-12, rtol=0)
    assert torch.allclose(step(x2, u2), x1, atol=1e-12, rtol=0)
    # Without rotation: the sagittal part is period one, the lateral the paper's period two.
    same_x = torch.stack([u1[:, 0], u2[:, 1]], -1)
    y1, _ = lip.turning_orbit(u1, same_x, torch.zeros_like(dpsi))
    assert torch.allclose(y1[:, [0, 2]], lip.sagittal_orbit(u1[:, 0]), atol=1e-12)
    lat1, _ = lip.lateral_orbit(u1[:, 1], u2[:, 1])
    assert torch.allclose(y1[:, [1, 3]], lat1, atol=1e-12)


def test_turning_orbit_compiles_to_the_same_closed_form():
    # Under torch.compile the orbit takes its real-pair form (inductor has no complex code);
    # both forms must agree, while turning too (float64: to rounding).
    lip = LIP(z0=0.7, T=0.4)
    g = torch.Generator().manual_seed(4)
    u1 = 0.3 * torch.randn(64, 2, generator=g, dtype=torch.float64)
    u2 = 0.3 * torch.randn(64, 2, generator=g, dtype=torch.float64)
    dpsi = 0.4 * torch.randn(64, generator=g, dtype=torch.float64)
    eager = lip.turning_orbit(u1, u2, dpsi)
    graph = torch.compile(lip.turning_orbit, dynamic=False)(u1, u2, dpsi)
    for a, b in zip(eager, graph):
        assert torch.allclose(a, b, atol=1e-12, rtol=0)


def test_flow_solves_the_lip_ode():
    lip = LIP(z0=0.7, T=0.4)
    lam2 = 9.81 / 0.7
    x0 = torch.tensor([[-0.1, 0.59]], dtype=F64)
    t = torch.tensor([0.17], dtype=F64)
    h = 1e-5
    xm, x, xp = (lip.flow(x0, t + d) for d in (-h, 0.0, h))
    acc = (xp[:, 0] - 2 * x[:, 0] + xm[:, 0]) / h**2
    assert torch.allclose(acc, lam2 * x[:, 0], rtol=1e-5)
    assert torch.allclose((xp[:, 0] - xm[:, 0]) / (2 * h), x[:, 1], rtol=1e-8)
    assert torch.allclose(lip.flow(x0, torch.zeros(1, dtype=F64)), x0)


def test_dtype_and_device_follow_inputs(device):
    lip = LIP()
    for dtype in (torch.float32, torch.float64):
        u = torch.tensor([0.1, 0.2], dtype=dtype, device=device)
        x = lip.sagittal_orbit(u)
        assert x.dtype == dtype and x.device == u.device
        x1, x2 = lip.lateral_orbit(u, -u)
        assert x1.dtype == dtype and x2.device == u.device


def test_gradcheck_orbits_and_flow():
    lip = LIP(z0=0.7, T=0.4)
    u = torch.tensor([0.1, -0.2, 0.3], dtype=F64, requires_grad=True)
    u2 = torch.tensor([-0.2, -0.1, -0.25], dtype=F64, requires_grad=True)
    psi = torch.tensor([0.1, -0.3, 0.0], dtype=F64, requires_grad=True)
    t = torch.tensor([0.0, 0.1, 0.39], dtype=F64)
    assert torch.autograd.gradcheck(lip.sagittal_orbit, (u,))
    assert torch.autograd.gradcheck(lip.lateral_orbit, (u, u2))
    assert torch.autograd.gradcheck(
        lambda a, b, c: lip.turning_orbit(torch.stack([a, b], -1), torch.stack([b, a], -1), c),
        (u, u2, psi),
    )
    assert torch.autograd.gradcheck(
        lambda x: lip.flow(x, t), (torch.randn(3, 2, dtype=F64, requires_grad=True),)
    )


def test_gradient_with_respect_to_height_parameter():
    z0 = torch.tensor(0.7, dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda z: LIP(z0=z, T=0.4).sagittal_orbit(torch.tensor([0.2], dtype=F64)), (z0,)
    )


@pytest.mark.parametrize(
    "kwargs", [{"z0": 0.0}, {"z0": -1.0}, {"T": 0.0}, {"g": -9.81}, {"z0": float("nan")}]
)
def test_bad_config_raises(kwargs):
    with pytest.raises(ConfigError):
        LIP(**kwargs)


def test_bad_shapes_raise_naming_the_argument():
    lip = LIP()
    with pytest.raises(ShapeError, match="u must"):
        lip.sagittal_orbit(torch.zeros(3, 1))
    with pytest.raises(ShapeError, match="x0"):
        lip.flow(torch.zeros(3, 3), torch.zeros(3))
    with pytest.raises(ShapeError, match="u2"):
        lip.lateral_orbit(torch.zeros(3), torch.zeros(3, 2))


def test_magnitudes_that_would_overflow_are_a_range_error():
    from torchref.exceptions import RangeError

    # sqrt(9.81 / 1e-9) * 10 = 9.9e5: cosh overflows; sqrt(9.81 / 1e9) * 1e-6 = 1e-10: coth
    # blows up.
    for z0, T in ((1e-9, 10.0), (1e9, 1e-6)):
        with pytest.raises(RangeError, match="sqrt\\(g / z0\\) T"):
            LIP(z0, T)
    LIP(torch.tensor(0.75, requires_grad=True), 0.4)  # tensor parameters pass the same check


def test_integer_step_lengths_are_a_dtype_error():
    from torchref.exceptions import DTypeError

    with pytest.raises(DTypeError, match="u must have a floating dtype"):
        LIP(0.7, 0.4).sagittal_orbit(torch.tensor([1, 2]))


def test_turning_orbit_stays_finite_and_accurate_up_to_the_range_limit():
    """Fuzz find: LIP(0.5, 4.0, 11.0) (lambda T = 18.8) gave a NaN float32 orbit: the closed
    form's determinant (1 - q C)^2 - q^2 S^2 cancelled cosh^2 against sinh^2 to 0 (and lost all
    digits from lambda T ~ 6 on). Solved in the flow's eigenbasis it keeps float32 precision
    over the whole accepted range."""
    u1 = torch.tensor([[0.3, 0.2], [0.5, 0.0]], dtype=F64)
    u2 = torch.tensor([[0.3, -0.2], [0.5, 0.0]], dtype=F64)
    dpsi = torch.tensor([0.3, 0.0], dtype=F64)
    for z0, T, g in ((0.75, 0.4, 9.81), (0.3, 1.0, 9.81), (0.5, 4.0, 11.0), (0.1, 2.9, 9.81)):
        lip = LIP(z0, T, g)  # lambda T 1.45, 5.7, 18.8, 28.7
        x64 = torch.cat(lip.turning_orbit(u1, u2, dpsi), -1)
        x32 = torch.cat(lip.turning_orbit(u1.float(), u2.float(), dpsi.float()), -1)
        assert torch.isfinite(x32).all()
        torch.testing.assert_close(x32.double(), x64, atol=1e-6 * x64.abs().max(), rtol=0)
        # no turn, no lateral step: the sagittal period-one orbit
        torch.testing.assert_close(x64[1, [0, 2]], lip.sagittal_orbit(u1[1:, 0])[0])
        lat1, lat2 = lip.lateral_orbit(u1[:1, 1].float(), u2[:1, 1].float())
        assert torch.isfinite(lat1).all() and torch.isfinite(lat2).all()


def test_integer_tensor_parameters_are_a_dtype_error():
    """Fuzz find: LIP(torch.tensor(2), torch.tensor(1), torch.tensor(1)).step_matrices() was
    computed in int64 (the dtype of a tensor z0): cosh and lambda truncated, 0 / 0 = NaN."""
    from torchref.exceptions import DTypeError

    with pytest.raises(DTypeError, match="z0 must be a float or a floating tensor"):
        LIP(torch.tensor(2), 1.0, 1.0)
    with pytest.raises(DTypeError, match="g must be"):
        LIP(0.7, 0.4, torch.tensor(10))
    A, _ = LIP(2, 1, 1).step_matrices()  # Python ints are numbers: float64 matrices
    assert A.dtype == torch.float64 and torch.isfinite(A).all()
