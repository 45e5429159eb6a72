"""Non-penetration: environment obstacles, body proxies, and their clearances as level-0 constraints.

A body proxy is a capsule fixed to a body (a segment ``a``-``b`` of radius ``r`` in the body's
frame; a sphere when ``a == b``). An obstacle is a region of space with a signed distance
``sdf(x)`` [m]: **positive outside, negative inside**, one convention everywhere. The clearance of
a proxy from an obstacle is the smallest signed distance of its core segment minus its radius::

    clearance(q) = min_{t in [0, 1]} sdf(a(q) + t (b(q) - a(q))) - r

and non-penetration is the hard level-0 inequality ``clearance(q) >= margin`` of every
proxy-obstacle pair (:func:`non_penetration`), held on every level of the hierarchy by the fast
path's active set and by IPOPT alike. The clearances are exact, not sampled: for a half-space the
minimum over the segment lies at an end (two constraints, one per end); for a sphere it is the
distance from the centre to the segment's nearest point.

Half-spaces and spheres enter as exact expressions of q. Boxes, capsules and triangle meshes
(trimesh, validated when loaded) enter through the separating plane of the closest features, a
per-frame parameter re-taken at each solution until it agrees with the exact distance there
(:mod:`casmocap.collision.constraints`). Proxies come from the model, a proxies file, or defaults
derived from the model's joints and markers (:mod:`casmocap.collision.proxies`).
"""

from casmocap.collision.constraints import (
    ContactReport,
    Contacts,
    Environment,
    clearance_function,
    non_penetration,
    pair_names,
    with_environment,
)
from casmocap.collision.proxies import (
    Proxy,
    default_proxies,
    load_proxies,
    proxies_for,
    write_proxies,
)
from casmocap.collision.scene import (
    Box,
    CapsuleObstacle,
    HalfSpace,
    MeshObstacle,
    Obstacle,
    Scene,
    Sphere,
    load_scene,
)

__all__ = [
    "Box",
    "CapsuleObstacle",
    "ContactReport",
    "Contacts",
    "Environment",
    "HalfSpace",
    "MeshObstacle",
    "Obstacle",
    "Proxy",
    "Scene",
    "Sphere",
    "clearance_function",
    "default_proxies",
    "load_proxies",
    "load_scene",
    "non_penetration",
    "pair_names",
    "proxies_for",
    "with_environment",
    "write_proxies",
]
