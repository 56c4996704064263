"""The sim-to-sim runner's flights in the training env: is a failure the policy's or the gap's?

:mod:`torchref.deploy.terrain_eval` judges an exported policy in plain MuJoCo, from its ONNX and
sidecar, on fixed 10 m tiles. When it fails there, two causes look alike: the policy cannot
climb the flight, or the deployment differs from training (observations rebuilt from the
sidecar, full contacts, a fresh scene). This check runs the same cases in the training env
itself (:class:`training.env.G1Env`, the checkpoint's own config, its randomisation on or off):
one tile of the same kind and size, riser and platform, every env an aligned start
(:attr:`~training.config.CurriculumConfig.aligned_start_fraction` 1: standing on the platform,
facing a tile axis, heading held, 0.3-0.6 m/s), the curriculum off, one episode per env.
Where the two agree the gap is not the cause; where the training env succeeds on a smaller
tile and fails on the runner's, the flight's length is.

Success is the runner's (:attr:`~torchref.deploy.terrain_eval.TerrainCase.goal_m`, as a
Chebyshev distance from the tile centre: the pelvis 0.3 m past the last riser, which stands at
the 0.5 m flat ring inside the tile's edge) before the episode ends, without a fall first.

    python -m training.flight_check policies/g1_terrain_scan/probe20/model.pt --size-m 10 8
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from torchref.deploy.terrain_eval import TERRAIN_CASES
from torchref.exceptions import ConfigError
from training import checkpoint
from training.config import TerrainSetup
from training.env import G1Env
from training.policy_io import actor_for_env, config_from_checkpoint

FLIGHTS: tuple[str, ...] = tuple(n for n in TERRAIN_CASES if n.startswith("stairs_"))
"""The runner's flights (:data:`torchref.deploy.terrain_eval.TERRAIN_CASES`: named for the
direction walked; its case holds the generator kind, the riser and the success distance)."""


@dataclass(frozen=True)
class FlightResult:
    """One case of :func:`run_flight`."""

    case: str
    """Case name (one of :data:`FLIGHTS`)."""
    size_m: float
    """Tile side (m): 10 is the runner's flight (eleven risers from a 3 m platform), 8 the
    training tiles' (seven from a 3.4 m one)."""
    episodes: int
    """Episodes (one per env)."""
    falls: int
    """Episodes that ended by a fall or tilt before succeeding."""
    success: float
    """Fraction of episodes that reached the far platform."""


def _flight_env(cfg, kind: str, riser_m: float, size_m: float, episodes: int, randomize: bool):
    e = cfg.env
    e.num_envs, e.compile = episodes, False
    e.terrain = TerrainSetup(
        kind=kind, num_levels=1, max_init_level=0, size_m=size_m, platform_m=3.0,
        step_height_m=(riser_m, riser_m),
    )  # fmt: skip
    e.curriculum.enabled, e.curriculum.floor_fraction = False, 0.0
    e.curriculum.aligned_start_fraction = 1.0
    if not randomize:
        e.randomization.enabled, e.observations.noise = False, False
    return G1Env(e)


def run_flight(
    path: str | Path, case: str, size_m: float = 10.0, episodes: int = 32,
    randomize: bool = True, episode_s: float | None = None,
) -> FlightResult:  # fmt: skip
    """One case in the training env, one episode per env (see the module docstring).

    Args:
        path: Checkpoint written by ``torchref-train``.
        case: One of :data:`FLIGHTS`.
        size_m: Tile side (m); the platform is 3 m, the treads the config's.
        episodes: Envs, one episode each.
        randomize: Keep the checkpoint's randomisation and observation noise.
        episode_s: Episode length (s); None keeps the checkpoint's.
    """
    if case not in FLIGHTS:
        raise ConfigError(f"unknown flight {case!r}; choose from {sorted(FLIGHTS)}")
    spec = dataclasses.replace(TERRAIN_CASES[case], size_m=size_m)
    ckpt = checkpoint.load(path)
    cfg = config_from_checkpoint(ckpt)
    if episode_s is not None:
        cfg.env.episode_s = episode_s
    env = _flight_env(cfg, spec.kind, spec.step_height_m, size_m, episodes, randomize)
    try:
        actor = actor_for_env(ckpt, cfg, env, "cpu")
        centre = env.consts.origins_w[env.levels, env.consts.cols][:, :2]
        done = torch.zeros(episodes, dtype=torch.bool)
        fell, ok = done.clone(), done.clone()
        obs = env.get_observations()
        with torch.inference_mode():
            for _ in range(env.max_episode_length + 1):
                obs, _, dones, extras = env.step(actor(obs))
                base = env.backend.qpos[:, :2].to(centre)
                ok |= ~done & ((base - centre).abs().amax(-1) >= spec.goal_m)
                # An env that ended this step was reset: its pelvis above is the new spawn.
                ended = dones.cpu() & ~done
                fell |= ended & ~extras["time_outs"].cpu() & ~ok
                done |= ended | ok
                if bool(done.all()):
                    break
    finally:
        env.close()
    return FlightResult(case, size_m, episodes, int(fell.sum()), float(ok.float().mean()))


def table(results: list[FlightResult]) -> str:
    """Markdown table of results."""
    rows = ["| case | tile m | episodes | falls | success |", "|---|---|---|---|---|"]
    rows += [f"| {r.case} | {r.size_m:g} | {r.episodes} | {r.falls} | {r.success:.2f} |"
             for r in results]  # fmt: skip
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> list[FlightResult]:
    """``python -m training.flight_check CKPT [--size-m 10 8] [--episodes 32] [--no-dr]``."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("--cases", nargs="+", default=list(FLIGHTS))
    p.add_argument("--size-m", nargs="+", type=float, default=[10.0])
    p.add_argument("--episodes", type=int, default=32)
    p.add_argument("--no-dr", action="store_true", help="randomisation and noise off")
    p.add_argument("--episode-s", type=float, help="episode length (s; default: the config's)")
    p.add_argument("--out", help="write the results as JSON here")
    a = p.parse_args(argv)
    results = [
        run_flight(a.checkpoint, case, size, a.episodes, not a.no_dr, a.episode_s)
        for size in a.size_m
        for case in a.cases
    ]
    print(table(results))
    if a.out:
        Path(a.out).write_text(json.dumps([asdict(r) for r in results], indent=1))
    return results


if __name__ == "__main__":
    main()
