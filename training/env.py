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

The tensor work of 2-5 is pure functions in :mod:`training.step_graphs` (random numbers drawn
here and passed in), run as ``torch.compile`` graphs when ``EnvConfig.compile``; this class
keeps the buffers, the backend, the renderer and the host-side decisions (whether to reset).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
import time

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from torchref.clf import G1CLFReward
from torchref.compiling import compiled
from torchref.exceptions import ConfigError
from torchref.g1_outputs import g1_objective_outputs
from torchref.gait import GaitState
from torchref.ik import reference_state
from torchref.kinematics import G1Kinematics
from torchref.reference import Reference, flat_reference
from torchref.robots import g1
from torchref.robots.g1_scene import build_model, model_info, sensor_slices
from torchref.terrain import generator as tgen
from torchref.terrain import scan
from torchref.terrain.footholds import build_footholds
from torchref.terrain.index import build_index
from training import commands as cmds
from training import curriculum, obs_terms, reward_terms
from training import randomization as dr
from training import step_graphs as sg
from training.backends.mujoco_rollout import MujocoRolloutBackend, model_pool
from training.config import ACTUATED_SETS, EnvConfig, env_reference
from training.step_types import SimOutputs, StepConstants, StepState
from training.symmetry import G1Symmetry

__all__ = ["G1Env"]


def _state_field(name: str) -> property:
    """An env attribute that reads and writes the field ``name`` of ``env.state``."""

    def get(self):
        return getattr(self.state, name)

    def set_(self, value) -> None:
        setattr(self.state, name, value)

    return property(get, set_, doc=f"``state.{name}`` (:class:`StepState`).")


class G1Env(VecEnv):
    """Batched G1 environment (see the module docstring).

    Args:
        cfg: Environment configuration.
    """

    gait = _state_field("gait")
    command_state = _state_field("command_state")
    command = _state_field("command")
    commanded_xy_w = _state_field("commanded_xy_w")
    heading_w = _state_field("heading_w")
    episode_length_buf = _state_field("episode_length")  # rsl-rl's name; it may assign it
    V_prev = _state_field("V_prev")
    has_prev = _state_field("has_prev")
    episode_sums = _state_field("episode_sums")
    spawn_xy = _state_field("spawn_xy")
    actions = _state_field("actions")
    last_actions = _state_field("last_actions")
    joint_offset = _state_field("joint_offset")
    push_timer = _state_field("push_timer")

    # The env's tensors are inference tensors (rsl-rl steps it in inference mode anyway): the
    # step graphs guard on it, and one kind throughout means they are traced once.
    @torch.inference_mode()
    def __init__(self, cfg: EnvConfig) -> None:
        cfg = dataclasses.replace(cfg, reference=env_reference(cfg))
        self.cfg = cfg
        self.num_envs = cfg.num_envs
        self.device = torch.device(cfg.device)
        self.dt = cfg.control_dt
        self.max_episode_length = cfg.max_episode_length
        B, dev = self.num_envs, self.device
        self.gen = torch.Generator(device=dev)
        self.gen.manual_seed(cfg.seed)
        self._build_terrain()
        sim = cfg.sim
        physics = (sim.physics_dt, sim.contacts, sim.iterations, sim.ls_iterations)
        model = _compiled_model(dataclasses.astuple(cfg.terrain), physics, self.grid)
        self.model = model
        self.info = model_info(model)
        self.slices = sensor_slices(model)
        pool = model_pool(model, cfg.sim.num_model_variants if cfg.randomization.enabled else 1)
        self.dr_draws = dr.randomize_model_pool(pool, cfg.randomization, seed=cfg.seed)
        self.backend = self._make_backend(pool)
        f32 = {"dtype": torch.float32, "device": dev}
        self.actuated_joint_names = ACTUATED_SETS[cfg.actuated_joints]
        """The joints the policy drives, in action order."""
        names = list(self.info.joint_names)
        self.actuated_ids = torch.tensor(
            [names.index(j) for j in self.actuated_joint_names], device=dev
        )
        self.num_actions = len(self.actuated_joint_names)
        scale = cfg.action_scale
        scale = scale if isinstance(scale, tuple) else (scale,) * self.num_actions
        self.action_scale = torch.tensor(scale, **f32)
        """Action scale of each driven joint (rad). Shape: (n_a,)."""
        self.default_qpos = torch.tensor(self.info.default_qpos, **f32)
        # The CLF joint objective references the waist and arms to zero (shoulder pitch swings
        # about zero): a zero action holds that nominal upper body, the legs keep the keyframe.
        self.default_joint_pos = self.default_qpos[g1.HINGE_QPOS_START :]
        self.default_joint_pos[g1.UPPER_SLICE] = 0.0
        self.kp = torch.tensor(self.info.kp, **f32)
        self.kd = torch.tensor(self.info.kd, **f32)
        self.joint_lower = torch.tensor(self.info.joint_range[:, 0], **f32)
        self.joint_upper = torch.tensor(self.info.joint_range[:, 1], **f32)
        self.torque_limit = torch.tensor(self.info.torque_limit, **f32)
        oc = cfg.observations
        self.scan_points_b = scan.grid_points_b(
            oc.height_scan_size, oc.height_scan_spacing, dev, torch.float32
        )
        self.levels = torch.zeros(B, dtype=torch.long, device=dev)
        self.cols = torch.arange(B, device=dev) % max(1, self.num_cols)
        self._envs_by_type = self._envs_by_terrain_type()
        c = cfg.curriculum
        self.level_floor = curriculum.floor_levels(
            B, self.num_cols, c.floor_fraction, c.floor_level, dev
        )
        if self.grid is not None:
            top = max(0, min(cfg.terrain.max_init_level, self.grid.num_levels - 1))
            self.level_floor = self.level_floor.clamp(max=self.grid.num_levels - 1)
            levels = torch.randint(0, top + 1, (B,), generator=self.gen, device=dev)
            self.levels = torch.maximum(levels, self.level_floor)
        self.ref: Reference | None = None
        self.kin = _kinematics(str(dev))
        clf_cfg = dataclasses.replace(cfg.rewards.clf, dt=self.dt)
        self.clf = G1CLFReward(clf_cfg, device=dev, dtype=torch.float32)
        self.bank = self._reference_bank() if cfg.init_on_reference else None
        self.depth_camera = None
        self._depth = self._depth_clean = None
        self._frame = 0
        if oc.depth:
            from training.depth import DepthCamera  # the renderer is only needed with depth

            self.depth_camera = DepthCamera(
                B,
                self.heightfield,
                g1.SELF_OCCLUSION_BODIES,
                dev,
                cfg.randomization.intrinsics_scale if cfg.randomization.enabled else (1.0, 1.0),
                gen=self.gen,
                compiled=cfg.compile,
            )
        self.timing: dict[str, float] | None = None
        """Seconds per step section, accumulated when set to a dict (benchmarks; on CUDA it
        synchronises at every section boundary, so leave it None in training)."""
        self._track_sum = torch.zeros(2, dtype=torch.float64, device=dev)
        self._track_n = 0
        self._obs: TensorDict | None = None
        self.consts = StepConstants(
            cfg=cfg,
            kin=self.kin,
            clf=self.clf,
            heightfield=self.heightfield,
            index=self.foothold_index,
            consistency=self.consistency,
            sensor_slices=self.slices,
            default_joint_pos=self.default_joint_pos,
            kp=self.kp,
            kd=self.kd,
            torque_limit=self.torque_limit,
            joint_lower=self.joint_lower,
            joint_upper=self.joint_upper,
            scan_points_b=self.scan_points_b,
            default_qpos=self.default_qpos,
            standing_height=float(self.info.standing_height),
            origins_w=self.origins_w if self.grid is not None else None,
            cols=self.cols,
            platform_side=self._platform_side(),
            bank=self.bank,
            actuated_ids=self.actuated_ids,
            action_scale=self.action_scale,
            held_shoulder_ids=self._held_shoulder_ids(),
            feedforward=cfg.feedforward if cfg.action_offset == "reference" else None,
        )
        names = (tuple(self.clf.objectives), self._reward_names())
        self.state = StepState.zeros(B, self.num_actions, cfg.reference, *names, dev)
        """Every per-env buffer (gait, command, actions, episode sums, ...); the attributes of
        the same names read and write it."""
        with torch.inference_mode(False):  # PPO's update differentiates through the mirror
            self.symmetry = self._symmetry()
        """Left/right mirror of every observation group and the actions (rsl-rl's symmetry
        augmentation reads it as ``env.symmetry``)."""
        graphs = (
            sg.post_physics, sg.reset_state, sg.outputs_and_reference, sg.observe, sg.base_targets,
            sg.policy_reference,
        )  # fmt: skip
        (
            self._post_physics, self._reset_state, self._outputs_and_reference, self._observe,
            self._base_targets, self._policy_reference,
        ) = (compiled(fn, device=dev, batch=B, enabled=cfg.compile) for fn in graphs)  # fmt: skip
        self.base_targets: torch.Tensor | None = None
        """Joint targets at a zero action for the current reference (B, 29)."""
        self.reset()

    # --- construction ------------------------------------------------------------------------

    def _build_terrain(self) -> None:
        t = self.cfg.terrain
        self.foothold_index = None
        self.consistency = dataclasses.replace(
            self.cfg.consistency, modify=self.cfg.consistent_reference
        )
        if t.kind == "flat":
            # On the plane the terrain-consistent reference equals the flat one.
            self.grid, self.num_cols, self.heightfield = None, 1, None
            return
        kw = {**t.generator_kwargs(), "edge_margin_m": self.consistency.foothold_margin_m}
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

    def _envs_by_terrain_type(self) -> dict[str, torch.Tensor]:
        """Env indices per terrain type of their column (for per-type curriculum levels)."""
        if self.grid is None:
            return {}
        kinds = [t.name.lower() for t in self.grid.config.columns]
        out = {}
        for name in dict.fromkeys(kinds):
            cols = torch.tensor([i for i, k in enumerate(kinds) if k == name], device=self.device)
            envs = torch.isin(self.cols, cols).nonzero().flatten()
            if envs.numel():
                out[name] = envs
        return out

    def _platform_side(self) -> torch.Tensor | None:
        """-1 / +1 / 0 per env: its tile's platform is the lowest / highest level / level
        ground (:attr:`StepConstants.platform_side`)."""
        if self.grid is None:
            return None
        side = {tgen.TerrainType.STAIRS_DOWN: -1.0, tgen.TerrainType.SLOPE_DOWN: -1.0,
                tgen.TerrainType.STAIRS_UP: 1.0, tgen.TerrainType.SLOPE_UP: 1.0}  # fmt: skip
        per_col = [side.get(t, 0.0) for t in self.grid.config.columns]
        return torch.tensor(per_col, device=self.device)[self.cols]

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

    def reference(self) -> Reference:
        """The reference of every env at its current phase: the flat LIP reference, made
        terrain-consistent (footstep projection, swing over the terrain hull, CoM on the step
        line; :mod:`torchref.consistency`) unless ``consistent_reference`` is False."""
        return sg.reference(self.consts, self.command, self.gait)

    # --- VecEnv -------------------------------------------------------------------------------

    def get_observations(self) -> TensorDict:
        return self._obs

    @property
    def outputs(self) -> SimOutputs:
        """The measured outputs of the current state (base, soles, CoM, contacts)."""
        return self._out

    def set_state(self, ids: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        """Put the envs ``ids`` into a MuJoCo state (the gait state, command and actions stay)
        and recompute the outputs and the reference; :meth:`observe` then reads it.

        Args:
            ids: Env indices. Shape: (K,), long.
            qpos: Shape: (K, nq), MuJoCo order. qvel: Shape: (K, nv).
        """
        self.backend.set_state(ids, qpos.double(), qvel.double())
        self._refresh_after_reset()

    def observe(self) -> TensorDict:
        """The observation groups of the current state (fresh noise draws), as ``step`` would
        return them; the next step's zero-action targets follow its reference."""
        obs, self.base_targets = self._observations(self._out, self.ref)
        return obs

    @torch.inference_mode()
    def reset(self) -> TensorDict:
        """Reset every env; returns the observations."""
        mask = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        self._reset_envs(mask)
        self._refresh_after_reset()
        self._obs, self.base_targets = self._observations(self._out, self.ref)
        return self._obs

    @torch.inference_mode()
    def step(self, actions: torch.Tensor):
        cfg = self.cfg
        if not self.episode_length_buf.is_inference():  # rsl-rl may randomise it from outside
            self.episode_length_buf = self.episode_length_buf.clone()
        a = actions.to(self.device, torch.float32).clamp(-cfg.action_clip, cfg.action_clip)
        self.last_actions, self.actions = self.actions, a
        targets = sg.joint_targets(self.consts, self.base_targets, a)
        with self._timed("physics"):
            self._apply_pushes()
            diverged = self.backend.step(targets).to(self.device)
        be = self.backend
        u_cmd = self._uniforms(cmds.COMMAND_UNIFORMS)
        timer = self._timed if (self.timing is not None and not cfg.compile) else None
        with self._timed("post_physics"):
            r = self._post_physics(
                self.consts, self.state, *self._raw(be.qpos, be.qvel, be.sensordata), diverged,
                targets, u_cmd, timer,
            )  # fmt: skip
        self.state = r.state
        self._out, self.ref = r.out, r.ref
        self._track_sum += r.tracking_error.double()
        self._track_n += 1
        extras = {"time_outs": r.time_outs, "log": {}}
        if bool(r.dones.any()):  # one host sync per step, only to skip the reset work
            with self._timed("reset"):
                extras["log"] = dict(r.episode_log)
                extras["log"]["/curriculum/level"] = self.levels.float().mean()
                for name, envs in self._envs_by_type.items():
                    extras["log"][f"/curriculum/level_{name}"] = self.levels[envs].float().mean()
                before, aligned = self.levels, self.state.aligned_start
                fell = r.dones & ~r.time_outs
                self._reset_envs(r.dones, fell)
                extras["log"].update(self._outcomes_by_type(r.dones, fell, before, aligned))
                self._refresh_after_reset()
        extras["log"].update(r.step_log)
        with self._timed("observations"):
            self._obs, self.base_targets = self._observations(self._out, self.ref)
        return self._obs, r.reward, r.dones, extras

    # --- internals ----------------------------------------------------------------------------

    def clf_outputs(self) -> dict:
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

    def _outcomes_by_type(
        self,
        dones: torch.Tensor,
        fell: torch.Tensor,
        levels_before: torch.Tensor,
        aligned: torch.Tensor,
    ) -> dict[str, torch.Tensor]:
        """Per terrain type, one entry per episode that ended this step: whether it fell
        (``fell``: ended other than by its time-out) and its level change (-1, 0, +1; past
        the top: a draw); and the same two of the aligned starts alone (``/aligned/``: the
        runner's episodes).

        rsl-rl's logger concatenates a key's tensors over the iteration's steps before the
        mean, so each logged value is a per-episode mean over the iteration, however few of a
        type end in one step (the mean level alone hid that probe 20 fell in 94 % of them).
        """
        log = {}
        for name, envs in self._envs_by_type.items():
            ended = envs[dones[envs]]
            if ended.numel() == 0:
                continue
            falls = fell[ended].float()
            change = (self.levels[ended] - levels_before[ended]).float()
            log[f"/episode/fall_{name}"] = falls
            log[f"/curriculum/level_change_{name}"] = change
            runner_like = aligned[ended]
            if bool(runner_like.any()):
                log[f"/aligned/fall_{name}"] = falls[runner_like]
                log[f"/aligned/level_change_{name}"] = change[runner_like]
        return log

    def _reset_envs(self, mask: torch.Tensor, fell: torch.Tensor | None = None) -> None:
        ids = mask.nonzero().flatten()
        if ids.numel() == 0:
            return
        cfg = self.cfg
        if self.grid is not None and cfg.curriculum.enabled and self.ref is not None:
            c = cfg.curriculum
            disp = self._out.base_pos_w[:, :2] - self.spawn_xy
            self.levels = curriculum.update_levels(
                self.levels, disp.norm(dim=-1), self.commanded_xy_w.norm(dim=-1), mask,
                cfg.terrain.size_m, self.grid.num_levels, self.gen, c.promote_fraction,
                c.demote_fraction, self.level_floor,
                curriculum.promotion_distance(disp, c.promotion_metric),
                fell if c.fall_demotes else None,
            )  # fmt: skip
        r = self._reset_state(
            self.consts, self.state, mask, self.levels, self._uniforms(sg.RESET_UNIFORMS)
        )
        self.backend.set_state(ids, r.qpos[ids].double(), r.qvel[ids].double())
        if len(self.backend.pool) > 1:
            n = len(self.backend.pool)
            var = torch.randint(0, n, (ids.numel(),), generator=self.gen, device=self.device)
            self.backend.set_model_variant(ids, var)
        self.state = r.state
        if getattr(self, "depth_camera", None) is not None:
            self.depth_camera.reset(ids)

    def _observations(self, out: SimOutputs, ref: Reference) -> tuple[TensorDict, torch.Tensor]:
        """The observation groups and the zero-action joint targets of the next step, both of
        the policy's reference (every change of the reference passes here)."""
        u = self._uniforms(sum(obs_terms.noise_sizes(self.cfg, self.num_actions)))
        ref = self._policy_reference(self.consts, self.command, self.gait, ref)
        targets = self._base_targets(self.consts, ref)
        groups = self._observe(
            self.consts, out, ref, self.gait, self.actions, self.command, self.joint_offset, u,
            targets,
        )  # fmt: skip
        if self.depth_camera is not None:
            groups["depth"], groups["depth_clean"] = self._render(out)
        return TensorDict(groups, batch_size=[self.num_envs], device=self.device), targets

    def _uniforms(self, n: int) -> torch.Tensor:
        """Uniform [0, 1) draws for the pure step functions. Shape: (B, n)."""
        return torch.rand(self.num_envs, n, generator=self.gen, device=self.device)

    def _raw(self, *tensors: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Backend tensors on the env device (dtype converted inside the step graphs)."""
        return tuple(t.to(self.device) for t in tensors)

    def _reward_names(self) -> list[str]:
        return reward_terms.reward_names(self.cfg.rewards, tuple(self.clf.objectives))

    def _refresh_after_reset(self) -> None:
        be = self.backend
        self._out, self.ref = self._outputs_and_reference(
            self.consts, *self._raw(be.qpos, be.qvel, be.sensordata), self.command, self.gait
        )

    def policy_layout(self) -> list[dict]:
        """The ``policy`` observation terms in order, for deployment and the mirror: name,
        size, scale, frame, formula (of the noise-free value) and mirror kind
        (:mod:`training.symmetry`); from ``cfg.observations.policy_terms``."""
        return obs_terms.layout(self.cfg.observations.policy_terms, self.cfg, self.num_actions)

    def _held_shoulder_ids(self) -> torch.Tensor | None:
        """Hinge indices of the shoulder pitch joints when the policy does not drive them."""
        if set(self.actuated_joint_names) & set(g1.SHOULDER_PITCH_JOINTS):
            return None
        return torch.tensor(g1.SHOULDER_PITCH_IDX, device=self.device)

    def _symmetry(self) -> G1Symmetry:
        layouts = {"policy": self.policy_layout(), "critic": self.critic_layout()}
        if self.cfg.observations.depth:
            h, w = g1.CAMERA_IMAGE_HW
            image = [{"name": "depth", "size": h * w, "mirror": f"image:{h},{w}"}]
            layouts["depth"] = layouts["depth_clean"] = image
        return G1Symmetry(layouts, self.actuated_joint_names)

    def critic_layout(self) -> list[dict]:
        """The ``critic`` terms in order (name, size, mirror): the noise-free policy terms,
        then ``cfg.observations.critic_terms``."""
        oc = self.cfg.observations
        terms = oc.policy_terms + oc.critic_terms
        entries = obs_terms.layout(terms, self.cfg, self.num_actions)
        return [{k: t[k] for k in ("name", "size", "mirror")} for t in entries]

    def observation_slice(self, group: str, name: str) -> slice:
        """Columns of the term ``name`` in the ``policy`` or ``critic`` observation vector."""
        layouts = {"policy": self.policy_layout, "critic": self.critic_layout}
        if group not in layouts:
            raise ConfigError(f"observation group must be one of {sorted(layouts)}, got {group!r}")
        return obs_terms.layout_slice(layouts[group](), name)

    def close(self) -> None:
        """Release the backend."""
        self.backend.close()


@functools.lru_cache(maxsize=4)
def _kinematics(device: str) -> G1Kinematics:
    """One kinematics model per device and process: it only holds constants, and building it
    compiles the MJCF (seconds)."""
    return G1Kinematics(device=device, dtype=torch.float32)


_MODEL_CACHE: dict = {}


def _compiled_model(terrain_key: tuple, physics: tuple, grid):
    """The compiled scene for a terrain and physics configuration (timestep, contacts, solver
    iterations), compiled once per process and handed out as copies (envs randomise their own
    copies)."""
    key = (terrain_key, physics)
    if key not in _MODEL_CACHE:
        if len(_MODEL_CACHE) >= 8:
            _MODEL_CACHE.clear()
        hf = grid.heightfield if grid is not None else None
        timestep, contacts, iterations, ls_iterations = physics
        _MODEL_CACHE[key] = build_model(
            hf, timestep=timestep, contacts=contacts, iterations=iterations,
            ls_iterations=ls_iterations,
        )  # fmt: skip
    return copy.copy(_MODEL_CACHE[key])
