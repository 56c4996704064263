"""The paper's solver: the navigation OCP transcribed with CasADi and solved by IPOPT.

Same variables, constraints and objective as :class:`planners.problem.NavProblem` (exact
nonlinear dynamics, exact DCBFs and the exact heading cost; IPOPT uses CasADi's exact
Hessian of the Lagrangian). CasADi is imported lazily: it is the optional ``[ipopt]`` extra.

Warm starts pass the shifted primal *and* dual values (constraint and bound multipliers) with
``warm_start_init_point``; warm-starting the primal alone makes IPOPT falsely report
``Infeasible_Problem_Detected`` near ``h = delta / alpha`` (measured here; docs/planners.md).
Any failed warm solve is retried cold.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from torchref.exceptions import ConfigError, PlannerError

from .osqp_sqp import SolveResult
from .problem import NavProblem, rollout

__all__ = ["IpoptSettings", "IpoptSolver"]


@dataclass(frozen=True)
class IpoptSettings:
    """IPOPT options (defaults are IPOPT's own except output)."""

    tol: float = 1e-8
    """IPOPT ``tol`` (its default)."""
    max_iter: int = 3000
    """IPOPT ``max_iter`` (its default)."""
    warm_bound_push: float = 1e-6
    """``warm_start_bound_push`` / ``mult_bound_push`` / ``slack_bound_push`` for warm solves."""
    warm_mu_init: float = 1e-4
    """``mu_init`` for warm solves (starting near the solution, a small barrier is right)."""
    max_wall_time_s: float = 2.0
    """IPOPT ``max_wall_time`` per solve: a real-time planner must return (20 identical
    obstacles took 28 s per warm solve without it); a capped solve reports not converged."""

    def __post_init__(self) -> None:
        if self.tol <= 0 or self.max_iter < 1:
            raise ConfigError("tol must be > 0 and max_iter >= 1")
        if not (self.max_wall_time_s > 0 and self.max_wall_time_s < float("inf")):
            raise ConfigError(f"max_wall_time_s must be finite and > 0, got {self.max_wall_time_s}")


class IpoptSolver:
    """CasADi + IPOPT solver for one :class:`NavProblem` size (horizon, slot count)."""

    def __init__(self, problem: NavProblem, settings: IpoptSettings | None = None) -> None:
        try:
            import casadi as ca
        except ImportError as err:  # pragma: no cover - casadi is in the dev extras
            raise PlannerError(
                "solver='ipopt' needs casadi: pip install 'torchref[ipopt]'"
            ) from err
        self._ca = ca
        self.problem = problem
        self.settings = settings or IpoptSettings()
        self._build()

    def _build(self) -> None:
        ca, pb, cfg = self._ca, self.problem, self.problem.config
        N, K = cfg.horizon, pb.num_slots
        X = ca.SX.sym("x", pb.n)
        par = ca.SX.sym("p", 6 + 3 * N + 6 * K)
        z = ca.reshape(X[: pb.n_z], 3, N + 1)  # column k is z_k
        v = ca.reshape(X[pb.n_z : pb.n_z + pb.n_v], 3, N)
        s = X[pb.n_z + pb.n_v :]
        z0, goal = par[0:3], par[3:6]
        obj = 0
        for k in range(N + 1):
            e = z[2, k] - goal[2]
            obj += cfg.q_xy * ((z[0, k] - goal[0]) ** 2 + (z[1, k] - goal[1]) ** 2)
            obj += cfg.q_theta * (ca.sin(e) ** 2 + (1 - ca.cos(e)) ** 2)
        v_ref = ca.reshape(par[6 : 6 + 3 * N], 3, N)
        for k in range(N):
            obj += cfg.r[0] * v[0, k] ** 2 + cfg.r[1] * v[1, k] ** 2 + cfg.r[2] * v[2, k] ** 2
            for j in range(3):
                if cfg.r_consistency[j] > 0.0:
                    obj += cfg.r_consistency[j] * (v[j, k] - v_ref[j, k]) ** 2
        if cfg.slack_weight is not None:
            obj += cfg.slack_weight * ca.sum1(s)
        g = [z[:, 0] - z0]
        for k in range(N):
            th = z[2, k]
            nxt = z[:, k] + cfg.dt * ca.vertcat(
                ca.cos(th) * v[0, k] - ca.sin(th) * v[1, k],
                ca.sin(th) * v[0, k] + ca.cos(th) * v[1, k],
                v[2, k],
            )
            g.append(z[:, k + 1] - nxt)

        def h(i, k):
            q = par[6 + 3 * N + 6 * i : 12 + 3 * N + 6 * i]  # M11, M12, M22, w1, w2, c0
            x, y = z[0, k], z[1, k]
            return q[0] * x * x + 2 * q[1] * x * y + q[2] * y * y + q[3] * x + q[4] * y + q[5]

        for k in range(N):
            for i in range(K):
                g.append(h(i, k + 1) - (1 - cfg.alpha) * h(i, k) + s[k] - cfg.delta)
        nlp = {"x": X, "p": par, "f": obj, "g": ca.vertcat(*g)}
        st = self.settings
        base = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "ipopt.tol": st.tol,
            "ipopt.max_iter": st.max_iter,
            "ipopt.max_wall_time": st.max_wall_time_s,
        }
        warm = dict(base)
        warm.update(
            {
                "ipopt.warm_start_init_point": "yes",
                "ipopt.warm_start_bound_push": st.warm_bound_push,
                "ipopt.warm_start_mult_bound_push": st.warm_bound_push,
                "ipopt.warm_start_slack_bound_push": st.warm_bound_push,
                "ipopt.mu_init": st.warm_mu_init,
            }
        )
        self._cold = ca.nlpsol("nav_cold", "ipopt", nlp, {**base, "expand": True})
        self._warm = ca.nlpsol("nav_warm", "ipopt", nlp, {**warm, "expand": True})
        n_g = 3 + 3 * N + N * K
        self._lbg = np.zeros(n_g)
        self._ubg = np.zeros(n_g)
        self._ubg[3 + 3 * N :] = np.inf
        lbx = np.full(pb.n, -np.inf)
        ubx = np.full(pb.n, np.inf)
        lbx[pb.n_z : pb.n_z + pb.n_v] = np.tile(cfg.v_min, N)
        ubx[pb.n_z : pb.n_z + pb.n_v] = np.tile(cfg.v_max, N)
        lbx[pb.n_z + pb.n_v :] = 0.0
        ubx[pb.n_z + pb.n_v :] = np.inf if cfg.slack_weight is not None else 0.0
        self._lbx, self._ubx = lbx, ubx
        self.n_g = n_g

    def params(self, z0, goal, quad, v_ref=None) -> np.ndarray:
        """Parameter vector ``[z0, goal, v_ref (N x 3), (M11, M12, M22, w1, w2, c0) per
        slot]`` (``v_ref`` None: zero)."""
        M, w, c0 = quad
        per = np.stack([M[:, 0, 0], M[:, 0, 1], M[:, 1, 1], w[:, 0], w[:, 1], c0], axis=1)
        N = self.problem.config.horizon
        ref = np.zeros((N, 3)) if v_ref is None else np.asarray(v_ref, dtype=float)
        return np.concatenate([z0, goal, ref.ravel(), per.ravel()])

    def solve(self, z0, goal, quad, z_guess, v_guess, y_guess, warm, x_dual_guess=None,
              v_ref=None):  # fmt: skip
        """Solve from the guess; see :meth:`planners.osqp_sqp.OsqpSqpSolver.solve`."""
        pb = self.problem
        p = self.params(z0, goal, quad, v_ref)
        z_g = z_guess.copy()
        z_g[0] = z0
        s_g = np.maximum(-np.min(pb.dcbf(z_g, *quad), axis=1, initial=0.0), 0.0)
        x0 = pb.join(z_g, np.clip(v_guess, pb.config.v_min, pb.config.v_max), s_g)
        args = {"x0": x0, "p": p, "lbx": self._lbx, "ubx": self._ubx}
        args.update(lbg=self._lbg, ubg=self._ubg)
        use_warm = y_guess is not None and x_dual_guess is not None
        if use_warm:
            sol = self._warm(**args, lam_g0=y_guess, lam_x0=x_dual_guess)
            stats = self._warm.stats()
            iters = int(stats["iter_count"])
            if not stats["success"]:
                sol = self._cold(**args)
                stats = self._cold.stats()
                iters += int(stats["iter_count"])
        else:
            sol = self._cold(**args)
            stats = self._cold.stats()
            iters = int(stats["iter_count"])
        x = np.asarray(sol["x"]).ravel()
        ok = bool(stats["success"]) and np.all(np.isfinite(x))
        status = stats["return_status"]
        z, v, s = pb.split(x)
        v = np.clip(v, pb.config.v_min, pb.config.v_max)
        return SolveResult(
            z=rollout(z0, v, pb.config.dt),
            v=v,
            s=np.maximum(s, 0.0),
            y=np.asarray(sol["lam_g"]).ravel(),
            x_dual=np.asarray(sol["lam_x"]).ravel(),
            converged=ok and status == "Solve_Succeeded",
            inaccurate=ok and status != "Solve_Succeeded",
            failed=not np.all(np.isfinite(x)) or status in ("Infeasible_Problem_Detected",),
            iterations=iters,
        )

    def reset(self) -> None:
        """Nothing to forget: CasADi's functions keep no state between calls (and their
        build is slow, so they are kept)."""

    def shift_multipliers(self, y, x_dual, shift: int, slot_map: np.ndarray):
        """:class:`planners.solvers.PlanSolver`'s shift (see :meth:`shift_duals`)."""
        return self.shift_duals(y, x_dual, shift, slot_map)

    def shift_duals(self, y, x_dual, shift: int, slot_map: np.ndarray):
        """Shift both multiplier vectors by ``shift`` steps; re-slot the DCBF multipliers."""
        pb = self.problem
        N, K = pb.config.horizon, pb.num_slots
        idx = np.minimum(np.arange(N) + shift, N - 1)
        y_new = np.zeros_like(y)
        y_new[:3] = y[:3] if shift == 0 else y[3 + 3 * (shift - 1) : 3 + 3 * shift]
        y_new[3 : 3 + 3 * N] = y[3 : 3 + 3 * N].reshape(N, 3)[idx].ravel()
        if K:
            old = y[3 + 3 * N :].reshape(N, K)[idx]
            new = np.where(slot_map[None, :] >= 0, old[:, np.maximum(slot_map, 0)], 0.0)
            y_new[3 + 3 * N :] = new.ravel()
        z, v, s = pb.split(x_dual)
        idx_z = np.minimum(np.arange(N + 1) + shift, N)
        x_new = pb.join(z[idx_z], v[idx], s[idx])
        return y_new, x_new
