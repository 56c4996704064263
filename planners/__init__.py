"""Navigation planners: CBF-MPC (paper Sec. IV-D) with OSQP-SQP and CasADi+IPOPT solvers,
the 10 Hz tracking controller (Sec. V-B) and a closed-loop SE(2) navigation simulation.

Imports numpy, scipy and osqp only (casadi lazily for ``solver="ipopt"``, daqp and proxsuite
for those QP back ends); never torch.
"""

from .course import Course, default_course, random_scene
from .ipopt_solver import IpoptSettings
from .mpc import GO_STATUSES, STOP_STATUSES, NavMPC, Plan, initial_guess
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
from .qp_backends import QP_BACKENDS, QPBackend
from .safety import SafetyReport, SafetySettings, verify_plan
from .simulation import (
    CommandSmoothness,
    Plant,
    PlantConfig,
    SE2Plant,
    SimConfig,
    SimResult,
    command_smoothness,
    run_closed_loop,
)
from .solvers import PlanSolver, make_plan_solver, plan_solver_names, register_plan_solver
from .tracking import PlanTrajectory, Tracker, TrackingConfig, tracking_command

__all__ = [
    "GO_STATUSES",
    "STOP_STATUSES",
    "CommandSmoothness",
    "Course",
    "Ellipse",
    "HalfPlane",
    "IpoptSettings",
    "NavConfig",
    "NavMPC",
    "PlanSolver",
    "QPBackend",
    "QP_BACKENDS",
    "NavProblem",
    "Obstacle",
    "OsqpSqpSettings",
    "Plan",
    "PlanTrajectory",
    "Plant",
    "PlantConfig",
    "SE2Plant",
    "SafetyReport",
    "SafetySettings",
    "SimConfig",
    "SimResult",
    "Tracker",
    "TrackingConfig",
    "command_smoothness",
    "default_course",
    "dynamics",
    "fit_ellipse",
    "fit_half_plane",
    "initial_guess",
    "make_plan_solver",
    "plan_solver_names",
    "register_plan_solver",
    "obstacles_from_points",
    "random_scene",
    "rollout",
    "run_closed_loop",
    "tracking_command",
    "verify_plan",
    "wrap_angle",
]
