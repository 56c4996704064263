"""Record the SQP's QPs in closed loop and replay them through any QP back end.

A :class:`QPRecording` attaches to a :class:`~planners.mpc.NavMPC` on the ``"osqp"`` solver
and keeps every QP its SQP solves (values, warm start, elastic mode), which re-plan it
belongs to, and what the live back end made of it. :func:`replay` then solves the same QPs,
in order, through another back end (:mod:`planners.qp_backends`) with the same warm starts:
a like-for-like comparison of the QP step alone, free of the SQP's path depending on the
solver (``benchmarks/bench_qp_replay.py`` builds the table in docs/planners.md from it).

Streams: the QPs of one planner instance in one closed loop. A back end's state (OSQP's
factorisation and adapted step size) carries over within a stream and is reset between
streams, as it would be in the loop.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from torchref.exceptions import ConfigError

from .qp_backends import QPInstance, QPSolution, kkt_residuals, make_backend

__all__ = ["QPRecording", "ReplayRow", "replay"]


@dataclass
class QPRecording:
    """QPs of closed-loop runs (one problem pattern per stream)."""

    qps: list[QPInstance] = field(default_factory=list)
    """The QPs, in the order they were solved (copies: the SQP updates its arrays in place)."""
    replan: list[int] = field(default_factory=list)
    """Per QP: the index of the ``NavMPC.solve`` call it belongs to (over all streams)."""
    stream: list[int] = field(default_factory=list)
    """Per QP: the stream (planner instance and run) it belongs to."""
    live: list[tuple[str, str]] = field(default_factory=list)
    """Per QP: the live back end's ``(status, detail)``."""
    problems: dict[int, object] = field(default_factory=dict)
    """Per stream: the :class:`~planners.problem.NavProblem` of its QPs (the slot count
    follows the scene's obstacle count)."""
    _replans: int = 0
    _streams: int = 0

    def attach(self, mpc) -> None:
        """Record every QP ``mpc`` solves from now on, as a new stream."""
        if mpc.solver_name != "osqp":
            raise ConfigError(f"only the 'osqp' SQP has QPs to record, not {mpc.solver_name!r}")
        stream = self._streams
        self._streams += 1
        solve = mpc.solve

        def recorded_solve(*a, **k):
            solver = mpc._get_solver()
            self._bind(solver, stream)
            try:
                return solve(*a, **k)
            finally:
                self._replans += 1

        mpc.solve = recorded_solve

    def _bind(self, solver, stream: int) -> None:
        known = self.problems.setdefault(stream, solver.problem)
        if (known.n, known.m) != (solver.problem.n, solver.problem.m):
            raise ConfigError("a stream holds QPs of one problem size (horizon, slots)")

        def keep(qp: QPInstance, sol: QPSolution) -> None:
            # Copies: the SQP updates its arrays in place.
            arrays = {f.name: np.array(getattr(qp, f.name)) for f in dataclasses.fields(qp)
                      if isinstance(getattr(qp, f.name), np.ndarray)}  # fmt: skip
            self.qps.append(dataclasses.replace(qp, **arrays))
            self.replan.append(self._replans)
            self.stream.append(stream)
            self.live.append((sol.status, sol.detail))

        solver.recorder = keep

    def __len__(self) -> int:
        return len(self.qps)


@dataclass
class ReplayRow:
    """One replayed QP."""

    seconds: float
    """Wall time of the back end's ``solve`` (marshalling included)."""
    status: str
    """The back end's status (``"solved"``, ``"inaccurate"``, ``"infeasible"``, ``"failed"``)."""
    iterations: int
    """The back end's iterations."""
    exact: bool
    """The back end reports an exact solution (active set, DAQP, OSQP's polished one)."""
    detail: str
    """What solved it (``"active_set"``, ``"daqp"``, OSQP's status, ...)."""
    primal: float
    """Bound violation of the returned ``x`` (inf-norm; inf where it failed)."""
    dual: float
    """Stationarity residual ``||P x + q + A^T y||_inf``."""
    x: np.ndarray
    """The primal solution (for agreement with the other back ends)."""


def replay(recording: QPRecording, backend: str, settings) -> list[ReplayRow]:
    """Solve every recorded QP, in order, through ``backend`` with its recorded warm start.

    Args:
        recording: The QPs.
        backend: A :data:`planners.qp_backends.QP_BACKENDS` name.
        settings: :class:`~planners.osqp_sqp.OsqpSqpSettings` of the back end.

    Returns:
        One row per QP, in the recording's order.
    """
    if not len(recording):
        raise ConfigError("the recording holds no QPs")
    rows, last_stream, be, pb = [], None, None, None
    for qp, stream in zip(recording.qps, recording.stream, strict=True):
        if stream != last_stream:
            pb = recording.problems[stream]
            be = make_backend(backend, pb, settings)
            last_stream = stream
        t0 = time.perf_counter()
        sol = be.solve(qp)
        dt = time.perf_counter() - t0
        if sol.status in ("failed", "infeasible"):
            rows.append(ReplayRow(dt, sol.status, sol.iterations, False, sol.detail, np.inf,
                                  np.inf, sol.x))  # fmt: skip
            continue
        primal, dual, _ = kkt_residuals(pb, qp, sol.x, sol.y)
        rows.append(ReplayRow(dt, sol.status, sol.iterations, sol.exact, sol.detail, primal,
                              dual, np.array(sol.x)))  # fmt: skip
    return rows
