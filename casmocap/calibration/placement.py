"""Marker placement from a static trial, as OpenSim's MarkerPlacer does it.

The static trial's frames in the time range are averaged into one; the model (scaled) is posed by
IK on it with the placer's task weights (a single level: OpenSim's objective, solved by casmocap's
IK to its optimum); every marker that is not ``fixed`` and has a position in the averaged frame is
then moved, in its body's frame, to where the trial has it. (The rules are OpenSim 4.6's
``MarkerPlacer::processModel`` and ``moveModelMarkersToPose``, opensim-core. Unlike OpenSim, model
markers absent from the static trial are kept where they are, not deleted: the subject model keeps
the generic model's marker set.)
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from casmocap.errors import MarkerError
from casmocap.io.opensim_scale import MarkerPlacerSetup
from casmocap.kinematics import Kinematics
from casmocap.model.model import Model
from casmocap.motion import MarkerTrajectories
from casmocap.reconstruct import Reconstruction, TrialReconstructor


@dataclass(frozen=True)
class MarkerPlacement:
    """The placed model and how it was placed.

    Attributes:
        model: the model with its markers moved.
        q: (n_q,) the static pose [rad, m].
        moved_mm: per moved marker, how far it moved in its body [mm].
        residual_mm: per marker with data, its distance to the trial before the move [mm].
        frames: first and last frame averaged.
        unmoved: markers kept where they were (fixed, or absent from the trial), with the reason.
        solve: the IK of the static pose (its record: status, iterations, flags).
    """

    model: Model
    q: NDArray[np.float64]
    moved_mm: dict[str, float]
    residual_mm: dict[str, float]
    frames: tuple[int, int]
    unmoved: dict[str, str]
    solve: Reconstruction


def average_static_frames(
    trajectories: MarkerTrajectories, time_range: tuple[float, float], max_marker_movement: float = -1.0
) -> tuple[NDArray[np.float64], tuple[int, int]]:
    """(n_markers, 3) positions averaged over the frames of ``time_range`` (clipped to the data,
    as OpenSim does; the nearest frame where the range holds none), NaN where a marker is never
    seen.

    Raises:
        MarkerError: a marker moves farther than ``max_marker_movement`` [m] (if > 0) from its
            average over the range, named with the distance.
    """
    times = trajectories.times
    start = max(time_range[0], float(times[0]))
    end = min(max(time_range[1], start), float(times[-1]))
    inside = np.flatnonzero((times >= start - 1e-12) & (times <= end + 1e-12))
    if not inside.size:
        inside = np.array([int(np.argmin(np.abs(times - start)))])
    block = trajectories.positions[inside]
    seen = np.asarray(np.isfinite(block).all(axis=2), dtype=bool)
    counts = np.asarray(seen.sum(axis=0), dtype=int)
    mean = np.where(counts[:, None] > 0, np.nansum(np.where(seen[..., None], block, 0.0), axis=0) / np.maximum(counts, 1)[:, None], np.nan)
    if max_marker_movement > 0:
        spread = np.atleast_1d(np.max(np.where(seen, np.linalg.norm(block - mean, axis=2), -1.0), axis=0)).astype(float)
        bad = [(trajectories.names[i], float(spread[i])) for i in np.flatnonzero(spread > max_marker_movement).tolist()]
        if bad:
            listed = ", ".join(f"{n} ({d * 1e3:.1f} mm)" for n, d in bad[:6])
            raise MarkerError(
                f"{trajectories.source or 'static trial'}: markers move more than max_marker_movement "
                f"({max_marker_movement * 1e3:.1f} mm) over {start:g}-{end:g} s: {listed}; choose a still part "
                "of the trial or raise the bound",
                markers=tuple(n for n, _ in bad),
            )
    return mean, (int(inside[0]), int(inside[-1]))


def place_markers(model: Model, trajectories: MarkerTrajectories, placer: MarkerPlacerSetup) -> MarkerPlacement:
    """Pose ``model`` on the static trial and move its markers there (see the module docstring).

    Raises:
        MarkerError: the averaged frame has none of the placer's markers, or markers moved too much.
        CasmocapError: a coordinate task reading a file (not supported yet).
    """
    from casmocap.session import hierarchy_from_tasks  # (session imports the whole pipeline)

    mean, frames = average_static_frames(trajectories, placer.time_range, placer.max_marker_movement)
    visible = {n for n, p in zip(trajectories.names, mean) if np.all(np.isfinite(p))}
    source = trajectories.source or "static trial"
    hierarchy = hierarchy_from_tasks(model, placer.marker_tasks, placer.coordinate_tasks, source, visible)
    static = MarkerTrajectories(trajectories.names, np.array([trajectories.times[frames[0]]]), mean[None], source=trajectories.source)
    solve = TrialReconstructor(model, hierarchy).run(static)
    q = np.asarray(solve.q[0], dtype=float)
    kin = Kinematics(model)
    poses = kin.body_poses(q)
    at_pose = dict(zip(model.marker_names, kin.markers(q)))
    data = dict(zip(trajectories.names, mean))
    markers, moved, residual, unmoved = [], {}, {}, {}
    for m in model.markers:
        target = data.get(m.name)
        if target is None or not np.all(np.isfinite(target)):
            unmoved[m.name] = "not in the static trial" if target is None else "not seen in the averaged frames"
            markers.append(m)
            continue
        residual[m.name] = float(np.linalg.norm(at_pose[m.name] - target)) * 1e3
        if m.fixed:
            unmoved[m.name] = "fixed"
            markers.append(m)
            continue
        pose = poses.get(m.body)
        offset = target if pose is None else pose.rotation.T @ (target - pose.translation)
        moved[m.name] = float(np.linalg.norm(offset - m.offset)) * 1e3
        markers.append(replace(m, offset=offset))
    return MarkerPlacement(model.with_markers(markers), q, moved, residual, frames, unmoved, solve)
