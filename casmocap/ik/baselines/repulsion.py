"""Jacobian IK with repulsion effectors: the classic way to keep a body out of obstacles.

At every iteration, each proxy-obstacle pair closer than ``margin + activation`` becomes a 1-D
task at a priority above every level of the hierarchy: the proxy's closest point ``p(q)`` moves
along the obstacle's outward normal ``n`` by ``max(0, margin - clearance)``,
``n' J_p(q) dq = max(0, margin - clearance)``: a penetrating proxy is pushed out, one inside the
activation band is held where it is (it may not approach). The hierarchy's levels act in the null
space of these rows (the prioritised step of :class:`~casmocap.ik.baselines.jacobian.JacobianSolver`).
This is the approach of the repulsion / collision-avoidance tasks of task-priority IK (Maciejewski
& Klein 1985, "Obstacle avoidance for kinematically redundant manipulators in dynamically varying
environments", IJRR 4(3):109; Kanoun, Lamiraux & Wieber 2011 for the inequality view), here with
the body's capsule proxies and the scene's exact closest features.

What it does not do: the rows are linearisations (a proxy can still end a little inside where the
step is large), a held pair cannot leave through its row, and the rows compete with the joint
limits only through the clamping of the inner method.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from casmocap.collision.constraints import Contacts, Environment
from casmocap.hierarchy import Hierarchy, task_parameters
from casmocap.ik.base import IKResult, LevelStats
from casmocap.ik.baselines.jacobian import JacobianSettings, JacobianSolver
from casmocap.model.model import Model
from casmocap.tasks import FrameData


@dataclass(frozen=True)
class RepulsionSettings:
    """Settings of :class:`RepulsionSolver`.

    Attributes:
        jacobian: the inner prioritised Jacobian method.
        activation: pairs within the margin plus this become repulsion rows [m].
    """

    jacobian: JacobianSettings = field(default_factory=JacobianSettings)
    activation: float = 0.01


class RepulsionSolver:
    """Prioritised Jacobian IK with dynamically created 1-D repulsion effectors on top."""

    name = "dls-repulsion"

    def __init__(self, model: Model, hierarchy: Hierarchy, environment: Environment,
                 settings: RepulsionSettings | None = None):
        self.model = model
        self.settings = settings or RepulsionSettings()
        cons = hierarchy.constraints
        # the inner method holds no inequality: the repulsion rows stand for them
        self.hierarchy = replace(hierarchy, constraints=replace(cons, inequalities=()))
        self.inner = JacobianSolver(model, self.hierarchy, self.settings.jacobian)
        self.contacts = Contacts(model, environment, self.inner.kin)

    def _repulsion(self, q: NDArray) -> tuple[NDArray, NDArray]:
        """(residual (k,), Jacobian (k, n_q)) of the repulsion rows at q: residual = -error."""
        features = self.contacts.closest_features(q, self.settings.activation)
        if not features:
            return np.zeros(0), np.zeros((0, self.model.n_q))
        ja, jb = self.contacts.proxy_end_jacobians(q)
        rows = np.array([n @ ((1 - t) * ja[i] + t * jb[i]) for i, _, t, n in features])
        errors = np.array([max(0.0, self.contacts.margin - clear) for _, clear, _, _ in features])
        return -errors, rows

    def solve(self, frame: FrameData, q_initial: NDArray[np.float64]) -> IKResult:
        t0 = time.perf_counter()
        inner, st = self.inner, self.settings.jacobian
        p = task_parameters(self.model, self.hierarchy, frame)
        q = np.clip(np.asarray(q_initial, dtype=float), inner.lower, inner.upper)
        iterations, stopped = 0, False
        while iterations < st.max_iter:
            residuals, jacobians = inner.evaluate(q, p)
            r_rep, j_rep = self._repulsion(q)
            if all(float(np.linalg.norm(r)) <= st.epsilon for r in residuals) and not np.any(r_rep < 0):
                stopped = True
                break
            dq = inner.step(q, [r_rep, *residuals], [j_rep, *jacobians])
            iterations += 1
            q = inner.apply_step(q, dq)
            if float(np.max(np.abs(dq), initial=0.0)) < st.step_tol:
                stopped = True
                break
        residuals, _ = inner.evaluate(q, p)
        r_rep, _ = self._repulsion(q)
        met = [bool(float(np.linalg.norm(r)) <= st.epsilon) or not target
               for r, target in zip(residuals, inner.target_levels)]  # fmt: skip
        clear = bool(self.contacts.clearances(q).min() >= self.contacts.margin - 1e-4) if len(self.contacts.pair_names) else True
        success = stopped and all(met) and clear
        status = "Converged" if success else ("Unreachable" if stopped else "Maximum_Iterations_Exceeded")
        flags: tuple[str, ...] = () if clear else ("penetration",)
        levels = tuple(LevelStats(float(r @ r), status, ok and stopped, iterations) for r, ok in zip(residuals, met))
        return IKResult(q, success, status, iterations, (time.perf_counter() - t0) * 1e3, levels, flags)
