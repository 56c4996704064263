"""Typed exceptions for every public boundary of torchref, training, planners and viz.

All errors derive from :class:`TorchRefError`, so ``except TorchRefError`` catches anything
this project raises on purpose. Each class also derives from the closest builtin
(``ValueError``, ``TypeError``, ``RuntimeError``) so generic handlers keep working.

This module imports nothing heavy (no torch), so ``planners`` can use it without torch.
"""

from __future__ import annotations


class TorchRefError(Exception):
    """Base class of every error raised on purpose by this project."""


# --- configuration and input validation -------------------------------------------------


class ConfigError(TorchRefError, ValueError):
    """A configuration value is out of its valid range (e.g. z0 <= 0, T <= 0, width < 0)."""


class ShapeError(TorchRefError, ValueError):
    """A tensor or array argument has the wrong shape; the message names the argument."""


class DTypeError(TorchRefError, TypeError):
    """A tensor argument has the wrong dtype; the message names the argument."""


class DeviceError(TorchRefError, ValueError):
    """Tensor arguments live on different devices, or on a device the object was not built for."""


class NonFiniteError(TorchRefError, ValueError):
    """An input holds NaN or inf where finite values are required."""


class RangeError(TorchRefError, ValueError):
    """An input value lies outside the range an entry point accepts (and is not clipped)."""


# --- robot model and kinematics ---------------------------------------------------------


class RobotModelError(TorchRefError, RuntimeError):
    """The robot model (MJCF/URDF from the pinned asset package) cannot be found or parsed."""


class UnknownLinkError(TorchRefError, KeyError):
    """A body, link, joint or frame name is not part of the robot model."""


class KinematicsError(TorchRefError, RuntimeError):
    """Forward/inverse kinematics failed in a way the caller must handle."""


# --- terrain ----------------------------------------------------------------------------


class TerrainError(TorchRefError, ValueError):
    """A terrain description is invalid (bad size, resolution, difficulty or type)."""


class EmptyCellError(TerrainError):
    """A foothold-index grid cell has no candidate polygon to project onto."""


class OffMapError(TerrainError):
    """A query point lies outside the terrain map and no fallback was requested."""


# --- rendering --------------------------------------------------------------------------


class RenderError(TorchRefError, RuntimeError):
    """The depth camera cannot render (bad camera pose, mesh or scene)."""


# --- planning ---------------------------------------------------------------------------


class PlannerError(TorchRefError, RuntimeError):
    """The navigation planner failed (solver error, invalid obstacle, bad state)."""


class InfeasiblePlanError(PlannerError):
    """No plan satisfying the hard constraints exists and no recovery was possible."""


# --- training ---------------------------------------------------------------------------


class CheckpointError(TorchRefError, RuntimeError):
    """A checkpoint is missing, corrupt or incompatible with the requested run."""


class BrowserError(TorchRefError, RuntimeError):
    """The headless browser of a dashboard check is missing, failed to start or never loaded."""
