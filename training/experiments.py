"""The short, comparable runs that chose the CPU walking recipe (docs/training.md table).

Each experiment is a named change of its parent's config: the fields it lists and nothing
else (tests/test_experiments.py holds every one to that). The chain starts from the recipe
with its rewards, action offset and PPO extensions set back to the package defaults
(``paper_rewards``: Bryson-scaled CLF, -10 at a fall, 29 driven joints, init std 1.0) and adds
one change per step until it is :func:`training.config.cpu_walk` again (``mirror_loss``, the
recipe itself). Physics, commands, pushes and networks are the recipe's in every run, and every
run gets the same env-step budget and seed, so the table compares settings, not luck or run
length::

    torchref-train --variant cpu_walk --experiment paper_rewards --max-iterations 120 \
        --log-dir logs/exp
    python -m training.experiments --runs logs/exp   # the table from the runs' scalars
"""

from __future__ import annotations

import argparse
import copy
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torchref.clf import scaled_clf_config
from torchref.exceptions import ConfigError
from training.config import TrainConfig, cpu_walk, get_path, set_path
from training.run_scalars import export_scalars


@dataclass(frozen=True)
class Experiment:
    """A named change of a parent experiment's config (or of the recipe's)."""

    name: str
    """The run's name (``--experiment NAME``, its log folder)."""
    parent: str | None
    """The experiment this one changes; None: :func:`training.config.cpu_walk` itself."""
    changes: Mapping[str, Any]
    """Dotted config field -> its value in this experiment (a copy is set, so a dataclass
    value is never shared between configs)."""
    summary: str
    """What the change is, for the docs table."""

    def apply(self, cfg: TrainConfig) -> None:
        """Change ``cfg`` (the recipe's config) into this experiment's, parents first."""
        if self.parent is not None:
            EXPERIMENTS[self.parent].apply(cfg)
        for path, value in self.changes.items():
            set_path(cfg, path, copy.deepcopy(value))

    def config(self) -> TrainConfig:
        """This experiment's config, built from the recipe."""
        cfg = cpu_walk()
        self.apply(cfg)
        return cfg


_R = "env.rewards."


def _package_defaults(*paths: str) -> dict[str, Any]:
    """The fields' values in a default :class:`~training.config.TrainConfig`."""
    base = TrainConfig()
    return {path: get_path(base, path) for path in paths}


_CHAIN = (
    Experiment("paper_rewards", None, _package_defaults(
        *(_R + f for f in ("clf", "termination", "joint_limits", "stance_pos", "stance_vel",
                           "contact_schedule", "track_lin_vel", "track_yaw_rate",
                           "track_heading")),
        "env.actuated_joints", "env.action_offset", "policy.init_std", "ppo.symmetry",
        "ppo.mirror_loss_coeff",
    ), "the package's reward defaults (Bryson-scaled CLF, -10 at a fall, no stance, contact or "
       "velocity terms), 29 joints from the default pose, std 1.0, no mirror"),
    Experiment("scaled_clf", "paper_rewards", {
        _R + "clf": scaled_clf_config(), _R + "termination": 0.0,
    }, "+ self-scaled CLF, no fall penalty"),
    Experiment("stance_legs", "scaled_clf", {
        _R + "stance_pos": 2.0, _R + "stance_vel": 2.0, "env.actuated_joints": "legs",
        "policy.init_std": 0.5,
    }, "+ stance-foot terms, 12 legs driven, std 0.5"),
    Experiment("symmetry", "stance_legs", {"ppo.symmetry": True},
               "+ mirror augmentation of the PPO batches"),
    Experiment("velocity_terms", "symmetry", {
        _R + "track_lin_vel": 5.0, _R + "track_yaw_rate": 1.0,
    }, "+ velocity kernels (v_xy 5.0, yaw rate 1.0, sigma 0.5)"),
    Experiment("swing_lift", "velocity_terms", {
        _R + "contact_schedule": 3.0, _R + "clf.swing_foot.eta_max": 0.1,
        _R + "joint_limits": -1.0,
    }, "+ contact schedule 3.0, swing-foot eta_max 0.1, joint-limit penalty -1"),
    Experiment("feedforward", "swing_lift", {"env.action_offset": "reference"},
               "+ actions as residuals on the reference's leg IK"),
    Experiment("heading", "feedforward", {_R + "track_heading": 4.0},
               "+ integrated-heading kernel (4.0, sigma 0.25)"),
    Experiment("mirror_loss", "heading", {"ppo.mirror_loss_coeff": 1.0},
               "+ rsl-rl's mirror loss (1.0): the recipe, `cpu_walk`"),
)  # fmt: skip

EXPERIMENTS: dict[str, Experiment] = {x.name: x for x in _CHAIN}
"""Experiment name -> :class:`Experiment`, in the order they build the recipe up."""

RECIPE_EXPERIMENT = "mirror_loss"
"""The experiment whose config is :func:`training.config.cpu_walk`."""


def experiment(name: str) -> Experiment:
    """The named experiment.

    Raises:
        ConfigError: An unknown name.
    """
    if name not in EXPERIMENTS:
        raise ConfigError(f"unknown experiment {name!r}; one of {list(EXPERIMENTS)}")
    return EXPERIMENTS[name]


TABLE_TAGS = {
    "clf_r_per_step": "/clf/r_per_step",
    "episode_length_s": "Train/mean_episode_length",
    "vel_xy_err_mps": "/tracking/vel_xy_mps",
    "yaw_rate_err_radps": "/tracking/yaw_rate_radps",
    "swing_foot_err_m": "/tracking/swing_foot_m",
    "pelvis_err_m": "/tracking/pelvis_m",
}
"""Table columns and the tensorboard tag each is read from. ``clf_r_per_step`` (the sum over the
three objectives of ``w1 r_V + w2 r_Vdot`` per control step) compares runs with the same CLF
scaling only; the tracking errors and the episode length compare every run."""


def _tag(scalars: dict, tag: str) -> list:
    """A tag's rows whatever prefix rsl-rl's logger put in front of it."""
    for name, rows in scalars.items():
        if name == tag or name.endswith(tag):
            return rows
    return []


def summarize_run(run_dir: Path, last_fraction: float = 0.1, control_dt: float = 0.02) -> dict:
    """Table row of a run: the mean of each column over its last tenth of iterations."""
    scalars = export_scalars(run_dir)
    row = {}
    for col, tag in TABLE_TAGS.items():
        vals = [v for _, v in _tag(scalars, tag)]
        k = max(1, int(last_fraction * len(vals)))
        mean = sum(vals[-k:]) / k if vals else float("nan")
        row[col] = mean * control_dt if col == "episode_length_s" else mean
    summary = run_dir / "summary.json"
    if summary.is_file():
        s = json.loads(summary.read_text())
        row["env_steps"] = s["env_steps"]
        row["env_steps_per_s"] = s.get("steady_env_steps_per_s") or s["env_steps_per_s"]
    return row


def table(runs_root: Path) -> str:
    """Markdown table over the experiment folders under ``runs_root``."""
    cols = ["env_steps", *TABLE_TAGS, "env_steps_per_s"]
    lines = ["| experiment | " + " | ".join(cols) + " |", "|" + " --- |" * (len(cols) + 1)]
    for name in EXPERIMENTS:
        run = runs_root / name
        if not run.is_dir():
            continue
        r = summarize_run(run)
        cells = [f"{r.get(c, float('nan')):.4g}" if c != "env_steps" else f"{r.get(c, 0):,}"
                 for c in cols]  # fmt: skip
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def definitions() -> str:
    """Markdown table of the experiments: name, parent and the fields each one changes."""
    lines = [
        "| experiment | parent | change | fields (`env.rewards.` left out) |",
        "| --- | --- | --- | --- |",
    ]
    for x in EXPERIMENTS.values():
        fields = ", ".join(f"`{p.removeprefix(_R)}`" for p in x.changes)
        lines.append(f"| `{x.name}` | {x.parent or '(recipe)'} | {x.summary} | {fields} |")
    return "\n".join(lines)


def main() -> None:
    """Print the experiments table of a runs folder (or, with --list, their definitions)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=Path("logs/exp"))
    ap.add_argument("--list", action="store_true", help="print the definitions instead")
    args = ap.parse_args()
    print(definitions() if args.list else table(args.runs))


if __name__ == "__main__":
    main()
