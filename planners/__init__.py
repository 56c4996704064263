"""Navigation planners: CBF-MPC (paper Sec. IV-D) with OSQP-SQP and CasADi+IPOPT solvers,
the 10 Hz tracking controller (Sec. V-B) and a closed-loop SE(2) navigation simulation.

Imports numpy, scipy and osqp only (casadi lazily for ``solver="ipopt"``); never torch.
"""

from .mpc import NavMPC, Plan, initial_guess
from .obstacles import (
    Ellipse,
    HalfPlane,
    Obstacle,
    fit_ellipse,
    fit_half_plane,
    obstacles_from_points,
)
from .osqp_sqp import OsqpSqpSettings
from .problem import NavConfig, NavProblem, dynamics, rollout, wrap_angle

__all__ = [
    "Ellipse",
    "HalfPlane",
    "NavConfig",
    "NavMPC",
    "NavProblem",
    "Obstacle",
    "OsqpSqpSettings",
    "Plan",
    "dynamics",
    "fit_ellipse",
    "fit_half_plane",
    "initial_guess",
    "obstacles_from_points",
    "rollout",
    "wrap_angle",
]
