"""The deployment interface of an exported policy: its sidecar (``policy.json``) parsed and
validated into a :class:`PolicySpec`, the terrain a deployment knows (:class:`SceneTerrain`) and
the ONNX session.

A deployment of ``policy.onnx`` knows only what ``policy.json`` says: which joints the policy
drives, the default pose, the action scale, the observation terms and their formulas, the control
and physics periods, the gait clock, the reference parameters and which reference the policy was
trained on. A kind this package cannot build is refused here, when the sidecar is parsed.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from torchref.consistency import ConsistencyConfig
from torchref.exceptions import CheckpointError, ConfigError
from torchref.reference import ReferenceConfig
from torchref.terrain.heightfield import HeightField
from torchref.terrain.index import FootholdIndex
from torchref.terrain.scan import HeightScanSpec

ARM_PITCH_JOINTS = ("left_shoulder_pitch_joint", "right_shoulder_pitch_joint")
"""Held joints whose target follows the reference's ``arm_pitch`` (left, right)."""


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


def _scan_spec(entry: dict) -> HeightScanSpec:
    try:
        return HeightScanSpec.from_dict(dict(entry.get("params") or {}))
    except ConfigError as err:
        raise ConfigError(f"sidecar height_scan params: {err}") from err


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
        scan = _scan_spec(e) if name == "height_scan" else None
        if scan is not None:
            sizes[name] = scan.num_points
        if name not in sizes:
            raise ConfigError(
                f"unknown observation term {name!r} in the sidecar; this deployment knows "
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
        raise ConfigError("depth-enabled policies are out of scope of torchref.deploy")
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


def open_session(onnx_path: Path):
    """An onnxruntime CPU session of the policy (one thread).

    Raises:
        CheckpointError: onnxruntime cannot load the file.
    """
    import onnxruntime as ort

    opts = ort.SessionOptions()
    # A small MLP on one batch per control step: one thread leaves the cores to the physics.
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    try:
        return ort.InferenceSession(str(onnx_path), opts, providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime raises its own exception types
        raise CheckpointError(f"cannot load the ONNX policy {onnx_path}: {err}") from err


def check_session(spec: PolicySpec, sess) -> None:
    """The ONNX's input and output sizes against the sidecar's layout and joints.

    Raises:
        CheckpointError: A missing ``proprio`` input or ``actions`` output, or a size mismatch.
        ConfigError: A depth input (out of this package's scope).
    """
    inputs = {i.name: i.shape for i in sess.get_inputs()}
    outputs = {o.name: o.shape for o in sess.get_outputs()}
    if "depth" in inputs:
        raise ConfigError("depth-input policies are out of scope of torchref.deploy")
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
    check_session(spec, open_session(path))
    return spec
