"""Clearances of the model's body proxies from a scene's obstacles, as a level-0 inequality."""

from __future__ import annotations

from dataclasses import replace

import casadi as ca

from casmocap.collision.scene import HalfSpace, Scene
from casmocap.errors import HierarchyError
from casmocap.hierarchy import Hierarchy, Inequality
from casmocap.kinematics import Kinematics
from casmocap.model.model import Model


def pair_names(model: Model, scene: Scene) -> tuple[str, ...]:
    """One name per clearance row: ``<body>#<proxy>@<obstacle>`` (``:a``/``:b`` for the two
    ends of a capsule against a half-space)."""
    names = []
    for body in model.bodies:
        for k, _ in enumerate(body.proxies):
            for obstacle in scene.obstacles:
                pair = f"{body.name}#{k}@{obstacle.name}"
                names += [f"{pair}:a", f"{pair}:b"] if isinstance(obstacle, HalfSpace) else [pair]
    return tuple(names)


def _clearances(kin: Kinematics, q: ca.SX, scene: Scene) -> ca.SX:
    rows = []
    for body in kin.model.bodies:
        for capsule in body.proxies:
            a = kin.point_function(body.name, capsule.start)(q)
            b = kin.point_function(body.name, capsule.end)(q)
            rows += [obstacle.segment_clearance(a, b, capsule.radius) for obstacle in scene.obstacles]
    return ca.vertcat(*rows) if rows else ca.SX(0, 1)


def non_penetration(model: Model, scene: Scene, margin: float | None = None) -> Inequality:
    """``clearance(q) >= margin`` for every proxy of ``model`` and obstacle of ``scene`` [m].

    Raises:
        HierarchyError: the model has no proxies (nothing could be kept out of the obstacles).
    """
    if not any(body.proxies for body in model.bodies):
        raise HierarchyError(
            f"model '{model.name}' has no collision proxies: non-penetration needs capsules on its bodies"
        )
    return Inequality(
        "non_penetration", lambda kin, q: _clearances(kin, q, scene),
        scene.margin if margin is None else float(margin),
    )


def clearance_function(kin: Kinematics, scene: Scene) -> ca.Function:
    """q (n_q,) -> clearances (n_pairs,) [m] in :func:`pair_names` order."""
    q = ca.SX.sym("q", kin.n_q)
    return ca.Function("clearances", [q], [_clearances(kin, q, scene)])


def with_environment(hierarchy: Hierarchy, model: Model, scene: Scene, margin: float | None = None) -> Hierarchy:
    """``hierarchy`` with the scene's non-penetration added to level 0."""
    constraints = hierarchy.constraints
    extra = (non_penetration(model, scene, margin),) if scene.obstacles else ()
    return replace(hierarchy, constraints=replace(constraints, inequalities=(*constraints.inequalities, *extra)))
