"""The short, comparable runs that chose the CPU walking recipe (docs/training.md table).

Each experiment is a change applied to :func:`training.config.cpu_walk`; every run gets the
same env-step budget and seed, so the table compares settings, not luck or run length::

    torchref-train --variant cpu_walk --experiment paper_rewards --max-iterations 120 \
        --log-dir logs/exp
    python -m training.experiments --runs logs/exp   # the table from the runs' scalars

The order builds the recipe up one change at a time, from the paper's rewards as they were
(Bryson-scaled CLF, -10 at a fall, 29 driven joints, init std 1.0) to the recipe.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path

from torchref.clf import CLFConfig
from training.config import TrainConfig
from training.run_scalars import export_scalars


def paper_rewards(cfg: TrainConfig) -> None:
    """The rewards as before the recipe: fixed CLF sigmas, -10 at a fall, no stance or velocity
    terms, all 29 joints driven with init std 1.0 (physics and networks as in the recipe)."""
    scaled_clf(cfg)
    cfg.env.rewards.clf, cfg.env.rewards.termination = CLFConfig(), -10.0


def scaled_clf(cfg: TrainConfig) -> None:
    """+ CLF rewards scaled by each Lyapunov function's size, no fall penalty."""
    stance_legs(cfg)
    cfg.env.rewards.stance_pos = cfg.env.rewards.stance_vel = 0.0
    cfg.env.actuated_joints, cfg.policy.init_std = "all", 1.0


def stance_legs(cfg: TrainConfig) -> None:
    """+ stance-foot terms, the 12 legs driven (waist and arms held), init std 0.5."""
    cfg.env.rewards.track_lin_vel = cfg.env.rewards.track_yaw_rate = 0.0


def symmetry(cfg: TrainConfig) -> None:
    """``stance_legs`` + left/right mirror augmentation of the PPO batches."""
    stance_legs(cfg)
    cfg.ppo.symmetry = True


def velocity_terms(cfg: TrainConfig) -> None:
    """``stance_legs`` + velocity-tracking kernels beside the CLF pelvis objective at the first
    stage's weights (v_xy 1.0, yaw rate 0.5, sigma 0.5); :func:`training.config.cpu_walk` now
    uses the second stage's sharper ones (docs/training.md, "The long run")."""
    r = cfg.env.rewards
    r.track_lin_vel, r.track_yaw_rate, r.track_sigma, r.track_yaw_sigma = 1.0, 0.5, 0.5, 0.5


def long_run_recipe(cfg: TrainConfig) -> None:
    """The recipe the four-stage long run ended with (contact schedule 6.0, stance hold 2.0,
    swing-foot ``eta_max`` 0.1, velocity kernels at sigma 0.25), actions offset from the
    default pose."""
    cfg.env.action_offset = "default"
    cfg.env.rewards.track_sigma = cfg.env.rewards.track_yaw_sigma = 0.25


def feedforward(cfg: TrainConfig) -> None:
    """``long_run_recipe`` + actions offset from the reference's leg IK
    (``action_offset="reference"``), which the policy also observes."""
    long_run_recipe(cfg)
    cfg.env.action_offset = "reference"


EXPERIMENTS: dict[str, Callable[[TrainConfig], None]] = {
    "paper_rewards": paper_rewards,
    "scaled_clf": scaled_clf,
    "stance_legs": stance_legs,
    "symmetry": symmetry,
    "velocity_terms": velocity_terms,
    "long_run_recipe": long_run_recipe,
    "feedforward": feedforward,
}
"""Experiment name -> change of the ``cpu_walk`` config."""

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


def main() -> None:
    """Print the experiments table of a runs folder."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=Path("logs/exp"))
    print(table(ap.parse_args().runs))


if __name__ == "__main__":
    main()
