"""The navigation OCP's solvers behind one interface, and the registry :class:`NavMPC` uses.

A solver is built for one :class:`~planners.problem.NavProblem` (one obstacle-slot count)
and its settings; :class:`~planners.mpc.NavMPC` only calls the :class:`PlanSolver` methods,
so a new solver is a registration, not an edit of the MPC::

    register_plan_solver("mine", MySolver, MySettings)
    NavMPC(obstacles, solver="mine", solver_settings=MySettings(...))

Built in: ``"osqp"``, the SQP of :mod:`planners.osqp_sqp` (its QP step chosen by
:attr:`OsqpSqpSettings.qp_backend`: our active set, OSQP, DAQP or ProxQP), and ``"ipopt"``,
the paper's CasADi + IPOPT transcription (:mod:`planners.ipopt_solver`, casadi imported
when it is built).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from torchref.exceptions import ConfigError

from .osqp_sqp import OsqpSqpSettings, OsqpSqpSolver, SolveResult
from .problem import NavProblem

__all__ = [
    "PlanSolver", "SolverSpec", "make_plan_solver", "plan_solver_names", "register_plan_solver",
    "unregister_plan_solver",
]  # fmt: skip


class PlanSolver(Protocol):
    """What :class:`~planners.mpc.NavMPC` needs of a solver."""

    problem: NavProblem

    def solve(
        self,
        z0: np.ndarray,
        goal: np.ndarray,
        quad: tuple[np.ndarray, np.ndarray, np.ndarray],
        z_guess: np.ndarray,
        v_guess: np.ndarray,
        y_guess: np.ndarray | None,
        warm: bool,
        x_dual_guess: np.ndarray | None = None,
        v_ref: np.ndarray | None = None,
    ) -> SolveResult:
        """Solve from a guess: start ``(3,)``, goal ``(3,)``, slot quadratic forms, states
        ``(N + 1, 3)`` and inputs ``(N, 3)``, multipliers in the solver's own layout (None:
        none), ``warm`` (a shifted plan for the same goal), the consistency reference."""
        ...

    def shift_multipliers(
        self, y: np.ndarray, x_dual: np.ndarray | None, shift: int, slot_map: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The previous solve's multipliers moved ``shift`` steps forward and re-slotted
        (``slot_map[j]``: the old slot of new slot ``j``'s obstacle, or -1)."""
        ...

    def reset(self) -> None:
        """Forget state kept between solves; the next solve equals a first one."""
        ...


@dataclass(frozen=True)
class SolverSpec:
    """A registered solver: its constructor and its settings type."""

    factory: Callable[[NavProblem, Any], PlanSolver]
    """``(problem, settings or None) -> PlanSolver``."""
    settings_type: Callable[[], type] | None
    """Returns the settings dataclass (a function, so that a solver's module, e.g. casadi's,
    is imported only when it is used); None: any settings are passed through."""


def _ipopt(problem: NavProblem, settings) -> PlanSolver:
    from .ipopt_solver import IpoptSolver

    return IpoptSolver(problem, settings)


def _osqp_settings_type():
    return OsqpSqpSettings


def _ipopt_settings_type():
    from .ipopt_solver import IpoptSettings

    return IpoptSettings


_REGISTRY: dict[str, SolverSpec] = {
    "osqp": SolverSpec(OsqpSqpSolver, _osqp_settings_type),
    "ipopt": SolverSpec(_ipopt, _ipopt_settings_type),
}


def register_plan_solver(name: str, factory, settings_type: type | None = None) -> None:
    """Make ``NavMPC(solver=name)`` build ``factory(problem, settings)``; ``settings_type``
    (optional) is the settings dataclass it takes."""
    if not name or not isinstance(name, str):
        raise ConfigError(f"a solver name must be a non-empty string, got {name!r}")
    kind = None if settings_type is None else (lambda: settings_type)
    _REGISTRY[name] = SolverSpec(factory, kind)


def unregister_plan_solver(name: str) -> None:
    """Remove a solver added by :func:`register_plan_solver` (the built-ins stay)."""
    if name in ("osqp", "ipopt"):
        raise ConfigError(f"the built-in solver {name!r} cannot be removed")
    _REGISTRY.pop(name, None)


def plan_solver_names() -> tuple[str, ...]:
    """The registered solver names."""
    return tuple(_REGISTRY)


def settings_type(name: str):
    """The settings dataclass of solver ``name``."""
    spec = _spec(name)
    return None if spec.settings_type is None else spec.settings_type()


def make_plan_solver(name: str, problem: NavProblem, settings=None) -> PlanSolver:
    """The solver registered as ``name`` for ``problem`` (``settings`` None: its defaults).

    Raises:
        ConfigError: An unknown name, or settings of another solver's type.
    """
    spec = _spec(name)
    kind = settings_type(name)
    if settings is not None and kind is not None and not isinstance(settings, kind):
        raise ConfigError(f"solver {name!r} takes {kind.__name__}, got {type(settings).__name__}")
    return spec.factory(problem, settings)


def _spec(name: str) -> SolverSpec:
    if name not in _REGISTRY:
        raise ConfigError(f"solver must be one of {sorted(_REGISTRY)}, got {name!r}")
    return _REGISTRY[name]
