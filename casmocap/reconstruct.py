"""Whole-trial reconstruction: frames solved in order with warm starts and per-frame records.

The first frame (and any frame after a lost track) is initialised by a root fit: the markers on
the root body alone (the other coordinates do not move them, so they stay), from a few starting
headings; the best fit seeds the full hierarchy. Each further frame starts from the last good
posture extrapolated by its velocity, and its hold-posture tasks refer to the last good posture
(:class:`FrameState`). A failed frame is flagged and kept (with the best posture found); it never
aborts the trial, and the next frame warm-starts from the last good one. :meth:`TrialReconstructor.step`
is that unit of work, shared by the trial loop, the parallel chunks (:mod:`casmocap.chunks`) and
the streaming tracker (:mod:`casmocap.tracker`); every solve runs with single-threaded linear
algebra (:mod:`casmocap.threads`).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from casmocap._arrays import median
from casmocap.chunks import Chunk, fork_available, plan_chunks, run_chunks
from casmocap.errors import MarkerError
from casmocap.hierarchy import Hierarchy, default_marker_hierarchy, parameterised, single_level
from casmocap.ik.base import IKResult
from casmocap.ik.gauss_newton import GaussNewtonSettings, HierarchicalGaussNewton
from casmocap.ik.lexicographic import IpoptSettings, LexicographicSolver
from casmocap.kinematics import Kinematics
from casmocap.model.elements import GROUND
from casmocap.model.model import Model
from casmocap.motion import MarkerTrajectories, Motion
from casmocap.plausibility import check_units, suspected_axes
from casmocap.tasks import CoordinateTask, FrameData, MarkerPositions, PostureTask
from casmocap.threads import single_threaded

if TYPE_CHECKING:
    from casmocap.collision.constraints import ContactReport, Contacts, Environment

#: ``ipopt``: one IPOPT NLP per level (the reference formulation); ``gauss-newton``: the
#: hierarchical Newton fast path (level-0 constraints included), IPOPT for a frame it does not
#: finish (the default: the same optimum or better, measured 2-8x faster; BENCHMARKS.md).
Method = Literal["ipopt", "gauss-newton"]

#: Largest difference [rad or m] between a chunk's overlap and the sequential solve of the same
#: frames before the chunk is re-solved in sequence (1e-6 deg is 1.7e-8 rad).
OVERLAP_CHECK_TOL = 1e-8

RECORD_COLUMNS = (
    "frame", "time", "status", "success", "iterations", "wall_ms", "objectives",
    "marker_rms_mm", "marker_max_mm", "worst_marker", "markers_used", "markers_missing",
    "unobserved", "active_limits", "flags",
)
#: further columns of a trial solved with an environment (:mod:`casmocap.collision`)
CONTACT_COLUMNS = (
    "min_clearance_mm", "penetration_mm", "contacts", "markers_inside", "discrepancy_mm",
    "clearance_error_mm",
)

#: most solves of one frame while parameterised constraints (contacts with meshes, boxes) settle
SETTLE_ROUNDS = 8
#: most solves of a settled frame solved again without the separating planes it was held by
#: (see :meth:`TrialReconstructor._without_separating_planes`)
PLANE_RETRY_ROUNDS = 3


@dataclass(frozen=True)
class FrameRecord:
    """Diagnostics of one solved frame (see ARCHITECTURE, per-frame diagnostics).

    Marker statistics count only markers used and visible in the frame, unweighted, in mm.
    """

    frame: int
    time: float
    status: str
    success: bool
    iterations: int
    wall_ms: float
    objectives: tuple[float, ...]
    marker_rms_mm: float
    marker_max_mm: float
    worst_marker: str
    markers_used: int
    markers_missing: tuple[str, ...]
    unobserved: tuple[str, ...]
    active_limits: tuple[str, ...]
    flags: tuple[str, ...]
    #: contact diagnostics, where the trial had an environment
    contact: ContactReport | None = None

    @property
    def discrepancy_mm(self) -> float:
        """On a frame in contact, the largest distance between a measured marker and its model
        marker (the visual-proprioceptive discrepancy); NaN otherwise."""
        return self.marker_max_mm if self.contact is not None and self.contact.contacts else float("nan")

    def as_row(self) -> dict[str, Any]:
        """Flat row for CSV: one ``objective_L<k>`` column per level, lists joined by ';'."""
        row: dict[str, Any] = {
            "frame": self.frame, "time": f"{self.time:.6f}", "status": self.status,
            "success": int(self.success), "iterations": self.iterations,
            "wall_ms": f"{self.wall_ms:.4f}",
        }
        for k, f in enumerate(self.objectives, start=1):
            row[f"objective_L{k}"] = f"{f:.10g}"
        row.update({
            "marker_rms_mm": f"{self.marker_rms_mm:.6f}", "marker_max_mm": f"{self.marker_max_mm:.6f}",
            "worst_marker": self.worst_marker, "markers_used": self.markers_used,
            "markers_missing": ";".join(self.markers_missing),
            "unobserved": ";".join(self.unobserved),
            "active_limits": ";".join(self.active_limits), "flags": ";".join(self.flags),
        })
        if self.contact is not None:
            c = self.contact
            row.update({
                "min_clearance_mm": f"{c.min_clearance_mm:.6f}", "penetration_mm": f"{c.penetration_mm:.6f}",
                "contacts": ";".join(c.contacts), "markers_inside": ";".join(c.markers_inside),
                "discrepancy_mm": "" if np.isnan(self.discrepancy_mm) else f"{self.discrepancy_mm:.6f}",
                "clearance_error_mm": f"{c.clearance_error_mm:.6f}",
            })
        return row


@dataclass(frozen=True)
class Reconstruction:
    """The result of a trial.

    Attributes:
        motion: every model coordinate per frame (couplers evaluated), SI units.
        q: (n_frames, n_q) independent coordinates.
        records: one per frame.
        model_markers_absent: markers the hierarchy uses that the data lack entirely.
        data_markers_unused: markers in the data that the model or hierarchy does not use.
        setup_seconds: time to build the solver (graph construction, code generation).
    """

    motion: Motion
    q: NDArray[np.float64]
    records: tuple[FrameRecord, ...]
    model_markers_absent: tuple[str, ...] = ()
    data_markers_unused: tuple[str, ...] = ()
    setup_seconds: float = 0.0
    notes: tuple[str, ...] = field(default=())

    @property
    def success_rate(self) -> float:
        return float(np.mean([r.success for r in self.records])) if self.records else 0.0


def _unobserved(kin: Kinematics, q: NDArray, rows: NDArray[np.bool_], free: NDArray[np.bool_]) -> tuple[str, ...]:
    """Free coordinates the visible markers do not determine (near-null directions of J)."""
    if not rows.any():
        return tuple(n for n, f in zip(kin.model.q_names, free) if f)
    jac = np.asarray(kin.marker_jacobian(q))[np.repeat(rows, 3)][:, free]
    scale = np.linalg.norm(jac, axis=0)
    names = [n for n, f in zip(kin.model.q_names, free) if f]
    out = {names[i] for i in np.flatnonzero(scale < 1e-9)}
    ok = scale >= 1e-9
    if ok.any():
        _, s, vt = np.linalg.svd(jac[:, ok] / scale[ok], full_matrices=True)
        s_full = np.zeros(vt.shape[0])
        s_full[: len(s)] = s
        null = vt[s_full < 1e-6 * max(s_full.max(), 1e-300)]
        sub = [n for n, o in zip(names, ok) if o]
        for v in null:
            out.update(sub[i] for i in np.flatnonzero(np.abs(v) > 0.3))
    return tuple(n for n in names if n in out)


@dataclass
class FrameState:
    """What carries from frame to frame: the last good posture and the one before it.

    The next frame starts from ``q_good`` extrapolated by its velocity (``2 q_good - q_before``
    when the two good frames are consecutive); hold-posture tasks refer to ``q_good`` itself.
    """

    q_good: NDArray[np.float64] | None = None
    q_before: NDArray[np.float64] | None = None
    #: coordinates the last frame left unobserved: not extrapolated (a coordinate in a long gap
    #: would otherwise keep its last velocity frame after frame)
    still: NDArray[np.bool_] | None = None

    def __post_init__(self) -> None:
        if self.q_good is not None:
            self.q_good = np.asarray(self.q_good, dtype=float)


class TrialReconstructor:
    """Reusable driver: one solver, many trials (the solver graph is built once)."""

    def __init__(
        self,
        model: Model,
        hierarchy: Hierarchy | None = None,
        settings: IpoptSettings | None = None,
        method: Method = "gauss-newton",
        gauss_newton: GaussNewtonSettings | None = None,
        environment: Environment | None = None,
        check_plausibility: bool = True,
        reject_outliers: bool = False,
        undo_swaps: bool = True,
    ):
        self.model = model
        #: where a marker flagged outlier fits another marker's model place and that marker fits
        #: its own (two labels exchanged), solve the frame again with the two exchanged back and keep
        #: it where the markers then fit better (flag swap_undone:<a>,<b>); not with an environment
        self.undo_swaps = undo_swaps
        #: solve a frame again without the markers flagged outlier:<marker> (flag
        #: outliers_rejected:<markers>); not with an environment (its contacts are re-taken per solve)
        self.reject_outliers = reject_outliers
        #: refuse marker data in the wrong unit and flag data whose up axis is not the model's
        #: (:mod:`casmocap.plausibility`) before solving
        self.check_plausibility = check_plausibility
        self.kin = Kinematics(model)
        t0 = time.perf_counter()
        self.hierarchy = hierarchy or default_marker_hierarchy(model)
        self.settings = settings or IpoptSettings()
        self.contacts: Contacts | None = None
        # without the environment: for the frames that start far from every obstacle
        self._free_solver: LexicographicSolver | HierarchicalGaussNewton | None = None
        if environment is not None:  # non-penetration of the body's proxies, in level 0
            from casmocap.collision.constraints import Contacts

            self.contacts = Contacts(model, environment, self.kin)
            self._free_solver = self._make_solver(method, self.hierarchy, gauss_newton)
            cons = self.hierarchy.constraints
            self.hierarchy = replace(self.hierarchy, constraints=replace(
                cons, inequalities=(*cons.inequalities, *self.contacts.inequalities())))
        self._relinearised = parameterised(self.hierarchy)
        self.solver = self._make_solver(method, self.hierarchy, gauss_newton)
        self.method = method
        self._root_solver: HierarchicalGaussNewton | None = None
        self.setup_seconds = time.perf_counter() - t0
        self._used = self.hierarchy.marker_names()
        # coordinates that coordinate or posture tasks hold when markers leave them unobserved
        self._held: set[str] = set()
        for task in self.hierarchy.tasks:
            if isinstance(task, CoordinateTask) and task.weight > 0:
                self._held.add(task.coordinate)
            elif isinstance(task, PostureTask) and task.weight > 0:
                self._held.update(task.selected(model))
        self._used_idx = np.array([model.marker_names.index(m) for m in self._used], dtype=int)
        #: the row of each model marker in a frame's positions (shared by every frame's FrameData)
        self._marker_index = {m: k for k, m in enumerate(model.marker_names)}
        # the coordinates that place the skeleton in the world (of the joints on the ground)
        self._root_coordinates: set[str] = {
            n for j in model.joints if j.parent == GROUND for n in j.coordinates if n in model.q_names}
        # (visibility pattern, unobserved coordinate names, their mask over q)
        self._unobserved_cache: tuple[bytes, tuple[str, ...], NDArray[np.bool_] | None] | None = None
        self._fk_memo: tuple[bytes, NDArray] | None = None
        self._fit_memo: tuple[tuple[bytes, bytes], tuple[NDArray[np.bool_], NDArray, list[str]]] | None = None
        lb, ub = model.q_bounds()
        self._free = lb < ub

    def _make_solver(
        self, method: Method, hierarchy: Hierarchy, gauss_newton: GaussNewtonSettings | None
    ) -> LexicographicSolver | HierarchicalGaussNewton:
        if method == "ipopt":
            return LexicographicSolver(self.model, hierarchy, self.settings, self.kin)
        if method == "gauss-newton":
            return HierarchicalGaussNewton(self.model, hierarchy, gauss_newton, self.settings, self.kin)
        raise ValueError(f"unknown method {method!r}: use 'ipopt' or 'gauss-newton'")

    # -- initialisation ---------------------------------------------------------------------------
    def _root_fit(self, frame: FrameData, q: NDArray) -> NDArray:
        roots = {j.child for j in self.model.joints if j.parent == "ground"}
        root_markers = [m.name for m in self.model.markers if m.body in roots and m.name in self._used]
        visible = [m for m in root_markers if np.all(np.isfinite(frame.marker(m)))]
        if len(visible) < 3:
            return q
        if self._root_solver is None:
            # the fast path on the root markers alone: the other coordinates do not move them,
            # so they are in its null space and stay where they are (IPOPT would freeze them)
            self._root_solver = HierarchicalGaussNewton(
                self.model, single_level(self.model, root_markers),
                GaussNewtonSettings(fallback=False, max_iter=60), kinematics=self.kin,
            )
        root_rot = [
            n for j in self.model.joints if j.parent == "ground" for n in j.coordinates
            if n in self.model.q_names and self.model.coordinate(n).is_rotational
            and not self.model.coordinate(n).locked
        ]
        starts = [q]
        for name in root_rot:
            lo, hi = self.model.coordinate(name).range
            for angle in (-np.pi / 2, np.pi / 2, np.pi):
                cand = q.copy()
                cand[self.model.q_index(name)] = np.clip(angle, lo, hi)
                starts.append(cand)
        # translation guess: put the root markers' centroid in place
        best_q, best_f = q, np.inf
        for start in starts:
            self._root_solver.reset_warm_start()
            res = self._root_solver.solve(frame, start)
            f = res.objectives[0]
            if np.isfinite(f) and f < best_f:
                best_q, best_f = res.q, f
        return best_q

    # -- one trial --------------------------------------------------------------------------------
    def run(
        self,
        trajectories: MarkerTrajectories,
        *,
        start: float | None = None,
        end: float | None = None,
        targets: Callable[[int, float], Mapping[str, Any]] | None = None,
        progress: bool | Callable[[int, int], None] = False,
        q_initial: NDArray | None = None,
        jobs: int = 1,
    ) -> Reconstruction:
        """Reconstruct every frame of ``trajectories`` within [start, end] [s].

        Args:
            targets: per-frame explicit task targets ``(frame_index, time) -> {task: value}``.
            progress: draw a progress bar on stderr; or a function called after each frame with
                (frames done, frames in all) (after the last frame only where chunks of frames
                are solved in parallel).
            q_initial: starting posture of the first frame (default: root fit from defaults).
            jobs: solve chunks of frames in this many processes (see :mod:`casmocap.chunks`:
                the result equals the sequential solve).

        Raises:
            MarkerError: none of the hierarchy's markers is in the data.
        """
        with single_threaded():
            return self._run(
                trajectories, start=start, end=end, targets=targets, progress=progress,
                q_initial=q_initial, jobs=jobs,
            )

    def _run(
        self,
        trajectories: MarkerTrajectories,
        *,
        start: float | None,
        end: float | None,
        targets: Callable[[int, float], Mapping[str, Any]] | None,
        progress: bool | Callable[[int, int], None],
        q_initial: NDArray | None,
        jobs: int,
    ) -> Reconstruction:
        traj = trajectories.slice_time(start, end)
        absent = tuple(m for m in self._used if m not in traj.names)
        if len(absent) == len(self._used):
            raise MarkerError(
                f"{traj.source or 'marker data'}: none of the model's markers {list(self._used)[:5]}... "
                f"is in the data (data has {list(traj.names)[:5]}...); check marker names",
                markers=absent,
            )
        unused = tuple(m for m in traj.names if m not in self._used)
        data = traj.select(self.model.marker_names).positions  # (n_frames, n_model_markers, 3)
        notes: list[str] = []
        visible = ~np.isnan(data[:, self._used_idx, 0])
        if len(data) and not visible.any():
            raise MarkerError(
                f"{traj.source or 'marker data'}: none of the {len(self._used)} markers the solve uses is seen on any of "
                f"its {len(data)} frames (every sample missing): nothing to reconstruct",
                markers=tuple(self._used),
            )
        if self.check_plausibility:
            notes += check_units(self.model, traj, self.kin)
            axes = suspected_axes(self.model, traj, self.kin)
            if axes is not None:
                notes.append(f"axes_suspected: the markers' up direction is not the model's {self.model.up_axis} axis; "
                             f"read the data with axes '{axes}' (casmocap ik --axes {axes})")
        suspect = any(n.startswith("axes_suspected") for n in notes)
        chunks = plan_chunks(visible, jobs) if jobs > 1 else [Chunk(0, 0, len(data))]
        if len(chunks) > 1 and not fork_available():
            notes.append(f"jobs={jobs} ignored: no 'fork' start method on this platform")
            chunks = [Chunk(0, 0, len(data))]
        if len(chunks) == 1:
            self.reset()
            qs, records = self._solve_frames(data, traj.times, targets, FrameState(q_initial), progress)
        else:
            qs, records = self._solve_chunks(chunks, data, traj.times, targets, q_initial, notes)
            if callable(progress):
                progress(len(data), len(data))
        if suspect:
            records = [replace(r, flags=(*r.flags, "axes_suspected")) for r in records]
        qs = _unwrap(self.model, qs)
        n = traj.n_frames
        values = self.kin.all_coordinates(qs) if n else np.zeros((0, len(self.model.coordinates)))
        motion = Motion(self.model.coordinate_names, traj.times, values, None)
        return Reconstruction(motion, qs, tuple(records), absent, unused, self.setup_seconds, tuple(notes))

    def reset(self) -> None:
        """Forget the warm data of the last frames (solver warm starts, diagnostics caches)."""
        self.solver.reset_warm_start()
        if self._free_solver is not None:
            self._free_solver.reset_warm_start()
        self._unobserved_cache = None

    def _solve_chunks(
        self, chunks: list[Chunk], data: NDArray, times: NDArray,
        targets: Callable[[int, float], Mapping[str, Any]] | None, q_initial: NDArray | None,
        notes: list[str],
    ) -> tuple[NDArray, list[FrameRecord]]:
        """Chunks in parallel, stitched; an overlap that disagrees is re-solved in sequence."""

        def solve_span(first: int, end: int) -> tuple[NDArray, list[FrameRecord]]:
            self.reset()
            state = FrameState(q_initial if first == 0 else None)
            return self._solve_frames(data[:end], times, targets, state, False, first)

        results = run_chunks(chunks, solve_span)
        qs = np.zeros((len(data), self.model.n_q))
        records: list[FrameRecord | None] = [None] * len(data)
        resolved = []
        for j, (chunk, (q_span, rec_span)) in enumerate(zip(chunks, results)):
            if j > 0 and chunk.warm < chunk.start:
                overlap = q_span[: chunk.start - chunk.warm]
                sequential = qs[chunk.warm: chunk.start]
                if np.max(np.abs(overlap - sequential)) > OVERLAP_CHECK_TOL:
                    state = FrameState(qs[chunk.start - 1].copy(), qs[chunk.start - 2].copy())
                    self.reset()
                    q_span, rec_span = self._solve_frames(data[: chunk.end], times, targets, state, False, chunk.start)
                    resolved.append(chunk.start)
                else:
                    q_span, rec_span = q_span[chunk.start - chunk.warm:], rec_span[chunk.start - chunk.warm:]
            qs[chunk.start: chunk.end] = q_span
            records[chunk.start: chunk.end] = rec_span
        notes.append(
            f"solved in {len(chunks)} chunks from frames {[c.start for c in chunks]}"
            + (f"; chunks from {resolved} re-solved in sequence (overlap disagreed)" if resolved else "")
        )
        return qs, [r for r in records if r is not None]

    def _solve_frames(
        self,
        data: NDArray,
        times: NDArray,
        targets: Callable[[int, float], Mapping[str, Any]] | None,
        state: FrameState,
        progress: bool | Callable[[int, int], None],
        first: int = 0,
    ) -> tuple[NDArray, list[FrameRecord]]:
        """Solve frames ``first..`` of ``data`` (n_frames, n_model_markers, 3) in order from
        ``state`` (updated; see :class:`FrameState` for the warm starts)."""
        n = data.shape[0]
        qs = np.zeros((n - first, self.model.n_q))
        records: list[FrameRecord] = []
        report = progress if callable(progress) else (_progress if progress else None)
        for i in range(first, n):
            result, record = self.step(state, i, float(times[i]), data[i], targets(i, float(times[i])) if targets else None)
            qs[i - first] = result.q
            records.append(record)
            if report is not None:
                report(i + 1 - first, n - first)
        if progress is True:
            sys.stderr.write("\n")
        return qs, records

    def step(
        self, state: FrameState, i: int, t: float, positions: NDArray,
        targets: Mapping[str, Any] | None = None, budget_ms: float | None = None,
    ) -> tuple[IKResult, FrameRecord]:
        """Solve one frame and advance ``state``: the unit of the trial loop and of the tracker.

        Args:
            state: the last good postures (updated in place).
            i: frame index (for the record).
            t: time [s].
            positions: (n_model_markers, 3) [m] in ``model.marker_names`` order, NaN = missing.
            targets: explicit task targets of this frame.
            budget_ms: time limit of the solve (fast path only); a frame cut short is flagged
                ``time_budget`` and the next frame still starts from it.
        """
        frame = FrameData(MarkerPositions(self._marker_index, positions), dict(targets or {}), state.q_good)
        t0 = time.perf_counter()
        notes: list[str] = []
        if state.q_good is None:
            q_start = self._root_fit(frame, self.model.default_q())
            notes.append("root_fit")
        elif state.q_before is not None:
            velocity = state.q_good - state.q_before
            if state.still is not None:
                velocity[state.still] = 0.0
            q_start = state.q_good + velocity
            if self.contacts is not None and self.contacts.penetrates(q_start):
                # the extrapolation would start inside an obstacle: start from the last good
                # posture, which is outside (pushing a start back out costs more than the
                # extrapolation saves)
                q_start = state.q_good
        else:
            q_start = state.q_good
        deadline = None if budget_ms is None else t0 + budget_ms * 1e-3
        result = None
        if self._free_solver is not None and self.contacts is not None and self.contacts.far(q_start):
            # every proxy starts farther than the broad phase looks: the frame is solved without the
            # environment (the same path as without a scene), and kept when its solution is still
            # clear (the constraints are then inactive: it is the constrained solution too)
            free = self._solve(frame, q_start, deadline, self._free_solver)
            if not self.contacts.penetrates(free.q, tol=0.0):
                result = free
        if result is None and self._relinearised:
            result, frame = self._solve_settled(frame, q_start, deadline)
        elif result is None:
            result = self._solve(frame, q_start, deadline)
        if self.undo_swaps and self.contacts is None and result.success:
            for _ in range(MAX_SWAPS):
                undone = self._undo_swap(result, positions, targets, state, deadline)
                if undone is None:
                    break
                result, positions, frame, pair = undone
                notes.append(f"swap_undone:{pair[0]},{pair[1]}")
        if self.reject_outliers and self.contacts is None:
            rejected: list[str] = []
            # the worst outlier out, the frame solved again from where it landed, while one is left
            # (one at a time: a gross outlier drags its segment, so that its neighbours look off too)
            for _ in range(MAX_REJECTED):
                bad = self._outliers(result.q, positions)
                if not bad:
                    break
                worst = bad[0]
                positions = positions.copy()
                positions[self.model.marker_names.index(worst)] = np.nan
                frame = FrameData(MarkerPositions(self._marker_index, positions), dict(targets or {}), state.q_good)
                result = self._solve(frame, result.q, deadline)
                rejected.append(worst)
            if rejected:
                notes.append("outliers_rejected:" + ",".join(rejected))
        wall = (time.perf_counter() - t0) * 1e3
        if result.success or "time_budget" in result.flags:
            state.q_before = state.q_good if result.success else None
            state.q_good = result.q
        else:
            state.q_before = None
        record = self._record(i, t, result, positions, wall, self._free, notes, frame)
        state.still = self._unobserved_cache[2] if self._unobserved_cache is not None else None
        return result, record

    def _solve(
        self, frame: FrameData, q_start: NDArray, deadline: float | None,
        solver: LexicographicSolver | HierarchicalGaussNewton | None = None,
    ) -> IKResult:
        solver = solver or self.solver
        if deadline is not None and isinstance(solver, HierarchicalGaussNewton):
            return solver.solve(frame, q_start, budget_ms=(deadline - time.perf_counter()) * 1e3)
        return solver.solve(frame, q_start)

    def _solve_settled(
        self, frame: FrameData, q_start: NDArray, deadline: float | None
    ) -> tuple[IKResult, FrameData]:
        """Solve with the parameterised constraints linearised at the start, then again from each
        solution with them re-taken there, until they agree with the exact constraints at the
        solution (at most :data:`SETTLE_ROUNDS` solves; ``contact_unsettled`` otherwise)."""
        params = {c.name: c.relinearise(q_start, None)[0] for c in self._relinearised}  # type: ignore[misc]
        result, frame, params, settled, iterations = self._settle(frame, params, q_start, deadline, SETTLE_ROUNDS)
        if settled and not (deadline is not None and time.perf_counter() > deadline):
            result, frame, extra = self._without_separating_planes(result, frame, params, deadline)
            iterations += extra
        flags = result.flags if settled else (*result.flags, "contact_unsettled")
        return replace(result, iterations=iterations, flags=flags), frame

    def _settle(
        self, frame: FrameData, params: dict[str, NDArray], q_start: NDArray, deadline: float | None, rounds: int
    ) -> tuple[IKResult, FrameData, dict[str, NDArray], bool, int]:
        """Solve from ``q_start`` with the rows ``params``, re-taking them at each solution until
        they agree with the exact constraints there, at most ``rounds`` solves. Returns (the last
        result, its frame, its rows, whether they settled, the iterations of all the solves)."""
        frame = replace(frame, constraint_parameters=params)
        result = self._solve(frame, q_start, deadline)
        iterations, done = result.iterations, 1
        while True:
            new: dict[str, NDArray] = {}
            settled = True
            for c in self._relinearised:
                new[c.name], ok = c.relinearise(result.q, params[c.name])  # type: ignore[misc]
                settled &= ok
            out_of_time = deadline is not None and time.perf_counter() > deadline
            if settled or done >= rounds or out_of_time:
                return result, frame, params, settled, iterations
            params = new
            frame = replace(frame, constraint_parameters=params)
            result = self._solve(frame, result.q, deadline)
            iterations += result.iterations
            done += 1

    def _without_separating_planes(
        self, result: IKResult, frame: FrameData, params: dict[str, NDArray], deadline: float | None
    ) -> tuple[IKResult, FrameData, int]:
        """A settled frame whose rows hold a pair by its separating plane at an edge or a vertex
        (where the core went into the face beside it during the re-takes) solved again from its
        solution with the closest features' exact rows there, re-taken as before (at most
        :data:`PLANE_RETRY_ROUNDS` solves): the plane is safe, but it excludes the free space
        round the edge, so the markers may be fitted better sliding round it. Kept where that
        settles (no proxy inside the obstacle, the rows exact at its solution) with level 1's
        objective lower; otherwise the frame stays as it was. Returns (result, frame, iterations
        of the extra solves)."""
        if not any(c.conservative is not None and c.conservative(params[c.name]) for c in self._relinearised):
            return result, frame, 0
        fresh = {c.name: c.relinearise(result.q, None)[0] for c in self._relinearised}  # type: ignore[misc]
        again, again_frame, _, settled, iterations = self._settle(frame, fresh, result.q, deadline, PLANE_RETRY_ROUNDS)
        better = again.objectives[0] < result.objectives[0] * (1.0 - 1e-9)
        if settled and again.success and "fallback" not in again.flags and better:
            return again, again_frame, iterations
        return result, frame, iterations

    def _model_markers(self, q: NDArray) -> NDArray:
        """Every model marker at posture q (n_markers, 3) [m]; the last posture's kept (a frame's
        swap test and its record ask for the same one)."""
        key = q.tobytes()
        if self._fk_memo is None or self._fk_memo[0] != key:
            self._fk_memo = (key, self.kin.markers(q))
        return self._fk_memo[1]

    def _fit(self, q: NDArray, measured: NDArray) -> tuple[NDArray[np.bool_], NDArray, list[str]]:
        """(visible, distance, outliers) of the used markers at posture q against ``measured``
        (n_markers, 3) [m]: which are seen, each one's distance to its model marker [m] (NaN where
        missing) and :meth:`_outliers`' list. The last pair's kept: a frame's swap test, its
        outlier rejection and its record ask for the same one."""
        key = (q.tobytes(), measured.tobytes())
        if self._fit_memo is not None and self._fit_memo[0] == key:
            return self._fit_memo[1]
        d = self._model_markers(q)[self._used_idx] - measured[self._used_idx]
        err = np.sqrt(np.einsum("ij,ij->i", d, d))
        vis = ~np.isnan(err)
        fit = (vis, err, self._outliers_of(vis, err))
        self._fit_memo = (key, fit)
        return fit

    def _undo_swap(
        self, result: IKResult, positions: NDArray, targets: Mapping[str, Any] | None, state: FrameState,
        deadline: float | None,
    ) -> tuple[IKResult, NDArray, FrameData, tuple[str, str]] | None:
        """The frame solved again with two labels exchanged, where the data say they were: a used
        marker that is an outlier (:meth:`_outliers`) whose point lies nearer another
        misfit marker's model place, that marker's point nearer the first one's (the two distances
        exchanged less than half the two kept), and the solve with the two exchanged fitting the
        used markers better (their summed squared distances under half). None where no such pair
        is found."""
        visible, err, bad = self._fit(result.q, positions)
        if not bad:
            return None
        at = self._model_markers(result.q)[self._used_idx]
        meas = positions[self._used_idx]
        own = np.where(visible, err, 0.0)
        # partners: the other misfit markers (both labels of an exchanged pair are off their places)
        misfit = np.flatnonzero(own > 0.5 * OUTLIER_MM * 1e-3)
        kept_fit = float(own @ own)
        for a in (self._used.index(name) for name in bad):
            others = misfit[misfit != a]
            if not others.size:
                continue
            crossed = np.linalg.norm(meas[a] - at[others], axis=1) + np.linalg.norm(meas[others] - at[a], axis=1)
            k = int(np.argmin(crossed))
            b = int(others[k])
            if not crossed[k] < 0.5 * (own[a] + own[b]):
                continue
            swapped = positions.copy()
            ia, ib = self._used_idx[a], self._used_idx[b]
            swapped[[ia, ib]] = swapped[[ib, ia]]
            frame = FrameData(MarkerPositions(self._marker_index, swapped), dict(targets or {}), state.q_good)
            again = self._solve(frame, result.q, deadline)
            if not again.success:
                continue
            e = self._fit(again.q, swapped)[1][visible]  # (the record asks the same where it is kept)
            if float(e @ e) < 0.5 * kept_fit:
                return again, swapped, frame, (self._used[a], self._used[b])
        return None

    def _outliers(self, q: NDArray, measured: NDArray) -> list[str]:
        """The used markers far off the model while the others fit (an outlier or a swap): a
        residual above both OUTLIER_MM and OUTLIER_FACTOR times the frame's median; the worst first."""
        return self._fit(q, measured)[2]

    def _outliers_of(self, vis: NDArray[np.bool_], err: NDArray) -> list[str]:
        """:meth:`_outliers` from the used markers' visibility and distances [m], the worst first."""
        idx = np.flatnonzero(vis)
        if idx.size < 4:
            return []
        e_mm = err[idx] * 1e3
        if not float(e_mm.max()) > OUTLIER_MM:
            return []
        limit = max(OUTLIER_MM, OUTLIER_FACTOR * median(e_mm))
        far = np.flatnonzero(e_mm > limit)
        return [self._used[int(idx[k])] for k in far[np.argsort(-e_mm[far], kind="stable")]]

    def _record(
        self, i: int, t: float, result: IKResult, measured: NDArray, wall_ms: float,
        free: NDArray[np.bool_], notes: Sequence[str], frame: FrameData | None = None,
    ) -> FrameRecord:
        vis, err, outliers = self._fit(result.q, measured)
        used_names = self._used
        missing = tuple(m for m, v in zip(used_names, vis) if not v) if not vis.all() else ()
        if vis.any():
            e = err[vis]
            rms, mx = float(np.sqrt(e @ e / e.size)) * 1e3, float(e.max()) * 1e3
            worst = used_names[int(np.flatnonzero(vis)[np.argmax(e)])]
        else:
            rms = mx = float("nan")
            worst = ""
        rows = np.zeros(len(self.model.markers), dtype=bool)
        rows[self._used_idx[vis]] = True
        # the DOF left unobserved change with the visible markers, not with the posture (a
        # posture-dependent rank loss needs a degenerate marker layout): evaluated per pattern
        key = rows.tobytes()
        if self._unobserved_cache is None or self._unobserved_cache[0] != key:
            names = _unobserved(self.kin, result.q, rows, free)
            mask = np.isin(self.model.q_names, names) if names else None
            self._unobserved_cache = (key, names, mask)
        unobserved = self._unobserved_cache[1]
        flags = list(result.flags) + list(notes)
        flags += [f"outlier:{m}" for m in outliers]
        success = result.success
        loose = set(unobserved) - self._held
        if loose:
            flags.append("underdetermined")
        elif unobserved:  # the markers seen leave these free; a hold task kept them near the last frame
            flags.append("held")
        if loose & self._root_coordinates:
            # the markers seen do not place the skeleton in the world: no posture to report
            flags.append("insufficient_markers")
            success = False
        contact = None
        if self.contacts is not None:
            params = frame.constraint_parameters if frame is not None else None
            contact = self.contacts.report(result.q, measured, self.model.marker_names, params)
            if contact.contacts:
                flags.append("contact")
            flags.extend(f"infeasible_contact:{pair}" for pair in contact.infeasible)
        return FrameRecord(
            i, t, result.status, success, result.iterations, wall_ms, result.objectives,
            rms, mx, worst, int(vis.sum()), missing, unobserved,
            # the solvers flag limit_active where active_limits finds any (the same test)
            self.solver.active_limits(result.q) if "limit_active" in result.flags else (),
            tuple(dict.fromkeys(flags)), contact,
        )


#: a marker whose residual exceeds both this [mm] and OUTLIER_FACTOR times the frame's median
#: residual is flagged ``outlier:<marker>`` (a gross detection error, a swapped or mislabelled
#: marker; a model that does not fit its subject raises the median with it)
OUTLIER_MM = 40.0
OUTLIER_FACTOR = 5.0
#: at most this many label exchanges are undone on one frame (``undo_swaps``)
MAX_SWAPS = 2
#: with ``reject_outliers``, at most this many markers are taken out of one frame
MAX_REJECTED = 3


def _unwrap(model: Model, qs: NDArray) -> NDArray:
    """Make full-turn rotational coordinates continuous across frames (removes 2*pi jumps).

    Only coordinates whose range spans a full turn can wrap; the IK leaves them unbounded.
    """
    if len(qs) < 2:
        return qs
    out = qs.copy()
    for j, name in enumerate(model.q_names):
        c = model.coordinate(name)
        if c.is_rotational and c.range[1] - c.range[0] >= 2 * np.pi - 1e-6:
            out[:, j] = np.unwrap(out[:, j])
    return out


def _progress(done: int, total: int) -> None:
    width = 30
    filled = int(width * done / max(total, 1))
    if done != total and filled == int(width * (done - 1) / max(total, 1)):
        return  # redraw only when the bar grows
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} frames")
    sys.stderr.flush()


def reconstruct(
    model: Model,
    trajectories: MarkerTrajectories,
    hierarchy: Hierarchy | None = None,
    settings: IpoptSettings | None = None,
    method: Method = "gauss-newton",
    environment: Environment | None = None,
    **options: Any,
) -> Reconstruction:
    """Reconstruct a trial in one call (see :meth:`TrialReconstructor.run` for ``options``).

    ``environment``: obstacles the body's proxies stay out of (:class:`casmocap.collision.Environment`,
    e.g. ``Environment(load_scene("scene.toml"), load_proxies("proxies.toml", model))``).
    """
    return TrialReconstructor(model, hierarchy, settings, method, environment=environment).run(trajectories, **options)
