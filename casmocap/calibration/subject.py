"""A subject model from an OpenSim Scale setup: scale, place the markers, write, report."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from casmocap.calibration.joint_fit import JointFit
from casmocap.calibration.osim_subject import write_subject_osim
from casmocap.calibration.placement import MarkerPlacement, place_markers
from casmocap.calibration.scaling import ScaleFactors, merge_markers, scale_factors, scale_model
from casmocap.errors import FileFormatError, MarkerError
from casmocap.io import read_markers
from casmocap.io.atomic import write_text_atomic
from casmocap.io.opensim_scale import ScaleSetup, read_marker_set, read_scale_setup
from casmocap.model.model import Model
from casmocap.model.osim import load_osim
from casmocap.motion import MarkerTrajectories

#: a segment scaled by more than this fraction either way is reported
SCALE_WARNING = 0.30
#: a marker moved farther than this by the placement is reported [mm]
MOVE_WARNING_MM = 30.0
#: a static pose where most markers are farther than this from the model's is reported [mm]
FAR_POSE_MM = 100.0
#: a coordinate that moves less than this over a trial counts as moving this much when frames are
#: spread over the range of motion (its noise does not choose frames) [rad or m]
ROM_FLOOR = np.radians(5.0)


def spread_over_range(q: NDArray, n: int, rotational: NDArray[np.bool_]) -> NDArray[np.intp]:
    """``n`` frame indices of a trial spread over its range of motion, from its postures ``q``
    (n_frames, n_q): farthest-point sampling (each frame the one farthest from those chosen)
    on the rotational coordinates, each scaled by its range over the trial (at least
    :data:`ROM_FLOOR`), from the frame nearest the trial's median posture. Evenly spaced frames of
    a walk sample its mid-stance often and its extremes (toe-off, full knee flexion) seldom; the
    joints' extremes are where the markers determine the joint geometry best. Frames with a NaN
    coordinate (unsolved) are not chosen; the indices come sorted."""
    x = np.asarray(q, dtype=float)[:, rotational]
    ok = np.flatnonzero(np.isfinite(x).all(axis=1))
    if ok.size <= n:
        return ok
    x = x[ok]
    span = np.maximum(x.max(axis=0) - x.min(axis=0), ROM_FLOOR)
    x = (x - np.median(x, axis=0)) / span
    chosen = [int(np.argmin(np.einsum("ij,ij->i", x, x)))]
    d = np.linalg.norm(x - x[chosen[0]], axis=1)
    while len(chosen) < n:
        k = int(np.argmax(d))
        chosen.append(k)
        d = np.minimum(d, np.linalg.norm(x - x[k], axis=1))
    return np.sort(ok[chosen])


@dataclass(frozen=True)
class SubjectCalibration:
    """What :func:`calibrate_from_setup` did.

    Attributes:
        setup: the setup, or None for a calibration from movement trials alone.
        model: the subject model (scaled, markers placed).
        factors: the scale factors and their measurements.
        placement: the marker placement, or None where the setup does not place markers.
        fit: the joint fit that refined the model, or None.
        functional: the functional joint centres used (per trial and joint: method, frames, the
            centre fit's residual, the fitted model's distance from them [mm]).
        height: (the subject's height, the generic model's) [m] where a height prior was used.
        output: the subject model file written, or None.
        warnings: segments scaled beyond +-30 %, markers moved more than 30 mm, dropped measurements,
            what the scaling ignored.
    """

    setup: ScaleSetup | None
    model: Model
    factors: ScaleFactors
    placement: MarkerPlacement | None
    output: Path | None
    warnings: tuple[str, ...] = field(default=())
    fit: JointFit | None = None
    functional: tuple[dict, ...] = ()
    height: tuple[float, float] | None = None

    def report(self) -> dict:
        """The report as JSON-able data."""
        p = self.placement
        return {
            "setup": None if self.setup is None else str(self.setup.source),
            "subject": self.model.name,
            "mass_kg": float(sum(b.mass for b in self.model.bodies)),
            "output": None if self.output is None else str(self.output),
            "scale_factors": {b: [float(x) for x in f] for b, f in self.factors.bodies.items()},
            "measurements": measurements_report(self.factors),
            "placement": None if p is None else {
                "frames": list(p.frames),
                "static_pose": dict(zip(self.model.q_names, (float(v) for v in p.q))),
                "marker_moved_mm": p.moved_mm,
                "marker_residual_mm_before_move": p.residual_mm,
                "unmoved": p.unmoved,
                "solve": {"success": bool(p.solve.records[0].success), "iterations": int(p.solve.records[0].iterations),
                          "flags": list(p.solve.records[0].flags)},
            },
            "joint_fit": None if self.fit is None else {
                "frames": list(self.fit.frames), "status": self.fit.status, "iterations": self.fit.iterations,
                "marker_rms_mm": {"start": self.fit.start_marker_rms_mm, "fitted": self.fit.marker_rms_mm},
                "scale_factors": {b: [float(x) for x in f] for b, f in self.fit.factors.items()},
            },
            "functional_centres": list(self.functional),
            "height_prior": None if self.height is None else {
                "subject_m": self.height[0], "generic_m": self.height[1], "ratio": self.height[0] / self.height[1]},
            "warnings": list(self.warnings),
        }

    def lines(self) -> list[str]:
        """A human-readable summary."""
        out = [f"subject {self.model.name}: {len(self.factors.bodies)} bodies, mass "
               f"{sum(b.mass for b in self.model.bodies):.2f} kg"]
        for m in self.factors.measurements:
            out.append(f"  measurement {m.name}: " + (f"dropped ({m.dropped})" if m.dropped else f"{m.factor:.4f}"))
        p = self.placement
        if p is not None:
            moved = sorted(p.moved_mm.items(), key=lambda kv: -kv[1])
            rms = float(np.sqrt(np.mean(np.square(list(p.residual_mm.values()))))) if p.residual_mm else 0.0
            out.append(f"  markers placed: {len(p.moved_mm)} moved (largest {moved[0][0]} {moved[0][1]:.1f} mm), "
                       f"static-pose marker RMS before the move {rms:.1f} mm" if moved else "  no marker moved")
        if self.fit is not None:
            out.append(f"  joint fit on {len(self.fit.frames)} frames: marker RMS {self.fit.start_marker_rms_mm:.2f} -> "
                       f"{self.fit.marker_rms_mm:.2f} mm ({self.fit.status}, {self.fit.iterations} iterations)")
        for c in self.functional:
            dist = c.get("model_distance_mm")
            out.append(f"  functional centre of {c['joint']} ({c['method']}) on {Path(c['trial']).name}: {c['frames']} frames, "
                       f"fit residual {c['fit_rms_mm']:.2f} mm" + ("" if dist is None else f", fitted model {dist:.2f} mm from it"))
        if self.height is not None:
            out.append(f"  height prior: {self.height[0]:.3f} m against the generic model's {self.height[1]:.3f} m "
                       f"(every body's scale factors drawn toward {self.height[0] / self.height[1]:.4f})")
        out += [f"  warning: {w}" for w in self.warnings]
        if self.output is not None:
            out.append(f"wrote {self.output}")
        return out


def _check_marker_set(setup: ScaleSetup, model: Model, trial: Callable[[Path], MarkerTrajectories]) -> None:
    """Refuse marker files that share no marker with the model (the wrong marker set)."""
    files = {f for f in (setup.scaler.marker_file if setup.scaler.apply else None,
                         setup.placer.marker_file if setup.placer.apply else None) if f is not None}
    for path in files:
        names = set(trial(path).names)
        common = names & set(model.marker_names)
        if not common:
            raise MarkerError(
                f"{path}: none of its {len(names)} markers is on model '{model.name}' (model markers: "
                f"{', '.join(model.marker_names[:6])}...): is it this model's marker set? Give the setup a "
                "<marker_set_file> with the trial's markers",
                markers=(),
            )


def generic_model(setup: ScaleSetup, model_path: str | Path | None = None) -> tuple[Path, Model]:
    """(path, model) of a setup's generic model (``model_path`` overriding the setup's), with the
    setup's marker set merged onto it.

    Raises:
        FileFormatError: the setup names no model and none is given.
    """
    path = Path(model_path) if model_path is not None else setup.model_file
    if path is None:
        raise FileFormatError(setup.source, "the setup names no model file: pass the generic model (--model)")
    model = load_osim(path)
    if setup.marker_set_file is not None:
        model = merge_markers(model, read_marker_set(setup.marker_set_file, model))
    return path, model


def measurements_report(factors: ScaleFactors) -> list[dict]:
    """Every measurement of ``factors`` as JSON-able data: its factor or why it was dropped, and its
    marker pairs' lengths."""
    return [
        {"name": m.name, "factor": None if m.dropped else m.factor, "dropped": m.dropped,
         "pairs": [{"markers": [q.first, q.second], "model_m": q.model_length,
                    "experimental_m": q.experimental_length, "frames": q.frames} for q in m.pairs]}
        for m in factors.measurements
    ]


def default_output(setup: ScaleSetup) -> Path | None:
    """Where OpenSim writes the subject model of ``setup``: its marker placer's output model where
    it places markers, else its scaler's."""
    if setup.placer.apply and setup.placer.output_model_file is not None:
        return setup.placer.output_model_file
    return setup.scaler.output_model_file


def calibrate_from_setup(
    setup_path: str | Path, *, model_path: str | Path | None = None, output: str | Path | None = None,
    report: str | Path | None = None, refine_on: str | Path | None = None, refine_frames: int = 12,
) -> SubjectCalibration:
    """Do what OpenSim's ScaleTool does with a setup: scale the generic model (its ModelScaler),
    place the markers (its MarkerPlacer), write the subject model; ``model_path`` and ``output``
    override the setup's (else the placer's output model, else the scaler's).

    With ``refine_on`` (a movement trial), the result then starts the joint fit of scales, marker
    offsets and the postures of ``refine_frames`` frames spread over that trial
    (:func:`casmocap.calibration.joint_fit.fit_scales_and_offsets`), and the fitted model is the one
    written.

    Raises:
        FileFormatError: the setup names no model and none is given; a marker file is needed and
            absent.
    """
    setup = read_scale_setup(setup_path)
    generic_path, model = generic_model(setup, model_path)
    scaler, placer = setup.scaler, setup.placer
    trials: dict[Path, MarkerTrajectories] = {}

    def trial(path: Path) -> MarkerTrajectories:
        if path not in trials:
            trials[path] = read_markers(path)
        return trials[path]

    _check_marker_set(setup, model, trial)
    factors = ScaleFactors({b.name: np.ones(3) for b in model.bodies})
    if scaler.apply:
        markers = None
        if "measurements" in scaler.scaling_order:
            if scaler.marker_file is None:
                raise FileFormatError(setup.source, "its measurements need a <marker_file>")
            markers = trial(scaler.marker_file)
        factors = scale_factors(model, scaler, markers)
    subject = scale_model(model, factors.bodies, mass=None if setup.mass == -1.0 else setup.mass,
                          preserve_mass_distribution=scaler.preserve_mass_distribution, name=setup.name)
    placement = None
    if placer.apply:
        if placer.marker_file is None:
            raise FileFormatError(setup.source, "its marker placer needs a <marker_file>")
        placement = place_markers(subject, trial(placer.marker_file), placer)
        subject = placement.model
    warnings = [f"measurement '{m.name}' dropped: {m.dropped}" for m in factors.dropped] + list(factors.notes)
    for body, f in factors.bodies.items():
        if np.any(np.abs(f - 1.0) > SCALE_WARNING):
            warnings.append(f"body '{body}' scaled by {', '.join(f'{x:.3f}' for x in f)} (beyond +-{SCALE_WARNING:.0%})")
    if placement is not None:
        warnings += [f"marker '{n}' moved {d:.1f} mm" for n, d in placement.moved_mm.items() if d > MOVE_WARNING_MM]
        record = placement.solve.records[0]
        if not record.success:
            warnings.append(f"the static pose's IK did not converge (flags {', '.join(record.flags)}): check the static trial")
        far = [n for n, d in placement.residual_mm.items() if d > FAR_POSE_MM]
        if len(far) > len(placement.residual_mm) // 2:
            warnings.append(f"the static trial is far from any posture of the scaled model ({len(far)} of "
                            f"{len(placement.residual_mm)} markers over {FAR_POSE_MM:.0f} mm away at the static pose): "
                            "a wrong time range, or a trial that is not of this subject?")
    target = Path(output) if output is not None else default_output(setup)
    fit = None
    written_factors = factors.bodies
    if refine_on is not None:
        from casmocap.calibration.joint_fit import fit_scales_and_offsets
        from casmocap.hierarchy import single_level
        from casmocap.reconstruct import TrialReconstructor

        movement = trial(Path(refine_on))
        frames = np.unique(np.linspace(0, len(movement.times) - 1, max(refine_frames, 1)).round().astype(int))
        chosen = MarkerTrajectories(movement.names, movement.times[frames], movement.positions[frames], source=movement.source)
        tracked = tuple(m for m in subject.marker_names if m in movement.names)
        if not tracked:
            raise MarkerError(f"{refine_on}: none of its markers is on the subject model", markers=())
        start_q = np.asarray(TrialReconstructor(subject, single_level(subject, tracked)).run(chosen).q)
        fit = fit_scales_and_offsets(model, subject, factors.bodies, movement, start_q, frames.tolist())
        subject, written_factors = fit.model, fit.factors
        for body, f in fit.factors.items():
            if np.any(np.abs(f - 1.0) > SCALE_WARNING):
                warnings.append(f"joint fit: body '{body}' scaled by {', '.join(f'{x:.3f}' for x in np.unique(f))} (beyond +-{SCALE_WARNING:.0%})")
    if target is not None:
        write_subject_osim(generic_path, target, subject, written_factors, name=setup.name)
    result = SubjectCalibration(setup, subject, factors, placement, target, tuple(warnings), fit)
    if report is not None:
        write_text_atomic(report, json.dumps(result.report(), indent=1) + "\n")
    return result


def calibrate_from_trials(
    model_path: str | Path, trials: Sequence[str | Path], *, frames: int = 12, mass: float | None = None,
    name: str | None = None, output: str | Path | None = None, report: str | Path | None = None,
    static: str | Path | None = None, functional: Sequence[str] = (), functional_method: str = "score",
    per_axis: Sequence[str] | bool = True, selection: str = "range", height: float | None = None,
    generic_height: float | None = None,
) -> SubjectCalibration:
    """A subject model from a generic model and movement trials alone, no Scale setup: the joint
    fit of scales, marker offsets and the postures of ``frames`` frames spread over each trial,
    started from the generic model (every factor 1, markers at their generic places, IK postures).

    Args:
        static: a static trial whose frames (3 of them, spread) join the fit.
        functional: joints (e.g. ``hip_r``) whose centres are found functionally
            (:mod:`casmocap.calibration.functional`) on every trial that moves them enough, and
            held in the fit: the model's joint centre is fitted to them like a marker held at
            the joint (``JointFitSettings.held``). A trial that does not determine a centre is
            skipped for it (a warning); no trial determining it is an error.
        functional_method: ``score`` or ``sphere``.
        per_axis: body groups scaled per axis (``JointFitSettings.per_axis``; True, the default:
            all; ``()``: one uniform factor per body). Per axis measured better on the Arnold2013
            subjects: coordinates 1.6-2.1 deg RMS against 2.5-2.7 deg uniform, segment lengths
            within 1 % against 2.4-4.5 % (BENCHMARKS.md section 8).
        selection: how a movement trial's frames are chosen: ``range`` (the default: spread over
            its range of motion, :func:`spread_over_range`, from IK of every frame on the generic
            model) or ``even`` (evenly spaced in time). A static trial's are evenly spaced.
        height: the subject's standing height [m], with ``generic_height``, the generic model's
            (its documentation states it; a model file has no such field): every body's scale
            factors start from, and are drawn toward (``JointFitSettings.scale_prior``),
            ``height / generic_height`` instead of 1. The markers still decide every body they
            measure (the pull is weak against them); a body no marker measures (hands without
            hand markers, a head without head markers) is scaled with the subject's stature
            instead of staying generic. A model without mesh geometry has no vertex to measure
            its own height from (AddBiomechanics measures the skeleton's meshes, Werling et al.
            2023), hence the generic height as an input.

    Raises:
        MarkerError: no trial shares a marker with the model; a functional joint's body has
            fewer than 3 markers in the data.
        FunctionalJointError: no trial determines a functional centre.
        ValueError: no trial, a mass or height that is not positive, a height without the generic
            model's.
    """
    from casmocap.calibration.functional import (
        CENTRE_SUFFIX,
        FunctionalJointError,
        centre_marker,
        model_joint_centre,
        with_centre,
    )
    from casmocap.calibration.joint_fit import JointFitSettings, fit_scales_and_offsets
    from casmocap.hierarchy import single_level
    from casmocap.kinematics import Kinematics
    from casmocap.reconstruct import TrialReconstructor

    if not trials and static is None:
        raise ValueError("give at least one movement trial or a static trial")
    if mass is not None and not mass > 0:
        raise ValueError(f"subject mass must be > 0 kg, got {mass}")
    if selection not in ("range", "even"):
        raise ValueError(f"frame selection '{selection}': use 'range' or 'even'")
    for label, value in (("subject height", height), ("generic model height", generic_height)):
        if value is not None and not (np.isfinite(value) and value > 0):
            raise ValueError(f"{label} must be > 0 m, got {value}")
    if (height is None) != (generic_height is None):
        raise ValueError("a height prior needs both the subject's height and the generic model's standing height "
                         "(e.g. the model's documentation: OpenSim's Gait2392 and Gait2354 represent a 1.80 m subject)")
    generic_path = Path(model_path)
    generic = load_osim(generic_path)
    fitted = merge_markers(generic, tuple(centre_marker(generic, j) for j in functional)) if functional else generic
    names = fitted.marker_names
    blocks: list[NDArray] = []
    times: list[NDArray] = []
    warnings: list[str] = []
    centres: list[dict] = []
    determined: dict[str, list[str]] = {j: [] for j in functional}
    sources = [(Path(p), frames, selection) for p in trials] + (
        [(Path(static), min(frames, 3), "even")] if static is not None else [])
    rotational = np.array([fitted.coordinate(c).is_rotational for c in fitted.q_names])
    for path, n_frames, how in sources:
        movement = read_markers(path)
        common = [n for n in names if n in movement.names]
        if not common:
            raise MarkerError(f"{path}: none of its markers is on model '{generic.name}': is it this model's marker set?",
                              markers=())
        for joint in functional:
            try:
                centre = model_joint_centre(generic, movement, joint, method=functional_method)
            except FunctionalJointError as exc:
                warnings.append(f"{path.name}: no functional centre of '{joint}': {exc}")
                determined[joint].append(f"{path.name}: {exc}")
                continue
            movement = with_centre(movement, centre)
            centres.append({"trial": str(path), "joint": joint, "method": centre.method, "frames": centre.frames,
                            "fit_rms_mm": centre.rms_mm, "condition": centre.condition})
        if how == "range" and len(movement.times) > n_frames:
            seen = [n for n in names if n in movement.names]
            q_all = TrialReconstructor(fitted, single_level(fitted, seen)).run(movement).q
            idx = spread_over_range(np.asarray(q_all), max(n_frames, 1), rotational)
        else:
            idx = np.unique(np.linspace(0, len(movement.times) - 1, max(n_frames, 1)).round().astype(int))
        block = np.full((idx.size, len(names), 3), np.nan)
        column = {n: i for i, n in enumerate(movement.names)}
        for j, n in enumerate(names):
            if n in column:
                block[:, j] = movement.positions[idx, column[n]]
        blocks.append(block)
        times.append(movement.times[idx] - movement.times[0] + (times[-1][-1] + 1.0 if times else 0.0))
    undetermined = [j for j in functional if not any(c["joint"] == j for c in centres)]
    if undetermined:
        reasons = "; ".join(r for j in undetermined for r in determined[j])
        raise FunctionalJointError(f"no trial determines the functional centre of {', '.join(undetermined)}: {reasons}",
                                   joint=undetermined[0])
    data = MarkerTrajectories(names, np.concatenate(times), np.concatenate(blocks))
    tracked = tuple(n for n in names if np.isfinite(data.positions[:, names.index(n)]).all(axis=1).any())
    start_q = np.asarray(TrialReconstructor(fitted, single_level(fitted, tracked)).run(data).q)
    virtual = tuple(n for n in names if n.endswith(CENTRE_SUFFIX))
    start, start_factors = fitted, {}
    if height is not None and generic_height is not None:
        start_factors = {b.name: np.full(3, height / generic_height) for b in fitted.bodies}
        start = scale_model(fitted, start_factors)
    fit = fit_scales_and_offsets(fitted, start, start_factors, data, start_q, list(range(len(data.times))),
                                 settings=JointFitSettings(held=virtual, per_axis=per_axis if isinstance(per_axis, bool)
                                                           else tuple(per_axis)))
    if virtual:  # how far the fitted model's joint centres are from the functional ones
        kin = Kinematics(fit.model)
        rows = [fit.model.marker_names.index(n) for n in virtual]
        for n, row in zip(virtual, rows):
            d = [np.linalg.norm(kin.markers(q)[row] - data.positions[k, names.index(n)]) for k, q in enumerate(fit.q)]
            d = [x for x in d if np.isfinite(x)]
            for c in centres:
                if c["joint"] + CENTRE_SUFFIX == n:
                    c["model_distance_mm"] = float(np.sqrt(np.mean(np.square(d)))) * 1e3 if d else None
    subject = fit.model.with_markers([m for m in fit.model.markers if m.name not in virtual])
    if mass is not None:
        ratio = mass / max(sum(b.mass for b in subject.bodies), 1e-300)
        subject = replace(subject, bodies=tuple(replace(b, mass=b.mass * ratio,
                                                        inertia=None if b.inertia is None else b.inertia * ratio)
                                                for b in subject.bodies))
    subject = replace(subject, name=name or subject.name)
    factors = ScaleFactors(fit.factors)
    warnings += [f"body '{b}' scaled by {', '.join(f'{x:.3f}' for x in np.unique(f))} (beyond +-{SCALE_WARNING:.0%})"
                 for b, f in fit.factors.items() if np.any(np.abs(f - 1.0) > SCALE_WARNING)]
    target = Path(output) if output is not None else None
    if target is not None:
        write_subject_osim(generic_path, target, subject, fit.factors, name=name)
    result = SubjectCalibration(None, subject, factors, None, target, tuple(warnings), fit, tuple(centres),
                                None if height is None or generic_height is None else (height, generic_height))
    if report is not None:
        write_text_atomic(report, json.dumps(result.report(), indent=1) + "\n")
    return result
