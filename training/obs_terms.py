"""The observations as data: tuples of :class:`ObsTerm` (name, function, size, scale, noise,
mirror), the mjlab way.

:attr:`training.config.ObservationConfig.policy_terms` lists the actor's terms and
``critic_terms`` the privileged ones the critic sees after the noise-free actor terms. The
step graph evaluates them (:func:`policy_and_critic`), and the same lists give the layouts
that the left/right mirror (:mod:`training.symmetry`), the ONNX sidecar
(:mod:`training.export`) and the deployment loop (:mod:`torchref.deploy`) read, so the order
of the observation vector is written once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import torch

from torchref import proprio
from torchref.angles import wrap_to_pi
from torchref.exceptions import ConfigError
from torchref.robots import g1
from torchref.terrain import scan
from torchref.terrain.scan import HeightScanSpec
from training.terms import ObsTerm

if TYPE_CHECKING:  # annotations only
    from torchref.gait import GaitState
    from torchref.reference import Reference
    from training.config import EnvConfig, ObservationConfig
    from training.step_types import SimOutputs, StepConstants


@dataclass(frozen=True)
class ObsInputs:
    """Everything an observation term may read."""

    c: StepConstants
    """Step constants."""
    out: SimOutputs
    """Measured outputs."""
    ref: Reference
    """The reference."""
    gait: GaitState
    """Gait state."""
    actions: torch.Tensor
    """Last action. Shape: (B, n_a)."""
    command: torch.Tensor
    """SE(2) command. Shape: (B, 3)."""
    base: torch.Tensor
    """Zero-action joint targets. Shape: (B, 29)."""


def active(terms: tuple[ObsTerm, ...], cfg: EnvConfig) -> tuple[ObsTerm, ...]:
    """The terms present under ``cfg``."""
    return tuple(t for t in terms if t.when is None or t.when(cfg))


def term_size(term: ObsTerm, cfg: EnvConfig, num_actions: int) -> int:
    """Width of ``term``."""
    if term.size == "actions":
        return num_actions
    if term.size == "height_scan":
        nx, ny = cfg.observations.height_scan_size
        return nx * ny
    return int(term.size)


def term_scale(term: ObsTerm, oc: ObservationConfig) -> float:
    """Scale of ``term``."""
    return float(getattr(oc, term.scale) if isinstance(term.scale, str) else term.scale)


def term_noise(term: ObsTerm, oc: ObservationConfig) -> float:
    """Uniform noise half range of ``term``'s actor copy (0 without noise)."""
    if term.noise is None:
        return 0.0
    return float(getattr(oc, term.noise) if isinstance(term.noise, str) else term.noise)


def noise_sizes(cfg: EnvConfig, num_actions: int) -> tuple[int, ...]:
    """Uniform draws per env for each noised actor term, in order."""
    terms = active(cfg.observations.policy_terms, cfg)
    return tuple(term_size(t, cfg, num_actions) for t in terms if t.noise is not None)


def layout(terms: tuple[ObsTerm, ...], cfg: EnvConfig, num_actions: int) -> list[dict]:
    """Layout entries (name, size, scale, frame, formula, mirror; ``params`` where the term's
    function has them, e.g. the height scan's grid) of the present terms."""
    T = float(cfg.reference.T)
    nx, ny = cfg.observations.height_scan_size
    entries = []
    for t in active(terms, cfg):
        entry = {"name": t.name, "size": term_size(t, cfg, num_actions),
                 "scale": term_scale(t, cfg.observations), "frame": t.frame,
                 "formula": t.formula.format(T=T),
                 "mirror": t.mirror.format(nx=nx, ny=ny)}  # fmt: skip
        params = getattr(t.func, "params", None)
        if params is not None:
            entry["params"] = params()
        entries.append(entry)
    return entries


def layout_slice(entries: list[dict], name: str) -> slice:
    """Columns of the term ``name`` in an observation vector laid out by ``entries`` (a
    :func:`layout`), so that code reads a term by name instead of by a hard-coded offset.

    Raises:
        ConfigError: When no entry or more than one has that name.
    """
    starts, start = [], 0
    for e in entries:
        if e["name"] == name:
            starts.append((start, e["size"]))
        start += e["size"]
    if len(starts) != 1:
        names = [e["name"] for e in entries]
        raise ConfigError(f"observation term {name!r} found {len(starts)} times in {names}")
    begin, size = starts[0]
    return slice(begin, begin + size)


def policy_and_critic(
    x: ObsInputs, joint_offset: torch.Tensor, u_noise: torch.Tensor
) -> dict[str, torch.Tensor]:
    """The ``policy`` (noised) and ``critic`` (noise-free actor terms + privileged) vectors.

    Args:
        x: Inputs of the terms.
        joint_offset: Per-env joint-encoder offsets. Shape: (B, 29).
        u_noise: Uniform draws for the noise. Shape: (B, sum(noise_sizes)).
    """
    cfg = x.c.cfg
    oc = cfg.observations
    actor = active(oc.policy_terms, cfg)
    values = [t.func(x) for t in actor]
    clean = [v * term_scale(t, oc) for t, v in zip(actor, values, strict=True)]
    noisy = clean
    if oc.noise:
        draws = iter(u_noise.split(noise_sizes(cfg, x.actions.shape[1]), dim=-1))
        noisy = []
        for t, v in zip(actor, values, strict=True):
            if t.noise is not None:
                if t.encoder_offset:
                    v = v + joint_offset[:, x.c.actuated_ids]
                v = proprio.with_noise(v, term_noise(t, oc), next(draws))
            noisy.append(v * term_scale(t, oc))
    privileged = [t.func(x) * term_scale(t, oc) for t in active(oc.critic_terms, cfg)]
    return {"policy": torch.cat(noisy, -1), "critic": torch.cat(clean + privileged, -1)}


# --- the built-in terms -----------------------------------------------------------------------


def _yaw(x: ObsInputs) -> torch.Tensor:
    return proprio.base_yaw(x.out.base_quat_w)


def _yaw_frame(x: ObsInputs, p_w: torch.Tensor) -> torch.Tensor:
    return proprio.to_yaw_frame(p_w, x.out.base_pos_w, _yaw(x))


def _uses_feedforward(cfg: EnvConfig) -> bool:
    return cfg.action_offset == "reference"


# Named functions, not lambdas: a checkpoint stores each term function by its importable name.


def base_ang_vel_b(x: ObsInputs) -> torch.Tensor:
    return x.out.base_ang_vel_b


def projected_gravity_b(x: ObsInputs) -> torch.Tensor:
    return proprio.projected_gravity_b(x.out.base_quat_w)


def joint_pos_minus_default(x: ObsInputs) -> torch.Tensor:
    return (x.out.joint_pos - x.c.default_joint_pos)[:, x.c.actuated_ids]


def joint_vel(x: ObsInputs) -> torch.Tensor:
    return x.out.joint_vel[:, x.c.actuated_ids]


def last_action(x: ObsInputs) -> torch.Tensor:
    return x.actions


def command(x: ObsInputs) -> torch.Tensor:
    return x.command


def gait_phase_sin_cos(x: ObsInputs) -> torch.Tensor:
    return proprio.gait_phase(x.gait.phase_time, x.gait.stance_left, float(x.c.cfg.reference.T))


def feedforward_minus_default(x: ObsInputs) -> torch.Tensor:
    return (x.base - x.c.default_joint_pos)[:, x.c.actuated_ids]


def base_lin_vel_b(x: ObsInputs) -> torch.Tensor:
    return proprio.base_lin_vel_b(x.out.base_quat_w, x.out.base_lin_vel_w)


def base_height(x: ObsInputs) -> torch.Tensor:
    return (
        x.out.base_pos_w[:, 2] - proprio.ground_height(x.c.heightfield, x.out.base_pos_w[:, :2])
    )[:, None]


def ref_com_yaw_frame(x: ObsInputs) -> torch.Tensor:
    return _yaw_frame(x, x.ref.com_pos_w)


def ref_swing_yaw_frame(x: ObsInputs) -> torch.Tensor:
    return _yaw_frame(x, x.ref.swing_pos_w)


def swing_sole_yaw_frame(x: ObsInputs) -> torch.Tensor:
    return _yaw_frame(x, x.gait.swing_of(x.out.sole_pos_w))


def yaw_error(x: ObsInputs) -> torch.Tensor:
    return wrap_to_pi(x.ref.pelvis_yaw_w - _yaw(x))[:, None]


def ref_arm_pitch(x: ObsInputs) -> torch.Tensor:
    return x.ref.arm_pitch


def shoulder_pitch_pos(x: ObsInputs) -> torch.Tensor:
    return x.out.joint_pos[:, list(g1.SHOULDER_PITCH_IDX)]


def desired_contact(x: ObsInputs) -> torch.Tensor:
    return torch.stack([x.gait.stance_left, ~x.gait.stance_left], -1).to(torch.float32)


def foot_contact(x: ObsInputs) -> torch.Tensor:
    return x.out.foot_contact.to(torch.float32)


def stance_sole_yaw_frame(x: ObsInputs) -> torch.Tensor:
    return _yaw_frame(x, x.gait.stance_of(x.out.sole_pos_w))


def height_scan(x: ObsInputs) -> torch.Tensor:
    return scan.heights_below(x.c.heightfield, x.out.base_pos_w, _yaw(x), x.c.scan_points_b)


class HeightScan(NamedTuple):
    """The actor's height-scan term function: :func:`torchref.terrain.scan.height_scan` of the
    pelvis pose on the env's height field (the one MuJoCo collides with), batched in torch.

    The grid is the public rough-terrain default (17 x 11 at 0.1 m): at the fastest stair
    command (0.6 m/s, 0.4 s steps) it sees the next three 0.3 m treads ahead and behind and
    both feet beside the pelvis. A checkpoint stores it by class name and :meth:`params`
    (:func:`training.function_refs.function_data`).
    """

    spec: HeightScanSpec = HeightScanSpec()
    """Grid and value parameters."""

    def __call__(self, x: ObsInputs) -> torch.Tensor:
        return scan.height_scan(x.c.heightfield, x.out.base_pos_w, _yaw(x), self.spec)

    def params(self) -> dict:
        """The grid and value parameters for the sidecar and the checkpoint."""
        return self.spec.to_dict()

    @classmethod
    def from_params(cls, params: dict) -> HeightScan:
        """The term function of :meth:`params`' output."""
        return cls(HeightScanSpec.from_dict(params))


def height_scan_term(spec: HeightScanSpec | None = None, noise_m: float = 0.05) -> ObsTerm:
    """The actor's height-scan term (:class:`HeightScan`) with uniform noise of ``noise_m``.

    The noise half range is half the public default (+-0.1 m): the terrain-consistent
    reference already carries the terrain into the feedforward, and 0.1 m is two thirds of a
    0.15 m riser.
    """
    spec = (spec or HeightScanSpec()).validate()
    nx, ny = spec.size
    return ObsTerm(
        "height_scan", HeightScan(spec), spec.num_points, f"scan:{nx},{ny}", noise=noise_m,
        frame="yaw",
        formula=f"clip(z_pelvis - h(p_pelvis,xy + Rz(yaw) (x_i, y_j)) - {spec.offset_m}, "
        f"-{spec.clip_m}, {spec.clip_m}); x_i = (i - {(nx - 1) / 2}) {spec.spacing_m}, "
        f"i < {nx}; y_j = (j - {(ny - 1) / 2}) {spec.spacing_m}, j < {ny}; x-major; h the "
        "terrain height under the point (the scene's height field; a robot: its elevation map; "
        "torchref.terrain.scan.height_scan)",
    )  # fmt: skip


def terrain_policy_terms() -> tuple[ObsTerm, ...]:
    """The default actor terms followed by the height scan (:func:`height_scan_term`)."""
    return (*default_policy_terms(), height_scan_term())


def default_policy_terms() -> tuple[ObsTerm, ...]:
    """The actor's proprioception, command and clock (+ the feedforward targets when the
    actions are residuals on the reference's leg IK)."""
    ids = "joint_names"
    return (
        ObsTerm("base_ang_vel_b", base_ang_vel_b, 3, "axial", scale="ang_vel_scale",
                noise="ang_vel_noise", frame="pelvis",
                formula="qvel[3:6] (MuJoCo free-joint angular velocity, pelvis frame) * scale"),
        ObsTerm("projected_gravity_b", projected_gravity_b, 3, "polar", noise="gravity_noise",
                frame="pelvis", formula="R(qpos[3:7])^T (0, 0, -1), qpos[3:7] wxyz"),
        ObsTerm("joint_pos_minus_default", joint_pos_minus_default, "actions", "joints",
                noise="joint_pos_noise", encoder_offset=True, frame="joint",
                formula=f"q[{ids}] - default_joint_pos[{ids}]"),
        ObsTerm("joint_vel", joint_vel, "actions", "joints", scale="joint_vel_scale",
                noise="joint_vel_noise", frame="joint", formula=f"qd[{ids}] * scale"),
        ObsTerm("last_action", last_action, "actions", "joints", frame="joint",
                formula="previous policy output clipped to +-action_clip (0 after a reset)"),
        ObsTerm("command_vx_vy_wz", command, 3, "command", frame="yaw",
                formula="SE(2) command: forward and lateral velocity (m/s), yaw rate (rad/s)"),
        ObsTerm("gait_phase_sin_cos", gait_phase_sin_cos, 2, "phase", frame="clock",
                formula="a = 2 pi (phase_time + T stance_left) / (2 T), T = {T}: (sin a, cos a)"),
        # The feedforward is computed, not measured: no noise on it.
        ObsTerm("feedforward_minus_default", feedforward_minus_default, "actions", "joints",
                when=_uses_feedforward, frame="joint",
                formula=f"q_ff[{ids}] - default_joint_pos[{ids}], q_ff = "
                "torchref.feedforward.reference_leg_joints of the sidecar's reference (its kind: "
                "reference_source.kind) "
                "(iterations in action_offset)"),
    )  # fmt: skip


def default_critic_terms() -> tuple[ObsTerm, ...]:
    """The critic's privileged terms (after the noise-free actor terms)."""
    return (
        ObsTerm("base_lin_vel_b", base_lin_vel_b, 3, "polar"),
        ObsTerm("base_height", base_height, 1, "none"),
        ObsTerm("ref_com_yaw_frame", ref_com_yaw_frame, 3, "polar"),
        ObsTerm("ref_swing_yaw_frame", ref_swing_yaw_frame, 3, "polar"),
        ObsTerm("swing_sole_yaw_frame", swing_sole_yaw_frame, 3, "polar"),
        ObsTerm("yaw_error", yaw_error, 1, "negate"),
        ObsTerm("ref_arm_pitch", ref_arm_pitch, 2, "swap"),
        ObsTerm("shoulder_pitch_pos", shoulder_pitch_pos, 2, "swap"),
        ObsTerm("desired_contact", desired_contact, 2, "swap"),
        ObsTerm("foot_contact", foot_contact, 2, "swap"),
        ObsTerm("stance_sole_yaw_frame", stance_sole_yaw_frame, 3, "polar"),
        ObsTerm("height_scan", height_scan, "height_scan", "scan:{nx},{ny}"),
    )
