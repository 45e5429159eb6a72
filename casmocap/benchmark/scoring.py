"""The uniform scoring of the postures an entrant returns, from the model's forward kinematics.

The harness scores the postures q of every method with the same code; it never reads a solver's
own residual:

- tracking error: distance of every model marker / effector point a task tracks to its target
  [mm] (RMS and max over the visible ones);
- joint error: rotational coordinates against the ground truth [deg], differences wrapped;
- priority violation: how far the top level's objective F_1(q) rises above the best known top-level
  optimum, found by casmocap's IPOPT on the top level alone (hierarchies of 2 levels or more);
- joint-limit violation: the largest excursion of q beyond its bounds [rad, or m for
  translations]; full-turn ranges are no limit;
- time per frame [ms] and iterations, as the entrant measured them.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from casmocap.benchmark.runner import run_casmocap
from casmocap.benchmark.types import ProblemData
from casmocap.hierarchy import symbolic_levels, task_parameters
from casmocap.ik.lexicographic import IpoptSettings
from casmocap.kinematics import Kinematics
from casmocap.tasks import FrameData, PointTask, objective_of


@dataclass(frozen=True)
class FrameMetrics:
    """Per-frame scores of one entrant on one problem (all (n_frames,))."""

    error_rms_mm: NDArray[np.float64]
    error_max_mm: NDArray[np.float64]
    joint_rms_deg: NDArray[np.float64]
    level_objectives: NDArray[np.float64]  # (n_frames, n_levels), from FK of q
    priority_excess: NDArray[np.float64]
    limit_violation: NDArray[np.float64]
    #: with an environment: max(0, -smallest clearance) [mm], and on the frames in contact the
    #: largest marker/target distance [mm] (NaN elsewhere); NaN without one
    penetration_mm: NDArray[np.float64] | None = None
    discrepancy_mm: NDArray[np.float64] | None = None


class Scorer:
    """The uniform scoring of one problem: tracked points, objectives and bounds, from FK."""

    def __init__(self, problem: ProblemData):
        self.problem = problem
        model = problem.model
        self.kin = Kinematics(model)
        sym = symbolic_levels(self.kin, problem.hierarchy)
        self._objectives = ca.Function(
            "objectives", [sym.q, sym.p], [ca.vertcat(*[objective_of(t) for t in sym.terms])]
        )
        tasks = problem.hierarchy.tasks
        self.markers = problem.hierarchy.marker_names()
        self._marker_idx = [model.marker_names.index(m) for m in self.markers]
        self._points = [(t, self.kin.point_function(t.body, t.point_in_body))
                        for t in tasks if isinstance(t, PointTask)]  # fmt: skip
        self._targets = np.array([self._frame_targets(f) for f in problem.frames]).reshape(
            problem.n_frames, -1, 3
        )
        self._params = [task_parameters(model, problem.hierarchy, f) for f in problem.frames]
        self.lb, self.ub = model.q_bounds()
        for i, name in enumerate(model.q_names):
            c = model.coordinate(name)
            if c.is_rotational and not c.locked and c.range[1] - c.range[0] >= 2 * np.pi - 1e-6:
                self.lb[i], self.ub[i] = -np.inf, np.inf
        self._rotational = np.array([model.coordinate(n).is_rotational for n in model.q_names])
        self.top_optimum: NDArray[np.float64] | None = None
        self.contacts = None
        if problem.environment is not None:
            from casmocap.collision.constraints import Contacts

            self.contacts = Contacts(model, problem.environment, self.kin)

    def _frame_targets(self, frame: FrameData) -> list:
        out = [frame.marker(m) for m in self.markers]
        for task, _ in self._points:
            target = frame.targets.get(task.name, task.target)
            out.append(np.full(3, np.nan) if target is None else np.asarray(target, float))
        return out

    def points(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """(n_frames, n_tracked, 3) [m] model markers then effector points, at postures q."""
        markers = (
            self.kin.markers(q)[:, self._marker_idx] if self.markers else np.zeros((len(q), 0, 3))
        )
        pts = [np.asarray(f.map(len(q))(q.T)).T[:, None, :] for _, f in self._points]
        return np.concatenate([markers, *pts], axis=1)

    def objectives(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """(n_frames, n_levels) F_k(q) of the problem's hierarchy, without regularisation."""
        return np.array(
            [np.asarray(self._objectives(qi, p)).reshape(-1) for qi, p in zip(q, self._params)]
        )

    def set_reference(self, settings: IpoptSettings | None = None) -> None:
        """The best top-level optimum per frame: casmocap's IPOPT on level 1 alone (and level 0)."""
        h = self.problem.hierarchy
        if len(h.levels) < 2:
            return
        top = replace(h, levels=h.levels[:1])
        ref = run_casmocap(self.problem, top, settings)
        self.top_optimum = self.objectives(ref.q)[:, 0]

    def score(self, q: NDArray[np.float64]) -> FrameMetrics:
        d = np.linalg.norm(self.points(q) - self._targets, axis=2)  # NaN where not visible
        seen = np.isfinite(d)
        count = np.maximum(seen.sum(axis=1), 1)
        rms = np.where(seen.any(axis=1), np.sqrt(np.nansum(d**2, axis=1) / count), np.nan) * 1e3
        mx = np.where(seen.any(axis=1), np.nanmax(np.where(seen, d, -np.inf), axis=1), np.nan) * 1e3
        truth = self.problem.q_truth
        if truth is None or not self._rotational.any():
            joint = np.full(len(q), np.nan)
        else:
            diff = (q - truth)[:, self._rotational]
            diff = (diff + np.pi) % (2 * np.pi) - np.pi
            joint = np.degrees(np.sqrt(np.mean(diff**2, axis=1)))
        f = self.objectives(q)
        excess = (np.full(len(q), np.nan) if self.top_optimum is None
                  else np.maximum(f[:, 0] - self.top_optimum, 0.0))  # fmt: skip
        over = np.maximum(np.nan_to_num(self.lb - q, nan=0.0, neginf=0.0),
                          np.nan_to_num(q - self.ub, nan=0.0, neginf=0.0))  # fmt: skip
        penetration = discrepancy = np.full(len(q), np.nan)
        if self.contacts is not None:
            from casmocap.collision.constraints import CONTACT_M

            clear = np.array([self.contacts.clearances(qi).min() for qi in q])
            penetration = np.maximum(0.0, self.contacts.margin - clear) * 1e3
            discrepancy = np.where(clear <= self.contacts.margin + CONTACT_M, mx, np.nan)
        return FrameMetrics(rms, mx, joint, f, excess, np.maximum(over.max(axis=1), 0.0), penetration, discrepancy)
