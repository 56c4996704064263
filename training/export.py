"""ONNX export of the trained actors, with a JSON sidecar describing the deployment interface.

The exported graph takes two inputs, ``proprio`` ``(B, n_prop)`` (the actor's 1-D observation
groups concatenated in layout order, already noised/scaled as in training) and ``depth``
``(B, 1, 26, 30)`` (the post-processed depth image), and returns ``actions`` ``(B, n_a)``: the
deterministic (mean) action, i.e. joint-position offsets to scale by ``action_scale`` and add
to ``default_joint_pos``. Observation normalisation is inside the graph.

rsl-rl's own ``as_onnx`` wrappers assume a single 1-D input (MLP) or its CNN layout, so each
actor class here provides ``forward_tensors`` and :class:`OnnxPolicy` wraps that.
"""

from __future__ import annotations

import copy
import json
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from torchref.exceptions import CheckpointError, ShapeError


class OnnxPolicy(nn.Module):
    """Export wrapper: ``(proprio, depth) -> actions`` of a copy of the actor (CPU, eval)."""

    def __init__(self, actor: nn.Module) -> None:
        super().__init__()
        if not hasattr(actor, "forward_tensors"):
            raise ShapeError(f"{type(actor).__name__} has no forward_tensors(proprio, depth)")
        self.actor = copy.deepcopy(actor).to("cpu").eval()
        self.proprio_dim = int(actor.proprio_dim)
        self.depth_shape = tuple(actor.image_shapes[0]) if actor.image_shapes else None

    def forward(self, proprio: torch.Tensor, *depth: torch.Tensor) -> torch.Tensor:
        return self.actor.forward_tensors(proprio, *depth)

    @property
    def input_names(self) -> list[str]:
        """``["proprio", "depth"]``, or ``["proprio"]`` for an actor without the image."""
        return ["proprio", "depth"] if self.depth_shape else ["proprio"]

    def dummy_inputs(self, batch: int = 1) -> tuple[torch.Tensor, ...]:
        """Zero inputs of the exported shapes."""
        p = torch.zeros(batch, self.proprio_dim)
        return (p, torch.zeros(batch, *self.depth_shape)) if self.depth_shape else (p,)


@dataclass
class PolicyInterface:
    """What a deployment needs besides the network (written as the JSON sidecar).

    A deployment written from the sidecar alone (``torchref/deploy/`` is one) reproduces the
    training observations: every ``proprio`` term carries its size, scale, frame and formula.
    """

    joint_names: list[str]
    """Joints the policy drives, in action order."""
    default_joint_pos: list[float]
    """Default pose in rad of every hinge in ``all_joint_names`` order (older sidecars: of the
    driven joints); the action is an offset from it."""
    action_scale: float | list[float]
    """Joint target = default + action_scale * action (one value or one per driven joint)."""
    kp: list[float]
    """PD position gains per hinge (N m / rad), ``all_joint_names`` order."""
    kd: list[float]
    """PD damping per hinge (N m s / rad)."""
    control_dt: float
    """Policy period in seconds (0.02 for 50 Hz)."""
    observation_layout: list[dict]
    """``proprio`` terms in order: ``{"name", "size", "scale", "frame", "formula", "mirror"}``."""
    depth: dict = field(default_factory=dict)
    """Depth input: shape, intrinsics, clipping, offset and scale of the post-processing."""
    variant: str = ""
    """Training variant name."""
    all_joint_names: list[str] = field(default_factory=list)
    """Every hinge in MuJoCo qpos / actuator order."""
    physics_dt: float = 0.005
    """Physics step the policy was trained with (s)."""
    decimation: int = 4
    """Physics steps per control step."""
    action_clip: float = 10.0
    """Raw actions are clipped to +-this before scaling (and as ``last_action``)."""
    held_joints: dict = field(default_factory=dict)
    """Joints the policy does not drive and how they are held: ``names``, ``rule``,
    ``arm_pitch_joints``."""
    gait: dict = field(default_factory=dict)
    """Gait clock: ``T``, ``first_stance_left`` (which foot stands first from a standing
    start) and the ``clock`` rule."""
    reference: dict = field(default_factory=dict)
    """The ``torchref.reference.ReferenceConfig`` fields of the training reference."""
    terminations: dict = field(default_factory=dict)
    """``fall_height_m`` and ``max_tilt_rad`` the env terminated episodes at."""
    action_offset: dict = field(default_factory=dict)
    """What a zero action means: ``{"kind": "default"}`` (the default pose) or
    ``{"kind": "reference", "iterations": k, "rule": ...}``: the leg hinges' zero-action target
    is ``torchref.feedforward.reference_leg_joints`` of the reference (k LM iterations)."""
    reference_source: dict = field(default_factory=lambda: {"kind": "flat"})
    """The reference the policy was trained on: ``{"kind": "flat"}`` or ``{"kind":
    "terrain_consistent", "consistency": ConsistencyConfig fields, "terrain_input": ...}`` (a
    deployment that cannot build the kind must refuse the policy)."""


def export_onnx(
    actor: nn.Module, path: str | os.PathLike, interface: PolicyInterface | None = None
) -> Path:
    """Export ``actor`` to ONNX at ``path`` (plus ``path`` with ``.json`` if ``interface``).

    Files are written to a temporary name and renamed, so a reader never sees a partial file.

    Args:
        actor: A :class:`~training.networks.DepthMLPModel` or
            :class:`~training.networks.CrossAttentionModel`.
        path: Output ``.onnx`` path.
        interface: Deployment description for the sidecar.

    Returns:
        The ONNX path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    wrapper = OnnxPolicy(actor)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".onnx.tmp")
    os.close(fd)
    try:
        torch.onnx.export(
            wrapper,
            wrapper.dummy_inputs(),
            tmp,
            input_names=wrapper.input_names,
            output_names=["actions"],
            dynamic_axes={n: {0: "batch"} for n in [*wrapper.input_names, "actions"]},
            opset_version=18,
            dynamo=False,
        )
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    if interface is not None:
        write_json_atomic(path.with_suffix(".json"), interface.__dict__)
    return path


def write_json_atomic(path: Path, obj: dict) -> None:
    """Write JSON through a temporary file and ``os.replace``."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".json.tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(obj, f, indent=2)
    os.replace(tmp, path)


def onnx_actions(
    path: str | os.PathLike, proprio: np.ndarray, depth: np.ndarray | None = None
) -> np.ndarray:
    """Run an exported policy with onnxruntime (CPU).

    Args:
        path: The ``.onnx`` file.
        proprio: Shape: (B, n_prop), float32.
        depth: Shape: (B, 1, H, W), float32 (None for an actor without the image).

    Returns:
        Actions. Shape: (B, n_a).
    """
    import onnxruntime as ort

    if not Path(path).is_file():
        raise CheckpointError(f"no ONNX file at {path}")
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feeds = {"proprio": proprio.astype(np.float32)}
    if depth is not None:
        feeds["depth"] = depth.astype(np.float32)
    return sess.run(["actions"], feeds)[0]


def layout_entries(names: Sequence[str], sizes: Sequence[int], scales: Sequence) -> list[dict]:
    """``observation_layout`` entries from parallel name/size/scale lists."""
    return [
        {"name": n, "size": int(s), "scale": sc if isinstance(sc, float) else list(sc)}
        for n, s, sc in zip(names, sizes, scales)
    ]
