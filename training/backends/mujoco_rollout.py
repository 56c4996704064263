"""C MuJoCo, batched with ``mujoco.rollout`` (a persistent thread pool), on the CPU.

Each control step is one ``Rollout.rollout`` call of ``nstep = decimation`` from the full-physics
state of every env (``mjSTATE_FULLPHYSICS``: time, qpos, qvel, ...), with the position targets
held for the call. Per-env model parameters (domain randomisation) come from a pool of model
copies: ``rollout`` takes a list of B models of equal sizes.

Divergence: when MuJoCo's acceleration check fails inside a rollout, that env silently repeats
its last state for the rest of the call (measured; tests/test_env_backend.py). So an env whose
time did not advance by ``nstep * dt``, or whose state is non-finite, is flagged; the env resets
it alone.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Sequence

import mujoco
import numpy as np
import torch
from mujoco import rollout

from torchref.exceptions import ConfigError, ShapeError

_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS


class MujocoRolloutBackend:
    """B envs of one model (or a pool of variants) stepped by ``mujoco.rollout``.

    Args:
        models: One model, or a pool of variants of equal sizes (randomised copies).
        num_envs: B.
        decimation: Physics steps per control step.
        nthread: Rollout threads (default ``os.cpu_count()``).
    """

    def __init__(
        self,
        models: mujoco.MjModel | Sequence[mujoco.MjModel],
        num_envs: int,
        decimation: int,
        nthread: int | None = None,
    ) -> None:
        pool = [models] if isinstance(models, mujoco.MjModel) else list(models)
        if not pool or num_envs < 1 or decimation < 1:
            raise ConfigError("need >= 1 model, num_envs >= 1 and decimation >= 1")
        m0 = pool[0]
        for m in pool[1:]:
            if (m.nq, m.nv, m.nu, m.nsensordata) != (m0.nq, m0.nv, m0.nu, m0.nsensordata):
                raise ConfigError("all models of the pool must have equal sizes")
        self.pool = pool
        self.num_envs = num_envs
        self.decimation = decimation
        self.physics_dt = float(m0.opt.timestep)
        self.nq, self.nv, self.nu = m0.nq, m0.nv, m0.nu
        self.nthread = nthread or os.cpu_count() or 1
        self._roll = rollout.Rollout(nthread=self.nthread)
        self._datas = [mujoco.MjData(m0) for _ in range(self.nthread)]
        self.nstate = mujoco.mj_stateSize(m0, _FULL)
        self.variant = np.zeros(num_envs, dtype=np.int64)
        self._models = [pool[0]] * num_envs
        data = mujoco.MjData(m0)
        mujoco.mj_resetDataKeyframe(m0, data, 0) if m0.nkey else mujoco.mj_resetData(m0, data)
        mujoco.mj_forward(m0, data)
        s0 = np.empty(self.nstate)
        mujoco.mj_getState(m0, data, s0, _FULL)
        self._state = np.tile(s0, (num_envs, 1))
        self._out = np.empty((num_envs, decimation, self.nstate))
        self._sens_out = np.empty((num_envs, decimation, m0.nsensordata))
        self._sens = np.zeros((num_envs, m0.nsensordata))
        self._ctrl = np.empty((num_envs, decimation, self.nu))

    def close(self) -> None:
        """Stop the thread pool."""
        self._roll.close()

    # --- state ---------------------------------------------------------------------------------

    @property
    def state(self) -> np.ndarray:
        """Full-physics states (time, qpos, qvel, ...). Shape: (B, nstate), float64."""
        return self._state

    @property
    def qpos(self) -> torch.Tensor:
        return torch.from_numpy(self._state[:, 1 : 1 + self.nq])

    @property
    def qvel(self) -> torch.Tensor:
        return torch.from_numpy(self._state[:, 1 + self.nq : 1 + self.nq + self.nv])

    @property
    def time(self) -> torch.Tensor:
        """Simulated time per env in seconds. Shape: (B,)."""
        return torch.from_numpy(self._state[:, 0])

    @property
    def sensordata(self) -> torch.Tensor:
        return torch.from_numpy(self._sens)

    def set_state(self, env_ids: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        ids = env_ids.detach().cpu().numpy()
        if qpos.shape != (len(ids), self.nq) or qvel.shape != (len(ids), self.nv):
            raise ShapeError(
                f"qpos/qvel must be ({len(ids)}, {self.nq})/({len(ids)}, {self.nv}), got "
                f"{tuple(qpos.shape)}/{tuple(qvel.shape)}"
            )
        s = self._state
        s[ids, 0] = 0.0
        s[ids, 1 : 1 + self.nq] = qpos.detach().cpu().double().numpy()
        s[ids, 1 + self.nq : 1 + self.nq + self.nv] = qvel.detach().cpu().double().numpy()
        s[ids, 1 + self.nq + self.nv :] = 0.0  # act, warm start, ... (none for the G1)
        # Sensors (frames, contacts) of the new states, as a step would leave them: one
        # mj_forward per reset env (resets only, never the per-step path).
        data = self._datas[0]
        for i in ids.tolist():
            m = self._models[i]
            mujoco.mj_setState(m, data, s[i], _FULL)
            mujoco.mj_forward(m, data)
            self._sens[i] = data.sensordata

    def set_model_variant(self, env_ids: torch.Tensor, variant: torch.Tensor) -> None:
        ids = env_ids.detach().cpu().numpy()
        var = variant.detach().cpu().numpy()
        if var.size and (var.min() < 0 or var.max() >= len(self.pool)):
            raise ConfigError(f"variant indices must be in [0, {len(self.pool)})")
        self.variant[ids] = var
        for i, v in zip(ids.tolist(), var.tolist()):  # only the reset envs, not every step
            self._models[i] = self.pool[v]

    # --- stepping ------------------------------------------------------------------------------

    def step(self, targets: torch.Tensor) -> torch.Tensor:
        if targets.shape != (self.num_envs, self.nu):
            raise ShapeError(f"targets must be ({self.num_envs}, {self.nu}), got {targets.shape}")
        self._ctrl[:] = targets.detach().cpu().numpy()[:, None]  # numpy casts to float64
        t0 = self._state[:, 0].copy()
        self._roll.rollout(
            self._models,
            self._datas,
            self._state,
            self._ctrl,
            nstep=self.decimation,
            state=self._out,
            sensordata=self._sens_out,
            skip_checks=True,
        )
        new = self._out[:, -1]
        advanced = (
            np.abs(new[:, 0] - t0 - self.decimation * self.physics_dt) < 0.5 * self.physics_dt
        )
        ok = advanced & np.isfinite(new.sum(axis=1))  # a sum is non-finite iff an entry is
        if ok.all():  # the common case: plain copies, no fancy indexing
            np.copyto(self._state, new)
            np.copyto(self._sens, self._sens_out[:, -1])
        else:
            self._state[ok] = new[ok]
            self._sens[ok] = self._sens_out[ok, -1]
        return torch.from_numpy(~ok)


def model_pool(model: mujoco.MjModel, count: int) -> list[mujoco.MjModel]:
    """``count`` independent copies of ``model`` (to be randomised in place)."""
    if count < 1:
        raise ConfigError(f"count must be >= 1, got {count}")
    return [model] + [copy.copy(model) for _ in range(count - 1)]
