"""Comparison harness: every problem solved by every entrant, scored from forward kinematics.

A *problem* (folder ``problems/``) is a frozen scenario that builds, when asked, a
:class:`ProblemData`: the model, the frames to solve (marker targets or effector targets), the
task hierarchy, and the ground-truth posture where it is known. An *entrant* (folder ``solvers/``)
is one method in one configuration: an object with a ``name``, ``supports(problem)`` and
``run(problem) -> EntrantResult``. The harness scores the postures q an entrant returns with the
same code for every method, from the model's own forward kinematics; it never reads a solver's
own residual:

- tracking error: distance of every model marker / effector point a task tracks to its target
  [mm] (RMS and max over the visible ones);
- joint error: rotational coordinates against the ground truth [deg], differences wrapped;
- priority violation: how far the top level's objective F_1(q) rises above the best known top-level
  optimum, found by casmocap's IPOPT on the top level alone (hierarchies of 2 levels or more);
- joint-limit violation: the largest excursion of q beyond its bounds [rad, or m for
  translations]; full-turn ranges are no limit;
- time per frame [ms] and iterations, as the entrant measured them.

A combination an entrant cannot solve is kept as a row marked unsupported with the reason; a problem
whose data are absent is kept as rows marked unavailable. :func:`compare` returns the rows and
per-frame figures; :func:`write_results` writes ``summary.csv``, ``summary.md``, ``frames.csv``
and one PNG per problem (when matplotlib is installed); :func:`compare_main` is ``casmocap
compare``.
"""

from __future__ import annotations

import argparse
import fnmatch
import importlib
import importlib.util
import math
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Protocol, runtime_checkable

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from casmocap.errors import CasmocapError, SolverError, UnsupportedProblem
from casmocap.hierarchy import Hierarchy, Level, symbolic_levels, task_parameters
from casmocap.ik.base import Solver
from casmocap.ik.lexicographic import IpoptSettings
from casmocap.io.atomic import write_text_atomic
from casmocap.io.records import write_rows_csv
from casmocap.kinematics import Kinematics
from casmocap.model.model import Model
from casmocap.motion import MarkerTrajectories
from casmocap.reconstruct import Method, TrialReconstructor
from casmocap.tasks import FrameData, PointTask, objective_of

SUMMARY_COLUMNS = (
    "problem", "solver", "supported", "frames", "success_rate", "rms_error_mm", "max_error_mm",
    "joint_rms_deg", "priority_violation", "limit_violation", "time_median_ms", "time_p90_ms",
    "iterations_median", "setup_s", "note",
)  # fmt: skip


class ProblemUnavailable(CasmocapError):
    """A problem cannot be built here (its data folder is absent); the message says what to set."""


@dataclass(frozen=True)
class OpenSimFiles:
    """The files of a data problem, for peers that read files (OpenSim's IK tool).

    Attributes:
        model: the .osim model; markers: the .trc file; setup: an IK setup XML or None.
        time_range: (start, end) [s] solved, or None for the whole file.
    """

    model: Path
    markers: Path
    setup: Path | None = None
    time_range: tuple[float, float] | None = None


@dataclass(frozen=True)
class ProblemData:
    """A built problem.

    Attributes:
        name: the problem's name.
        model: the model.
        hierarchy: the prioritised tasks (the problem's definition).
        frames: one FrameData per frame: measured markers by name [m] and effector targets.
        times: (n_frames,) [s].
        single_level: the same objective in one level (what a non-prioritised solver minimises);
            None: every task of ``hierarchy`` in one level.
        q_truth: (n_frames, n_q) ground-truth postures [rad, m]; NaN rows where undefined; None
            when unknown.
        q_initial: (n_q,) the starting posture of the first frame (of every frame when
            ``sequence`` is False); None: the solver's own initialisation (root fit).
        trajectories: the marker trajectories when the frames are marker data.
        sequence: the frames are a trial (warm start from the previous frame) rather than
            independent poses (each from ``q_initial``).
        files: the source files, for file-based peers.
        reachable: (n_frames,) whether each target is reachable, when the problem knows.
        description: one line for the report.
    """

    name: str
    model: Model
    hierarchy: Hierarchy
    frames: tuple[FrameData, ...]
    times: NDArray[np.float64]
    single_level: Hierarchy | None = None
    q_truth: NDArray[np.float64] | None = None
    q_initial: NDArray[np.float64] | None = None
    trajectories: MarkerTrajectories | None = None
    sequence: bool = True
    files: OpenSimFiles | None = None
    reachable: NDArray[np.bool_] | None = None
    description: str = ""

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    def flat_hierarchy(self) -> Hierarchy:
        """``single_level``, or every task of the hierarchy in one level."""
        if self.single_level is not None:
            return self.single_level
        h = self.hierarchy
        return replace(h, levels=(Level(h.tasks, "all_tasks"),))

    def head(self, n_frames: int | None) -> ProblemData:
        """The first ``n_frames`` frames only (all when None)."""
        if n_frames is None or n_frames >= self.n_frames:
            return self
        traj = self.trajectories
        if traj is not None:
            traj = MarkerTrajectories(traj.names, traj.times[:n_frames], traj.positions[:n_frames],
                                      traj.source, traj.rate)  # fmt: skip
        files = self.files
        if files is not None:
            files = replace(
                files, time_range=(float(self.times[0]), float(self.times[n_frames - 1]))
            )
        cut = lambda a: None if a is None else a[:n_frames]  # noqa: E731
        return replace(self, frames=self.frames[:n_frames], times=self.times[:n_frames],
                       q_truth=cut(self.q_truth), trajectories=traj, files=files,
                       reachable=cut(self.reachable))  # fmt: skip


@dataclass(frozen=True)
class Problem:
    """A registered scenario; ``build()`` makes its data (only when it is run)."""

    name: str
    description: str
    build: Callable[[], ProblemData]

    def load(self, max_frames: int | None = None) -> ProblemData:
        """Build the data, cut to ``max_frames``. Raises ProblemUnavailable without its data."""
        return self.build().head(max_frames)


@dataclass(frozen=True)
class EntrantResult:
    """What an entrant returns for one problem.

    Attributes:
        q: (n_frames, n_q) postures [rad, m] in ``model.q_names`` order.
        times_ms: (n_frames,) solve time per frame [ms].
        iterations: (n_frames,) iterations per frame; NaN when the method does not say.
        success: (n_frames,) the method's own success flag.
        level_objectives: (n_frames, n_levels) the objectives the method reports, or None.
        setup_s: time to build the solver [s] (graph construction, code generation); NaN unknown.
        notes: remarks carried into the report.
    """

    q: NDArray[np.float64]
    times_ms: NDArray[np.float64]
    iterations: NDArray[np.float64]
    success: NDArray[np.bool_]
    level_objectives: NDArray[np.float64] | None = None
    setup_s: float = math.nan
    notes: tuple[str, ...] = ()

    def check(self, problem: ProblemData, entrant: str) -> None:
        """Raise SolverError when the arrays do not fit the problem."""
        n, n_q = problem.n_frames, problem.model.n_q
        shapes = {"q": (np.shape(self.q), (n, n_q)), "times_ms": (np.shape(self.times_ms), (n,)),
                  "iterations": (np.shape(self.iterations), (n,)),
                  "success": (np.shape(self.success), (n,))}  # fmt: skip
        for what, (got, want) in shapes.items():
            if got != want:
                raise SolverError(f"entrant '{entrant}' on '{problem.name}': {what} has shape {got}, "
                                  f"expected {want}")  # fmt: skip


@runtime_checkable
class Entrant(Protocol):
    """One method in one configuration."""

    name: str

    def supports(self, problem: ProblemData) -> bool | str:
        """True, or False / the reason why not."""
        ...

    def run(self, problem: ProblemData) -> EntrantResult:
        """Solve every frame of the problem."""
        ...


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
    driver = TrialReconstructor(problem.model, hierarchy, settings, method=method)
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


# -- metrics ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FrameMetrics:
    """Per-frame scores of one entrant on one problem (all (n_frames,))."""

    error_rms_mm: NDArray[np.float64]
    error_max_mm: NDArray[np.float64]
    joint_rms_deg: NDArray[np.float64]
    level_objectives: NDArray[np.float64]  # (n_frames, n_levels), from FK of q
    priority_excess: NDArray[np.float64]
    limit_violation: NDArray[np.float64]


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
        return FrameMetrics(rms, mx, joint, f, excess, np.maximum(over.max(axis=1), 0.0))


# -- the comparison --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Outcome:
    """One problem x entrant combination.

    Attributes:
        status: ``ok``, ``unsupported``, ``unavailable`` (the problem's data are absent) or
            ``error`` (the entrant raised; the message is in ``note``).
        result, metrics: present when ``status`` is ``ok``.
    """

    problem: str
    solver: str
    status: str
    note: str = ""
    result: EntrantResult | None = None
    metrics: FrameMetrics | None = None
    times: NDArray[np.float64] | None = None

    def summary(self) -> dict[str, object]:
        """The row of ``summary.csv`` (NaN and absent figures are None)."""
        row: dict[str, object] = dict.fromkeys(SUMMARY_COLUMNS)
        row.update(problem=self.problem, solver=self.solver, supported=self.status == "ok",
                   note=self.note if self.status == "ok" else f"{self.status}: {self.note}")  # fmt: skip
        r, m = self.result, self.metrics
        if r is None or m is None:
            return row
        finite = np.all(np.isfinite(r.q), axis=1)
        errs = m.error_rms_mm[np.isfinite(m.error_rms_mm)]
        row.update(
            frames=len(r.q), success_rate=float(np.mean(r.success & finite)) if len(r.q) else None,
            rms_error_mm=float(np.sqrt(np.mean(errs**2))) if errs.size else None,
            max_error_mm=_nanmax(m.error_max_mm),
            joint_rms_deg=(float(np.sqrt(np.nanmean(m.joint_rms_deg**2)))
                           if np.isfinite(m.joint_rms_deg).any() else None),
            priority_violation=_nanmax(m.priority_excess), limit_violation=_nanmax(m.limit_violation),
            time_median_ms=_nanpercentile(r.times_ms, 50), time_p90_ms=_nanpercentile(r.times_ms, 90),
            iterations_median=_nanpercentile(r.iterations, 50),
            setup_s=None if not math.isfinite(r.setup_s) else r.setup_s,
        )  # fmt: skip
        return row


def _nanmax(a: NDArray) -> float | None:
    return float(np.nanmax(a)) if np.isfinite(a).any() else None


def _nanpercentile(a: NDArray, p: float) -> float | None:
    return float(np.nanpercentile(a, p)) if np.isfinite(a).any() else None


@dataclass(frozen=True)
class Comparison:
    """Every outcome, problem-major, and remarks on the run."""

    outcomes: tuple[Outcome, ...]
    descriptions: dict[str, str] = field(default_factory=dict)
    notes: tuple[str, ...] = ()

    def rows(self) -> list[dict[str, object]]:
        return [o.summary() for o in self.outcomes]


def _supported(entrant: Entrant, problem: ProblemData) -> tuple[str, str] | None:
    """None when supported, else (status, reason): ``unsupported``, or ``error`` when the check
    itself raised something else than ImportError / UnsupportedProblem."""
    try:
        answer = entrant.supports(problem)
    except (ImportError, UnsupportedProblem) as exc:
        return "unsupported", f"{type(exc).__name__}: {exc}"
    except Exception as exc:  # a broken entrant is reported, the comparison goes on
        return "error", f"supports() raised {type(exc).__name__}: {exc}"[:300]
    if answer is True:
        return None
    return "unsupported", answer if isinstance(answer, str) and answer else "not supported"


def compare(
    problems: Sequence[Problem],
    entrants: Sequence[Entrant],
    *,
    max_frames: int | None = None,
    reference_settings: IpoptSettings | None = None,
    progress: Callable[[str], None] | None = None,
) -> Comparison:
    """Run every entrant on every problem and score the postures uniformly.

    Args:
        max_frames: solve only the first frames of each problem.
        reference_settings: IPOPT settings of the top-level reference (priority violation).
        progress: called with a line of text before each combination.
    """
    outcomes: list[Outcome] = []
    descriptions: dict[str, str] = {}
    for problem in problems:
        descriptions[problem.name] = problem.description
        try:
            data = problem.load(max_frames)
        except ProblemUnavailable as exc:
            outcomes += [Outcome(problem.name, e.name, "unavailable", str(exc)) for e in entrants]
            continue
        descriptions[problem.name] = data.description or problem.description
        scorer = Scorer(data)
        scorer.set_reference(reference_settings)
        for entrant in entrants:
            if progress is not None:
                progress(f"{problem.name} x {entrant.name}")
            refusal = _supported(entrant, data)
            if refusal is not None:
                outcomes.append(Outcome(problem.name, entrant.name, *refusal))
                continue
            try:
                result = entrant.run(data)
                result.check(data, entrant.name)
            except (ImportError, UnsupportedProblem) as exc:
                outcomes.append(Outcome(problem.name, entrant.name, "unsupported", str(exc)))
                continue
            except Exception as exc:  # one entrant's failure must not end the comparison
                outcomes.append(Outcome(problem.name, entrant.name, "error",
                                        f"{type(exc).__name__}: {exc}"[:300]))  # fmt: skip
                continue
            note = "; ".join(result.notes)
            outcomes.append(Outcome(problem.name, entrant.name, "ok", note, result,
                                    scorer.score(result.q), data.times))  # fmt: skip
    return Comparison(tuple(outcomes), descriptions)


# -- output ----------------------------------------------------------------------------------------
def _cell(value: object) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def summary_markdown(comparison: Comparison) -> str:
    """The summary table in Markdown, one section per problem, unsupported rows included."""
    columns = SUMMARY_COLUMNS[1:]
    lines = [
        "# IK method comparison", "",
        f"Machine: {platform.platform()}, Python {platform.python_version()}, "
        f"{platform.processor() or platform.machine()}. Times are per frame on this machine.", "",
        "Errors are computed from the model's forward kinematics of each returned posture: tracking "
        "error over the markers/effector points the tasks track [mm]; joint error over rotational "
        "coordinates against the ground truth [deg]; priority violation = max over frames of "
        "F_1(q) - F_1* (top-level objective above casmocap IPOPT's top-level-only optimum); limit "
        "violation = max joint-limit excursion [rad or m].", "",
    ]  # fmt: skip
    lines += [f"- {n}" for n in comparison.notes]
    rows = comparison.rows()
    for problem in dict.fromkeys(r["problem"] for r in rows):
        lines += ["", f"## {problem}", "", comparison.descriptions.get(str(problem), ""), "",
                  "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]  # fmt: skip
        lines += ["| " + " | ".join(_cell(r[c]).replace("|", "/") for c in columns) + " |"
                  for r in rows if r["problem"] == problem]  # fmt: skip
    return "\n".join(lines) + "\n"


def frame_rows(comparison: Comparison) -> list[dict[str, object]]:
    """One row per solved frame: times, figures and the level objectives from FK."""
    out: list[dict[str, object]] = []
    for o in comparison.outcomes:
        if o.result is None or o.metrics is None or o.times is None:
            continue
        r, m = o.result, o.metrics
        for i in range(len(r.q)):
            row: dict[str, object] = {
                "problem": o.problem, "solver": o.solver, "frame": i, "time_s": f"{o.times[i]:.6f}",
                "success": int(r.success[i]), "time_ms": _cell(float(r.times_ms[i])),
                "iterations": _cell(float(r.iterations[i])),
                "error_rms_mm": _cell(float(m.error_rms_mm[i])),
                "error_max_mm": _cell(float(m.error_max_mm[i])),
                "joint_rms_deg": _cell(float(m.joint_rms_deg[i])),
                "priority_excess": _cell(float(m.priority_excess[i])),
                "limit_violation": _cell(float(m.limit_violation[i])),
            }  # fmt: skip
            for k, f in enumerate(m.level_objectives[i], start=1):
                row[f"objective_L{k}"] = f"{f:.10g}"
            out.append({k: ("" if v == "nan" else v) for k, v in row.items()})
    return out


def write_plots(comparison: Comparison, folder: Path) -> list[Path]:
    """One PNG per problem: tracking error and time per frame, one line per entrant.

    Returns the files written; an empty list when matplotlib is not installed.
    """
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        return []
    written = []
    for problem in dict.fromkeys(o.problem for o in comparison.outcomes):
        solved = [o for o in comparison.outcomes if o.problem == problem and o.metrics is not None]
        if not solved:
            continue
        fig = Figure(figsize=(8, 6), layout="constrained")
        FigureCanvasAgg(fig)
        err_ax, time_ax = fig.subplots(2, 1, sharex=True)
        for o in solved:
            assert o.metrics is not None and o.result is not None  # narrowed above
            err_ax.plot(o.metrics.error_rms_mm, label=o.solver, lw=1)
            time_ax.plot(o.result.times_ms, label=o.solver, lw=1)
        err_ax.set(ylabel="tracking RMS error [mm]", title=problem)
        time_ax.set(ylabel="time per frame [ms]", xlabel="frame", yscale="log")
        err_ax.legend(fontsize="small")
        path = folder / f"{problem}.png"
        fig.savefig(path, dpi=100)
        written.append(path)
    return written


def write_results(comparison: Comparison, folder: str | Path, *, plots: bool = True) -> list[Path]:
    """Write ``summary.csv``, ``summary.md``, ``frames.csv`` and the plots into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    notes = list(comparison.notes)
    pngs = write_plots(comparison, folder) if plots else []
    if plots and not pngs and any(o.metrics is not None for o in comparison.outcomes):
        notes.append("matplotlib is not installed: plots skipped (pip install casmocap[plot])")
    comparison = replace(comparison, notes=tuple(notes))
    rows = [{k: _cell(v) for k, v in r.items()} for r in comparison.rows()]
    csv_path = write_rows_csv(folder / "summary.csv", rows)
    md_path = folder / "summary.md"
    write_text_atomic(md_path, summary_markdown(comparison))
    frames_path = write_rows_csv(folder / "frames.csv", frame_rows(comparison))
    return [csv_path, md_path, frames_path, *pngs]


def compare_main(argv: Sequence[str] | None = None) -> int:
    """``casmocap compare``: run problems x solvers from their folders and write the tables."""
    parser = argparse.ArgumentParser(prog="casmocap compare", description=compare_main.__doc__)
    parser.add_argument("--problems", default="problems", help="folder of problem modules")
    parser.add_argument("--solvers", default="solvers", help="folder of entrant modules")
    parser.add_argument("-o", "--output", default="results", help="output folder")
    parser.add_argument(
        "-p", "--problem", action="append", help="problem name or glob (repeatable)"
    )
    parser.add_argument("-s", "--solver", action="append", help="solver name or glob (repeatable)")
    parser.add_argument(
        "--max-frames", type=int, help="solve only the first frames of each problem"
    )
    parser.add_argument("--no-plots", action="store_true", help="write no PNG")
    parser.add_argument(
        "--list", action="store_true", help="list problems and solvers, run nothing"
    )
    args = parser.parse_args(argv)
    try:
        problems = select(load_problems(args.problems), args.problem, "problem")
        entrants = select(load_entrants(args.solvers), args.solver, "solver")
    except (FileNotFoundError, ImportError, KeyError, ValueError) as exc:
        print(f"casmocap compare: {exc}", file=sys.stderr)
        return 2
    if args.list:
        print("problems:", *(f"  {p.name}: {p.description}" for p in problems), sep="\n")
        print("solvers:", *(f"  {e.name}" for e in entrants), sep="\n")
        return 0
    if args.max_frames is not None and args.max_frames < 1:
        print("casmocap compare: --max-frames must be >= 1", file=sys.stderr)
        return 2
    comparison = compare(problems, entrants, max_frames=args.max_frames,
                         progress=lambda line: print(line, file=sys.stderr, flush=True))  # fmt: skip
    for path in write_results(comparison, args.output, plots=not args.no_plots):
        print(f"wrote {path}")
    return 0
