"""Env throughput vs raw ``mujoco.rollout`` of the same model, terrain and threads.

Prints JSON lines (keys: name, value, unit, baseline, baseline_value, speedup, device):

Step times are means over the measured steps (rendering happens every ``DEPTH_EVERY``-th);
the raw rollout baseline is a median. The env runs as in training (``EnvConfig.compile``: the
per-step tensor program as ``torch.compile`` graphs) and, for the breakdown, eagerly.

* ``env_steps_per_s_B{16,64}``: full env control steps per second (physics, FK, references,
  rewards, resets, observations, rendering when available; without the policy) against raw
  ``mujoco.rollout`` stepping the same envs with constant controls;
* ``env_overhead_B64``: (env time without rendering) / (raw physics time); goal <= 1.2;
  ``env_overhead_B64_eager`` the same without compilation;
* ``env_render_share_B64``: rendering's share of the step, with the depth rate in the unit;
* ``env_breakdown_B64_<part>``: milliseconds per step of each part of the compiled env
  (physics = backend stepping; post_physics = outputs, gait, commands, reference, FK, CLF and
  the other rewards, terminations, in one graph), the policy's, and ``..._eager_<part>`` the
  eager env's parts (outputs, reference, rewards = FK + CLF + regularisers, ...);
* ``env_compile_s_B64``: seconds of the first steps, compilation included.

Terrain: a 2-level curriculum grid (all 7 types) compiled as an hfield, as in training.
"""

from __future__ import annotations

import os
import statistics
import time

import mujoco
import numpy as np
import torch
from common import emit
from mujoco import rollout

from training.config import EnvConfig, TerrainSetup, ours, rsl_rl_train_cfg
from training.env import G1Env

STEPS = 30
WARMUP = 15  # the first renderer calls allocate and are seconds slow
DEPTH_EVERY = 2  # 25 Hz at 50 Hz control, near a real 30-35 Hz depth camera


def _line(name, value, unit, baseline, baseline_value, speedup):
    emit(
        name, value, unit, baseline, baseline_value, speedup, "cpu (2-core x86-64, torch 2.13 CPU)"
    )


def raw_rollout_step_s(env: G1Env, reps: int = STEPS) -> float:
    """Median seconds of one control step of raw rollout from the env's current states."""
    be = env.backend
    roll = rollout.Rollout(nthread=be.nthread)
    datas = [mujoco.MjData(be.pool[0]) for _ in range(be.nthread)]
    state = be.state.copy()
    ctrl = np.repeat(env.default_joint_pos.double().numpy()[None, None], be.num_envs, 0)
    ctrl = np.repeat(ctrl, be.decimation, 1)
    out = np.empty((be.num_envs, be.decimation, be.nstate))
    sens = np.empty((be.num_envs, be.decimation, be.pool[0].nsensordata))
    times = []
    for i in range(reps + WARMUP):
        t = time.perf_counter()
        roll.rollout(be._models, datas, state, ctrl, nstep=be.decimation, state=out,
                     sensordata=sens, skip_checks=True)  # fmt: skip
        state = out[:, -1].copy()
        if i >= WARMUP:
            times.append(time.perf_counter() - t)
    roll.close()
    return statistics.median(times)


def measure(B: int, depth: bool, compile_graphs: bool):
    cfg = EnvConfig(num_envs=B, compile=compile_graphs)
    cfg.terrain = TerrainSetup(kind="curriculum", num_levels=2)
    cfg.observations.depth = depth
    cfg.observations.depth_every = DEPTH_EVERY
    cfg.reference_bank_size = 8
    t0 = time.perf_counter()
    env = G1Env(cfg)
    torch.manual_seed(0)
    run = ours()
    run.env = cfg
    train_cfg = rsl_rl_train_cfg(run, depth=depth)
    from rsl_rl.utils import resolve_class

    cls, kw = resolve_class(train_cfg["actor"])
    actor = cls(env.get_observations(), train_cfg["obs_groups"], "actor", 29, **kw).eval()
    obs = env.get_observations()
    step_times, policy_times = [], []
    first_s = 0.0
    with torch.inference_mode():
        obs = env.reset()  # graphs traced outside inference mode are traced again inside it
        for i in range(STEPS + WARMUP):
            if i == WARMUP:
                env.timing = {}
                first_s = time.perf_counter() - t0
            t = time.perf_counter()
            a = actor(obs)
            t1 = time.perf_counter()
            obs, _, _, _ = env.step(a * 0.3)
            t2 = time.perf_counter()
            if i >= WARMUP:
                policy_times.append(t1 - t)
                step_times.append(t2 - t1)
    parts = {k: v / STEPS for k, v in env.timing.items()}
    raw = raw_rollout_step_s(env)
    env.close()
    # Means, not medians: with depth every k-th step the step times alternate between render
    # and non-render steps, and the per-part timings are means over the same steps.
    return {
        "step": statistics.fmean(step_times),
        "policy": statistics.fmean(policy_times),
        "parts": parts,
        "raw": raw,
        "first_s": first_s,
    }


def _overhead(m) -> float:
    return (m["step"] - m["parts"].get("render", 0.0)) / m["raw"]


def _breakdown(m, prefix: str) -> None:
    parts = dict(m["parts"], policy=m["policy"])
    for k, v in sorted(parts.items()):
        _line(f"{prefix}{k}", 1e3 * v, "ms/step", "raw physics ms/step",
              1e3 * m["raw"], m["raw"] / max(v, 1e-12))  # fmt: skip


def main() -> None:
    torch.set_num_threads(2)
    try:
        import training.depth  # noqa: F401  (needs torchref.render)

        depth = True
    except ImportError:
        depth = False
    for B in (16, 64):
        m = measure(B, depth, compile_graphs=True)
        _line(f"env_steps_per_s_B{B}", B / m["step"], "env-steps/s", "raw mujoco.rollout",
              B / m["raw"], m["raw"] / m["step"])  # fmt: skip
    ratio = _overhead(m)
    _line("env_overhead_B64", ratio, "x raw physics time (env without rendering)",
          "raw mujoco.rollout", 1.0, 1.0 / ratio)  # fmt: skip
    eager = measure(64, depth, compile_graphs=False)
    ratio_eager = _overhead(eager)
    _line("env_overhead_B64_eager", ratio_eager, "x raw physics time (env without rendering)",
          "raw mujoco.rollout", 1.0, 1.0 / ratio_eager)  # fmt: skip
    rate = (
        "none (depth off: renderer not available)"
        if not depth
        else f"every {DEPTH_EVERY} control steps ({50 // DEPTH_EVERY} Hz)"
    )
    render = m["parts"].get("render", 0.0)
    _line("env_render_share_B64", render / m["step"], f"fraction of env step; depth {rate}",
          "env step", 1.0, 1.0)  # fmt: skip
    e_s = eager["first_s"]
    _line("env_compile_s_B64", m["first_s"], f"s (construction + {WARMUP} steps, compiled)",
          "eager construction + steps", e_s, e_s / m["first_s"])  # fmt: skip
    _breakdown(m, "env_breakdown_B64_")
    _breakdown(eager, "env_breakdown_B64_eager_")


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    main()
