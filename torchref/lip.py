"""The Linear Inverted Pendulum (LIP) of paper Sec. III-A and its step-to-step orbits.

State ``x = [p, v]``: CoM position relative to the stance foot and its velocity, in one plane.
Continuous dynamics ``x_dot = [[0, 1], [lam^2, 0]] x`` with ``lam = sqrt(g / z0)``; the robot
steps every ``T`` seconds, and the step-to-step map integrates the flow over ``T`` and then
subtracts the step length from the position: ``x+ = A_d x + B_d u`` with ``B_d = [-1, 0]``.

All functions are batched over a leading dimension, keep the dtype and device of their inputs
and are differentiable, including with respect to ``z0``, ``T`` and ``g`` when those are
given as tensors.
"""

from __future__ import annotations

import math

import torch

from torchref.exceptions import ConfigError, DTypeError, RangeError, ShapeError

Scalar = float | torch.Tensor


def _positive(name: str, value: Scalar) -> Scalar:
    if isinstance(value, torch.Tensor) and not value.is_floating_point():
        # an integer tensor would also set step_matrices' dtype: cosh and 1 / lambda truncated
        raise DTypeError(f"{name} must be a float or a floating tensor, got {value.dtype}")
    finite_positive = (
        bool(torch.all(torch.isfinite(value) & (value > 0)))
        if isinstance(value, torch.Tensor)
        else math.isfinite(value) and value > 0
    )
    if not finite_positive:
        raise ConfigError(f"{name} must be finite and > 0, got {value}")
    return value


LAM_T_RANGE = (1e-3, 30.0)
"""Accepted ``sqrt(g / z0) T``: a G1 (z0 0.75 m, T 0.4 s) has 1.45; 30 keeps cosh(2 lambda T)
far inside float32."""


class LIP:
    """Linear inverted pendulum with a fixed step period.

    Args:
        z0: CoM height above the stance foot in metres (> 0). A float or a tensor; a tensor
            with ``requires_grad`` makes every output differentiable with respect to it.
        T: Step period in seconds (> 0).
        g: Gravity in m/s^2 (> 0).
    """

    def __init__(self, z0: Scalar = 0.7, T: Scalar = 0.4, g: Scalar = 9.81) -> None:
        self.z0 = _positive("z0", z0)
        self.T = _positive("T", T)
        self.g = _positive("g", g)
        z0_, T_, g_ = (torch.as_tensor(v).detach().double().cpu() for v in (z0, T, g))
        lam_T = torch.sqrt(g_ / z0_) * T_
        if not bool(torch.all((lam_T >= LAM_T_RANGE[0]) & (lam_T <= LAM_T_RANGE[1]))):
            raise RangeError(
                f"sqrt(g / z0) T must lie in {LAM_T_RANGE} (z0 {z0}, T {T}, g {g} give "
                f"{lam_T.tolist()}): beyond it cosh/sinh overflow or the orbit's coth(lambda "
                "T / 2) blows up, and the references would be inf/NaN"
            )

    # --- coefficients -------------------------------------------------------------------

    def _param(self, value: Scalar, like: torch.Tensor) -> torch.Tensor:
        return torch.as_tensor(value, dtype=like.dtype, device=like.device)

    @property
    def _float_params(self) -> bool:
        return not any(isinstance(v, torch.Tensor) for v in (self.z0, self.T, self.g))

    def lam(self, like: torch.Tensor) -> Scalar:
        """``lambda = sqrt(g / z0)`` in 1/s: a float for float parameters (no tensor ops on the
        hot path), else a tensor in ``like``'s dtype and device."""
        if self._float_params:
            return math.sqrt(self.g / self.z0)
        return torch.sqrt(self._param(self.g, like) / self._param(self.z0, like))

    def _cosh_sinh(self, like: torch.Tensor, periods: int = 1):
        lam = self.lam(like)
        if self._float_params:
            arg = lam * self.T * periods
            return math.cosh(arg), math.sinh(arg), lam
        arg = lam * self._param(self.T, like) * periods
        return torch.cosh(arg), torch.sinh(arg), lam

    def step_matrices(
        self, dtype: torch.dtype | None = None, device: torch.device | str | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The step-to-step matrices ``A_d`` (2, 2) and ``B_d = [-1, 0]`` (2,).

        The dtype defaults to that of a tensor ``z0``, else float64.
        """
        if dtype is None:
            dtype = self.z0.dtype if isinstance(self.z0, torch.Tensor) else torch.float64
        like = torch.empty((), dtype=dtype, device=device)
        c, s, lam = (self._param(v, like) for v in self._cosh_sinh(like))
        A = torch.stack([torch.stack([c, s / lam]), torch.stack([lam * s, c])])
        B = torch.tensor([-1.0, 0.0], dtype=dtype, device=like.device)
        return A, B

    # --- orbits ---------------------------------------------------------------------------

    def sagittal_orbit(self, u: torch.Tensor) -> torch.Tensor:
        """Period-one orbit: the fixed point ``x = A_d x + B_d u``.

        Args:
            u: Step lengths in metres. Shape: (B,).

        Returns:
            Post-impact states ``[p, v]``. Shape: (B, 2).
        """
        _check_1d("u", u)
        lam = self.lam(u)
        half = 0.5 * lam * self.T
        half = torch.as_tensor(half, dtype=u.dtype, device=u.device)
        # (I - A_d)^-1 B_d u in closed form: p = -u/2, v = (lam u / 2) coth(lam T / 2).
        p = -0.5 * u
        v = 0.5 * lam * u / torch.tanh(half)
        return torch.stack([p, v], dim=-1)

    def lateral_orbit(
        self, u1: torch.Tensor, u2: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Period-two orbit of paper Eqs. (6)-(7).

        ``x1 = (I - A_d^2)^-1 (A_d B_d u1 + B_d u2)`` and ``x2 = A_d x1 + B_d u1``: the
        post-impact states before the steps ``u1`` and ``u2`` respectively.

        Args:
            u1: First lateral step lengths. Shape: (B,).
            u2: Second lateral step lengths. Shape: (B,).

        Returns:
            ``(x1, x2)``, each of shape (B, 2).
        """
        _check_1d("u1", u1)
        _check_1d("u2", u2)
        zero = torch.zeros_like(u1)
        x1, x2 = self.turning_orbit(torch.stack([zero, u1], -1), torch.stack([zero, u2], -1), zero)
        return x1[:, [1, 3]], x2[:, [1, 3]]

    def turning_orbit(
        self, u1_xy: torch.Tensor, u2_xy: torch.Tensor, dpsi: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Period-two orbit of the coupled sagittal-lateral LIP when the stance frame turns.

        Each step expresses the post-impact state in the new stance frame, which is yawed by
        ``dpsi`` from the old one: ``x+ = Rot(-dpsi) (A_d x + B_d u)`` acting on positions and
        velocities in the plane. With ``dpsi = 0`` this is exactly the paper's decoupled
        orbits (sagittal period one, lateral period two); with ``dpsi != 0`` it is the orbit
        on which the CoM stays continuous in the world across stance switches while turning.

        The plane is treated as the complex numbers (x + i y), so ``Rot(-dpsi)`` is the
        multiplication by ``r = exp(-i dpsi)`` and the two-step fixed point is a 2 x 2
        complex linear system. It is solved in the eigenbasis of the flow, ``x = alpha [1,
        lam] + beta [1, -lam]`` (``A_d`` scales ``alpha`` by ``e^{lam T}``, ``beta`` by
        ``e^{-lam T}``), where it decouples into two scalar equations: the closed form has no
        cancellation (the expanded ``cosh^2 - sinh^2`` form was 0, a NaN orbit, at
        ``lam T ~ 9`` in float32).

        Args:
            u1_xy: First step [x, y] in the stance frame it is taken from. Shape: (B, 2).
            u2_xy: Second step [x, y]. Shape: (B, 2).
            dpsi: Yaw of each new stance frame relative to the old one. Shape: (B,).

        Returns:
            ``(x1, x2)``: post-impact states ``[p_x, p_y, v_x, v_y]`` before steps ``u1`` and
            ``u2``, each in its own stance frame. Shape: (B, 4) each.
        """
        for name, t in (("u1_xy", u1_xy), ("u2_xy", u2_xy)):
            if t.dim() != 2 or t.shape[-1] != 2:
                raise ShapeError(f"{name} must have shape (B, 2), got {tuple(t.shape)}")
        _check_1d("dpsi", dpsi)
        c, s, lam = self._cosh_sinh(dpsi)
        ea = c + s  # e^{lam T}: a sum of positives, exact where cosh - sinh would cancel
        eb = 1 / ea
        if torch.compiler.is_compiling():
            # Inductor generates no code for complex tensors (each op would fall back to eager
            # ATen); the same closed form in real pairs fuses into the surrounding kernels.
            return _turning_orbit_real(u1_xy, u2_xy, dpsi, ea, eb, lam)
        # Views, not copies: (B, 2) real pairs as (B,) complex numbers.
        u1 = torch.view_as_complex(u1_xy.contiguous())
        u2 = torch.view_as_complex(u2_xy.contiguous())
        r = torch.polar(torch.ones_like(dpsi), -dpsi)
        q = r * r
        # x1 = q A_d^2 x1 + q A_d B_d u1 + r B_d u2 per eigen-coordinate:
        # (1 - q e^{+-2 lam T}) alpha1/beta1 = -r (r e^{+-lam T} u1 + u2) / 2, and x2 is the same
        # with u1 and u2 swapped.
        ka = -0.5 * r / (1 - q * (ea * ea))
        kb = -0.5 * r / (1 - q * (eb * eb))
        ra, rb = r * ea, r * eb
        a1, b1 = (ra * u1 + u2) * ka, (rb * u1 + u2) * kb
        a2, b2 = (u1 + ra * u2) * ka, (u1 + rb * u2) * kb
        return _planar(a1 + b1, (a1 - b1) * lam), _planar(a2 + b2, (a2 - b2) * lam)

    # --- continuous flow ------------------------------------------------------------------

    def flow(self, x0: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Continuous LIP flow from a post-impact state (paper Eq. (8)).

        Args:
            x0: Post-impact states ``[p, v]``. Shape: (B, 2).
            t: Time since impact in seconds. Shape: (B,).

        Returns:
            ``[p(t), v(t)]``. Shape: (B, 2).
        """
        if x0.dim() != 2 or x0.shape[-1] != 2:
            raise ShapeError(f"x0 must have shape (B, 2), got {tuple(x0.shape)}")
        _check_1d("t", t)
        p, v = self.flow_pv(x0[:, 0], x0[:, 1], t)
        return torch.stack([p, v], dim=-1)

    def flow_pv(
        self, p0: torch.Tensor, v0: torch.Tensor, t: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Unchecked flow on broadcastable position and velocity tensors (any shape)."""
        lam = self.lam(t)
        ch, sh = torch.cosh(lam * t), torch.sinh(lam * t)
        return ch * p0 + sh / lam * v0, lam * sh * p0 + ch * v0


def _cmul(a, b):
    """Product of complex numbers held as (real, imaginary) tensor pairs."""
    return a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0]


def _cscale(k, a):
    return k * a[0], k * a[1]


def _cadd(a, b):
    return a[0] + b[0], a[1] + b[1]


def _turning_orbit_real(u1_xy, u2_xy, dpsi, ea, eb, lam):
    """:meth:`LIP.turning_orbit`'s closed form in real (re, im) pairs (for ``torch.compile``)."""
    u1, u2 = u1_xy.unbind(-1), u2_xy.unbind(-1)
    r = (torch.cos(dpsi), -torch.sin(dpsi))
    q = _cmul(r, r)

    def coeff(e):  # -r / (2 (1 - q e^2)), the eigen-coordinate factor
        x, y = 1 - e * e * q[0], -e * e * q[1]
        m = torch.maximum(x.abs(), y.abs())  # scaled: |1 - q e^2|^2 ~ e^{4 lam T} overflows
        x, y = x / m, y / m
        n2 = (x * x + y * y) * m
        return _cscale(-0.5, _cmul(r, (x / n2, -y / n2)))

    ka, kb = coeff(ea), coeff(eb)
    ra, rb = _cscale(ea, r), _cscale(eb, r)
    a1 = _cmul(_cadd(_cmul(ra, u1), u2), ka)
    b1 = _cmul(_cadd(_cmul(rb, u1), u2), kb)
    a2 = _cmul(_cadd(u1, _cmul(ra, u2)), ka)
    b2 = _cmul(_cadd(u1, _cmul(rb, u2)), kb)

    def state(a, b):
        p, v = _cadd(a, b), _cscale(lam, _cadd(a, _cscale(-1.0, b)))
        return torch.stack([*p, *v], dim=-1)

    return state(a1, b1), state(a2, b2)


def _planar(p: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    return torch.cat([torch.view_as_real(p), torch.view_as_real(v)], dim=-1)


def _check_1d(name: str, t: torch.Tensor) -> None:
    if not isinstance(t, torch.Tensor) or t.dim() != 1:
        shape = tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__
        raise ShapeError(f"{name} must be a tensor of shape (B,), got {shape}")
    if not t.is_floating_point():
        raise DTypeError(f"{name} must have a floating dtype, got {t.dtype}")
