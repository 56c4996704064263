"""Evaluation of an exported policy on fixed terrains it was not trained on, in plain MuJoCo.

Each case is one 10 m tile of the terrain generator with fixed parameters (a flight of >= 8
steps needs more than the 8 m training tiles): flat ground, 15 degree slopes up and down, rough
ground, and flights of ten 0.30 m treads (eleven 0.10 m or 0.15 m risers with the platform's),
up and down. The robot starts standing at the tile centre (the middle of the 3 m platform,
1.5 m from the first riser or the start of the slope), facing +x within +-0.1 rad, and is
commanded a constant forward speed from 0.3 to 0.6 m/s (spread evenly over the episodes).
The deployment is
:class:`~torchref.deploy.Deployment` (the sidecar alone, full contacts), with the
tile's terrain as its :class:`~torchref.deploy.SceneTerrain` (height scan, terrain-consistent
reference, standing start and fall height all read it).

Per case:

* **falls**: pelvis lower than the sidecar's fall height above the terrain under it, or tilted
  past its limit, at any physics step;
* **success**: the pelvis passed the end of the flight or slope by 0.3 m (4.8 m from the centre
  of a 10 m tile, on the top or bottom platform) before the end of the episode without falling;
  an episode that succeeds is stopped there;
* **foot / CoM error** (the paper's Table III metric): the mean over the control steps of the
  episodes that did not fall (up to success) of ``||p_swing sole - p_swing reference||`` and
  ``||p_pelvis - p_CoM reference||`` (the reference's CoM is the pelvis target of its leg IK),
  against the policy's own reference (the one the sidecar names);
* **foot / CoM error against the terrain-consistent reference**: the same means against the
  terrain-consistent reference at the same gait state (what the robot should have done on this
  terrain, with the G1's foot, :func:`torchref.consistency.foot_consistency`, unless the policy
  names its own): for a terrain-consistent policy the two pairs are equal, for a flat-reference
  (unMod-Ref) policy the second pair does not rest on the reference it was trained to follow;
* **edge contacts per step**: contact onsets (a robot geom that starts touching the terrain with
  a contact normal more than 60 degrees from vertical, i.e. a riser or an edge, not a tread)
  per gait step taken.

The command is ``(v_x, 0, 0)`` in the body frame for the whole episode, or with
``heading_gain`` > 0 a heading-hold command as legged_gym's ``heading_command`` and any
navigation layer give one: ``omega_z = clip(k wrap(0 - yaw), +-omega_max)`` toward the flight
(+x), ``omega_max`` the largest yaw rate the policy's sidecar accepts.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from torchref.consistency import ConsistencyConfig, consistent_reference, foot_consistency
from torchref.deploy import (
    Deployment,
    Episodes,
    SceneTerrain,
    load_interface,
    start_episodes,
)
from torchref.deploy.loop import yaw_of
from torchref.exceptions import ConfigError
from torchref.robots.g1_scene import build_model
from torchref.terrain import generator as tgen
from torchref.terrain.footholds import build_footholds
from torchref.terrain.index import build_index

GOAL_PAST_FLIGHT_M = 0.3
"""Success: the pelvis this far past the end of the flight or slope (on the platform)."""
EDGE_NORMAL_Z = 0.5
"""A terrain contact whose normal has ``|n_z|`` below this (> 60 deg from vertical) is a riser
or edge contact."""


@dataclass(frozen=True)
class TerrainCase:
    """One fixed evaluation terrain."""

    kind: str
    """Generator tile type; a ``stairs_down`` tile's platform is its lowest level, so walking
    out of it climbs (``stairs_up`` descends; the same for slopes)."""
    step_height_m: float = 0.0
    """Riser height (stairs)."""
    slope: float = 0.0
    """Rise over run (slopes)."""
    rough_amplitude_m: float = 0.0
    """Rough-ground half range."""
    size_m: float = 10.0
    """Tile side (m): 10 m holds ten 0.3 m treads between the 3 m platform and the 0.5 m ring."""

    @property
    def goal_m(self) -> float:
        """Distance from the tile centre along +x that counts as success (past the flight's
        last riser, which lies at the inner edge of the tile's 0.5 m flat ring)."""
        return self.size_m / 2 - 0.5 + GOAL_PAST_FLIGHT_M


TERRAIN_CASES: dict[str, TerrainCase] = {
    "flat": TerrainCase("flat"),
    "slope_up_15": TerrainCase("slope_down", slope=math.tan(math.radians(15.0))),
    "slope_down_15": TerrainCase("slope_up", slope=math.tan(math.radians(15.0))),
    "rough": TerrainCase("rough", rough_amplitude_m=0.05),
    "stairs_up_0.10": TerrainCase("stairs_down", step_height_m=0.10),
    "stairs_up_0.15": TerrainCase("stairs_down", step_height_m=0.15),
    "stairs_down_0.10": TerrainCase("stairs_up", step_height_m=0.10),
    "stairs_down_0.15": TerrainCase("stairs_up", step_height_m=0.15),
}
"""The evaluation terrains by name (climbing ``up``, descending ``down``)."""


@dataclass
class TerrainResult:
    """Metrics of one terrain case over its episodes (module docstring)."""

    terrain: str
    """Case name."""
    episodes: int
    """Episodes run."""
    falls: int
    """Episodes that fell."""
    fall_rate: float
    """falls / episodes."""
    success_rate: float
    """Episodes that reached the goal without falling / episodes."""
    foot_err_m: float
    """Mean swing-sole position error against the policy's reference (m)."""
    com_err_m: float
    """Mean pelvis position error against the reference CoM (m)."""
    foot_err_consistent_m: float
    """Mean swing-sole position error against the terrain-consistent reference (m)."""
    com_err_consistent_m: float
    """Mean pelvis position error against the terrain-consistent reference's CoM (m)."""
    edge_contacts_per_step: float
    """Riser or edge contact onsets per gait step."""
    mean_time_to_goal_s: float
    """Mean time to the goal of the successful episodes (NaN without any)."""
    commands_mps: tuple[float, float]
    """Range of the forward speed commands."""
    wall_s: float
    """Wall-clock seconds of the case."""

    def to_dict(self) -> dict:
        """JSON-ready (NaN as None)."""
        d = dataclasses.asdict(self)
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in d.items()}  # fmt: skip

    @classmethod
    def from_dict(cls, d: dict) -> TerrainResult:
        """The inverse of :meth:`to_dict` (None back to NaN), e.g. of a saved
        ``torchref-eval --terrain`` result.

        Raises:
            ConfigError: A field is missing.
        """
        names = [f.name for f in dataclasses.fields(cls)]
        missing = [n for n in names if n not in d]
        if missing:
            raise ConfigError(f"a terrain result needs {missing}")
        kw = {n: (math.nan if d[n] is None else d[n]) for n in names}
        kw["commands_mps"] = tuple(kw["commands_mps"])
        return cls(**kw)


@dataclass(frozen=True)
class MapError:
    """How the deployment's terrain map differs from the terrain the physics collides with:
    what a robot's elevation map would add (a height offset, per-sample noise)."""

    offset_m: float = 0.0
    """Constant height offset of the whole map (m)."""
    noise_m: float = 0.0
    """Half range of uniform noise on each height sample and on each foothold's height (m)."""
    seed: int = 0
    """Seed of the noise."""


def perceived_terrain(grid, error: MapError) -> SceneTerrain:
    """The deployment's :class:`~torchref.deploy.SceneTerrain` of a generated grid, its
    heights and foothold heights perturbed by ``error`` (the physics keeps the true grid)."""
    footholds = build_footholds(grid)
    hf = grid.heightfield
    if error.offset_m or error.noise_m:
        g = torch.Generator().manual_seed(error.seed)
        noise = (torch.rand(hf.heights.shape, generator=g) * 2 - 1) * error.noise_m
        hf = dataclasses.replace(hf, heights=hf.heights + error.offset_m + noise)
        dz = (torch.rand(footholds.num_polygons, generator=g) * 2 - 1) * error.noise_m
        plane = footholds.plane.clone()
        plane[:, 0] += error.offset_m + dz.to(plane.dtype)
        footholds = dataclasses.replace(footholds, plane=plane)
    index = build_index(footholds, hf)
    return SceneTerrain(hf, index.to("cpu", torch.float32))


def case_grid(case: TerrainCase, seed: int = 0, foothold_margin_m: float = 0.05):
    """The generated tile of a case, its footholds shrunk by ``foothold_margin_m``."""
    kind = tgen.TerrainType[case.kind.upper()]
    tc = tgen.single_config(
        kind, num_levels=1, size_m=case.size_m, seed=seed,
        step_height_m=(case.step_height_m,) * 2, slope=(case.slope,) * 2,
        rough_amplitude_m=(case.rough_amplitude_m,) * 2, edge_margin_m=foothold_margin_m,
    )  # fmt: skip
    return tgen.generate(tc)


def build_case(case: TerrainCase, physics_dt: float, seed: int = 0,
               error: MapError | None = None, foothold_margin_m: float = 0.05):  # fmt: skip
    """The scene of a case: ``(model, terrain as the deployment sees it, centre_xy (2,))``;
    the footholds shrunk by the policy's ``foothold_margin_m`` (its sidecar's consistency)."""
    grid = case_grid(case, seed, foothold_margin_m)
    model = build_model(grid.heightfield, timestep=physics_dt)
    centre = np.asarray(grid.sub(0, 0).centre_xy_w, dtype=np.float64)
    return model, perceived_terrain(grid, error or MapError()), centre


class _EdgeContacts:
    """Counts riser/edge contact onsets per robot geom from the state after each control step."""

    def __init__(self, model: mujoco.MjModel, episodes: int) -> None:
        self.model, self.data = model, mujoco.MjData(model)
        self.terrain = model.geom("terrain").id
        self.touching = np.zeros((episodes, model.ngeom), dtype=bool)
        self.onsets = np.zeros(episodes, dtype=np.int64)

    def __call__(self, state: np.ndarray, rows) -> None:
        m, d = self.model, self.data
        for b in rows:
            mujoco.mj_setState(m, d, state[b], mujoco.mjtState.mjSTATE_FULLPHYSICS)
            mujoco.mj_fwdPosition(m, d)  # kinematics and collision: the contacts, no dynamics
            now = np.zeros(m.ngeom, dtype=bool)
            for c in d.contact[: d.ncon]:
                if self.terrain in (c.geom1, c.geom2) and abs(c.frame[2]) < EDGE_NORMAL_Z:
                    now[c.geom2 if c.geom1 == self.terrain else c.geom1] = True
            self.onsets[b] += int((now & ~self.touching[b]).sum())
            self.touching[b] = now


@dataclass
class ClimbRecording:
    """Per-control-step arrays of episode 0 of a case (index 0: the start), for the side view."""

    time: np.ndarray
    """Shape: (N + 1,), seconds."""
    pelvis_pos_w: np.ndarray
    """Shape: (N + 1, 3)."""
    pelvis_yaw_w: np.ndarray
    """Pelvis yaw (rad). Shape: (N + 1,)."""
    command_wz: np.ndarray
    """Yaw-rate command given at each step (rad/s; 0 without heading hold). Shape: (N + 1,)."""
    sole_pos_w: np.ndarray
    """Measured soles (left, right). Shape: (N + 1, 2, 3)."""
    ref_com_pos_w: np.ndarray
    """Reference CoM (the pelvis target). Shape: (N + 1, 3)."""
    ref_swing_pos_w: np.ndarray
    """Reference swing sole. Shape: (N + 1, 3)."""
    stance_left: np.ndarray
    """Shape: (N + 1,), bool."""
    profile_x_w: np.ndarray
    """x of the terrain profile under the start line. Shape: (P,)."""
    profile_z_w: np.ndarray
    """Terrain height along it. Shape: (P,)."""


def _record_row(rows: dict, dep: Deployment, ep: Episodes, t: float, wz: float) -> None:
    qpos = dep.qpos(ep.state)
    rows["time"].append(t)
    rows["pelvis_pos_w"].append(qpos[0, :3].copy())
    rows["pelvis_yaw_w"].append(float(yaw_of(qpos[0, 3:7])))
    rows["command_wz"].append(wz)
    rows["sole_pos_w"].append(ep.sole_pos[0].copy())
    rows["ref_com_pos_w"].append(ep.ref.com_pos_w[0].numpy().astype(np.float64))
    rows["ref_swing_pos_w"].append(ep.ref.swing_pos_w[0].numpy().astype(np.float64))
    rows["stance_left"].append(bool(ep.gait.stance_left[0]))


def _recording(rows: dict, dep: Deployment, centre: np.ndarray, goal_m: float) -> ClimbRecording:
    x = centre[0] + np.linspace(-1.0, goal_m + 0.5, 400)
    z = dep.ground(np.stack([x, np.full_like(x, centre[1])], axis=-1))
    return ClimbRecording(**{k: np.asarray(v) for k, v in rows.items()}, profile_x_w=x,
                          profile_z_w=z)  # fmt: skip


def heading_command(qpos: np.ndarray, gain: float, limit: float) -> np.ndarray:
    """Yaw-rate command that turns the pelvis toward +x (the flight): ``clip(gain wrap(-yaw),
    +-limit)``.

    Args:
        qpos: Free-joint pose, quaternion ``wxyz`` at 3:7. Shape: (B, >= 7).
        gain: Proportional gain (1/s). limit: Largest yaw rate (rad/s).

    Returns:
        The yaw-rate commands. Shape: (B,).
    """
    return np.clip(-gain * yaw_of(qpos[:, 3:7]), -limit, limit)


def run_case(
    dep: Deployment, name: str, centre: np.ndarray, goal_m: float, episodes: int,
    duration_s: float, seed: int, record: bool = False,
    consistent: tuple[SceneTerrain, ConsistencyConfig] | None = None,
    heading_gain: float = 0.0,
) -> tuple[TerrainResult, ClimbRecording | None]:  # fmt: skip
    """The episodes of one case on ``dep`` (its model and terrain are the case's scene);
    with ``record``, episode 0's :class:`ClimbRecording` too. ``consistent``: the terrain and
    settings of the terrain-consistent reference the second pair of errors is measured against
    (None: the policy's own reference is that one). ``heading_gain`` > 0: the yaw-rate command
    holds the heading toward the flight (:func:`heading_command`)."""
    t0 = time.perf_counter()
    spec = dep.spec
    n_steps = int(round(duration_s / spec.control_dt))
    rng = np.random.default_rng(seed)
    vx = np.linspace(0.3, 0.6, episodes) if episodes > 1 else np.array([0.45])
    start = np.stack([np.full(episodes, centre[0]), np.full(episodes, centre[1]),
                      rng.uniform(-0.1, 0.1, episodes)], axis=-1)  # fmt: skip
    command = torch.zeros(episodes, 3)
    command[:, 0] = torch.from_numpy(vx.astype(np.float32))
    ep, _ = start_episodes(dep, command, seed, n_steps, start_pose=start)
    done = np.zeros(episodes, dtype=bool)
    done_step = np.full(episodes, -1)
    errs = np.full((n_steps, episodes, 4), np.nan)  # own foot, own CoM, consistent foot, CoM
    edges = _EdgeContacts(dep.model, episodes)
    steps_taken = np.zeros(episodes, dtype=np.int64)
    fields = ("time", "pelvis_pos_w", "pelvis_yaw_w", "command_wz", "sole_pos_w",
              "ref_com_pos_w", "ref_swing_pos_w", "stance_left")  # fmt: skip
    trace = {k: [] for k in fields} if record else None
    if trace is not None:
        _record_row(trace, dep, ep, 0.0, 0.0)
    obs = dep.obs(ep, command.numpy())
    for k in range(n_steps):
        a = dep.act(obs)
        live = ~ep.fallen & ~done
        if not live.any():
            break
        stance_before = ep.gait.stance_left.numpy().copy()
        dep.physics(ep, dep.targets(a, ep.ref), frozen=done)
        rows = np.flatnonzero(live)
        swing = dep.advance(ep, command, a, rows)
        steps_taken[rows] += ep.gait.stance_left.numpy()[rows] != stance_before[rows]
        edges(ep.state, rows[~ep.fallen[rows]])
        qpos = dep.qpos(ep.state)
        cref = (
            ep.ref
            if consistent is None
            else consistent_reference(
                command, ep.gait, spec.reference, consistent[0].index, consistent[1]
            )
        )
        for j, ref in enumerate((ep.ref, cref)):
            e_foot = np.linalg.norm(swing - ref.swing_pos_w.numpy(), axis=-1)
            e_com = np.linalg.norm(qpos[:, :3] - ref.com_pos_w.numpy(), axis=-1)
            errs[k, rows, 2 * j], errs[k, rows, 2 * j + 1] = e_foot[rows], e_com[rows]
        reached = live & ~ep.fallen & (qpos[:, 0] - centre[0] >= goal_m)
        done_step[reached] = k + 1
        done |= reached
        if heading_gain > 0:
            wz = heading_command(qpos, heading_gain, spec.reference.cmd_max[2])
            command[:, 2] = torch.from_numpy(wz.astype(np.float32))
        if trace is not None and live[0]:
            _record_row(trace, dep, ep, (k + 1) * spec.control_dt, float(command[0, 2]))
        obs = dep.obs(ep, command.numpy())
    result = _result(name, ep, done, done_step, errs, edges, steps_taken, vx, spec.control_dt, t0)
    return result, (_recording(trace, dep, centre, goal_m) if trace is not None else None)


def _result(name, ep: Episodes, done, done_step, errs, edges, steps_taken, vx, dt, t0):
    ok = ~ep.fallen
    E = ok.size

    def mean_err(j: int) -> float:
        return float(np.nanmean(errs[:, ok, j])) if ok.any() else math.nan

    return TerrainResult(
        terrain=name,
        episodes=E,
        falls=int(ep.fallen.sum()),
        fall_rate=float(ep.fallen.mean()),
        success_rate=float((done & ok).mean()),
        foot_err_m=mean_err(0),
        com_err_m=mean_err(1),
        foot_err_consistent_m=mean_err(2),
        com_err_consistent_m=mean_err(3),
        edge_contacts_per_step=float(edges.onsets.sum() / max(int(steps_taken.sum()), 1)),
        mean_time_to_goal_s=float(done_step[done].mean() * dt) if done.any() else math.nan,
        commands_mps=(float(vx.min()), float(vx.max())),
        wall_s=time.perf_counter() - t0,
    )


def evaluate_terrains(
    onnx_path: str | os.PathLike,
    names: list[str] | None = None,
    episodes: int = 32,
    duration_s: float = 25.0,
    seed: int = 0,
    nthread: int | None = None,
    cases: dict[str, TerrainCase] | None = None,
    map_error: MapError | None = None,
    recordings: dict[str, ClimbRecording] | None = None,
    heading_gain: float = 0.0,
) -> list[TerrainResult]:
    """Run the exported policy on each named case (default: all of ``cases``).

    Args:
        onnx_path: ``policy.onnx`` with its sidecar.
        names: Case names to run.
        episodes: Episodes per case (one batch; commands 0.3-0.6 m/s spread over them).
        duration_s: Episode length (s).
        seed: Seed of the start headings and leg offsets.
        nthread: Physics threads.
        cases: The cases (default :data:`TERRAIN_CASES`).
        map_error: Error of the deployment's terrain map (default: exact).
        recordings: Filled with episode 0's :class:`ClimbRecording` of every case when given.
        heading_gain: > 0: hold the heading toward the flight with this gain (1/s; module
            docstring); 0: the yaw-rate command is 0.

    Raises:
        ConfigError: An unknown case name, or no episodes.
    """
    cases = TERRAIN_CASES if cases is None else cases
    names = list(cases) if names is None else names
    unknown = [n for n in names if n not in cases]
    if unknown or episodes < 1 or not duration_s > 0 or not heading_gain >= 0:
        raise ConfigError(
            f"unknown terrains {unknown} (known: {list(cases)}) or episodes < 1 / "
            f"duration <= 0 / heading_gain < 0 ({episodes}, {duration_s}, {heading_gain})"
        )
    spec = load_interface(onnx_path)
    own_is_consistent = spec.reference_kind == "terrain_consistent"
    cmp_cfg = spec.consistency if own_is_consistent else foot_consistency()
    results = []
    for name in names:
        case = cases[name]
        margin = (spec.consistency or ConsistencyConfig()).foothold_margin_m
        model, terrain, centre = build_case(case, spec.physics_dt, seed, map_error, margin)
        consistent = None
        if not own_is_consistent:
            # The same tile with the comparison reference's foothold margin; no second model.
            grid = case_grid(case, seed, cmp_cfg.foothold_margin_m)
            consistent = (perceived_terrain(grid, map_error or MapError()), cmp_cfg)
        dep = Deployment(spec, min(nthread or os.cpu_count() or 1, episodes), model, terrain)
        try:
            with torch.inference_mode():
                res, rec = run_case(dep, name, centre, case.goal_m, episodes, duration_s, seed,
                                    record=recordings is not None,
                                    consistent=consistent,
                                    heading_gain=heading_gain)  # fmt: skip
            results.append(res)
            if rec is not None:
                recordings[name] = rec
        finally:
            dep.close()
    return results


def table(results: list[TerrainResult]) -> str:
    """Markdown table of the terrain results."""
    head = ("| terrain | episodes | falls | success | foot err m | CoM err m | vs consistent "
            "ref: foot / CoM m | edge contacts / step | time to goal s |")  # fmt: skip
    rows = [head, "|" + "---|" * 9]
    for r in results:
        rows.append(
            f"| {r.terrain} | {r.episodes} | {r.falls} | {r.success_rate:.2f} | "
            f"{r.foot_err_m:.3f} | {r.com_err_m:.3f} | "
            f"{r.foot_err_consistent_m:.3f} / {r.com_err_consistent_m:.3f} | "
            f"{r.edge_contacts_per_step:.3f} | {r.mean_time_to_goal_s:.1f} |"
        )
    return "\n".join(rows)
