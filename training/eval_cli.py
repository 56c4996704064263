"""``torchref-eval``: sim-to-sim evaluation of an exported policy (``policy.onnx`` + sidecar).

Examples::

    torchref-eval --policy policies/g1_flat_walk/policy.onnx
    torchref-eval --policy policy.onnx --episodes 16 --duration-s 10 \\
        --commands vx0.3,wz+0.5,0.4:0:0.2 --out eval.json --record run.npz
    torchref-eval --policy policies/g1_terrain_scan/policy.onnx --terrain all --episodes 32
    torchref-eval --policy policy.onnx --terrain stairs_up_0.15,stairs_down_0.15

Prints the markdown table of :meth:`torchref.deploy.EvalReport.table` and writes the JSON of
:meth:`~torchref.deploy.EvalReport.to_dict` (``--out``) and episode 0's per-step arrays
(``--record``). With ``--terrain`` it runs the fixed terrains of :mod:`torchref.deploy.terrain_eval`
instead (standing starts toward the flight or slope, 0.3-0.6 m/s) and prints their table.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from torchref.cli import run_cli
from torchref.deploy import EvalReport, evaluate, parse_commands
from torchref.exceptions import ConfigError
from training.export import write_json_atomic


@dataclass
class EvalArgs:
    """Command line of ``torchref-eval``."""

    policy: str
    """The exported ``policy.onnx`` (its sidecar ``policy.json`` next to it)."""
    episodes: int = 64
    """Episodes per command set (run as one batch)."""
    duration_s: float | None = None
    """Episode length in seconds (default 20, 25 with --terrain)."""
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
    """Save episode 0's per-step arrays (qpos, time, reference) of every set (with --terrain:
    of every terrain, torchref.deploy.terrain_eval.ClimbRecording) to this .npz."""
    terrain: str | None = None
    """Comma-separated fixed terrains of ``torchref.deploy.terrain_eval.TERRAIN_CASES`` (flat,
    slope_up_15, slope_down_15, rough, stairs_up_0.10, stairs_up_0.15, stairs_down_0.10,
    stairs_down_0.15) or ``all``: evaluate on them instead of the command sets (--duration-s
    defaults to 25 s there)."""
    map_offset_m: float = 0.0
    """With --terrain: height offset of the deployment's terrain map against the physics (m)."""
    map_noise_m: float = 0.0
    """With --terrain: uniform noise half range on the map's heights and footholds (m)."""
    heading_gain: float = 0.0
    """With --terrain: > 0 holds the heading toward the flight with a yaw-rate command
    ``clip(k wrap(-yaw), +-omega_max)`` (legged_gym's heading command; 0.5 there); 0: zero
    yaw-rate command."""


def run_terrains(args: EvalArgs) -> list:
    """The ``--terrain`` evaluation: print its table, write ``--out``."""
    from torchref.deploy.terrain_eval import MapError, evaluate_terrains, table
    from training.export import write_json_atomic

    names = None if args.terrain == "all" else [n.strip() for n in args.terrain.split(",")]
    error = MapError(args.map_offset_m, args.map_noise_m, args.seed)
    recs: dict | None = {} if args.record else None
    results = evaluate_terrains(args.policy, names, episodes=args.episodes,
                                duration_s=args.duration_s, seed=args.seed,
                                nthread=args.threads, map_error=error,
                                recordings=recs,
                                heading_gain=args.heading_gain)  # fmt: skip
    print(table(results))
    if recs:
        arrays = {f"{n}/{k}": v for n, r in recs.items() for k, v in dataclasses.asdict(r).items()}
        Path(args.record).parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(args.record, **arrays)
    if args.out:
        path = Path(args.out)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(path, {"policy": args.policy, "results": [r.to_dict() for r in results]})
    return results


def run(args: EvalArgs) -> EvalReport | list:
    """Evaluate, print the table and write the requested files."""
    if args.duration_s is None:
        args.duration_s = 25.0 if args.terrain else 20.0
    if (
        args.episodes < 1
        or not args.duration_s > 0
        or (args.threads is not None and args.threads < 1)
    ):
        raise ConfigError(
            f"--episodes and --threads must be >= 1 and --duration-s > 0, got {args.episodes}, "
            f"{args.threads}, {args.duration_s}"
        )
    if args.terrain:
        return run_terrains(args)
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
