"""Deployment of an exported policy (``policy.onnx`` + its ``policy.json`` sidecar) in plain
MuJoCo, written from the sidecar alone: it imports nothing of ``training/``, so a robot's
deployment code, the sim-to-sim checks (``torchref-eval``) and the MuJoCo navigation loop
(``torchref-navigate``) run the same code.

* :mod:`torchref.deploy.interface` -- the sidecar parsed and validated (:class:`PolicySpec`),
  the terrain a deployment knows (:class:`SceneTerrain`), the ONNX session;
* :mod:`torchref.deploy.observation` -- observations, the policy's reference and joint targets;
* :mod:`torchref.deploy.loop` -- :class:`Deployment` (a policy in a scene), standing starts, the
  control step;
* :mod:`torchref.deploy.evaluation` -- flat-ground command sets (:func:`evaluate`);
* :mod:`torchref.deploy.terrain_eval` -- fixed terrains (:func:`evaluate_terrains`).

A deployment differs from the training env only where the docstring of
:mod:`torchref.deploy.loop` says so.
"""

from torchref.deploy.evaluation import (
    DEFAULT_COMMANDS,
    CommandResult,
    EvalReport,
    Recording,
    evaluate,
    parse_commands,
)
from torchref.deploy.interface import (
    ARM_PITCH_JOINTS,
    REFERENCE_KINDS,
    ObsTerm,
    PolicySpec,
    SceneTerrain,
    load_interface,
    parse_interface,
)
from torchref.deploy.loop import Deployment, Episodes, scene_model, start_episodes
from torchref.deploy.observation import joint_targets, observation, policy_reference

__all__ = [
    "ARM_PITCH_JOINTS",
    "DEFAULT_COMMANDS",
    "REFERENCE_KINDS",
    "CommandResult",
    "Deployment",
    "Episodes",
    "EvalReport",
    "ObsTerm",
    "PolicySpec",
    "Recording",
    "SceneTerrain",
    "evaluate",
    "joint_targets",
    "load_interface",
    "observation",
    "parse_commands",
    "parse_interface",
    "policy_reference",
    "scene_model",
    "start_episodes",
]
