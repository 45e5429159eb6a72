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

Obstacles so far: half-spaces (floors, walls) and spheres. Boxes, capsules and triangle meshes
(trimesh) are refused by the scene loader with a typed error until their exact distances are in.
"""

from casmocap.collision.constraints import (
    clearance_function,
    non_penetration,
    pair_names,
    with_environment,
)
from casmocap.collision.scene import HalfSpace, Obstacle, Scene, Sphere, load_scene

__all__ = [
    "HalfSpace",
    "Obstacle",
    "Scene",
    "Sphere",
    "clearance_function",
    "load_scene",
    "non_penetration",
    "pair_names",
    "with_environment",
]
