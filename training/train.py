"""``torchref-train``: PPO training of a variant with rsl-rl, tensorboard logs, atomic and
resumable checkpoints, a progress bar and an optional wall-clock limit.

Examples::

    torchref-train --variant ours --num-envs 64 --device cpu --max-iterations 200
    torchref-train --variant ours --num-envs 4096 --device cuda   # MuJoCo Warp backend
    torchref-train --variant ours --resume logs/ours/model_150.pt --max-iterations 100
    torchrun --nproc_per_node 4 -m training.train --variant ours --device cuda --num-envs 4096
    (each rank takes cuda:<LOCAL_RANK>; rsl-rl all-reduces the gradients over NCCL)
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from rsl_rl.runners import OnPolicyRunner

from torchref.cli import run_cli
from torchref.exceptions import CheckpointError, ConfigError
from torchref.terrain.generator import TerrainType
from training import checkpoint
from training.config import (
    TrainConfig,
    get_path,
    rsl_rl_train_cfg,
    set_path,
    to_dict,
    variant,
)
from training.env import G1Env
from training.run_logger import RunLogger


class TorchrefRunner(OnPolicyRunner):
    """rsl-rl's on-policy runner with atomic checkpoints and iteration-exact resume."""

    def __init__(self, env, train_cfg: dict, log_dir: str | None, device: str, run_cfg) -> None:
        super().__init__(env, train_cfg, log_dir=log_dir, device=device)
        self.run_cfg = run_cfg
        self.logger = RunLogger(
            log_dir=log_dir,
            cfg=self.cfg,
            env_cfg=self.env.cfg,
            num_envs=self.env.num_envs,
            is_distributed=self.is_distributed,
            gpu_world_size=self.gpu_world_size,
            gpu_global_rank=self.gpu_global_rank,
            device=self.device,
        )

    def save(self, path: str, infos: dict | None = None, force: bool = False) -> None:
        # rsl-rl also saves at the end of every learn() call; train() calls learn() in chunks,
        # so only save-interval iterations (and forced final saves) are written.
        if not force and self.current_learning_iteration % self.cfg["save_interval"] != 0:
            return
        saved = self.alg.save()
        saved["iter"] = self.current_learning_iteration
        saved["infos"] = infos
        saved["config"] = to_dict(self.run_cfg)
        saved["variant"] = self.run_cfg.variant
        if hasattr(self.env, "levels"):
            saved["curriculum_levels"] = self.env.levels.cpu()
        checkpoint.save_atomic(saved, path)

    def load(self, path: str, load_cfg=None, strict: bool = True, map_location=None) -> dict:
        ckpt = checkpoint.load(path, map_location=map_location or self.device)
        try:
            self.alg.load(ckpt, load_cfg, strict)
        except RuntimeError as err:  # torch's state-dict mismatch
            raise CheckpointError(
                f"checkpoint {path} does not fit this run's networks: {err}"
            ) from err
        # The checkpoint's iteration is finished: continue with the next one.
        self.current_learning_iteration = int(ckpt["iter"]) + 1
        levels = ckpt.get("curriculum_levels")
        if levels is not None and levels.shape == self.env.levels.shape:
            self.env.levels = levels.to(self.env.levels.device)
        return ckpt.get("infos")


@dataclass
class TrainArgs:
    """Command line of ``torchref-train``."""

    variant: str = "ours"
    """Variant: ours, unmod_ref, ours_attn or cpu_walk."""
    num_envs: int | None = None
    """Parallel environments (default: the variant's; 4096 for the paper's variants)."""
    device: str = "cpu"
    """Torch device (cpu or cuda[:i])."""
    backend: str | None = None
    """Physics backend: rollout (C MuJoCo) or warp; default rollout on CPU, warp on CUDA."""
    max_iterations: int = 1500
    """PPO iterations to run (from the resumed iteration on)."""
    log_dir: str = "logs"
    """Root of the run folders; the run goes to <log_dir>/<variant>."""
    resume: str | None = None
    """Checkpoint to resume from, or 'latest' for the newest in the run folder."""
    init_from: str | None = None
    """Checkpoint of another run whose networks start this one (iteration 0; observation terms
    matched by name, new inputs at zero weight: :mod:`training.warm_start`)."""
    time_limit_s: float | None = None
    """Stop after the iteration that crosses this wall-clock budget (seconds)."""
    save_interval: int = 50
    """Iterations between checkpoints."""
    num_steps_per_env: int | None = None
    """Rollout length per iteration (default: the variant's)."""
    terrain: str | None = None
    """Terrain kind override: flat, curriculum or a terrain type name."""
    depth: bool | None = None
    """Render the depth camera (default: the variant's; the paper's actors need it)."""
    seed: int = 0
    """Seed."""
    compile: bool = True
    """Compile the env's per-step tensor program (``EnvConfig.compile``): about a minute once
    (cached on disk after), then ~4x less env overhead on the CPU."""
    quiet: bool = False
    """Suppress rsl-rl's per-iteration console report (the progress bar remains)."""
    experiment: str | None = None
    """A named change of :mod:`training.experiments` applied to the variant's config."""
    set: tuple[str, ...] = ()
    """Config overrides ``path=value`` on the TrainConfig, e.g. ``policy.init_std=0.8`` or
    ``env.rewards.stance_pos=0.0`` (values parsed as Python literals)."""


TERRAIN_KINDS = ("flat", "curriculum", *(t.name.lower() for t in TerrainType))
"""Values of ``--terrain``."""


def _positive(name: str, value, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if value is None or not (value > 0) or value == float("inf"):
        raise ConfigError(f"--{name.replace('_', '-')} must be a positive number, got {value!r}")


def validate_args(args: TrainArgs) -> None:
    """Refuse a bad command line before anything is built (the env takes a minute).

    Raises:
        ConfigError: A count or budget not positive, an unknown terrain, backend or device
            (:func:`train` checks a resume checkpoint before it builds the env).
    """
    for name in ("max_iterations", "save_interval"):
        _positive(name, getattr(args, name))
    for name in ("num_envs", "num_steps_per_env", "time_limit_s"):
        _positive(name, getattr(args, name), allow_none=True)
    if args.terrain is not None and args.terrain not in TERRAIN_KINDS:
        raise ConfigError(f"--terrain must be one of {list(TERRAIN_KINDS)}, got {args.terrain!r}")
    if args.backend not in (None, "rollout", "warp"):
        raise ConfigError(f"--backend must be 'rollout' or 'warp', got {args.backend!r}")
    try:
        dev = torch.device(args.device)
    except RuntimeError as err:
        raise ConfigError(f"--device {args.device!r} is not a torch device: {err}") from err
    if dev.type not in ("cpu", "cuda"):
        raise ConfigError(f"--device must be cpu or cuda[:i], got {args.device!r}")
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"--device {args.device!r}: CUDA is not available on this machine")


def configure(args: TrainArgs) -> TrainConfig:
    """The run configuration of a command line (checked by :func:`validate_args` first)."""
    validate_args(args)
    cfg = variant(args.variant)
    if args.num_envs is not None:
        cfg.env.num_envs = args.num_envs
    device = args.device
    if device == "cuda" and int(os.environ.get("WORLD_SIZE", "1")) > 1:
        # Under torchrun each rank drives its own GPU (rsl-rl checks cuda:<LOCAL_RANK>).
        device = f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}"
    cfg.env.device = device
    if device.startswith("cuda"):
        cfg.env.sim.warp_device = device
    cfg.env.seed = cfg.seed = args.seed
    cfg.env.sim.backend = args.backend or ("warp" if device.startswith("cuda") else "rollout")
    if args.depth is not None:
        cfg.env.observations.depth = args.depth
    cfg.env.compile = args.compile
    if args.terrain is not None:
        cfg.env.terrain.kind = args.terrain
    cfg.ppo.save_interval = args.save_interval
    if args.num_steps_per_env is not None:
        cfg.ppo.num_steps_per_env = args.num_steps_per_env
    cfg.max_iterations = args.max_iterations
    if args.experiment is not None:
        from training.experiments import experiment

        experiment(args.experiment).apply(cfg)
        cfg.env.__post_init__()
    for item in args.set:
        apply_override(cfg, item)
    if cfg.policy.actor == "attention" and not cfg.env.observations.depth:
        raise ConfigError("the attention actor needs the depth image (depth=True)")
    return cfg


SHAPE_FIELDS = (
    ("env", "actuated_joints"),
    ("env", "action_offset"),
    ("env", "observations", "depth"),
    ("env", "observations", "height_scan_size"),
    ("policy", "actor"),
    ("policy", "actor_hidden"),
    ("policy", "critic_hidden"),
)
"""Config fields that set the networks' shapes: a checkpoint resumes only where they agree."""


def check_resumable(cfg: TrainConfig, ckpt: dict) -> None:
    """Refuse a checkpoint whose networks cannot fit ``cfg`` before the env is built.

    A field the checkpoint's config lacks (older checkpoints) counts as its default.

    Raises:
        CheckpointError: A field of :data:`SHAPE_FIELDS` differs.
    """
    saved, now, default = ckpt.get("config") or {}, to_dict(cfg), to_dict(TrainConfig())
    for path in SHAPE_FIELDS:
        want, got, fallback = now, saved, default
        for key in path:
            want, fallback = want[key], fallback[key]
            got = got.get(key, fallback) if isinstance(got, dict) else fallback
        if got != want:
            raise CheckpointError(
                f"the checkpoint was trained with {'.'.join(path)} = {got!r}, this run has "
                f"{want!r}: its networks do not fit (start a new run or match the setting)"
            )


def apply_override(cfg: TrainConfig, item: str) -> None:
    """Set ``a.b.c=value`` on a config (value a Python literal, else the raw string) with
    :func:`training.config.set_path`."""
    path, sep, raw = item.partition("=")
    if not sep or not path:
        raise ConfigError(f"--set expects path=value, got {item!r}")
    try:
        current = get_path(cfg, path)
    except ConfigError as err:
        raise ConfigError(f"--set: {err}") from err
    set_path(cfg, path, _parse_value(raw, current, path))


_BOOL_WORDS = {"true": True, "false": False}


def _parse_value(raw: str, current, path: str):
    """``raw`` as a Python literal (else the raw string), checked against the type of the
    field's ``current`` value: a bool field takes ``True``/``False`` in any case, a number field
    a number; anything else raises :class:`ConfigError` instead of storing a string."""
    import ast

    try:
        value = ast.literal_eval(raw)
    except (ValueError, SyntaxError):
        value = raw
    if isinstance(current, bool):
        value = _BOOL_WORDS.get(raw.strip().lower(), value)
        if not isinstance(value, bool):
            raise ConfigError(f"--set {path}: expects True or False, got {raw!r}")
    elif isinstance(current, (int, float)):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"--set {path}: expects a number, got {raw!r}")
        if isinstance(current, float):
            value = float(value)
        elif isinstance(value, float):
            raise ConfigError(f"--set {path}: expects an integer, got {raw!r}")
    return value


def train(
    cfg: TrainConfig,
    run_dir: str | os.PathLike,
    *,
    resume: str | os.PathLike | None = None,
    init_from: str | os.PathLike | None = None,
    time_limit_s: float | None = None,
    quiet: bool = False,
    progress: bool = True,
) -> dict:
    """Train ``cfg.max_iterations`` PPO iterations (or until ``time_limit_s``).

    Args:
        cfg: Run configuration.
        run_dir: Folder of checkpoints ``model_<it>.pt``, tensorboard events and summary.json.
        resume: Checkpoint path, or ``"latest"`` for the newest one in ``run_dir``.
        init_from: Checkpoint of another run to warm-start the networks from (ignored when
            resuming: the resumed checkpoint already holds them).
        time_limit_s: Wall-clock budget; training stops after the iteration that crosses it.
        quiet: Hide rsl-rl's per-iteration report.
        progress: Show a tqdm progress bar.

    Returns:
        The summary (also written to ``run_dir/summary.json``).
    """
    to_dict(cfg)  # a term a checkpoint cannot store fails before the env is built
    torch.manual_seed(cfg.seed)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    path = None
    if resume is not None:
        path = checkpoint.latest(run_dir) if str(resume) == "latest" else Path(resume)
        check_resumable(cfg, checkpoint.load(path))
    env = G1Env(cfg.env)
    train_cfg = rsl_rl_train_cfg(cfg, depth=cfg.env.observations.depth)
    sink = io.StringIO()
    with contextlib.redirect_stdout(sink) if quiet else contextlib.nullcontext():
        runner = TorchrefRunner(env, train_cfg, str(run_dir), cfg.env.device, cfg)
    if path is not None:
        runner.load(str(path))
    elif init_from is not None:
        _warm_start(runner, cfg, init_from)
    if cfg.policy.max_std is not None:
        project_std_after_steps(runner, cfg.policy.max_std)
    start = runner.current_learning_iteration
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.max_iterations, desc=f"{cfg.variant}", unit="it")
    chunk = max(1, min(cfg.ppo.save_interval, cfg.max_iterations))
    done = 0
    t_train = time.time()
    t_steady, steady_from = None, 0  # throughput after the first iteration (compilation)
    while done < cfg.max_iterations:
        n = min(chunk, cfg.max_iterations - done)
        if time_limit_s is not None or t_steady is None:
            n = 1  # check the budget after every iteration; time the first one apart
        with contextlib.redirect_stdout(sink) if quiet else contextlib.nullcontext():
            runner.learn(n)
        runner.current_learning_iteration += 1  # learn() leaves it at its last iteration
        done += n
        if t_steady is None:
            t_steady, steady_from = time.time(), done
        if bar is not None:
            bar.update(n)
        if time_limit_s is not None and time.time() - t0 > time_limit_s:
            break
    elapsed = time.time() - t_train
    if bar is not None:
        bar.close()
    last = runner.current_learning_iteration - 1
    ckpt = run_dir / f"model_{last}.pt"
    runner.current_learning_iteration = last
    runner.save(str(ckpt), force=True)
    runner.current_learning_iteration = last + 1
    rew = list(runner.logger.rewbuffer)
    per_it = cfg.ppo.num_steps_per_env * cfg.env.num_envs
    steps = done * per_it
    steady_s = time.time() - t_steady if t_steady is not None else 0.0
    summary = {
        "variant": cfg.variant,
        "start_iteration": start,
        "last_iteration": last,
        "iterations": done,
        "num_envs": cfg.env.num_envs,
        "env_steps": steps,
        "env_steps_per_s": steps / max(elapsed, 1e-9),
        "steady_env_steps_per_s": (done - steady_from) * per_it / steady_s
        if done > steady_from
        else None,
        "wall_s": time.time() - t0,
        "mean_episode_reward": sum(rew) / len(rew) if rew else None,
        "losses": runner.logger.last_losses,
        "checkpoint": str(ckpt),
        "device": cfg.env.device,
        "backend": cfg.env.sim.backend,
    }
    summary.update(env.tracking_summary())
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    if runner.logger.writer is not None:
        runner.logger.writer.flush()
        runner.logger.writer.close()
    env.close()
    return summary


def project_std_after_steps(runner: OnPolicyRunner, max_std: float) -> None:
    """Keep the actor's std parameter at most ``max_std`` by projecting it after every optimiser
    step (and now, for a loaded one above it).

    rsl-rl's ``std_range`` clamps the std in the forward pass only: a parameter above the cap
    gets no gradient, so the joint explores at the cap for the rest of the run (run 10,
    docs/training.md). Projected, the parameter sits at the cap and the surrogate's gradient
    can lower it.
    """
    params = [p for name, p in runner.alg.actor.named_parameters()
              if name.endswith("distribution.std_param")]  # fmt: skip
    if not params:
        raise ConfigError("policy.max_std needs the actor's std parameter (std_type 'scalar')")

    def project(*_) -> None:
        with torch.no_grad():
            for p in params:
                p.clamp_(max=max_std)

    project()
    runner.alg.optimizer.register_step_post_hook(project)


def _warm_start(runner: TorchrefRunner, cfg: TrainConfig, init_from) -> None:
    from training.policy_io import config_from_checkpoint
    from training.warm_start import warm_start

    ckpt = checkpoint.load(init_from)
    state = warm_start(ckpt, config_from_checkpoint(ckpt), cfg)
    try:
        runner.alg.load(state, {"actor": True, "critic": True}, strict=True)
    except RuntimeError as err:
        raise CheckpointError(f"cannot warm-start from {init_from}: {err}") from err


def main() -> None:
    """Console entry point: a project error ends in one line and exit status 2."""
    run_cli("torchref-train", _main)


def _main() -> None:
    import tyro

    args = tyro.cli(TrainArgs)
    cfg = configure(args)
    run_dir = Path(args.log_dir) / (args.experiment or cfg.variant)
    summary = train(
        cfg, run_dir, resume=args.resume, init_from=args.init_from,
        time_limit_s=args.time_limit_s, quiet=args.quiet,
    )  # fmt: skip
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
