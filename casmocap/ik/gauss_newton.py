"""Hierarchical Gauss-Newton: the fast path of the lexicographic IK, with IPOPT as its fallback.

Each iteration linearises every level's weighted residual ``r_k + J_k dq`` and solves the
lexicographic least-squares problem of the linearisation: level 1 in the free variables, level 2 in
the null space of level 1's Jacobian, and so on (the hierarchical least-squares step of
Siciliano & Slotine 1991, as used for prioritised IK by Kanoun, Lamiraux & Wieber 2011 and
Escande, Mansard & Wieber 2014). Each level's step is Levenberg-Marquardt damped; the damping adapts
to whether the step decreased the objectives lexicographically. Joint limits are handled by an
active set: a variable at a bound whose step points outward is fixed for that iteration, and the
step is projected onto the bounds.

At convergence every level is stationary in the directions the levels above it leave free, so a
lower level cannot raise a higher level's objective: the strict case (delta -> 0) of the tolerance
rule of :mod:`casmocap.hierarchy`. Problems the method cannot express (equality or inequality
constraints at level 0) go to IPOPT directly; a frame that does not converge within the iteration
cap is re-solved by IPOPT and flagged ``fallback``.

The residuals and Jacobians of all levels come from one CasADi Function call per iteration,
optionally compiled to C.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from casmocap.hierarchy import Hierarchy, symbolic_levels, task_parameters
from casmocap.ik._common import ReachCheck, limits_hit, solver_bounds
from casmocap.ik.base import IKResult, LevelStats
from casmocap.ik.codegen import compile_function
from casmocap.ik.lexicographic import IpoptSettings, LexicographicSolver
from casmocap.kinematics import Kinematics
from casmocap.model.model import Model
from casmocap.tasks import FrameData


@dataclass(frozen=True)
class GaussNewtonSettings:
    """Settings of the hierarchical Gauss-Newton path.

    Attributes:
        max_iter: iteration cap per frame; then IPOPT takes over.
        step_tol: converged when the largest step component is below this [rad or m].
        objective_rtol: or when no level's objective changes by more than this fraction.
        max_step: cap on the largest step component per iteration [rad or m].
        damping: initial Levenberg-Marquardt damping, relative to the largest curvature.
        rank_tol: singular values below ``rank_tol`` times the largest one span a level's null
            space (directions the level leaves to the levels below).
        corrections: at most this many second-order correction steps restore the higher levels
            a rejected step spoiled, before the step is given up (and the damping raised).
        codegen: compile residuals and Jacobians to C.
        fallback: re-solve non-converged frames with IPOPT.
    """

    max_iter: int = 25
    step_tol: float = 1e-10
    objective_rtol: float = 1e-13
    max_step: float = 0.5
    damping: float = 1e-10
    rank_tol: float = 1e-7
    corrections: int = 3
    codegen: bool = False
    fallback: bool = True


def _judge(new: NDArray, old: NDArray, allowed: NDArray) -> int:
    """Lexicographic comparison with the tolerance rule: +1 take the step, 0 stationary, -1 reject.

    Levels are compared from the highest: a level that rises above ``allowed`` (its best value so
    far plus its tolerance delta_j, the rule of the IPOPT path) rejects the step; a level that
    improves accepts it; a level within its window defers to the levels below it.
    """
    eps = 1e-14 + 1e-10 * np.abs(old)
    for j in range(len(new)):
        if new[j] > old[j] + eps[j] and new[j] > allowed[j]:
            return -1
        if new[j] < old[j] - eps[j]:
            return 1
    return 0


class HierarchicalGaussNewton:
    """Prioritised IK by hierarchical Gauss-Newton; same ``solve`` interface as IPOPT's solver."""

    name = "lexicographic-gn"

    def __init__(
        self,
        model: Model,
        hierarchy: Hierarchy,
        settings: GaussNewtonSettings | None = None,
        ipopt_settings: IpoptSettings | None = None,
        kinematics: Kinematics | None = None,
    ):
        hierarchy.validate(model)
        self.model = model
        self.hierarchy = hierarchy
        self.settings = settings or GaussNewtonSettings()
        self.ipopt_settings = ipopt_settings or IpoptSettings()
        self.kin = kinematics or Kinematics(model)
        cons = hierarchy.constraints
        self.needs_ipopt = bool(cons.inequalities) or (cons.point_constraints and bool(model.point_constraints))
        sym = symbolic_levels(self.kin, hierarchy)
        outputs = []
        for level_terms in sym.terms:
            r = ca.vertcat(*[t.residual for t in level_terms if t.residual.numel()])
            w = ca.vertcat(*[t.weights for t in level_terms if t.residual.numel()])
            r_weighted = ca.sqrt(w) * r
            outputs += [ca.densify(r_weighted), ca.densify(ca.jacobian(r_weighted, sym.q))]
        f = ca.Function("casmocap_gn_levels", [sym.q, sym.p], outputs)
        self._levels_fn = compile_function(f) if self.settings.codegen else f
        self.n_levels = len(sym.terms)
        # CasADi's buffer API evaluates into preallocated NumPy arrays (no DM conversions)
        self._buffer, self._eval = self._levels_fn.buffer()
        self._q_in = np.zeros(model.n_q)
        self._p_in = np.zeros(sym.p.shape[0])
        self._buffer.set_arg(0, memoryview(self._q_in))  # type: ignore[call-arg,arg-type]
        self._buffer.set_arg(1, memoryview(self._p_in))  # type: ignore[call-arg,arg-type]
        self._outs = []
        for i in range(f.n_out()):
            rows, cols = f.size_out(i)
            out = np.zeros(rows * cols)
            self._buffer.set_res(i, memoryview(out))  # type: ignore[call-arg,arg-type]
            self._outs.append((out, rows, cols))
        self._lb, self._ub = solver_bounds(model, hierarchy)
        self._fixed = self._lb >= self._ub
        self._ipopt: LexicographicSolver | None = None
        self._reach = ReachCheck(hierarchy, sym)

    # -- helpers ----------------------------------------------------------------------------------
    def _ipopt_solver(self) -> LexicographicSolver:
        if self._ipopt is None:
            self._ipopt = LexicographicSolver(self.model, self.hierarchy, self.ipopt_settings, self.kin)
        return self._ipopt

    def reset_warm_start(self) -> None:
        if self._ipopt is not None:
            self._ipopt.reset_warm_start()

    def active_limits(self, q: NDArray, tol: float = 1e-6) -> tuple[str, ...]:
        return limits_hit(self.model, self._lb, self._ub, q, tol)

    def _evaluate(self, q: NDArray, p: NDArray) -> tuple[list[NDArray], list[NDArray]]:
        self._q_in[:] = q
        self._p_in[:] = p
        self._eval()
        rs = [self._outs[2 * k][0].copy() for k in range(self.n_levels)]
        js = []
        for k in range(self.n_levels):
            out, rows, cols = self._outs[2 * k + 1]
            js.append(out.reshape(cols, rows).T.copy())  # CasADi stores column-major
        return rs, js

    def _step(self, rs: list[NDArray], js: list[NDArray], free: NDArray[np.bool_], lam: float) -> NDArray:
        """Hierarchical damped least-squares step on the free variables."""
        n = int(free.sum())
        dq = np.zeros(n)
        basis = np.eye(n)  # orthonormal basis of the directions still free for lower levels
        for r, jac in zip(rs, js):
            if basis.shape[1] == 0:
                break
            if r.size == 0:
                continue
            a = jac[:, free] @ basis
            b = r + jac[:, free] @ dq
            ata = a.T @ a
            evals, evecs = np.linalg.eigh(ata)
            top = max(float(evals[-1]), 1e-300)
            coef = 1.0 / (evals + lam * top + 1e-300)
            z = -(evecs * coef) @ (evecs.T @ (a.T @ b))
            dq = dq + basis @ z
            null = evals <= (self.settings.rank_tol**2) * top
            basis = basis @ evecs[:, null]
        out = np.zeros(len(free))
        out[free] = dq
        return out

    # -- solve ------------------------------------------------------------------------------------
    def solve(self, frame: FrameData, q_initial: NDArray[np.float64]) -> IKResult:
        if self.needs_ipopt:
            return self._ipopt_solver().solve(frame, q_initial)
        t0 = time.perf_counter()
        st = self.settings
        p = task_parameters(self.model, self.hierarchy, frame)
        q = np.clip(np.asarray(q_initial, dtype=float), self._lb, self._ub)
        rs, js = self._evaluate(q, p)
        f = np.array([r @ r for r in rs])
        lam = st.damping
        f_best = f.copy()
        hierarchy_levels = self.hierarchy.levels

        def deltas(values: NDArray) -> NDArray:
            return np.array([lv.delta(float(v)) for lv, v in zip(hierarchy_levels, values)])

        converged = False
        iterations = 0
        while iterations < st.max_iter:
            iterations += 1
            grads = [jac.T @ r for r, jac in zip(rs, js)]
            free = ~self._fixed
            dq = np.zeros_like(q)
            for _ in range(3):  # active set: fix variables at a bound that the step pushes out
                dq = self._step(rs, js, free, lam)
                at_lb = free & (q <= self._lb) & (dq < 0)
                at_ub = free & (q >= self._ub) & (dq > 0)
                if not (at_lb.any() or at_ub.any()):
                    break
                free = free & ~at_lb & ~at_ub
            biggest = float(np.max(np.abs(dq))) if dq.size else 0.0
            if biggest > st.max_step:
                dq *= st.max_step / biggest
            q_new = np.clip(q + dq, self._lb, self._ub)
            rs_new, js_new = self._evaluate(q_new, p)
            f_new = np.array([r @ r for r in rs_new])
            allowed = f_best + deltas(f_best)
            verdict = _judge(f_new, f, allowed)
            if verdict < 0:
                # second-order correction: a lower level's step, taken in the null space of the
                # linearised higher levels, raises them at second order; one Gauss-Newton step
                # on the levels it spoiled restores them before the step is judged again
                q_corr, rs_corr, js_corr, f_corr = q_new, rs_new, js_new, f_new
                for _ in range(st.corrections):
                    spoiled = np.flatnonzero(f_corr > allowed)
                    if not spoiled.size or spoiled[0] >= self.n_levels - 1:
                        break
                    top = int(spoiled.max()) + 1
                    dq_corr = self._step(rs_corr[:top], js_corr[:top], free, st.damping)
                    q_corr = np.clip(q_corr + dq_corr, self._lb, self._ub)
                    rs_corr, js_corr = self._evaluate(q_corr, p)
                    f_corr = np.array([r @ r for r in rs_corr])
                    if _judge(f_corr, f, allowed) > 0:
                        q_new, rs_new, js_new, f_new = q_corr, rs_corr, js_corr, f_corr
                        dq = q_corr - q
                        verdict = 1
                        break
            if verdict == 0:
                converged = True
                break
            if verdict > 0:
                f_best = np.minimum(f_best, f_new)
                small_change = np.all(np.abs(f_new - f) <= st.objective_rtol * np.maximum(f, 1e-30))
                q, rs, js, f = q_new, rs_new, js_new, f_new
                lam = max(lam / 10.0, st.damping)
                if np.max(np.abs(dq)) < st.step_tol or small_change:
                    converged = True
                    break
            else:
                lam = min(lam * 10.0, 1e6)
                if lam >= 1e6 or biggest < st.step_tol:
                    converged = biggest < st.step_tol and all(np.linalg.norm(g) < 1e-8 for g in grads[:1])
                    break
        flags: list[str] = []
        if not converged and st.fallback:
            result = self._ipopt_solver().solve(frame, q)
            flags = ["fallback", *result.flags]
            wall = (time.perf_counter() - t0) * 1e3
            return replace(result, iterations=result.iterations + iterations, wall_ms=wall, flags=tuple(dict.fromkeys(flags)))
        status = "GN_Converged" if converged else "GN_Maximum_Iterations"
        levels = tuple(LevelStats(float(fk), status, converged, iterations) for fk in f)
        if not converged:
            flags.append("failed")
        flags.extend(self._reach.flags(q, p))
        if self.active_limits(q):
            flags.append("limit_active")
        wall = (time.perf_counter() - t0) * 1e3
        return IKResult(q, converged, status, iterations, wall, levels, tuple(dict.fromkeys(flags)))

    def objectives(self, q: NDArray[np.float64], frame: FrameData) -> NDArray[np.float64]:
        """F_1..F_K at posture q for this frame."""
        rs, _ = self._evaluate(np.asarray(q, dtype=float), task_parameters(self.model, self.hierarchy, frame))
        return np.array([r @ r for r in rs])
