"""Terrain-consistent references: the paper's three modifications of the flat LIP reference.

Paper Sec. III-B ("Adjustment for Terrain Consistency"), on top of
:func:`torchref.reference.flat_reference`:

(a) footstep projection ``u*_d = G^-1(proj(G(u_d, x_st)), x_st)``: the flat target (already
    ``G(u_d, x_st)`` in the world) is projected onto the nearest foothold polygon; the projected
    point carries the foothold's height and the terrain roll and pitch there;
(b) the swing x, y, yaw, roll, pitch connect the lift-off pose to the projected pose with the same
    Bezier blend ``b(t)``; the swing z is ``z_sw(t)`` plus the upper convex hull of the terrain
    heights scanned along the swing x-y path, evaluated at the current path parameter ``b(t)``
    (its rate by the chain rule, ``z_sw' + H'(b) b'``);
(c) the CoM z is ``z^d(t)`` plus the height of the line joining the stance foot to the projected
    step, as a function of phase: ``z_st + (t / T) (z*_target - z_st)`` (``com_line="phase"``).

The paper's line (c) raises the CoM by the whole riser *before* the swing foot lands on it:
at the end of a step up a 0.15 m riser the pelvis would be 0.15 m above its nominal height over
a stance foot that is still on the lower tread, beyond the G1's leg reach. The default
``com_line="reachable"`` writes the line through its end points instead: a step that starts on
the stance sole at ``z_st`` after lifting off at ``z_lo`` starts at ``g(z_lo, z_st)`` and ends at
``g(z_st, z*_target)``, linear in the phase between, with ``g(a, b) = min(b, a + m)``,
``m = max_com_rise_m``: at a support change the line may rise at most ``m`` above the foot that
was in stance. Where each step rises less than ``m`` (flat ground, slopes, descents) it is the
paper's line exactly; up a riser higher than ``m`` it lifts the body while the leading foot
stands on the upper tread, as people climb stairs. Each step ends where the next one starts
(both are ``g`` of the same two heights), so the line is continuous at every stance switch, and
it never rises more than ``m`` above the stance sole plus the nominal height.

The paper's modifications treat the foot as its sole point. A foot has length: a sole placed
0.05 m past a stair edge leaves the heel over the edge, and a swing path that clears the edge
with its sole point drives the toe, 0.13 m ahead of it on the G1, into the riser. With
``foot_toe_m`` and ``foot_heel_m`` set (:func:`foot_consistency`, the G1's foot), (a) projects
the foot's *centre* onto polygons shrunk by ``foothold_margin_m`` (the bevel margin plus half
the foot's length; the margin the foothold polygons are built with) and keeps the sole at its
offset from it, and (b) lifts the swing over the hull of the toe's and the heel's paths as well
as the sole's. With both lengths 0 (the default) it is the paper's sole-point reference.

A foot that nearly fills a tread leaves the foot centre a window of a few centimetres per tread,
and the nearest-foothold rule of (a) then steps in place on stairs at slow commands: the flat
step ``v T`` ahead of the stance foot (0.12 m at 0.3 m/s) rounds to the stance foot's own tread,
the swing foot lands where it lifted off, and the next step starts from the same place. With
``step_progress_m`` set, a footstep that the projection moved back to within 5 cm of its
lift-off point although the flat step moves it by more than 2 cm is projected from that much
further along the flat step instead: a slow command climbs step-to (one foot to the next tread,
the other joins it), a faster one step-over-step, and open ground (no projection) is unchanged.

The same rounding sends a faster command's swing foot two treads (0.6 m) in one step, and the
CoM's x, y (the flat LIP orbit of the command's step, re-anchored on each stance foot) then
jump by 0.1-0.17 m at every stance switch of a flight, since the footsteps are not the ones the
orbit was built for. Two options fix both, each off by default (the paper): with
``max_projected_travel_m`` a moved footstep travels at most that far from its lift-off (0.35 m:
one tread, step-to climbing at every speed), and with ``com_follows_footsteps`` the orbit is
shifted over each step by half the projection's displacement of the last and of this footstep
(:func:`footstep_com_shift`), so the CoM reference of a tracked flight is continuous.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch

from torchref.angles import rotate_xy
from torchref.exceptions import ConfigError
from torchref.gait import GaitState
from torchref.reference import Reference, ReferenceConfig, flat_reference
from torchref.robots import g1
from torchref.swing import blend_and_lift
from torchref.terrain.hull import segment_hull_at
from torchref.terrain.index import FootholdIndex, Projection, terrain_roll_pitch


@dataclass(frozen=True)
class ConsistencyConfig:
    """Switches and sizes of the terrain-consistency modification."""

    modify: bool = True
    """True: the paper's terrain-consistent reference. False: unMod-Ref (flat reference)."""
    max_swing_length_m: float = 1.0
    """Longest swing path whose terrain scan is exact (sets the padded sample count, 72 at
    5 cm cells); longer paths drop the crossings beyond it."""
    com_line: str = "reachable"
    """CoM height line (c): ``"phase"`` (the paper's text: stance foot to projected step) or
    ``"reachable"`` (the paper's line with its rise at a support change capped by
    ``max_com_rise_m``; module docstring)."""
    max_com_rise_m: float = 0.05
    """With ``"reachable"``: the most the line rises above the stance sole plus the nominal
    height (m)."""
    hull_iters: int = 3
    """Newton steps of the hull evaluation (3 converge for 99.9 % of curriculum queries, 5 on
    random point clouds; the returned value is an upper bound of the hull whatever the count,
    so fewer steps can only lift the swing foot)."""
    foot_toe_m: float = 0.0
    """Reach of the foot ahead of the sole point along the foot's x axis (m); 0 with
    ``foot_heel_m`` 0: the sole point alone (the paper)."""
    foot_heel_m: float = 0.0
    """Reach of the foot behind the sole point (m)."""
    foothold_margin_m: float = 0.05
    """Inward shrink of the foothold polygons (m), given to the terrain generator
    (``TerrainConfig.edge_margin_m``) wherever footholds are built for this reference: at least
    the heightfield's bevel cell, plus half the foot's length where the foot has one."""
    step_progress_m: float = 0.0
    """Look-ahead (m) of the footstep choice: where the nearest foothold would put the swing foot
    back where it lifted off although the flat step moves it, the footstep is projected from
    this much further along the flat step (0: the nearest foothold, the paper)."""
    swing_rise_gain: float = 0.0
    """Extra swing apex per metre of the step's rise (the projected tread above the lift-off
    sole), on the same lift profile: ``(zbar_sw + k max(0, z*_target - z_lo)) b(...)``. A foot
    that lags its path by a few centimetres still clears a riser's edge when the apex over the
    edge grows with the riser; descents and level steps keep the paper's apex (0: the paper)."""
    max_projected_travel_m: float = 0.0
    """Longest swing travel (lift-off to touchdown, m) of a footstep the projection moved: a
    longer one is projected from this far along the flat step instead, if that travels less.
    On 0.3 m treads the nearest foothold of a 0.18-0.24 m flat step is two treads from the
    lift-off (0.6 m in one 0.4 s swing); 0.35 makes it one tread, step-to. Open ground, where
    the projection moves nothing, is unchanged (0: no cap, the paper)."""
    com_follows_footsteps: bool = False
    """Shift the CoM's x, y (the flat LIP orbit) linearly over the step by half the projection's
    displacement of the last footstep at lift-off and of this one at touchdown
    (:func:`footstep_com_shift`), so the CoM reference is continuous at every stance switch on
    a perfectly tracked flight. The paper keeps the flat orbit, which jumps by 0.1-0.17 m at each
    switch of a walked 0.10 m flight (docs/terrain.md). False: the paper."""

    def __post_init__(self) -> None:
        if not self.max_swing_length_m > 0 or self.hull_iters < 1:
            raise ConfigError("max_swing_length_m must be > 0 and hull_iters >= 1")
        if not self.step_progress_m >= 0:
            raise ConfigError(f"step_progress_m must be >= 0, got {self.step_progress_m}")
        if not self.swing_rise_gain >= 0:
            raise ConfigError(f"swing_rise_gain must be >= 0, got {self.swing_rise_gain}")
        if not self.max_projected_travel_m >= 0:
            raise ConfigError(
                f"max_projected_travel_m must be >= 0, got {self.max_projected_travel_m}"
            )
        if not (self.foot_toe_m >= 0 and self.foot_heel_m >= 0 and self.foothold_margin_m > 0):
            raise ConfigError(
                "foot_toe_m and foot_heel_m must be >= 0 and foothold_margin_m > 0, got "
                f"{self.foot_toe_m}, {self.foot_heel_m}, {self.foothold_margin_m}"
            )
        if not self.max_com_rise_m >= 0:
            raise ConfigError(f"max_com_rise_m must be >= 0, got {self.max_com_rise_m}")
        if self.com_line not in ("phase", "reachable"):
            raise ConfigError(f"com_line must be 'phase' or 'reachable', got {self.com_line!r}")

    @property
    def foot_centre_m(self) -> float:
        """Offset of the foot's centre ahead of the sole point (m)."""
        return 0.5 * (self.foot_toe_m - self.foot_heel_m)


@dataclass(frozen=True)
class ConsistencyInfo:
    """Diagnostics of one consistent-reference evaluation.

    Attributes:
        projection: The footstep projection (validity flags, polygon id, distance).
        hull_height: Hull of the terrain along the swing path at b(t). Shape: (B,).
        hull_slope: dH/db at b(t). Shape: (B,).
        hull_residual: Upper bound of the hull over-estimate (0 when converged). Shape: (B,).
    """

    projection: Projection
    hull_height: torch.Tensor
    hull_slope: torch.Tensor
    hull_residual: torch.Tensor


def make_consistent(
    ref: Reference,
    index: FootholdIndex,
    T: float,
    ccfg: ConsistencyConfig | None = None,
) -> tuple[Reference, ConsistencyInfo | None]:
    """Applies modifications (a)-(c) to a flat reference (returns it unchanged if not modify).

    Args:
        ref: The flat reference (from :func:`~torchref.reference.flat_reference`).
        index: Foothold index of the terrain (holds the heightfield too), on ref's device.
        T: Step period in seconds.
        ccfg: Consistency configuration.

    Returns:
        ``(reference, info)``; ``info`` is None for unMod-Ref.
    """
    ccfg = ccfg or ConsistencyConfig()
    if not ccfg.modify:
        return ref, None
    hf = index.heightfield
    st_xy, st_z = ref.stance_pos_w[:, :2], ref.stance_pos_w[:, 2]
    yaw_st = ref.stance_yaw_w

    # (a) Project the world footstep G(u_d, x_st) (its foot centre) and map it back to the
    # stance frame.
    proj, target = _choose_foothold(
        index, ref.step_target_pos_w[:, :2], ref.step_target_yaw_w, ref.swing_start_pos_w, ccfg
    )
    step_b = rotate_xy(-yaw_st, target[:, :2] - st_xy)

    # (b) Swing: same Bezier to the projected pose; z lifted over the terrain's upper hull.
    b, b_dot = ref.bezier, ref.bezier_rate
    start = ref.swing_start_pos_w
    delta = target - start
    n0 = hf.normal_at(start[:, :2])
    roll0, pitch0 = terrain_roll_pitch(n0, ref.swing_start_yaw_w)
    d_roll, d_pitch = proj.roll - roll0, proj.pitch - pitch0
    H, dH, resid = _foot_hull_at(
        hf, start, target, ref.swing_start_yaw_w, ref.step_target_yaw_w, b, ccfg
    )
    xy = start[:, :2] + b[:, None] * delta[:, :2]
    lift, lift_rate = _rise_lift(ref, delta[:, 2], T, ccfg.swing_rise_gain)
    z = lift + H
    vxy = b_dot[:, None] * delta[:, :2]
    vz = lift_rate + dH * b_dot
    yaw, yaw_rate = ref.swing_rpy_w[:, 2], ref.swing_rpy_rate[:, 2]
    rpy = torch.stack([roll0 + b * d_roll, pitch0 + b * d_pitch, yaw], dim=-1)
    rpy_rate = torch.stack([b_dot * d_roll, b_dot * d_pitch, yaw_rate], dim=-1)

    # (c) CoM z: z^d(t) above the line from the stance foot to the projected step.
    line, line_rate = com_line(st_z, target[:, 2], start[:, 2], ref.phase_time / T, T, ccfg)
    com_xy, com_vxy = ref.com_pos_w[:, :2], ref.com_vel_w[:, :2]
    if ccfg.com_follows_footsteps:
        shift, shift_rate = footstep_com_shift(ref, target, T)
        com_xy, com_vxy = com_xy + shift, com_vxy + shift_rate
    com_pos = torch.cat([com_xy, (line + ref.com_height)[:, None]], dim=-1)
    com_vel = torch.cat([com_vxy, (ref.com_height_rate + line_rate)[:, None]], dim=-1)

    out = dataclasses.replace(
        ref,
        step_target_pos_w=target,
        step_target_b=step_b,
        swing_pos_w=torch.cat([xy, z[:, None]], dim=-1),
        swing_vel_w=torch.cat([vxy, vz[:, None]], dim=-1),
        swing_rpy_w=rpy,
        swing_rpy_rate=rpy_rate,
        com_pos_w=com_pos,
        com_vel_w=com_vel,
    )
    return out, ConsistencyInfo(proj, H, dH, resid)


def _rise_lift(
    ref: Reference, rise: torch.Tensor, T: float, gain: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """The swing lift with its apex grown by ``gain`` per metre of rise (config docstring).

    Args:
        ref: The flat reference (its lift and phase time). rise: Touchdown minus lift-off
            height of the swing sole (m). Shape: (B,). T: Step period (s). gain: The gain.

    Returns:
        ``(lift, lift_rate)``, each of shape (B,); the flat reference's when ``gain`` is 0.
    """
    if gain == 0.0:
        return ref.swing_lift, ref.swing_lift_rate
    # The target's height is piecewise constant within a step, so the rate is the profile's.
    _, _, unit, unit_rate = blend_and_lift(ref.phase_time, T, 1.0)
    extra = gain * rise.clamp(min=0.0)
    return ref.swing_lift + extra * unit, ref.swing_lift_rate + extra * unit_rate


def footstep_com_shift(
    ref: Reference, target_w: torch.Tensor, T: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """The CoM shift of ``com_follows_footsteps`` and its rate.

    The flat orbit of a step starts where the last step's orbit ended if that step landed on
    its flat target; a footstep moved by ``d`` (world) leaves the next orbit ``d`` further on.
    The shift ``(1 - s) e0 + s e1``, ``s = t / T``, with ``e1 = (u*_w - u_w) / 2`` (this step's
    projected minus flat target) and ``e0 = -(p_st - u_prev_w) / 2`` (the stance sole minus the
    last step's flat target: the lift-off sole plus the flat step of the other foot in the
    lift-off foot's frame) makes the world CoM at the end of one step equal the start of the
    next wherever each foot lands on its projected target. Zero on a perfectly tracked walk on
    open ground; a landing that misses its footstep by ``m`` moves the next orbit by ``m / 2``.

    Args:
        ref: The flat reference (its flat footsteps, stance, lift-off, phase).
        target_w: The projected footstep (sole). Shape: (B, 3).
        T: Step period (s).

    Returns:
        ``(shift (B, 2), shift rate (B, 2))`` in the world frame.
    """
    prev_flat_w = ref.swing_start_pos_w[:, :2] + rotate_xy(ref.swing_start_yaw_w, ref.other_step_b)
    e0 = -0.5 * (ref.stance_pos_w[:, :2] - prev_flat_w)
    e1 = 0.5 * (target_w[:, :2] - ref.step_target_pos_w[:, :2])
    s = (ref.phase_time / T)[:, None]
    return e0 + s * (e1 - e0), (e1 - e0) / T


def _forward(yaw: torch.Tensor, length: float) -> torch.Tensor:
    """``length`` along the heading ``yaw`` in the world xy plane. Shape: (B,) -> (B, 2)."""
    return length * torch.stack([yaw.cos(), yaw.sin()], dim=-1)


def _project_foot(
    index: FootholdIndex, sole_xy: torch.Tensor, yaw: torch.Tensor, ccfg: ConsistencyConfig
) -> tuple[Projection, torch.Tensor]:
    """Projection (a) of the foot centre, and the sole pose on the chosen foothold plane.

    Args:
        index: The foothold index. sole_xy: Flat footstep (sole point). Shape: (B, 2).
        yaw: Footstep yaw. Shape: (B,). ccfg: The foot's lengths.

    Returns:
        ``(projection of the foot centre, sole position (B, 3))``; the sole lies at its
        offset behind the projected centre, on the same plane.
    """
    c = ccfg.foot_centre_m
    if c == 0.0:
        proj = index.project(sole_xy, yaw)
        return proj, proj.pos_w
    offset = _forward(yaw, c)
    proj = index.project(sole_xy + offset, yaw)
    n = proj.normal_w
    # On the plane through the projected centre: dz = -(n_x dx + n_y dy) / n_z for dxy = -offset.
    dz = (n[:, :2] * offset).sum(-1) / n[:, 2]
    sole = torch.cat([proj.pos_w[:, :2] - offset, (proj.pos_w[:, 2] + dz)[:, None]], dim=-1)
    return proj, sole


STALL_M = 0.05
"""A projected footstep this close to the swing foot's lift-off point (m) leaves it in place."""
MIN_STEP_M = 0.02
"""A flat footstep this far from the lift-off point (m) asks the swing foot to move."""


def _choose_foothold(
    index: FootholdIndex,
    sole_xy: torch.Tensor,
    yaw: torch.Tensor,
    start_w: torch.Tensor,
    ccfg: ConsistencyConfig,
) -> tuple[Projection, torch.Tensor]:
    """The footstep (a): the nearest foothold of the flat footstep, or with ``step_progress_m``
    the one that far further along the flat step where the nearest would move the projected
    foot back to its lift-off point although the flat step moves it, and with
    ``max_projected_travel_m`` the one that far from the lift-off point along the flat step
    where the chosen one would travel further (module docstring).

    Args:
        index: The foothold index. sole_xy: Flat footstep. Shape: (B, 2). yaw: Its yaw. Shape:
            (B,). start_w: Swing sole at lift-off. Shape: (B, 3). ccfg: The settings.

    Returns:
        ``(projection, sole position (B, 3))``.
    """
    proj, sole = _project_foot(index, sole_xy, yaw, ccfg)
    progress, cap = ccfg.step_progress_m, ccfg.max_projected_travel_m
    if progress == 0.0 and cap == 0.0:
        return proj, sole
    start_xy = start_w[:, :2]
    step = sole_xy - start_xy
    length = step.norm(dim=-1)
    direction = step / length.clamp(min=MIN_STEP_M)[:, None]
    travel = (sole[:, :2] - start_xy).norm(dim=-1)
    moved = proj.distance > 1e-3  # moved by the projection: never on open ground
    stalled = moved & (travel < STALL_M) & (length > MIN_STEP_M) & (progress > 0.0)
    too_long = moved & (travel > cap) & (cap > 0.0)
    # The two cases exclude each other (a stalled footstep travels < 5 cm), so one more
    # projection serves both: from further along the flat step, or from the capped travel.
    alt_xy = torch.where(
        stalled[:, None], sole_xy + progress * direction, start_xy + cap * direction
    )
    alt = _project_foot(index, alt_xy, yaw, ccfg)
    shorter = (alt[1][:, :2] - start_xy).norm(dim=-1) < travel - 1e-3
    return _pick(stalled | (too_long & shorter), alt, (proj, sole))


def _pick(
    mask: torch.Tensor, a: tuple[Projection, torch.Tensor], b: tuple[Projection, torch.Tensor]
) -> tuple[Projection, torch.Tensor]:
    """``a`` where ``mask`` (B,) is True, else ``b``: each a (projection, sole (B, 3)) pair."""

    def where(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return torch.where(mask.view(-1, *[1] * (x.dim() - 1)), x, y)

    proj = dataclasses.replace(b[0], **{
        f.name: where(getattr(a[0], f.name), getattr(b[0], f.name))
        for f in dataclasses.fields(b[0])
    })  # fmt: skip
    return proj, where(a[1], b[1])


def _foot_hull_at(hf, start, target, start_yaw, target_yaw, b, ccfg: ConsistencyConfig):
    """Hull (b) at ``b``: of the sole's path, and with a foot length the largest of the sole's,
    the toe's and the heel's paths (each from its lift-off to its touchdown point, at the sole's
    heights), with the slope and residual of the path that attains it."""

    def hull(p0, p1):
        return segment_hull_at(
            hf, p0, p1, b, max_length_m=ccfg.max_swing_length_m, iters=ccfg.hull_iters
        )

    best = hull(start, target)
    if ccfg.foot_toe_m == 0.0 and ccfg.foot_heel_m == 0.0:
        return best
    for length in (ccfg.foot_toe_m, -ccfg.foot_heel_m):
        d0, d1 = _forward(start_yaw, length), _forward(target_yaw, length)
        p0 = torch.cat([start[:, :2] + d0, start[:, 2:]], dim=-1)
        p1 = torch.cat([target[:, :2] + d1, target[:, 2:]], dim=-1)
        cand = hull(p0, p1)
        higher = cand[0] > best[0]
        best = tuple(torch.where(higher, c, o) for c, o in zip(cand, best, strict=True))
    return best


def foot_consistency(**overrides) -> ConsistencyConfig:
    """The reference with the G1's foot (module docstring): toe 0.13 m and heel 0.05 m about the
    sole point, footholds shrunk by 0.05 m (the bevel) plus half the 0.18 m foot, and a footstep
    look-ahead of half a 0.3 m tread."""
    lengths = {"foot_toe_m": g1.FOOT_TOE_M, "foot_heel_m": g1.FOOT_HEEL_M}
    margin = 0.05 + 0.5 * (g1.FOOT_TOE_M + g1.FOOT_HEEL_M)
    base = {**lengths, "foothold_margin_m": margin, "step_progress_m": 0.15}
    return ConsistencyConfig(**{**base, **overrides})


def com_line(
    z_stance: torch.Tensor,
    z_target: torch.Tensor,
    z_liftoff: torch.Tensor,
    s: torch.Tensor,
    T: float,
    ccfg: ConsistencyConfig,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Height and rate of the CoM line (c) under the CoM height ``z^d(t)``.

    Args:
        z_stance: Stance sole height. Shape: (B,).
        z_target: Projected footstep height. Shape: (B,).
        z_liftoff: Height where the swing foot lifted off (the previous stance). Shape: (B,).
        s: Phase fraction ``t / T`` in [0, 1). Shape: (B,).
        T: Step period (s).
        ccfg: Which line (``com_line``).

    Returns:
        ``(z_line, z_line_rate)``. Shape: (B,) each.
    """
    if ccfg.com_line == "phase":
        rise = z_target - z_stance
        return z_stance + s * rise, rise / T
    m = ccfg.max_com_rise_m
    start = torch.minimum(z_stance, z_liftoff + m)
    end = torch.minimum(z_target, z_stance + m)
    return start + s * (end - start), (end - start) / T


def consistent_reference(
    cmd: torch.Tensor,
    gait: GaitState,
    cfg: ReferenceConfig,
    index: FootholdIndex,
    ccfg: ConsistencyConfig | None = None,
    *,
    check: bool = False,
) -> Reference:
    """Flat reference followed by :func:`make_consistent` (or not, for unMod-Ref).

    Args:
        cmd: SE(2) commands [v_x, v_y, omega_z]. Shape: (B, 3).
        gait: Gait state (world frame).
        cfg: Gait parameters.
        index: Foothold index (with the heightfield) on the gait's device.
        ccfg: Consistency switches; ``ConsistencyConfig(modify=False)`` is unMod-Ref.
        check: Validate the inputs first (synchronises).

    Returns:
        The (terrain-consistent) :class:`~torchref.reference.Reference`.
    """
    ref = flat_reference(cmd, gait, cfg, check=check)
    if check:
        index.project_checked(ref.step_target_pos_w[:, :2], ref.step_target_yaw_w)
    return make_consistent(ref, index, cfg.T, ccfg)[0]
