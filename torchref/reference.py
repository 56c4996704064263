"""The flat-ground LIP reference of paper Sec. III-A, batched over environments.

From an SE(2) velocity command ``[v_x, v_y, omega_z]`` (stance/body frame) and a
:class:`~torchref.gait.GaitState`, :func:`flat_reference` produces every tracked signal at the
current phase: desired footstep, CoM trajectory, pelvis yaw, Bezier swing foot, swing lift,
CoM height and arm sinusoids. All outputs are in the world frame unless suffixed ``_b``
(stance frame), differentiable with respect to the command and the gait parameters.

Conventions and choices (paper text in quotes):

* Heights are relative to the stance sole: on flat ground the swing target has the stance
  foot's z ("flat reference"); the terrain-consistency module replaces that assumption.
* Turning: each stance frame is yawed by ``omega_z T`` from the last. The CoM orbit is the
  period-two fixed point of the LIP with that rotation applied at impact
  (:meth:`~torchref.lip.LIP.turning_orbit`), which equals the paper's decoupled orbits when
  ``omega_z = 0`` and keeps the CoM position and velocity continuous in the world when not.
* CoM height ``z_d(t) = z0 + z_a |v_x| / vbar_x (sin(2 pi t / T + pi) - 1)``: the paper's
  sinusoid with ``|v_x|`` so walking backwards also lowers (never raises) the CoM; the arm
  sinusoids keep the signed ``v_x`` so the arm swing reverses with the gait.
* Commands outside ``[cmd_min, cmd_max]`` are clipped (gradient zero beyond the limits).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import torch

from torchref.angles import rotate_xy, wrap_to_pi
from torchref.exceptions import ConfigError, DeviceError, DTypeError, RangeError
from torchref.gait import GaitState
from torchref.lip import LIP
from torchref.swing import blend_and_lift
from torchref.validation import check_finite, check_tensor

T_RANGE_S = (0.05, 5.0)
"""Step periods ``ReferenceConfig.T`` accepts (s): humanoid steps take 0.2-1 s; outside this
range the LIP orbit's cosh/sinh over- or underflow long before a robot could follow it."""

MAX_GAIT_SIZE = 100.0
"""Largest step width, swing height, amplitude (m, rad), ``vx_max`` and ``|command limit|``
(m/s, rad/s) a :class:`ReferenceConfig` accepts: a humanoid needs ~1; beyond, the rates of the
reference (a 1e308 rad/s turn limit times the Bezier rate) overflow."""
MAX_POSITION_M = 1e6
"""Largest ``|coordinate|`` of a foot position the checked reference accepts (m): float32
resolves 6 cm there, and differences of larger positions overflow (NaN swing feet)."""
MAX_YAW_RAD = 1e6
"""Largest ``|yaw|`` the checked reference accepts (rad): beyond it a float32 angle has no
meaningful direction, and differences of larger yaws overflow (NaN swing yaw)."""

Param = float | torch.Tensor


@dataclass
class ReferenceConfig:
    """Gait parameters. Floats, or tensors broadcastable to (B,) (e.g. to differentiate)."""

    z0: Param = 0.75
    """Nominal CoM (pelvis) height above the stance sole in metres (LIP height)."""
    T: float = 0.4
    """Step period in seconds (fixed, as in the paper)."""
    g: float = 9.81
    """Gravity in m/s^2."""
    step_width: Param = 0.24
    """Nominal lateral step width w in metres (G1 feet are 0.237 m apart standing)."""
    swing_height: Param = 0.10
    """Swing apex zbar_sw above the line joining lift-off and touchdown, in metres."""
    com_amplitude: Param = 0.02
    """CoM height amplitude z_a at the maximum forward speed, in metres."""
    arm_amplitude: Param = 0.3
    """Shoulder-pitch amplitude theta_a at the maximum forward speed, in radians."""
    vx_max: float = 1.0
    """Maximum forward speed vbar_x in m/s, at which the CoM and arm amplitudes apply."""
    arm_phase: tuple[float, float] = (0.0, math.pi)
    """Phase offsets theta_0 (left, right) of the arm sinusoids: opposite arms swing in
    opposite phase."""
    cmd_min: tuple[float, float, float] = (-0.5, -0.4, -1.0)
    """Lower command limits [v_x, v_y, omega_z] (m/s, m/s, rad/s); smaller values are clipped."""
    cmd_max: tuple[float, float, float] = (1.0, 0.4, 1.0)
    """Upper command limits [v_x, v_y, omega_z]; larger values are clipped."""

    def __post_init__(self) -> None:
        for name in ("z0", "step_width", "swing_height", "com_amplitude", "arm_amplitude"):
            value = getattr(self, name)
            # float64 for Python numbers: as_tensor would round 1e308 to a float32 inf
            t = torch.as_tensor(value, dtype=None if torch.is_tensor(value) else torch.float64)
            if not (bool(torch.all(t >= 0)) and bool(torch.all(torch.isfinite(t)))):
                raise ConfigError(f"{name} must be finite and >= 0, got {value}")
            if name != "z0" and not bool(torch.all(t <= MAX_GAIT_SIZE)):
                raise ConfigError(f"{name} must be <= {MAX_GAIT_SIZE}, got {value}")
        if not bool(torch.all(torch.as_tensor(self.z0) > 0)):
            raise ConfigError(f"z0 must be > 0, got {self.z0}")
        if not all(math.isfinite(v) and v > 0 for v in (self.T, self.g, self.vx_max)):
            raise ConfigError(
                f"T, g and vx_max must be finite and > 0, got {self.T}, {self.g}, {self.vx_max}"
            )
        if not T_RANGE_S[0] <= self.T <= T_RANGE_S[1]:
            raise ConfigError(f"step period T must lie in {T_RANGE_S} s, got {self.T}")
        if not 1e-3 <= self.vx_max <= MAX_GAIT_SIZE:
            raise ConfigError(f"vx_max must lie in [0.001, {MAX_GAIT_SIZE}] m/s, got {self.vx_max}")
        if len(self.arm_phase) != 2 or not all(math.isfinite(v) for v in self.arm_phase):
            raise ConfigError(f"arm_phase needs 2 finite values, got {self.arm_phase}")
        limits = (*self.cmd_min, *self.cmd_max)
        if len(limits) != 6 or not all(math.isfinite(v) for v in limits):
            raise ConfigError(f"cmd_min and cmd_max need 3 finite values each, got {limits}")
        if any(abs(v) > MAX_GAIT_SIZE for v in limits):
            raise ConfigError(
                f"cmd_min and cmd_max must lie within +-{MAX_GAIT_SIZE} (m/s, rad/s), got {limits}"
            )
        if any(lo > hi for lo, hi in zip(self.cmd_min, self.cmd_max)):
            raise ConfigError(f"cmd_min {self.cmd_min} exceeds cmd_max {self.cmd_max}")

    def command_limits(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(cmd_min, cmd_max)`` as (3,) tensors in ``like``'s dtype and device (cached, so the
        hot path makes no host-to-device copies)."""
        key = (like.dtype, like.device)
        cache = self.__dict__.setdefault("_tensor_cache", {})
        if key not in cache:
            cache[key] = tuple(
                torch.tensor(v, dtype=like.dtype, device=like.device)
                for v in (self.cmd_min, self.cmd_max)
            )
        return cache[key]

    def sinusoid_phases(self, like: torch.Tensor) -> torch.Tensor:
        """Phase offsets ``[pi, theta_0^l, theta_0^r]`` of the CoM-height and arm sinusoids as a
        (3,) tensor in ``like``'s dtype and device (cached)."""
        key = ("phases", like.dtype, like.device)
        cache = self.__dict__.setdefault("_tensor_cache", {})
        if key not in cache:
            cache[key] = torch.tensor(
                [math.pi, *self.arm_phase], dtype=like.dtype, device=like.device
            )
        return cache[key]

    @cached_property
    def lip(self) -> LIP:
        """The LIP of this configuration (built and validated once)."""
        return LIP(z0=self.z0, T=self.T, g=self.g)


@dataclass(frozen=True)
class Reference:
    """Reference of B environments at the current phase (world frame unless ``_b``)."""

    com_pos_w: torch.Tensor
    """CoM (pelvis) position; z = stance z + com_height. Shape: (B, 3)."""
    com_vel_w: torch.Tensor
    """CoM velocity. Shape: (B, 3)."""
    pelvis_yaw_w: torch.Tensor
    """Pelvis yaw psi = stance yaw + omega (t - T/2); roll and pitch are zero. Shape: (B,)."""
    pelvis_yaw_rate: torch.Tensor
    """Pelvis yaw rate. Shape: (B,)."""
    swing_pos_w: torch.Tensor
    """Swing sole position. Shape: (B, 3)."""
    swing_vel_w: torch.Tensor
    """Swing sole velocity. Shape: (B, 3)."""
    swing_rpy_w: torch.Tensor
    """Swing foot roll, pitch, yaw. Shape: (B, 3)."""
    swing_rpy_rate: torch.Tensor
    """Rates of swing roll, pitch, yaw. Shape: (B, 3)."""
    step_target_pos_w: torch.Tensor
    """Desired footstep u^d in the world (z: stance z on flat ground). Shape: (B, 3)."""
    step_target_yaw_w: torch.Tensor
    """Desired touchdown yaw: stance yaw + omega T. Shape: (B,)."""
    step_target_b: torch.Tensor
    """Desired footstep u^d = [u_x, u_y] in the stance frame. Shape: (B, 2)."""
    other_step_b: torch.Tensor
    """The other foot's flat footstep at the same command, in its own stance frame: the step
    that led to this stance when the command is held. Shape: (B, 2)."""
    stance_pos_w: torch.Tensor
    """Stance sole position. Shape: (B, 3)."""
    stance_yaw_w: torch.Tensor
    """Stance foot yaw. Shape: (B,)."""
    swing_start_pos_w: torch.Tensor
    """Swing sole position at lift-off. Shape: (B, 3)."""
    swing_start_yaw_w: torch.Tensor
    """Swing yaw at lift-off. Shape: (B,)."""
    com_height: torch.Tensor
    """The paper's z^d(t): CoM height above the stance sole. Shape: (B,)."""
    com_height_rate: torch.Tensor
    """Rate of com_height. Shape: (B,)."""
    swing_lift: torch.Tensor
    """The paper's z_sw(t): swing lift above the lift-off/touchdown line. Shape: (B,)."""
    swing_lift_rate: torch.Tensor
    """Rate of swing_lift. Shape: (B,)."""
    arm_pitch: torch.Tensor
    """Shoulder-pitch references [left, right] in radians. Shape: (B, 2)."""
    arm_pitch_rate: torch.Tensor
    """Shoulder-pitch rates. Shape: (B, 2)."""
    phase_time: torch.Tensor
    """Time since the stance switch, in [0, T). Shape: (B,)."""
    bezier: torch.Tensor
    """The blend b(t). Shape: (B,)."""
    bezier_rate: torch.Tensor
    """b'(t). Shape: (B,)."""
    stance_left: torch.Tensor
    """True where the left foot is the stance foot. Shape: (B,), bool."""
    command: torch.Tensor
    """The command after clipping [v_x, v_y, omega_z]. Shape: (B, 3)."""


def clip_command(cmd: torch.Tensor, cfg: ReferenceConfig) -> torch.Tensor:
    """Clip an SE(2) command (B, 3) to ``[cfg.cmd_min, cfg.cmd_max]`` per component."""
    lo, hi = cfg.command_limits(cmd)
    return torch.clamp(cmd, lo, hi)


def flat_reference(
    cmd: torch.Tensor, gait: GaitState, cfg: ReferenceConfig, *, check: bool = False
) -> Reference:
    """The paper's flat-ground reference for every env at its current phase.

    Args:
        cmd: SE(2) velocity commands [v_x, v_y, omega_z] in the stance frame (m/s, rad/s);
            clipped to the configured limits. Shape: (B, 3).
        gait: Gait state of the same batch, device and dtype.
        cfg: Gait parameters.
        check: Validate shapes, devices and finiteness first (synchronises with the device;
            leave False in a training loop once the inputs are known to be good).

    Returns:
        The :class:`Reference` at ``gait.phase_time``.
    """
    if check:
        check_reference_inputs(cmd, gait, cfg)
    cmd = clip_command(cmd, cfg)
    T = cfg.T
    vx, vy, wz = cmd.unbind(-1)
    t, yaw_st = gait.phase_time, gait.stance_yaw_w

    # Footsteps (paper: u_x = v_x T, u_y = v_y T +/- w) and the orbit they induce.
    ux, uy = vx * T, vy * T
    u1 = torch.stack([ux, uy + cfg.step_width], dim=-1)
    u2 = torch.stack([ux, uy - cfg.step_width], dim=-1)
    x1, x2 = cfg.lip.turning_orbit(u1, u2, wz * T)
    first = ~gait.stance_left[:, None]  # right stance: the step u1 (left foot swings left)
    x0 = torch.where(first, x1, x2)
    step_b = torch.where(first, u1, u2)
    other_b = torch.where(first, u2, u1)

    p, v = cfg.lip.flow_pv(x0[:, :2], x0[:, 2:], t[:, None])
    com_h, com_h_rate, arm, arm_rate = _sinusoids(t, vx, cfg)
    st_xy, st_z = gait.stance_pos_w[:, :2], gait.stance_pos_w[:, 2]
    com_pos = torch.cat([st_xy + rotate_xy(yaw_st, p), (st_z + com_h)[:, None]], dim=-1)
    com_vel = torch.cat([rotate_xy(yaw_st, v), com_h_rate[:, None]], dim=-1)

    target_pos = torch.cat([st_xy + rotate_xy(yaw_st, step_b), st_z[:, None]], dim=-1)
    target_yaw = yaw_st + wz * T
    swing = _swing(gait, target_pos, wz * T, t, cfg)
    return Reference(
        com_pos_w=com_pos,
        com_vel_w=com_vel,
        pelvis_yaw_w=yaw_st + wz * (t - 0.5 * T),
        pelvis_yaw_rate=wz,
        step_target_pos_w=target_pos,
        step_target_yaw_w=target_yaw,
        step_target_b=step_b,
        other_step_b=other_b,
        stance_pos_w=gait.stance_pos_w,
        stance_yaw_w=yaw_st,
        swing_start_pos_w=gait.swing_start_pos_w,
        swing_start_yaw_w=gait.swing_start_yaw_w,
        com_height=com_h,
        com_height_rate=com_h_rate,
        arm_pitch=arm,
        arm_pitch_rate=arm_rate,
        phase_time=t,
        stance_left=gait.stance_left,
        command=cmd,
        **swing,
    )


def _sinusoids(t: torch.Tensor, vx: torch.Tensor, cfg: ReferenceConfig):
    """CoM height z^d(t) and the arm sinusoids with their rates, from one sin and one cos of
    the three phases (2 pi t / T + pi, + theta_0^l, + theta_0^r)."""
    w = 2.0 * math.pi / cfg.T
    arg = cfg.sinusoid_phases(t) + w * t[:, None]
    sin, cos = torch.sin(arg), torch.cos(arg)
    ratio = vx / cfg.vx_max
    amp_z = cfg.com_amplitude * ratio.abs()
    amp_a = (cfg.arm_amplitude * ratio)[:, None]
    com_h = cfg.z0 + amp_z * (sin[:, 0] - 1.0)
    com_rate = amp_z * w * cos[:, 0]
    return com_h, com_rate, amp_a * sin[:, 1:], amp_a * w * cos[:, 1:]


def _swing(gait: GaitState, target_pos: torch.Tensor, target_yaw_rel, t, cfg) -> dict:
    """Paper Eq. (9) for x, y (and z between lift-off and touchdown) plus the swing lift and
    the yaw blend psi_sw = omega T b + (1 - b) psi_sw0, relative to the stance yaw."""
    b, b_dot, lift, lift_rate = blend_and_lift(t, cfg.T, cfg.swing_height)
    start = gait.swing_start_pos_w
    delta = target_pos - start
    pos = torch.addcmul(start, b[:, None], delta)
    vel = b_dot[:, None] * delta
    pos[:, 2] += lift
    vel[:, 2] += lift_rate
    yaw0 = wrap_to_pi(gait.swing_start_yaw_w - gait.stance_yaw_w)
    yaw = gait.stance_yaw_w + yaw0 + b * (target_yaw_rel - yaw0)
    yaw_rate = b_dot * (target_yaw_rel - yaw0)
    zero = torch.zeros_like(yaw)
    return {
        "swing_pos_w": pos,
        "swing_vel_w": vel,
        "swing_rpy_w": torch.stack([zero, zero, yaw], dim=-1),
        "swing_rpy_rate": torch.stack([zero, zero, yaw_rate], dim=-1),
        "swing_lift": lift,
        "swing_lift_rate": lift_rate,
        "bezier": b,
        "bezier_rate": b_dot,
    }


def check_reference_inputs(
    cmd: torch.Tensor, gait: GaitState, cfg: ReferenceConfig | None = None
) -> None:
    """Validate a command and gait state for :func:`flat_reference` (synchronises).

    Every tensor of the gait state is checked (shape, dtype, finite, foot positions within
    :data:`MAX_POSITION_M` and yaws within :data:`MAX_YAW_RAD`); with ``cfg`` the phase time
    must also lie in ``[0, T]``.
    """
    check_tensor("gait.phase_time", gait.phase_time, (None,))  # first: B and dtype come from it
    B = gait.num_envs
    others = (cmd, gait.stance_pos_w, gait.stance_yaw_w, gait.swing_start_pos_w,
              gait.swing_start_yaw_w)  # fmt: skip
    dtypes = {getattr(x, "dtype", None) for x in others}
    common = dtypes.pop() if len(dtypes) == 1 else None
    if isinstance(common, torch.dtype) and common.is_floating_point and common != gait.dtype:
        # phase_time sets the gait's dtype, but here it is the one tensor that differs
        raise DTypeError(
            f"gait.phase_time has dtype {gait.dtype} but cmd and the other gait tensors have "
            f"{common}"
        )
    check_tensor("gait.stance_left", gait.stance_left, (B,), dtype=torch.bool)
    check_tensor("cmd", cmd, (B, 3), dtype=gait.dtype)
    if cmd.device != gait.device:
        raise DeviceError(f"cmd is on {cmd.device} but the gait state is on {gait.device}")
    check_tensor("gait.stance_pos_w", gait.stance_pos_w, (B, 3), dtype=gait.dtype)
    check_tensor("gait.swing_start_pos_w", gait.swing_start_pos_w, (B, 3), dtype=gait.dtype)
    check_tensor("gait.stance_yaw_w", gait.stance_yaw_w, (B,), dtype=gait.dtype)
    check_finite("cmd", cmd)
    check_finite("gait.phase_time", gait.phase_time)
    check_finite("gait.stance_pos_w", gait.stance_pos_w)
    check_finite("gait.swing_start_pos_w", gait.swing_start_pos_w)
    check_tensor("gait.swing_start_yaw_w", gait.swing_start_yaw_w, (B,), dtype=gait.dtype)
    check_finite("gait.stance_yaw_w", gait.stance_yaw_w)
    check_finite("gait.swing_start_yaw_w", gait.swing_start_yaw_w)
    for name, x, limit, unit in (
        ("gait.stance_pos_w", gait.stance_pos_w, MAX_POSITION_M, "m"),
        ("gait.swing_start_pos_w", gait.swing_start_pos_w, MAX_POSITION_M, "m"),
        ("gait.stance_yaw_w", gait.stance_yaw_w, MAX_YAW_RAD, "rad"),
        ("gait.swing_start_yaw_w", gait.swing_start_yaw_w, MAX_YAW_RAD, "rad"),
    ):
        if x.numel() and float(x.abs().max()) > limit:
            raise RangeError(
                f"{name} must lie within +-{limit:g} {unit}, got {float(x.abs().max()):.3g}"
            )
    if cfg is not None and B > 0:
        t = gait.phase_time
        if bool((t < 0).any()) or bool((t > cfg.T * (1.0 + 1e-6)).any()):
            raise RangeError(
                f"gait.phase_time must lie in [0, T = {cfg.T}], got [{float(t.min()):.4g}, "
                f"{float(t.max()):.4g}]"
            )
