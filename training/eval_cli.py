"""``torchref-eval``: sim-to-sim evaluation of an exported policy (``policy.onnx`` + sidecar).

Examples::

    torchref-eval --policy policies/g1_flat_walk/policy.onnx
    torchref-eval --policy policy.onnx --episodes 16 --duration-s 10 \\
        --commands vx0.3,wz+0.5,0.4:0:0.2 --out eval.json --record run.npz

Prints the markdown table of :meth:`training.sim2sim.EvalReport.table` and writes the JSON of
:meth:`~training.sim2sim.EvalReport.to_dict` (``--out``) and episode 0's per-step arrays
(``--record``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from torchref.cli import run_cli
from torchref.exceptions import ConfigError
from training.export import write_json_atomic
from training.sim2sim import EvalReport, evaluate, parse_commands


@dataclass
class EvalArgs:
    """Command line of ``torchref-eval``."""

    policy: str
    """The exported ``policy.onnx`` (its sidecar ``policy.json`` next to it)."""
    episodes: int = 64
    """Episodes per command set (run as one batch)."""
    duration_s: float = 20.0
    """Episode length in seconds."""
    commands: str | None = None
    """Comma-separated command sets: names (vx0, vx0.3, vx0.6, vx-0.3, vy+0.2, vy-0.2, wz+0.5,
    wz-0.5) or vx:vy:wz triples; default: all named sets."""
    seed: int = 0
    """Seed of the start poses."""
    threads: int | None = None
    """Physics threads (default: the CPU count)."""
    out: str | None = None
    """Write the results as JSON here."""
    record: str | None = None
    """Save episode 0's per-step arrays (qpos, time, reference) of every set to this .npz."""


def run(args: EvalArgs) -> EvalReport:
    """Evaluate, print the table and write the requested files."""
    if (
        args.episodes < 1
        or not args.duration_s > 0
        or (args.threads is not None and args.threads < 1)
    ):
        raise ConfigError(
            f"--episodes and --threads must be >= 1 and --duration-s > 0, got {args.episodes}, "
            f"{args.threads}, {args.duration_s}"
        )
    report = evaluate(
        args.policy,
        parse_commands(args.commands),
        episodes=args.episodes,
        duration_s=args.duration_s,
        seed=args.seed,
        record=args.record is not None,
        nthread=args.threads,
    )
    print(report.table())
    print(
        f"\n{len(report.results)} command sets x {args.episodes} episodes in {report.wall_s:.1f} s"
    )
    if args.out:
        path = Path(args.out)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(path, report.to_dict())
    if args.record:
        report.save_npz(args.record)
    return report


def main() -> None:
    """Console entry point: a project error ends in one line and exit status 2."""
    run_cli("torchref-eval", _main)


def _main() -> None:
    import tyro

    run(tyro.cli(EvalArgs))


if __name__ == "__main__":
    main()
