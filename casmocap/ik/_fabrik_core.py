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


def _unit(v: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    n = float(np.sqrt(v @ v))
    return (v / n if n > 0 else v), n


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
    base = p[fixed].copy()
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
    residual = float(np.max(np.linalg.norm(p[eff] - goal, axis=1), initial=0.0))
    iterations = 0
    while residual > tolerance and iterations < max_iter:
        iterations += 1
        before = p[eff].copy()
        # forward stage: effectors to targets, then toward the base
        p[eff] = goal
        for node in range(n - 1, -1, -1):
            if fixed[node] or not pulled[node] or node in eff:
                continue
            proposals = [
                p[c] + lengths[c] * _unit(p[node] - p[c])[0] for c in children[node] if pulled[c]
            ]
            p[node] = np.mean(proposals, axis=0)
        # backward stage: from the fixed base outward, with joint constraints
        p[fixed] = base
        for i in movable:
            direction, _ = _unit(p[i] - p[parent[i]])
            if constrain is not None and lengths[i] > 0:
                direction = constrain(int(i), p, direction)
            p[i] = p[parent[i]] + lengths[i] * direction
        residual = float(np.max(np.linalg.norm(p[eff] - goal, axis=1)))
        if float(np.max(np.linalg.norm(p[eff] - before, axis=1))) < stall:
            break
    return FabrikResult(p, iterations, residual, residual <= tolerance)
