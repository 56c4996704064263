"""``torchref-export``: a checkpoint's actor to ONNX plus the JSON deployment sidecar.

Example::

    torchref-export --checkpoint logs/ours/model_1500.pt --out policy.onnx
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from training.export import PolicyInterface, export_onnx
from training.policy_io import load_actor


@dataclass
class ExportArgs:
    """Command line of ``torchref-export``."""

    checkpoint: str
    """Checkpoint (model_<it>.pt) to export."""
    out: str = "policy.onnx"
    """Output ONNX path (the sidecar is the same path with .json)."""


def export_checkpoint(checkpoint: str, out: str) -> Path:
    """Export the actor of ``checkpoint`` to ``out`` (+ ``.json``)."""
    actor, env, cfg = load_actor(checkpoint)
    oc = cfg.env.observations
    iface = PolicyInterface(
        joint_names=list(env.info.joint_names),
        default_joint_pos=env.default_joint_pos.tolist(),
        action_scale=cfg.env.action_scale,
        kp=env.kp.tolist(),
        kd=env.kd.tolist(),
        control_dt=cfg.env.control_dt,
        observation_layout=env.policy_layout(),
        depth={
            "shape": [1, 26, 30],
            "enabled": oc.depth,
            "update_every_control_steps": oc.depth_every,
        },
        variant=cfg.variant,
    )
    path = export_onnx(actor, out, iface)
    env.close()
    return path


def main() -> None:
    """Console entry point."""
    import tyro

    args = tyro.cli(ExportArgs)
    path = export_checkpoint(args.checkpoint, args.out)
    print(json.dumps({"onnx": str(path), "sidecar": str(path.with_suffix(".json"))}))


if __name__ == "__main__":
    main()
