"""Which columns of a motion file are angles: the rule that decides degree/radian conversion.

Only rotational values are converted between degrees and radians; translations [m], forces [N],
moments [N m] and powers [W] are kept as they are. A reader or writer is given a
``rotational=`` argument (:data:`RotationalSpec`):

- a :class:`~casmocap.model.model.Model`: a column named after a model coordinate is rotational when
  the model says so (``model.coordinate(name).is_rotational``); other columns follow the default
  rule;
- a collection of names: exactly those columns are rotational;
- a callable ``name -> bool``;
- None: the default rule, :func:`default_is_rotational`.

The default rule calls a column *not* rotational when its name ends in ``_tx``, ``_ty`` or ``_tz``
(OpenSim's names for translational coordinates, and for the marker locations IK reports, e.g.
``R.ASIS_tx``) or contains ``translation``, ``force``, ``moment``, ``torque`` or ``power`` (ground
reactions, inverse-dynamics results); every other column is rotational. A speed column
(``knee_angle_r_u``) or an OpenSim 4 state path (``/jointset/knee_r/knee_angle_r/value``) follows
its coordinate (:func:`coordinate_part`).
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from typing import TYPE_CHECKING, Union

if TYPE_CHECKING:
    from casmocap.model.model import Model

RotationalSpec = Union["Model", Collection[str], Callable[[str], bool], None]

#: Name endings of translational columns under the default rule.
TRANSLATIONAL_SUFFIXES = ("_tx", "_ty", "_tz")
#: Name parts of columns the default rule never converts (translations, forces, moments, powers).
NON_ANGULAR_PARTS = ("translation", "force", "moment", "torque", "power")
#: Name ending of OpenSim 3 speed columns (``knee_angle_r_u``): same kind as the coordinate.
SPEED_SUFFIX = "_u"


def coordinate_part(name: str) -> str:
    """The coordinate a column is about: ``'/jointset/knee_r/knee_angle_r/value'`` and
    ``'knee_angle_r_u'`` (a speed) are both about ``'knee_angle_r'``; other names are themselves."""
    parts = [p for p in name.split("/") if p]
    if len(parts) >= 2 and parts[-1] in ("value", "speed"):
        return parts[-2]
    if name.endswith(SPEED_SUFFIX):
        return name[: -len(SPEED_SUFFIX)]
    return name


def default_is_rotational(name: str) -> bool:
    """The default rule: rotational unless the name marks a translation, force, moment or power."""
    lowered = coordinate_part(name).lower()
    if lowered.endswith(TRANSLATIONAL_SUFFIXES):
        return False
    return not any(part in lowered for part in NON_ANGULAR_PARTS)


def rotational_rule(rotational: RotationalSpec) -> Callable[[str], bool]:
    """Turn a ``rotational=`` argument into a predicate ``name -> bool`` (see the module doc)."""
    if rotational is None:
        return default_is_rotational
    if callable(rotational):
        return rotational
    if hasattr(rotational, "coordinates") and hasattr(rotational, "coordinate"):
        by_name = {c.name: c.is_rotational for c in rotational.coordinates}

        def from_model(name: str) -> bool:
            coordinate = coordinate_part(name)
            if coordinate in by_name:
                return by_name[coordinate]
            return default_is_rotational(name)

        return from_model
    names = frozenset(rotational)
    return lambda name: name in names
