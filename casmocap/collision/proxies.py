"""Body proxies: capsules (and spheres) fixed to a model's bodies, kept out of the obstacles.

A proxy is a segment ``a``-``b`` in its body's frame with a ``radius`` (a sphere when
``a == b``). They come from the model (the built-in human carries capsules), from a proxies file,
or, for a model without any (most .osim files), from :func:`default_proxies`.

Proxies file (TOML; lengths in ``units``; points in the body's frame)::

    units = "m"
    [[capsule]]
    body = "femur_r"
    a = [0, 0, 0]
    b = [0, -0.40, 0]
    radius = 0.06
    [[sphere]]
    body = "hand_r"
    center = [0, -0.08, 0]
    radius = 0.045

``casmocap proxies MODEL -o PROXIES.toml`` writes a model's proxies (its own or the defaults) in
this format, to be looked at and edited.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from casmocap.collision._toml import positive, read_toml, vector3
from casmocap.errors import FileFormatError, ModelError
from casmocap.model.model import Model

#: default proxy radii are clamped to this range [m]
DEFAULT_RADIUS_RANGE = (0.015, 0.09)
#: markers stand this far off the skin (marker radius and base) [m]: subtracted from the
#: distance of a body's markers to its proxy's core to place the proxy's surface under the skin
MARKER_STANDOFF = 0.01


@dataclass(frozen=True)
class Proxy:
    """A capsule fixed to ``body``: points ``a``, ``b`` (3,) [m] in the body's frame, ``radius`` [m]."""

    name: str
    body: str
    a: NDArray[np.float64]
    b: NDArray[np.float64]
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "a", np.asarray(self.a, dtype=float).reshape(3))
        object.__setattr__(self, "b", np.asarray(self.b, dtype=float).reshape(3))
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"proxy '{self.name}': radius must be > 0, got {self.radius}")

    @property
    def is_sphere(self) -> bool:
        return bool(np.array_equal(self.a, self.b))


def model_proxies(model: Model) -> tuple[Proxy, ...]:
    """The capsules the model's bodies carry, named ``<body>#<k>``."""
    return tuple(
        Proxy(f"{body.name}#{k}", body.name, c.start, c.end, c.radius)
        for body in model.bodies for k, c in enumerate(body.proxies)
    )


def _distance_to_segment(points: NDArray, a: NDArray, b: NDArray) -> NDArray:
    ab = b - a
    t = np.clip((points - a) @ ab / max(float(ab @ ab), 1e-300), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


def default_proxies(model: Model) -> tuple[Proxy, ...]:
    """Capsules derived from a model's joint and marker geometry, one or more per body:

    - a body with child joints: one capsule from its own joint centre to each child's joint
      centre farther than 2 cm (the long bones);
    - a leaf body with markers (feet, hands, head): one capsule from its joint centre to the
      far end of its markers along their mean direction;
    - radius: the smallest distance of the body's markers to the capsule's core, less
      :data:`MARKER_STANDOFF` (markers sit on the skin over bony landmarks: the proxy stays
      inside the body rather than around it, so it never reports a contact the body does not
      make); without markers 12 % of the core's length; clamped to :data:`DEFAULT_RADIUS_RANGE`;
    - joint centres are taken at the model's default posture (OpenSim's custom joints often
      place the child by coordinate functions rather than by the joint frame's offset).

    Bodies with neither children nor markers get none. These are estimates for keeping a body
    out of the environment, not a body-shape model: look at them (``casmocap proxies``) and pass
    a proxies file where they matter.
    """
    from casmocap.kinematics import Kinematics

    kin = Kinematics(model)
    q = model.default_q()
    pose = {}
    for body in model.bodies:
        rotation, origin = kin.frame_function(body.name)(q)
        pose[body.name] = (np.asarray(rotation), np.asarray(origin).reshape(3))
    own: dict[str, NDArray] = {}
    children: dict[str, list[NDArray]] = {}
    for j in model.joints:
        # joint centres where the default posture puts them (OpenSim's custom joints often move
        # the child by coordinate functions, not by the joint frame's own offset)
        own[j.child] = np.asarray(j.frame_in_child.translation, dtype=float)
        if j.parent in pose:
            r_p, o_p = pose[j.parent]
            r_c, o_c = pose[j.child]
            centre = o_c + r_c @ own[j.child]
            children.setdefault(j.parent, []).append(r_p.T @ (centre - o_p))
    markers: dict[str, list[NDArray]] = {}
    for m in model.markers:
        markers.setdefault(m.body, []).append(np.asarray(m.offset, dtype=float))
    out: list[Proxy] = []
    lo, hi = DEFAULT_RADIUS_RANGE
    for body in model.bodies:
        start = own.get(body.name, np.zeros(3))
        pts = np.array(markers.get(body.name, []), dtype=float).reshape(-1, 3)
        ends = [e for e in children.get(body.name, []) if np.linalg.norm(e - start) > 0.02]
        if not ends and len(pts):
            direction = pts.mean(axis=0) - start
            length = float(np.linalg.norm(direction))
            if length > 0.02:
                u = direction / length
                ends = [start + u * float(np.max((pts - start) @ u))]
        for k, end in enumerate(ends):
            if len(pts):
                radius = float(np.min(_distance_to_segment(pts, start, end))) - MARKER_STANDOFF
            else:
                radius = 0.12 * float(np.linalg.norm(end - start))
            out.append(Proxy(f"{body.name}#{k}", body.name, start, end, float(np.clip(radius, lo, hi))))
    return tuple(out)


def proxies_for(model: Model, extra: tuple[Proxy, ...] = ()) -> tuple[Proxy, ...]:
    """The model's own proxies (the defaults where it has none) and ``extra``."""
    base = model_proxies(model) or default_proxies(model)
    return base + tuple(extra)


def load_proxies(path: str | Path, model: Model) -> tuple[Proxy, ...]:
    """Read a proxies file (see the module docstring) for ``model``.

    Raises:
        FileFormatError: unreadable, unknown units, a radius <= 0, a malformed point.
        ModelError: a proxy on a body the model does not have (names the body and the file).
    """
    path = Path(path)
    doc, scale = read_toml(path, "proxies")
    bodies = {b.name for b in model.bodies}
    out: list[Proxy] = []
    for kind in ("capsule", "sphere"):
        tables = doc.get(kind, [])
        if not isinstance(tables, list):
            raise FileFormatError(path, f"{kind} entries must be [[{kind}]] tables")
        for i, t in enumerate(tables, start=1):
            body = t.get("body")
            name = str(t.get("name", f"{body}#{kind}{i}"))
            where = f"{kind} '{name}'"
            if body not in bodies:
                raise ModelError(
                    f"{path}: {where}: model '{model.name}' has no body {body!r} (bodies: {', '.join(sorted(bodies))})",
                    element=str(body), source=str(path),
                )
            radius = positive(path, f"{where}: radius", t.get("radius"), scale)
            if kind == "capsule":
                a, b = vector3(path, f"{where} a", t.get("a"), scale), vector3(path, f"{where} b", t.get("b"), scale)
            else:
                a = b = vector3(path, f"{where} center", t.get("center"), scale)
            out.append(Proxy(name, str(body), a, b, radius))
    names = [p.name for p in out]
    if len(set(names)) != len(names):
        raise FileFormatError(path, f"proxy names must be unique: {names}")
    if not out:
        raise FileFormatError(path, "no [[capsule]] or [[sphere]] in the proxies file")
    return tuple(out)


def write_proxies(path: str | Path, proxies: tuple[Proxy, ...]) -> None:
    """Write proxies as a proxies file (units m), atomically."""
    from casmocap.io.atomic import write_text_atomic

    lines = ['units = "m"', ""]
    for p in proxies:
        fmt = ", ".join
        if p.is_sphere:
            lines += ["[[sphere]]", f'name = "{p.name}"', f'body = "{p.body}"',
                      f"center = [{fmt(f'{v:.6f}' for v in p.a)}]", f"radius = {p.radius:.6f}", ""]
        else:
            lines += ["[[capsule]]", f'name = "{p.name}"', f'body = "{p.body}"',
                      f"a = [{fmt(f'{v:.6f}' for v in p.a)}]", f"b = [{fmt(f'{v:.6f}' for v in p.b)}]",
                      f"radius = {p.radius:.6f}", ""]
    write_text_atomic(path, "\n".join(lines))
