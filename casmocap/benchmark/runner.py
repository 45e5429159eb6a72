"""Finding problems and entrants, and running solvers over the frames of a problem.

The registries import every public module of a folder (``problems/``, ``solvers/``) and collect
its ``PROBLEMS`` or ``ENTRANTS`` tuple; :func:`select` picks among them by glob patterns.
:func:`solve_frames` drives any :class:`~casmocap.ik.base.Solver` frame by frame, and
:func:`run_casmocap` runs casmocap's own trial driver, for entrants and for the reference optimum
of the scoring.
"""

from __future__ import annotations

import fnmatch
import importlib
import importlib.util
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from casmocap.benchmark.types import Entrant, EntrantResult, Problem, ProblemData
from casmocap.hierarchy import Hierarchy
from casmocap.ik.base import Solver
from casmocap.ik.lexicographic import IpoptSettings
from casmocap.reconstruct import Method, TrialReconstructor


# -- registries -----------------------------------------------------------------------------------
def _modules(folder: Path) -> list:
    """Import every public module of a folder (as a package when it has an ``__init__.py``)."""
    folder = Path(folder).resolve()
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such folder of problems or solvers")
    files = sorted(p for p in folder.glob("*.py") if not p.name.startswith("_"))
    if not (folder / "__init__.py").is_file():
        out = []
        for path in files:
            spec = importlib.util.spec_from_file_location(f"_casmocap_bench_{path.stem}", path)
            module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
            spec.loader.exec_module(module)  # type: ignore[union-attr]
            out.append(module)
        return out
    if str(folder.parent) not in sys.path:
        sys.path.insert(0, str(folder.parent))
    package = importlib.import_module(folder.name)
    where = Path(package.__file__ or "").resolve().parent
    if where != folder:
        raise ImportError(f"package '{folder.name}' is already imported from {where}, not {folder}")
    return [importlib.import_module(f"{folder.name}.{p.stem}") for p in files]


def load_problems(folder: str | Path) -> tuple[Problem, ...]:
    """Every ``PROBLEMS`` tuple of the modules of ``folder``, in file order."""
    found = [p for m in _modules(Path(folder)) for p in getattr(m, "PROBLEMS", ())]
    return _unique(found, "problem")


def load_entrants(folder: str | Path) -> tuple[Entrant, ...]:
    """Every ``ENTRANTS`` tuple of the modules of ``folder``, in file order."""
    found = [e for m in _modules(Path(folder)) for e in getattr(m, "ENTRANTS", ())]
    return _unique(found, "solver")


def _unique(items: list, kind: str) -> tuple:
    names = [i.name for i in items]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"{kind} names must be unique, repeated: {dup}")
    return tuple(items)


def select(items: Sequence, patterns: Sequence[str] | None, kind: str = "item") -> tuple:
    """Items whose name matches one of the glob patterns (all when none is given), in the order
    of the patterns.

    Raises:
        KeyError: a pattern matches nothing (the message lists the names there are).
    """
    if not patterns:
        return tuple(items)
    for pattern in patterns:
        if not any(fnmatch.fnmatchcase(i.name, pattern) for i in items):
            raise KeyError(f"no {kind} matches '{pattern}'; there are: {[i.name for i in items]}")
    chosen: dict[str, object] = {}
    for pattern in patterns:  # in the order asked for
        chosen.update({i.name: i for i in items if fnmatch.fnmatchcase(i.name, pattern)})
    return tuple(chosen.values())


# -- running solvers ------------------------------------------------------------------------------
def solve_frames(solver: Solver, problem: ProblemData, setup_s: float = math.nan) -> EntrantResult:
    """Solve the frames one by one with any :class:`~casmocap.ik.base.Solver`.

    A trial (``sequence``) starts each frame from the last successful posture; independent poses
    start from ``q_initial`` (the model's default when None) and reset warm starts.
    """
    model = problem.model
    start = model.default_q() if problem.q_initial is None else np.asarray(problem.q_initial, float)
    n = problem.n_frames
    q, times, iters = np.zeros((n, model.n_q)), np.zeros(n), np.zeros(n)
    success, objectives = np.zeros(n, dtype=bool), []
    q_good = start
    for i, frame in enumerate(problem.frames):
        if not problem.sequence:
            q_good = start
            reset = getattr(solver, "reset_warm_start", None)
            if reset is not None:
                reset()
        t0 = time.perf_counter()
        result = solver.solve(replace(frame, q_previous=q_good), q_good)
        times[i] = (time.perf_counter() - t0) * 1e3
        q[i], iters[i], success[i] = result.q, result.iterations, result.success
        objectives.append(result.objectives)
        if result.success:
            q_good = result.q
    level_objectives = np.array(objectives, dtype=float) if objectives and objectives[0] else None
    return EntrantResult(q, times, iters, success, level_objectives, setup_s)


def run_casmocap(
    problem: ProblemData,
    hierarchy: Hierarchy,
    settings: IpoptSettings | None = None,
    method: Method = "ipopt",
) -> EntrantResult:
    """casmocap on a problem: the trial driver for marker trials (root fit on the first frame),
    :func:`solve_frames` with the same solver otherwise."""
    settings = settings or IpoptSettings()
    driver = TrialReconstructor(problem.model, hierarchy, settings, method=method, environment=problem.environment)
    if problem.trajectories is None or not problem.sequence:
        return solve_frames(driver.solver, problem, driver.setup_seconds)
    rec = driver.run(problem.trajectories, q_initial=problem.q_initial)
    records = rec.records
    return EntrantResult(
        rec.q,
        np.array([r.wall_ms for r in records]),
        np.array([r.iterations for r in records], float),
        np.array([r.success for r in records]),
        np.array([r.objectives for r in records]),
        driver.setup_seconds,
    )
