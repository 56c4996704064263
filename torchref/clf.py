"""CLF-RL rewards (paper Sec. IV-A): quadratic Lyapunov functions of tracking errors.

Each tracking *objective* (pelvis, swing foot, joints) stacks outputs ``y`` with references
``y_d``: Euclidean outputs (positions, joint angles) and SO(3) outputs (orientations). Its
error is ``eta = [e, e_dot]`` with

* Euclidean: ``e = y - y_d``, ``e_dot = y_dot - y_dot_d``;
* SO(3): ``e = log(R R_d^T)`` (world-frame box-minus, correct across the +/-pi wrap) and
  ``e_dot = omega_w - omega_d_w`` (the derivative of ``e`` to first order, exact at ``e = 0``).

Every scalar error coordinate is modelled as a double integrator ``d/dt [e, e_dot] =
[[0, 1], [0, 0]] [e, e_dot] + [0, 1] v`` whose LQR feedback ``v = -K eta`` with
``K = R^-1 B^T P`` defines the desired error dynamics. ``P`` solves the continuous-time
algebraic Riccati equation ``A^T P + P A - P B R^-1 B^T P + Q = 0`` (scipy, once, on the host,
at construction) for the stacked system of the objective, with ``eta`` ordered
``[e_1..e_n, e_dot_1..e_dot_n]``. Then ``V = eta^T P eta`` and

    r_V = exp(-V / sigma_1^2),   r_Vdot = exp(-[V_dot + alpha V]_+ / sigma_2^2),
    r = w_1 r_V + w_2 r_Vdot.

**V_dot by backward difference.** ``V_dot_t = (V_t - V_{t-1}) / dt`` between control steps. The
alternatives are worse for a reward: the analytic closed-loop rate ``-eta^T (Q + K^T R K) eta``
assumes the error already follows the LQR dynamics, so it is negative whatever the policy does
and would make ``r_Vdot`` uninformative; the exact rate ``2 eta^T P [e_dot, e_ddot]`` needs the
error *accelerations*, which the simulator only provides as noisy contact-driven ``qacc``. The
backward difference measures how V actually evolved over the last step, and for V decaying at
a rate ``a >= alpha`` it gives ``V_dot + alpha V <= 0`` exactly (``(e^{a dt} - 1)/dt >= a``), so
the decrescent condition is rewarded without discretisation penalty. Where there is no valid
previous value (first step of an episode, a stance switch that makes the reference jump) the
caller passes ``has_prev = False`` and V_dot is taken as 0.

**One code path.** The free functions below (:func:`output_errors`, :func:`lyapunov_value`,
:func:`lyapunov_rate`, :func:`reward_v`, :func:`reward_vdot`, :func:`clf_reward`) are the only
place each formula is written. They broadcast: :class:`CLFObjective` calls them on one
objective's ``(B,)`` values with float settings, :class:`G1CLFReward` (the training reward) on
all objectives side by side, ``(B, n_objectives)`` with one setting per objective.

The G1's outputs themselves (what the pelvis, swing-foot and joint objectives measure) are
built in :mod:`torchref.g1_outputs`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import torch

from torchref.exceptions import ConfigError, RangeError, ShapeError
from torchref.rotations import box_minus
from torchref.validation import check_finite, check_tensor

_EXP_CAP = 80.0  # exp(-80) ~ 1.8e-35 > 0 in float32: rewards stay strictly inside (0, 1]


# --- outputs and errors -----------------------------------------------------------------


@dataclass
class EuclideanOutput:
    """Vector-valued output with its reference.

    Attributes:
        y: Actual output. Shape: (B, k).
        y_d: Desired output. Shape: (B, k).
        y_dot: Actual rate. Shape: (B, k).
        y_dot_d: Desired rate. Shape: (B, k).
    """

    y: torch.Tensor
    y_d: torch.Tensor
    y_dot: torch.Tensor
    y_dot_d: torch.Tensor

    @property
    def dim(self) -> int:
        return self.y.shape[-1]


@dataclass
class RotationOutput:
    """Orientation output with its reference (3 error coordinates).

    Attributes:
        R_w: Actual orientation. Shape: (B, 3, 3).
        R_d_w: Desired orientation. Shape: (B, 3, 3).
        omega_w: Actual angular velocity in the world frame. Shape: (B, 3).
        omega_d_w: Desired angular velocity in the world frame. Shape: (B, 3).
    """

    R_w: torch.Tensor
    R_d_w: torch.Tensor
    omega_w: torch.Tensor
    omega_d_w: torch.Tensor

    @property
    def dim(self) -> int:
        return 3


Output = EuclideanOutput | RotationOutput


def output_errors(outputs: Sequence[Output]) -> tuple[torch.Tensor, torch.Tensor]:
    """Stacked errors ``e`` and ``e_dot`` of outputs, in their order.

    The outputs of one objective, or of several laid side by side (as :class:`G1CLFReward`
    does); every rotation error comes from one batched SO(3) log.

    Args:
        outputs: Euclidean and rotation outputs, all with batch B.

    Returns:
        ``(e, e_dot)``. Shapes: (B, n), (B, n) with n the summed output dimensions.
    """
    rots = [o for o in outputs if isinstance(o, RotationOutput)]
    if rots:  # the output list is static: a trace-time branch, not a data-dependent one
        rot_e = box_minus(
            torch.stack([o.R_w for o in rots], dim=-3), torch.stack([o.R_d_w for o in rots], dim=-3)
        )  # (B, n_rot, 3)
    es, eds, k = [], [], 0
    for out in outputs:
        if isinstance(out, RotationOutput):
            es.append(rot_e[..., k, :])
            eds.append(out.omega_w - out.omega_d_w)
            k += 1
        else:
            es.append(out.y - out.y_d)
            eds.append(out.y_dot - out.y_dot_d)
    return torch.cat(es, dim=-1), torch.cat(eds, dim=-1)


# --- configuration ----------------------------------------------------------------------


@dataclass
class ObjectiveConfig:
    """CLF and reward settings of one tracking objective (paper Sec. IV-A)."""

    dim: int
    """Number of scalar error coordinates n (a rotation output counts 3)."""
    q_pos: float | tuple[float, ...] = 1.0
    """CARE state weight on each position error e_i (a float, or one per coordinate)."""
    q_vel: float | tuple[float, ...] = 1.0
    """CARE state weight on each rate error e_dot_i."""
    r: float | tuple[float, ...] = 1.0
    """CARE input weight on each coordinate's virtual input (error acceleration); > 0."""
    sigma1: float = 1.0
    """Scale of r_V = exp(-V / sigma1^2); > 0."""
    sigma2: float = 1.0
    """Scale of r_Vdot = exp(-[V_dot + alpha V]_+ / sigma2^2); > 0."""
    alpha: float = 1.0
    """Required exponential decay rate of V (1/s); >= 0."""
    w1: float = 1.0
    """Weight of r_V in the objective's reward; > 0."""
    w2: float = 1.0
    """Weight of r_Vdot; > 0."""
    eta_max: float | None = None
    """When set, sigma1 and sigma2 are derived from the Lyapunov function's own size instead of
    taken as given: ``sigma1^2 = lambda_max(P) eta_max^2`` (V of an error of norm ``eta_max``
    along P's stiffest direction) and ``sigma2^2 = 2 ||P|| eta_max eta_dot_max + alpha
    lambda_max(P) eta_max^2`` (a bound of ``V_dot + alpha V`` at those sizes), so the rewards
    pay at ordinary early-training errors whatever the CARE weights (the scaling of the paper's
    co-author's public code; ``eta_max`` 0.25-0.3 there)."""
    eta_dot_max: float = 0.3
    """Error-rate norm of the ``sigma2`` bound when ``eta_max`` is set; > 0."""

    def __post_init__(self) -> None:
        if self.eta_max is not None and not (self.eta_max > 0 and self.eta_dot_max > 0):
            raise ConfigError(
                f"eta_max and eta_dot_max must be > 0, got {self.eta_max}, {self.eta_dot_max}"
            )
        if self.dim < 1:
            raise ConfigError(f"dim must be >= 1, got {self.dim}")
        for name in ("q_pos", "q_vel", "r"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape not in ((), (self.dim,)) or not np.all(np.isfinite(v)):
                raise ConfigError(f"{name} must be a float or {self.dim} finite values")
            if name == "r" and not np.all(v > 0):
                raise ConfigError(f"r must be > 0, got {getattr(self, name)}")
            if name != "r" and not np.all(v >= 0):
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("sigma1", "sigma2", "w1", "w2"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.alpha >= 0:
            raise ConfigError(f"alpha must be >= 0, got {self.alpha}")


def _weights(tol_pos: Sequence[float], tol_vel: Sequence[float]) -> dict:
    """CARE weights making an error at its tolerance cost ~1 (Bryson's rule)."""
    return {
        "q_pos": tuple(1.0 / t**2 for t in tol_pos),
        "q_vel": tuple(1.0 / t**2 for t in tol_vel),
    }


def pelvis_objective_config() -> ObjectiveConfig:
    """Pelvis position (3) and orientation (3): 5 cm / 0.25 m/s and 0.1 rad / 0.5 rad/s scales.

    sigma1^2 ~ V at every coordinate at its tolerance (~1.3 per coordinate at r = 1).
    """
    return ObjectiveConfig(
        dim=6,
        **_weights([0.05] * 3 + [0.1] * 3, [0.25] * 3 + [0.5] * 3),
        sigma1=2.8,
        sigma2=4.0,
        alpha=2.0,
    )


def swing_objective_config() -> ObjectiveConfig:
    """Swing sole position (3) and orientation (3): 3 cm / 0.3 m/s and 0.1 rad / 1 rad/s."""
    return ObjectiveConfig(
        dim=6,
        **_weights([0.03] * 3 + [0.1] * 3, [0.3] * 3 + [1.0] * 3),
        sigma1=2.8,
        sigma2=4.0,
        alpha=2.0,
    )


def joint_objective_config() -> ObjectiveConfig:
    """Waist (3) and arm (14) joints: 0.1 rad / 1 rad/s."""
    return ObjectiveConfig(
        dim=17, **_weights([0.1] * 17, [1.0] * 17), sigma1=4.5, sigma2=6.5, alpha=2.0
    )


def _scaled(dim: int, n_rot: int) -> ObjectiveConfig:
    """An objective with position-dominated CARE weights and sigmas from ``eta_max``.

    Per coordinate ``Q = diag(100, 10)``, ``R = 0.05``: the scalar CARE gives
    ``p12 = sqrt(q_p r) = 2.236``, ``p22 = sqrt(r (q_v + 2 p12)) = 0.851``,
    ``p11 = p12 p22 / r = 38.05``: a 0.1 m error costs 0.38, a 0.5 m/s one 0.21 (velocity
    errors no longer dominate V, as they did with Bryson weights at R = 1). Rotation coordinates
    (the last ``n_rot``) take the same weights: 0.1 m ~ 0.1 rad.
    """
    del n_rot  # same weights for rotations; kept in the signature to document the layout
    return ObjectiveConfig(dim=dim, q_pos=100.0, q_vel=10.0, r=0.05, alpha=1.0, eta_max=0.25)


def scaled_clf_config() -> CLFConfig:
    """The three objectives with self-scaled rewards (``eta_max`` 0.25, ``eta_dot_max`` 0.3,
    alpha 1): r_V lies in [0.05, 0.6] at errors of 0.1 m, 0.2 rad and 0.5 m/s
    (tests/test_clf_scaling.py), so the CLF rewards pay from the first iteration."""
    return CLFConfig(pelvis=_scaled(6, 3), swing_foot=_scaled(6, 3), joints=_scaled(17, 0))


@dataclass
class CLFConfig:
    """The three G1 objectives and the control step used by the backward difference."""

    pelvis: ObjectiveConfig = field(default_factory=pelvis_objective_config)
    """Pelvis position and orientation (6)."""
    swing_foot: ObjectiveConfig = field(default_factory=swing_objective_config)
    """Swing sole position and orientation (6)."""
    joints: ObjectiveConfig = field(default_factory=joint_objective_config)
    """Waist and arm joints (17)."""
    dt: float = 0.02
    """Control step in seconds (50 Hz), the backward-difference interval of V_dot; > 0."""

    def __post_init__(self) -> None:
        if not self.dt > 0:
            raise ConfigError(f"dt must be > 0, got {self.dt}")

    def objectives(self) -> dict[str, ObjectiveConfig]:
        return {"pelvis": self.pelvis, "swing_foot": self.swing_foot, "joints": self.joints}


# --- Lyapunov function ------------------------------------------------------------------


def care_system(cfg: ObjectiveConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Stacked double-integrator error system ``(A, B, Q, R)`` of an objective (float64, host).

    State ``eta = [e_1..e_n, e_dot_1..e_dot_n]``; ``A = [[0, I], [0, 0]]``, ``B = [[0], [I]]``.
    """
    n = cfg.dim
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    B = np.zeros((2 * n, n))
    B[n:] = np.eye(n)
    qp = np.broadcast_to(np.asarray(cfg.q_pos, dtype=float), (n,))
    qv = np.broadcast_to(np.asarray(cfg.q_vel, dtype=float), (n,))
    Q = np.diag(np.concatenate([qp, qv]))
    R = np.diag(np.broadcast_to(np.asarray(cfg.r, dtype=float), (n,)).copy())
    return A, B, Q, R


class CLFObjective:
    """One objective's Lyapunov function ``V = eta^T P eta`` and its CLF-RL rewards.

    ``P`` comes from ``scipy.linalg.solve_continuous_are`` on the stacked system (host,
    float64, once). With diagonal ``Q`` and ``R`` it is block-diagonal per coordinate, so the
    device evaluates ``V = sum_i p11_i e_i^2 + 2 p12_i e_i e_dot_i + p22_i e_dot_i^2`` (a few
    elementwise ops instead of a (2n x 2n) quadratic form per env).
    """

    def __init__(
        self,
        cfg: ObjectiveConfig,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        """Solve the CARE and keep ``P``'s per-coordinate blocks on ``device``."""
        self.cfg = cfg
        A, B, Q, R = care_system(cfg)
        P = scipy.linalg.solve_continuous_are(A, B, Q, R)
        self.P = 0.5 * (P + P.T)
        """The CARE solution (2n, 2n), float64 on the host."""
        self.K = np.linalg.solve(R, B.T @ self.P)
        """LQR gain (n, 2n) of the desired error dynamics ``eta_dot = (A - B K) eta``."""
        n = cfg.dim
        blocks = np.stack(
            [np.diag(self.P[:n, :n]), np.diag(self.P[:n, n:]), np.diag(self.P[n:, n:])]
        )
        rebuilt = np.zeros_like(self.P)
        rebuilt[:n, :n], rebuilt[:n, n:] = np.diag(blocks[0]), np.diag(blocks[1])
        rebuilt[n:, :n], rebuilt[n:, n:] = np.diag(blocks[1]), np.diag(blocks[2])
        if not np.allclose(rebuilt, self.P, atol=1e-9 * np.abs(self.P).max()):
            raise ConfigError("P is not block-diagonal per coordinate")  # diagonal Q, R ensure it
        self.p11, self.p12, self.p22 = (
            torch.as_tensor(b, dtype=dtype, device=device) for b in blocks
        )
        self.sigma1_sq, self.sigma2_sq = reward_scales(cfg, self.P)
        """Effective ``sigma1^2`` and ``sigma2^2`` (from ``eta_max`` when set)."""

    def value(self, e: torch.Tensor, e_dot: torch.Tensor) -> torch.Tensor:
        """``V = eta^T P eta``. Shapes: (B, n), (B, n) -> (B,)."""
        if e.shape[-1] != self.cfg.dim or e_dot.shape != e.shape:
            raise ShapeError(
                f"errors must have shape (B, {self.cfg.dim}), got {tuple(e.shape)} "
                f"and {tuple(e_dot.shape)}"
            )
        return lyapunov_value(e, e_dot, self.p11, self.p12, self.p22)

    def terms(
        self,
        outputs: Sequence[Output],
        V_prev: torch.Tensor,
        has_prev: torch.Tensor,
        dt: float,
    ) -> CLFTerms:
        """V, V_dot and the rewards of this objective.

        Args:
            outputs: The objective's outputs.
            V_prev: V at the previous control step. Shape: (B,).
            has_prev: Whether ``V_prev`` is valid (False after a reset). Shape: (B,), bool.
            dt: Control step (s).

        Returns:
            :class:`CLFTerms`, each (B,).
        """
        e, e_dot = output_errors(outputs)
        V = self.value(e, e_dot)
        V_dot = lyapunov_rate(V, V_prev, has_prev, dt)
        c = self.cfg
        r_v = reward_v(V, self.sigma1_sq**0.5)
        r_vdot = reward_vdot(V_dot, V, c.alpha, self.sigma2_sq**0.5)
        return CLFTerms(
            V=V, V_dot=V_dot, r_v=r_v, r_vdot=r_vdot, r=clf_reward(r_v, r_vdot, c.w1, c.w2)
        )


def reward_scales(cfg: ObjectiveConfig, P: np.ndarray) -> tuple[float, float]:
    """``(sigma1^2, sigma2^2)`` of an objective: the configured sigmas, or with ``eta_max`` set
    ``lambda_max(P) eta_max^2`` and ``2 ||P|| eta_max eta_dot_max + alpha lambda_max(P)
    eta_max^2`` (||P|| = lambda_max(P) for a symmetric positive definite P)."""
    if cfg.eta_max is None:
        return cfg.sigma1**2, cfg.sigma2**2
    lam = float(np.linalg.eigvalsh(P).max())
    s1 = lam * cfg.eta_max**2
    return s1, 2.0 * lam * cfg.eta_max * cfg.eta_dot_max + cfg.alpha * s1


@dataclass
class CLFTerms:
    """Per-env values of one objective. Each Shape: (B,).

    Attributes:
        V: Lyapunov function value.
        V_dot: Its backward-difference rate.
        r_v: exp(-V / sigma1^2).
        r_vdot: exp(-[V_dot + alpha V]_+ / sigma2^2).
        r: w1 r_v + w2 r_vdot.
    """

    V: torch.Tensor
    V_dot: torch.Tensor
    r_v: torch.Tensor
    r_vdot: torch.Tensor
    r: torch.Tensor


# --- reward terms (free functions: (B,) for one objective, (B, n_objectives) for several) --


def lyapunov_value(
    e: torch.Tensor,
    e_dot: torch.Tensor,
    p11: torch.Tensor,
    p12: torch.Tensor,
    p22: torch.Tensor,
    segments: Sequence[tuple[int, int]] | None = None,
) -> torch.Tensor:
    """``V = sum_i p11_i e_i^2 + 2 p12_i e_i e_dot_i + p22_i e_dot_i^2`` (block-diagonal P).

    Args:
        e: Errors of one objective, or of several side by side. Shape: (B, n).
        e_dot: Error rates. Shape: (B, n).
        p11, p12, p22: Per-coordinate blocks of P. Shape: (n,).
        segments: ``(start, stop)`` coordinate range of each objective in ``e``; None: ``e``
            is one objective.

    Returns:
        V >= 0 (P is positive definite). Shape: (B,), or (B, len(segments)).
    """
    W = p11 * e * e + 2.0 * p12 * e * e_dot + p22 * e_dot * e_dot
    if segments is None:
        return W.sum(-1)
    # slices, not a 0/1 matrix product: an inf in one objective must not turn the others NaN
    return torch.stack([W[..., a:b].sum(-1) for a, b in segments], dim=-1)


def lyapunov_rate(
    V: torch.Tensor, V_prev: torch.Tensor, has_prev: torch.Tensor, dt: float
) -> torch.Tensor:
    """Backward difference ``(V - V_prev) / dt``, 0 where ``has_prev`` is False.

    Args:
        V: Shape: (B,) or (B, n_objectives).
        V_prev: Same shape as ``V``.
        has_prev: Bool, broadcastable to ``V``. Shape: (B,) or (B, 1).
        dt: Control step (s).

    Returns:
        Shape of ``V``.
    """
    return torch.where(has_prev, (V - V_prev) / dt, torch.zeros_like(V))


def lyapunov_rate_exact(
    e: torch.Tensor,
    e_dot: torch.Tensor,
    e_ddot: torch.Tensor,
    p11: torch.Tensor,
    p12: torch.Tensor,
    p22: torch.Tensor,
) -> torch.Tensor:
    """``dV/dt = 2 eta^T P [e_dot, e_ddot]`` given error accelerations (reference for tests and
    for analysis; the reward uses :func:`lyapunov_rate`). Shapes: (B, n) x3 -> (B,)."""
    return 2.0 * (p11 * e * e_dot + p12 * (e_dot * e_dot + e * e_ddot) + p22 * e_dot * e_ddot).sum(
        -1
    )


def reward_v(V: torch.Tensor, sigma1: float | torch.Tensor) -> torch.Tensor:
    """``r_V = exp(-V / sigma1^2)`` in (0, 1].

    Args:
        V: Shape: (B,) or (B, n_objectives).
        sigma1: A float, or one per objective. Shape: () or (n_objectives,).

    Returns:
        Shape of ``V``.
    """
    return torch.exp(-(V / sigma1**2).clamp(min=0.0, max=_EXP_CAP))


def reward_vdot(
    V_dot: torch.Tensor,
    V: torch.Tensor,
    alpha: float | torch.Tensor,
    sigma2: float | torch.Tensor,
) -> torch.Tensor:
    """``r_Vdot = exp(-[V_dot + alpha V]_+ / sigma2^2)`` in (0, 1]; 1 when V decays at >= alpha.

    Args:
        V_dot: Shape: (B,) or (B, n_objectives).
        V: Same shape as ``V_dot``.
        alpha: A float, or one per objective. Shape: () or (n_objectives,).
        sigma2: A float, or one per objective. Shape: () or (n_objectives,).

    Returns:
        Shape of ``V``.
    """
    return torch.exp(-((V_dot + alpha * V) / sigma2**2).clamp(min=0.0, max=_EXP_CAP))


def clf_reward(
    r_v: torch.Tensor, r_vdot: torch.Tensor, w1: float | torch.Tensor, w2: float | torch.Tensor
) -> torch.Tensor:
    """``r = w1 r_V + w2 r_Vdot``.

    Args:
        r_v: Shape: (B,) or (B, n_objectives).
        r_vdot: Same shape as ``r_v``.
        w1: A float, or one per objective. Shape: () or (n_objectives,).
        w2: A float, or one per objective. Shape: () or (n_objectives,).

    Returns:
        Shape of ``r_v``.
    """
    return w1 * r_v + w2 * r_vdot


# --- the three G1 objectives together (the training reward) ---------------------------


class G1CLFReward:
    """The three CLF objectives of the G1 with their P matrices (built once).

    Example:
        >>> clf = G1CLFReward(CLFConfig(), device="cpu", dtype=torch.float32)
        >>> outs = torchref.g1_outputs.g1_objective_outputs(ref, kin, qpos, qvel)
        >>> terms = clf.terms(outs, V_prev, has_prev)        # name -> CLFTerms
        >>> reward = sum(t.r for t in terms.values())        # (num_envs,)
        >>> V_prev = {k: t.V for k, t in terms.items()}      # keep for the next step
    """

    def __init__(
        self,
        cfg: CLFConfig | None = None,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        self.cfg = cfg or CLFConfig()
        self.objectives = {
            name: CLFObjective(c, device, dtype) for name, c in self.cfg.objectives().items()
        }
        # All objectives side by side, so one evaluation is a few ops on (B, 29) / (B, 3)
        # tensors instead of three separate passes (eager CPU time is per-op overhead here);
        # the same free functions as CLFObjective.terms, with one setting per objective.
        objs = list(self.objectives.values())
        cat = lambda xs: torch.cat(list(xs))  # noqa: E731
        self._p11 = cat(o.p11 for o in objs)
        self._p12 = cat(o.p12 for o in objs)
        self._p22 = cat(o.p22 for o in objs)
        bounds = np.cumsum([0] + [o.cfg.dim for o in objs])
        self._slices = list(zip(bounds[:-1].tolist(), bounds[1:].tolist()))
        t = lambda vals: torch.tensor(vals, dtype=dtype, device=device)  # noqa: E731
        self._sigma1 = t([o.sigma1_sq**0.5 for o in objs])
        self._sigma2 = t([o.sigma2_sq**0.5 for o in objs])
        self._alpha = t([o.cfg.alpha for o in objs])
        self._w1 = t([o.cfg.w1 for o in objs])
        self._w2 = t([o.cfg.w2 for o in objs])

    def terms(
        self,
        outputs: dict[str, Sequence[Output]],
        V_prev: dict[str, torch.Tensor],
        has_prev: torch.Tensor,
        *,
        check: bool = False,
    ) -> dict[str, CLFTerms]:
        """CLF terms of every objective.

        Args:
            outputs: From :func:`torchref.g1_outputs.g1_objective_outputs`.
            V_prev: Previous V per objective name. Each Shape: (B,).
            has_prev: Where ``V_prev`` is valid. Shape: (B,), bool.
            check: Validate every input (names, shapes, finite values; synchronises): a NaN
                anywhere is a :class:`~torchref.exceptions.NonFiniteError` naming it instead of
                a NaN reward, and a V or V_dot that overflows from finite but huge errors or
                ``V_prev`` a :class:`~torchref.exceptions.RangeError` naming the objective. The
                training step leaves it off (sync-free).

        Returns:
            Objective name -> :class:`CLFTerms`.
        """
        names = list(self.objectives)
        if check:
            _check_clf_inputs(names, outputs, V_prev, has_prev)
        e, e_dot = output_errors([o for n in names for o in outputs[n]])
        V = lyapunov_value(e, e_dot, self._p11, self._p12, self._p22, self._slices)  # (B, n_obj)
        Vp = torch.stack([V_prev[n] for n in names], dim=-1)
        V_dot = lyapunov_rate(V, Vp, has_prev[:, None], self.cfg.dt)
        r_v = reward_v(V, self._sigma1)
        r_vdot = reward_vdot(V_dot, V, self._alpha, self._sigma2)
        r = clf_reward(r_v, r_vdot, self._w1, self._w2)
        if check:
            _check_lyapunov_finite(names, V, V_dot, Vp, self.cfg.dt)
        return {
            n: CLFTerms(V=V[:, k], V_dot=V_dot[:, k], r_v=r_v[:, k], r_vdot=r_vdot[:, k], r=r[:, k])
            for k, n in enumerate(names)
        }


def _check_clf_inputs(names, outputs, V_prev, has_prev) -> None:
    missing = [n for n in names if n not in outputs or n not in V_prev]
    if missing:
        raise ShapeError(f"outputs and V_prev need every objective {names}; missing {missing}")
    check_tensor("has_prev", has_prev, (None,), dtype=torch.bool)
    B = has_prev.shape[0]
    for n in names:
        check_finite(f"V_prev[{n!r}]", check_tensor(f"V_prev[{n!r}]", V_prev[n], (B,)))
        for i, o in enumerate(outputs[n]):
            for field_name, x in vars(o).items():
                check_finite(f"outputs[{n!r}][{i}].{field_name}", x)


def _check_lyapunov_finite(names, V, V_dot, V_prev, dt: float) -> None:
    """RangeError naming the objective whose V (its errors) or V_dot (its V_prev) overflowed.

    With V and V_dot finite the rewards are finite too (their exponents are clamped).
    """
    for k, n in enumerate(names):
        if not bool(torch.isfinite(V[:, k]).all()):
            raise RangeError(
                f"V of objective {n!r} overflows {V.dtype}: the errors of outputs[{n!r}] are "
                "too large"
            )
        if not bool(torch.isfinite(V_dot[:, k]).all()):
            b = int((~torch.isfinite(V_dot[:, k])).nonzero()[0, 0])
            raise RangeError(
                f"V_dot of objective {n!r} overflows {V.dtype}: V_prev[{n!r}] "
                f"{float(V_prev[b, k]):.3g} is too far from V {float(V[b, k]):.3g} for dt {dt}"
            )
