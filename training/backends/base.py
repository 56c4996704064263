"""The interface the environment steps: B envs, PD position targets, full state in and out."""

from __future__ import annotations

from typing import Protocol

import torch


class SimBackend(Protocol):
    """Batched physics of B envs stepping ``decimation`` physics steps per control step.

    State tensors follow MuJoCo's layout: ``qpos`` ``(B, 36)`` (free joint ``[x, y, z, qw, qx,
    qy, qz]`` then 29 hinges), ``qvel`` ``(B, 35)`` (world linear, body angular, hinge rates).
    The backend's dtype is float64 (C MuJoCo) or float32 (Warp); the env converts.
    """

    num_envs: int
    """B."""
    decimation: int
    """Physics steps per control step."""
    physics_dt: float
    """Physics time step in seconds."""

    @property
    def qpos(self) -> torch.Tensor:
        """Generalised positions after the last step. Shape: (B, 36)."""
        ...

    @property
    def qvel(self) -> torch.Tensor:
        """Generalised velocities after the last step. Shape: (B, 35)."""
        ...

    @property
    def sensordata(self) -> torch.Tensor:
        """Sensor values after the last physics step. Shape: (B, nsensordata)."""
        ...

    def step(self, targets: torch.Tensor) -> torch.Tensor:
        """Hold joint position targets for ``decimation`` physics steps.

        Args:
            targets: Position targets of the 29 actuators in rad. Shape: (B, 29).

        Returns:
            Envs whose physics diverged in this step (their state is not valid until reset).
            Shape: (B,), bool.
        """
        ...

    def set_state(self, env_ids: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        """Overwrite the state of some envs (time restarts at 0).

        Args:
            env_ids: Env indices. Shape: (K,), long.
            qpos: Shape: (K, 36).
            qvel: Shape: (K, 35).
        """
        ...

    def set_model_variant(self, env_ids: torch.Tensor, variant: torch.Tensor) -> None:
        """Give some envs another randomised model from the backend's pool.

        Args:
            env_ids: Env indices. Shape: (K,), long.
            variant: Pool indices. Shape: (K,), long.
        """
        ...
