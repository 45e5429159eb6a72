"""The alternatives to hard non-penetration constraints, as entrants of problems with obstacles.

- ``god-object``: the proxy ("god-object", "rubber band") method of haptics (Zilles & Salisbury
  1995, "A constraint-based god-object method for haptic display", IROS): a target that went
  through a surface is replaced by its proxy on the surface (the nearest surface point), and the
  IK (casmocap's fast path, without obstacles) tracks the proxies. It keeps points on the
  surface, not volumes: the body's proxies around the markers can still penetrate, which the
  ``max_penetration_mm`` column shows.
- ``dls-repulsion``: prioritised Jacobian IK with 1-D repulsion effectors created at each
  iteration above the targets (:mod:`casmocap.ik.baselines.repulsion`).

Problems without an environment are not their business (they would be the plain methods).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from casmocap.benchmark import EntrantResult, ProblemData, solve_frames
from casmocap.collision.constraints import Contacts
from casmocap.motion import MarkerTrajectories
from casmocap.reconstruct import TrialReconstructor
from casmocap.tasks import frame_data_from_markers


@dataclass(frozen=True)
class GodObjectEntrant:
    name: str = "god-object"
    handles_environment = True

    def supports(self, problem: ProblemData) -> bool | str:
        if problem.environment is None:
            return "a method for obstacles: the problem has none"
        if problem.trajectories is None:
            return "the god-object proxies of this entrant are marker targets: the problem has none"
        return True

    def run(self, problem: ProblemData) -> EntrantResult:
        model = problem.model
        assert problem.environment is not None and problem.trajectories is not None
        t0 = time.perf_counter()
        contacts = Contacts(model, problem.environment)
        driver = TrialReconstructor(model, problem.hierarchy)
        setup = time.perf_counter() - t0
        traj = problem.trajectories
        t1 = time.perf_counter()
        moved = np.array([contacts.project_outside(frame) for frame in traj.positions])
        project_ms = (time.perf_counter() - t1) * 1e3 / max(traj.n_frames, 1)
        proxies = MarkerTrajectories(traj.names, traj.times, moved, traj.source, traj.rate)
        rec = driver.run(proxies, q_initial=problem.q_initial)
        return EntrantResult(
            rec.q, np.array([r.wall_ms for r in rec.records]) + project_ms,
            np.array([r.iterations for r in rec.records], float), np.array([r.success for r in rec.records]),
            np.array([r.objectives for r in rec.records]), setup,
            notes=("targets inside an obstacle moved to its surface, then casmocap's IK without obstacles",),
        )


@dataclass(frozen=True)
class RepulsionEntrant:
    name: str = "dls-repulsion"
    handles_environment = True

    def supports(self, problem: ProblemData) -> bool | str:
        if problem.environment is None:
            return "a method for obstacles: the problem has none"
        return True

    def run(self, problem: ProblemData) -> EntrantResult:
        from casmocap.ik.baselines.repulsion import RepulsionSolver

        assert problem.environment is not None
        t0 = time.perf_counter()
        solver = RepulsionSolver(problem.model, problem.hierarchy, problem.environment)
        setup = time.perf_counter() - t0
        frames = problem.frames
        if problem.trajectories is not None and not frames:
            frames = tuple(frame_data_from_markers(problem.trajectories.names, p) for p in problem.trajectories.positions)
        start = problem.q_initial
        if start is None:  # the same first posture as casmocap's (its root fit): a fair start
            first = TrialReconstructor(problem.model, problem.hierarchy, environment=problem.environment)
            rec = first.run(problem.trajectories.slice_time(None, float(problem.times[0]))) if problem.trajectories is not None else None
            start = rec.q[0] if rec is not None and len(rec.q) else None
        result = solve_frames(solver, replace(problem, q_initial=start, frames=frames), setup)
        return replace(result, notes=("1-D repulsion rows above every level; first frame from casmocap's root fit",))


ENTRANTS = (GodObjectEntrant(), RepulsionEntrant())
