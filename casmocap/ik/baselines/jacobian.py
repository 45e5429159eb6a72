"""Jacobian IK: pseudo-inverse and damped least squares with clamped steps and strict priorities.

Each iteration linearises every level's weighted residual and takes the step

    dq_1 = J_1^+ e_1,        P_1 = I - J_1^# J_1
    dq_k = dq_{k-1} + (J_k P_{k-1})^+ (e_k - J_k dq_{k-1}),   P_k = P_{k-1} - (J_k P_{k-1})^# (J_k P_{k-1})

so level k acts only in the null space of the levels above it (Baerlocher & Boulic 2004, "An
inverse kinematics architecture enforcing an arbitrary number of strict priority levels", The
Visual Computer 20:402; Siciliano & Slotine 1991). ``^+`` is the pseudo-inverse or the damped
least-squares inverse ``J' (J J' + lambda^2 I)^-1`` (Wampler 1986; Nakamura & Hanafusa 1986), ``^#``
the exact pseudo-inverse (the projector must be exact for the priorities to be strict). The task
error ``e_k = -r_k`` is clamped to a maximum norm per iteration, so the linearisation is never asked
for a step it cannot make, and iterations stop when every error is below epsilon or the step
vanishes (Buss 2004, "Introduction to inverse kinematics with Jacobian transpose, pseudoinverse and
damped least squares methods", sec. 5-6; Buss & Kim 2005 for the clamping).

Joint limits by clamping and re-projection (Baerlocher & Boulic 2004, sec. 4): a coordinate whose
step would cross its limit is set at the limit, its column leaves the Jacobians (its motion moves
to the task errors as a known displacement) and the step is recomputed, until no coordinate crosses.
A rotational coordinate whose range spans a full turn and that only drives rotation axes one to
one (a hinge with the default range (-pi, pi]) is periodic: its posture at ``q + 2 pi`` is the same,
so a step across its bound wraps around instead of stopping there.

Success means that the result meets the method's own tolerance: every level that holds a target
(anything but posture and coordinate references, whose error is by design the price of the
levels above) has its weighted error norm at or below ``epsilon`` at the returned posture. An
iteration that stops on a vanishing step with a target level above ``epsilon`` (an unreachable
target, a local minimum against a joint limit, a singularity) is reported as ``Unreachable``,
flagged ``unreachable:<level>``, and is not a success; one that reaches the iteration cap is
``Maximum_Iterations_Exceeded``, flagged ``not_converged``.

Residuals and Jacobians of all levels come from one compiled CasADi Function per iteration,
evaluated through ``Function.buffer()`` into preallocated NumPy arrays.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from casmocap.errors import UnsupportedProblem
from casmocap.hierarchy import Hierarchy, Level, symbolic_levels, task_parameters
from casmocap.ik.base import IKResult, LevelStats
from casmocap.ik.baselines._chains import periodic_coordinates, wrap_periodic
from casmocap.kinematics import Kinematics
from casmocap.model.model import Model
from casmocap.tasks import CoordinateTask, FrameData, PostureTask, Task

#: Tasks that attract toward a reference posture: their level's error is not held to ``epsilon``.
REFERENCE_TASKS = (PostureTask, CoordinateTask)


class JacobianMethod(Enum):
    """How a level's linear system is inverted."""

    PSEUDO_INVERSE = "pseudo_inverse"
    DAMPED_LEAST_SQUARES = "damped_least_squares"


@dataclass(frozen=True)
class JacobianSettings:
    """Settings of :class:`JacobianSolver`.

    Attributes:
        method: pseudo-inverse or damped least squares.
        damping: lambda of damped least squares [residual units, m for markers].
        max_error: clamp on each level's task-space error norm per iteration [residual units].
        epsilon: success needs every target level's weighted error norm at or below this
            [residual units]; the iteration stops when every level's is ...
        step_tol: ... or when the largest step component is below this [rad or m].
        max_iter: iteration cap.
        rank_tol: singular values below ``rank_tol`` times the largest count as zero.
        joint_limits: clamp at the model's coordinate ranges.
    """

    method: JacobianMethod = JacobianMethod.DAMPED_LEAST_SQUARES
    damping: float = 1e-3
    max_error: float = 0.1
    epsilon: float = 1e-9
    step_tol: float = 1e-10
    max_iter: int = 500
    rank_tol: float = 1e-9
    joint_limits: bool = True


class JacobianSolver:
    """Prioritised Jacobian IK on a Model (see the module docstring).

    Args:
        model: the model.
        hierarchy: a :class:`Hierarchy` (levels in priority order) or tasks for one level.
        settings: method, damping, clamping and stopping rules.

    Raises:
        UnsupportedProblem: level-0 inequalities or model point constraints (this method has no
            constraint handling besides joint limits).
    """

    def __init__(self, model: Model, hierarchy: Hierarchy | Sequence[Task],
                 settings: JacobianSettings | None = None, kinematics: Kinematics | None = None):  # fmt: skip
        if not isinstance(hierarchy, Hierarchy):
            hierarchy = Hierarchy((Level(tuple(hierarchy), "tasks"),))
        hierarchy.validate(model)
        cons = hierarchy.constraints
        if cons.inequalities:
            names = [c.name for c in cons.inequalities]
            raise UnsupportedProblem(
                f"Jacobian IK cannot express the level-0 inequalities {names}: use the "
                "lexicographic solver"
            )
        if cons.point_constraints and model.point_constraints:
            raise UnsupportedProblem(
                f"Jacobian IK cannot enforce the point constraints of model '{model.name}' "
                f"({[c.name for c in model.point_constraints]}): use the lexicographic solver or "
                "set HardConstraints(point_constraints=False)"
            )
        self.model = model
        self.hierarchy = hierarchy
        self.settings = settings or JacobianSettings()
        self.kin = kinematics or Kinematics(model)
        self.name = f"jacobian-{self.settings.method.value}"
        sym = symbolic_levels(self.kin, hierarchy)
        outputs = []
        for level_terms in sym.terms:
            kept = [t for t in level_terms if t.residual.numel()]
            r = ca.vertcat(*[t.residual for t in kept]) if kept else ca.SX(0, 1)
            w = ca.vertcat(*[t.weights for t in kept]) if kept else ca.SX(0, 1)
            weighted = ca.sqrt(w) * r
            outputs += [ca.densify(weighted), ca.densify(ca.jacobian(weighted, sym.q))]
        function = ca.Function("casmocap_jacobian_levels", [sym.q, sym.p], outputs)
        self.n_levels = len(sym.terms)
        self._buffer, self._eval = function.buffer()
        self._q_in = np.zeros(model.n_q)
        self._p_in = np.zeros(sym.p.shape[0])
        self._buffer.set_arg(0, memoryview(self._q_in))  # type: ignore[call-arg,arg-type]
        self._buffer.set_arg(1, memoryview(self._p_in))  # type: ignore[call-arg,arg-type]
        self._outs: list[tuple[NDArray[np.float64], int, int]] = []
        for i in range(function.n_out()):
            rows, cols = function.size_out(i)
            out = np.zeros(rows * cols)
            self._buffer.set_res(i, memoryview(out))  # type: ignore[call-arg,arg-type]
            self._outs.append((out, rows, cols))
        lower, upper = model.q_bounds()
        if not self.settings.joint_limits:
            free = lower < upper
            lower[free], upper[free] = -np.inf, np.inf
        self.lower, self.upper = lower, upper
        self.periodic = periodic_coordinates(model) & np.isfinite(lower)
        self.target_levels = np.array(
            [not all(isinstance(t, REFERENCE_TASKS) for t in lv.tasks) for lv in hierarchy.levels],
            dtype=bool,
        )

    # -- numerics ---------------------------------------------------------------------------------
    def evaluate(
        self, q: NDArray[np.float64], p: NDArray[np.float64]
    ) -> tuple[list[NDArray], list[NDArray]]:
        """Weighted residuals (m_k,) and Jacobians (m_k, n_q) of every level at q."""
        self._q_in[:] = q
        self._p_in[:] = p
        self._eval()
        residuals = [self._outs[2 * k][0].copy() for k in range(self.n_levels)]
        jacobians = []
        for k in range(self.n_levels):
            out, rows, cols = self._outs[2 * k + 1]
            jacobians.append(out.reshape(cols, rows).T)  # CasADi stores column-major
        return residuals, jacobians

    def _inverse(self, a: NDArray, damped: bool) -> tuple[NDArray, NDArray]:
        """(regularised inverse (n, m), basis (n, r) of the row space of a) from one SVD."""
        u, s, vt = np.linalg.svd(a, full_matrices=False)
        top = s[0] if s.size else 0.0
        rank = s > self.settings.rank_tol * max(top, 1e-300)
        if damped:
            gain = s / (s**2 + self.settings.damping**2)
        else:
            gain = np.where(rank, 1.0 / np.where(rank, s, 1.0), 0.0)
        return (vt.T * gain) @ u.T, vt[rank].T

    def step(
        self, q: NDArray[np.float64], residuals: list[NDArray], jacobians: list[NDArray]
    ) -> NDArray[np.float64]:
        """One prioritised step dq (n_q,) at q, with error clamping and joint-limit re-projection."""
        st = self.settings
        damped = st.method is JacobianMethod.DAMPED_LEAST_SQUARES
        errors = []
        for r in residuals:
            norm = float(np.linalg.norm(r))
            errors.append(-r * (st.max_error / norm) if norm > st.max_error else -r)
        n = len(q)
        locked = self.lower >= self.upper
        clamped = locked.copy()
        fixed_step = np.zeros(n)
        for _ in range(n + 1):  # each pass clamps at least one more coordinate, or ends
            free = ~clamped
            dq = fixed_step.copy()
            projector = np.diag(free.astype(float))
            for e, jac in zip(errors, jacobians):
                if e.size == 0 or not projector.any():
                    continue
                projected = jac @ projector
                inverse, row_space = self._inverse(projected, damped)
                dq = dq + inverse @ (e - jac @ dq)
                projector = projector - row_space @ row_space.T
            target = q + dq
            crossing = free & ~self.periodic & ((target < self.lower) | (target > self.upper))
            if not crossing.any():
                return dq
            clamped |= crossing
            fixed_step[crossing] = (
                np.clip(target[crossing], self.lower[crossing], self.upper[crossing]) - q[crossing]
            )
        return fixed_step

    def apply_step(self, q: NDArray[np.float64], dq: NDArray[np.float64]) -> NDArray[np.float64]:
        """``q + dq`` (n_q,) within the ranges: periodic coordinates wrap, the others are clamped."""
        return np.clip(wrap_periodic(q + dq, self.lower, self.periodic), self.lower, self.upper)

    def objectives(self, q: NDArray[np.float64], frame: FrameData) -> NDArray[np.float64]:
        """Objective of each level (K,) at posture q for this frame."""
        residuals, _ = self.evaluate(
            np.asarray(q, dtype=float), task_parameters(self.model, self.hierarchy, frame)
        )
        return np.array([r @ r for r in residuals])

    # -- solve ------------------------------------------------------------------------------------
    def solve(self, frame: FrameData, q_initial: NDArray[np.float64]) -> IKResult:
        t0 = time.perf_counter()
        st = self.settings
        p = task_parameters(self.model, self.hierarchy, frame)
        q = np.clip(np.asarray(q_initial, dtype=float), self.lower, self.upper)
        residuals, jacobians = self.evaluate(q, p)
        stopped, iterations = False, 0
        while iterations < st.max_iter:
            if all(float(np.linalg.norm(r)) <= st.epsilon for r in residuals):
                stopped = True
                break
            dq = self.step(q, residuals, jacobians)
            iterations += 1
            q = self.apply_step(q, dq)
            residuals, jacobians = self.evaluate(q, p)
            if float(np.max(np.abs(dq), initial=0.0)) < st.step_tol:
                stopped = True
                break
        objectives = [float(r @ r) for r in residuals]
        met = [
            bool(float(np.linalg.norm(r)) <= st.epsilon) or not target
            for r, target in zip(residuals, self.target_levels)
        ]
        success = stopped and all(met)
        flags: list[str] = []
        if success:
            status = "Converged"
        elif stopped:
            status = "Unreachable"
            flags += [
                f"unreachable:{lv.name}" for lv, ok in zip(self.hierarchy.levels, met) if not ok
            ]
        else:
            status = "Maximum_Iterations_Exceeded"
            flags.append("not_converged")
        levels = tuple(
            LevelStats(
                f, status if not ok or not stopped else "Converged", stopped and ok, iterations
            )
            for f, ok in zip(objectives, met)
        )
        free = self.lower < self.upper
        if np.any(free & ((q <= self.lower + 1e-9) | (q >= self.upper - 1e-9))):
            flags.append("limit_active")
        wall = (time.perf_counter() - t0) * 1e3
        return IKResult(q, success, status, iterations, wall, levels, tuple(flags))
