"""``torchref-play``: run a trained policy in the environment and show it.

Where a display exists it opens MuJoCo's passive viewer on env 0; otherwise it renders an
offscreen video with ``mujoco.Renderer`` (needs an EGL or OSMesa GL, ``MUJOCO_GL=egl``) and,
when no GL context can be made either, saves the trajectory (``qpos`` per control step) as
``.npz`` for the viser dashboard or a later replay.

Example::

    torchref-play --checkpoint logs/ours/model_1500.pt --steps 500 --out play.mp4
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import torch

from torchref.cli import run_cli
from torchref.exceptions import ConfigError
from training.policy_io import load_actor


@dataclass
class PlayArgs:
    """Command line of ``torchref-play``."""

    checkpoint: str
    """Checkpoint (model_<it>.pt) to play."""
    steps: int = 500
    """Control steps to run."""
    num_envs: int = 1
    """Environments (env 0 is shown)."""
    mode: str = "auto"
    """viewer, video, npz or auto (viewer with a display, else video, else npz)."""
    out: str = "play.mp4"
    """Output of the video mode (the npz mode writes the same stem with .npz)."""
    terrain: str | None = None
    """Terrain kind override (flat, curriculum or a type name)."""


def rollout(actor, env, steps: int) -> np.ndarray:
    """Run the deterministic policy; returns env 0's ``qpos`` per step. Shape: (steps, 36)."""
    obs = env.get_observations()
    traj = []
    with torch.inference_mode():
        for _ in range(steps):
            obs, _, _, _ = env.step(actor(obs))
            traj.append(env.backend.qpos[0].double().cpu().numpy().copy())
    return np.stack(traj)


def _video(model, traj: np.ndarray, path: Path, fps: int) -> Path:
    import imageio.v3 as iio  # optional: only the video mode needs it

    data = mujoco.MjData(model)
    frames = []
    with mujoco.Renderer(model, 360, 480) as r:
        cam = mujoco.MjvCamera()
        cam.distance, cam.elevation, cam.azimuth = 3.0, -20.0, 135.0
        for q in traj:
            data.qpos[:] = q
            mujoco.mj_forward(model, data)
            cam.lookat[:] = q[:3]
            r.update_scene(data, cam)
            frames.append(r.render())
    iio.imwrite(path, np.stack(frames), fps=fps)
    return path


def play(args: PlayArgs) -> dict:
    """Play according to ``args``; returns what was produced."""
    if args.steps < 1 or args.num_envs < 1:
        raise ConfigError(f"--steps and --num-envs must be >= 1, got {args.steps}, {args.num_envs}")
    if args.mode not in ("auto", "viewer", "video", "npz"):
        raise ConfigError(f"--mode must be auto, viewer, video or npz, got {args.mode!r}")
    actor, env, cfg = load_actor(args.checkpoint, num_envs=args.num_envs)
    mode = args.mode
    if mode == "auto":
        mode = "viewer" if os.environ.get("DISPLAY") else "video"
    if mode == "viewer":
        import mujoco.viewer

        data = mujoco.MjData(env.model)
        obs = env.get_observations()
        with mujoco.viewer.launch_passive(env.model, data) as viewer, torch.inference_mode():
            for _ in range(args.steps):
                t = time.time()
                obs, _, _, _ = env.step(actor(obs))
                data.qpos[:] = env.backend.qpos[0].double().cpu().numpy()
                mujoco.mj_forward(env.model, data)
                viewer.sync()
                time.sleep(max(0.0, env.dt - (time.time() - t)))
        return {"mode": "viewer", "steps": args.steps}
    traj = rollout(actor, env, args.steps)
    out = Path(args.out)
    if mode == "video":
        try:
            return {"mode": "video", "path": str(_video(env.model, traj, out, int(1 / env.dt)))}
        except Exception as err:  # no GL context or no imageio: fall back to the trajectory
            print(f"video unavailable ({err}); writing the trajectory instead")
    npz = out.with_suffix(".npz")
    np.savez(npz, qpos=traj, dt=env.dt, variant=cfg.variant)
    return {"mode": "npz", "path": str(npz)}


def main() -> None:
    """Console entry point: a project error ends in one line and exit status 2."""
    run_cli("torchref-play", _main)


def _main() -> None:
    import tyro

    print(json.dumps(play(tyro.cli(PlayArgs))))


if __name__ == "__main__":
    main()
