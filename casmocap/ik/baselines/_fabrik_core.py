"""The FABRIK iteration on points: single chains and trees with sub-bases.

Forward and Backward Reaching Inverse Kinematics (Aristidou & Lasenby 2011, "FABRIK: a fast,
iterative solver for the inverse kinematics problem", Graphical Models 73:243). Joint positions
are points joined by bones of fixed lengths. The *forward* stage puts each end effector on its
target and walks toward the base, placing every joint on the line to its (already moved) child at
the bone length; a sub-base (a joint with several children) goes to the centroid of the positions
its chains propose (sec. 4.2). The *backward* stage restores the fixed base and walks out again,
placing each child on the line from its parent; joint constraints (sec. 5) act here, on the
direction of each bone, through a callback. Stopping rules (sec. 4.1): every effector within
tolerance, or effectors moving less than a threshold between iterations, or an iteration cap.

Nodes are given in topological order (every parent before its children); a node whose parent is
-1 is fixed (the base, or joints on a body that does not move).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: ``constrain(node, positions, unit_direction) -> unit_direction`` for the bone parent->node;
#: ``positions`` (n, 3) holds the backward stage so far (parents placed, children still forward).
Constraint = Callable[[int, NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]]


@dataclass(frozen=True)
class FabrikResult:
    """Outcome of the FABRIK iteration.

    Attributes:
        positions: joint and effector positions (n, 3) [m].
        iterations: forward-backward iterations made.
        residual: largest effector-to-target distance [m].
        reached: residual within tolerance.
    """

    positions: NDArray[np.float64]
    iterations: int
    residual: float
    reached: bool


def fabrik(
    positions: ArrayLike, parents: ArrayLike, effectors: ArrayLike, targets: ArrayLike, *,
    constrain: Constraint | None = None, tolerance: float = 1e-6, stall: float = 1e-12,
    max_iter: int = 100,
) -> FabrikResult:  # fmt: skip
    """Run FABRIK on a tree of points.

    Args:
        positions: initial points (n, 3) [m]; the bone lengths are taken from them.
        parents: parent index of each node (n,), -1 for a fixed node; parents come first.
        effectors: indices (m,) of the nodes that have targets (leaves of the tree).
        targets: (m, 3) [m].
        constrain: joint constraints on bone directions (backward stage).
        tolerance: stop when every effector is this close to its target [m].
        stall: stop when no effector moves more than this between iterations [m].
        max_iter: iteration cap.
    """
    p = np.array(positions, dtype=float)
    parent = np.asarray(parents, dtype=int)
    eff = np.asarray(effectors, dtype=int)
    goal = np.asarray(targets, dtype=float).reshape(-1, 3)
    fixed = parent < 0
    n = len(p)
    lengths = np.zeros(n)
    movable = np.flatnonzero(~fixed)
    lengths[movable] = np.linalg.norm(p[movable] - p[parent[movable]], axis=1)
    pulled = np.zeros(n, dtype=bool)  # nodes with an effector below them
    for e in eff:
        node = int(e)
        while node >= 0 and not pulled[node]:
            pulled[node] = True
            node = int(parent[node])
    children: list[list[int]] = [[] for _ in range(n)]
    for i in movable:
        children[parent[i]].append(int(i))
    is_effector = np.zeros(n, dtype=bool)
    is_effector[eff] = True
    # forward stage order: every pulled joint after its children, with the children that pull it
    forward = [
        (node, [c for c in children[node] if pulled[c]])
        for node in range(n - 1, -1, -1)
        if not fixed[node] and pulled[node] and not is_effector[node]
    ]
    backward = [(int(i), int(parent[i]), float(lengths[i])) for i in movable]
    # the stages are sequential over bones of a few points: plain floats beat array operations
    pts = [list(map(float, row)) for row in p]
    goals = [list(map(float, row)) for row in goal]
    base_points = [list(pts[i]) for i in np.flatnonzero(fixed)]
    fixed_nodes = [int(i) for i in np.flatnonzero(fixed)]
    effector_nodes = [int(e) for e in eff]
    length_of = [float(v) for v in lengths]

    def worst(reference: list[list[float]]) -> float:
        return max((math.dist(pts[e], r) for e, r in zip(effector_nodes, reference)), default=0.0)

    residual = worst(goals)
    iterations = 0
    while residual > tolerance and iterations < max_iter:
        iterations += 1
        before = [list(pts[e]) for e in effector_nodes]
        # forward stage: effectors to targets, then toward the base (sub-bases: the centroid)
        for e, g in zip(effector_nodes, goals):
            pts[e] = list(g)
        for node, pulling in forward:
            x = y = z = 0.0
            px, py, pz = pts[node]
            for c in pulling:
                cx, cy, cz = pts[c]
                dx, dy, dz = px - cx, py - cy, pz - cz
                norm = math.sqrt(dx * dx + dy * dy + dz * dz)
                scale = length_of[c] / norm if norm > 0 else 0.0
                x, y, z = x + cx + scale * dx, y + cy + scale * dy, z + cz + scale * dz
            k = len(pulling)
            pts[node] = [x / k, y / k, z / k]
        # backward stage: from the fixed base outward, with joint constraints
        for f, point in zip(fixed_nodes, base_points):
            pts[f] = list(point)
        for node, up, length in backward:
            ux, uy, uz = pts[up]
            nx, ny, nz = pts[node]
            dx, dy, dz = nx - ux, ny - uy, nz - uz
            norm = math.sqrt(dx * dx + dy * dy + dz * dz)
            if norm > 0:
                dx, dy, dz = dx / norm, dy / norm, dz / norm
            if constrain is not None and length > 0:
                dx, dy, dz = constrain(node, np.array(pts), np.array([dx, dy, dz]))
            pts[node] = [ux + length * dx, uy + length * dy, uz + length * dz]
        residual = worst(goals)
        if worst(before) < stall:
            break
    p = np.array(pts)
    return FabrikResult(p, iterations, residual, residual <= tolerance)
