"""ikpy (Phillipe Manceron's inverse kinematics library, ``pip install ikpy``) as an entrant.

ikpy solves one end effector of a serial chain of revolute joints with SciPy's bounded
least-squares (``scipy.optimize.least_squares`` over the joint angles; ikpy 4.x). The chain is
built from the casmocap model: each rotation axis of the joints from ground to the effector body
becomes one ikpy link, whose origin is the joint's ``frame_in_parent`` (composed with the previous
joint's ``frame_in_child`` inverse) written as translation plus extrinsic roll-pitch-yaw, ikpy's
convention ``T = Trans(origin) Rz(yaw) Ry(pitch) Rx(roll) R(axis, q)``.

What it is given: the position target of the first :class:`~casmocap.tasks.PointTask` of the
hierarchy, and, when a second point task sits on the same body along one of its axes, that
direction as an orientation target (ikpy's single-axis orientation mode). It weighs both together
and knows no priorities; other tasks (posture) are ignored. It reports no status nor iterations:
success is judged here, from casmocap's forward kinematics of the returned posture: the effector
point within ``SUCCESS_TOLERANCE_M`` of its position target. ikpy imports nothing that conflicts with CasADi, so it runs in
process; it is optional: without it the entrant marks itself unsupported.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from casmocap.benchmark import EntrantResult, ProblemData
from casmocap.errors import UnsupportedProblem
from casmocap.kinematics import Kinematics
from casmocap.model.elements import GROUND, AxisKind
from casmocap.model.model import Model
from casmocap.spatial import Transform
from casmocap.tasks import MarkerTask, PointTask

_AXIS_MODES = ("X", "Y", "Z")

#: success: the effector within this distance of its position target [m]
SUCCESS_TOLERANCE_M = 1e-4


def rpy_from_rotation(rotation: NDArray[np.float64]) -> NDArray[np.float64]:
    """(roll, pitch, yaw) [rad] with ``rotation = Rz(yaw) Ry(pitch) Rx(roll)`` (3, 3)."""
    r = np.asarray(rotation, dtype=float)
    pitch = -np.arcsin(np.clip(r[2, 0], -1.0, 1.0))
    if abs(r[2, 0]) < 1.0 - 1e-12:
        return np.array([np.arctan2(r[2, 1], r[2, 2]), pitch, np.arctan2(r[1, 0], r[0, 0])])
    return np.array([np.arctan2(-r[1, 2], r[1, 1]), pitch, 0.0])  # gimbal lock: yaw folded in roll


@dataclass(frozen=True)
class IkpyChain:
    """An ikpy Chain of a model's joints from ground to one body, and the coordinate of each link.

    Attributes:
        chain: the ikpy Chain (origin link, one link per rotation axis, fixed effector link).
        coordinates: per active link, the model coordinate it moves.
    """

    chain: Any
    coordinates: tuple[str, ...]

    def to_full(self, model: Model, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """ikpy's joint vector (origin and effector links 0) from a posture q (n_q,)."""
        return np.array([0.0, *(q[model.q_index(c)] for c in self.coordinates), 0.0])


def build_chain(model: Model, body: str, point_in_body: tuple[float, float, float]) -> IkpyChain:
    """The ikpy chain from ground to ``point_in_body`` of ``body``.

    Raises:
        UnsupportedProblem: a joint on the way translates, couples coordinates, is an ellipsoid
            joint, or some coordinate of the model is not on the way (ikpy moves one chain);
            ImportError: ikpy is not installed.
    """
    from ikpy.chain import Chain
    from ikpy.link import OriginLink, URDFLink

    path, node = [], body
    while node != GROUND:
        joint = model.joint_of_body(node)
        path.append(joint)
        node = joint.parent
    links: list = [OriginLink()]
    coordinates: list[str] = []
    pending = Transform.identity()  # frame_in_child inverse of the previous joint
    for joint in reversed(path):
        if joint.ellipsoid is not None:
            raise UnsupportedProblem(f"joint '{joint.name}' is an ellipsoid joint: ikpy has none")
        origin = pending @ joint.frame_in_parent
        for k, axis in enumerate(joint.axes):
            if (
                axis.kind is not AxisKind.ROTATION
                or axis.function is not None
                or len(axis.coordinates) != 1
            ):
                raise UnsupportedProblem(
                    f"joint '{joint.name}': ikpy takes plain revolute axes only"
                )
            name = axis.coordinates[0]
            c = model.coordinate(name)
            free = not c.clamped or c.range[1] - c.range[0] >= 2 * np.pi - 1e-6
            first = origin if k == 0 else Transform.identity()
            links.append(URDFLink(name, first.translation, rpy_from_rotation(first.rotation),
                                  rotation=axis.axis, bounds=None if free else tuple(c.range),
                                  use_symbolic_matrix=False))  # fmt: skip
            coordinates.append(name)
        if not joint.axes:
            raise UnsupportedProblem(
                f"joint '{joint.name}' has no axis (weld): not handled for ikpy"
            )
        pending = joint.frame_in_child.inverse()
    end = pending @ Transform(np.eye(3), np.asarray(point_in_body, dtype=float))
    links.append(URDFLink("effector", end.translation, rpy_from_rotation(end.rotation),
                          joint_type="fixed", use_symbolic_matrix=False))  # fmt: skip
    others = sorted(
        set(model.q_names)
        - set(coordinates)
        - {n for n in model.q_names if model.coordinate(n).locked}
    )
    if others:
        raise UnsupportedProblem(
            f"coordinates {others} are off the chain to '{body}': ikpy moves one chain"
        )
    mask = [False, *([True] * len(coordinates)), False]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        chain = Chain(links, active_links_mask=mask, name=f"{model.name}_{body}")
    return IkpyChain(chain, tuple(coordinates))


def _effector_tasks(problem: ProblemData) -> tuple[PointTask, PointTask | None, str | None]:
    """The position task, and the direction task with its ikpy axis mode, if any."""
    points = [t for t in problem.hierarchy.tasks if isinstance(t, PointTask)]
    if not points or any(isinstance(t, MarkerTask) for t in problem.hierarchy.tasks):
        raise UnsupportedProblem("ikpy solves point targets of one end effector, not marker sets")
    first = points[0]
    for other in points[1:]:
        d = np.subtract(first.point_in_body, other.point_in_body)
        if other.body == first.body and np.count_nonzero(np.abs(d) > 1e-12) == 1:
            return first, other, _AXIS_MODES[int(np.flatnonzero(np.abs(d) > 1e-12)[0])]
    return first, None, None


@dataclass(frozen=True)
class IkpyEntrant:
    """ikpy on effector-target problems of a serial chain."""

    name: str = "ikpy"

    def _setup(
        self, problem: ProblemData
    ) -> tuple[IkpyChain, PointTask, PointTask | None, str | None]:
        position, direction, mode = _effector_tasks(problem)
        return (
            build_chain(problem.model, position.body, position.point_in_body),
            position,
            direction,
            mode,
        )

    def supports(self, problem: ProblemData) -> bool | str:
        try:
            self._setup(problem)
        except ImportError:
            return "ikpy is not installed (pip install ikpy)"
        except UnsupportedProblem as exc:
            return str(exc)
        return True

    def run(self, problem: ProblemData) -> EntrantResult:
        t0 = time.perf_counter()
        chain, position, direction, mode = self._setup(problem)
        setup_s = time.perf_counter() - t0
        model, n = problem.model, problem.n_frames
        start = (
            model.default_q() if problem.q_initial is None else np.asarray(problem.q_initial, float)
        )
        q, times = np.tile(start, (n, 1)), np.zeros(n)
        q_good = start
        for i, frame in enumerate(problem.frames):
            target = np.asarray(frame.targets.get(position.name, position.target), dtype=float)
            kwargs: dict[str, Any] = {}
            if direction is not None:
                toward = np.asarray(
                    frame.targets.get(direction.name, direction.target), dtype=float
                )
                sign = np.sign(
                    np.subtract(position.point_in_body, direction.point_in_body)[
                        _AXIS_MODES.index(mode)
                    ]
                )
                axis = sign * (target - toward)
                kwargs = {
                    "target_orientation": axis / np.linalg.norm(axis),
                    "orientation_mode": mode,
                }
            initial = chain.to_full(model, q_good if problem.sequence else start)
            t1 = time.perf_counter()
            full = chain.chain.inverse_kinematics(target, initial_position=initial, **kwargs)
            times[i] = (time.perf_counter() - t1) * 1e3
            for name, value in zip(chain.coordinates, full[1:-1]):
                q[i, model.q_index(name)] = value
            if np.all(np.isfinite(q[i])):
                q_good = q[i]
        point = Kinematics(model).point_function(position.body, position.point_in_body)
        success = np.zeros(n, dtype=bool)
        for i, frame in enumerate(problem.frames):
            if np.all(np.isfinite(q[i])):
                target = np.asarray(frame.targets.get(position.name, position.target), dtype=float)
                reached = np.asarray(point(q[i])).ravel()
                success[i] = np.linalg.norm(reached - target) <= SUCCESS_TOLERANCE_M
        what = f"position of '{position.name}'" + (
            f" + direction to '{direction.name}'" if direction else ""
        )
        return EntrantResult(q, times, np.full(n, np.nan), success, setup_s=setup_s,
                             notes=(f"ikpy: {what}, one weighted least-squares, no priorities",))  # fmt: skip


ENTRANTS = (IkpyEntrant(),)
