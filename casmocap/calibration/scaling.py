"""Measurement-based segment scaling, as OpenSim's ScaleTool does it.

For each applied measurement, each marker pair's experimental distance, averaged over the frames
of the time range, is divided by the pair's distance on the generic model at its default posture;
the measurement's factor is the mean over its pairs, and it is set on the listed axes of the listed
bodies. Manual scales copy their factors. The steps run in the setup's ``scaling_order``; a body no
step names keeps 1. (The rules and the frame range are OpenSim 4.6's: ``ModelScaler::processModel``,
``computeMeasurementScaleFactor``, ``takeExperimentalMarkerMeasurement`` and
``MarkerData::findFrameRange``, opensim-core.)

Where OpenSim gives up on a measurement silently (a marker absent from the model or the data: a
warning in its log), casmocap keeps the reason: :attr:`MeasurementFactor.dropped`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casmocap.errors import MarkerError
from casmocap.io.opensim_scale import ModelScalerSetup
from casmocap.kinematics import Kinematics
from casmocap.model.elements import GROUND, AxisKind, Joint, Marker, TransformAxis
from casmocap.model.functions import Linear, Scaled
from casmocap.model.model import Model
from casmocap.motion import MarkerTrajectories
from casmocap.spatial import Transform

#: a marker pair whose experimental distance is more than this times (or less than its inverse)
#: its distance on the model is refused: no subject is three times its model's size
IMPLAUSIBLE_RATIO = 3.0
#: pairs of one measurement whose ratios differ by more than this fraction are reported
INCONSISTENT_PAIRS = 0.2
#: a pair whose ratio is more than this times (or less than its inverse) the median of the other
#: pairs of its measurement is refused (two sides of one body are not 50 % apart)
SWAPPED_PAIRS = 1.5


@dataclass(frozen=True)
class PairMeasure:
    """One marker pair of a measurement [m]."""

    first: str
    second: str
    model_length: float
    experimental_length: float
    frames: int

    @property
    def ratio(self) -> float:
        return self.experimental_length / self.model_length


@dataclass(frozen=True)
class MeasurementFactor:
    """A measurement's scale factor, or why it was dropped (``factor`` NaN)."""

    name: str
    factor: float
    pairs: tuple[PairMeasure, ...] = ()
    dropped: str = ""


@dataclass(frozen=True)
class ScaleFactors:
    """Per-body scale factors (X, Y, Z) and how they were obtained."""

    bodies: dict[str, NDArray[np.float64]]
    measurements: tuple[MeasurementFactor, ...] = field(default=())
    frames: tuple[int, int] = (0, 0)
    #: what was ignored, one line each (a body the model lacks: OpenSim ignores it silently)
    notes: tuple[str, ...] = ()

    @property
    def dropped(self) -> tuple[MeasurementFactor, ...]:
        return tuple(m for m in self.measurements if m.dropped)


def merge_markers(model: Model, markers: tuple[Marker, ...]) -> Model:
    """``model`` with ``markers`` added, replacing its markers of the same names (as OpenSim's
    ``Model::updateMarkerSet`` does with a setup's marker set file)."""
    by_name = {m.name: m for m in model.markers}
    extra = []
    for m in markers:
        if m.name in by_name:
            by_name[m.name] = m
        else:
            extra.append(m)
    return model.with_markers([*by_name.values(), *extra])


def frame_range(times: NDArray[np.float64], start: float, end: float) -> tuple[int, int]:
    """First and last frame (inclusive) of the time range, as OpenSim picks them: the last frame at
    or before ``start`` (else the first frame), then the first frame at or after ``end`` (else the
    last)."""
    n = len(times)
    first = 0
    before = np.flatnonzero(times <= start)
    if before.size:
        first = int(before[-1])
    after = np.flatnonzero(times[first:] >= end)
    last = first + int(after[0]) if after.size else n - 1
    return first, last


def measurement_factors(
    model: Model, markers: MarkerTrajectories, scaler: ModelScalerSetup, kin: Kinematics | None = None
) -> tuple[tuple[MeasurementFactor, ...], tuple[int, int]]:
    """The factor of every measurement of ``scaler`` (applied or not: an unapplied one is dropped
    with that reason), from the generic ``model``'s markers at its default posture and the
    experimental ``markers`` over ``scaler.time_range``."""
    kin = kin or Kinematics(model)
    model_positions = dict(zip(model.marker_names, kin.markers(model.default_q())))
    first, last = frame_range(markers.times, *scaler.time_range)
    data = markers.positions[first: last + 1]
    column = {name: i for i, name in enumerate(markers.names)}
    out = []
    for m in scaler.measurements:
        if not m.apply:
            out.append(MeasurementFactor(m.name, float("nan"), dropped="not applied"))
            continue
        if not m.pairs:
            out.append(MeasurementFactor(m.name, float("nan"), dropped="no marker pairs"))
            continue
        pairs: list[PairMeasure] = []
        reason = ""
        for pair in m.pairs:
            missing_model = [n for n in (pair.first, pair.second) if n not in model_positions]
            missing_data = [n for n in (pair.first, pair.second) if n not in column]
            if missing_model:
                reason = f"marker(s) {', '.join(missing_model)} not on model '{model.name}'"
                break
            if missing_data:
                reason = f"marker(s) {', '.join(missing_data)} not in {markers.source or 'the marker data'}"
                break
            d = np.linalg.norm(data[:, column[pair.second]] - data[:, column[pair.first]], axis=1)
            seen = np.isfinite(d)
            if not seen.any():
                reason = f"markers {pair.first} and {pair.second} never both visible in frames {first}-{last}"
                break
            model_length = float(np.linalg.norm(model_positions[pair.second] - model_positions[pair.first]))
            if model_length <= 0:
                reason = f"markers {pair.first} and {pair.second} coincide on model '{model.name}'"
                break
            pairs.append(PairMeasure(pair.first, pair.second, model_length, float(d[seen].mean()), int(seen.sum())))
        if reason:
            out.append(MeasurementFactor(m.name, float("nan"), tuple(pairs), reason))
            continue
        ratios = np.array([p.ratio for p in pairs])
        for measure in pairs:
            others = ratios[[p is not measure for p in pairs]]
            apart = others.size > 0 and not (1.0 / SWAPPED_PAIRS <= measure.ratio / float(np.median(others)) <= SWAPPED_PAIRS)
            if apart or not 1.0 / IMPLAUSIBLE_RATIO <= measure.ratio <= IMPLAUSIBLE_RATIO:
                raise MarkerError(
                    f"measurement '{m.name}': markers {measure.first} and {measure.second} are "
                    f"{measure.experimental_length * 1e3:.0f} mm apart in {markers.source or 'the marker data'} and "
                    f"{measure.model_length * 1e3:.0f} mm on model '{model.name}' (ratio {measure.ratio:.2f}; its "
                    f"measurement's other pairs {', '.join(f'{r:.2f}' for r in ratios if r != measure.ratio) or 'none'}): swapped "
                    "or mislabelled markers, or a marker set that is not the model's? Fix the labels or drop the pair",
                    markers=(measure.first, measure.second),
                )
        out.append(MeasurementFactor(m.name, float(np.mean([p.ratio for p in pairs])), tuple(pairs)))
    return tuple(out), (first, last)


def scale_factors(
    model: Model, scaler: ModelScalerSetup, markers: MarkerTrajectories | None = None,
    kin: Kinematics | None = None,
) -> ScaleFactors:
    """Per-body factors (X, Y, Z) after every step of ``scaler.scaling_order``.

    A measurement or manual scale naming a body the model lacks is ignored, as OpenSim does, and
    said in :attr:`ScaleFactors.notes`.

    Raises:
        ValueError: measurements are in the order but no marker data is given.
        MarkerError: a marker pair measures less than a third or more than three times its model
            distance, or more than 1.5 times (or less than 1/1.5) the other pairs of its measurement
            (swapped or mislabelled markers), both markers named.
    """
    bodies = {b.name: np.ones(3) for b in model.bodies}
    measured: tuple[MeasurementFactor, ...] = ()
    frames = (0, 0)
    notes: list[str] = []
    for step in scaler.scaling_order:
        if step == "measurements":
            if markers is None:
                raise ValueError("the scaling order has 'measurements' but no marker file is given")
            measured, frames = measurement_factors(model, markers, scaler, kin)
            for m, factor in zip(scaler.measurements, measured):
                if factor.dropped:
                    continue
                ratios = [p.ratio for p in factor.pairs]
                if len(ratios) > 1 and max(ratios) > (1.0 + INCONSISTENT_PAIRS) * min(ratios):
                    notes.append(
                        f"measurement '{m.name}': its pairs disagree ({', '.join(f'{p.first}-{p.second} {p.ratio:.3f}' for p in factor.pairs)}): "
                        "a misplaced or mislabelled marker?"
                    )
                for body, axes in m.bodies:
                    if body not in bodies:
                        notes.append(f"measurement '{m.name}': body '{body}' is not in model '{model.name}' (ignored)")
                        continue
                    bodies[body][list(axes)] = factor.factor
        elif step == "manualScale":
            for s in scaler.manual:
                if not s.apply:
                    continue
                if s.body not in bodies:
                    notes.append(f"manual scale: body '{s.body}' is not in model '{model.name}' (ignored)")
                    continue
                bodies[s.body] = np.array(s.factors, dtype=float)
    return ScaleFactors(bodies, measured, frames, tuple(dict.fromkeys(notes)))


def _is_identity(function: object) -> bool:
    return function is None or (isinstance(function, Linear) and function.slope == 1.0 and function.intercept == 0.0)


def scaled_translation_axes(joint: Joint, parent_factors: Any) -> tuple[TransformAxis, ...]:
    """``joint``'s axes with each translation that is not a degree of freedom multiplied by
    ``|axis| . parent_factors`` (OpenSim's ``SpatialTransform::scale``), the factors of the joint's
    parent body: numbers, or CasADi symbols where the scales are unknowns."""
    axes = []
    for ax in joint.axes:
        if ax.kind is AxisKind.TRANSLATION and not _is_identity(ax.function):
            k = sum(float(abs(a)) * parent_factors[i] for i, a in enumerate(ax.axis))
            inner = ax.function
            assert inner is not None
            ax = replace(ax, function=Scaled(inner.inner, inner.scale * k) if isinstance(inner, Scaled) else Scaled(inner, k))
        axes.append(ax)
    return tuple(axes)


def scale_model(
    model: Model,
    factors: Mapping[str, ArrayLike],
    *,
    mass: float | None = None,
    preserve_mass_distribution: bool = True,
    name: str | None = None,
) -> Model:
    """``model`` with its bodies scaled by ``factors`` (body -> (X, Y, Z); bodies absent keep 1),
    as OpenSim 4.6's ``Model::scale`` scales the kinematics:

    - every point fixed in a body (its joint frames, markers, centre of mass, point-constraint
      points, collision capsules) scales with that body's factors, component by component in the
      body's frame;
    - a translation of a joint's spatial transform that is a function of a coordinate (e.g. the
      knee's coupled translations) or a constant is multiplied by ``|axis| . factors`` of the
      joint's parent body (``SpatialTransform::scale``); a translation that is a degree of freedom
      (identity function) is not;
    - masses: kept in proportion where ``preserve_mass_distribution`` (else each scales with its
      body's volume, the product of its factors), then all scaled together to ``mass`` [kg] when
      given. Inertias scale with their body's mass only (their change of shape is not applied).

    Rotations, coordinates, ranges and couplers are unchanged. An ellipsoid joint's radii are not
    scaled (see :class:`casmocap.model.elements.Ellipsoid`).

    Raises:
        ValueError: a factor that is not three positive numbers, or ``mass`` <= 0.
    """
    s: dict[str, NDArray[np.float64]] = {GROUND: np.ones(3)}
    for b in model.bodies:
        value = np.asarray(factors.get(b.name, (1.0, 1.0, 1.0)), dtype=float).reshape(-1)
        if value.shape != (3,) or not np.all(np.isfinite(value)) or not np.all(value > 0):
            raise ValueError(f"scale factors of body '{b.name}' must be three positive numbers, got {value}")
        s[b.name] = value
    if mass is not None and not mass > 0:
        raise ValueError(f"subject mass must be > 0, got {mass}")

    def moved(transform: Transform, body: str) -> Transform:
        return Transform(transform.rotation, transform.translation * s[body])

    joints = [
        replace(j, axes=scaled_translation_axes(j, s[j.parent]), frame_in_parent=moved(j.frame_in_parent, j.parent),
                frame_in_child=moved(j.frame_in_child, j.child))
        for j in model.joints
    ]
    masses = np.array([b.mass * (1.0 if preserve_mass_distribution else float(np.prod(s[b.name]))) for b in model.bodies])
    total = float(masses.sum())
    if mass is not None and total > 0:
        masses *= mass / total
    bodies = []
    for b, m in zip(model.bodies, masses):
        ratio = m / b.mass if b.mass > 0 else 1.0
        proxies = tuple(
            replace(c, start=c.start * s[b.name], end=c.end * s[b.name], radius=c.radius * float(np.mean(s[b.name])))
            for c in b.proxies
        )
        bodies.append(replace(b, mass=float(m), com=b.com * s[b.name],
                              inertia=None if b.inertia is None else b.inertia * ratio, proxies=proxies))
    markers = [replace(mk, offset=mk.offset * s[mk.body]) for mk in model.markers]
    constraints = [replace(pc, point_in_body1=pc.point_in_body1 * s[pc.body1], point_in_body2=pc.point_in_body2 * s[pc.body2])
                   for pc in model.point_constraints]
    return replace(model, name=name or model.name, bodies=tuple(bodies), joints=tuple(joints), markers=tuple(markers),
                   point_constraints=tuple(constraints))
