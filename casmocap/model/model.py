"""The articulated model: a validated tree of bodies and joints with coordinates and markers."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from casmocap.errors import CoordinateError, MarkerError, ModelError
from casmocap.model.elements import (
    GROUND,
    Body,
    Coordinate,
    CoordinateCoupler,
    Joint,
    Marker,
    PointConstraint,
)

UpAxis = Literal["x", "y", "z"]


def _duplicates(names: Iterable[str]) -> list[str]:
    seen: set[str] = set()
    dup: list[str] = []
    for n in names:
        if n in seen:
            dup.append(n)
        seen.add(n)
    return dup


@dataclass(frozen=True)
class Model:
    """A kinematic tree rooted at ``ground``.

    Attributes:
        name: model name.
        bodies: the bodies (ground excluded).
        joints: one joint per body, connecting it to its parent.
        coordinates: all coordinates, in the order of the joints that own them.
        markers: the marker set.
        couplers: dependent coordinates as functions of independent ones.
        point_constraints: equality constraints kept for IK level 0.
        up_axis: the world's vertical axis (OpenSim models are Y-up).
        source: the file the model was read from, if any.
        notes: what loading it noticed and kept (e.g. ranges that look like degrees).

    Raises:
        ModelError: duplicate names, unknown parents/children/coordinates, cycles, a body without a
            joint or with several.
    """

    name: str
    bodies: tuple[Body, ...]
    joints: tuple[Joint, ...]
    coordinates: tuple[Coordinate, ...]
    markers: tuple[Marker, ...] = ()
    couplers: tuple[CoordinateCoupler, ...] = ()
    point_constraints: tuple[PointConstraint, ...] = ()
    up_axis: UpAxis = "y"
    source: str | None = field(default=None, compare=False)
    notes: tuple[str, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        for attr in ("bodies", "joints", "coordinates", "markers", "couplers", "point_constraints"):
            object.__setattr__(self, attr, tuple(getattr(self, attr)))
        self._validate()

    # -- validation -------------------------------------------------------------------------------
    def _error(self, message: str, element: str | None = None) -> ModelError:
        return ModelError(message, element=element, source=self.source)

    def _validate(self) -> None:
        kinds = {
            "body": [b.name for b in self.bodies],
            "joint": [j.name for j in self.joints],
            "coordinate": [c.name for c in self.coordinates],
            "marker": [m.name for m in self.markers],
        }
        for kind, names in kinds.items():
            dup = _duplicates(names)
            if dup:
                raise self._error(f"duplicate {kind} name", element=dup[0])
        body_names = set(kinds["body"]) | {GROUND}
        coord_names = set(kinds["coordinate"])
        child_of: dict[str, str] = {}
        owner: dict[str, str] = {}
        for j in self.joints:
            if j.parent not in body_names:
                raise self._error(f"unknown parent body '{j.parent}'", element=j.name)
            if j.child not in body_names or j.child == GROUND:
                raise self._error(f"unknown child body '{j.child}'", element=j.name)
            if j.child in child_of:
                raise self._error(
                    f"body '{j.child}' is the child of two joints ('{child_of[j.child]}'); "
                    "use a constraint to close a loop",
                    element=j.name,
                )
            child_of[j.child] = j.name
            for c in j.coordinates:
                if c not in coord_names:
                    raise self._error(f"unknown coordinate '{c}'", element=j.name)
                if c in owner:
                    raise self._error(f"coordinate '{c}' owned by two joints", element=j.name)
                owner[c] = j.name
        for b in self.bodies:
            if b.name not in child_of:
                raise self._error("body has no joint to a parent", element=b.name)
        # cycle check: walk up from every body
        parent_of = {j.child: j.parent for j in self.joints}
        for b in self.bodies:
            seen = {b.name}
            node = b.name
            while node != GROUND:
                node = parent_of[node]
                if node in seen:
                    raise self._error("the joints form a cycle", element=b.name)
                seen.add(node)
        for m in self.markers:
            if m.body not in body_names:
                raise self._error(f"marker on unknown body '{m.body}'", element=m.name)
        dependents = [c.dependent for c in self.couplers]
        for cp in self.couplers:
            for name in (cp.dependent, *cp.independent):
                if name not in coord_names:
                    raise self._error(f"coupler names unknown coordinate '{name}'", element=cp.name)
            if any(i in dependents for i in cp.independent):
                raise self._error("chained couplers are not supported", element=cp.name)
        if _duplicates(dependents):
            raise self._error("a coordinate is the dependent of two couplers", element=_duplicates(dependents)[0])
        for pc in self.point_constraints:
            for bname in (pc.body1, pc.body2):
                if bname not in body_names:
                    raise self._error(f"constraint on unknown body '{bname}'", element=pc.name)

    # -- look-ups ---------------------------------------------------------------------------------
    @cached_property
    def _coordinate_index(self) -> dict[str, int]:
        return {c.name: i for i, c in enumerate(self.coordinates)}

    @cached_property
    def _marker_index(self) -> dict[str, int]:
        return {m.name: i for i, m in enumerate(self.markers)}

    def coordinate(self, name: str) -> Coordinate:
        try:
            return self.coordinates[self._coordinate_index[name]]
        except KeyError:
            raise CoordinateError(
                f"model '{self.name}' has no coordinate '{name}'", coordinate=name
            ) from None

    def body(self, name: str) -> Body:
        for b in self.bodies:
            if b.name == name:
                return b
        raise ModelError("no such body", element=name, source=self.source)

    def joint(self, name: str) -> Joint:
        for j in self.joints:
            if j.name == name:
                return j
        raise ModelError("no such joint", element=name, source=self.source)

    def marker(self, name: str) -> Marker:
        try:
            return self.markers[self._marker_index[name]]
        except KeyError:
            raise MarkerError(f"model '{self.name}' has no marker '{name}'", markers=(name,)) from None

    def joint_of_body(self, body: str) -> Joint:
        for j in self.joints:
            if j.child == body:
                return j
        raise ModelError("no joint moves this body", element=body, source=self.source)

    @cached_property
    def coordinate_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.coordinates)

    @cached_property
    def marker_names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.markers)

    @cached_property
    def body_names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.bodies)

    @cached_property
    def q_names(self) -> tuple[str, ...]:
        """Names of the independent coordinates, the unknowns ``q`` of IK (couplers substituted)."""
        dependent = {c.dependent for c in self.couplers}
        return tuple(c.name for c in self.coordinates if c.name not in dependent)

    @property
    def n_q(self) -> int:
        return len(self.q_names)

    def q_index(self, name: str) -> int:
        """Position of an independent coordinate in ``q``."""
        try:
            return self.q_names.index(name)
        except ValueError:
            if name in self._coordinate_index:
                raise CoordinateError(
                    f"coordinate '{name}' is dependent (coupled) and not part of q", coordinate=name
                ) from None
            raise CoordinateError(f"model '{self.name}' has no coordinate '{name}'", coordinate=name) from None

    @cached_property
    def joints_in_order(self) -> tuple[Joint, ...]:
        """Joints sorted so that every parent comes before its children."""
        by_parent: dict[str, list[Joint]] = {}
        for j in self.joints:
            by_parent.setdefault(j.parent, []).append(j)
        ordered: list[Joint] = []
        stack = [GROUND]
        while stack:
            node = stack.pop(0)
            for j in by_parent.get(node, []):
                ordered.append(j)
                stack.append(j.child)
        return tuple(ordered)

    # -- q helpers --------------------------------------------------------------------------------
    def default_q(self) -> NDArray[np.float64]:
        """Default values of the independent coordinates (n_q,)."""
        return np.array([self.coordinate(n).default for n in self.q_names])

    def q_bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(lower, upper) bounds on q: ranges of clamped coordinates, locked ones at default."""
        lo = np.full(self.n_q, -np.inf)
        hi = np.full(self.n_q, np.inf)
        for i, name in enumerate(self.q_names):
            c = self.coordinate(name)
            if c.locked:
                lo[i] = hi[i] = c.default
            elif c.clamped:
                lo[i], hi[i] = c.range
        return lo, hi

    def q_from_dict(self, values: dict[str, float], base: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """q (n_q,) from coordinate values by name, unspecified ones from ``base`` or defaults."""
        q = self.default_q() if base is None else np.array(base, dtype=float)
        for name, v in values.items():
            q[self.q_index(name)] = v
        return q

    def with_markers(self, markers: Iterable[Marker]) -> Model:
        """A copy of the model with another marker set."""
        return replace(self, markers=tuple(markers))
