"""Lexicographic IK: one nonlinear program per priority level, solved by IPOPT.

The formulation is in :mod:`casmocap.hierarchy`. Each level's NLP is built once per (model,
hierarchy structure); per frame only parameter values change (targets, masks, weights, the higher
levels' optima and tolerances, q_prev). Per level and frame:

1. variables the level's objective does not depend on (structurally) are frozen at their current
   value (lb = ub); otherwise the barrier would drag them to mid-range for nothing;
2. IPOPT starts from the current posture with the multipliers of the same level at the previous
   frame (warm start);
3. the return status is always read; on failure a retry ladder runs: a cold start, then a relaxed
   tolerance. A frame whose levels still fail is flagged ``failed`` and keeps the best posture
   found; the trial driver warm-starts the next frame from the last good one.

Hessians: the exact Hessian of the Lagrangian, or its Gauss-Newton approximation (sum of
``2 J' W J`` of every squared-residual term; exact for the constraint functions), given to IPOPT
through its ``hess_lag`` option. Gauss-Newton is the default: it is positive semi-definite, costs
one Jacobian, and on marker problems converges in as few iterations as the exact Hessian (see
BENCHMARKS.md).

Optional C code generation compiles each level's NLP functions with the system C compiler once and
caches the shared library on disk, keyed by a hash of the generated source.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from casmocap.hierarchy import Hierarchy, TaskParameters, constraint_parameters, symbolic_levels
from casmocap.ik._common import ReachCheck, limits_hit, solver_bounds, task_objectives_function
from casmocap.ik.base import IKResult, LevelStats
from casmocap.ik.codegen import compile_nlp
from casmocap.kinematics import Kinematics
from casmocap.model.model import Model
from casmocap.tasks import FrameData, TaskTerms, objective_of
from casmocap.threads import single_threaded

HessianKind = Literal["gauss-newton", "exact"]



@dataclass(frozen=True)
class IpoptSettings:
    """IPOPT options (chosen by measurement; see BENCHMARKS.md) and formulation switches.

    Attributes:
        tol: IPOPT's convergence tolerance on the scaled NLP error.
        acceptable_tol: IPOPT's "acceptable" tolerance.
        max_iter: iteration cap per level and attempt.
        mu_init: initial barrier parameter; small because warm starts begin near the solution.
        hessian: Gauss-Newton or exact Hessian of the Lagrangian.
        objective_scale: multiplies every objective [1/m^2]: marker errors of a few mm give
            objectives of order 1e-5 m^2, too small for IPOPT's absolute tests.
        warm_start: reuse the previous frame's multipliers.
        freeze_unobserved: freeze variables a level cannot move.
        codegen: compile the NLP functions to C (needs a C compiler; falls back with a warning).
        codegen_dir: cache folder of compiled libraries.
        relaxed_tol: tolerance of the last rung of the retry ladder.
        gauss_newton_max_iter: iteration cap of the Gauss-Newton rung before the exact Hessian
            takes over.
    """

    tol: float = 1e-8
    acceptable_tol: float = 1e-6
    max_iter: int = 200
    mu_init: float = 1e-4
    hessian: HessianKind = "gauss-newton"
    objective_scale: float = 1e4
    warm_start: bool = True
    freeze_unobserved: bool = True
    codegen: bool = False
    codegen_dir: str | None = None
    relaxed_tol: float = 1e-6
    gauss_newton_max_iter: int = 30

    def ipopt_options(self, *, warm: bool, tol: float | None = None) -> dict[str, Any]:
        opts: dict[str, Any] = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
            "ipopt.tol": self.tol if tol is None else tol,
            "ipopt.acceptable_tol": max(self.acceptable_tol, self.tol if tol is None else tol),
            "ipopt.max_iter": self.max_iter,
            "ipopt.linear_solver": "mumps",
            "ipopt.mu_strategy": "adaptive",
        }
        opts["ipopt.mu_init"] = self.mu_init
        if warm:
            opts.update(
                {
                    "ipopt.warm_start_init_point": "yes",
                    "ipopt.warm_start_bound_push": 1e-9,
                    "ipopt.warm_start_bound_frac": 1e-9,
                    "ipopt.warm_start_slack_bound_push": 1e-9,
                    "ipopt.warm_start_slack_bound_frac": 1e-9,
                    "ipopt.warm_start_mult_bound_push": 1e-9,
                }
            )
        return opts


class _LevelProblem:
    """The NLP of one level, built once."""

    def __init__(
        self,
        kin: Kinematics,
        hierarchy: Hierarchy,
        k: int,
        terms: list[list[TaskTerms]],
        q: ca.SX,
        p_tasks: ca.SX,
        settings: IpoptSettings,
        p_constraints: ca.SX,
        c_all: ca.SX,
    ):
        model = kin.model
        n_q = model.n_q
        self.k = k
        s = settings.objective_scale
        f_star = ca.SX.sym("f_star", k)
        delta = ca.SX.sym("delta", k)
        q_prev = ca.SX.sym("q_prev", n_q)
        rho = ca.SX.sym("rho")
        p = ca.vertcat(p_tasks, p_constraints, f_star, delta, q_prev, rho)
        self.n_p = p.shape[0]
        f_k = objective_of(terms[k])
        f = s * (f_k + rho * ca.sumsqr(q - q_prev))
        g_parts = [s * (objective_of(terms[j]) - f_star[j] - delta[j]) for j in range(k)]
        n_bound = len(g_parts)
        cons = hierarchy.constraints
        h = kin.point_constraint_residuals(q) if cons.point_constraints else ca.SX(0, 1)
        n_eq = h.shape[0]
        g = ca.vertcat(*g_parts, h, c_all) if (g_parts or n_eq or c_all.shape[0]) else ca.SX(0, 1)
        self.lbg = np.concatenate([np.full(n_bound, -np.inf), np.zeros(n_eq), np.zeros(c_all.shape[0])])
        self.ubg = np.concatenate([np.zeros(n_bound), np.zeros(n_eq), np.full(c_all.shape[0], np.inf)])
        self.n_g = g.shape[0]
        # variables this level's objective depends on (structurally)
        grad_sp = ca.jacobian(f_k, q).sparsity()
        self.observed = np.zeros(n_q, dtype=bool)
        self.observed[[c for c in range(n_q) if grad_sp.colind()[c + 1] > grad_sp.colind()[c]]] = True
        nlp = {"x": q, "p": p, "f": f, "g": g}
        self._settings = settings
        self._hess = self._gauss_newton_hessian(terms, k, q, p, rho, s, h, c_all, n_bound) if settings.hessian == "gauss-newton" else None
        self._nlp = nlp
        self.name = f"casmocap_level{k + 1}"
        self._solvers: dict[str, ca.Function] = {}
        self._library: Path | None = None
        if settings.codegen:
            base = self._make_solver("warm", compiled=False)
            directory = Path(settings.codegen_dir) if settings.codegen_dir else None
            self._library = compile_nlp(base, self.name, directory)

    @staticmethod
    def _gauss_newton_hessian(
        terms: list[list[TaskTerms]], k: int, q: ca.SX, p: ca.SX, rho: ca.SX, s: float,
        h: ca.SX, c_all: ca.SX, n_bound: int,
    ) -> ca.Function:
        n_q = q.shape[0]
        lam_f = ca.SX.sym("lam_f")
        n_g = n_bound + h.shape[0] + c_all.shape[0]
        lam_g = ca.SX.sym("lam_g", n_g)

        def gn(level_terms: list[TaskTerms]) -> ca.SX:
            acc = ca.SX.zeros(n_q, n_q)
            for t in level_terms:
                if t.residual.numel() == 0:
                    continue
                jac = ca.jacobian(t.residual, q)
                acc = acc + 2.0 * jac.T @ (ca.diag(t.weights) @ jac)
            return acc

        hess = lam_f * s * (gn(terms[k]) + 2.0 * rho * ca.SX.eye(n_q))
        for j in range(k):
            hess = hess + lam_g[j] * s * gn(terms[j])
        exact_part = ca.dot(lam_g[n_bound:], ca.vertcat(h, c_all)) if n_g > n_bound else None
        if exact_part is not None:
            hess = hess + ca.hessian(exact_part, q)[0]
        return ca.Function("nlp_hess_l", [q, p, lam_f, lam_g], [ca.triu(hess)])

    def _make_solver(self, kind: str, compiled: bool = True) -> ca.Function:
        """A solver of one rung of the retry ladder.

        Kinds: ``warm`` and ``cold`` use the configured Hessian (capped at
        ``gauss_newton_max_iter`` iterations when it is Gauss-Newton: where Gauss-Newton crawls,
        the exact Hessian is faster); ``exact_warm`` and ``exact_cold`` use the exact Hessian;
        ``relaxed`` uses the exact Hessian and the relaxed tolerance.
        """
        st = self._settings
        warm = kind in ("warm", "exact_warm")
        opts = st.ipopt_options(warm=warm, tol=st.relaxed_tol if kind == "relaxed" else None)
        configured = kind in ("warm", "cold")
        use_gn = configured and self._hess is not None
        if use_gn:
            opts["hess_lag"] = self._hess
            opts["ipopt.max_iter"] = min(st.max_iter, st.gauss_newton_max_iter)
        if compiled and self._library is not None and (use_gn or (configured and self._hess is None)):
            return ca.nlpsol(f"{self.name}_{kind}", "ipopt", str(self._library), opts)
        return ca.nlpsol(f"{self.name}_{kind}", "ipopt", self._nlp, opts)

    def solver(self, kind: str) -> ca.Function:
        if kind not in self._solvers:
            self._solvers[kind] = self._make_solver(kind)
        return self._solvers[kind]


@dataclass
class _WarmStart:
    lam_x: NDArray[np.float64]
    lam_g: NDArray[np.float64]


_OK = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}


class LexicographicSolver:
    """Prioritised IK with IPOPT: build once for (model, hierarchy), then ``solve`` frames.

    Example::

        solver = LexicographicSolver(model, default_marker_hierarchy(model))
        result = solver.solve(frame_data_from_markers(names, positions), model.default_q())
    """

    name = "lexicographic-ipopt"

    def __init__(self, model: Model, hierarchy: Hierarchy, settings: IpoptSettings | None = None,
                 kinematics: Kinematics | None = None):
        hierarchy.validate(model)
        self.model = model
        self.hierarchy = hierarchy
        self.settings = settings or IpoptSettings()
        self.kin = kinematics or Kinematics(model)
        sym = symbolic_levels(self.kin, hierarchy)
        q, p_all = sym.q, sym.p
        terms = [list(tt) for tt in sym.terms]
        self._level_param_end = np.array(sym.level_param_end)
        self._objectives = ca.Function(
            "objectives", [q, p_all], [ca.vertcat(*[objective_of(tt) for tt in terms])]
        )
        self._reach = ReachCheck(hierarchy, task_objectives_function(sym))
        self._levels = [
            _LevelProblem(
                self.kin, hierarchy, k, terms, q, p_all[: int(self._level_param_end[k])], self.settings,
                sym.p_constraints, sym.inequalities,
            )
            for k in range(len(hierarchy.levels))
        ]
        self._lb, self._ub = solver_bounds(model, hierarchy)
        self._task_parameters = TaskParameters(model, hierarchy)
        self._warm: list[_WarmStart | None] = [None] * len(self._levels)

    @property
    def n_levels(self) -> int:
        return len(self._levels)

    def task_parameters(self, frame: FrameData) -> NDArray[np.float64]:
        """Numeric parameters of every task for one frame, in hierarchy order."""
        return self._task_parameters(frame)

    def objectives(self, q: NDArray[np.float64], frame: FrameData) -> NDArray[np.float64]:
        """F_1..F_K at posture q for this frame."""
        return np.asarray(self._objectives(q, self.task_parameters(frame))).reshape(-1)

    def reset_warm_start(self) -> None:
        self._warm = [None] * len(self._levels)

    def solve(self, frame: FrameData, q_initial: NDArray[np.float64]) -> IKResult:
        with single_threaded():
            return self._solve(frame, q_initial)

    def _solve(self, frame: FrameData, q_initial: NDArray[np.float64]) -> IKResult:
        t0 = time.perf_counter()
        p_tasks = self.task_parameters(frame)
        p_cons = constraint_parameters(self.hierarchy, frame, q_initial)
        q_prev = np.asarray(frame.q_previous if frame.q_previous is not None else q_initial, dtype=float)
        q = np.clip(np.asarray(q_initial, dtype=float), self._lb, self._ub)
        f_star = np.zeros(self.n_levels)
        delta = np.zeros(self.n_levels)
        stats: list[LevelStats] = []
        flags: list[str] = []
        total_iter = 0
        for k, lp in enumerate(self._levels):
            level = self.hierarchy.levels[k]
            p = np.concatenate([
                p_tasks[: int(self._level_param_end[k])], p_cons, f_star[:k], delta[:k], q_prev,
                [self.hierarchy.regularization],
            ])
            q_before = q
            q, st = self._solve_level(k, lp, p, q)
            if not st.success:
                q = self._keep_if_better(k, q, q_before, p_tasks, f_star, delta)
            total_iter += st.iterations
            f_k = float(self._objectives(q, p_tasks)[k])
            f_star[k] = f_k
            delta[k] = level.delta(f_k)
            stats.append(replace(st, objective=f_k))
            if st.attempts > 1:
                flags.append("fallback")
        success = all(s.success for s in stats)
        status = next((s.status for s in stats if not s.success), stats[-1].status)
        if not success:
            flags.append("failed")
        flags.extend(self._reach.flags(q, p_tasks))
        at_limit = self.active_limits(q)
        if at_limit:
            flags.append("limit_active")
        wall = (time.perf_counter() - t0) * 1e3
        return IKResult(q, success, status, total_iter, wall, tuple(stats), tuple(dict.fromkeys(flags)))

    def _keep_if_better(
        self, k: int, q: NDArray, q_before: NDArray, p_tasks: NDArray, f_star: NDArray, delta: NDArray
    ) -> NDArray:
        """After a failed level: its point only if it keeps higher levels and improves level k."""
        f_new = np.asarray(self._objectives(q, p_tasks)).reshape(-1)
        f_old = np.asarray(self._objectives(q_before, p_tasks)).reshape(-1)
        keeps_higher = bool(np.all(f_new[:k] <= f_star[:k] + delta[:k]))
        return q if (keeps_higher and f_new[k] < f_old[k]) else q_before

    def active_limits(self, q: NDArray[np.float64], tol: float = 1e-6) -> tuple[str, ...]:
        """Names of free coordinates at (within ``tol`` of) a joint limit."""
        return limits_hit(self.model, self._lb, self._ub, q, tol)

    def _bounds(self, lp: _LevelProblem, q: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
        lb, ub = self._lb.copy(), self._ub.copy()
        if self.settings.freeze_unobserved:
            frozen = ~lp.observed
            lb[frozen] = ub[frozen] = q[frozen]
        return lb, ub

    def _solve_level(self, k: int, lp: _LevelProblem, p: NDArray, q: NDArray) -> tuple[NDArray, LevelStats]:
        lbx, ubx = self._bounds(lp, q)
        warm = self._warm[k] if self.settings.warm_start else None
        if self.settings.hessian == "gauss-newton":
            # Gauss-Newton first (cheap where residuals are small); the exact Hessian where it
            # stalls (large residuals, unreachable targets, singular legs on real data)
            ladder = ["warm", "exact_warm"] if warm is not None else ["cold"]
            ladder += ["exact_cold", "relaxed"]
        else:
            ladder = ["warm"] if warm is not None else []
            ladder += ["cold", "relaxed"]
        iterations = 0
        best: tuple[NDArray, str] | None = None
        for attempt, kind in enumerate(ladder, start=1):
            args: dict[str, Any] = {"x0": q, "p": p, "lbx": lbx, "ubx": ubx, "lbg": lp.lbg, "ubg": lp.ubg}
            if kind in ("warm", "exact_warm") and warm is not None:
                args["lam_x0"] = warm.lam_x
                args["lam_g0"] = warm.lam_g
            solver = lp.solver(kind)
            try:
                out = solver(**args)
                st = solver.stats()
            except RuntimeError as exc:  # evaluation errors (NaN) surface as exceptions
                iterations += 0
                best = best or (q, f"Exception: {exc}"[:200])
                continue
            status = str(st.get("return_status", "unknown"))
            iterations += int(st.get("iter_count", 0))
            x = np.asarray(out["x"]).reshape(-1)
            if not np.all(np.isfinite(x)):
                best = best or (q, status)
                continue
            if status in _OK:
                self._warm[k] = _WarmStart(np.asarray(out["lam_x"]).reshape(-1), np.asarray(out["lam_g"]).reshape(-1))
                return x, LevelStats(0.0, status, True, iterations, attempt)
            best = (x, status)
        assert best is not None
        self._warm[k] = None
        x, status = best
        return np.clip(x, self._lb, self._ub), LevelStats(0.0, status, False, iterations, len(ladder))
