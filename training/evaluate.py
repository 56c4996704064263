"""Policy-level evaluation in the layout of paper Table III.

For each variant's checkpoint and each terrain (flat, slopes, stairs), run the deterministic
actor in a fresh env and report the mean normed position tracking error of the swing foot and
of the CoM (pelvis) against the reference it was trained on, plus the actor's size. This is the
evaluation of the paper's depth-image variants (``ours``, ``unmod_ref``, ``ours_attn``: GPU
checkpoints), which :mod:`torchref.deploy` does not run; the shipped CPU policies get Table III
from their ONNX in plain MuJoCo (:mod:`torchref.deploy.table3`, notebook 05). Without
checkpoints, :func:`brief_train` trains a short CPU policy so the path can be exercised.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from torchref.exceptions import CheckpointError
from training import checkpoint
from training.config import TerrainSetup, variant
from training.env import G1Env
from training.policy_io import actor_for_env, config_from_checkpoint
from training.train import train

TABLE_TERRAINS: dict[str, str] = {"flat": "flat", "slopes": "slope_up", "stairs": "stairs_up"}
"""Paper Table III columns -> terrain kinds of :class:`~training.config.TerrainSetup`."""


@dataclass(frozen=True)
class TrackingResult:
    """Mean tracking errors of one policy on one terrain."""

    variant: str
    """Variant the checkpoint was trained as."""
    terrain: str
    """Table III column (``flat``, ``slopes``, ``stairs``)."""
    foot_error_m: float
    """Mean norm of the swing-sole position error, metres."""
    com_error_m: float
    """Mean norm of the CoM (pelvis) position error, metres."""
    actor_parameters: int
    """Number of actor parameters."""


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """The newest ``model_<it>.pt`` in ``run_dir``, or None when there is none."""
    try:
        return checkpoint.latest(Path(run_dir))
    except (CheckpointError, FileNotFoundError):
        return None


def evaluate_checkpoint(
    path: str | Path,
    terrain: str,
    num_envs: int = 16,
    steps: int = 250,
    num_levels: int = 3,
    device: str = "cpu",
    compile_env: bool = False,
) -> TrackingResult:
    """Run a checkpoint's actor (mean action) on one Table III terrain.

    Args:
        path: Checkpoint written by ``torchref-train``.
        terrain: ``flat``, ``slopes`` or ``stairs``.
        num_envs: Parallel envs of the evaluation.
        steps: Control steps (50 Hz); episodes that end are reset by the env.
        num_levels: Difficulty levels of the evaluation terrain (envs start on all of them).
        device: Torch device.
        compile_env: Compile the env's step (one compile per terrain; pays off for long
            evaluations only).
    """
    ckpt = checkpoint.load(path, map_location=device)
    cfg = config_from_checkpoint(ckpt)
    cfg.env.num_envs, cfg.env.device = num_envs, device
    cfg.env.sim.backend = "rollout" if device == "cpu" else cfg.env.sim.backend
    kind = TABLE_TERRAINS[terrain]
    cfg.env.terrain = TerrainSetup(kind=kind, num_levels=num_levels, max_init_level=num_levels - 1)
    cfg.env.compile = compile_env
    env = G1Env(cfg.env)
    actor = actor_for_env(ckpt, cfg, env, device)
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(steps):
            obs, _, _, _ = env.step(actor(obs))
    errors = env.tracking_summary()
    env.close()
    return TrackingResult(
        variant=cfg.variant,
        terrain=terrain,
        foot_error_m=errors["tracking_swing_foot_m"],
        com_error_m=errors["tracking_pelvis_m"],
        actor_parameters=sum(p.numel() for p in actor.parameters()),
    )


def brief_train(
    name: str, run_dir: str | Path, iterations: int, num_envs: int = 16, small_nets: bool = False
) -> Path:
    """Train a variant briefly on CPU on a small flat/slopes/stairs curriculum.

    Args:
        name: Variant (``ours``, ``unmod_ref``, ``ours_attn``).
        run_dir: Output folder of the run.
        iterations: PPO iterations.
        num_envs: Parallel envs.
        small_nets: Shrink the networks (CI only: the result exercises the code path, it
            does not reproduce the paper's networks).

    Returns:
        The checkpoint written last.
    """
    cfg = variant(name)
    cfg.env.num_envs = num_envs
    cfg.env.terrain = TerrainSetup(columns=("flat", "slope_up", "stairs_up"), num_levels=2)
    cfg.env.reference_bank_size = min(cfg.env.reference_bank_size, num_envs)
    cfg.env.sim.num_model_variants = min(cfg.env.sim.num_model_variants, num_envs)
    cfg.max_iterations = iterations
    if small_nets:
        cfg.policy.actor_hidden, cfg.policy.critic_hidden = (32, 32), (32,)
        cfg.policy.attention_head = (32, 32)
        cfg.ppo.num_steps_per_env, cfg.ppo.num_mini_batches = 4, 1
    summary = train(cfg, run_dir, quiet=True, progress=False)
    return Path(summary["checkpoint"])


@dataclass(frozen=True)
class RobustnessResult:
    """Falls of a policy in its own training env (randomisation and pushes on)."""

    episodes: int
    """Episodes run to their end (fall or time limit)."""
    falls: int
    """Episodes that ended by a fall or tilt."""
    fall_rate: float
    """falls / episodes."""
    mean_episode_s: float
    """Mean length of those episodes (s)."""


def training_env_falls(
    path: str | Path, num_envs: int = 64, episode_s: float = 20.0, device: str = "cpu"
) -> RobustnessResult:
    """Run a checkpoint's mean action in its training env, randomised as in training (model
    pool, friction, gains, masses, encoder offsets, pushes, observation noise), until every env
    has finished one episode of ``episode_s``; count the falls.

    The first episode of each env is the one scored: resets only restart finished envs, so
    each env contributes exactly one episode.
    """
    ckpt = checkpoint.load(path, map_location=device)
    cfg = config_from_checkpoint(ckpt)
    cfg.env.num_envs, cfg.env.device, cfg.env.compile = num_envs, device, False
    cfg.env.episode_s = episode_s
    env = G1Env(cfg.env)
    actor = actor_for_env(ckpt, cfg, env, device)
    done = torch.zeros(num_envs, dtype=torch.bool)
    fell = torch.zeros(num_envs, dtype=torch.bool)
    length = torch.zeros(num_envs)
    obs = env.get_observations()
    with torch.inference_mode():
        for k in range(env.max_episode_length + 1):
            obs, _, dones, extras = env.step(actor(obs))
            new = dones.cpu() & ~done
            fell |= new & ~extras["time_outs"].cpu()
            length = torch.where(new, (k + 1) * env.dt, length)
            done |= new
            if bool(done.all()):
                break
    env.close()
    n = int(done.sum())
    return RobustnessResult(
        episodes=n,
        falls=int(fell.sum()),
        fall_rate=float(fell.sum()) / max(n, 1),
        mean_episode_s=float(length[done].mean()) if n else 0.0,
    )
