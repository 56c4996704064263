"""The deployment loop: one exported policy in a MuJoCo scene (:class:`Deployment`), standing
starts (:func:`start_episodes`) and the control step.

One control step k (the training env's order):

1. ``a_k = clip(onnx(o_k), +-action_clip)``; zero-action targets ``q_0``: the default pose (the
   shoulder pitch joints, when held, at the reference's ``arm_pitch`` of the current gait state;
   with the sidecar's ``action_offset`` of kind ``"reference"`` the leg hinges at the leg IK of
   the reference, :func:`torchref.feedforward.zero_action_targets`); held joints at ``q_0``,
   driven joints at ``q_0 + action_scale * a_k``;
2. ``decimation`` physics steps with the targets held (``mujoco.rollout``, fallen episodes are
   frozen and no longer stepped);
3. the gait clock advances by ``control_dt``; at a stance switch the *measured* swing sole
   (forward kinematics of the new state) becomes the stance foot;
4. the reference at the new gait state; the observation ``o_{k+1}`` of the new state.

Episodes start standing: the ``knees_bent`` keyframe with the hinges at the sidecar's
``default_joint_pos`` (legs offset by U(+-0.02) rad per episode), a random heading, the lowest
sole on the ground (z = 0, or the terrain under it) and a standing gait state at phase 0.

The reference is the one the sidecar's ``reference_source`` names: the flat LIP reference, or the
terrain-consistent one (:func:`torchref.consistency.consistent_reference`, the function the
training env calls) on the deployment's :class:`SceneTerrain`; a kind this package cannot build
is refused when the sidecar is parsed. The height scan is
:func:`torchref.terrain.scan.height_scan` of the same terrain, the function the env's term calls.

Where a deployment differs from the training env on purpose: the sole poses (stance switch,
swing-foot error) come from forward kinematics of the state after the physics, whereas the env
reads MuJoCo's frame sensors, which ``mj_step`` computes *before* its last integration (one
physics step stale); a fall is checked at every physics step, not only at the control steps;
the command is constant per episode.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import mujoco
import numpy as np
import torch
from mujoco import rollout

from torchref.deploy.interface import PolicySpec, SceneTerrain, check_session, open_session
from torchref.deploy.observation import (
    JointIndex,
    actuator_controls,
    base_targets,
    joint_index,
    observe,
    policy_reference,
)
from torchref.exceptions import ConfigError
from torchref.gait import GaitState
from torchref.reference import Reference
from torchref.robots.g1_scene import DEFAULT_KEY, build_model

LEG_OFFSET_RAD = 0.02
"""Half range of the per-episode uniform offsets of the leg joints at the start."""

_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS


@functools.lru_cache(maxsize=2)
def scene_model(physics_dt: float) -> mujoco.MjModel:
    """The default full-contact G1 scene on the plane (compiled once per process; read only)."""
    return build_model(None, timestep=physics_dt)


def yaw_quat(yaw: np.ndarray) -> np.ndarray:
    """The wxyz quaternion of a rotation about z by ``yaw`` (rad). Shape: (...) -> (..., 4)."""
    yaw = np.asarray(yaw, dtype=np.float64)
    z = np.zeros_like(yaw)
    return np.stack([np.cos(0.5 * yaw), z, z, np.sin(0.5 * yaw)], axis=-1)


def yaw_of(quat_wxyz: np.ndarray) -> np.ndarray:
    """Yaw (rad) of wxyz quaternions. Shape: (..., 4) -> (...)."""
    w, x, y, z = np.moveaxis(quat_wxyz, -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _cos_tilt(quat_wxyz: np.ndarray) -> np.ndarray:
    """``R[2, 2]``: cosine of the angle between the body z axis and the world z axis."""
    x, y = quat_wxyz[..., 1], quat_wxyz[..., 2]
    return 1.0 - 2.0 * (x * x + y * y)


class SoleKinematics:
    """Sole poses by forward kinematics of qpos (MuJoCo's sensors after ``mj_step`` describe the
    state *before* the last integration; a robot measures the current one)."""

    def __init__(self, model: mujoco.MjModel, sites: tuple[int, int]) -> None:
        self.model, self.sites = model, sites
        self.data = mujoco.MjData(model)

    def __call__(self, qpos: np.ndarray, pos: np.ndarray, yaw: np.ndarray, rows) -> None:
        """Write the poses of the episodes ``rows`` (the others keep theirs: frozen).

        Args:
            qpos: Shape: (B, nq).
            pos: Sole positions (left, right), updated in place. Shape: (B, 2, 3).
            yaw: Sole yaws (left, right), updated in place. Shape: (B, 2).
            rows: Episode indices to update.
        """
        d, model, (i, j) = self.data, self.model, self.sites
        dq, xpos, xmat = d.qpos, d.site_xpos, d.site_xmat  # views, bound once
        for b in rows:
            dq[:] = qpos[b]
            mujoco.mj_kinematics(model, d)
            pos[b, 0], pos[b, 1] = xpos[i], xpos[j]
            yaw[b] = np.arctan2(xmat[[i, j], 3], xmat[[i, j], 0])  # yaw of the sole's x axis


def standing_states(spec: PolicySpec, model, idx: JointIndex, episodes: int, seed: int,
                    start_pose: np.ndarray | None = None,
                    terrain: SceneTerrain | None = None):  # fmt: skip
    """Standing starts: ``(states (E, nstate), yaw0 (E,))``; episode e draws from
    ``default_rng((seed, e))``, so it starts alike in every command set. ``start_pose``
    ``(E, 3)`` (x, y, yaw) replaces the random heading and the origin. The lowest sole stands
    on the terrain under it (z = 0 without a terrain)."""
    d = mujoco.MjData(model)
    states = np.empty((episodes, mujoco.mj_stateSize(model, _FULL)))
    yaw0 = np.empty(episodes)
    for e in range(episodes):
        rng = np.random.default_rng((seed, e))
        yaw0[e] = rng.uniform(-math.pi, math.pi)
        mujoco.mj_resetDataKeyframe(model, d, model.key(DEFAULT_KEY).id)
        q = spec.default_joint_pos.copy()
        q[idx.legs] += rng.uniform(-LEG_OFFSET_RAD, LEG_OFFSET_RAD, idx.legs.size)
        d.qpos[idx.all_qadr] = q
        d.qpos[0:3] = 0.0
        if start_pose is not None:
            d.qpos[0:2], yaw0[e] = start_pose[e, :2], start_pose[e, 2]
        d.qpos[3:7] = yaw_quat(np.array(yaw0[e]))
        d.qvel[:] = 0.0
        mujoco.mj_kinematics(model, d)
        soles = np.stack([d.site_xpos[s] for s in idx.soles])
        ground = terrain.height_at(soles[:, :2]) if terrain is not None else np.zeros(2)
        d.qpos[2] = float(np.max(ground - soles[:, 2]))  # the lowest sole on the ground
        mujoco.mj_getState(model, d, states[e], _FULL)
    return states, yaw0


@dataclass
class Episodes:
    """The batch of episodes of one command set while it runs (numpy unless noted)."""

    state: np.ndarray
    """Full-physics states. Shape: (E, nstate)."""
    gait: GaitState
    """Gait state (torch, float32)."""
    ref: Reference
    """Reference at the current gait state (torch, float32)."""
    last_action: np.ndarray
    """Shape: (E, n_a), float32."""
    fallen: np.ndarray
    """Shape: (E,), bool."""
    fall_step: np.ndarray
    """Control step count at the fall (n_steps if none). Shape: (E,)."""
    sole_pos: np.ndarray
    """Measured sole positions (left, right). Shape: (E, 2, 3)."""
    sole_yaw: np.ndarray
    """Measured sole yaws (left, right). Shape: (E, 2)."""


class Deployment:
    """One exported policy deployed in a MuJoCo scene: the model, the ONNX session, the joint
    index and a physics thread pool, shared by every batch of episodes run on it.

    Args:
        spec: The interface (:func:`load_interface`).
        nthread: Physics threads of :meth:`physics`.
        model: The scene (default: the flat plane of :func:`scene_model`); any model from
            :func:`~torchref.robots.g1_scene.build_model` with extra geoms (e.g. obstacles) works.
        terrain: The scene's terrain as the deployment sees it (None: the plane z = 0): the
            height scan, the terrain-consistent reference, standing starts and falls read it.
    """

    def __init__(self, spec: PolicySpec, nthread: int = 1, model: mujoco.MjModel | None = None,
                 terrain: SceneTerrain | None = None):  # fmt: skip
        self.spec = spec
        self.terrain = terrain
        if terrain is not None and model is None:
            raise ConfigError("a deployment on a terrain needs the scene model with that terrain")
        consistent = spec.reference_kind == "terrain_consistent"
        if consistent and terrain is not None and terrain.index is None:
            raise ConfigError("a terrain-consistent policy needs the terrain's foothold index")
        self.model = scene_model(spec.physics_dt) if model is None else model
        self.idx = joint_index(spec, self.model)
        self.sess = open_session(spec.onnx_path)
        check_session(spec, self.sess)
        self.soles = SoleKinematics(self.model, self.idx.soles)
        self.nthread = max(1, nthread)
        self.pool = rollout.Rollout(nthread=self.nthread)
        self.datas = [mujoco.MjData(self.model) for _ in range(self.nthread)]
        self.nq, self.nv = self.model.nq, self.model.nv
        self._base: tuple[Reference, np.ndarray] | None = None

    def close(self) -> None:
        """Stop the physics threads."""
        self.pool.close()

    def qpos(self, state: np.ndarray) -> np.ndarray:
        return state[:, 1 : 1 + self.nq]

    def qvel(self, state: np.ndarray) -> np.ndarray:
        return state[:, 1 + self.nq : 1 + self.nq + self.nv]

    def base(self, ref: Reference) -> np.ndarray:
        """:func:`base_targets` of ``ref``, computed once per reference (the observation and
        the next targets share it)."""
        if self._base is None or self._base[0] is not ref:
            self._base = (ref, base_targets(self.spec, self.idx, ref))
        return self._base[1]

    def obs(self, ep: Episodes, command: np.ndarray) -> np.ndarray:
        s = ep.state
        return observe(self.spec, self.idx, self.qpos(s), self.qvel(s),
                        ep.gait.phase_time.numpy(), ep.gait.stance_left.numpy(),
                        ep.last_action, command, self.base(ep.ref), self.terrain)  # fmt: skip

    def reference(self, command: torch.Tensor, gait: GaitState) -> Reference:
        """:func:`policy_reference` on this deployment's terrain."""
        return policy_reference(self.spec, command, gait, self.terrain)

    def ground(self, xy_w: np.ndarray) -> np.ndarray:
        """Terrain height under world points (0 on the plane). Shape: (..., 2) -> (...)."""
        if self.terrain is None:
            return np.zeros(xy_w.shape[:-1])
        return self.terrain.height_at(xy_w)

    def act(self, obs: np.ndarray) -> np.ndarray:
        a = self.sess.run(["actions"], {"proprio": obs})[0]
        return np.clip(a, -self.spec.action_clip, self.spec.action_clip).astype(np.float32)

    def targets(self, action: np.ndarray, ref: Reference) -> np.ndarray:
        return actuator_controls(self.spec, self.idx, action, self.base(ref))

    def physics(self, ep: Episodes, ctrl: np.ndarray, frozen: np.ndarray | None = None) -> None:
        """``decimation`` steps of the live episodes (not fallen, not ``frozen`` (E,)); a fall
        at any physics step freezes it."""
        live = np.flatnonzero(~ep.fallen if frozen is None else ~ep.fallen & ~frozen)
        if live.size == 0:
            return
        n = self.spec.decimation
        out = np.empty((live.size, n, ep.state.shape[1]))
        ctrl_seq = np.repeat(ctrl[live, None], n, axis=1)
        self.pool.rollout([self.model] * live.size, self.datas, ep.state[live], ctrl_seq,
                          nstep=n, state=out, skip_checks=True)  # fmt: skip
        ep.state[live] = out[:, -1]
        qpos = out[:, :, 1 : 1 + self.nq]
        low = qpos[:, :, 2] - self.ground(qpos[:, :, :2]) < self.spec.fall_height_m
        tilted = _cos_tilt(qpos[:, :, 3:7]) < math.cos(self.spec.max_tilt_rad)
        bad = ~np.isfinite(out[:, -1]).all(axis=-1)
        ep.fallen[live] = (low | tilted).any(axis=1) | bad

    def advance(self, ep: Episodes, command: torch.Tensor, action: np.ndarray,
                stepped) -> np.ndarray:  # fmt: skip
        """Steps 3-4 after the physics: the measured soles of the episodes ``stepped``, the gait
        clock (a stance switch takes the measured swing sole), the reference at ``command``
        (Shape: (E, 3), float32) and ``last_action``. Returns the swing sole (E, 3)."""
        spec = self.spec
        qpos = self.qpos(ep.state)
        self.soles(qpos, ep.sole_pos, ep.sole_yaw, stepped)
        sole_pos, sole_yaw = ep.sole_pos, ep.sole_yaw
        ar = np.arange(qpos.shape[0])
        swing = ep.gait.stance_left.numpy().astype(np.int64)  # left stance: the right swings
        ep.gait = ep.gait.advance(
            spec.control_dt, spec.reference,
            torch.from_numpy(sole_pos[ar, swing].astype(np.float32)),
            torch.from_numpy(sole_yaw[ar, swing].astype(np.float32)),
        )  # fmt: skip
        ep.ref = self.reference(command, ep.gait)
        ep.last_action = action
        return sole_pos[ar, ep.gait.stance_left.numpy().astype(np.int64)]


def start_episodes(
    dep: Deployment,
    command: torch.Tensor,
    seed: int,
    n_steps: int = 0,
    start_pose: np.ndarray | None = None,
) -> tuple[Episodes, np.ndarray]:
    """Standing starts of E episodes (module docstring) and their gait state and reference.

    Args:
        dep: The deployment.
        command: The first SE(2) command of each episode. Shape: (E, 3), float32.
        seed: Seed of the start poses (heading, leg offsets); episode e uses ``(seed, e)``.
        n_steps: Episode length in control steps (the fall step of episodes that do not fall).
        start_pose: Pelvis ``(x, y, yaw)`` per episode (None: the origin, a random heading).
            Shape: (E, 3).

    Returns:
        ``(episodes, initial yaw (E,))``.
    """
    spec, E = dep.spec, command.shape[0]
    state, yaw0 = standing_states(spec, dep.model, dep.idx, E, seed, start_pose, dep.terrain)
    gait = GaitState.standing(
        E, spec.reference,
        base_xy_w=torch.from_numpy(state[:, 1:3].astype(np.float32)),
        base_yaw_w=torch.from_numpy(yaw0.astype(np.float32)),
        ground_z_w=torch.from_numpy(dep.ground(state[:, 1:3]).astype(np.float32)),
        stance_left=torch.full((E,), spec.first_stance_left, dtype=torch.bool),
        phase_time=torch.zeros(E),
    )  # fmt: skip
    ep = Episodes(state=state, gait=gait, ref=dep.reference(command, gait),
                  last_action=np.zeros((E, spec.num_actions), np.float32),
                  fallen=np.zeros(E, bool), fall_step=np.full(E, n_steps),
                  sole_pos=np.empty((E, 2, 3)), sole_yaw=np.empty((E, 2)))  # fmt: skip
    dep.soles(state[:, 1 : 1 + dep.nq], ep.sole_pos, ep.sole_yaw, range(E))
    return ep, yaw0
