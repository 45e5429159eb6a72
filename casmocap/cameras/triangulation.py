"""Triangulation of labelled 2D observations from calibrated cameras, robust to outliers.

For every point (a marker on a frame) seen in several cameras:

1. each detection is undistorted with its camera's model (:meth:`Camera.undistort`) to the
   normalised coordinates of its ray;
2. **DLT**: the homogeneous least-squares point of the rays (Hartley & Zisserman, *Multiple View
   Geometry*, 2nd ed., sec. 12.2), each camera's two rows weighted by its detection's confidence
   and focal length (so that residuals are about pixels), solved for all points at once (a
   batched SVD);
3. **robustness** (``robust="ransac"``): every pair of cameras that sees the point proposes it;
   the proposal with the most cameras within ``max_reprojection_px`` (then the smallest error)
   wins, and the point is re-solved from those cameras; then the worst camera is dropped while
   any is beyond the threshold (``robust="exclusion"`` does only this, from all cameras);
4. **refinement**: Gauss-Newton on the reprojection error of the inlier cameras (a few
   iterations from the DLT point, again for all points at once).

A point is NaN, never a guess, when fewer than ``min_cameras`` cameras agree, when it lies
behind one of them, or when its rays are nearly parallel (the depth along them is then
undetermined); the record says which. Written by hand (numpy): OpenCV's ``triangulatePoints``
takes two cameras and no weights, and the robust loop is this module's.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from casmocap.cameras.model import Rig
from casmocap.errors import FileFormatError

#: reasons a point is not reconstructed
TOO_FEW = "fewer cameras than min_cameras see it"
NO_AGREEMENT = "no min_cameras cameras agree within max_reprojection_px"
MINORITY = "fewer than min_agreement of the cameras that see it agree"
CONTESTED = "two cameras agree on it and more than max_pair_dissent others that see it do not"
OFF_TRAJECTORY = ("a camera's detection of it is checked by no other (two cameras, or leverage above max_leverage) "
                  "and it lies off its marker's trajectory")
BEHIND = "behind a camera"
PARALLEL = "rays nearly parallel"
#: points per block times cameras (bounds the memory of a call; larger blocks are faster)
BLOCK_VALUES = 1 << 20


@dataclass(frozen=True)
class TriangulationSettings:
    """Settings of :func:`triangulate`.

    Attributes:
        min_cameras: cameras that must agree on a point (at least 2). Two cameras cannot tell an
            outlier that lies along the epipolar line from a true detection: with gross outliers
            in the data, 3 keeps every point checked by a third view (measured: no gross error
            on 8 and 12-camera rigs at 20 % outliers, against a few per 10 000 with 2).
        max_reprojection_px: a camera whose reprojection error exceeds this is an outlier [px]
            (15 px is Pose2Sim's default for markerless keypoints; passive-marker systems
            detect to a fraction of a pixel and can use 1-3 px).
        min_confidence: detections with a lower confidence are ignored.
        min_ray_angle_deg: a point whose rays meet at less than this is refused [deg]: the
            error along the rays grows as 1 / sin(angle) (at 5 deg, 11 times the error across;
            on a ring of 4 cameras at 20 % outliers, pairs at 3 deg gave 5-10 cm errors).
        min_agreement: fraction of the cameras that see a point that must agree on it: a point
            that most of its cameras contradict is not trusted (two outliers that happen to agree
            with each other, two cameras along an epipolar line), it is NaN.
        max_pair_dissent: a point that rests on two cameras is refused where more than this many
            other cameras that see it disagree (None: never). Two outliers that happen to agree
            pass every other test; a third camera that sees the point elsewhere is the only
            evidence against them. Measured on the 8-camera synthetic rig at 20 % outliers and
            1 px noise: 5 gross errors in 9400 points with None, 1 with 1, none with 0 (96.6 %
            still reconstructed); but on the 4-camera Pose2Sim keypoint trial 0 or 1 refuses
            18-20 % of the points (contested pairs are common with 4 views of keypoints), hence
            None by default (BENCHMARKS.md section 9).
        trajectory_gate_m: where the detections are a trial (``pixels`` of shape (frames,
            markers, cameras, 2)), a point that rests on two cameras (or on a camera whose
            leverage exceeds ``max_leverage``) is refused where it lies
            farther than this [m] from its marker's trajectory, taken from the marker's points
            that three or more cameras agree on within ``trajectory_window`` frames: their linear
            interpolation where there are some on both sides (the gate widened linearly with the
            frames it spans beyond 2), else the nearest one (the gate widened by twice the
            marker's 95th-percentile move per frame, per frame of the gap). The gate also widens
            with the marker's own jitter (5 times the median distance of its points to the
            midpoint of their neighbours). A two-camera point with no such point within the
            window is left to ``max_pair_dissent``. None: no check. Two outliers that agree (or
            an outlier that lies along the other camera's epipolar line) make a point that no
            test of one frame tells from a true pair whose other cameras are outliers (on a
            4-camera rig at 20 % outliers, refusing every contested pair loses a quarter of the
            points); a jump off the marker's path does (BENCHMARKS.md section 9).
        trajectory_window: frames searched on each side for the interpolation.
        max_leverage: a point on three or more cameras one of whose detections the others barely
            check is judged by its trajectory too (``trajectory_gate_m``), as a two-camera point
            is: where a camera's leverage (the largest eigenvalue of its 2x2 block of the hat
            matrix ``W J (J' W^2 J)^-1 J' W`` of the weighted reprojection at the point) exceeds
            this, its residual shows at most ``1 - leverage`` of its error along one direction,
            and an outlier there passes any reprojection threshold (two cameras facing each other
            and a third: the third alone places the point along their common axis). Two-camera
            points have leverage 1. Such points stay references of their marker's trajectory for
            the others (taking them all out left more gross errors: fewer two-camera points are
            then judged), except where they lie off it themselves. Measured on the 4-camera ring at 20 %
            outliers (BENCHMARKS.md section 9): one gross error accepted with two-camera points
            checked only, none at 0.95 (the same coverage); at 5 %, one at 0.95 and none at 0.9,
            which also refuses 1.1 % of the Pose2Sim demo's keypoints against 0.5 % at 0.95 (the
            ones refused are 41 mm median from Pose2Sim's points, the kept 3.4 mm). 0.95 is the
            linear sensors' threshold too. 1: two-camera points only.
        robust: ``ransac`` (pairs propose, the largest agreeing set wins), ``exclusion`` (drop
            the worst camera until all agree), or ``none`` (every camera that sees it).
        criterion: what must be within ``max_reprojection_px``: ``each`` camera's error (the
            default: one camera off by more is an outlier), or the point's ``rms`` over its
            cameras (Pose2Sim's rule, which keeps a camera that disagrees moderately when the
            others agree).
        refine: Gauss-Newton refinement of the reprojection error after the DLT.
        iterations: refinement iterations (at most).
    """

    min_cameras: int = 2
    max_reprojection_px: float = 15.0
    min_confidence: float = 0.0
    min_ray_angle_deg: float = 5.0
    min_agreement: float = 0.5
    max_pair_dissent: int | None = None
    trajectory_gate_m: float | None = 0.02
    trajectory_window: int = 5
    max_leverage: float = 0.95
    robust: str = "ransac"
    criterion: str = "each"
    refine: bool = True
    iterations: int = 10

    def __post_init__(self) -> None:
        if self.min_cameras < 2:
            raise ValueError(f"min_cameras must be at least 2, got {self.min_cameras}")
        if not self.max_reprojection_px > 0:
            raise ValueError(f"max_reprojection_px must be > 0, got {self.max_reprojection_px}")
        if self.criterion not in ("each", "rms"):
            raise ValueError(f"criterion must be each or rms, got {self.criterion!r}")
        if self.max_pair_dissent is not None and self.max_pair_dissent < 0:
            raise ValueError(f"max_pair_dissent must be >= 0 or None, got {self.max_pair_dissent}")
        if self.trajectory_gate_m is not None and not self.trajectory_gate_m > 0:
            raise ValueError(f"trajectory_gate_m must be > 0 or None, got {self.trajectory_gate_m}")
        if not 0.0 < self.max_leverage <= 1.0:
            raise ValueError(f"max_leverage must be in (0, 1], got {self.max_leverage}")
        if self.trajectory_window < 1:
            raise ValueError(f"trajectory_window must be at least 1, got {self.trajectory_window}")
        if self.robust not in ("ransac", "exclusion", "none"):
            raise ValueError(f"robust must be ransac, exclusion or none, got {self.robust!r}")


@dataclass(frozen=True)
class Triangulation:
    """Triangulated points and what each one rests on.

    Attributes:
        points: (..., 3) world points [m], NaN where not reconstructed.
        error_px: (...,) RMS reprojection error over the cameras used [px].
        used: (..., n_cameras) the cameras each point was solved from.
        seen: (..., n_cameras) the cameras that had a usable detection.
        reason: (...,) why a point is NaN ("" where it is not).
    """

    points: NDArray[np.float64]
    error_px: NDArray[np.float64]
    used: NDArray[np.bool_]
    seen: NDArray[np.bool_]
    reason: NDArray[np.str_]

    @property
    def n_cameras(self) -> NDArray[np.int_]:
        return np.asarray(self.used.sum(axis=-1))


def _dlt(poses: NDArray, xy: NDArray, w: NDArray) -> NDArray:
    """Weighted DLT: poses (c, 3, 4), xy (n, c, 2) normalised, w (n, c) -> (n, 3) (NaN where the
    system is degenerate).

    Each ray gives two rows ``a = u P_3 - P_1``, ``v P_3 - P_2`` with ``a . [X; 1] = 0``; for finite
    points (every point in front of the cameras) the homogeneous solution is the inhomogeneous
    least-squares one, ``sum a' a X = -sum a' a_4`` over the rows: 3x3 normal equations solved in
    closed form (Cramer's rule) for all points at once, elementwise. Their entries
    ``sum_c w^2 (u p2_i - p0_i)(u p2_j - p0_j) + (v ...)`` expanded in powers of u and v are
    four products of per-point weights (n, c) with per-camera coefficients (c, 9): one matrix
    product each, where forming the rows and their pairwise sums took about twice the work
    (callgrind, 20 000 points on 8 cameras: 65 -> 30 M instructions; the same points to 1e-15 m).
    """
    u = np.nan_to_num(xy[..., 0])  # (n, c); missing views have weight 0
    v = np.nan_to_num(xy[..., 1])
    p0, p1, p2 = poses[:, 0, :], poses[:, 1, :], poses[:, 2, :]  # (c, 4)
    i, j = _DLT_ROWS, _DLT_COLS
    w2 = w * w
    m = ((w2 * (u * u + v * v)) @ (p2[:, i] * p2[:, j])
         - (w2 * u) @ (p2[:, i] * p0[:, j] + p0[:, i] * p2[:, j])
         - (w2 * v) @ (p2[:, i] * p1[:, j] + p1[:, i] * p2[:, j])
         + w2 @ (p0[:, i] * p0[:, j] + p1[:, i] * p1[:, j]))  # (n, 9): A's six entries, then b's three
    return _solve3(m[:, 0], m[:, 1], m[:, 2], m[:, 3], m[:, 4], m[:, 5], -m[:, 6], -m[:, 7], -m[:, 8])


#: the entries (row, column) of the DLT's normal equations: the symmetric 3x3 matrix's six, then
#: the right-hand side's three (against the homogeneous coordinate)
_DLT_ROWS = np.array([0, 0, 0, 1, 1, 2, 0, 1, 2])
_DLT_COLS = np.array([0, 1, 2, 1, 2, 2, 3, 3, 3])


def _solve3(a00: NDArray, a01: NDArray, a02: NDArray, a11: NDArray, a12: NDArray, a22: NDArray,
            b0: NDArray, b1: NDArray, b2: NDArray) -> NDArray:
    """Symmetric 3x3 systems solved elementwise by Cramer's rule -> (n, 3); NaN where singular
    (determinant negligible against the trace cubed)."""
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    scale = a00 + a11 + a22
    ok = (scale > 0) & (np.abs(det) > 1e-18 * np.maximum(scale, 1e-300) ** 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(ok, 1.0 / det, np.nan)
        return np.stack([(c00 * b0 + c01 * b1 + c02 * b2) * inv,
                         (c01 * b0 + c11 * b1 + c12 * b2) * inv,
                         (c02 * b0 + c12 * b1 + c22 * b2) * inv], axis=1)


def _refine(poses: NDArray, xy: NDArray, w: NDArray, x: NDArray, iterations: int, tol: float = 1e-10) -> NDArray:
    """Gauss-Newton on sum_c w_c^2 |proj_c(x) - xy_c|^2 for all points at once ((c, n) layout,
    3x3 normal equations by Cramer's rule); a point stops where its step is under ``tol`` [m] in
    every coordinate, the iterations where none moves by more. (The points still moving are
    taken apart once they are under half: Gauss-Newton converges linearly here, at a rate set by
    each point's residuals, and the last iterations of a block had moved a few points only.)"""
    r = poses[:, :, :3]
    t = poses[:, :, 3]
    u_obs = np.nan_to_num(xy[..., 0]).T  # (c, n)
    v_obs = np.nan_to_num(xy[..., 1]).T
    wt = w.T
    out = np.array(x, dtype=float)
    idx = None  # the rows of ``out`` still iterated (None: all)
    for _ in range(iterations):
        xc = np.matmul(r, np.ascontiguousarray(x.T)) + t[:, :, None]  # (c, 3, n); contiguous: a GEMM per camera
        z = xc[:, 2]
        z = np.where(np.abs(z) > 1e-12, z, 1e-12)
        wz = wt / z  # the weights folded into the residuals and Jacobians: sums of plain products below
        u, v = xc[:, 0] / z, xc[:, 1] / z
        ru, rv = (u - u_obs) * wt, (v - v_obs) * wt
        ju, jv = _projection_rows(r, u, v, wz)

        def s(a: NDArray, b: NDArray, c: NDArray, d: NDArray) -> NDArray:
            return np.einsum("cn,cn->n", a, b) + np.einsum("cn,cn->n", c, d)

        step = -_solve3(s(ju[0], ju[0], jv[0], jv[0]), s(ju[0], ju[1], jv[0], jv[1]), s(ju[0], ju[2], jv[0], jv[2]),
                        s(ju[1], ju[1], jv[1], jv[1]), s(ju[1], ju[2], jv[1], jv[2]), s(ju[2], ju[2], jv[2], jv[2]),
                        s(ju[0], ru, jv[0], rv), s(ju[1], ru, jv[1], rv), s(ju[2], ru, jv[2], rv))
        step = np.nan_to_num(step)
        x = x + step
        if idx is None:
            out = x
        else:
            out[idx] = x
        moving = (np.abs(step[:, 0]) >= tol) | (np.abs(step[:, 1]) >= tol) | (np.abs(step[:, 2]) >= tol)
        n_moving = int(np.count_nonzero(moving))
        if n_moving == 0:
            break
        if 2 * n_moving < moving.size:
            idx = np.flatnonzero(moving) if idx is None else idx[moving]
            x, u_obs, v_obs, wt = x[moving], u_obs[:, moving], v_obs[:, moving], wt[:, moving]
    return out


def _projection_rows(r: NDArray, u: NDArray, v: NDArray, wz: NDArray) -> tuple[list[NDArray], list[NDArray]]:
    """The weighted Jacobian of the normalised projection (u, v) = (x_c / z_c, y_c / z_c) with
    respect to the world point, per camera and point: the three columns of its u row and of its v
    row, each (c, n). ``r``: the cameras' rotations (c, 3, 3); ``wz``: (c, n) the weights over
    the depths."""
    ju = [(r[:, 0, j, None] - u * r[:, 2, j, None]) * wz for j in range(3)]
    jv = [(r[:, 1, j, None] - v * r[:, 2, j, None]) * wz for j in range(3)]
    return ju, jv


def _to_cameras(poses: NDArray, x: NDArray) -> NDArray:
    """(n, 3) world points -> (n, c, 3) in every camera's frame."""
    c = poses.shape[0]
    return (x @ poses[:, :, :3].reshape(3 * c, 3).T).reshape(-1, c, 3) + poses[None, :, :, 3]


def _residuals(poses: NDArray, xy: NDArray, x: NDArray) -> tuple[NDArray, NDArray]:
    """Normalised residuals (n, c, 2) of points x (n, 3) and their depths (n, c)."""
    xc = _to_cameras(poses, x)
    z = xc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = xc[..., :2] / z[..., None]
    return proj - xy, z


def _errors_px(poses: NDArray, xy: NDArray, focal: NDArray, x: NDArray) -> tuple[NDArray, NDArray]:
    """Approximate pixel errors (n, c) from normalised residuals, and depths (n, c)."""
    res, z = _residuals(poses, xy, x)
    return np.sqrt(res[..., 0] ** 2 + res[..., 1] ** 2) * focal[None, :], z


def triangulate(
    rig: Rig, pixels: ArrayLike, confidence: ArrayLike | None = None, settings: TriangulationSettings | None = None,
) -> Triangulation:
    """Triangulate labelled detections.

    Args:
        rig: the calibrated cameras.
        pixels: (..., n_cameras, 2) detections [px], NaN where a camera does not see the point;
            a 4-D array is taken as a trial, (frames, markers, n_cameras, 2), and its two-camera
            points are checked against their markers' trajectories (``trajectory_gate_m``; pass
            the points flat, or set it to None, for detections that are not frames of markers).
        confidence: (..., n_cameras) detection confidences (weights; below ``min_confidence``
            ignored), or None (all 1).
        settings: see :class:`TriangulationSettings`.

    Raises:
        FileFormatError: ``pixels`` does not have one column per camera of the rig.
    """
    st = settings or TriangulationSettings()
    px = np.asarray(pixels, dtype=float)
    n_c = len(rig)
    if px.ndim < 2 or px.shape[-2:] != (n_c, 2):
        raise FileFormatError(rig.source or "calibration",
                              f"detections of shape {px.shape}, expected (..., {n_c}, 2) for cameras {', '.join(rig.names)}")
    lead = px.shape[:-2]
    px = px.reshape(-1, n_c, 2)
    n = px.shape[0]
    conf = np.ones((n, n_c)) if confidence is None else np.asarray(confidence, dtype=float).reshape(n, n_c)
    block = max(256, BLOCK_VALUES // n_c)
    trial = st.trajectory_gate_m is not None and len(lead) == 2 and lead[0] >= 3
    parts = [_block(rig, px[a: a + block], conf[a: a + block], st, trial) for a in range(0, n, block)] or [
        _block(rig, px, conf, st, trial)]
    x, rms, used, seen, reason, leverage = (np.concatenate([p[i] for p in parts]) for i in range(6))
    if trial:
        off = _off_trajectory(x.reshape(*lead, 3), used.reshape(*lead, n_c), leverage.reshape(lead), st).ravel()
        x[off] = np.nan
        rms[off] = np.nan
        used[off] = False
        reason[off] = OFF_TRAJECTORY
    return Triangulation(
        x.reshape(*lead, 3), rms.reshape(lead), used.reshape(*lead, n_c), seen.reshape(*lead, n_c),
        reason.astype(str).reshape(lead),
    )


def _off_trajectory(x: NDArray, used: NDArray, leverage: NDArray, st: TriangulationSettings) -> NDArray[np.bool_]:
    """The points of a trial (x: (frames, markers, 3)) on two cameras, or with a camera's
    leverage above ``max_leverage``, that lie off their marker's trajectory (see
    ``TriangulationSettings.trajectory_gate_m``): (frames, markers) mask."""
    ok = np.isfinite(x).all(axis=-1)
    n_used = used.sum(axis=-1)
    reference = ok & (n_used >= 3)
    weak = reference & (leverage > st.max_leverage)
    gate, window = float(st.trajectory_gate_m or 0.0), st.trajectory_window
    if weak.any():
        # a weak point off the others' trajectory is no reference for its neighbours (one would
        # take a true point beside it off as well)
        reference = reference & ~off_trajectory(x, weak, reference, gate, window)
    return off_trajectory(x, ok & ((n_used == 2) | weak), reference, gate, window)


def _max_leverage(poses: NDArray, w: NDArray, x: NDArray, used: NDArray[np.bool_]) -> NDArray:
    """(n,) per point the largest leverage of a camera used: the largest eigenvalue of that
    camera's 2x2 block of the hat matrix ``W J (J' W^2 J)^-1 J' W`` of the reprojection at x
    (J: the normalised projection's Jacobian, W the weights; Hoaglin & Welsch, The hat matrix in
    regression and ANOVA, 1978). 1 where a camera's detection fixes the point along a direction
    that no other detection sees (every camera of a two-camera point); the leverages' traces sum
    to 3."""
    r = poses[:, :, :3]
    xc = np.matmul(r, np.ascontiguousarray(x.T)) + poses[:, :, 3][:, :, None]  # (c, 3, n)
    z = np.where(np.abs(xc[:, 2]) > 1e-12, xc[:, 2], 1e-12)
    u, v = xc[:, 0] / z, xc[:, 1] / z
    ju, jv = _projection_rows(r, u, v, np.where(used.T, w.T, 0.0) / z)

    def s(i: int, j: int) -> NDArray:
        return np.einsum("cn,cn->n", ju[i], ju[j]) + np.einsum("cn,cn->n", jv[i], jv[j])

    a = (s(0, 0), s(0, 1), s(0, 2), s(1, 1), s(1, 2), s(2, 2))
    out = np.zeros(x.shape[0])
    for c in range(poses.shape[0]):
        gu, gv = [g[c] for g in ju], [g[c] for g in jv]
        zu, zv = _solve3(*a, *gu), _solve3(*a, *gv)
        huu = gu[0] * zu[:, 0] + gu[1] * zu[:, 1] + gu[2] * zu[:, 2]
        hvv = gv[0] * zv[:, 0] + gv[1] * zv[:, 1] + gv[2] * zv[:, 2]
        huv = gu[0] * zv[:, 0] + gu[1] * zv[:, 1] + gu[2] * zv[:, 2]
        top = 0.5 * (huu + hvv) + np.sqrt(0.25 * (huu - hvv) ** 2 + huv**2)
        out = np.maximum(out, np.where(used[:, c], np.nan_to_num(top, nan=1.0), 0.0))
    return out


def off_trajectory(
    x: NDArray, test: NDArray[np.bool_], reference: NDArray[np.bool_], gate: float, window: int
) -> NDArray[np.bool_]:
    """Which ``test`` points of a trial lie off their marker's trajectory: (frames, markers) mask.

    Args:
        x: (frames, markers, 3) points [m].
        test: (frames, markers) the points to check (those too few views check).
        reference: (frames, markers) the points the trajectory is taken from.
        gate: the distance allowed [m], before the widenings below.
        window: frames searched on each side.

    A test point is compared with the linear interpolation of its marker's nearest reference
    points on both sides within ``window`` frames (the gate widened linearly with the frames
    they span beyond 2), else with the nearest one on one side (the gate widened by twice the
    marker's 95th-percentile move per frame between reference points, per frame of the gap); the
    gate also widens with the marker's jitter (5 times the median distance of its reference
    points to the midpoint of their reference neighbours). A test point with no reference point
    within the window is not judged (False).
    """
    n_f, n_m = x.shape[:2]
    if not test.any() or not reference.any():
        return np.zeros((n_f, n_m), dtype=bool)
    before, after, has_before, has_after = _reference_neighbours(reference, window)
    # the marker's own jitter and its speed (95th percentile of its moves per frame)
    inner = reference[1:-1] & reference[:-2] & reference[2:]
    jitter = np.linalg.norm(x[1:-1] - 0.5 * (x[:-2] + x[2:]), axis=-1)
    pairs = reference[1:] & reference[:-1]
    moves = np.linalg.norm(x[1:] - x[:-1], axis=-1)
    scale = np.zeros(n_m)
    speed = np.zeros(n_m)
    for m in range(n_m):
        if inner[:, m].any():
            scale[m] = np.median(jitter[inner[:, m], m])
        if pairs[:, m].any():
            speed[m] = np.percentile(moves[pairs[:, m], m], 95)
    base = np.maximum(gate, 5.0 * scale)
    out = np.zeros((n_f, n_m), dtype=bool)
    # between two reference points: their linear interpolation, the gate widened with the span
    fi, mi = np.nonzero(test & has_before & has_after)
    if fi.size:
        b, a = before[fi, mi], after[fi, mi]
        t = ((fi - b) / (a - b))[:, None]
        predicted = (1.0 - t) * x[b, mi] + t * x[a, mi]
        out[fi, mi] = np.linalg.norm(x[fi, mi] - predicted, axis=-1) > base[mi] * np.maximum(1.0, 0.5 * (a - b))
    # on one side only (the trial's ends, a gap): the nearest reference point
    fi, mi = np.nonzero(test & (has_before ^ has_after))
    if fi.size:
        near = np.where(has_before[fi, mi], before[fi, mi], after[fi, mi])
        out[fi, mi] = np.linalg.norm(x[fi, mi] - x[near, mi], axis=-1) > base[mi] + 2.0 * speed[mi] * np.abs(fi - near)
    return out


def _reference_neighbours(reference: NDArray[np.bool_], window: int) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Per frame and marker, the nearest reference frame before and after (-1 / n_frames where
    none), and whether each is within ``window`` frames."""
    n_f, n_m = reference.shape
    frames = np.arange(n_f)[:, None]
    before = np.maximum.accumulate(np.where(reference, frames, -1), axis=0)
    before = np.vstack([np.full((1, n_m), -1), before[:-1]])
    after = np.minimum.accumulate(np.where(reference, frames, n_f)[::-1], axis=0)[::-1]
    after = np.vstack([after[1:], np.full((1, n_m), n_f)])
    return before, after, (before >= 0) & (frames - before <= window), (after < n_f) & (after - frames <= window)


def judged_by_trajectory(test: NDArray[np.bool_], reference: NDArray[np.bool_], window: int) -> NDArray[np.bool_]:
    """Which ``test`` points :func:`off_trajectory` judges (a reference point of their marker
    within ``window`` frames on at least one side)."""
    _, _, has_before, has_after = _reference_neighbours(reference, window)
    return test & (has_before | has_after)


def _count(b: NDArray[np.bool_]) -> NDArray[np.float64]:
    """True entries per row of an (n, k) boolean array, exact (as floats). NumPy reduces along a
    short last axis through a buffered iterator: ``b.sum(axis=1)`` on (20 000, 8) took 480 us
    where this product takes 90 (measured)."""
    return b @ np.ones(b.shape[1])


def _all(b: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``b.all(axis=1)`` of an (n, k) boolean array, by :func:`_count`."""
    return _count(b) == b.shape[1]


def _any(b: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``b.any(axis=1)`` of an (n, k) boolean array, by :func:`_count`."""
    return _count(b) > 0


def _finite(x: NDArray) -> NDArray[np.bool_]:
    """Whether every entry along the (short) last axis is finite, e.g. the rows of (n, 3) points
    or the (n, c, 2) detections: the sum of the entries is (a sum of finite coordinates in metres
    or pixels cannot overflow); 30 us on 20 000 points where ``isfinite(x).all(axis=1)`` takes 340."""
    total = x[..., 0]
    with np.errstate(invalid="ignore"):  # (inf - inf: not finite either)
        for k in range(1, x.shape[-1]):
            total = total + x[..., k]
    return np.isfinite(total)


def _block(
    rig: Rig, px: NDArray, conf: NDArray, st: TriangulationSettings, leverage: bool = False
) -> tuple[NDArray, ...]:
    """:func:`triangulate` on one block of points; with ``leverage``, each point's largest
    camera leverage too (:func:`_max_leverage`; zeros otherwise)."""
    n_c = len(rig)
    n = px.shape[0]
    seen = _finite(px) & np.isfinite(conf) & (conf >= st.min_confidence) & (conf > 0)
    xy = np.full((n, n_c, 2), np.nan)
    for c, cam in enumerate(rig.cameras):
        rows = seen[:, c]
        if rows.all():  # no boolean indexing where every point is seen (its copies cost more than the call)
            xy[:, c] = cam.undistort(px[:, c])
        elif rows.any():
            xy[rows, c] = cam.undistort(px[rows, c])
    seen &= _finite(xy)
    poses = np.array([cam.pose for cam in rig.cameras])  # (c, 3, 4)
    focal = np.array([0.5 * (cam.matrix[0, 0] + cam.matrix[1, 1]) for cam in rig.cameras])
    weight = np.where(seen, np.nan_to_num(conf) * focal[None, :], 0.0)
    thr = st.max_reprojection_px
    count = _count(seen)
    enough = count >= st.min_cameras
    used = seen & enough[:, None]
    x = np.full((n, 3), np.nan)
    pending = enough.copy()  # points still to be solved (and checked by the exclusion loop)

    if st.robust == "ransac" and n_c > 2:
        # points on which every camera that sees them agrees need no search
        first = _dlt(poses, xy, np.where(used, weight, 0.0))
        err0, z0 = _errors_px(poses, xy, focal, first)
        if st.criterion == "rms":
            rms0 = np.sqrt(np.where(seen, err0, 0.0) ** 2 @ np.ones(n_c) / np.maximum(count, 1))
            clean = enough & _finite(first) & (rms0 < thr) & _all(~seen | (z0 > 0))
        else:
            clean = enough & _finite(first) & _all(~seen | ((err0 < thr) & (z0 > 0)))
        search = enough & ~clean
        x[clean] = first[clean]  # solved and checked: every camera agrees
        pending = search
        best_n = np.zeros(n, dtype=int)
        best_err = np.full(n, np.inf)
        used[search] = False
        for i, j in combinations(range(n_c), 2):
            rows = np.flatnonzero(seen[:, i] & seen[:, j] & search)
            if rows.size == 0:
                continue
            cand = _dlt(poses[[i, j]], xy[rows][:, [i, j]], weight[rows][:, [i, j]])
            err, z = _errors_px(poses, xy[rows], focal, cand)
            agree = seen[rows] & (err < thr) & (z > 0)
            # local optimisation (Chum, Matas & Kittler, LO-RANSAC, 2003): re-solve from the
            # cameras that agree and let those that now agree join (a two-camera proposal
            # carries its own error, which can put a true inlier past the threshold)
            grown = _count(agree) >= 2
            if grown.any():
                again = _dlt(poses, xy[rows[grown]], np.where(agree[grown], weight[rows[grown]], 0.0))
                err2, z2 = _errors_px(poses, xy[rows[grown]], focal, again)
                agree2 = seen[rows[grown]] & (err2 < thr) & (z2 > 0)
                keep = _count(agree2) >= _count(agree[grown])
                idx = np.flatnonzero(grown)[keep]
                cand[idx], err[idx], agree[idx] = again[keep], err2[keep], agree2[keep]
            n_agree = _count(agree)
            total = np.where(agree, err, 0.0).sum(axis=1)
            better = (n_agree > best_n[rows]) | ((n_agree == best_n[rows]) & (total < best_err[rows]))
            better &= _finite(cand)
            take = rows[better]
            best_n[take] = n_agree[better]
            best_err[take] = total[better]
            used[take] = agree[better]
    solvable = np.flatnonzero(pending & (_count(used) >= st.min_cameras))
    if solvable.size:
        x[solvable] = _dlt(poses, xy[solvable], np.where(used[solvable], weight[solvable], 0.0))
    # drop the worst camera while one is beyond the threshold (and enough remain)
    behind_seen = np.zeros(n, dtype=bool)  # points that had a camera dropped for lying behind it
    if st.robust in ("ransac", "exclusion"):
        check = np.flatnonzero(pending)
        for _ in range(n_c):
            if check.size == 0:
                break
            # the points still checked only (rows of ``check``)
            used_c = used[check]
            err, z = _errors_px(poses, xy[check], focal, x[check])
            err = np.where(used_c, err, -np.inf)
            bad_depth = used_c & (z <= 0)
            ranked = np.where(bad_depth, np.inf, err)
            worst = np.argmax(ranked, axis=1)
            if st.criterion == "rms":
                finite = np.where(used_c & np.isfinite(err), err, 0.0)
                point_err = np.sqrt((finite**2).sum(axis=1) / np.maximum(_count(used_c), 1))
                point_err = np.where(_any(bad_depth), np.inf, point_err)
            else:
                point_err = ranked[np.arange(check.size), worst]
            beyond = _finite(x[check]) & (point_err >= thr)
            rows = check[beyond]
            if rows.size == 0:
                break
            check = rows
            behind_seen[rows] |= _any(bad_depth[beyond])
            used[rows, worst[beyond]] = False
            again = rows[_count(used[rows]) >= st.min_cameras]
            x[rows] = np.nan
            if again.size:
                x[again] = _dlt(poses, xy[again], np.where(used[again], weight[again], 0.0))
    if st.refine:
        ok = _finite(x)
        if ok.any():
            x[ok] = _refine(poses, xy[ok], np.where(used[ok], weight[ok], 0.0), x[ok], st.iterations)
    reason = np.full(n, "", dtype=object)
    reason[~enough] = TOO_FEW
    solved = _finite(x)
    reason[enough & ~solved] = NO_AGREEMENT
    reason[enough & ~solved & behind_seen] = BEHIND
    minority = solved & (_count(used) < st.min_agreement * _count(seen) - 1e-9)
    x[minority] = np.nan
    reason[minority] = MINORITY
    if st.max_pair_dissent is not None:
        n_used = _count(used)
        contested = _finite(x) & (n_used == 2) & (_count(seen) - n_used > st.max_pair_dissent)
        x[contested] = np.nan
        reason[contested] = CONTESTED
    # checks on the solved points: in front of every camera used, rays not parallel
    _, z = _residuals(poses, xy, np.nan_to_num(x))
    behind = _finite(x) & _any(used & (z <= 0))
    x[behind] = np.nan
    reason[behind] = BEHIND
    centres = np.array([cam.centre for cam in rig.cameras])
    ok = _finite(x)
    if ok.any():
        rays = x[ok][:, None, :] - centres[None, :, :]  # (n_ok, c, 3)
        rays /= np.sqrt(np.einsum("nci,nci->nc", rays, rays))[..., None]
        used_ok = used[ok]
        min_cos = np.ones(rays.shape[0])  # over the pairs of cameras used; 1 (parallel) with fewer than 2
        for i, j in combinations(range(n_c), 2):  # elementwise per pair: a batched 3x3 product costs more
            cos = np.abs(np.einsum("ni,ni->n", rays[:, i], rays[:, j]))  # lines: opposite rays are parallel too
            min_cos = np.where(used_ok[:, i] & used_ok[:, j], np.minimum(min_cos, cos), min_cos)
        parallel = min_cos > np.cos(np.radians(st.min_ray_angle_deg))
        idx = np.flatnonzero(ok)[parallel]
        x[idx] = np.nan
        reason[idx] = PARALLEL
    # reprojection error with each camera's full model (distortion included)
    err_px = np.full((n, n_c), np.nan)
    ok = _finite(x)
    for c, cam in enumerate(rig.cameras):
        rows = ok & used[:, c]
        if rows.all():
            d = cam.project(x) - px[:, c]
            err_px[:, c] = np.sqrt(np.einsum("ni,ni->n", d, d))
        elif rows.any():
            d = cam.project(x[rows]) - px[rows, c]
            err_px[rows, c] = np.sqrt(np.einsum("ni,ni->n", d, d))
    sq = np.where(used & ok[:, None], err_px**2, 0.0)
    n_used = _count(used & ok[:, None])
    rms = np.sqrt(sq @ np.ones(n_c) / np.maximum(n_used, 1))
    used &= ok[:, None]
    lev = np.zeros(n)
    if leverage and ok.any():
        lev[ok] = _max_leverage(poses, weight[ok], x[ok], used[ok])
    return x, np.where(ok, rms, np.nan), used, seen, reason, lev
