"""Sim-to-sim evaluation of an exported policy on flat ground: per command set, the fall rate,
the gait-cycle-averaged velocity error per axis and the swing-foot and CoM errors against the
policy's own reference (``torchref-eval``; :mod:`torchref.deploy.terrain_eval` for the fixed
terrains).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from torchref.deploy.interface import PolicySpec, load_interface
from torchref.deploy.loop import Deployment, Episodes, start_episodes, yaw_of
from torchref.exceptions import ConfigError

DEFAULT_COMMANDS: dict[str, tuple[float, float, float]] = {
    "vx0": (0.0, 0.0, 0.0),
    "vx0.3": (0.3, 0.0, 0.0),
    "vx0.6": (0.6, 0.0, 0.0),
    "vx-0.3": (-0.3, 0.0, 0.0),
    "vy+0.2": (0.0, 0.2, 0.0),
    "vy-0.2": (0.0, -0.2, 0.0),
    "wz+0.5": (0.0, 0.0, 0.5),
    "wz-0.5": (0.0, 0.0, -0.5),
}
"""Default command sets: name -> body-frame ``(v_x, v_y, omega_z)`` (m/s, m/s, rad/s)."""


WARMUP_S = 2.0
"""Velocity cycles that start earlier than this (the start-up transient) are not scored."""


@dataclass
class CommandResult:
    """Metrics of one command set over its E episodes."""

    name: str
    """Command set name."""
    command: tuple[float, float, float]
    """Body-frame ``(v_x, v_y, omega_z)``."""
    episodes: int
    """E."""
    duration_s: float
    """Episode length (s)."""
    falls: int
    """Episodes that fell (pelvis too low or too tilted at any physics step)."""
    fall_rate: float
    """falls / E."""
    abs_err_v: tuple[float, float, float]
    """Mean ``|v_cycle - cmd|`` per axis (v_x, v_y in the cycle's start yaw frame; omega_z)
    over the full gait cycles after the first 2 s of the episodes that did not fall."""
    mean_v: tuple[float, float, float]
    """Mean cycle-averaged velocity per axis (same cycles): what was achieved."""
    num_cycles: int
    """Gait cycles scored for the velocity metrics."""
    swing_foot_err_m: float
    """Mean ``||swing sole - reference swing||`` over every control step of non-fallen
    episodes (paper Table III)."""
    com_err_m: float
    """Mean ``||pelvis - reference CoM||`` over the same steps (paper Table III)."""
    forward_distance_m: float
    """Mean pelvis displacement along the initial heading (every episode, up to its fall)."""
    survival_time_s: float
    """Mean time to the fall (the duration for episodes that did not fall)."""
    wall_s: float
    """Wall-clock seconds this command set took."""

    def to_dict(self) -> dict:
        """JSON-ready (NaN as None)."""
        return _json_safe(dataclasses.asdict(self))


@dataclass
class Recording:
    """Per-control-step arrays of one episode (index 0: the start), for plots and replays."""

    time: np.ndarray
    """Shape: (N + 1,), seconds."""
    qpos: np.ndarray
    """Shape: (N + 1, nq)."""
    ref_com_pos_w: np.ndarray
    """Reference CoM (pelvis) position. Shape: (N + 1, 3)."""
    ref_swing_pos_w: np.ndarray
    """Reference swing sole position. Shape: (N + 1, 3)."""
    swing_sole_pos_w: np.ndarray
    """Measured swing sole position. Shape: (N + 1, 3)."""
    stance_left: np.ndarray
    """Shape: (N + 1,), bool."""
    phase_time: np.ndarray
    """Shape: (N + 1,)."""
    actions: np.ndarray
    """Clipped policy output applied after each step's observation. Shape: (N, n_a)."""


@dataclass
class EvalReport:
    """Results of :func:`evaluate`."""

    policy: str
    """The ONNX path."""
    variant: str
    """The sidecar's variant name."""
    results: list[CommandResult]
    """One per command set, in the order given."""
    recordings: dict[str, Recording] = field(default_factory=dict)
    """Episode 0 of each command set (``record=True`` only)."""
    wall_s: float = 0.0
    """Total wall-clock seconds."""

    def table(self) -> str:
        """Markdown table of the headline metrics."""
        head = ("| command | fall rate | abs dvx | abs dvy | abs dwz | achieved (vx, vy, wz) | "
                "swing err m | CoM err m |")  # fmt: skip
        rows = [head, "|" + "---|" * 8]
        for r in self.results:
            e, m = r.abs_err_v, r.mean_v
            rows.append(
                f"| {r.name} {r.command} | {r.fall_rate:.2f} | {e[0]:.3f} | {e[1]:.3f} | "
                f"{e[2]:.3f} | ({m[0]:.2f}, {m[1]:.2f}, {m[2]:.2f}) | "
                f"{r.swing_foot_err_m:.3f} | {r.com_err_m:.3f} |"
            )
        return "\n".join(rows)

    def to_dict(self) -> dict:
        """JSON-ready summary (no recordings)."""
        return {
            "policy": self.policy,
            "variant": self.variant,
            "wall_s": self.wall_s,
            "results": [r.to_dict() for r in self.results],
        }

    def save_npz(self, path: str | os.PathLike) -> Path:
        """Save the recordings as ``<command>/<field>`` arrays of one ``.npz``."""
        if not self.recordings:
            raise ConfigError("no recordings: evaluate with record=True")
        arrays = {
            f"{name}/{f.name}": getattr(rec, f.name)
            for name, rec in self.recordings.items()
            for f in dataclasses.fields(rec)
        }
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **arrays)
        return path


def _json_safe(x):
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _velocity_metrics(xy: np.ndarray, yaw: np.ndarray, ok: np.ndarray, cmd, steps_per_cycle: int,
                      first: int, cycle_s: float):  # fmt: skip
    """Cycle-averaged velocities of the episodes ``ok``: ``(abs_err (3,), mean (3,), count)``.

    Args:
        xy: Pelvis xy per control step. Shape: (N + 1, E, 2).
        yaw: Unwrapped pelvis yaw. Shape: (N + 1, E).
    """
    n = xy.shape[0] - 1
    starts = np.arange(first, n - steps_per_cycle + 1, steps_per_cycle)
    if starts.size == 0 or not ok.any():
        nan = (math.nan,) * 3
        return nan, nan, 0
    s, e = starts, starts + steps_per_cycle
    d = xy[e][:, ok] - xy[s][:, ok]  # (C, E_ok, 2)
    c, si = np.cos(yaw[s][:, ok]), np.sin(yaw[s][:, ok])
    vx = (c * d[..., 0] + si * d[..., 1]) / cycle_s
    vy = (-si * d[..., 0] + c * d[..., 1]) / cycle_s
    wz = (yaw[e][:, ok] - yaw[s][:, ok]) / cycle_s
    v = np.stack([vx, vy, wz], axis=-1).reshape(-1, 3)
    err = np.abs(v - np.asarray(cmd)).mean(0)
    return tuple(err.tolist()), tuple(v.mean(0).tolist()), int(starts.size)


@dataclass
class _Trace:
    """Per-control-step measurements of every episode of a command set."""

    xy: np.ndarray
    """Pelvis xy. Shape: (N + 1, E, 2)."""
    yaw: np.ndarray
    """Pelvis yaw (wrapped). Shape: (N + 1, E)."""
    errs: np.ndarray
    """Swing-sole and pelvis position errors against the reference (m). Shape: (N, E, 2)."""

    @staticmethod
    def empty(n_steps: int, E: int) -> _Trace:
        return _Trace(np.empty((n_steps + 1, E, 2)), np.empty((n_steps + 1, E)),
                      np.full((n_steps, E, 2), np.nan))  # fmt: skip

    def pose(self, k: int, qpos: np.ndarray) -> None:
        self.xy[k], self.yaw[k] = qpos[:, :2], yaw_of(qpos[:, 3:7])


def _control_step(dep: Deployment, ep: Episodes, command: torch.Tensor, obs: np.ndarray,
                  k: int, trace: _Trace) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """One control step k (the module docstring's 1-4); returns ``(a_k, swing sole (E, 3))``."""
    a = dep.act(obs)
    stepped = np.flatnonzero(~ep.fallen)
    dep.physics(ep, dep.targets(a, ep.ref))  # targets from ref_k, before the advance
    ep.fall_step[ep.fallen & (ep.fall_step > k + 1)] = k + 1
    swing_pos = dep.advance(ep, command, a, stepped)
    qpos = dep.qpos(ep.state)
    trace.errs[k, :, 0] = np.linalg.norm(swing_pos - ep.ref.swing_pos_w.numpy(), axis=-1)
    trace.errs[k, :, 1] = np.linalg.norm(qpos[:, :3] - ep.ref.com_pos_w.numpy(), axis=-1)
    trace.pose(k + 1, qpos)
    return a, swing_pos


def _summary(spec: PolicySpec, name: str, cmd, ep: Episodes, trace: _Trace, yaw0: np.ndarray,
             t_wall: float) -> CommandResult:  # fmt: skip
    dt, ok = spec.control_dt, ~ep.fallen
    n_steps = trace.errs.shape[0]
    cycle_steps = int(round(2.0 * spec.reference.T / dt))
    abs_err, mean_v, n_cycles = _velocity_metrics(
        trace.xy, np.unwrap(trace.yaw, axis=0), ok, cmd, cycle_steps,
        int(math.ceil(WARMUP_S / dt - 1e-9)), cycle_steps * dt,
    )  # fmt: skip
    heading = np.stack([np.cos(yaw0), np.sin(yaw0)], axis=-1)
    return CommandResult(
        name=name,
        command=tuple(float(c) for c in cmd),
        episodes=ep.fallen.size,
        duration_s=n_steps * dt,
        falls=int(ep.fallen.sum()),
        fall_rate=float(ep.fallen.mean()),
        abs_err_v=abs_err,
        mean_v=mean_v,
        num_cycles=n_cycles,
        swing_foot_err_m=float(trace.errs[:, ok, 0].mean()) if ok.any() else math.nan,
        com_err_m=float(trace.errs[:, ok, 1].mean()) if ok.any() else math.nan,
        forward_distance_m=float(((trace.xy[-1] - trace.xy[0]) * heading).sum(-1).mean()),
        survival_time_s=float(ep.fall_step.mean() * dt),
        wall_s=time.perf_counter() - t_wall,
    )


def _run_command(dep: Deployment, name: str, cmd, episodes: int, duration_s: float, seed: int,
                 record: bool) -> tuple[CommandResult, Recording | None]:  # fmt: skip
    t_wall = time.perf_counter()
    n_steps = int(round(duration_s / dep.spec.control_dt))
    command = torch.tensor(cmd, dtype=torch.float32).expand(episodes, 3).contiguous()
    ep, yaw0 = start_episodes(dep, command, seed, n_steps)
    trace = _Trace.empty(n_steps, episodes)
    trace.pose(0, dep.qpos(ep.state))
    rec = _RecordBuffer(dep, ep) if record else None
    obs = dep.obs(ep, command.numpy())
    for k in range(n_steps):
        a, swing_pos = _control_step(dep, ep, command, obs, k, trace)
        if rec is not None:
            rec.add(ep, a, swing_pos[0], (k + 1) * dep.spec.control_dt)
        obs = dep.obs(ep, command.numpy())
    result = _summary(dep.spec, name, cmd, ep, trace, yaw0, t_wall)
    return result, (rec.finish() if rec is not None else None)


class _RecordBuffer:
    """Collects the :class:`Recording` of episode 0."""

    def __init__(self, dep: Deployment, ep: Episodes) -> None:
        self.dep = dep
        swing = int(ep.gait.stance_left[0])
        self.rows = {k: [] for k in ("time", "qpos", "ref_com_pos_w", "ref_swing_pos_w",
                                     "swing_sole_pos_w", "stance_left", "phase_time")}  # fmt: skip
        self.actions: list[np.ndarray] = []
        self._row(ep, ep.sole_pos[0, swing], 0.0)

    def _row(self, ep: Episodes, swing_sole: np.ndarray, t: float) -> None:
        r = self.rows
        r["time"].append(t)
        r["qpos"].append(self.dep.qpos(ep.state)[0].copy())
        r["ref_com_pos_w"].append(ep.ref.com_pos_w[0].numpy().copy())
        r["ref_swing_pos_w"].append(ep.ref.swing_pos_w[0].numpy().copy())
        r["swing_sole_pos_w"].append(np.asarray(swing_sole, dtype=np.float64).copy())
        r["stance_left"].append(bool(ep.gait.stance_left[0]))
        r["phase_time"].append(float(ep.gait.phase_time[0]))

    def add(self, ep: Episodes, action: np.ndarray, swing_sole: np.ndarray, t: float) -> None:
        self.actions.append(action[0].copy())
        self._row(ep, swing_sole, t)

    def finish(self) -> Recording:
        arrays = {k: np.asarray(v) for k, v in self.rows.items()}
        return Recording(actions=np.asarray(self.actions), **arrays)


def evaluate(
    onnx_path: str | os.PathLike,
    commands: dict[str, tuple[float, float, float]] | None = None,
    episodes: int = 64,
    duration_s: float = 20.0,
    seed: int = 0,
    record: bool = False,
    nthread: int | None = None,
) -> EvalReport:
    """Run the exported policy on every command set and measure it.

    Args:
        onnx_path: ``policy.onnx`` (its sidecar ``policy.json`` lies next to it).
        commands: Name -> constant body-frame command ``(v_x, v_y, omega_z)`` per episode
            (default :data:`DEFAULT_COMMANDS`).
        episodes: E episodes per command set, run as one batch.
        duration_s: Episode length (s).
        seed: Seed of the start poses (heading, leg offsets); episode e uses ``(seed, e)``.
        record: Keep the per-step arrays of episode 0 (:meth:`EvalReport.save_npz`).
        nthread: Physics threads (default: the CPU count, at most E).

    Returns:
        The :class:`EvalReport`.
    """
    if episodes < 1 or duration_s <= 0:
        raise ConfigError(f"need episodes >= 1 and duration_s > 0, got {episodes}, {duration_s}")
    spec = load_interface(onnx_path)
    commands = DEFAULT_COMMANDS if commands is None else commands
    t0 = time.perf_counter()
    dep = Deployment(spec, min(nthread or os.cpu_count() or 1, episodes))
    report = EvalReport(policy=str(onnx_path), variant=spec.variant, results=[])
    try:
        with torch.inference_mode():
            for name, cmd in commands.items():
                if len(cmd) != 3:
                    raise ConfigError(f"command {name!r} must be (v_x, v_y, omega_z), got {cmd}")
                res, rec = _run_command(dep, name, cmd, episodes, duration_s, seed, record)
                report.results.append(res)
                if rec is not None:
                    report.recordings[name] = rec
    finally:
        dep.close()
    report.wall_s = time.perf_counter() - t0
    return report


def parse_commands(text: str | None) -> dict[str, tuple[float, float, float]]:
    """Command sets from ``"vx0.3,wz+0.5"`` (names of :data:`DEFAULT_COMMANDS`) or explicit
    ``"vx:vy:wz"`` triples; None: all defaults."""
    if not text:
        return dict(DEFAULT_COMMANDS)
    out = {}
    for item in (s.strip() for s in text.split(",") if s.strip()):
        if item in DEFAULT_COMMANDS:
            out[item] = DEFAULT_COMMANDS[item]
            continue
        try:
            vals = tuple(float(v) for v in item.split(":"))
        except ValueError:
            vals = ()
        if len(vals) != 3:
            raise ConfigError(
                f"unknown command set {item!r}: use one of {sorted(DEFAULT_COMMANDS)} or vx:vy:wz"
            )
        out[item] = vals
    return out
