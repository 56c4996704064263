"""``torchref-export``: a checkpoint's actor to ONNX plus the JSON deployment sidecar.

Example::

    torchref-export --checkpoint logs/ours/model_1500.pt --out policy.onnx
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

from torchref.cli import run_cli
from torchref.robots import g1
from training.export import PolicyInterface, export_onnx
from training.policy_io import load_actor


@dataclass
class ExportArgs:
    """Command line of ``torchref-export``."""

    checkpoint: str
    """Checkpoint (model_<it>.pt) to export."""
    out: str = "policy.onnx"
    """Output ONNX path (the sidecar is the same path with .json)."""


HELD_RULE = (
    "target = default_joint_pos, except the shoulder pitch joints when held: "
    "arm_pitch of the reference (reference_source) at the gait state of the step "
    "(left = arm_pitch[:, 0], right = arm_pitch[:, 1])"
)
CLOCK_RULE = (
    "phase_time starts at 0 from standing; each control step phase_time += control_dt; when it "
    "reaches T it wraps (phase_time -= T) and the stance side flips; the swing sole's measured "
    "position and yaw become the new stance foot. The observation of step k is taken after the "
    "advance that followed step k-1's physics."
)


def interface_of(env, cfg) -> PolicyInterface:
    """The deployment sidecar of an env and its run config."""
    oc, e = cfg.env.observations, cfg.env
    driven = list(env.actuated_joint_names)
    names = list(env.info.joint_names)
    return PolicyInterface(
        joint_names=driven,
        default_joint_pos=env.default_joint_pos.tolist(),
        action_scale=env.action_scale.tolist(),
        kp=env.kp.tolist(),
        kd=env.kd.tolist(),
        control_dt=e.control_dt,
        observation_layout=env.policy_layout(),
        depth={
            "shape": [1, *g1.CAMERA_IMAGE_HW],
            "enabled": oc.depth,
            "update_every_control_steps": oc.depth_every,
        },
        variant=cfg.variant,
        all_joint_names=names,
        physics_dt=e.sim.physics_dt,
        decimation=e.sim.decimation,
        action_clip=e.action_clip,
        held_joints={
            "names": [j for j in names if j not in driven],
            "rule": HELD_RULE,
            "arm_pitch_joints": list(g1.SHOULDER_PITCH_JOINTS),
        },
        gait={"T": float(e.reference.T), "first_stance_left": False, "clock": CLOCK_RULE},
        reference={k: _plain(v) for k, v in dataclasses.asdict(env.cfg.reference).items()},
        terminations={"fall_height_m": e.fall_height_m, "max_tilt_rad": e.max_tilt_rad},
        action_offset=_action_offset(e),
        reference_source=reference_source(e, env.consistency),
    )


TERRAIN_INPUT = (
    "the terrain under the robot as a height field (torchref.terrain.HeightField) and its foothold "
    "polygons, shrunk inward by consistency.foothold_margin_m (torchref.terrain.index."
    "FootholdIndex; the generator's edge_margin_m); in simulation both come from the scene's "
    "own terrain description; a robot would build them from an elevation map of its camera "
    "(heights, and planar patches for the footholds)"
)
REFERENCE_RULE = (
    "ref = torchref.consistency.consistent_reference(command, gait, ReferenceConfig(**reference), "
    "index, ConsistencyConfig(**consistency)) for kind 'terrain_consistent' (on the plane it "
    "equals the flat reference), torchref.reference.flat_reference(command, gait, "
    "ReferenceConfig(**reference)) for kind 'flat'"
)


def reference_source(e, consistency) -> dict:
    """The sidecar's ``reference_source``: which reference the policy was trained on (its
    feedforward, held arms and observations read it; the reward's may differ,
    ``EnvConfig.policy_reference``) and what it needs at run time."""
    consistent = e.consistent_reference and e.policy_reference == "reward"
    kind = "terrain_consistent" if consistent else "flat"
    out = {"kind": kind, "rule": REFERENCE_RULE}
    if kind == "terrain_consistent":
        out["consistency"] = {k: _plain(v) for k, v in dataclasses.asdict(consistency).items()}
        out["terrain_input"] = TERRAIN_INPUT
        out["trained_on"] = e.terrain.kind
    return out


FEEDFORWARD_RULE = (
    "leg hinges (torchref.robots.g1.JOINT_NAMES[:12]) at zero action: "
    "torchref.feedforward.reference_leg_joints(G1Kinematics(float32), ref, "
    "FeedforwardConfig(iterations)) with ref the reference of reference_source; driven target = "
    "that + action_scale * action"
)


def _action_offset(e) -> dict:
    if e.action_offset == "default":
        return {"kind": "default"}
    return {"kind": "reference", "iterations": e.feedforward.iterations, "rule": FEEDFORWARD_RULE}


def _plain(v):
    """JSON-able form of a ReferenceConfig value (floats, tuples, 0-d tensors)."""
    if hasattr(v, "tolist"):
        return v.tolist()
    return list(v) if isinstance(v, tuple) else v


def export_checkpoint(checkpoint: str, out: str) -> Path:
    """Export the actor of ``checkpoint`` to ``out`` (+ ``.json``)."""
    actor, env, cfg = load_actor(checkpoint)
    path = export_onnx(actor, out, interface_of(env, cfg))
    env.close()
    return path


def main() -> None:
    """Console entry point: a project error ends in one line and exit status 2."""
    run_cli("torchref-export", _main)


def _main() -> None:
    import tyro

    args = tyro.cli(ExportArgs)
    path = export_checkpoint(args.checkpoint, args.out)
    print(json.dumps({"onnx": str(path), "sidecar": str(path.with_suffix(".json"))}))


if __name__ == "__main__":
    main()
