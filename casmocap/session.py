"""One IK run from files: model, markers, optional OpenSim setup or hierarchy TOML -> .mot + records.

This is what ``casmocap ik`` does, usable from Python::

    from casmocap.session import IKRun, run_ik
    summary = run_ik(IKRun(markers="walk.trc", model="subject.osim", output="walk.mot"))

With an OpenSim setup, the marker file, marker weights, coordinate tasks, time range and output
name come from the setup; explicit values override them. The OpenSim setup maps to one level (its
weighted marker and coordinate tasks) plus level 0.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Collection, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from casmocap.errors import CasmocapError, MarkerError
from casmocap.hierarchy import (
    Hierarchy,
    default_marker_hierarchy,
    load_hierarchy,
    pelvis_feet_hierarchy,
    single_level,
)
from casmocap.ik.gauss_newton import GaussNewtonSettings
from casmocap.ik.lexicographic import IpoptSettings
from casmocap.io import read_markers, write_motion
from casmocap.io.atomic import atomic_outputs
from casmocap.io.opensim_setup import (
    CoordinateValueType,
    IKCoordinateTask,
    IKMarkerTask,
    IKSetup,
    read_ik_setup,
)
from casmocap.io.records import write_rows_csv
from casmocap.model.loading import load_model
from casmocap.model.model import Model
from casmocap.reconstruct import Reconstruction, TrialReconstructor
from casmocap.tasks import CoordinateTask


@dataclass(frozen=True)
class IKRun:
    """What to run. Paths may be str or Path; ``None`` means: from the setup, or the default."""

    markers: str | Path | None = None
    model: str | Path | None = None
    setup: str | Path | None = None
    hierarchy: str | Path | None = None
    start: float | None = None
    end: float | None = None
    units: str | None = None
    axes: str | None = None
    isolate_c3d: bool = True
    relabel: bool = False
    reject_outliers: bool = False
    output: str | Path | None = None
    single_level: bool = False
    pelvis_feet: bool = False
    codegen: bool = False
    method: str = "gauss-newton"
    hessian: str | None = None
    jobs: int = 1
    environment: str | Path | None = None
    proxies: str | Path | None = None
    self_collision: bool = False


#: the IKRun fields that decide the solution (not where the files are, nor --jobs: chunks give the
#: sequential solve)
_SOLVE_FIELDS = ("start", "end", "units", "axes", "relabel", "reject_outliers", "single_level", "pelvis_feet",
                 "codegen", "method", "hessian", "self_collision")


def solve_settings(run: IKRun, hierarchy: Hierarchy) -> dict[str, Any]:
    """What decided a solve, as written in the header of the .mot it makes (key ``casmocap``,
    JSON): the casmocap version, the run's solver settings, the hierarchy (its levels' tasks and
    tolerances) and the names of the hierarchy, setup, scene and proxies files."""
    from casmocap import __version__

    out: dict[str, Any] = {"version": __version__}
    out.update({f: getattr(run, f) for f in _SOLVE_FIELDS})
    for f in ("setup", "hierarchy", "environment", "proxies"):
        value = getattr(run, f)
        out[f] = Path(value).name if value is not None else None
    out["levels"] = [{"name": level.name, "tasks": [t.name for t in level.tasks],
                      "absolute_tolerance": level.absolute_tolerance, "relative_tolerance": level.relative_tolerance}
                     for level in hierarchy.levels]
    return out


@dataclass(frozen=True)
class IKSummary:
    output: Path
    records_file: Path
    reconstruction: Reconstruction
    model: Model
    hierarchy: Hierarchy

    def lines(self) -> Iterator[str]:
        rec = self.reconstruction.records
        ok = sum(r.success for r in rec)
        walls = np.array([r.wall_ms for r in rec]) if rec else np.zeros(1)
        rms = np.array([r.marker_rms_mm for r in rec]) if rec else np.zeros(1)
        yield f"wrote {self.output} and {self.records_file}"
        yield (
            f"{len(rec)} frames, {ok} solved ({100 * ok / max(len(rec), 1):.1f} %), "
            f"{len(self.hierarchy.levels)} level(s); median {np.median(walls):.2f} ms/frame; "
            f"marker RMS median {np.nanmedian(rms):.2f} mm"
        )
        if self.reconstruction.model_markers_absent:
            yield f"model markers absent from the data: {', '.join(self.reconstruction.model_markers_absent)}"
        if self.reconstruction.data_markers_unused:
            yield f"data markers not used: {', '.join(self.reconstruction.data_markers_unused)}"
        yield from self.reconstruction.notes
        yield from (f"model: {n}" for n in self.model.notes)
        contact = [r for r in rec if r.contact is not None]
        if contact:
            in_contact = sum(bool(r.contact.contacts) for r in contact if r.contact is not None)
            worst = min(r.contact.min_clearance_mm for r in contact if r.contact is not None)
            inside = sum(bool(r.contact.markers_inside) for r in contact if r.contact is not None)
            yield (f"environment: {in_contact} frames in contact, smallest clearance {worst:.4f} mm, "
                   f"{inside} frames with markers inside an obstacle")
        failed = [r.frame for r in rec if not r.success]
        if failed:
            yield f"frames flagged failed: {failed[:20]}{' ...' if len(failed) > 20 else ''}"


def hierarchy_from_setup(model: Model, setup: IKSetup) -> Hierarchy:
    """One level with the setup's applied marker and coordinate tasks (OpenSim's objective).

    Marker tasks for markers the model lacks are dropped (OpenSim does the same); coordinate tasks
    on coupled or unknown coordinates are dropped too.
    """
    return hierarchy_from_tasks(model, setup.marker_tasks, setup.coordinate_tasks, setup.source)


def hierarchy_from_tasks(
    model: Model, marker_tasks: Sequence[IKMarkerTask], coordinate_tasks_in: Sequence[IKCoordinateTask],
    source: Path | str, markers: Collection[str] | None = None,
) -> Hierarchy:
    """One level with the applied marker and coordinate tasks of an OpenSim task set (an IK setup's
    or a scale setup's marker placer), restricted to the markers the model has (and ``markers``,
    those of the data, when given)."""
    marker_weights = {
        task.name: float(task.weight)
        for task in marker_tasks
        if task.apply and task.weight > 0 and task.name in model.marker_names and (markers is None or task.name in markers)
    }
    coordinate_tasks = []
    for task in coordinate_tasks_in:
        if not (task.apply and task.weight > 0) or task.name not in model.q_names:
            continue
        if task.value_type is CoordinateValueType.FROM_FILE:
            raise CasmocapError(
                f"{source}: coordinate task '{task.name}' takes its values from a file, which "
                "is not supported yet; set value_type to default_value or manual_value"
            )
        value = task.value if task.value_type is CoordinateValueType.MANUAL_VALUE else None
        coordinate_tasks.append(
            CoordinateTask(f"coordinate_{task.name}", task.name, value, float(task.weight))
        )
    if not marker_weights:
        raise CasmocapError(f"{source}: the task set applies no marker task that the model (and the data) have")
    return single_level(model, tuple(marker_weights), marker_weights, coordinate_tasks)


def _check_window(start: float | None, end: float | None, trajectories, source: object) -> None:
    """A time window that selects frames of the trial, or a typed error before any work."""
    for label, value in (("start", start), ("end", end)):
        if value is not None and not np.isfinite(value):
            raise CasmocapError(f"--{label} {value}: not a finite time [s]")
    if start is not None and end is not None and start > end:
        raise CasmocapError(f"--start {start} is after --end {end}: give start <= end [s]")
    times = trajectories.times
    if not len(times):
        raise CasmocapError(f"{source}: the trial has no frames")
    lo, hi = float(times[0]), float(times[-1])
    if trajectories.slice_time(start, end).n_frames == 0:
        raise CasmocapError(f"the window [{start if start is not None else lo}, {end if end is not None else hi}] s selects "
                            f"no frame of {source}, whose frames run from {lo:g} to {hi:g} s")


def run_ik(
    run: IKRun, *, progress: bool | Callable[[int, int], None] = True, settings: IpoptSettings | None = None
) -> IKSummary:
    """Load, reconstruct and write one trial. Returns a summary; raises typed errors on bad input.

    ``progress``: a bar on stderr, or a function of (frames done, frames in all) (see
    :meth:`casmocap.reconstruct.TrialReconstructor.run`)."""
    setup = read_ik_setup(run.setup) if run.setup is not None else None
    model_spec = run.model or (setup.model_file if setup is not None else None)
    marker_spec = run.markers or (setup.marker_file if setup is not None else None)
    if model_spec is None:
        raise CasmocapError("no model: give --model or a setup that names one")
    if marker_spec is None:
        raise CasmocapError("no marker file: give MARKERS or a setup that names one")
    model = load_model(model_spec)
    read_options: dict[str, str] = {}
    if run.units is not None:
        read_options["units"] = run.units
    if run.axes is not None:
        read_options["axes"] = run.axes
    isolate = run.isolate_c3d and Path(marker_spec).suffix.lower() == ".c3d"
    trajectories = read_markers(marker_spec, **read_options, **({"isolate": True} if isolate else {}))
    relabel_notes: list[str] = []
    if run.relabel:  # labels from the skeleton's prediction, frame by frame (casmocap.labelling)
        from casmocap.labelling import relabel

        labelling = relabel(model, trajectories)
        trajectories = labelling.trajectories
        frames = labelling.frames_changed
        if frames:
            pairs = sorted({f"{a}<-{b}" for c in labelling.changed for a, b in c})
            relabel_notes.append(f"relabelled {len(frames)} frames (first {frames[0]}, last {frames[-1]}): "
                                 f"{', '.join(pairs[:8])}{' ...' if len(pairs) > 8 else ''}")
        else:
            relabel_notes.append("relabelling changed no label")
    shared = [m for m in model.marker_names if m in trajectories.names]
    if not shared and run.hierarchy is None and setup is None:
        raise MarkerError(
            f"{marker_spec}: no marker name is shared with model '{model.name}' (data: "
            f"{', '.join(trajectories.names[:6])}{', ...' if len(trajectories.names) > 6 else ''}; model: "
            f"{', '.join(model.marker_names[:6])}{', ...' if len(model.marker_names) > 6 else ''}): "
            "is it this model's marker set? rename the markers or use the matching model",
            markers=(),
        )
    if run.hierarchy is not None:
        hierarchy = load_hierarchy(run.hierarchy, model)
    elif setup is not None:
        hierarchy = hierarchy_from_setup(model, setup)
    elif run.single_level:
        hierarchy = single_level(model, [m for m in model.marker_names if m in trajectories.names])
    elif run.pelvis_feet:
        hierarchy = pelvis_feet_hierarchy(model, [m for m in model.marker_names if m in trajectories.names])
    else:
        hierarchy = default_marker_hierarchy(model, [m for m in model.marker_names if m in trajectories.names])
    environment = None
    if run.environment is not None:  # non-penetration of the body's proxies, in level 0
        from casmocap.collision import Environment, load_proxies, load_scene

        extra = load_proxies(run.proxies, model) if run.proxies is not None else ()
        environment = Environment(load_scene(run.environment), extra, self_collision=run.self_collision)
    elif run.self_collision:
        from casmocap.collision import Environment, Scene, load_proxies

        extra = load_proxies(run.proxies, model) if run.proxies is not None else ()
        environment = Environment(Scene(()), extra, self_collision=True)
    elif run.proxies is not None:
        raise CasmocapError("--proxies without --environment or --self-collision: the proxies keep the body "
                            "out of a scene or of itself; give one")
    start, end = run.start, run.end
    if setup is not None:
        lo, hi = setup.time_range
        start = (lo if np.isfinite(lo) else None) if start is None else start
        end = (hi if np.isfinite(hi) else None) if end is None else end
    _check_window(start, end, trajectories, marker_spec)
    from_setup = run.output is None and setup is not None and setup.output_motion_file is not None
    output = run.output or (setup.output_motion_file if setup is not None else None)
    output = Path(output) if output is not None else Path(marker_spec).with_suffix(".mot")
    if from_setup and not output.parent.exists():
        output.parent.mkdir(parents=True)  # as OpenSim does with a setup's folders
    if not output.parent.is_dir():  # before the solve, not after it
        raise CasmocapError(f"output folder {output.parent} does not exist: create it or choose another -o")
    if not os.access(output.parent, os.W_OK):
        raise CasmocapError(f"output folder {output.parent} is not writable: choose another -o")
    st = settings or IpoptSettings()
    if run.codegen and run.method == "ipopt":  # the fast path compiles its own functions
        st = replace(st, codegen=True)
    if run.hessian is not None:
        if run.hessian not in ("exact", "gauss-newton"):
            raise CasmocapError(f"unknown Hessian '{run.hessian}': use exact or gauss-newton")
        st = replace(st, hessian=run.hessian)  # type: ignore[arg-type]
    gn = GaussNewtonSettings(codegen=run.codegen)
    if run.method not in ("ipopt", "gauss-newton"):
        raise CasmocapError(f"unknown method '{run.method}': use ipopt or gauss-newton")
    reconstructor = TrialReconstructor(model, hierarchy, st, run.method, gn, environment,  # type: ignore[arg-type]
                                       reject_outliers=run.reject_outliers)
    if run.jobs < 1:
        raise CasmocapError(f"--jobs {run.jobs}: give a number of processes >= 1")
    bar = progress if callable(progress) or run.jobs == 1 else False  # no bar over parallel chunks
    recon = reconstructor.run(trajectories, start=start, end=end, progress=bar, jobs=run.jobs)
    motion = replace(recon.motion, source=str(output))
    records_file = output.with_name(output.stem + ".frames.csv")
    with atomic_outputs([output, records_file]) as (tmp_motion, tmp_records):  # written as a pair
        write_motion(tmp_motion, motion, rotational=model, info=[("casmocap", json.dumps(solve_settings(run, hierarchy)))])
        write_rows_csv(tmp_records, [r.as_row() for r in recon.records])
    if relabel_notes:
        recon = replace(recon, notes=tuple(recon.notes) + tuple(relabel_notes))
    return IKSummary(output, records_file, recon, model, hierarchy)
