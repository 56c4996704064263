"""One unattended GPU training run of ``ours`` with MuJoCo Warp, bounded in time.

Usage (on a machine with one CUDA GPU and ``mujoco-warp`` installed)::

    bash training/gpu_run.sh --out "$OUT" [--resume path/to/model_N.pt] [--budget-s 480]

It trains until the budget (default 480 s, including env construction and Warp's kernel
compilation) is spent, then writes into ``--out``: the run folder (checkpoints ``model_<it>.pt``,
tensorboard events), ``scalars.json`` (every tensorboard scalar as ``{tag: [[step, value],
...]}``) and ``summary.json`` (env-steps/s, iterations, mean reward, tracking errors, device).
A failure still writes ``summary.json`` with the error, so an unattended run always reports.
"""

from __future__ import annotations

import json
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import torch

from training.run_scalars import export_scalars


@dataclass
class GpuRunArgs:
    """Command line of the GPU run."""

    out: str = "gpu_run_out"
    """Output folder."""
    resume: str | None = None
    """Checkpoint to resume from."""
    budget_s: float = 480.0
    """Wall-clock budget of the training call (construction included), seconds."""
    num_envs: int = 4096
    """Parallel environments."""
    variant: str = "ours"
    """Variant to train."""
    depth: bool = True
    """Render depth (needs the torch depth renderer)."""
    compile: bool = False
    """Compile the env's step graphs (Triton on CUDA). Off by default in this unattended run:
    the compiled step is verified on the CPU only; no GPU has run it yet."""


def run(args: GpuRunArgs) -> dict:
    """Train and write the outputs; returns the summary."""
    from training.train import TrainArgs, configure, train

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    summary: dict = {"args": vars(args)}
    try:
        if not torch.cuda.is_available():
            raise RuntimeError("no CUDA device visible to torch")
        import mujoco_warp  # noqa: F401  (fail early with a clear message)

        cfg = configure(
            TrainArgs(
                variant=args.variant,
                num_envs=args.num_envs,
                device="cuda",
                backend="warp",
                depth=args.depth,
                compile=args.compile,
                max_iterations=100000,
                save_interval=100,
            )
        )
        run_dir = out / "run"
        summary.update(
            train(
                cfg,
                run_dir,
                resume=args.resume,
                time_limit_s=args.budget_s,
                quiet=True,
                progress=False,
            )
        )
        summary["gpu"] = torch.cuda.get_device_name(0)
        (out / "scalars.json").write_text(json.dumps(export_scalars(run_dir)))
    except Exception as err:  # report any failure in the summary: the run is unattended
        summary["error"] = f"{type(err).__name__}: {err}"
        summary["traceback"] = traceback.format_exc()
    summary["total_wall_s"] = time.time() - t0
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary


def main() -> None:
    """Console entry point."""
    import tyro

    s = run(tyro.cli(GpuRunArgs))
    print(json.dumps({k: v for k, v in s.items() if k != "traceback"}, indent=2, default=str))


if __name__ == "__main__":
    main()
