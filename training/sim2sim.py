"""Sim-to-sim evaluation of an exported policy, written from its deployment sidecar alone.

A deployment of ``policy.onnx`` knows only what ``policy.json`` says: which joints the policy
drives, the default pose, the action scale, the observation terms and their formulas, the control
and physics periods, the gait clock and the reference parameters. This module is such a
deployment in plain MuJoCo: it builds the G1 scene with full contacts
(:func:`training.backends.model.build_model`, none of the training shortcuts), computes the
observations from the sidecar's layout, runs onnxruntime at ``1 / control_dt`` with physics at
``1 / physics_dt`` and measures, per command set, the fall rate, the achieved velocities and the
tracking errors against the torchref reference. It deliberately imports nothing of the training
env (``env.py``, ``step_graphs.py``, ``obs_terms.py``, ``config.py``): it builds every
observation term by the name the sidecar gives it, so it checks the exported interface. What
both compute, they compute with the same torchref functions: the reference
(:mod:`torchref.reference`, :mod:`torchref.consistency`), the zero-action and joint targets
(:func:`torchref.feedforward.zero_action_targets`, :func:`~torchref.feedforward.driven_targets`),
the proprioceptive terms (:mod:`torchref.proprio`) and the height scan.

One control step k (the training env's order):

1. ``a_k = clip(onnx(o_k), +-action_clip)``; zero-action targets ``q_0``: the default pose (the
   shoulder pitch joints, when held, at the reference's ``arm_pitch`` of the current gait state;
   with the sidecar's ``action_offset`` of kind ``"reference"`` the leg hinges at the leg IK of
   the reference, :func:`torchref.feedforward.zero_action_targets`); held joints at ``q_0``,
   driven joints at ``q_0 + action_scale * a_k``;
2. ``decimation`` physics steps with the targets held (``mujoco.rollout``, fallen episodes are
   frozen and no longer stepped);
3. the gait clock advances by ``control_dt``; at a stance switch the *measured* swing sole
   (forward kinematics of the new state) becomes the stance foot;
4. the reference at the new gait state; the observation ``o_{k+1}`` of the new state.

Episodes start standing: the ``knees_bent`` keyframe with the hinges at the sidecar's
``default_joint_pos`` (legs offset by U(+-0.02) rad per episode), a random heading, the lowest
sole on the ground (z = 0, or the terrain under it) and a standing gait state at phase 0.

The reference is the one the sidecar's ``reference_source`` names: the flat LIP reference, or the
terrain-consistent one (:func:`torchref.consistency.consistent_reference`, the function the
training env calls) on the deployment's :class:`SceneTerrain`; a kind this runner cannot build
is refused when the sidecar is parsed. The height scan is
:func:`torchref.terrain.scan.height_scan` of the same terrain, the function the env's term calls.

Where a deployment differs from the training env on purpose: the sole poses (stance switch,
swing-foot error) come from forward kinematics of the state after the physics, whereas the env
reads MuJoCo's frame sensors, which ``mj_step`` computes *before* its last integration (one
physics step stale); a fall is checked at every physics step, not only at the control steps;
the command is constant per episode.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import torch
from mujoco import rollout

from torchref import proprio
from torchref.consistency import ConsistencyConfig, consistent_reference
from torchref.exceptions import CheckpointError, ConfigError
from torchref.feedforward import FeedforwardConfig, driven_targets, zero_action_targets
from torchref.gait import GaitState
from torchref.kinematics import G1Kinematics
from torchref.reference import Reference, ReferenceConfig, flat_reference
from torchref.robots import g1
from torchref.terrain.heightfield import HeightField
from torchref.terrain.index import FootholdIndex
from torchref.terrain.scan import HeightScanSpec, height_scan
from training.backends.model import DEFAULT_KEY, build_model

__all__ = [
    "DEFAULT_COMMANDS",
    "CommandResult",
    "Deployment",
    "Episodes",
    "EvalReport",
    "ObsTerm",
    "PolicySpec",
    "Recording",
    "evaluate",
    "joint_targets",
    "load_interface",
    "observation",
    "parse_interface",
    "start_episodes",
]

DEFAULT_COMMANDS: dict[str, tuple[float, float, float]] = {
    "vx0": (0.0, 0.0, 0.0),
    "vx0.3": (0.3, 0.0, 0.0),
    "vx0.6": (0.6, 0.0, 0.0),
    "vx-0.3": (-0.3, 0.0, 0.0),
    "vy+0.2": (0.0, 0.2, 0.0),
    "vy-0.2": (0.0, -0.2, 0.0),
    "wz+0.5": (0.0, 0.0, 0.5),
    "wz-0.5": (0.0, 0.0, -0.5),
}
"""Default command sets: name -> body-frame ``(v_x, v_y, omega_z)`` (m/s, m/s, rad/s)."""

ARM_PITCH_JOINTS = ("left_shoulder_pitch_joint", "right_shoulder_pitch_joint")
"""Held joints whose target follows the reference's ``arm_pitch`` (left, right)."""

WARMUP_S = 2.0
"""Velocity cycles that start earlier than this (the start-up transient) are not scored."""

LEG_OFFSET_RAD = 0.02
"""Half range of the per-episode uniform offsets of the leg joints at the start."""

_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS
_LEG_WORDS = ("hip", "knee", "ankle")


# --- the interface --------------------------------------------------------------------------


@dataclass(frozen=True)
class ObsTerm:
    """One term of the ``proprio`` observation vector."""

    name: str
    """Term name (one of the names :func:`observation` knows)."""
    size: int
    """Number of entries."""
    scale: np.ndarray
    """Multiplier of the raw value, broadcast to the size. Shape: (size,)."""
    frame: str = ""
    """The frame the sidecar names (informational)."""
    formula: str = ""
    """The formula the sidecar states (informational)."""
    scan: HeightScanSpec | None = None
    """The grid of a ``height_scan`` term (the sidecar entry's ``params``, parsed once)."""


REFERENCE_KINDS = ("flat", "terrain_consistent")
"""Reference kinds this deployment builds (the sidecar's ``reference_source.kind``)."""


@dataclass(frozen=True)
class SceneTerrain:
    """What a deployment knows of the terrain: the heights under the robot (for the height scan,
    falls and standing starts) and the foothold polygons (for a terrain-consistent reference).
    In simulation both come from the scene's terrain description; on a robot, from its
    elevation map."""

    heightfield: HeightField
    """The terrain heights (float32, CPU)."""
    index: FootholdIndex | None = None
    """Foothold index over ``heightfield`` (None: only flat-reference policies deploy)."""

    def height_at(self, xy_w: np.ndarray) -> np.ndarray:
        """Terrain height under world points. Shape: (..., 2) -> (...)."""
        xy = torch.from_numpy(np.ascontiguousarray(xy_w, dtype=np.float32).reshape(-1, 2))
        return self.heightfield.height_at(xy).numpy().astype(np.float64).reshape(xy_w.shape[:-1])


@dataclass(frozen=True)
class PolicySpec:
    """The deployment interface of an exported policy (parsed and validated sidecar)."""

    onnx_path: Path | None
    """The ONNX file (None for a spec parsed without one)."""
    variant: str
    """Training variant name."""
    joint_names: tuple[str, ...]
    """Joints the policy drives, in action order. Length: n_a."""
    all_joint_names: tuple[str, ...]
    """Every actuated hinge in the sidecar's order (the model's ctrl order). Length: 29."""
    default_joint_pos: np.ndarray
    """Default hinge angles in ``all_joint_names`` order (rad). Shape: (29,)."""
    action_scale: np.ndarray
    """Per driven joint: target = default + scale * action. Shape: (n_a,)."""
    kp: np.ndarray
    """Position-actuator stiffness per hinge (informational; the model's own gains act)."""
    kd: np.ndarray
    """Position-actuator damping per hinge (informational)."""
    control_dt: float
    """Policy period (s)."""
    physics_dt: float
    """Physics step (s)."""
    decimation: int
    """Physics steps per control step."""
    held_joint_names: tuple[str, ...]
    """Hinges the policy does not drive (held at their default, or at the arm reference)."""
    arm_pitch_joint_names: tuple[str, ...]
    """Held shoulder pitch joints (left, right) whose target is the reference's ``arm_pitch``;
    empty when the shoulders are driven."""
    observation_layout: tuple[ObsTerm, ...]
    """The ``proprio`` terms in order."""
    action_clip: float
    """Raw actions are clipped to +- this."""
    first_stance_left: bool
    """Stance side of the first step of an episode."""
    reference: ReferenceConfig
    """Gait and LIP reference parameters (``T`` is the gait's step period)."""
    fall_height_m: float
    """Fall: pelvis lower than this above the ground (z = 0)."""
    max_tilt_rad: float
    """Fall: angle between the pelvis z axis and the world z axis above this."""
    feedforward_iterations: int | None = None
    """LM iterations of the leg IK that gives the legs' zero-action targets (sidecar
    ``action_offset`` of kind ``"reference"``); None: the default pose."""
    reference_kind: str = "flat"
    """The reference the policy was trained on (:data:`REFERENCE_KINDS`)."""
    consistency: ConsistencyConfig | None = None
    """Its terrain-consistency settings (``"terrain_consistent"`` only)."""

    @property
    def num_actions(self) -> int:
        """n_a."""
        return len(self.joint_names)

    @property
    def num_proprio(self) -> int:
        """Length of the ``proprio`` vector."""
        return sum(t.size for t in self.observation_layout)


def _term_sizes(n_a: int) -> dict[str, int]:
    return {
        "base_ang_vel_b": 3,
        "projected_gravity_b": 3,
        "joint_pos_minus_default": n_a,
        "joint_vel": n_a,
        "last_action": n_a,
        "command_vx_vy_wz": 3,
        "gait_phase_sin_cos": 2,
        "feedforward_minus_default": n_a,
    }


def _feedforward_iterations(d: dict) -> int | None:
    off = d.get("action_offset") or {"kind": "default"}
    kind = off.get("kind")
    if kind == "default":
        return None
    if kind != "reference":
        raise ConfigError(f"sidecar action_offset kind must be 'default' or 'reference': {kind!r}")
    it = off.get("iterations")
    if not isinstance(it, int) or it < 1:
        raise ConfigError(f"sidecar action_offset needs integer iterations >= 1, got {it!r}")
    return it


def _floats(x, n: int, what: str) -> np.ndarray:
    """``x`` (a number or a list) as a float64 array of length ``n``."""
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if a.size == 1:
        a = np.full(n, float(a[0]))
    if a.shape != (n,) or not np.isfinite(a).all():
        raise ConfigError(f"sidecar {what} must be a finite number or {n} numbers, got {x!r}")
    return a


def _reference_config(d: dict) -> ReferenceConfig:
    ref = dict(d.get("reference") or {})
    known = {f.name for f in dataclasses.fields(ReferenceConfig)}
    unknown = sorted(set(ref) - known)
    if unknown:
        # A parameter this deployment does not know would silently change the reference.
        raise ConfigError(f"sidecar reference has unknown fields {unknown}; known: {sorted(known)}")
    ref = {k: tuple(v) if isinstance(v, list) else v for k, v in ref.items()}
    gait_T = (d.get("gait") or {}).get("T")
    if gait_T is not None and "T" in ref and not math.isclose(float(gait_T), float(ref["T"])):
        raise ConfigError(f"sidecar gait.T {gait_T} differs from reference.T {ref['T']}")
    if gait_T is not None:
        ref.setdefault("T", float(gait_T))
    return ReferenceConfig(**ref)


def _height_scan_spec(params: dict) -> HeightScanSpec:
    try:
        nx, ny = (int(v) for v in params["size"])
        spec = HeightScanSpec((nx, ny), float(params["spacing_m"]), float(params["offset_m"]),
                              float(params["clip_m"]))  # fmt: skip
    except (KeyError, TypeError, ValueError) as err:
        raise ConfigError(
            f"sidecar height_scan needs size, spacing_m, offset_m, clip_m: {err}"
        ) from err
    return spec.validate()


def _reference_source(d: dict) -> tuple[str, ConsistencyConfig | None]:
    src = d.get("reference_source") or {"kind": "flat"}
    kind = src.get("kind")
    if kind not in REFERENCE_KINDS:
        raise ConfigError(
            f"sidecar reference_source.kind {kind!r}: this deployment builds {REFERENCE_KINDS}"
        )
    if kind == "flat":
        return kind, None
    fields = {f.name for f in dataclasses.fields(ConsistencyConfig)}
    given = dict(src.get("consistency") or {})
    unknown = sorted(set(given) - fields)
    if unknown:
        raise ConfigError(f"sidecar consistency has unknown fields {unknown}; known: {fields}")
    return kind, ConsistencyConfig(**given)


def _layout(d: dict, n_a: int) -> tuple[ObsTerm, ...]:
    sizes = _term_sizes(n_a)
    terms = []
    for e in d.get("observation_layout") or []:
        name, size = e.get("name"), int(e.get("size", -1))
        scan = _height_scan_spec(dict(e.get("params") or {})) if name == "height_scan" else None
        if scan is not None:
            sizes[name] = scan.num_points
        if name not in sizes:
            raise ConfigError(
                f"unknown observation term {name!r} in the sidecar; this runner knows "
                f"{sorted(sizes)} (depth-free proprioception only)"
            )
        if size != sizes[name]:
            raise ConfigError(f"observation term {name!r} has size {size}, expected {sizes[name]}")
        scale = _floats(e.get("scale", 1.0), size, f"scale of {name!r}")
        terms.append(ObsTerm(name, size, scale, str(e.get("frame", "")), str(e.get("formula", "")),
                             scan))  # fmt: skip
    if not terms:
        raise ConfigError("the sidecar has no observation_layout")
    return tuple(terms)


def parse_interface(d: dict, onnx_path: str | os.PathLike | None = None) -> PolicySpec:
    """A :class:`PolicySpec` from a sidecar dict (new format, or the older one without the
    joint subset, gait, reference and termination keys: then all joints are driven with a
    scalar scale, ``physics_dt = 0.005``, ``decimation = round(control_dt / physics_dt)``,
    ``ReferenceConfig()`` defaults (``T = 0.4``), right stance first, action clip 10, and the
    ``cpu_walk`` terminations: fall below 0.5 m or beyond 0.8 rad of tilt).

    Args:
        d: The parsed ``policy.json``.
        onnx_path: The ONNX file it describes (stored in the spec, not opened).

    Raises:
        ConfigError: Unknown observation terms, inconsistent sizes or periods, depth enabled.
    """
    if (d.get("depth") or {}).get("enabled", False):
        raise ConfigError("depth-enabled policies are out of scope of the sim-to-sim runner")
    try:
        joints = tuple(d["joint_names"])
        control_dt = float(d["control_dt"])
    except (KeyError, TypeError) as err:
        raise ConfigError(f"sidecar lacks a required key: {err}") from err
    all_joints = tuple(d.get("all_joint_names") or joints)
    if len(set(all_joints)) != len(all_joints) or not set(joints) <= set(all_joints):
        raise ConfigError("sidecar joint_names must be distinct and a subset of all_joint_names")
    n_all, n_a = len(all_joints), len(joints)
    physics_dt = float(d.get("physics_dt", 0.005))
    decimation = int(d.get("decimation", round(control_dt / physics_dt)))
    if decimation < 1 or not math.isclose(decimation * physics_dt, control_dt, rel_tol=1e-6):
        raise ConfigError(
            f"control_dt {control_dt} != decimation {decimation} x physics_dt {physics_dt}"
        )
    held_d = d.get("held_joints") or {}
    held = tuple(held_d.get("names") or [j for j in all_joints if j not in joints])
    if set(held) != set(all_joints) - set(joints):
        raise ConfigError("sidecar held_joints.names must be all_joint_names minus joint_names")
    arms = tuple(held_d.get("arm_pitch_joints") or ARM_PITCH_JOINTS)
    arms = arms if set(arms) <= set(held) else ()
    gait = d.get("gait") or {}
    term = d.get("terminations") or {}
    kind, consistency = _reference_source(d)
    return PolicySpec(
        onnx_path=None if onnx_path is None else Path(onnx_path),
        variant=str(d.get("variant", "")),
        joint_names=joints,
        all_joint_names=all_joints,
        default_joint_pos=_floats(d.get("default_joint_pos"), n_all, "default_joint_pos"),
        action_scale=_floats(d.get("action_scale"), n_a, "action_scale"),
        kp=_floats(d.get("kp", 0.0), n_all, "kp"),
        kd=_floats(d.get("kd", 0.0), n_all, "kd"),
        control_dt=control_dt,
        physics_dt=physics_dt,
        decimation=decimation,
        held_joint_names=held,
        arm_pitch_joint_names=arms,
        observation_layout=_layout(d, n_a),
        action_clip=float(d.get("action_clip", 10.0)),
        first_stance_left=bool(gait.get("first_stance_left", False)),
        reference=_reference_config(d),
        fall_height_m=float(term.get("fall_height_m", 0.5)),
        max_tilt_rad=float(term.get("max_tilt_rad", 0.8)),
        feedforward_iterations=_feedforward_iterations(d),
        reference_kind=kind,
        consistency=consistency,
    )


def _session(onnx_path: Path):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    # A small MLP on one batch per control step: one thread leaves the cores to the physics.
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    try:
        return ort.InferenceSession(str(onnx_path), opts, providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime raises its own exception types
        raise CheckpointError(f"cannot load the ONNX policy {onnx_path}: {err}") from err


def _check_session(spec: PolicySpec, sess) -> None:
    inputs = {i.name: i.shape for i in sess.get_inputs()}
    outputs = {o.name: o.shape for o in sess.get_outputs()}
    if "depth" in inputs:
        raise ConfigError("depth-input policies are out of scope of the sim-to-sim runner")
    if "proprio" not in inputs or "actions" not in outputs:
        raise CheckpointError(f"ONNX needs input 'proprio' and output 'actions', got {inputs}")
    n_in, n_out = inputs["proprio"][-1], outputs["actions"][-1]
    if isinstance(n_in, int) and n_in != spec.num_proprio:
        raise CheckpointError(
            f"observation layout adds up to {spec.num_proprio} but the ONNX input has {n_in}"
        )
    if isinstance(n_out, int) and n_out != spec.num_actions:
        raise CheckpointError(
            f"the sidecar drives {spec.num_actions} joints but the ONNX outputs {n_out} actions"
        )


def load_interface(onnx_path: str | os.PathLike) -> PolicySpec:
    """The validated interface of ``onnx_path`` from the sidecar next to it (``.json``).

    Raises:
        CheckpointError: Missing or unreadable files, layout size != ONNX input size.
        ConfigError: Invalid sidecar contents (see :func:`parse_interface`).
    """
    path = Path(onnx_path)
    side = path.with_suffix(".json")
    if not path.is_file():
        raise CheckpointError(f"no ONNX policy at {path}")
    if not side.is_file():
        raise CheckpointError(f"no sidecar {side} next to the ONNX policy")
    try:
        d = json.loads(side.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise CheckpointError(f"cannot read the sidecar {side}: {err}") from err
    spec = parse_interface(d, path)
    _check_session(spec, _session(path))
    return spec


# --- the scene ------------------------------------------------------------------------------


@functools.lru_cache(maxsize=2)
def scene_model(physics_dt: float) -> mujoco.MjModel:
    """The default full-contact G1 scene on the plane (compiled once per process; read only)."""
    return build_model(None, timestep=physics_dt)


@dataclass(frozen=True)
class _Index:
    """Addresses of the sidecar's joints in a model."""

    qadr: np.ndarray
    """qpos address of each driven joint. Shape: (n_a,)."""
    dadr: np.ndarray
    """qvel address of each driven joint. Shape: (n_a,)."""
    all_qadr: np.ndarray
    """qpos address of each hinge of ``all_joint_names``. Shape: (29,)."""
    ctrl: np.ndarray
    """Actuator of each hinge of ``all_joint_names``. Shape: (29,)."""
    driven: np.ndarray
    """Position of each driven joint in ``all_joint_names``. Shape: (n_a,)."""
    arms: np.ndarray
    """Position of the held shoulder pitch joints (left, right) in ``all_joint_names``."""
    legs: np.ndarray
    """Positions of the leg hinges in ``all_joint_names`` (start offsets)."""
    ik_legs: np.ndarray
    """Positions of ``torchref.robots.g1.JOINT_NAMES[:12]`` (the leg IK's output order) in
    ``all_joint_names``."""
    soles: tuple[int, int]
    """Site ids of ``left_sole`` and ``right_sole``."""


def _index(spec: PolicySpec, model: mujoco.MjModel) -> _Index:
    act_of_joint = {model.joint(int(model.actuator_trnid[i, 0])).name: i for i in range(model.nu)}
    missing = [j for j in spec.all_joint_names if j not in act_of_joint]
    if missing or len(spec.all_joint_names) != model.nu:
        raise ConfigError(
            f"the sidecar's joints do not match the model's {model.nu} actuated hinges "
            f"(unknown: {missing})"
        )
    pos = {j: i for i, j in enumerate(spec.all_joint_names)}
    qadr = {j: int(model.joint(j).qposadr[0]) for j in spec.all_joint_names}
    dadr = {j: int(model.joint(j).dofadr[0]) for j in spec.all_joint_names}
    ints = functools.partial(np.asarray, dtype=np.int64)
    return _Index(
        qadr=ints([qadr[j] for j in spec.joint_names]),
        dadr=ints([dadr[j] for j in spec.joint_names]),
        all_qadr=ints([qadr[j] for j in spec.all_joint_names]),
        ctrl=ints([act_of_joint[j] for j in spec.all_joint_names]),
        driven=ints([pos[j] for j in spec.joint_names]),
        arms=ints([pos[j] for j in spec.arm_pitch_joint_names]),
        legs=ints(
            [i for i, j in enumerate(spec.all_joint_names) if any(w in j for w in _LEG_WORDS)]
        ),
        ik_legs=ints([pos[j] for j in (*g1.LEG_JOINTS[0], *g1.LEG_JOINTS[1])]),
        soles=(model.site("left_sole").id, model.site("right_sole").id),
    )


# --- observations ---------------------------------------------------------------------------


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def _state_arrays(model: mujoco.MjModel, data) -> tuple[np.ndarray, np.ndarray]:
    """``(qpos (B, nq), qvel (B, nv))`` of MjData objects, a full-physics state array or a
    ``(qpos, qvel)`` pair."""
    if isinstance(data, mujoco.MjData):
        data = [data]
    if isinstance(data, tuple) and len(data) == 2:
        return np.atleast_2d(_np(data[0])), np.atleast_2d(_np(data[1]))
    if isinstance(data, np.ndarray):
        s = np.atleast_2d(data)
        return s[:, 1 : 1 + model.nq], s[:, 1 + model.nq : 1 + model.nq + model.nv]
    return np.stack([d.qpos for d in data]), np.stack([d.qvel for d in data])


def _t(x: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float64))


# Each term maps the inputs of :func:`_observe` (float64 tensors qpos, qvel, default,
# phase_time, last_action, command, base; bool stance_left; the index; T; the terrain) to its
# unscaled value (B, size), with the functions the training env's terms call.
_TERMS: dict[str, Callable[[dict], torch.Tensor]] = {
    "base_ang_vel_b": lambda i: i["qvel"][:, 3:6],  # MuJoCo: free-joint angular rate, body frame
    "projected_gravity_b": lambda i: proprio.projected_gravity_b(i["qpos"][:, 3:7]),
    "joint_pos_minus_default": lambda i: i["qpos"][:, i["idx"].qadr] - i["default"],
    "joint_vel": lambda i: i["qvel"][:, i["idx"].dadr],
    "last_action": lambda i: i["last_action"],
    "command_vx_vy_wz": lambda i: i["command"],
    "gait_phase_sin_cos": lambda i: proprio.gait_phase(i["phase_time"], i["stance_left"], i["T"]),
    "feedforward_minus_default": lambda i: i["base"][:, i["idx"].driven] - i["default"],
}


def _height_scan(i: dict, spec: HeightScanSpec) -> torch.Tensor:
    """The height scan of the pelvis poses on the deployment's terrain (None: the plane)."""
    q = i["qpos"].to(torch.float32)
    terrain = i["terrain"]
    hf = terrain.heightfield if terrain is not None else None
    return height_scan(hf, q[:, 0:3], proprio.base_yaw(q[:, 3:7]), spec).to(torch.float64)


def _term_value(term: ObsTerm, inputs: dict) -> np.ndarray:
    if term.name == "height_scan":
        return _height_scan(inputs, term.scan)
    return _TERMS[term.name](inputs)


def _observe(spec: PolicySpec, idx: _Index, qpos, qvel, phase_time, stance_left, last_action,
             command, base, terrain: SceneTerrain | None = None) -> np.ndarray:  # fmt: skip
    B = qpos.shape[0]
    inputs = {
        "qpos": _t(qpos),
        "qvel": _t(qvel),
        "idx": idx,
        "default": _t(spec.default_joint_pos[idx.driven]),
        "phase_time": _t(phase_time),
        "stance_left": torch.from_numpy(np.asarray(stance_left, dtype=bool)),
        "T": float(spec.reference.T),
        "last_action": _t(np.broadcast_to(last_action, (B, spec.num_actions))),
        "command": _t(np.broadcast_to(command, (B, 3))),
        "base": _t(base),
        "terrain": terrain,
    }
    parts = [_term_value(t, inputs) * torch.as_tensor(t.scale) for t in spec.observation_layout]
    return torch.cat(parts, dim=-1).numpy().astype(np.float32)


def observation(
    spec: PolicySpec,
    model: mujoco.MjModel,
    data,
    gait: GaitState,
    last_action,
    command,
    terrain: SceneTerrain | None = None,
) -> np.ndarray:
    """The policy's ``proprio`` observation of B states, from the sidecar's layout alone.

    Args:
        spec: The interface.
        model: A model from :func:`~training.backends.model.build_model` (joint addresses).
        data: B states: a sequence of ``MjData``, a full-physics state array (B, nstate) or a
            ``(qpos (B, nq), qvel (B, nv))`` pair.
        gait: The gait state (``phase_time``, ``stance_left``) after this step's advance.
        last_action: The previous clipped policy output. Shape: (B, n_a).
        command: SE(2) command (v_x, v_y, omega_z). Shape: (B, 3) or (3,).
        terrain: The scene's terrain (None: the plane z = 0).

    Returns:
        Shape: (B, n_prop), float32.
    """
    qpos, qvel = _state_arrays(model, data)
    idx = _index(spec, model)
    cmd = torch.from_numpy(np.broadcast_to(_np(command), (qpos.shape[0], 3)).astype(np.float32))
    base = _base_targets(spec, idx, policy_reference(spec, cmd, gait, terrain))
    return _observe(spec, idx, qpos, qvel, _np(gait.phase_time), _np(gait.stance_left),
                    _np(last_action), _np(command), base, terrain)  # fmt: skip


def policy_reference(
    spec: PolicySpec, command: torch.Tensor, gait: GaitState, terrain: SceneTerrain | None = None
) -> Reference:
    """The reference the policy was trained on (sidecar ``reference_source``) at ``gait``: the
    flat LIP reference, or the terrain-consistent one on ``terrain``'s footholds (on the plane,
    ``terrain=None``, the two are the same, as in the training env's flat setting).

    Args:
        spec: The interface.
        command: SE(2) commands. Shape: (B, 3), float32.
        gait: Gait state (float32).
        terrain: The scene's terrain.

    Raises:
        ConfigError: A terrain-consistent policy on a terrain without a foothold index.
    """
    if spec.reference_kind == "flat" or terrain is None:
        return flat_reference(command, gait, spec.reference)
    if terrain.index is None:
        raise ConfigError(
            "this policy tracks the terrain-consistent reference: the scene's terrain needs a "
            "foothold index (SceneTerrain.index)"
        )
    return consistent_reference(command, gait, spec.reference, terrain.index, spec.consistency)


@functools.cache
def _kinematics() -> G1Kinematics:
    return G1Kinematics(dtype=torch.float32)


def _base_targets(spec: PolicySpec, idx: _Index, ref: Reference) -> np.ndarray:
    """Zero-action hinge targets in ``all_joint_names`` order (rad). Shape: (B, 29)."""
    it = spec.feedforward_iterations
    q = zero_action_targets(
        torch.as_tensor(spec.default_joint_pos, dtype=torch.float32),
        ref,
        _kinematics(),
        None if it is None else FeedforwardConfig(iterations=it),
        torch.from_numpy(idx.arms) if idx.arms.size else None,
        torch.from_numpy(idx.ik_legs),
    )
    return q.numpy().astype(np.float64)


def _targets(spec: PolicySpec, idx: _Index, action: np.ndarray, base: np.ndarray) -> np.ndarray:
    scale = torch.as_tensor(spec.action_scale, dtype=torch.float64)
    q = driven_targets(_t(base), _t(_np(action)), torch.from_numpy(idx.driven), scale).numpy()
    ctrl = np.empty_like(q)
    ctrl[:, idx.ctrl] = q
    return ctrl


def joint_targets(spec: PolicySpec, model: mujoco.MjModel, action, ref: Reference) -> np.ndarray:
    """The actuator controls of one control step: held joints at their zero-action target (the
    default pose, the held shoulder pitch joints at the reference's arm sinusoids), driven
    joints at that plus ``action_scale * action``; with a ``"reference"`` action offset the leg
    hinges' zero-action target is the leg IK of ``ref``.

    Args:
        spec: The interface. model: The scene (actuator order).
        action: Clipped policy output. Shape: (B, n_a).
        ref: The reference at this step (its ``arm_pitch`` (B, 2), and its poses for the IK).

    Returns:
        ``data.ctrl`` of each episode (position targets, rad). Shape: (B, nu).
    """
    idx = _index(spec, model)
    return _targets(spec, idx, np.atleast_2d(_np(action)), _base_targets(spec, idx, ref))


# --- results --------------------------------------------------------------------------------


@dataclass
class CommandResult:
    """Metrics of one command set over its E episodes."""

    name: str
    """Command set name."""
    command: tuple[float, float, float]
    """Body-frame ``(v_x, v_y, omega_z)``."""
    episodes: int
    """E."""
    duration_s: float
    """Episode length (s)."""
    falls: int
    """Episodes that fell (pelvis too low or too tilted at any physics step)."""
    fall_rate: float
    """falls / E."""
    abs_err_v: tuple[float, float, float]
    """Mean ``|v_cycle - cmd|`` per axis (v_x, v_y in the cycle's start yaw frame; omega_z)
    over the full gait cycles after the first 2 s of the episodes that did not fall."""
    mean_v: tuple[float, float, float]
    """Mean cycle-averaged velocity per axis (same cycles): what was achieved."""
    num_cycles: int
    """Gait cycles scored for the velocity metrics."""
    swing_foot_err_m: float
    """Mean ``||swing sole - reference swing||`` over every control step of non-fallen
    episodes (paper Table III)."""
    com_err_m: float
    """Mean ``||pelvis - reference CoM||`` over the same steps (paper Table III)."""
    forward_distance_m: float
    """Mean pelvis displacement along the initial heading (every episode, up to its fall)."""
    survival_time_s: float
    """Mean time to the fall (the duration for episodes that did not fall)."""
    wall_s: float
    """Wall-clock seconds this command set took."""

    def to_dict(self) -> dict:
        """JSON-ready (NaN as None)."""
        return _json_safe(dataclasses.asdict(self))


@dataclass
class Recording:
    """Per-control-step arrays of one episode (index 0: the start), for plots and replays."""

    time: np.ndarray
    """Shape: (N + 1,), seconds."""
    qpos: np.ndarray
    """Shape: (N + 1, nq)."""
    ref_com_pos_w: np.ndarray
    """Reference CoM (pelvis) position. Shape: (N + 1, 3)."""
    ref_swing_pos_w: np.ndarray
    """Reference swing sole position. Shape: (N + 1, 3)."""
    swing_sole_pos_w: np.ndarray
    """Measured swing sole position. Shape: (N + 1, 3)."""
    stance_left: np.ndarray
    """Shape: (N + 1,), bool."""
    phase_time: np.ndarray
    """Shape: (N + 1,)."""
    actions: np.ndarray
    """Clipped policy output applied after each step's observation. Shape: (N, n_a)."""


@dataclass
class EvalReport:
    """Results of :func:`evaluate`."""

    policy: str
    """The ONNX path."""
    variant: str
    """The sidecar's variant name."""
    results: list[CommandResult]
    """One per command set, in the order given."""
    recordings: dict[str, Recording] = field(default_factory=dict)
    """Episode 0 of each command set (``record=True`` only)."""
    wall_s: float = 0.0
    """Total wall-clock seconds."""

    def table(self) -> str:
        """Markdown table of the headline metrics."""
        head = ("| command | fall rate | abs dvx | abs dvy | abs dwz | achieved (vx, vy, wz) | "
                "swing err m | CoM err m |")  # fmt: skip
        rows = [head, "|" + "---|" * 8]
        for r in self.results:
            e, m = r.abs_err_v, r.mean_v
            rows.append(
                f"| {r.name} {r.command} | {r.fall_rate:.2f} | {e[0]:.3f} | {e[1]:.3f} | "
                f"{e[2]:.3f} | ({m[0]:.2f}, {m[1]:.2f}, {m[2]:.2f}) | "
                f"{r.swing_foot_err_m:.3f} | {r.com_err_m:.3f} |"
            )
        return "\n".join(rows)

    def to_dict(self) -> dict:
        """JSON-ready summary (no recordings)."""
        return {
            "policy": self.policy,
            "variant": self.variant,
            "wall_s": self.wall_s,
            "results": [r.to_dict() for r in self.results],
        }

    def save_npz(self, path: str | os.PathLike) -> Path:
        """Save the recordings as ``<command>/<field>`` arrays of one ``.npz``."""
        if not self.recordings:
            raise ConfigError("no recordings: evaluate with record=True")
        arrays = {
            f"{name}/{f.name}": getattr(rec, f.name)
            for name, rec in self.recordings.items()
            for f in dataclasses.fields(rec)
        }
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **arrays)
        return path


def _json_safe(x):
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


# --- the runner -----------------------------------------------------------------------------


def _yaw_quat(yaw: np.ndarray) -> np.ndarray:
    z = np.zeros_like(yaw)
    return np.stack([np.cos(0.5 * yaw), z, z, np.sin(0.5 * yaw)], axis=-1)


def _yaw(quat_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(quat_wxyz, -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _cos_tilt(quat_wxyz: np.ndarray) -> np.ndarray:
    """``R[2, 2]``: cosine of the angle between the body z axis and the world z axis."""
    x, y = quat_wxyz[..., 1], quat_wxyz[..., 2]
    return 1.0 - 2.0 * (x * x + y * y)


class _Soles:
    """Sole poses by forward kinematics of qpos (MuJoCo's sensors after ``mj_step`` describe the
    state *before* the last integration; a robot measures the current one)."""

    def __init__(self, model: mujoco.MjModel, sites: tuple[int, int]) -> None:
        self.model, self.sites = model, sites
        self.data = mujoco.MjData(model)

    def __call__(self, qpos: np.ndarray, pos: np.ndarray, yaw: np.ndarray, rows) -> None:
        """Write the poses of the episodes ``rows`` (the others keep theirs: frozen).

        Args:
            qpos: Shape: (B, nq).
            pos: Sole positions (left, right), updated in place. Shape: (B, 2, 3).
            yaw: Sole yaws (left, right), updated in place. Shape: (B, 2).
            rows: Episode indices to update.
        """
        d, model, (i, j) = self.data, self.model, self.sites
        dq, xpos, xmat = d.qpos, d.site_xpos, d.site_xmat  # views, bound once
        for b in rows:
            dq[:] = qpos[b]
            mujoco.mj_kinematics(model, d)
            pos[b, 0], pos[b, 1] = xpos[i], xpos[j]
            yaw[b] = np.arctan2(xmat[[i, j], 3], xmat[[i, j], 0])  # yaw of the sole's x axis


def _start_states(spec: PolicySpec, model, idx: _Index, episodes: int, seed: int,
                  start_pose: np.ndarray | None = None,
                  terrain: SceneTerrain | None = None):  # fmt: skip
    """Standing starts: ``(states (E, nstate), yaw0 (E,))``; episode e draws from
    ``default_rng((seed, e))``, so it starts alike in every command set. ``start_pose``
    ``(E, 3)`` (x, y, yaw) replaces the random heading and the origin. The lowest sole stands
    on the terrain under it (z = 0 without a terrain)."""
    d = mujoco.MjData(model)
    states = np.empty((episodes, mujoco.mj_stateSize(model, _FULL)))
    yaw0 = np.empty(episodes)
    for e in range(episodes):
        rng = np.random.default_rng((seed, e))
        yaw0[e] = rng.uniform(-math.pi, math.pi)
        mujoco.mj_resetDataKeyframe(model, d, model.key(DEFAULT_KEY).id)
        q = spec.default_joint_pos.copy()
        q[idx.legs] += rng.uniform(-LEG_OFFSET_RAD, LEG_OFFSET_RAD, idx.legs.size)
        d.qpos[idx.all_qadr] = q
        d.qpos[0:3] = 0.0
        if start_pose is not None:
            d.qpos[0:2], yaw0[e] = start_pose[e, :2], start_pose[e, 2]
        d.qpos[3:7] = _yaw_quat(np.array(yaw0[e]))
        d.qvel[:] = 0.0
        mujoco.mj_kinematics(model, d)
        soles = np.stack([d.site_xpos[s] for s in idx.soles])
        ground = terrain.height_at(soles[:, :2]) if terrain is not None else np.zeros(2)
        d.qpos[2] = float(np.max(ground - soles[:, 2]))  # the lowest sole on the ground
        mujoco.mj_getState(model, d, states[e], _FULL)
    return states, yaw0


@dataclass
class Episodes:
    """The batch of episodes of one command set while it runs (numpy unless noted)."""

    state: np.ndarray
    """Full-physics states. Shape: (E, nstate)."""
    gait: GaitState
    """Gait state (torch, float32)."""
    ref: Reference
    """Reference at the current gait state (torch, float32)."""
    last_action: np.ndarray
    """Shape: (E, n_a), float32."""
    fallen: np.ndarray
    """Shape: (E,), bool."""
    fall_step: np.ndarray
    """Control step count at the fall (n_steps if none). Shape: (E,)."""
    sole_pos: np.ndarray
    """Measured sole positions (left, right). Shape: (E, 2, 3)."""
    sole_yaw: np.ndarray
    """Measured sole yaws (left, right). Shape: (E, 2)."""


class Deployment:
    """One exported policy deployed in a MuJoCo scene: the model, the ONNX session, the joint
    index and a physics thread pool, shared by every batch of episodes run on it.

    Args:
        spec: The interface (:func:`load_interface`).
        nthread: Physics threads of :meth:`physics`.
        model: The scene (default: the flat plane of :func:`scene_model`); any model from
            :func:`~training.backends.model.build_model` with extra geoms (e.g. obstacles) works.
        terrain: The scene's terrain as the deployment sees it (None: the plane z = 0): the
            height scan, the terrain-consistent reference, standing starts and falls read it.
    """

    def __init__(self, spec: PolicySpec, nthread: int = 1, model: mujoco.MjModel | None = None,
                 terrain: SceneTerrain | None = None):  # fmt: skip
        self.spec = spec
        self.terrain = terrain
        if terrain is not None and model is None:
            raise ConfigError("a deployment on a terrain needs the scene model with that terrain")
        consistent = spec.reference_kind == "terrain_consistent"
        if consistent and terrain is not None and terrain.index is None:
            raise ConfigError("a terrain-consistent policy needs the terrain's foothold index")
        self.model = scene_model(spec.physics_dt) if model is None else model
        self.idx = _index(spec, self.model)
        self.sess = _session(spec.onnx_path)
        _check_session(spec, self.sess)
        self.soles = _Soles(self.model, self.idx.soles)
        self.nthread = max(1, nthread)
        self.pool = rollout.Rollout(nthread=self.nthread)
        self.datas = [mujoco.MjData(self.model) for _ in range(self.nthread)]
        self.nq, self.nv = self.model.nq, self.model.nv
        self._base: tuple[Reference, np.ndarray] | None = None

    def close(self) -> None:
        """Stop the physics threads."""
        self.pool.close()

    def qpos(self, state: np.ndarray) -> np.ndarray:
        return state[:, 1 : 1 + self.nq]

    def qvel(self, state: np.ndarray) -> np.ndarray:
        return state[:, 1 + self.nq : 1 + self.nq + self.nv]

    def base(self, ref: Reference) -> np.ndarray:
        """:func:`_base_targets` of ``ref``, computed once per reference (the observation and
        the next targets share it)."""
        if self._base is None or self._base[0] is not ref:
            self._base = (ref, _base_targets(self.spec, self.idx, ref))
        return self._base[1]

    def obs(self, ep: Episodes, command: np.ndarray) -> np.ndarray:
        s = ep.state
        return _observe(self.spec, self.idx, self.qpos(s), self.qvel(s),
                        ep.gait.phase_time.numpy(), ep.gait.stance_left.numpy(),
                        ep.last_action, command, self.base(ep.ref), self.terrain)  # fmt: skip

    def reference(self, command: torch.Tensor, gait: GaitState) -> Reference:
        """:func:`policy_reference` on this deployment's terrain."""
        return policy_reference(self.spec, command, gait, self.terrain)

    def ground(self, xy_w: np.ndarray) -> np.ndarray:
        """Terrain height under world points (0 on the plane). Shape: (..., 2) -> (...)."""
        if self.terrain is None:
            return np.zeros(xy_w.shape[:-1])
        return self.terrain.height_at(xy_w)

    def act(self, obs: np.ndarray) -> np.ndarray:
        a = self.sess.run(["actions"], {"proprio": obs})[0]
        return np.clip(a, -self.spec.action_clip, self.spec.action_clip).astype(np.float32)

    def targets(self, action: np.ndarray, ref: Reference) -> np.ndarray:
        return _targets(self.spec, self.idx, action, self.base(ref))

    def physics(self, ep: Episodes, ctrl: np.ndarray, frozen: np.ndarray | None = None) -> None:
        """``decimation`` steps of the live episodes (not fallen, not ``frozen`` (E,)); a fall
        at any physics step freezes it."""
        live = np.flatnonzero(~ep.fallen if frozen is None else ~ep.fallen & ~frozen)
        if live.size == 0:
            return
        n = self.spec.decimation
        out = np.empty((live.size, n, ep.state.shape[1]))
        ctrl_seq = np.repeat(ctrl[live, None], n, axis=1)
        self.pool.rollout([self.model] * live.size, self.datas, ep.state[live], ctrl_seq,
                          nstep=n, state=out, skip_checks=True)  # fmt: skip
        ep.state[live] = out[:, -1]
        qpos = out[:, :, 1 : 1 + self.nq]
        low = qpos[:, :, 2] - self.ground(qpos[:, :, :2]) < self.spec.fall_height_m
        tilted = _cos_tilt(qpos[:, :, 3:7]) < math.cos(self.spec.max_tilt_rad)
        bad = ~np.isfinite(out[:, -1]).all(axis=-1)
        ep.fallen[live] = (low | tilted).any(axis=1) | bad

    def advance(self, ep: Episodes, command: torch.Tensor, action: np.ndarray,
                stepped) -> np.ndarray:  # fmt: skip
        """Steps 3-4 after the physics: the measured soles of the episodes ``stepped``, the gait
        clock (a stance switch takes the measured swing sole), the reference at ``command``
        (Shape: (E, 3), float32) and ``last_action``. Returns the swing sole (E, 3)."""
        spec = self.spec
        qpos = self.qpos(ep.state)
        self.soles(qpos, ep.sole_pos, ep.sole_yaw, stepped)
        sole_pos, sole_yaw = ep.sole_pos, ep.sole_yaw
        ar = np.arange(qpos.shape[0])
        swing = ep.gait.stance_left.numpy().astype(np.int64)  # left stance: the right swings
        ep.gait = ep.gait.advance(
            spec.control_dt, spec.reference,
            torch.from_numpy(sole_pos[ar, swing].astype(np.float32)),
            torch.from_numpy(sole_yaw[ar, swing].astype(np.float32)),
        )  # fmt: skip
        ep.ref = self.reference(command, ep.gait)
        ep.last_action = action
        return sole_pos[ar, ep.gait.stance_left.numpy().astype(np.int64)]


def _velocity_metrics(xy: np.ndarray, yaw: np.ndarray, ok: np.ndarray, cmd, steps_per_cycle: int,
                      first: int, cycle_s: float):  # fmt: skip
    """Cycle-averaged velocities of the episodes ``ok``: ``(abs_err (3,), mean (3,), count)``.

    Args:
        xy: Pelvis xy per control step. Shape: (N + 1, E, 2).
        yaw: Unwrapped pelvis yaw. Shape: (N + 1, E).
    """
    n = xy.shape[0] - 1
    starts = np.arange(first, n - steps_per_cycle + 1, steps_per_cycle)
    if starts.size == 0 or not ok.any():
        nan = (math.nan,) * 3
        return nan, nan, 0
    s, e = starts, starts + steps_per_cycle
    d = xy[e][:, ok] - xy[s][:, ok]  # (C, E_ok, 2)
    c, si = np.cos(yaw[s][:, ok]), np.sin(yaw[s][:, ok])
    vx = (c * d[..., 0] + si * d[..., 1]) / cycle_s
    vy = (-si * d[..., 0] + c * d[..., 1]) / cycle_s
    wz = (yaw[e][:, ok] - yaw[s][:, ok]) / cycle_s
    v = np.stack([vx, vy, wz], axis=-1).reshape(-1, 3)
    err = np.abs(v - np.asarray(cmd)).mean(0)
    return tuple(err.tolist()), tuple(v.mean(0).tolist()), int(starts.size)


@dataclass
class _Trace:
    """Per-control-step measurements of every episode of a command set."""

    xy: np.ndarray
    """Pelvis xy. Shape: (N + 1, E, 2)."""
    yaw: np.ndarray
    """Pelvis yaw (wrapped). Shape: (N + 1, E)."""
    errs: np.ndarray
    """Swing-sole and pelvis position errors against the reference (m). Shape: (N, E, 2)."""

    @staticmethod
    def empty(n_steps: int, E: int) -> _Trace:
        return _Trace(np.empty((n_steps + 1, E, 2)), np.empty((n_steps + 1, E)),
                      np.full((n_steps, E, 2), np.nan))  # fmt: skip

    def pose(self, k: int, qpos: np.ndarray) -> None:
        self.xy[k], self.yaw[k] = qpos[:, :2], _yaw(qpos[:, 3:7])


def start_episodes(
    dep: Deployment,
    command: torch.Tensor,
    seed: int,
    n_steps: int = 0,
    start_pose: np.ndarray | None = None,
) -> tuple[Episodes, np.ndarray]:
    """Standing starts of E episodes (module docstring) and their gait state and reference.

    Args:
        dep: The deployment.
        command: The first SE(2) command of each episode. Shape: (E, 3), float32.
        seed: Seed of the start poses (heading, leg offsets); episode e uses ``(seed, e)``.
        n_steps: Episode length in control steps (the fall step of episodes that do not fall).
        start_pose: Pelvis ``(x, y, yaw)`` per episode (None: the origin, a random heading).
            Shape: (E, 3).

    Returns:
        ``(episodes, initial yaw (E,))``.
    """
    spec, E = dep.spec, command.shape[0]
    state, yaw0 = _start_states(spec, dep.model, dep.idx, E, seed, start_pose, dep.terrain)
    gait = GaitState.standing(
        E, spec.reference,
        base_xy_w=torch.from_numpy(state[:, 1:3].astype(np.float32)),
        base_yaw_w=torch.from_numpy(yaw0.astype(np.float32)),
        ground_z_w=torch.from_numpy(dep.ground(state[:, 1:3]).astype(np.float32)),
        stance_left=torch.full((E,), spec.first_stance_left, dtype=torch.bool),
        phase_time=torch.zeros(E),
    )  # fmt: skip
    ep = Episodes(state=state, gait=gait, ref=dep.reference(command, gait),
                  last_action=np.zeros((E, spec.num_actions), np.float32),
                  fallen=np.zeros(E, bool), fall_step=np.full(E, n_steps),
                  sole_pos=np.empty((E, 2, 3)), sole_yaw=np.empty((E, 2)))  # fmt: skip
    dep.soles(state[:, 1 : 1 + dep.nq], ep.sole_pos, ep.sole_yaw, range(E))
    return ep, yaw0


def _control_step(runner: Deployment, ep: Episodes, command: torch.Tensor, obs: np.ndarray,
                  k: int, trace: _Trace) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """One control step k (the module docstring's 1-4); returns ``(a_k, swing sole (E, 3))``."""
    a = runner.act(obs)
    stepped = np.flatnonzero(~ep.fallen)
    runner.physics(ep, runner.targets(a, ep.ref))  # targets from ref_k, before the advance
    ep.fall_step[ep.fallen & (ep.fall_step > k + 1)] = k + 1
    swing_pos = runner.advance(ep, command, a, stepped)
    qpos = runner.qpos(ep.state)
    trace.errs[k, :, 0] = np.linalg.norm(swing_pos - ep.ref.swing_pos_w.numpy(), axis=-1)
    trace.errs[k, :, 1] = np.linalg.norm(qpos[:, :3] - ep.ref.com_pos_w.numpy(), axis=-1)
    trace.pose(k + 1, qpos)
    return a, swing_pos


def _summary(spec: PolicySpec, name: str, cmd, ep: Episodes, trace: _Trace, yaw0: np.ndarray,
             t_wall: float) -> CommandResult:  # fmt: skip
    dt, ok = spec.control_dt, ~ep.fallen
    n_steps = trace.errs.shape[0]
    cycle_steps = int(round(2.0 * spec.reference.T / dt))
    abs_err, mean_v, n_cycles = _velocity_metrics(
        trace.xy, np.unwrap(trace.yaw, axis=0), ok, cmd, cycle_steps,
        int(math.ceil(WARMUP_S / dt - 1e-9)), cycle_steps * dt,
    )  # fmt: skip
    heading = np.stack([np.cos(yaw0), np.sin(yaw0)], axis=-1)
    return CommandResult(
        name=name,
        command=tuple(float(c) for c in cmd),
        episodes=ep.fallen.size,
        duration_s=n_steps * dt,
        falls=int(ep.fallen.sum()),
        fall_rate=float(ep.fallen.mean()),
        abs_err_v=abs_err,
        mean_v=mean_v,
        num_cycles=n_cycles,
        swing_foot_err_m=float(trace.errs[:, ok, 0].mean()) if ok.any() else math.nan,
        com_err_m=float(trace.errs[:, ok, 1].mean()) if ok.any() else math.nan,
        forward_distance_m=float(((trace.xy[-1] - trace.xy[0]) * heading).sum(-1).mean()),
        survival_time_s=float(ep.fall_step.mean() * dt),
        wall_s=time.perf_counter() - t_wall,
    )


def _run_command(runner: Deployment, name: str, cmd, episodes: int, duration_s: float, seed: int,
                 record: bool) -> tuple[CommandResult, Recording | None]:  # fmt: skip
    t_wall = time.perf_counter()
    n_steps = int(round(duration_s / runner.spec.control_dt))
    command = torch.tensor(cmd, dtype=torch.float32).expand(episodes, 3).contiguous()
    ep, yaw0 = start_episodes(runner, command, seed, n_steps)
    trace = _Trace.empty(n_steps, episodes)
    trace.pose(0, runner.qpos(ep.state))
    rec = _RecordBuffer(runner, ep) if record else None
    obs = runner.obs(ep, command.numpy())
    for k in range(n_steps):
        a, swing_pos = _control_step(runner, ep, command, obs, k, trace)
        if rec is not None:
            rec.add(ep, a, swing_pos[0], (k + 1) * runner.spec.control_dt)
        obs = runner.obs(ep, command.numpy())
    result = _summary(runner.spec, name, cmd, ep, trace, yaw0, t_wall)
    return result, (rec.finish() if rec is not None else None)


class _RecordBuffer:
    """Collects the :class:`Recording` of episode 0."""

    def __init__(self, runner: Deployment, ep: Episodes) -> None:
        self.runner = runner
        swing = int(ep.gait.stance_left[0])
        self.rows = {k: [] for k in ("time", "qpos", "ref_com_pos_w", "ref_swing_pos_w",
                                     "swing_sole_pos_w", "stance_left", "phase_time")}  # fmt: skip
        self.actions: list[np.ndarray] = []
        self._row(ep, ep.sole_pos[0, swing], 0.0)

    def _row(self, ep: Episodes, swing_sole: np.ndarray, t: float) -> None:
        r = self.rows
        r["time"].append(t)
        r["qpos"].append(self.runner.qpos(ep.state)[0].copy())
        r["ref_com_pos_w"].append(ep.ref.com_pos_w[0].numpy().copy())
        r["ref_swing_pos_w"].append(ep.ref.swing_pos_w[0].numpy().copy())
        r["swing_sole_pos_w"].append(np.asarray(swing_sole, dtype=np.float64).copy())
        r["stance_left"].append(bool(ep.gait.stance_left[0]))
        r["phase_time"].append(float(ep.gait.phase_time[0]))

    def add(self, ep: Episodes, action: np.ndarray, swing_sole: np.ndarray, t: float) -> None:
        self.actions.append(action[0].copy())
        self._row(ep, swing_sole, t)

    def finish(self) -> Recording:
        arrays = {k: np.asarray(v) for k, v in self.rows.items()}
        return Recording(actions=np.asarray(self.actions), **arrays)


def evaluate(
    onnx_path: str | os.PathLike,
    commands: dict[str, tuple[float, float, float]] | None = None,
    episodes: int = 64,
    duration_s: float = 20.0,
    seed: int = 0,
    record: bool = False,
    nthread: int | None = None,
) -> EvalReport:
    """Run the exported policy on every command set and measure it.

    Args:
        onnx_path: ``policy.onnx`` (its sidecar ``policy.json`` lies next to it).
        commands: Name -> constant body-frame command ``(v_x, v_y, omega_z)`` per episode
            (default :data:`DEFAULT_COMMANDS`).
        episodes: E episodes per command set, run as one batch.
        duration_s: Episode length (s).
        seed: Seed of the start poses (heading, leg offsets); episode e uses ``(seed, e)``.
        record: Keep the per-step arrays of episode 0 (:meth:`EvalReport.save_npz`).
        nthread: Physics threads (default: the CPU count, at most E).

    Returns:
        The :class:`EvalReport`.
    """
    if episodes < 1 or duration_s <= 0:
        raise ConfigError(f"need episodes >= 1 and duration_s > 0, got {episodes}, {duration_s}")
    spec = load_interface(onnx_path)
    commands = DEFAULT_COMMANDS if commands is None else commands
    t0 = time.perf_counter()
    runner = Deployment(spec, min(nthread or os.cpu_count() or 1, episodes))
    report = EvalReport(policy=str(onnx_path), variant=spec.variant, results=[])
    try:
        with torch.inference_mode():
            for name, cmd in commands.items():
                if len(cmd) != 3:
                    raise ConfigError(f"command {name!r} must be (v_x, v_y, omega_z), got {cmd}")
                res, rec = _run_command(runner, name, cmd, episodes, duration_s, seed, record)
                report.results.append(res)
                if rec is not None:
                    report.recordings[name] = rec
    finally:
        runner.close()
    report.wall_s = time.perf_counter() - t0
    return report


def parse_commands(text: str | None) -> dict[str, tuple[float, float, float]]:
    """Command sets from ``"vx0.3,wz+0.5"`` (names of :data:`DEFAULT_COMMANDS`) or explicit
    ``"vx:vy:wz"`` triples; None: all defaults."""
    if not text:
        return dict(DEFAULT_COMMANDS)
    out = {}
    for item in (s.strip() for s in text.split(",") if s.strip()):
        if item in DEFAULT_COMMANDS:
            out[item] = DEFAULT_COMMANDS[item]
            continue
        try:
            vals = tuple(float(v) for v in item.split(":"))
        except ValueError:
            vals = ()
        if len(vals) != 3:
            raise ConfigError(
                f"unknown command set {item!r}: use one of {sorted(DEFAULT_COMMANDS)} or vx:vy:wz"
            )
        out[item] = vals
    return out
