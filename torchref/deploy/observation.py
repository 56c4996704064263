"""Observations and joint targets of a deployed policy, from its sidecar's layout alone.

Every observation term is built by the name the sidecar gives it, with the torchref functions
the training env's terms call (:mod:`torchref.proprio`, :func:`torchref.terrain.scan.height_scan`),
and the zero-action and joint targets with :func:`torchref.feedforward.zero_action_targets` and
:func:`~torchref.feedforward.driven_targets`, so a deployment checks the exported interface and
computes what the env computed. The reference is the one the sidecar names
(:func:`policy_reference`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from torchref import proprio
from torchref.consistency import consistent_reference
from torchref.deploy.interface import ObsTerm, PolicySpec, SceneTerrain
from torchref.exceptions import ConfigError
from torchref.feedforward import FeedforwardConfig, driven_targets, zero_action_targets
from torchref.gait import GaitState
from torchref.kinematics import G1Kinematics
from torchref.reference import Reference, flat_reference
from torchref.robots import g1
from torchref.terrain.scan import HeightScanSpec, height_scan

_LEG_WORDS = ("hip", "knee", "ankle")


@dataclass(frozen=True)
class JointIndex:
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


def joint_index(spec: PolicySpec, model: mujoco.MjModel) -> JointIndex:
    """The addresses of the sidecar's joints in ``model``.

    Raises:
        ConfigError: The sidecar's hinges are not the model's actuated hinges.
    """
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
    return JointIndex(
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


# Each term maps the inputs of :func:`observe` (float64 tensors qpos, qvel, default,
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


def observe(spec: PolicySpec, idx: JointIndex, qpos, qvel, phase_time, stance_left, last_action,
             command, base, terrain: SceneTerrain | None = None) -> np.ndarray:  # fmt: skip
    """The ``proprio`` vector of B states from numpy inputs (:func:`observation` builds them
    from MjData): ``qpos`` (B, nq), ``qvel`` (B, nv), the gait's ``phase_time`` (B,) and
    ``stance_left`` (B,), ``last_action`` (B, n_a), ``command`` (B, 3) and the zero-action
    targets ``base`` (B, 29). Shape: (B, n_prop), float32."""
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
        model: A model from :func:`~torchref.robots.g1_scene.build_model` (joint addresses).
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
    idx = joint_index(spec, model)
    cmd = torch.from_numpy(np.broadcast_to(_np(command), (qpos.shape[0], 3)).astype(np.float32))
    base = base_targets(spec, idx, policy_reference(spec, cmd, gait, terrain))
    return observe(spec, idx, qpos, qvel, _np(gait.phase_time), _np(gait.stance_left),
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


def base_targets(spec: PolicySpec, idx: JointIndex, ref: Reference) -> np.ndarray:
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


def actuator_controls(
    spec: PolicySpec, idx: JointIndex, action: np.ndarray, base: np.ndarray
) -> np.ndarray:
    """``data.ctrl`` of B episodes: ``base`` (the zero-action targets, (B, 29) in
    ``all_joint_names`` order) with ``action_scale * action`` (B, n_a) on the driven joints, in
    the model's actuator order. Shape: (B, nu)."""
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
    idx = joint_index(spec, model)
    return actuator_controls(spec, idx, np.atleast_2d(_np(action)), base_targets(spec, idx, ref))
