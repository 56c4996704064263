"""MuJoCo Warp (``mujoco-warp``, optional extra ``[warp]``): thousands of envs on one GPU.

The env reads and writes the simulation through ``wp.to_torch`` views of the Warp arrays
(zero-copy): no host round trip per step. Domain randomisation uses Warp's per-world model
fields (``put_model(batch_sizes=...)``): the randomised fields of a pool of host models are
stacked once on the device and copied into the worlds of reset envs.

On warp's CPU device the same code runs (slowly) for the CI parity test against C MuJoCo.
Warp does not stop a diverging world; it keeps integrating NaNs, so an env is flagged when its
state is non-finite or its speed is absurd, and the env resets it alone.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import mujoco
import numpy as np
import torch

from torchref.exceptions import ConfigError, ShapeError

RANDOMISED_FIELDS = (
    "geom_friction",
    "actuator_gainprm",
    "actuator_biasprm",
    "body_mass",
    "body_ipos",
)
"""Model fields that may differ between the pool's models (per world on the device)."""

_MAX_SPEED = 1e3  # rad/s or m/s; beyond this the world has diverged


class MujocoWarpBackend:
    """B worlds of one model (or a pool of equal-size variants) stepped by MuJoCo Warp.

    Args:
        models: One model or a pool of variants differing only in ``RANDOMISED_FIELDS``.
        num_envs: B.
        decimation: Physics steps per control step.
        device: Warp device (``"cuda:0"``, ``"cpu"``); default CUDA when available.
        nconmax: Contacts per world to allocate (None: Warp's default).
        njmax: Constraint rows per world to allocate (None: Warp's default).
        graph: Capture the ``decimation`` steps in a CUDA graph (CUDA only).
    """

    def __init__(
        self,
        models: mujoco.MjModel | Sequence[mujoco.MjModel],
        num_envs: int,
        decimation: int,
        device: str | None = None,
        nconmax: int | None = None,
        njmax: int | None = None,
        graph: bool = True,
    ) -> None:
        import mujoco_warp as mjw
        import warp as wp

        # Per-step solver warnings can flood a log (tens of thousands of lines per run).
        logging.getLogger("mujoco_warp").setLevel(logging.ERROR)
        wp.config.quiet = True
        pool = [models] if isinstance(models, mujoco.MjModel) else list(models)
        if not pool or num_envs < 1 or decimation < 1:
            raise ConfigError("need >= 1 model, num_envs >= 1 and decimation >= 1")
        self._wp, self._mjw = wp, mjw
        self.pool = pool
        m0 = pool[0]
        self.num_envs, self.decimation = num_envs, decimation
        self.physics_dt = float(m0.opt.timestep)
        self.nq, self.nv, self.nu = m0.nq, m0.nv, m0.nu
        self.wp_device = device or ("cuda:0" if wp.is_cuda_available() else "cpu")
        data = mujoco.MjData(m0)
        mujoco.mj_resetDataKeyframe(m0, data, 0) if m0.nkey else mujoco.mj_resetData(m0, data)
        mujoco.mj_forward(m0, data)
        batch = {f: num_envs for f in RANDOMISED_FIELDS} if len(pool) > 1 else None
        with wp.ScopedDevice(self.wp_device):
            self.m = mjw.put_model(m0, batch_sizes=batch)
            self.m.opt.warn_overflow = 0
            self.d = mjw.put_data(m0, data, nworld=num_envs, nconmax=nconmax, njmax=njmax)
        t = wp.to_torch
        self._qpos, self._qvel, self._ctrl = t(self.d.qpos), t(self.d.qvel), t(self.d.ctrl)
        self._time, self._sens = t(self.d.time), t(self.d.sensordata)
        self._qpos0 = self._qpos[0].clone()
        self._zero_fields = ("qacc_warmstart", "act", "qfrc_applied", "xfrc_applied")
        self.torch_device = self._qpos.device
        self._pool_fields = {}
        if batch:
            for f in RANDOMISED_FIELDS:
                stack = np.stack([getattr(m, f) for m in pool])
                self._pool_fields[f] = torch.as_tensor(stack, device=self.torch_device).to(
                    t(getattr(self.m, f)).dtype
                )
        self.variant = torch.zeros(num_envs, dtype=torch.long, device=self.torch_device)
        self._graph = None
        self._use_graph = graph and self.wp_device.startswith("cuda")

    def close(self) -> None:
        """Nothing to release (kept for interface parity with the rollout backend)."""

    @property
    def qpos(self) -> torch.Tensor:
        return self._qpos

    @property
    def qvel(self) -> torch.Tensor:
        return self._qvel

    @property
    def time(self) -> torch.Tensor:
        """Simulated time per env in seconds. Shape: (B,)."""
        return self._time

    @property
    def sensordata(self) -> torch.Tensor:
        return self._sens

    def set_state(self, env_ids: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        k = env_ids.shape[0]
        if qpos.shape != (k, self.nq) or qvel.shape != (k, self.nv):
            raise ShapeError(f"qpos/qvel must be ({k}, {self.nq})/({k}, {self.nv})")
        ids = env_ids.to(self.torch_device)
        self._qpos[ids] = qpos.to(self._qpos)
        self._qvel[ids] = qvel.to(self._qvel)
        self._time[ids] = 0.0
        for name in self._zero_fields:
            arr = getattr(self.d, name, None)
            if arr is not None:
                self._wp.to_torch(arr)[ids] = 0.0
        # Sensors of the new states (forward does not integrate; other worlds are unchanged).
        with self._wp.ScopedDevice(self.wp_device):
            self._mjw.forward(self.m, self.d)

    def set_model_variant(self, env_ids: torch.Tensor, variant: torch.Tensor) -> None:
        ids = env_ids.to(self.torch_device)
        var = variant.to(self.torch_device)
        self.variant[ids] = var
        for f, stack in self._pool_fields.items():
            self._wp.to_torch(getattr(self.m, f))[ids] = stack[var]

    def _substeps(self) -> None:
        for _ in range(self.decimation):
            self._mjw.step(self.m, self.d)

    def step(self, targets: torch.Tensor) -> torch.Tensor:
        if targets.shape != (self.num_envs, self.nu):
            raise ShapeError(f"targets must be ({self.num_envs}, {self.nu}), got {targets.shape}")
        self._ctrl.copy_(targets.to(self._ctrl))
        wp = self._wp
        with wp.ScopedDevice(self.wp_device):
            if self._use_graph:
                if self._graph is None:
                    with wp.ScopedCapture() as cap:
                        self._substeps()
                    self._graph = cap.graph
                wp.capture_launch(self._graph)
            else:
                self._substeps()
        finite = torch.isfinite(self._qpos).all(1) & torch.isfinite(self._qvel).all(1)
        sane = self._qvel.abs().amax(1) < _MAX_SPEED
        return ~(finite & sane)
