"""Linear (1D) sensors, as in PhaseSpace-like systems: each sensor measures one coordinate.

A linear sensor behind a cylindrical lens reads one image coordinate ``u`` of a marker: with its
(2, 4) projection matrix ``P = [p1; p2]``, ``u = p1 . X~ / p2 . X~`` (``X~`` homogeneous). A reading
therefore puts the marker on the plane ``(p1 - u p2) . X~ = 0`` through the sensor's lens axis; a
marker seen by three sensors or more is the least-squares intersection of their planes, from
the sensors that agree on it (RANSAC over triplets of sensors). A rig of such
sensors is calibrated from markers at known positions (a calibration object): the linear
solution of ``u p2 . X~ - p1 . X~ = 0`` (7 unknowns up to scale, at least 7 points, on normalised
coordinates as Hartley recommends for the DLT), then refined on the reading error with
:func:`scipy.optimize.least_squares`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from casmocap.cameras.triangulation import _solve3, judged_by_trajectory, off_trajectory

#: reasons a marker is not reconstructed
TOO_FEW_SENSORS = "fewer than min_sensors sensors read it"
NO_AGREEMENT = "no min_sensors sensors agree within max_residual"
UNCHECKED = "a reading no other reading checks (leverage above max_leverage)"
OFF_TRAJECTORY = "it lies off its marker's trajectory"


@dataclass(frozen=True)
class LinearSensor:
    """One linear sensor.

    Attributes:
        name: its name.
        matrix: (2, 4) projection ``[p1; p2]``: reading ``u = p1 . X~ / p2 . X~`` [sensor units, e.g. px].
    """

    name: str
    matrix: NDArray[np.float64]

    def __post_init__(self) -> None:
        m = np.array(self.matrix, dtype=float).reshape(2, 4)
        object.__setattr__(self, "matrix", m / np.linalg.norm(m[1, :3]))  # p2's direction of unit length

    def read(self, points: ArrayLike) -> NDArray[np.float64]:
        """(n, 3) world points -> (n,) readings (NaN behind the sensor)."""
        x = np.asarray(points, dtype=float).reshape(-1, 3)
        num = x @ self.matrix[0, :3] + self.matrix[0, 3]
        den = x @ self.matrix[1, :3] + self.matrix[1, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(den > 0, num / den, np.nan)


def _intersect(p1: NDArray, p2: NDArray, u: NDArray, use: NDArray) -> NDArray:
    """Least-squares intersection (n, 3) of the planes of the readings ``u`` (n, s) where ``use``."""
    planes = (np.nan_to_num(u)[..., None] * p2[None] - p1[None]) * use[..., None]  # (n, s, 4)
    # a plane's residual is the reading error times the marker's depth along the sensor
    # (p2 . X~, alike for the sensors of one rig): plain least squares on the planes
    a, b = planes[..., :3], -planes[..., 3]

    def m(i: int, j: int) -> NDArray:
        return np.sum(a[..., i] * a[..., j], axis=1)

    return _solve3(m(0, 0), m(0, 1), m(0, 2), m(1, 1), m(1, 2), m(2, 2),
                   np.sum(a[..., 0] * b, axis=1), np.sum(a[..., 1] * b, axis=1), np.sum(a[..., 2] * b, axis=1))


def _leverage(p1: NDArray, p2: NDArray, u: NDArray, use: NDArray, x: NDArray) -> NDArray:
    """(n, s) each used reading's leverage: ``a_i' (A'A)^-1 a_i`` with the rows ``a_i`` of the
    planes scaled to reading units. Near 1, no other reading checks it (its residual is zero
    whatever it reads); the leverages of a point sum to 3."""
    xh = np.hstack([x, np.ones((len(x), 1))])
    depth = xh @ p2.T  # (n, s)
    rows = (np.nan_to_num(u)[..., None] * p2[None] - p1[None])[..., :3] / np.where(np.abs(depth) > 1e-12, depth, 1e-12)[..., None]
    rows = rows * use[..., None]

    def m(i: int, j: int) -> NDArray:
        return np.sum(rows[..., i] * rows[..., j], axis=1)

    a = (m(0, 0), m(0, 1), m(0, 2), m(1, 1), m(1, 2), m(2, 2))
    out = np.zeros(use.shape)
    for k in range(use.shape[1]):
        z = _solve3(*a, rows[:, k, 0], rows[:, k, 1], rows[:, k, 2])
        out[:, k] = np.where(use[:, k], np.sum(z * rows[:, k], axis=1), 0.0)
    return out


def triangulate_linear(
    sensors: tuple[LinearSensor, ...] | list[LinearSensor], readings: ArrayLike, *, min_sensors: int = 3,
    max_residual: float = 5.0, max_leverage: float = 0.95, trajectory_gate_m: float | None = 0.02,
    trajectory_window: int = 5,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], NDArray[np.str_]]:
    """Markers from linear-sensor readings.

    Every triplet of sensors that read a marker proposes it (three planes meet in one point);
    the proposal most sensors agree with (within ``max_residual``; then the smallest error) wins
    and the marker is solved from those sensors (RANSAC over triplets; a plain least squares
    followed by excluding the worst sensor fails here: one gross reading pulls the solution so
    that a good sensor looks worst).

    Args:
        readings: (..., n_sensors) [sensor units], NaN where a sensor does not read the marker;
            (frames, markers, n_sensors) for a trial.
        min_sensors: at least 3.
        max_residual: a sensor whose reading is off by more disagrees [units].
        max_leverage: a marker one of whose readings no other reading checks (its leverage
            above this: e.g. the only two horizontal readings of a marker fix its horizontal
            position exactly, an outlier among them shifts it unseen) is NaN; 1 accepts all.
        trajectory_gate_m: for a trial, every marker is also checked against its trajectory:
            the checked points of the same marker before and after it (within this [m] of what
            they say, as :func:`casmocap.cameras.triangulation.off_trajectory` judges it). A
            marker off it is refused; an unchecked marker on it is kept (its neighbours check
            it); an unchecked marker with no checked point of its marker within
            ``trajectory_window`` frames stays NaN. None: no such check, unchecked markers NaN.
            Measured (4 stations x 2 sensors, 20 % outliers): 78.5 -> 95.4 % reconstructed,
            31 -> 3 gross errors (BENCHMARKS.md section 9). Unlike camera triangulation, which
            checks only its two-camera points (the keypoints of markerless video jump from
            frame to frame, and their neighbours are no reference for points that several
            cameras agree on), every marker is checked: linear sensors read active markers.
        trajectory_window: frames searched on each side.

    Returns:
        (points (..., 3), RMS residual (...,), sensors used (..., n_sensors), reason (...,)).
    """
    from itertools import combinations

    if min_sensors < 3:
        raise ValueError(f"min_sensors must be at least 3 (three planes meet in a point), got {min_sensors}")
    u = np.asarray(readings, dtype=float)
    if u.ndim < 2 or u.shape[-1] != len(sensors):
        raise ValueError(f"readings of shape {u.shape}, but {len(sensors)} sensors given")
    lead = u.shape[:-1]
    u = u.reshape(-1, u.shape[-1])
    n, s = u.shape
    p1 = np.array([c.matrix[0] for c in sensors])  # (s, 4)
    p2 = np.array([c.matrix[1] for c in sensors])
    seen = np.isfinite(u)
    enough = seen.sum(axis=1) >= min_sensors

    def residuals(x: NDArray, rows: NDArray | slice = slice(None)) -> NDArray:
        return np.abs(np.stack([c.read(x) for c in sensors], axis=1) - u[rows])

    used = np.zeros((n, s), dtype=bool)
    best_n = np.zeros(n, dtype=int)
    best_err = np.full(n, np.inf)
    for trio in combinations(range(s), 3):
        rows = np.flatnonzero(seen[:, list(trio)].all(axis=1) & enough)
        if rows.size == 0:
            continue
        mask = np.zeros((rows.size, s), dtype=bool)
        mask[:, list(trio)] = True
        cand = _intersect(p1, p2, u[rows], mask)
        err = residuals(cand, rows)
        agree = seen[rows] & (err <= max_residual)
        n_agree = agree.sum(axis=1)
        total = np.where(agree, err, 0.0).sum(axis=1)
        better = np.isfinite(cand).all(axis=1) & ((n_agree > best_n[rows]) | ((n_agree == best_n[rows]) & (total < best_err[rows])))
        take = rows[better]
        best_n[take], best_err[take], used[take] = n_agree[better], total[better], agree[better]
    ok = enough & (used.sum(axis=1) >= min_sensors)
    x = np.full((n, 3), np.nan)
    if ok.any():
        x[ok] = _intersect(p1, p2, u[ok], used[ok])
    err = residuals(x)
    ok &= np.isfinite(x).all(axis=1) & np.all(~used | (err <= max_residual), axis=1)
    unchecked = np.zeros(n, dtype=bool)
    if ok.any() and max_leverage < 1.0:
        lev = _leverage(p1, p2, u[ok], used[ok], x[ok])
        unchecked[np.flatnonzero(ok)[np.any(lev > max_leverage, axis=1)]] = True
    off = np.zeros(n, dtype=bool)
    if trajectory_gate_m is not None and len(lead) == 2 and lead[0] >= 3:
        test, reference = ok.reshape(lead), (ok & ~unchecked).reshape(lead)
        off = off_trajectory(x.reshape(*lead, 3), test, reference, trajectory_gate_m, trajectory_window).ravel()
        # judged on its trajectory: refused off it (off), checked by its neighbours on it
        unchecked &= ~judged_by_trajectory(test, reference, trajectory_window).ravel()
    ok &= ~unchecked & ~off
    x[~ok] = np.nan
    rms = np.sqrt(np.sum(np.where(used & ok[:, None], err**2, 0.0), axis=1) / np.maximum(used.sum(axis=1), 1))
    rms[~ok] = np.nan
    reason = np.full(n, "", dtype=object)
    reason[~enough] = TOO_FEW_SENSORS
    reason[enough & ~ok] = NO_AGREEMENT
    reason[unchecked] = UNCHECKED
    reason[off] = OFF_TRAJECTORY
    used &= ok[:, None]
    return x.reshape(*lead, 3), rms.reshape(lead), used.reshape(*lead, s), reason.astype(str).reshape(lead)


def calibrate_linear_sensor(points: ArrayLike, readings: ArrayLike, name: str = "sensor") -> tuple[LinearSensor, float]:
    """A linear sensor from readings of known points (at least 7, not on one plane).

    Returns:
        (the sensor, RMS reading error on the points [sensor units]).

    Raises:
        ValueError: fewer than 7 usable points, or points that do not determine the sensor.
    """
    x = np.asarray(points, dtype=float).reshape(-1, 3)
    u = np.asarray(readings, dtype=float).reshape(-1)
    ok = np.isfinite(x).all(axis=1) & np.isfinite(u)
    x, u = x[ok], u[ok]
    if len(x) < 7:
        raise ValueError(f"{len(x)} known points read by sensor '{name}': a linear sensor needs at least 7")
    # normalise (Hartley): points to zero mean and unit RMS distance, readings likewise
    xm, xs = x.mean(axis=0), np.sqrt(np.mean(np.sum((x - x.mean(axis=0)) ** 2, axis=1)))
    um, us = u.mean(), max(float(np.std(u)), 1e-12)
    xn, un = (x - xm) / xs, (u - um) / us
    xh = np.hstack([xn, np.ones((len(xn), 1))])
    design = np.hstack([-xh, un[:, None] * xh])  # [-X~, u X~] . [p1; p2] = 0
    _, sv, vt = np.linalg.svd(design)
    if sv[-2] < 1e-9 * sv[0]:
        raise ValueError(f"the known points do not determine sensor '{name}' (coplanar, or too few distinct)")
    pn = vt[-1].reshape(2, 4)
    t_x = np.block([[np.eye(3) / xs, -xm[:, None] / xs], [np.zeros((1, 3)), np.ones((1, 1))]])
    t_u_inv = np.array([[us, um], [0.0, 1.0]])
    p = t_u_inv @ pn @ t_x  # back to world coordinates and sensor units
    if np.median(np.hstack([x, np.ones((len(x), 1))]) @ p[1]) < 0:
        p = -p  # the points in front of the sensor

    def resid(v: NDArray) -> NDArray:
        return LinearSensor(name, v.reshape(2, 4)).read(x) - u

    fit = least_squares(resid, p.reshape(-1), method="lm", xtol=1e-14, ftol=1e-14)
    sensor = LinearSensor(name, fit.x.reshape(2, 4))
    return sensor, float(np.sqrt(np.mean((sensor.read(x) - u) ** 2)))


def linear_rig(n_stations: int = 4, radius: float = 4.0, height: float = 2.0, focal: float = 1500.0,
               rng: np.random.Generator | None = None) -> list[LinearSensor]:
    """A simulated rig: ``n_stations`` stations on a ring looking at the volume's centre, each
    with two linear sensors, one reading the horizontal and one the vertical image coordinate."""
    from casmocap.cameras.synthetic import ring_rig

    rig = ring_rig(n_stations, radius=radius, height=height, focal=focal, distortion=(0.0, 0.0, 0.0, 0.0), rng=rng)
    sensors = []
    for cam in rig.cameras:
        p = cam.matrix @ cam.pose
        sensors.append(LinearSensor(f"{cam.name}h", np.vstack([p[0], p[2]])))
        sensors.append(LinearSensor(f"{cam.name}v", np.vstack([p[1], p[2]])))
    return sensors
