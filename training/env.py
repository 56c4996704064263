"""The G1 locomotion environment for rsl-rl PPO (an ``rsl_rl.env.VecEnv``).

One control step (50 Hz by default):

1. actions -> joint position targets ``default + action_scale * a``; ``decimation`` physics
   steps on the backend (C MuJoCo rollout or MuJoCo Warp) with pushes applied as velocity kicks;
2. the simulated outputs (pelvis pose and twist from qpos/qvel; sole poses and velocities,
   CoM, torso and link poses, contacts from the model's sensors) as torch tensors;
3. gait phase advances; at a stance switch the swing foot's *measured* sole becomes the new
   stance foot; commands update; the reference is generated for every env (flat, or
   terrain-consistent for ``consistent_reference``);
4. rewards (free functions, weights in :class:`~training.config.RewardConfig`), terminations
   (fall, tilt, non-finite or diverged physics, timeout -> ``time_outs``), curriculum and
   resets of the finished envs only;
5. observations as a TensorDict: ``policy`` (noised proprioception, command, phase), ``critic``
   (noise-free + privileged), and the depth images when enabled.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
import math
import time
from dataclasses import dataclass

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from torchref.angles import rotate_xy, wrap_to_pi
from torchref.clf import G1CLFReward, g1_objective_outputs, reference_state
from torchref.consistency import ConsistencyConfig, make_consistent
from torchref.gait import GaitState
from torchref.kinematics import G1Kinematics
from torchref.reference import Reference, flat_reference
from torchref.rotations import quat_mul
from torchref.terrain import generator as tgen
from torchref.terrain.footholds import build_footholds
from torchref.terrain.index import build_index
from training import commands as cmds
from training import curriculum, observations, rewards, terminations
from training import randomization as dr
from training.backends.model import FRAME_BODIES, build_model, model_info, sensor_slices
from training.backends.mujoco_rollout import MujocoRolloutBackend, model_pool
from training.config import EnvConfig

SHOULDER_PITCH = (15, 22)
"""Indices of the left/right shoulder-pitch joints among the 29 hinges."""


@dataclass
class SimOutputs:
    """Measured outputs of the simulation after a control step (world frame unless ``_b``)."""

    base_pos_w: torch.Tensor
    """Pelvis position. Shape: (B, 3)."""
    base_quat_w: torch.Tensor
    """Pelvis orientation, wxyz. Shape: (B, 4)."""
    base_lin_vel_w: torch.Tensor
    """Pelvis linear velocity. Shape: (B, 3)."""
    base_ang_vel_b: torch.Tensor
    """Pelvis angular velocity in the pelvis frame. Shape: (B, 3)."""
    joint_pos: torch.Tensor
    """Hinge angles. Shape: (B, 29)."""
    joint_vel: torch.Tensor
    """Hinge rates. Shape: (B, 29)."""
    sole_pos_w: torch.Tensor
    """Sole positions (left, right). Shape: (B, 2, 3)."""
    sole_quat_w: torch.Tensor
    """Sole orientations (left, right), wxyz. Shape: (B, 2, 4)."""
    sole_vel_w: torch.Tensor
    """Sole linear velocities (left, right). Shape: (B, 2, 3)."""
    com_pos_w: torch.Tensor
    """Whole-body CoM. Shape: (B, 3)."""
    com_vel_w: torch.Tensor
    """Whole-body CoM velocity. Shape: (B, 3)."""
    body_pos_w: torch.Tensor
    """Positions of ``FRAME_BODIES`` (torso first). Shape: (B, 9, 3)."""
    body_quat_w: torch.Tensor
    """Orientations of ``FRAME_BODIES``, wxyz. Shape: (B, 9, 4)."""
    foot_contact: torch.Tensor
    """Whether each foot touches the ground (left, right). Shape: (B, 2), bool."""
    self_contacts: torch.Tensor
    """Number of self contacts. Shape: (B,)."""


def quat_yaw(quat_wxyz: torch.Tensor) -> torch.Tensor:
    """Yaw of wxyz quaternions of any leading shape (rad)."""
    w, x, y, z = quat_wxyz.unbind(-1)
    return torch.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class G1Env(VecEnv):
    """Batched G1 environment (see the module docstring).

    Args:
        cfg: Environment configuration.
    """

    def __init__(self, cfg: EnvConfig) -> None:
        self.cfg = cfg
        self.num_envs = cfg.num_envs
        self.device = torch.device(cfg.device)
        self.dt = cfg.control_dt
        self.max_episode_length = cfg.max_episode_length
        B, dev = self.num_envs, self.device
        self.gen = torch.Generator(device=dev)
        self.gen.manual_seed(cfg.seed)
        self._build_terrain()
        model = _compiled_model(dataclasses.astuple(cfg.terrain), cfg.sim.physics_dt, self.grid)
        self.model = model
        self.info = model_info(model)
        self.slices = sensor_slices(model)
        pool = model_pool(model, cfg.sim.num_model_variants if cfg.randomization.enabled else 1)
        self.dr_draws = dr.randomize_model_pool(pool, cfg.randomization, seed=cfg.seed)
        self.backend = self._make_backend(pool)
        self.num_actions = model.nu
        f32 = {"dtype": torch.float32, "device": dev}
        self.default_qpos = torch.tensor(self.info.default_qpos, **f32)
        # The CLF joint objective references the waist and arms to zero (shoulder pitch swings
        # about zero): a zero action holds that nominal upper body, the legs keep the keyframe.
        self.default_qpos[7 + 12 :] = 0.0
        self.default_joint_pos = self.default_qpos[7:]
        self.kp = torch.tensor(self.info.kp, **f32)
        self.kd = torch.tensor(self.info.kd, **f32)
        self.joint_lower = torch.tensor(self.info.joint_range[:, 0], **f32)
        self.joint_upper = torch.tensor(self.info.joint_range[:, 1], **f32)
        self.torque_limit = torch.tensor(self.info.torque_limit, **f32)
        oc = cfg.observations
        self.scan_points_b = observations.height_scan_points_b(
            oc.height_scan_size, oc.height_scan_spacing, dev, torch.float32
        )
        # Buffers.
        self.episode_length_buf = torch.zeros(B, dtype=torch.long, device=dev)
        self.actions = torch.zeros(B, self.num_actions, **f32)
        self.last_actions = torch.zeros_like(self.actions)
        self.joint_offset = torch.zeros(B, self.num_actions, **f32)
        self.push_timer = torch.zeros(B, **f32)
        self.spawn_xy = torch.zeros(B, 2, **f32)
        self.commanded_m = torch.zeros(B, **f32)
        self.levels = torch.zeros(B, dtype=torch.long, device=dev)
        self.cols = torch.arange(B, device=dev) % max(1, self.num_cols)
        if self.grid is not None:
            top = max(0, min(cfg.terrain.max_init_level, self.grid.num_levels - 1))
            self.levels = torch.randint(0, top + 1, (B,), generator=self.gen, device=dev)
        self.command_state = cmds.CommandState.zeros(B, dev)
        self.command = torch.zeros(B, 3, **f32)
        self.gait = GaitState.standing(B, cfg.reference, device=dev)
        self.ref: Reference | None = None
        self.kin = _kinematics(str(dev))
        clf_cfg = dataclasses.replace(cfg.rewards.clf, dt=self.dt)
        self.clf = G1CLFReward(clf_cfg, device=dev, dtype=torch.float32)
        self.V_prev = {k: torch.zeros(B, **f32) for k in self.clf.objectives}
        self.has_prev = torch.zeros(B, dtype=torch.bool, device=dev)
        self.clf_log: dict[str, torch.Tensor] = {}
        self.bank = self._reference_bank() if cfg.init_on_reference else None
        self.depth_camera = None
        self._depth = self._depth_clean = None
        self._frame = 0
        if oc.depth:
            from training.depth import DepthCamera  # the renderer is only needed with depth

            self.depth_camera = DepthCamera(
                B,
                self.heightfield,
                FRAME_BODIES[1:],
                dev,
                cfg.randomization.intrinsics_scale if cfg.randomization.enabled else (1.0, 1.0),
                gen=self.gen,
            )
        self.episode_sums: dict[str, torch.Tensor] = {}
        self.timing: dict[str, float] | None = None
        """Seconds per step section, accumulated when set to a dict (benchmarks; on CUDA it
        synchronises at every section boundary, so leave it None in training)."""
        self._track_sum = torch.zeros(2, dtype=torch.float64, device=dev)
        self._track_n = 0
        self._obs: TensorDict | None = None
        self.reset()

    # --- construction ------------------------------------------------------------------------

    def _build_terrain(self) -> None:
        t = self.cfg.terrain
        self.foothold_index = None
        self.consistency = ConsistencyConfig(modify=self.cfg.consistent_reference)
        if t.kind == "flat":
            # On the plane the terrain-consistent reference equals the flat one.
            self.grid, self.num_cols, self.heightfield = None, 1, None
            return
        kw = {"size_m": t.size_m, "border_m": t.border_m, "platform_m": t.platform_m}
        if t.kind == "curriculum" and t.columns:
            cols = tuple(tgen.TerrainType[c.upper()] for c in t.columns)
            tc = tgen.TerrainConfig(columns=cols, num_levels=t.num_levels, seed=t.seed, **kw)
        elif t.kind == "curriculum":
            tc = tgen.curriculum_config(num_levels=t.num_levels, seed=t.seed, **kw)
        else:
            kind = tgen.TerrainType[t.kind.upper()]
            tc = tgen.single_config(kind, num_levels=t.num_levels, seed=t.seed, **kw)
        self.grid = tgen.generate(tc)
        self.num_cols = self.grid.num_cols
        self.heightfield = self.grid.heightfield.to(self.device)
        self.origins_w = self.grid.origins_w.to(self.device)
        if self.cfg.consistent_reference:
            index = build_index(build_footholds(self.grid), self.grid.heightfield)
            self.foothold_index = index.to(self.device, torch.float32)

    def _make_backend(self, pool):
        s = self.cfg.sim
        if s.backend == "rollout":
            return MujocoRolloutBackend(pool, self.num_envs, s.decimation, nthread=s.nthread)
        from training.backends.mujoco_warp import MujocoWarpBackend

        return MujocoWarpBackend(
            pool,
            self.num_envs,
            s.decimation,
            device=s.warp_device,
            nconmax=s.warp_nconmax,
            njmax=s.warp_njmax,
        )

    # --- helpers ------------------------------------------------------------------------------

    def ground_height(self, xy_w: torch.Tensor) -> torch.Tensor:
        """Terrain height under points. Shape: (N, 2) -> (N,)."""
        if self.heightfield is None:
            return torch.zeros_like(xy_w[:, 0])
        return self.heightfield.height_at(xy_w)

    def read_outputs(self) -> SimOutputs:
        """The measured outputs after the last physics step, on the env device (float32)."""
        qpos = self.backend.qpos.to(self.device, torch.float32)
        qvel = self.backend.qvel.to(self.device, torch.float32)
        s = self.backend.sensordata.to(self.device, torch.float32)
        sl = self.slices

        def pair(fmt):
            return torch.stack([s[:, sl[fmt.format(side)]] for side in ("left", "right")], dim=1)

        bodies_p = torch.stack([s[:, sl[f"{b}_pos"]] for b in FRAME_BODIES], dim=1)
        bodies_q = torch.stack([s[:, sl[f"{b}_quat"]] for b in FRAME_BODIES], dim=1)
        contact = torch.cat([s[:, sl["left_foot_contact"]], s[:, sl["right_foot_contact"]]], dim=-1)
        return SimOutputs(
            base_pos_w=qpos[:, :3],
            base_quat_w=qpos[:, 3:7],
            base_lin_vel_w=qvel[:, :3],
            base_ang_vel_b=qvel[:, 3:6],
            joint_pos=qpos[:, 7:],
            joint_vel=qvel[:, 6:],
            sole_pos_w=pair("{}_foot_pos"),
            sole_quat_w=pair("{}_foot_quat"),
            sole_vel_w=pair("{}_foot_linvel"),
            com_pos_w=s[:, sl["com_pos"]],
            com_vel_w=s[:, sl["com_linvel"]],
            body_pos_w=bodies_p,
            body_quat_w=bodies_q,
            foot_contact=contact > 0,
            self_contacts=s[:, sl["self_contact"]][:, 0],
        )

    def reference(self, out: SimOutputs | None = None) -> Reference:
        """The reference of every env at its current phase: the flat LIP reference, made
        terrain-consistent (footstep projection, swing over the terrain hull, CoM on the step
        line; :mod:`torchref.consistency`) unless ``consistent_reference`` is False."""
        ref = flat_reference(self.command, self.gait, self.cfg.reference)
        if self.foothold_index is not None:
            ref, _ = make_consistent(
                ref, self.foothold_index, self.cfg.reference.T, self.consistency
            )
        return ref

    # --- VecEnv -------------------------------------------------------------------------------

    def get_observations(self) -> TensorDict:
        return self._obs

    def reset(self) -> TensorDict:
        """Reset every env; returns the observations."""
        mask = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        self._reset_envs(mask)
        out = self.read_outputs()
        self.ref = self.reference(out)
        self._obs = self._observations(out, self.ref)
        return self._obs

    def step(self, actions: torch.Tensor):
        cfg = self.cfg
        B, dev = self.num_envs, self.device
        a = actions.to(dev, torch.float32).clamp(-cfg.action_clip, cfg.action_clip)
        self.last_actions, self.actions = self.actions, a
        targets = self.default_joint_pos + cfg.action_scale * a
        with self._timed("physics"):
            self._apply_pushes()
            diverged = self.backend.step(targets).to(dev)
            out = self.read_outputs()
        self.episode_length_buf += 1
        with self._timed("reference"):
            # Gait: a stance switch lands the swing foot where it actually is.
            stance_idx = (~self.gait.stance_left).long()  # 1 = right stance, so left swings
            swing_idx = 1 - stance_idx
            ar = torch.arange(B, device=dev)
            swing_pos = out.sole_pos_w[ar, swing_idx]
            swing_yaw = quat_yaw(out.sole_quat_w[ar, swing_idx])
            switched = self.gait.phase_time + self.dt >= cfg.reference.T
            self.gait = self.gait.advance(self.dt, cfg.reference, swing_pos, swing_yaw)
            base_yaw = quat_yaw(out.base_quat_w)
            self.command = cmds.update(
                self.command_state, self.dt, out.base_pos_w[:, :2], base_yaw, cfg.commands, self.gen
            )
            self.commanded_m += self.command[:, :2].norm(dim=-1) * self.dt
            self.ref = self.reference(out)

        # Terminations.
        ground = self.ground_height(out.base_pos_w[:, :2])
        grav_b = observations.projected_gravity_b(out.base_quat_w)
        bad = diverged | terminations.non_finite(out.base_pos_w, out.joint_vel)
        failed = (
            terminations.fell(out.base_pos_w[:, 2] - ground, cfg.fall_height_m)
            | terminations.tilted(grav_b, cfg.max_tilt_rad)
        ) & ~bad
        time_outs = terminations.timed_out(self.episode_length_buf, self.max_episode_length)
        time_outs &= ~(failed | bad)
        dones = failed | bad | time_outs

        err = self._tracking_errors(out, self.ref)
        self._track_sum += err.mean(0).double()
        self._track_n += 1
        # The reference jumps at a stance switch: no backward difference across it.
        self.has_prev &= ~switched
        with self._timed("rewards"):
            rew, terms = self._rewards(out, targets, failed)
        rew = torch.where(bad, torch.zeros_like(rew), torch.nan_to_num(rew))
        for k, v in terms.items():
            self.episode_sums[k] = self.episode_sums.get(k, torch.zeros_like(v)) + v
        extras = {"time_outs": time_outs, "log": {}}
        if bool(dones.any()):  # one host sync per step, only to skip the reset work
            with self._timed("reset"):
                extras["log"] = self._episode_log(dones)
                self._reset_envs(dones)
                out = self.read_outputs()
                self.ref = self.reference(out)
        extras["log"].update(self.clf_log)
        extras["log"]["/diverged"] = bad.float().mean()
        extras["log"]["/tracking/swing_foot_m"] = err[:, 0].mean()
        extras["log"]["/tracking/pelvis_m"] = err[:, 1].mean()
        with self._timed("observations"):
            self._obs = self._observations(out, self.ref)
        return self._obs, rew, dones, extras

    # --- internals ----------------------------------------------------------------------------

    def clf_outputs(self, out: SimOutputs | None = None) -> dict:
        """Pelvis, swing-foot and joint outputs of the simulated state against the reference
        (FK of qpos by :class:`~torchref.kinematics.G1Kinematics`)."""
        with self._timed("fk"):
            qpos = self.backend.qpos.to(self.device, torch.float32)
            qvel = self.backend.qvel.to(self.device, torch.float32)
            return g1_objective_outputs(self.ref, self.kin, qpos, qvel)

    @contextlib.contextmanager
    def _timed(self, name: str):
        if self.timing is None:
            yield
            return
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        t = time.perf_counter()
        try:
            yield
        finally:
            if self.device.type == "cuda":
                torch.cuda.synchronize(self.device)
            self.timing[name] = self.timing.get(name, 0.0) + time.perf_counter() - t

    def _reference_bank(self) -> dict:
        """IK start states on the flat reference at random phases, sides and commands, for a
        stance frame at the origin with zero yaw; moved rigidly to each spawn at reset."""
        cfg, dev = self.cfg, self.device
        K = cfg.reference_bank_size
        g = self.gen
        phase = dr.scale_range((K,), (0.0, 0.999 * cfg.reference.T), g, dev)
        side = torch.rand(K, generator=g, device=dev) < 0.5
        st = cmds.CommandState.zeros(K, dev)
        cmds.resample(
            st,
            torch.ones(K, dtype=torch.bool, device=dev),
            torch.zeros(K, 2, device=dev),
            cfg.commands,
            g,
        )
        cmd = st.velocity
        gait = GaitState.standing(K, cfg.reference, stance_left=side, phase_time=phase, device=dev)
        ref = flat_reference(cmd, gait, cfg.reference)
        qpos, qvel, ok = reference_state(self.kin, ref)
        ok = ok & torch.isfinite(qpos).all(-1) & torch.isfinite(qvel).all(-1)
        if not bool(ok.any()):
            return None
        keep = ok.nonzero().flatten()
        return {
            "phase": phase[keep],
            "side": side[keep],
            "cmd": cmd[keep],
            "qpos": qpos[keep],
            "qvel": qvel[keep],
        }

    def _render(self, out: SimOutputs) -> tuple[torch.Tensor, torch.Tensor]:
        """Depth images, re-rendered every ``depth_every`` control steps (a real camera's
        30-35 Hz is every 2nd step at 50 Hz); in between the last frame is held."""
        every = self.cfg.observations.depth_every
        if self._depth is None or self._frame % every == 0:
            with self._timed("render"):
                self._depth, self._depth_clean = self.depth_camera.render(
                    out.body_pos_w[:, 0], out.body_quat_w[:, 0],
                    out.body_pos_w[:, 1:], out.body_quat_w[:, 1:],
                )  # fmt: skip
        self._frame += 1
        return self._depth, self._depth_clean

    def _tracking_errors(self, out: SimOutputs, ref: Reference) -> torch.Tensor:
        """Position errors (m) of the swing sole and the pelvis against the reference (the
        paper's Table III metric). Shape: (B, 2)."""
        ar = torch.arange(self.num_envs, device=self.device)
        swing = out.sole_pos_w[ar, self.gait.stance_left.long()]
        return torch.stack(
            [(ref.swing_pos_w - swing).norm(dim=-1), (ref.com_pos_w - out.base_pos_w).norm(dim=-1)],
            dim=-1,
        )

    def tracking_summary(self) -> dict:
        """Mean tracking errors since construction (syncs; for summaries, not the hot path)."""
        n = max(self._track_n, 1)
        foot, pelvis = (self._track_sum / n).tolist()
        return {"tracking_swing_foot_m": foot, "tracking_pelvis_m": pelvis}

    def _apply_pushes(self) -> None:
        r = self.cfg.randomization
        if not r.enabled or r.push_velocity <= 0:
            return
        self.push_timer -= self.dt
        push = self.push_timer <= 0
        ids = push.nonzero().flatten()
        if ids.numel() == 0:
            return
        kick = dr.push_velocity(ids.numel(), r, self.gen, self.device)
        qpos = self.backend.qpos[ids.to(self.backend.qpos.device)].clone()
        qvel = self.backend.qvel[ids.to(self.backend.qvel.device)].clone()
        qvel[:, :2] += kick.to(qvel)
        self.backend.set_state(ids, qpos, qvel)
        self.push_timer[ids] = dr.scale_range(ids.numel(), r.push_interval_s, self.gen, self.device)

    def _reset_envs(self, mask: torch.Tensor) -> None:
        cfg, dev = self.cfg, self.device
        B = self.num_envs
        ids = mask.nonzero().flatten()
        K = ids.numel()
        if K == 0:
            return
        out = None if self.ref is None else self.read_outputs()
        if self.grid is not None and cfg.curriculum.enabled and out is not None:
            walked = (out.base_pos_w[:, :2] - self.spawn_xy).norm(dim=-1)
            self.levels = curriculum.update_levels(
                self.levels,
                walked,
                self.commanded_m,
                mask,
                self.cfg.terrain.size_m,
                self.grid.num_levels,
                self.gen,
                cfg.curriculum.promote_fraction,
                cfg.curriculum.demote_fraction,
            )
        if self.grid is not None:
            origin = self.origins_w[self.levels[ids], self.cols[ids]]
        else:
            origin = torch.zeros(K, 3, device=dev)
        xy = origin[:, :2] + dr.uniform((K, 2), 0.5, self.gen, dev)
        yaw = dr.uniform((K,), math.pi, self.gen, dev)
        ground = self.ground_height(xy)
        # Gait at a random phase of a random stance side, feet under the base.
        phase = dr.scale_range((B,), (0.0, cfg.reference.T * 0.999), self.gen, dev)
        side = torch.rand(B, generator=self.gen, device=dev) < 0.5
        if self.bank is not None:
            k = torch.randint(0, self.bank["phase"].shape[0], (K,), generator=self.gen, device=dev)
            qpos, qvel = self._place_bank_state(k, xy, yaw, ground)
            phase[ids], side[ids] = self.bank["phase"][k], self.bank["side"][k]
        else:
            qpos = self.default_qpos.repeat(K, 1)
            qpos[:, :2] = xy
            qpos[:, 2] = ground + self.info.standing_height
            qpos[:, 3] = torch.cos(0.5 * yaw)
            qpos[:, 6] = torch.sin(0.5 * yaw)
            qvel = torch.zeros(K, self.backend.nv, device=dev)
        self.backend.set_state(ids, qpos.double(), qvel.double())
        if len(self.backend.pool) > 1:
            var = torch.randint(0, len(self.backend.pool), (K,), generator=self.gen, device=dev)
            self.backend.set_model_variant(ids, var)
        full_xy = torch.zeros(B, 2, device=dev)
        full_xy[ids] = xy
        full_yaw = torch.zeros(B, device=dev)
        full_yaw[ids] = yaw
        full_z = torch.zeros(B, device=dev)
        full_z[ids] = ground
        fresh = GaitState.standing(
            B,
            cfg.reference,
            base_xy_w=full_xy,
            base_yaw_w=full_yaw,
            ground_z_w=full_z,
            stance_left=side,
            phase_time=phase,
            device=dev,
        )
        self.gait = self.gait.reset(mask, fresh)
        self.spawn_xy[ids] = xy
        self.commanded_m[ids] = 0.0
        self.episode_length_buf[ids] = 0
        self.actions[ids] = 0.0
        self.last_actions[ids] = 0.0
        base_xy = torch.zeros(B, 2, device=dev)
        base_xy[ids] = xy
        cmds.resample(self.command_state, mask, base_xy, cfg.commands, self.gen)
        if self.bank is not None:
            # The first command of an episode is the one the start state was solved for.
            self.command_state.mode[ids] = cmds.VELOCITY
            self.command_state.velocity[ids] = self.bank["cmd"][k]
        self.has_prev[ids] = False
        self.command = (
            torch.where(mask[:, None], self.command_state.velocity, self.command)
            * (self.command_state.mode != cmds.STAND)[:, None]
        )
        r = cfg.randomization
        if r.enabled:
            self.joint_offset[ids] = dr.uniform(
                (K, self.num_actions), r.joint_offset, self.gen, dev
            )
            self.push_timer[ids] = dr.scale_range(K, r.push_interval_s, self.gen, dev)
        for v in self.episode_sums.values():
            v[ids] = 0.0
        if getattr(self, "depth_camera", None) is not None:
            self.depth_camera.reset(ids)

    def _place_bank_state(self, k, xy, yaw, ground):
        """Bank states ``k`` moved rigidly: stance frame at (xy, ground) with heading ``yaw``."""
        qpos = self.bank["qpos"][k].clone()
        qvel = self.bank["qvel"][k].clone()
        qpos[:, :2] = xy + rotate_xy(yaw, qpos[:, :2])
        qpos[:, 2] += ground
        half = 0.5 * yaw
        qz = torch.stack(
            [half.cos(), torch.zeros_like(half), torch.zeros_like(half), half.sin()], -1
        )
        qpos[:, 3:7] = quat_mul(qz, qpos[:, 3:7])
        qvel[:, :2] = rotate_xy(yaw, qvel[:, :2])  # world linear velocity; angular is body frame
        return qpos, qvel

    def _rewards(self, out: SimOutputs, targets: torch.Tensor, failed: torch.Tensor):
        rc = self.cfg.rewards
        tau = rewards.pd_torques(
            targets, out.joint_pos, out.joint_vel, self.kp, self.kd, self.torque_limit
        )
        terms = {
            "action_rate": rc.action_rate * rewards.action_rate(self.actions, self.last_actions),
            "torques": rc.torques * rewards.torques_sq(tau),
            "joint_limits": rc.joint_limits
            * rewards.joint_limit_violation(out.joint_pos, self.joint_lower, self.joint_upper),
            "self_collision": rc.self_collision * rewards.self_collision(out.self_contacts),
        }
        clf = self.clf.terms(self.clf_outputs(out), self.V_prev, self.has_prev)
        for name, t in clf.items():
            terms[f"clf_{name}"] = rc.clf_scale * t.r
            self.V_prev[name] = t.V
            self.clf_log[f"/clf/{name}_V"] = t.V.mean()
            self.clf_log[f"/clf/{name}_r_v"] = t.r_v.mean()
            self.clf_log[f"/clf/{name}_r_vdot"] = t.r_vdot.mean()
        self.has_prev = torch.ones_like(self.has_prev)
        terms = {k: v * self.dt for k, v in terms.items()}
        terms["termination"] = rc.termination * rewards.termination(failed)
        total = torch.stack(list(terms.values())).sum(0)
        return total, terms

    def _episode_log(self, dones: torch.Tensor) -> dict:
        n = dones.float().sum().clamp(min=1)
        log = {f"/reward/{k}": (v * dones).sum() / n for k, v in self.episode_sums.items()}
        log["/curriculum/level"] = self.levels.float().mean()
        return log

    def _observations(self, out: SimOutputs, ref: Reference) -> TensorDict:
        oc = self.cfg.observations
        g = self.gen
        grav = observations.projected_gravity_b(out.base_quat_w)
        jpos = out.joint_pos - self.default_joint_pos
        phase = observations.gait_phase(self.gait.phase_time, self.gait.stance_left, ref_T(self))
        clean = [
            out.base_ang_vel_b * oc.ang_vel_scale,
            grav,
            jpos,
            out.joint_vel * oc.joint_vel_scale,
            self.actions,
            self.command,
            phase,
        ]
        if oc.noise:
            noisy = [
                observations.uniform_noise(out.base_ang_vel_b, oc.ang_vel_noise, g)
                * oc.ang_vel_scale,
                observations.uniform_noise(grav, oc.gravity_noise, g),
                observations.uniform_noise(jpos + self.joint_offset, oc.joint_pos_noise, g),
                observations.uniform_noise(out.joint_vel, oc.joint_vel_noise, g)
                * oc.joint_vel_scale,
                self.actions,
                self.command,
                phase,
            ]
        else:
            noisy = clean
        base_yaw = quat_yaw(out.base_quat_w)

        def to_yaw_frame(p_w):
            d = p_w - out.base_pos_w
            c, s = base_yaw.cos(), base_yaw.sin()
            return torch.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], -1)

        ar = torch.arange(self.num_envs, device=self.device)
        swing_idx = self.gait.stance_left.long()  # left stance -> right (1) swings
        desired_contact = torch.stack([self.gait.stance_left, ~self.gait.stance_left], -1)
        ground = self.ground_height(out.base_pos_w[:, :2])
        scan = observations.height_scan(
            self.heightfield, out.base_pos_w, base_yaw, self.scan_points_b
        )
        critic = clean + [
            observations.base_lin_vel_b(out.base_quat_w, out.base_lin_vel_w),
            (out.base_pos_w[:, 2] - ground)[:, None],
            to_yaw_frame(ref.com_pos_w),
            to_yaw_frame(ref.swing_pos_w),
            to_yaw_frame(out.sole_pos_w[ar, swing_idx]),
            wrap_to_pi(ref.pelvis_yaw_w - base_yaw)[:, None],
            ref.arm_pitch,
            out.joint_pos[:, list(SHOULDER_PITCH)],
            desired_contact.float(),
            out.foot_contact.float(),
            scan,
        ]
        groups = {"policy": torch.cat(noisy, -1), "critic": torch.cat(critic, -1)}
        if self.depth_camera is not None:
            groups["depth"], groups["depth_clean"] = self._render(out)
        return TensorDict(groups, batch_size=[self.num_envs], device=self.device)

    def policy_layout(self) -> list[dict]:
        """The ``policy`` observation terms in order: name, size and scale (for deployment)."""
        oc = self.cfg.observations
        n = self.num_actions
        return [
            {"name": "base_ang_vel_b", "size": 3, "scale": oc.ang_vel_scale},
            {"name": "projected_gravity_b", "size": 3, "scale": 1.0},
            {"name": "joint_pos_minus_default", "size": n, "scale": 1.0},
            {"name": "joint_vel", "size": n, "scale": oc.joint_vel_scale},
            {"name": "last_action", "size": n, "scale": 1.0},
            {"name": "command_vx_vy_wz", "size": 3, "scale": 1.0},
            {"name": "gait_phase_sin_cos", "size": 2, "scale": 1.0},
        ]

    def close(self) -> None:
        """Release the backend."""
        self.backend.close()


@functools.lru_cache(maxsize=4)
def _kinematics(device: str) -> G1Kinematics:
    """One kinematics model per device and process: it only holds constants, and building it
    compiles the MJCF (seconds)."""
    return G1Kinematics(device=device, dtype=torch.float32)


_MODEL_CACHE: dict = {}


def _compiled_model(terrain_key: tuple, timestep: float, grid):
    """The compiled scene for a terrain configuration, compiled once per process and handed
    out as copies (envs randomise their own copies)."""
    key = (terrain_key, timestep)
    if key not in _MODEL_CACHE:
        if len(_MODEL_CACHE) >= 8:
            _MODEL_CACHE.clear()
        hf = grid.heightfield if grid is not None else None
        _MODEL_CACHE[key] = build_model(hf, timestep=timestep)
    return copy.copy(_MODEL_CACHE[key])


def ref_T(env: G1Env) -> float:
    """Step period of the env's reference."""
    return float(env.cfg.reference.T)
