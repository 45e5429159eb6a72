"""Hierarchical Newton: the fast path of the lexicographic IK, with IPOPT as its fallback.

Each iteration builds the quadratic model of every level's objective at the current posture
(residual, Jacobian and, on levels whose optimum is not zero, the residual curvature: Newton's
method rather than Gauss-Newton's) and takes the lexicographic step of the models
(:mod:`casmocap.ik._hierarchical_step`): level 0 (active constraints), then level 1 in the free
variables, level 2 in the null space of level 1, and so on (the hierarchical least-squares step
of Siciliano & Slotine 1991, as used for prioritised IK by Kanoun, Lamiraux & Wieber 2011,
Escande, Mansard & Wieber 2014, and with second-order terms by Pfeiffer et al. 2023).

Level 0 is handled by an active set rebuilt at every iteration, a primal active-set method on the
step's QP (Nocedal & Wright, Numerical Optimization, 2nd ed., section 16.5): what the step crosses
where it starts (a variable on its bound, an inequality on its boundary) is held at once, then the
first bound or inequality the step reaches from inside joins, and the step is computed again;
once it crosses nothing, a held bound or inequality whose multiplier (per level, from the model
that level's step minimised) says the level would move off it is released, and a lower level
that pushes a released variable back against its bound has it held there for itself and the
levels below only. A level-0 equality (model point constraint) is always active; inequalities
``c(q) >= lower`` (e.g. non-penetration) are linearised; the top level's Hessian takes the
constraints' curvature (its Lagrangian), and a lower level that moves on the curved set where a
higher level fits exactly takes that level's curvature the same way. The step is accepted when it decreases the objectives
lexicographically (constraint violation first, then levels 1..K, each within the tolerance
delta_j of :mod:`casmocap.hierarchy`); a rejected step gets second-order corrections on the levels
it spoiled, then a larger Levenberg-Marquardt damping.

Convergence: the step is below ``step_tol`` with every constraint satisfied. There every level is
stationary in the directions the levels above it leave free, so a lower level cannot raise a
higher level's objective: the strict case (delta -> 0) of the tolerance rule. A frame that does
not converge within the iteration cap is re-solved by IPOPT and flagged ``fallback``.

Residuals, Jacobians and constraint values come from one CasADi Function call per iteration
(curvatures from a second one, evaluated only where they matter), optionally compiled to C, and
cached on disk (:mod:`casmocap.function_cache`). The class keeps its historical name
``HierarchicalGaussNewton``: at an exact fit its steps are Gauss-Newton steps.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from casmocap.function_cache import load_or_build, structure_key
from casmocap.hierarchy import Hierarchy, TaskParameters, constraint_parameters, symbolic_levels
from casmocap.ik._common import ReachCheck, limits_hit, solver_bounds, task_objectives_function
from casmocap.ik._gn_state import BufferedFunction, Point, judge
from casmocap.ik._hierarchical_step import (
    LinearisedLevel,
    hierarchical_step,
    row_space,
    structural_null_space,
)
from casmocap.ik.base import IKResult, LevelStats
from casmocap.ik.codegen import compile_function
from casmocap.ik.lexicographic import IpoptSettings, LexicographicSolver
from casmocap.kinematics import Kinematics
from casmocap.model.model import Model
from casmocap.tasks import FrameData
from casmocap.threads import single_threaded

#: A level-0 inequality within this of its boundary [m or rad] is held on it when a step would
#: cross it; one farther away blocks the step where it is reached: it joins the step's working
#: set on the same linearisation (or, with ``blocking_joins`` off, the step stops there).
BOUNDARY_M = 1e-6
#: a row the last step held with a multiplier above this fraction of the largest starts the
#: next step's working set; those of them whose multipliers fall below minus this fraction are
#: dropped from it and the step is taken again (:data:`WARM_TRIES`), then from an empty working
#: set (from 1e-9 to 1e-3 the contact scenarios' iterations and times did not change)
WARM_MU = 1e-6
#: such a row starts the working set where it is within this of its boundary [m or rad] (the
#: step brings a row of its working set onto its boundary). At the first step of a solve (a new
#: frame, or the same frame with its contact rows taken again) the start is a prediction, off the
#: contact by up to the motion of a frame: without it the first step of every frame in contact
#: found its rows one pass at a time (the floor-mesh walk: 4.4 step computations on 117 of its
#: 357 steps, against 2.0 on the others; from 3 mm to 3 cm the passes did not change). Later
#: steps find rows lifted off by a step along a curved contact, or by its correction, by up to a
#: few millimetres: with 0.1 mm there they started from an empty working set (the floor-mesh
#: walk: 17 steps of 3-5 step computations), with 1 cm from the rows
WARM_BOUNDARY_M = 1e-2
#: warm working sets tried per step, each without the rows of the one before that its multipliers
#: would move off, before an empty one
WARM_TRIES = 2
#: an inequality held on its boundary within this of it [m or rad] is held where it is, not
#: driven to exactly zero (see ``_step``)
HOLD_M = 1e-9
#: constraint violations below this fraction of ``feasibility_tol`` count as none in the merit
VIOLATION_DEAD_ZONE = 0.5
#: steps that shrink by less than this ratio, three in a row, are linear convergence (see ``_solve``)
LINEAR_RATIO = 0.2
#: a bound or level-0 inequality held by a step is released where a level's multiplier of it has
#: the wrong sign by more than this fraction of the level's largest model-gradient component (the
#: level would move off it), the first level that does not leave it to the levels below deciding
RELEASE_MU = 1e-6
#: at most this many such releases per step (each costs one more pass of the active-set loop)
MAX_RELEASES = 2
#: a row's Hessians kept for at most this many patterns of zero parameters (see ``_row_hessian``;
#: the oldest built is dropped: 1-2 ms to build again); the contact scenarios use 1-7 per row
ROW_HESSIAN_PATTERNS = 16


#: the steps' contraction ratio must be below this for the distance to the limit to be estimated
#: from it (a slower contraction is no evidence of convergence)
MAX_CONTRACTION = 0.1
#: the same from one ratio alone (the first two steps of a frame): only a contraction this fast,
#: Newton's quadratic convergence near an optimum, is taken as evidence
SINGLE_CONTRACTION = 0.01


def _within_tolerance(step: float, taken: list[float], tol: float, single: bool = False) -> bool:
    """Whether the posture after a step of size ``step`` is within ``tol`` of the limit of the
    iterations, estimated from the sizes ``taken`` of the two steps before it.

    Where the iterations contract with ratio ``rho < 1`` (the ratio of consecutive steps), the
    distance from the point after a step ``s`` to the limit is at most ``rho / (1 - rho) * s``
    (the geometric tail of the later steps; Newton's quadratic convergence only shrinks the later
    ratios). The estimate is used where the last ratio is below MAX_CONTRACTION and the one before
    it below 0.5 (the steps have contracted twice in a row: one step shortened by a bound is no
    contraction), or, with one ratio only (the frame's second step) and where ``single`` allows
    it (nothing can have shortened the step: no level-0 rows, no bound reached), where that ratio
    is below SINGLE_CONTRACTION. This ends a frame without the step that the bare test ``s <= tol`` would
    compute at its last point (and without the curvature there), where the posture then moves by
    less than ``tol``.
    """
    if step <= 0.0 or not 0.0 < taken[1] < np.inf:
        return False
    rho = step / taken[1]
    if taken[0] == np.inf:
        if not single:
            return False
        # one ratio only (no step, or a cut one, before the last two): only a contraction as fast
        # as Newton's near an optimum counts (on an exact fit the steps go 2e-3, 2e-6, 2e-9 rad)
        return rho < SINGLE_CONTRACTION and step * rho / (1.0 - rho) <= tol
    return 0.0 < taken[0] and rho < MAX_CONTRACTION and taken[1] < 0.5 * taken[0] and step * rho / (1.0 - rho) <= tol


@dataclass(frozen=True)
class GaussNewtonSettings:
    """Settings of the hierarchical Newton path.

    Attributes:
        max_iter: iteration cap per frame; then IPOPT takes over.
        step_tol: converged when the largest step component is below this [rad or m], or when
            the steps contract so fast that the posture after the step is within this of the
            limit of the iterations (estimated from the last steps' ratio, see ``_solve``); that
            last step is taken.
        stationary_step: steps below this are taken without judging them by the objectives
            (whose round-off cannot resolve them); three such steps end the iterations [rad or m].
        max_step: cap on the largest step component per iteration [rad or m].
        damped_retries: a step beyond ``max_step`` is computed again with the damping raised
            by the ratio (at most this many times) before it is cut to ``max_step``.
        damping: initial Levenberg-Marquardt damping, relative to the largest curvature.
        rank_tol: singular values below ``rank_tol`` times the largest one span a level's null
            space (directions the level leaves to the levels below).
        corrections: at most this many second-order correction steps restore the higher levels
            a rejected step spoiled, before the step is given up (and the damping raised).
        curvature: use the residual curvature (Newton); off: Gauss-Newton only.
        curvature_floor: levels whose objective is below this use Gauss-Newton (at an exact fit
            the curvature term vanishes) and count as fitting exactly: the levels below them
            take their constraint curvature [objective units].
        reuse_curvature: keep the curvature across frames (re-evaluated when the posture moved).
        curvature_refresh: the curvature is evaluated afresh when the posture moved by more
            than this since its last evaluation [rad or m].
        active_set_passes: passes of the active-set loop per iteration.
        warm_working_set: the level-0 inequalities the last step held with a positive
            multiplier (see ``WARM_MU``) and still within ``WARM_BOUNDARY_M`` of their
            boundary, and the variables it held on
            their bounds that are still there, start the step's working set (off: every step
            starts from an empty one and holds the rows and bounds its passes cross).
        lagged_multipliers: a step that starts from a warm working set of rows takes the rows'
            curvature (the Lagrangian's) from the last step's multipliers: where its working set
            does not change, one step computation (off: the step is computed without it, its
            multipliers taken there, and the step computed again with it).
        blocking_joins: a level-0 inequality still clear of its boundary that a step reaches
            joins the working set and the step is computed again on the same linearisation
            (off: the step stops where it reaches it, and the row is held from the next
            iteration on).
        feasibility_tol: largest level-0 constraint violation of a converged frame [m or rad].
        codegen: compile residuals and Jacobians to C.
        fallback: re-solve non-converged frames with IPOPT.
    """

    max_iter: int = 30
    step_tol: float = 1e-8
    stationary_step: float = 1e-6
    max_step: float = 0.5
    damped_retries: int = 3
    damping: float = 1e-10
    rank_tol: float = 1e-7
    corrections: int = 3
    curvature: bool = True
    curvature_floor: float = 1e-12
    reuse_curvature: bool = True
    curvature_refresh: float = 1e-4
    active_set_passes: int = 4
    blocking_joins: bool = True
    warm_working_set: bool = True
    lagged_multipliers: bool = True
    feasibility_tol: float = 1e-9
    codegen: bool = False
    fallback: bool = True


class HierarchicalGaussNewton:
    """Prioritised IK by hierarchical Newton; same ``solve`` interface as IPOPT's solver."""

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
        key = structure_key("gauss_newton", model, hierarchy, self.settings.curvature, self.settings.codegen)
        functions, meta = load_or_build("gauss_newton", key, self._build_functions)
        named = dict(zip(meta["names"], functions))
        self.n_levels = int(meta["n_levels"])
        self._curved: list[int] = list(meta["curved"])
        self._normal = bool(meta["normal"])
        compile_ = compile_function if self.settings.codegen else (lambda fn: fn)
        self._levels_fn = BufferedFunction(compile_(named["levels"]))
        self._curv_fn = BufferedFunction(compile_(named["curvature"])) if "curvature" in named else None
        # per level-0 row (equalities, then inequalities): its expression, the parameters it uses
        # and its Hessians by the pattern of those that are zero (see ``_row_hessian``), built when
        # the row is first held on its boundary (most rows never are)
        self._constraints_fn: ca.Function | None = named.get("constraints")
        self._row_hessians: list[tuple | None] = [None] * int(meta.get("n_rows", 0))
        self._has_rows = int(meta.get("n_rows", 0)) > 0
        self._row_hessian_values: dict[int, list[tuple[bytes, NDArray]]] = {}
        #: the level-0 inequalities' multipliers at the last step (the top level's), for the
        #: next step's working set (kept across solves: see ``WARM_BOUNDARY_M``)
        self._row_mu: NDArray | None = None
        #: the variables the last step held on their bounds, for the next step's working set
        self._bounds_held = np.zeros(0, dtype=bool)
        #: the rows of the last warm working set that the top level's multipliers would move off
        self._wrong_start: NDArray[np.bool_] = np.zeros(0, dtype=bool)
        self._reach = ReachCheck(self.hierarchy, named["task_objectives"])
        self._task_parameters = TaskParameters(model, hierarchy)
        self._lb, self._ub = solver_bounds(model, hierarchy)
        self._fixed = self._lb >= self._ub
        #: the inequalities the last step held, and where it held them
        self._held: tuple[NDArray[np.bool_], NDArray] = (np.zeros(0, dtype=bool), np.zeros(0))
        self._ipopt: LexicographicSolver | None = None
        self._last_curvature: tuple[NDArray, dict[int, NDArray]] | None = None
        self._curvature_on = False
        self._coupling_on = False
        #: how convex a level's Newton model must stay for its Newton step (see
        #: :func:`casmocap.ik._hierarchical_step.hierarchical_step`): half of Gauss-Newton's,
        #: or only positive definite once a frame converges linearly (see ``_solve``)
        self._newton_keep = 0.5

    def _build_functions(self) -> tuple[list[ca.Function], dict]:
        """The CasADi Functions of the path (cached on disk by :mod:`casmocap.function_cache`).

        ``levels``: (q, p) -> per level weighted residual and Jacobian, then the level-0
        equalities, inequalities and their Jacobians; ``curvature``: (q, p, u) -> per curved
        level ``sum_i u_i hess(r_i)``; ``constraints``: (q, p) -> the level-0 rows (equalities,
        then inequalities), whose Hessians are built row by row when needed;
        p: the tasks' parameters, then those of the parameterised inequalities;
        ``task_objectives``: (q, p) -> each task's objective (reach flags).
        """
        model, hierarchy = self.model, self.hierarchy
        # compiled, J'J and J'r come out of the Function, formed on the Jacobian's sparsity
        # (LinearisedLevel.normal: about half the dense product's time); in CasADi's SX virtual
        # machine that costs more than NumPy's dense product, which then forms them
        normal = self.settings.codegen
        sym = symbolic_levels(self.kin, hierarchy)
        q = sym.q
        outputs = []
        weighted = []
        for level_terms in sym.terms:
            r = ca.vertcat(*[t.residual for t in level_terms if t.residual.numel()])
            w = ca.vertcat(*[t.weights for t in level_terms if t.residual.numel()])
            r_weighted = ca.sqrt(w) * r
            weighted.append(r_weighted)
            jac = ca.jacobian(r_weighted, q)
            outputs += [ca.densify(r_weighted), ca.densify(jac)]
            if normal:
                outputs += [ca.densify(ca.mtimes(jac.T, jac)), ca.densify(ca.mtimes(jac.T, r_weighted))]
        cons = hierarchy.constraints
        h = self.kin.point_constraint_residuals(q) if cons.point_constraints and model.point_constraints else ca.SX(0, 1)
        c_all = sym.inequalities
        # p: the tasks' parameters, then the parameterised inequalities'
        p = ca.vertcat(sym.p, sym.p_constraints)
        outputs += [ca.densify(h), ca.densify(ca.jacobian(h, q)), ca.densify(c_all), ca.densify(sym.inequality_jacobian(self.kin))]
        # level-0 rows built from points of the bodies (the contact rows: the proxies' ends)
        # repeat the body frames that the markers' residuals compute: CasADi's common
        # subexpression elimination merges them (measured with the built-in human's 63 contact
        # rows: 294 -> 198 us per evaluation alone, 246 -> 213 us within a trial, the same
        # values; 0.17 s more to build, once per structure: the function cache keeps it).
        # Without rows it saves 3 %: not worth its build time on a cold cache
        options = {"cse": True} if c_all.numel() else {}
        functions = {"levels": ca.Function("casmocap_gn_levels", [q, p], outputs, options)}
        # residual curvature sum_i u_i hess(r_i) of the levels whose residuals are nonlinear in q
        curved, curvatures, u_parts = [], [], []
        for k, rw in enumerate(weighted):
            u = ca.SX.sym(f"u{k}", rw.shape[0])
            s_k = ca.hessian(ca.dot(u, rw), q)[0] if rw.shape[0] else ca.SX(model.n_q, model.n_q)
            if self.settings.curvature and s_k.nnz() > 0:
                curved.append(k)
                curvatures.append(ca.densify(s_k))
                u_parts.append(u)
        if curved:
            functions["curvature"] = ca.Function("casmocap_gn_curvature", [q, p, ca.vertcat(*u_parts)], curvatures)
        g_all = ca.vertcat(h, c_all)
        if g_all.numel():
            functions["constraints"] = ca.Function("casmocap_gn_constraints", [q, p], [g_all])
        functions["task_objectives"] = task_objectives_function(sym)
        meta = {"names": list(functions), "n_levels": len(sym.terms), "curved": curved, "n_rows": g_all.shape[0],
                "normal": normal}
        return list(functions.values()), meta

    # -- helpers ----------------------------------------------------------------------------------
    def _ipopt_solver(self) -> LexicographicSolver:
        if self._ipopt is None:
            self._ipopt = LexicographicSolver(self.model, self.hierarchy, self.ipopt_settings, self.kin)
        return self._ipopt

    def reset_warm_start(self) -> None:
        self._last_curvature = None
        self._row_mu = None
        self._bounds_held = np.zeros(0, dtype=bool)
        self._curvature_on = False
        self._coupling_on = False
        if self._ipopt is not None:
            self._ipopt.reset_warm_start()

    def _step_unshortened(self, q: NDArray, dq: NDArray) -> bool:
        """Whether nothing can have shortened the step ``dq`` from ``q``: the problem has no
        level-0 rows (a contact that becomes active stops a step short of where the objectives
        alone would take it), and no free coordinate is on a bound before or after it."""
        if self._has_rows:
            return False
        free = ~self._fixed
        after = q[free] + dq[free]
        return not (np.any(q[free] <= self._lb[free]) or np.any(q[free] >= self._ub[free])
                    or np.any(after <= self._lb[free]) or np.any(after >= self._ub[free]))

    def active_limits(self, q: NDArray, tol: float = 1e-6) -> tuple[str, ...]:
        return limits_hit(self.model, self._lb, self._ub, q, tol)

    def _evaluate(self, q: NDArray, p: NDArray) -> Point:
        out = self._levels_fn(q, p)
        if self._normal:
            levels = [LinearisedLevel(out[4 * k][:, 0], out[4 * k + 1], normal=out[4 * k + 2], gradient=out[4 * k + 3][:, 0])
                      for k in range(self.n_levels)]
        else:
            levels = [LinearisedLevel(out[2 * k][:, 0], out[2 * k + 1]) for k in range(self.n_levels)]
        eq, eq_jac, ineq, ineq_jac = out[(4 if self._normal else 2) * self.n_levels:]
        return Point(q, levels, eq[:, 0], eq_jac, ineq[:, 0], ineq_jac, p, VIOLATION_DEAD_ZONE * self.settings.feasibility_tol)

    def _curvature(self, point: Point, p: NDArray) -> dict[int, NDArray]:
        """Residual curvature of the levels whose objective is not (near) zero at this point."""
        if self._curv_fn is None:
            return {}
        floor = self.settings.curvature_floor
        u = np.concatenate([point.levels[k].residual for k in self._curved])
        values = self._curv_fn(point.q, p, u)
        return {
            k: s_k for k, s_k in zip(self._curved, values)
            if point.levels[k].residual @ point.levels[k].residual > floor
        }

    def _fresh_curvature(self, point: Point, p: NDArray) -> tuple[NDArray, dict[int, NDArray]]:
        """The curvature at ``point``; switches it off for the next frames where it is under
        1e-4 of the Gauss-Newton curvature (it then changes the steps by less than that)."""
        curvature = self._curvature(point, p)
        relative = max(
            (float(np.max(np.abs(s_k))) / max(float(np.max(np.diag(point.levels[k].jtj))), 1e-300)
             for k, s_k in curvature.items()),
            default=0.0,
        )
        self._curvature_on = relative >= 1e-4
        return point.q.copy(), curvature

    @staticmethod
    def _attach(point: Point, cached: tuple[NDArray, dict[int, NDArray]] | None) -> None:
        for k, s_k in (cached[1] if cached else {}).items():
            point.levels[k].curvature = s_k

    def _step(self, point: Point, lam: float, levels: list[LinearisedLevel] | None = None) -> NDArray:
        """The hierarchical step with the level-0 active set (bounds, equalities, inequalities)."""
        levels = point.levels if levels is None else levels
        if not (point.eq.size or point.ineq.size):
            return self._bounded_step(point, lam, levels)
        mu = self._row_mu
        if self.settings.warm_working_set and mu is not None and mu.size == point.ineq.size and mu.any():
            # the rows the last step held with a clearly positive multiplier (the top level
            # pushes into them) and that are still near their boundary start in the working set,
            # instead of a first pass without them finding that its step crosses them; rows
            # whose multipliers then turn negative are not ones to hold (the top level would
            # move off them): the step is taken again without them, then from an empty set
            start = (mu > WARM_MU * float(np.max(np.abs(mu)))) & (point.ineq <= WARM_BOUNDARY_M)
            for _ in range(WARM_TRIES):
                if not start.any():
                    break
                dq_warm = self._rows_step(point, lam, levels, start)
                if dq_warm is not None:
                    return dq_warm
                start = start & ~self._wrong_start
        dq_rows = self._rows_step(point, lam, levels, np.zeros(point.ineq.size, dtype=bool))
        assert dq_rows is not None
        return dq_rows

    def _rows_step(
        self, point: Point, lam: float, levels: list[LinearisedLevel], start: NDArray[np.bool_]
    ) -> NDArray | None:
        """:meth:`_step` where level 0 has rows, from the working set ``start``; None where a row
        of ``start`` is held with a negative multiplier."""
        q = point.q
        free = ~self._fixed
        free = free & ~self._warm_bounds(q)
        dq0 = np.zeros_like(q)
        active = start.copy()
        # the rows' curvature in the top level's model from the last step's multipliers of the rows
        # it starts with (the Hessian of the Lagrangian at the multiplier estimate of the last QP,
        # as in SQP: Nocedal & Wright, Numerical Optimization, 2nd ed., section 18.1): where the
        # working set stays the one it starts with, that step is the step (see below)
        lagged = (self.settings.lagged_multipliers and start.any() and not point.eq.size and self._row_mu is not None
                  and self._constraints_fn is not None and bool(levels) and levels[0].residual.size > 0)
        if lagged:
            assert self._row_mu is not None
            mu_lagged = np.where(start, self._row_mu, 0.0)
            levels = [replace(levels[0], coupling=-self._weighted_row_hessians(q, point.p, mu_lagged)), *levels[1:]]
        dq = dq0
        eq_rows = eq_rhs = None
        used = active.copy()  # the inequalities in eq_rows
        passes, releases = self.settings.active_set_passes, 0
        released = np.zeros(q.size, dtype=bool)
        released_rows = np.zeros(point.ineq.size, dtype=bool)
        guard = None
        models: list[NDArray | None] = []
        ran_out = True
        while passes > 0:
            passes -= 1
            used = active.copy()
            eq_rows = np.vstack([point.eq_jac, point.ineq_jac[active]]) if point.eq.size or active.any() else None
            # an inequality held on its boundary: a violated one is brought back to it; one still
            # (barely) clear of it is held where it is: driving a row at +1e-10 m to exactly zero
            # through a nearly singular row Jacobian (two contact points of one foot) turns each
            # step into a tiny correction of that value
            held = point.ineq[active]
            eq_rhs = (np.concatenate([-point.eq, -np.where(held > HOLD_M, held, np.minimum(held, 0.0))])
                      if eq_rows is not None else None)
            space = row_space(free, dq0, self.settings.rank_tol, eq_rows, eq_rhs)
            dq = hierarchical_step(levels, free, dq0, lam, self.settings.rank_tol, rows=space, guard=guard,
                                   models=models, newton_keep=self._newton_keep)
            q_new = q + dq
            # (a released variable is kept within its bounds by the levels themselves: guard)
            below = free & (q_new < self._lb)
            above = free & (q_new > self._ub)
            if releases:
                below &= ~released
                above &= ~released
            crossing = (point.ineq + point.ineq_jac @ dq < -self.settings.feasibility_tol) & ~active
            if crossing.any():
                # to second order along the step: a row whose linearisation crosses but whose
                # quadratic model stays clear (a contact point moving through the bottom of its
                # arc, tangent to the boundary) does not block; pinning it on its linearisation
                # would halve the step at every iteration
                crossing &= self._lowest_along(point, dq) < -self.settings.feasibility_tol
            # only constraints at their boundary (or violated) are held on it; one still clear
            # of it blocks the step instead (below): pinning every crossing row to its boundary
            # at once could force a step that is worse than not moving (the first one reached
            # joins the working set, then the next one the new step reaches, ...)
            crossing &= point.ineq <= BOUNDARY_M
            out = below | above
            bound_hit = bool(out.any())
            at_bound = ((below & (q <= self._lb)) | (above & (q >= self._ub))) if bound_hit else None
            if (at_bound is not None and at_bound.any()) or crossing.any():
                # what the step crosses where it starts (variables on their bounds, rows on
                # their boundaries) is held at once
                if at_bound is not None:
                    free = free & ~at_bound
                active |= crossing
                continue
            # then the first bound or row that the step reaches from inside joins the working
            # set, and the step is computed again (a primal active-set iteration of the step's
            # QP: the step from there on is at least as good for every level as stopping there);
            # holding every bound the step crosses at once, as a projection would, can hold one
            # that the levels pull back inside once another is held
            alpha = self._bound_ratios(q, dq, below, above) if bound_hit else None
            ratios = None
            if self.settings.blocking_joins and point.ineq.size:
                # a row still clear of its boundary joins on this linearisation, instead of
                # the step stopping there and costing an evaluation
                lin = point.ineq_jac @ dq
                blocking = ~active & (point.ineq > BOUNDARY_M) & (point.ineq + lin < 0.0)
                if blocking.any():
                    blocking &= self._lowest_along(point, dq) < 0.0
                if blocking.any():
                    ratios = np.where(blocking, point.ineq / np.maximum(-lin, 1e-300), np.inf)
            if alpha is not None and (ratios is None or float(np.min(alpha)) <= float(np.min(ratios))):
                free = self._hold_first(alpha, below, q, free, dq0)
                continue
            if ratios is not None:
                active[int(np.argmin(ratios))] = True
                continue
            # the rows this step's passes joined are checked here; those it started with (the
            # last step's, with positive multipliers) are checked by the multipliers below
            joined = active & ~start & ~released_rows
            if releases < MAX_RELEASES and ((free | self._fixed).sum() < q.size or joined.any()):
                release, release_rows = self._wrong_multipliers(
                    point, levels, models, free, dq, eq_rows, released,
                    np.flatnonzero(active) if active.any() else None, released_rows | start)
                if release.any() or release_rows.any():
                    # a bound or row held that the levels would move off: the step is taken
                    # again without it (see ``_wrong_multipliers``)
                    free, released = free | release, released | release
                    dq0[release] = 0.0
                    guard = self._guard(q, released)
                    active &= ~release_rows
                    released_rows |= release_rows
                    releases += 1
                    passes += 1
                    continue
            ran_out = False
            break
        if ran_out:
            # the passes ran out after moving variables onto their bounds: the steps below take
            # them there (on the last pass's rows)
            space = row_space(free, dq0, self.settings.rank_tol, eq_rows, eq_rhs)
        if eq_rows is not None and self._constraints_fn is not None and levels and levels[0].residual.size:
            # Newton on a curved constraint needs the constraint's curvature: the Hessian of the
            # top level's Lagrangian adds -sum mu_i hess(c_i), with the multipliers mu of the
            # level-0 rows at this step (the top level's model gradient = rows' mu)
            top = levels[0]
            grad = top.model_gradient(dq)
            if top.curvature is not None:
                grad = grad + top.curvature @ dq
            if top.coupling is not None:  # (the lagged rows' curvature, where the step began with it)
                grad = grad + top.coupling @ dq
            mu = np.linalg.lstsq(eq_rows[:, free].T, grad[free], rcond=None)[0]
            weights = np.zeros(point.eq.size + point.ineq.size)
            weights[: point.eq.size] = mu[: point.eq.size]
            weights[point.eq.size + np.flatnonzero(used)] = mu[point.eq.size:]
            row_mu = weights[point.eq.size:]
            if start.any():
                wrong = start & (row_mu < -WARM_MU * float(np.max(np.abs(row_mu))))
                if wrong.any():
                    self._wrong_start = wrong
                    return None
            self._row_mu = row_mu.copy()
            # (a row that joined has no multiplier in the lagged curvature: the step is computed
            # again with the multipliers at this step, as without the lagged ones)
            if not (lagged and np.array_equal(used, start) and not released_rows.any()):
                c_curv = self._weighted_row_hessians(q, point.p, weights)
                lagrangian = replace(top, coupling=-c_curv)
                levels = [lagrangian, *levels[1:]]
                dq = hierarchical_step(levels, free, dq0, lam, self.settings.rank_tol, rows=space, guard=guard,
                                       newton_keep=self._newton_keep)
        else:
            self._row_mu = None
        if self._coupling_on and len(levels) > 1:
            coupled = self._coupled_levels(point, levels, free, dq)
            if coupled is not None:
                dq = hierarchical_step(coupled, free, dq0, lam, self.settings.rank_tol, rows=space, guard=guard, newton_keep=self._newton_keep)
        held = point.ineq[used]
        self._held = (used, np.where((held >= 0.0) & (held <= HOLD_M), held, 0.0))
        self._bounds_held = ~free & ~self._fixed
        if point.ineq.size:
            # ratio test: stop where the first constraint still clear of its boundary is reached
            lin = point.ineq_jac @ dq
            blocking = ~used & (point.ineq > BOUNDARY_M) & (point.ineq + lin < 0.0)
            if blocking.any():
                blocking &= self._lowest_along(point, dq) < 0.0
            if blocking.any():
                dq = dq * float(np.min(point.ineq[blocking] / -lin[blocking]))
        return dq

    def _warm_bounds(self, q: NDArray) -> NDArray[np.bool_]:
        """The variables the last step held on their bounds that are still there: they start the
        step held (a first pass with them free would find that its step takes them out: one more
        pass on nearly every step of a posture that keeps joints on their limits); one that the
        levels would move off is released by its multiplier's sign, as a variable held by a pass
        is. None held where the warm working set is off."""
        if not (self.settings.warm_working_set and self._bounds_held.size == q.size):
            return np.zeros(q.size, dtype=bool)
        return self._bounds_held & ((q <= self._lb) | (q >= self._ub))

    def _bound_ratios(self, q: NDArray, dq: NDArray, below: NDArray[np.bool_], above: NDArray[np.bool_]) -> NDArray:
        """Per variable, the fraction of the step ``dq`` from ``q`` at which it reaches the bound
        it crosses (``below`` the lower, ``above`` the upper; inf for the others)."""
        alpha = np.full(q.size, np.inf)
        alpha[below] = (self._lb[below] - q[below]) / dq[below]
        alpha[above] = (self._ub[above] - q[above]) / dq[above]
        return alpha

    def _hold_first(
        self, alpha: NDArray, below: NDArray[np.bool_], q: NDArray, free: NDArray[np.bool_], dq0: NDArray
    ) -> NDArray[np.bool_]:
        """The variable the step reaches its bound first (smallest ``alpha``) held there: its
        move onto the bound written into ``dq0``; returns the free variables without it."""
        j = int(np.argmin(alpha))
        dq0[j] = (self._lb[j] if below[j] else self._ub[j]) - q[j]
        free = free.copy()
        free[j] = False
        return free

    def _guard(self, q: NDArray, released: NDArray[np.bool_]) -> tuple[NDArray[np.intp], NDArray, NDArray]:
        """The released variables and the steps their bounds allow, for
        :func:`hierarchical_step`'s ``guard``: a level below the one that released a variable may
        push it back against its bound; there it is held for that level and the ones below only."""
        idx = np.flatnonzero(released)
        return idx, self._lb[idx] - q[idx], self._ub[idx] - q[idx]

    def _wrong_multipliers(
        self,
        point: Point,
        levels: list[LinearisedLevel],
        models: list[NDArray | None],
        free: NDArray[np.bool_],
        dq: NDArray,
        eq_rows: NDArray | None,
        released: NDArray[np.bool_],
        rows: NDArray[np.intp] | None,
        released_rows: NDArray[np.bool_] | None = None,
    ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """The variables held on a bound and the level-0 inequalities held on their boundary
        by the step ``dq`` that the levels would move off: their multipliers have the wrong sign.

        The passes of the active-set loop hold what a step crosses where it starts all at once,
        and the first bound or row it reaches from inside; a variable held together with another
        may be pulled back inside once that other one is held (the multiplier of its bound has
        the wrong sign): holding it would stop the frame at a point that is no minimum (the
        chair squat's trunk held on a spinal limit, level 1 10 % above the optimum IPOPT finds).
        Releasing it is the primal active-set method's step (Nocedal & Wright, Numerical
        Optimization, 2nd ed., section 16.5): the step without it moves it inside.

        Per level, highest first, with the gradient ``G_k`` at the step of the model the level's
        step minimised (``models``, from :func:`hierarchical_step`): the multipliers
        come from ``G_k = A' mu + sum_j<k J_j' eta_j + nu`` on the free variables (A: the
        level-0 rows; the higher levels' Jacobians fix what they decide), ``nu`` the remainder
        on the held variables; a level decides for a held variable or row where the magnitude of
        its multiplier exceeds ``RELEASE_MU`` times its largest gradient component (below, it
        leaves it to the levels below). What was released before in this step does not qualify.
        """
        q = point.q
        bound = ~free & ~self._fixed & ~released
        n_eq = point.eq.size
        candidates_rows = np.zeros(point.ineq.size, dtype=bool)
        if rows is not None:
            candidates_rows[rows] = True
            if released_rows is not None:
                candidates_rows &= ~released_rows
        release = np.zeros(q.size, dtype=bool)
        release_rows = np.zeros(point.ineq.size, dtype=bool)
        if not (bound.any() or candidates_rows.any()):
            return release, release_rows
        undecided, undecided_rows = bound.copy(), candidates_rows.copy()
        higher: list[NDArray] = []
        for level, extra in zip(levels, models):
            if not level.residual.size:
                continue
            # the gradient at the step of the model the level's step minimised (Newton's or
            # Gauss-Newton's: they differ by the curvature times the step, which can turn a
            # multiplier's sign where the step is long)
            g = level.model_gradient(dq)
            if extra is not None:
                g = g + extra @ dq
            scale = float(np.max(np.abs(g)))
            if scale <= 0.0:
                higher.append(level.jacobian)
                continue
            stacked = ([eq_rows] if eq_rows is not None else []) + higher
            if stacked:
                a = np.vstack(stacked)
                coef = np.linalg.lstsq(a[:, free].T, g[free], rcond=None)[0]
                nu = g - a.T @ coef
                row_mu = coef[n_eq: n_eq + rows.size] if rows is not None and eq_rows is not None else np.zeros(0)
            else:
                nu, row_mu = g, np.zeros(0)
            tol = RELEASE_MU * scale
            # at a lower bound the level must not fall as the variable rises (nu >= 0), at an
            # upper bound the reverse; a held row c >= 0 must have mu >= 0
            at_lower = q + dq <= self._lb
            wrong = undecided & np.where(at_lower, nu < -tol, nu > tol)
            release |= wrong
            undecided &= ~(np.abs(nu) > tol)
            if rows is not None and row_mu.size:
                mu_full = np.zeros(point.ineq.size)
                mu_full[rows] = row_mu
                release_rows |= undecided_rows & (mu_full < -tol)
                undecided_rows &= ~(np.abs(mu_full) > tol)
            if not (undecided.any() or undecided_rows.any()):
                break
            higher.append(level.jacobian)
        return release, release_rows

    def _bounded_step(self, point: Point, lam: float, levels: list[LinearisedLevel]) -> NDArray:
        """:meth:`_step` where level 0 has no rows (joint limits only): the same active set of
        bounds, without the rows' bookkeeping (the common case of marker IK, per iteration)."""
        q, lb, ub = point.q, self._lb, self._ub
        free = ~self._fixed
        start = self._warm_bounds(q)
        held_any = bool(start.any())  # whether this step holds a variable on a bound
        if held_any:
            free = free & ~start
        dq0 = np.zeros_like(q)
        dq = dq0
        passes, releases = self.settings.active_set_passes, 0
        released: NDArray[np.bool_] | None = None  # (allocated on the first release)
        guard = None
        models: list[NDArray | None] = []
        while passes > 0:
            passes -= 1
            dq = hierarchical_step(levels, free, dq0, lam, self.settings.rank_tol, guard=guard, models=models, newton_keep=self._newton_keep)
            q_new = q + dq
            out = free & ((q_new < lb) | (q_new > ub))
            if released is not None:
                out &= ~released  # kept within its bounds by the levels themselves (guard)
            if out.any():
                held_any = True
                below, above = out & (q_new < lb), out & (q_new > ub)
                # the variables on their bounds that the step takes out are held at once, then
                # the first bound reached from inside (as in ``_rows_step``)
                at_bound = (below & (q <= lb)) | (above & (q >= ub))
                if at_bound.any():
                    free = free & ~at_bound
                    continue
                free = self._hold_first(self._bound_ratios(q, dq, below, above), below, q, free, dq0)
                continue
            if held_any and releases < MAX_RELEASES:
                if released is None:
                    released = np.zeros(q.size, dtype=bool)
                release, _ = self._wrong_multipliers(point, levels, models, free, dq, None, released, None)
                if release.any():
                    # a variable held on its bound that the levels would move off: the step
                    # is taken again with it free (see ``_wrong_multipliers``)
                    free, released = free | release, released | release
                    dq0[release] = 0.0
                    guard = self._guard(q, released)
                    releases += 1
                    passes += 1
                    continue
            break
        if self._coupling_on and len(levels) > 1:
            coupled = self._coupled_levels(point, levels, free, dq)
            if coupled is not None:
                dq = hierarchical_step(coupled, free, dq0, lam, self.settings.rank_tol, guard=guard, newton_keep=self._newton_keep)
        self._held = (np.zeros(0, dtype=bool), point.ineq)
        self._bounds_held = ~free & ~self._fixed
        return dq

    def _restore_rows(self, point: Point, rows: NDArray[np.bool_], targets: NDArray, limit: float) -> Point | None:
        """``point`` moved by the least-norm step that brings the inequalities ``rows`` to
        ``targets`` and the equalities to zero (linearised there); None where that step is no
        correction (larger than ``limit``)."""
        eq_rows = np.vstack([point.eq_jac, point.ineq_jac[rows]])
        eq_rhs = np.concatenate([-point.eq, targets - point.ineq[rows]])
        free = ~self._fixed & (point.q > self._lb) & (point.q < self._ub)
        dq = hierarchical_step([], free, np.zeros_like(point.q), 0.0, self.settings.rank_tol, eq_rows, eq_rhs)
        size = float(np.max(np.abs(dq))) if dq.size else 0.0
        if size > limit:
            return None
        return self._evaluate(np.clip(point.q + dq, self._lb, self._ub), point.p)

    def _row_hessian(self, i: int, p: NDArray) -> BufferedFunction | None:
        """The Hessian (q, p) -> (n_q, n_q) of level-0 row i for parameters p, or None where the row
        is linear there. Built for the parameters of the row that are zero in p set to zero (the
        contact rows' weights and parked rows: the terms they switch off drop out of the
        expression, and with them about three quarters of the Hessian's evaluation on the contact
        scenarios; the values are the same), once per row and pattern of zeros."""
        entry = self._row_hessians[i]
        if entry is None:
            assert self._constraints_fn is not None
            q = ca.SX.sym("q", self.model.n_q)
            p_sym = ca.SX.sym("p", self._constraints_fn.size1_in(1))
            row = self._constraints_fn(q, p_sym)[i]
            uses = np.array(ca.jacobian_sparsity(row, p_sym).get_col(), dtype=np.intp)
            entry = self._row_hessians[i] = (q, p_sym, row, uses, {})
        q_sym, p_sym, row, uses, built = entry
        zeros = uses[p[uses] == 0.0]
        key = zeros.tobytes()
        f = built.get(key)
        if f is None:
            if zeros.size:
                row = ca.substitute(row, ca.vertcat(*[p_sym[int(k)] for k in zeros]), ca.DM.zeros(zeros.size))
            h_i = ca.hessian(row, q_sym)[0]
            if len(built) >= ROW_HESSIAN_PATTERNS:  # (a long session of changing contacts)
                del built[next(iter(built))]
            f = built[key] = (
                BufferedFunction(ca.Function(f"casmocap_gn_row_hessian_{i}", [q_sym, p_sym], [ca.densify(h_i)]))
                if h_i.nnz() else False)
        return f if isinstance(f, BufferedFunction) else None

    def _row_hessian_at(self, i: int, q: NDArray, p: NDArray) -> NDArray | None:
        """Level-0 row i's Hessian at (q, p), or None where the row is linear. The last few values
        of each row are kept: a step asks for the same rows at the same points several
        times (the active-set passes, the constraints' curvature, the ratio test, the
        corrections; 8 calls per distinct point on the floor-mesh walk)."""
        key = q.tobytes() + p.tobytes()
        kept = self._row_hessian_values.setdefault(i, [])
        for k, value in kept:
            if k == key:
                return value
        f = self._row_hessian(i, p)
        if f is None:
            return None
        value = f(q, p)[0]
        kept.insert(0, (key, value))
        del kept[4:]  # the points of one step: the current one, the trial point, corrections
        return value

    def _weighted_row_hessians(self, q: NDArray, p: NDArray, weights: NDArray) -> NDArray:
        """``sum_i w_i hess(g_i)`` over the level-0 rows with a non-zero weight."""
        out = np.zeros((self.model.n_q, self.model.n_q))
        for i in np.flatnonzero(weights):
            h_i = self._row_hessian_at(int(i), q, p)
            if h_i is not None:
                out += weights[i] * h_i
        return out

    def _lowest_along(self, point: Point, dq: NDArray) -> NDArray:
        """Per level-0 inequality, the smallest value over the step ``t dq``, t in [0, 1], of its
        quadratic model ``c + t J dq + t^2 dq' H dq / 2`` (linear where no curvature function)."""
        c, g = point.ineq, point.ineq_jac @ dq
        h = np.zeros_like(c)
        first = point.eq.size
        for i in np.flatnonzero(c + g < 0):  # only where the linearisation crosses
            h_i = self._row_hessian_at(first + int(i), point.q, point.p)
            if h_i is not None:
                h[i] = dq @ h_i @ dq
        end = c + g + 0.5 * h
        t = np.where(h > 0, -g / np.where(h > 0, h, 1.0), 2.0)
        inner = np.where((t > 0) & (t < 1), c + 0.5 * g * t, np.inf)  # c - g^2 / (2 h)
        return np.minimum(np.minimum(c, end), inner)

    def _coupled_levels(
        self, point: Point, levels: list[LinearisedLevel], free: NDArray[np.bool_], dq: NDArray
    ) -> list[LinearisedLevel] | None:
        """Levels whose Hessians include the curvature of the higher levels they must keep.

        A lower level moves in the null space of a higher level's Jacobian; where the higher
        level fits exactly (r_j = 0), that null space is the tangent of the curved set r_j(q) = 0,
        and the lower level's Newton step on it needs the Lagrangian term -sum_i mu_i hess(r_ji),
        with the multipliers mu of the higher levels' rows at the step (the same construction as
        for level-0 constraints). Without it the levels converge only linearly, each correcting
        what the other's second order spoiled (seen on effector hierarchies).
        """
        if self._curv_fn is None:
            return None
        floor = self.settings.curvature_floor
        # a higher level whose null space is structural (the variables it does not depend on)
        # has no curvature along it: only the others couple
        exact = [j for j in range(len(levels) - 1) if j in self._curved
                 and levels[j].residual.size and levels[j].residual @ levels[j].residual <= floor
                 and not structural_null_space(levels[j], free, self.settings.rank_tol)]
        if not exact:
            return None
        sizes = [point.levels[k].residual.size for k in self._curved]
        offsets = dict(zip(self._curved, np.cumsum([0, *sizes[:-1]])))
        out = list(levels)
        for k in range(exact[0] + 1, len(levels)):
            higher = [j for j in exact if j < k]
            level = levels[k]
            if not higher or not level.residual.size:
                continue
            grad = level.model_gradient(dq)
            if level.curvature is not None:
                grad = grad + level.curvature @ dq
            rows = np.vstack([levels[j].jacobian for j in higher])
            mu = np.linalg.lstsq(rows[:, free].T, grad[free], rcond=None)[0]
            u = np.zeros(sum(sizes))
            start = 0
            for j in higher:
                n = levels[j].residual.size
                u[offsets[j]: offsets[j] + n] = mu[start: start + n]
                start += n
            values = dict(zip(self._curved, self._curv_fn(point.q, point.p, u)))
            term = np.sum([values[j] for j in higher], axis=0)
            coupling = -term if level.coupling is None else level.coupling - term
            out[k] = replace(level, coupling=coupling)
        return out

    # -- solve ------------------------------------------------------------------------------------
    def solve(
        self, frame: FrameData, q_initial: NDArray[np.float64], *, budget_ms: float | None = None
    ) -> IKResult:
        """Solve one frame from ``q_initial`` (n_q,).

        Args:
            budget_ms: stop iterating once this much time has passed [ms]: the best posture so
                far is returned, unsuccessful and flagged ``time_budget``, without the IPOPT
                fallback (for interactive use; see :class:`casmocap.tracker.Tracker`).
        """
        with single_threaded():
            return self._solve(frame, q_initial, budget_ms)

    def _solve(self, frame: FrameData, q_initial: NDArray[np.float64], budget_ms: float | None) -> IKResult:
        t0 = time.perf_counter()
        self._newton_keep = 0.5
        deadline = np.inf if budget_ms is None else t0 + budget_ms * 1e-3
        st = self.settings
        p_tasks = self._task_parameters(frame)
        p = np.concatenate([p_tasks, constraint_parameters(self.hierarchy, frame, q_initial)])
        point = self._evaluate(np.clip(np.asarray(q_initial, dtype=float), self._lb, self._ub), p)
        merit = point.merit()
        best = merit.copy()
        # changes below these count as none in the judge (level 0: 1 % of the feasibility
        # tolerance, squared; the levels: a few round-offs)
        floor = np.full(merit.size, 1e-16)
        floor[0] = (0.01 * st.feasibility_tol) ** 2
        levels = self.hierarchy.levels
        lam = st.damping
        converged = False
        iterations = 0
        # the curvature is used where it matters (switched on when Gauss-Newton converges slowly,
        # off again when it is small against J'J, as at an exact fit); it changes slowly with the
        # posture, so it is kept (also across frames) and evaluated afresh where the posture moved
        # by more than curvature_refresh since, or where the steps stop shrinking fast (a lagged
        # curvature shows as linear convergence)
        cached = self._last_curvature if st.reuse_curvature else None
        previous_step = np.inf
        # sizes of the last two steps taken one after the other (inf: none, or one cut short)
        taken = [np.inf, np.inf]
        floor_steps = 0
        out_of_time = False
        while iterations < st.max_iter:
            if time.perf_counter() > deadline:
                out_of_time = True
                break
            iterations += 1
            if self._curvature_on and (
                cached is None or np.max(np.abs(point.q - cached[0])) > st.curvature_refresh
            ):
                cached = self._fresh_curvature(point, p)
            if self._curvature_on:
                self._attach(point, cached)
            dq = self._step(point, lam)
            biggest = float(np.max(np.abs(dq))) if dq.size else 0.0
            slow = biggest > st.step_tol and biggest > 0.03 * previous_step
            if slow and self._curv_fn is not None and (
                not self._curvature_on or cached is None or not np.array_equal(cached[0], point.q)
                or (not self._coupling_on and self.n_levels > 1)
            ):
                self._curvature_on = True
                self._coupling_on = self.n_levels > 1
                cached = self._fresh_curvature(point, p)
                self._attach(point, cached)
                dq = self._step(point, lam)
                biggest = float(np.max(np.abs(dq))) if dq.size else 0.0
            if (self._newton_keep < 1.0 and self._curvature_on and 0.0 < taken[0] < np.inf and taken[1] < np.inf
                    and taken[1] > LINEAR_RATIO * taken[0] and biggest > LINEAR_RATIO * taken[1]):
                # three accepted steps in a row shrinking by less than LINEAR_RATIO with the
                # curvature on: linear convergence, the Gauss-Newton step of a level whose
                # Newton model was not half as convex as Gauss-Newton's (large residuals): from
                # here on a positive definite Newton model is enough
                self._newton_keep = 1.0
            previous_step = biggest
            feasible = point.max_violation() <= st.feasibility_tol
            if biggest <= st.step_tol and feasible:
                # the last step is below the tolerance: taken without evaluating its point (the
                # objectives reported are those of the point before it, equal to ~1e-16)
                point.q = np.clip(point.q + dq, self._lb, self._ub)
                converged = True
                break
            # (whether the step can have been shortened is asked only where one ratio is all there is)
            single = taken[0] == np.inf and self._step_unshortened(point.q, dq)
            if feasible and _within_tolerance(biggest, taken, st.step_tol, single):
                # the step is still above the objectives' round-off: its point is evaluated, so
                # that the objectives reported are those of the posture returned
                point = self._evaluate(np.clip(point.q + dq, self._lb, self._ub), p)
                converged = True
                break
            if biggest < st.stationary_step and feasible:
                # below what the objectives resolve (their round-off hides a decrease of order
                # curvature * dq^2), the quadratic model is exact to O(dq^3): take the step
                floor_steps += 1
                taken = [taken[1], biggest]
                point = self._evaluate(np.clip(point.q + dq, self._lb, self._ub), p)
                merit = point.merit()
                best = np.minimum(best, merit)
                if floor_steps >= 3:
                    converged = True
                    break
                continue
            for _ in range(st.damped_retries):
                if biggest <= st.max_step:
                    break
                # a step beyond the quadratic model's reach is damped, not only cut: cutting keeps
                # its direction, that of a direction the level's objective barely curves along
                # (a nearly straight knee), in which the cut step is no descent either. Where the
                # damping does not shrink it (a large move the bounds or the levels ask for), the
                # step stays as it was
                lam_damped = min(max(lam, 1e-9) * biggest / st.max_step, 1e6)
                dq_damped = self._step(point, lam_damped)
                size = float(np.max(np.abs(dq_damped))) if dq_damped.size else 0.0
                if size > 0.5 * biggest:
                    break
                dq, biggest, lam = dq_damped, size, lam_damped
            cut = biggest > st.max_step
            if cut:
                dq *= st.max_step / biggest
            new = self._evaluate(np.clip(point.q + dq, self._lb, self._ub), p)
            new_merit = new.merit()
            allowed = best + np.concatenate(
                [[st.feasibility_tol**2], [lv.delta(float(v)) for lv, v in zip(levels, best[1:])]]
            )
            verdict = judge(new_merit, merit, allowed, floor)
            corrected = verdict < 0
            held_rows, held_targets = self._held
            if verdict < 0 and held_rows.any():
                # the Maratos effect: the step moved along the linearised contact, and the
                # contact's curvature lifted the held rows off their boundary (or pushed them in);
                # a step that puts them back where the step held them, constraints alone,
                # restores the objectives the lift cost (second-order correction: Nocedal &
                # Wright, Numerical Optimization, 2nd ed., section 15.6)
                corr = self._restore_rows(new, held_rows, held_targets, biggest)
                if corr is not None and judge(corr.merit(), merit, allowed, floor) > 0:
                    new, new_merit, verdict = corr, corr.merit(), 1
            if verdict < 0:
                # second-order correction: a lower level's step, taken in the null space of the
                # linearised higher levels, raises them at second order; a step on the levels it
                # spoiled (constraints first) restores them before the step is judged again
                corr = new
                for _ in range(st.corrections):
                    spoiled = np.flatnonzero(corr.merit() > allowed)
                    if not spoiled.size or spoiled[0] >= self.n_levels:
                        break
                    # merit index j is level j (0: constraints); the first level spoiled is the one
                    # that rejects the step (a lower one only matters where it stays spoiled once
                    # the higher ones are restored, the next round): the correction restores it
                    # under the levels above it, and leaves the lower ones alone (including them
                    # would undo the step: the lowest level, "hold the posture", always rises)
                    top = int(spoiled[0])
                    dq_corr = self._step(corr, lam, corr.levels[:top])
                    size = float(np.max(np.abs(dq_corr))) if dq_corr.size else 0.0
                    if size > biggest:  # a correction is second order: larger than the step, it is no correction
                        break
                    corr = self._evaluate(np.clip(corr.q + dq_corr, self._lb, self._ub), p)
                    if judge(corr.merit(), merit, allowed, floor) > 0:
                        new, new_merit, verdict = corr, corr.merit(), 1
                        break
            if verdict >= 0:
                best = np.minimum(best, new_merit)
                # a step cut short is not the step measured: no ratio across it
                if cut:
                    taken = [np.inf, np.inf]
                elif corrected:
                    # a corrected step moved the posture by the step and its (second-order)
                    # correction: what it moved by is the step measured
                    taken = [taken[1], float(np.max(np.abs(new.q - point.q)))]
                else:
                    taken = [taken[1], biggest]
                point, merit = new, new_merit
                lam = max(lam / 10.0, st.damping)
            else:
                taken = [np.inf, np.inf]
                lam = min(lam * 100.0, 1e6)
                if lam >= 1e6:
                    break
        q = point.q
        self._last_curvature = cached if converged else None
        if not converged and st.fallback and not out_of_time:
            result = self._ipopt_solver().solve(frame, q)
            wall = (time.perf_counter() - t0) * 1e3
            return replace(
                result, iterations=result.iterations + iterations, wall_ms=wall,
                flags=tuple(dict.fromkeys(["fallback", *result.flags])),
            )
        status = "GN_Converged" if converged else ("GN_Time_Budget" if out_of_time else "GN_Maximum_Iterations")
        levels_stats = tuple(LevelStats(float(fk), status, converged, iterations) for fk in point.objectives)
        flags: list[str] = []
        if out_of_time:
            flags.append("time_budget")
        elif not converged:
            flags.append("failed")
        flags.extend(self._reach.flags(q, p_tasks))
        if self.active_limits(q):
            flags.append("limit_active")
        wall = (time.perf_counter() - t0) * 1e3
        return IKResult(q, converged, status, iterations, wall, levels_stats, tuple(dict.fromkeys(flags)))

    def objectives(self, q: NDArray[np.float64], frame: FrameData) -> NDArray[np.float64]:
        """F_1..F_K at posture q for this frame."""
        q = np.asarray(q, dtype=float)
        p = np.concatenate([self._task_parameters(frame), constraint_parameters(self.hierarchy, frame, q)])
        return self._evaluate(q, p).objectives
