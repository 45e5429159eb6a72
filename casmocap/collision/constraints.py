"""Clearances of a model's body proxies from a scene's obstacles, as level-0 inequalities.

Two kinds of rows enter level 0 (every level of the hierarchy keeps them):

- **analytic** (half-spaces, spheres): the exact clearance as a CasADi expression of q (for a
  half-space one row per end of the capsule: a linear function is smallest at an end);
- **re-taken** (boxes, capsules, meshes): per proxy-obstacle pair, rows built from the closest
  features of the two at a posture (per-frame parameters of a NLP built once:
  :class:`casmocap.hierarchy.Inequality` with ``relinearise``). Against a face, the plane of the
  face through the closest point, one row per end of the proxy's core (a linear function is
  smallest at an end); against an edge or a vertex, the exact distance between the core (or its
  end) and that feature (the distance between two lines, from a line to a point, between two
  points). A pair has two rows (a sphere one), each a plane or a feature's distance by its
  parameters. After each solve the features are taken again at the solution, and the frame is
  solved again until the clearances the rows give agree with the exact ones there
  (:data:`SETTLE_TOL_M`). At their own posture the rows equal the exact clearance; the face's
  plane never over-estimates it for a convex obstacle; an edge's or vertex's distance stays exact
  while the closest points stay on those features (a plane of fixed normal there would hold the
  core back from the edge's rounded side and settle over many re-takes). A capsule held off an
  edge or a vertex of a box or a mesh also gets a row for the nearest other one within
  :data:`SECOND_BAND_M` (a core alongside a face and spanning it is closest to one of the face's
  edges or to the other as it tilts: held off one only, each solve tilts it into the other, and
  the frame settled on the separating plane, then on a second solve round the edge). A core
  inside a box is held by the plane of the face both its ends are farthest out of. Where the core went
  into the obstacle beside the feature it was held off (into a face next to the edge), the pair
  is held by the separating plane for the rest of the frame's re-takes, unless a face is then its
  closest feature.

A broad phase takes each pair's plane only where the proxy is within :data:`SEARCH_M` of the
obstacle's bounding box; a pair farther away gets a parked plane (a row that is always satisfied
by a kilometre), so a far-away scene costs no distance queries and leaves every step unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from functools import cached_property

import casadi as ca
import numpy as np
import trimesh
from numpy.typing import NDArray

from casmocap.buffered import BufferedFunction
from casmocap.collision.geometry import closest_segment_segment
from casmocap.collision.proxies import Proxy, proxies_for
from casmocap.collision.scene import (
    LINE,
    PLANE,
    Box,
    Features,
    HalfSpace,
    MeshObstacle,
    Obstacle,
    Scene,
    Sphere,
)
from casmocap.errors import HierarchyError, ModelError, UnitsError
from casmocap.hierarchy import Hierarchy, Inequality
from casmocap.kinematics import Kinematics
from casmocap.model.model import Model

#: a pair whose proxy comes within this of an obstacle's bounding box (beyond its radius and the
#: margin) gets its closest features each round [m]
SEARCH_M = 0.05
#: the contact has settled when the clearances the solver saw differ from the exact ones at its
#: solution by less than this, on every pair within :data:`BAND_M` of the margin [m]
SETTLE_TOL_M = 1e-6
#: pairs this close to the margin count for the settle test [m]
BAND_M = 1e-3
#: a pair within the margin plus this is a contact (reported) [m]
CONTACT_M = 1e-4
#: a pair deeper than this below the margin after the rounds: ``infeasible_contact`` [m]
INFEASIBLE_M = 1e-5
_PARK = 1e3
#: parameters of one linearised pair (see :meth:`Contacts._linearised_rows`)
PAIR_PARAMS = 25
#: parameters of one row of a pair: ``[s, z (3), u (3), w (4), offset]``
_BLOCK = 12
#: in a row's block: the weights (plane, end at a feature, line-line, line-point), the offset
_W, _OFFSET = 7, 11
#: in a pair's parameters: whether its rows are the separating plane (see ``relinearise``)
_PLANES = 24
#: a second feature (an edge or vertex of a box or a mesh) gets a row where the core is within this of it
#: beyond its distance from the first feature [m]
SECOND_BAND_M = 1e-2


@dataclass(frozen=True)
class Environment:
    """What a reconstruction keeps the body out of.

    Attributes:
        scene: the obstacles.
        proxies: proxies added to the model's own (the model's defaults where it has none; see
            :func:`casmocap.collision.proxies.proxies_for`).
        margin: clearance required [m]; None: the scene's.
        self_collision: see the attribute (off by default).
    """

    scene: Scene
    proxies: tuple[Proxy, ...] = ()
    margin: float | None = None
    #: keep proxies out of one another too: True for every pair of proxies on bodies that are
    #: neither the same nor joined by a joint and that are apart at the model's default posture,
    #: or the pairs of proxy names to keep apart
    self_collision: bool | tuple[tuple[str, str], ...] = False


@dataclass(frozen=True)
class ContactReport:
    """Contact diagnostics of one posture (the columns of the per-frame record).

    Attributes:
        min_clearance_mm: smallest exact clearance over all pairs (negative: penetration).
        contacts: pairs within the margin + 0.1 mm, as ``proxy@obstacle``.
        markers_inside: measured markers lying inside an obstacle.
        clearance_error_mm: largest difference between the clearance the solver saw and the
            exact one, over the pairs in contact (0 for analytic obstacles).
        infeasible: pairs still deeper than the margin allows.
    """

    min_clearance_mm: float
    contacts: tuple[str, ...] = ()
    markers_inside: tuple[str, ...] = ()
    clearance_error_mm: float = 0.0
    infeasible: tuple[str, ...] = field(default=())

    @property
    def penetration_mm(self) -> float:
        return max(0.0, -self.min_clearance_mm)


def _model_size(kin: Kinematics) -> float:
    """Extent of the model's markers and joint centres at its default posture [m]."""
    q = kin.model.default_q()
    pts = [np.asarray(kin.markers(q)).reshape(-1, 3)] if kin.model.markers else []
    for body in kin.model.bodies:
        pts.append(np.asarray(kin.point_function(body.name, np.zeros(3))(q)).reshape(1, 3))
    allp = np.vstack(pts)
    return float(np.linalg.norm(allp.max(axis=0) - allp.min(axis=0)))


class Contacts:
    """An :class:`Environment` compiled for one model: its level-0 inequalities, exact clearances
    and per-frame contact diagnostics.

    Raises:
        HierarchyError: no proxies (the model has none and none can be derived).
        ModelError: a proxy on a body the model lacks.
        UnitsError: an obstacle over 100 times or under 1/1000 of the model's size (a mesh in mm
            declared as m, or the reverse).
    """

    def __init__(self, model: Model, environment: Environment, kin: Kinematics | None = None):
        self.model = model
        self.kin = kin or Kinematics(model)
        self.scene = environment.scene
        self.margin = float(self.scene.margin if environment.margin is None else environment.margin)
        self.proxies = proxies_for(model, environment.proxies)
        if not self.proxies:
            raise HierarchyError(
                f"model '{model.name}' has no collision proxies and none can be derived (no markers or "
                "child joints): non-penetration needs proxies; pass a proxies file"
            )
        bodies = {b.name for b in model.bodies}
        for p in self.proxies:
            if p.body not in bodies:
                raise ModelError(f"proxy '{p.name}' is on body '{p.body}', which model '{model.name}' lacks", element=p.body)
        self._check_sizes()
        self._ends_fn = self.kin.points_function([(p.body, x) for p in self.proxies for x in (p.a, p.b)])
        # evaluated into preallocated arrays: CasADi's generic call converts to and from DM, which
        # costs more than this small function (twice per frame near a scene)
        self._ends_buffered = BufferedFunction(self._ends_fn)
        self.radii = np.array([p.radius for p in self.proxies])
        self._spheres = np.array([p.is_sphere for p in self.proxies], dtype=bool)
        # the broad phase's reach of each proxy: core grown by radius, margin and SEARCH_M [m]
        self._reach = self.radii + self.margin + SEARCH_M
        # the obstacles' bounding boxes (immutable obstacles: computed once)
        self._bounds_of = {id(o): np.asarray(o.bounds, dtype=float) for o in self.scene.obstacles
                           if not isinstance(o, (HalfSpace, Sphere))}
        self._ends_memo: tuple[bytes, NDArray] | None = None
        self._beyond_memo: tuple[bytes, bool] | None = None
        # each obstacle as plain numbers for :meth:`_beyond_reach`: ("plane", point, normal),
        # ("sphere", centre, radius) or ("box", low corner, high corner)
        self._reach_max = float(self._reach.max())
        self._coarse: list[tuple[str, list[float], list[float] | float]] = [
            ("plane", o.point.tolist(), o.normal.tolist()) if isinstance(o, HalfSpace)
            else ("sphere", o.center.tolist(), float(o.radius)) if isinstance(o, Sphere)
            else ("box", self._bounds_of[id(o)][0].tolist(), self._bounds_of[id(o)][1].tolist())
            for o in self.scene.obstacles
        ]
        self.analytic = tuple(o for o in self.scene.obstacles if isinstance(o, (HalfSpace, Sphere)))
        self.linearised = tuple(o for o in self.scene.obstacles if not isinstance(o, (HalfSpace, Sphere)))
        self.pair_names = tuple(f"{p.name}@{o.name}" for p in self.proxies for o in self.scene.obstacles)
        # (proxy, obstacle) of each linearised pair, and the rows of each
        self._lin_pairs = [(i, j) for i in range(len(self.proxies)) for j in range(len(self.linearised))]
        self._ends_jac_fn: ca.Function | None = None  # built when a Jacobian method first asks
        self._last_clearances: tuple[bytes, NDArray] | None = None
        self._seen_memo: tuple[bytes, NDArray] | None = None
        self._closest_memo: list[tuple[tuple[int, bytes, bytes], tuple[NDArray, Features]]] = []
        self.self_pairs = self._self_pairs(environment.self_collision)
        self.self_pair_names = tuple(f"{self.proxies[i].name}@{self.proxies[j].name}" for i, j in self.self_pairs)

    # -- set-up -----------------------------------------------------------------------------------
    def _check_sizes(self) -> None:
        size = _model_size(self.kin)
        for o in self.scene.obstacles:
            extent = o.extent()
            if extent <= 0 or size <= 0:
                continue
            if extent > 100 * size or extent < 1e-3 * size:
                hint = "were its lengths in mm? declare units = \"mm\"" if extent > size else (
                    "were its lengths in m? declare units = \"m\"")
                raise UnitsError(
                    self.scene.source or "scene",
                    f"obstacle '{o.name}' is {extent:.4g} m across, {extent / size:.3g} times the size of model "
                    f"'{self.model.name}' ({size:.3g} m): {hint}",
                )

    def _self_pairs(self, spec: bool | tuple[tuple[str, str], ...]) -> list[tuple[int, int]]:
        if spec is False:
            return []
        index = {p.name: i for i, p in enumerate(self.proxies)}
        if spec is True:
            # as robot collision matrices do (e.g. MoveIt's "adjacent" and "default" pairs): not
            # the same body, not joined by a joint, and apart at the default posture (proxies
            # that overlap there overlap by construction, e.g. at a wrist of two forearm bones)
            joined = {frozenset((j.parent, j.child)) for j in self.model.joints}
            candidates = [(i, k) for i in range(len(self.proxies)) for k in range(i + 1, len(self.proxies))
                          if self.proxies[i].body != self.proxies[k].body
                          and frozenset((self.proxies[i].body, self.proxies[k].body)) not in joined]
            if not candidates:
                return []
            apart = self._self_closest(self.model.default_q(), candidates)[0] > self.margin
            return [pair for pair, ok in zip(candidates, apart) if ok]
        pairs = []
        for a, b in spec:
            for name in (a, b):
                if name not in index:
                    raise ModelError(f"self-collision pair ({a}, {b}): no proxy '{name}' (proxies: "
                                     f"{', '.join(index)})", element=name)
            pairs.append((index[a], index[b]))
        return pairs

    def inequalities(self) -> tuple[Inequality, ...]:
        """The level-0 rows (``>= margin``): the analytic ones, then the linearised ones."""
        out = []
        if self.analytic:
            out.append(Inequality("non_penetration", self._analytic_rows, self.margin, jacobian=self._analytic_jacobian))
        if self.linearised:
            out.append(Inequality(
                "non_penetration_linearised", self._linearised_rows, self.margin,
                n_params=PAIR_PARAMS * len(self._lin_pairs), relinearise=self.relinearise,
                conservative=self.held_by_planes, jacobian=self._linearised_jacobian,
            ))
        if self.self_pairs:
            out.append(Inequality(
                "self_collision", self._self_rows, self.margin,
                n_params=6 * len(self.self_pairs), relinearise=self.relinearise_self, jacobian=self._self_jacobian,
            ))
        return tuple(out)

    def _self_rows(self, kin: Kinematics, q: ca.SX, params: ca.SX) -> ca.SX:
        """Per pair: the distance along the closest points' direction ``n`` between the points at
        parameters s, t of the two cores, less both radii (exact where it was taken); parameters
        per pair ``[s, t, n (3), park]`` (``park``: 0, or a kilometre for a pair far apart)."""
        return self._self_rows_of_ends(self._proxy_ends(kin, q), params)

    def _self_jacobian(self, kin: Kinematics, q: ca.SX, params: ca.SX) -> ca.SX:
        return self._through_ends(kin, q, lambda ends: self._self_rows_of_ends(ends, params))

    def _self_rows_of_ends(self, ends: ca.SX, params: ca.SX) -> ca.SX:
        rows = []
        for k, (i, j) in enumerate(self.self_pairs):
            s_, t_, n, park = params[6 * k], params[6 * k + 1], params[6 * k + 2: 6 * k + 5], params[6 * k + 5]
            (a1, b1), (a2, b2) = (ends[:, 2 * i], ends[:, 2 * i + 1]), (ends[:, 2 * j], ends[:, 2 * j + 1])
            p1, p2 = a1 + s_ * (b1 - a1), a2 + t_ * (b2 - a2)
            rows.append(ca.dot(n, p1 - p2) - self.radii[i] - self.radii[j] + park)
        return ca.vertcat(*rows)

    def _self_closest(
        self, q: NDArray, pairs: list[tuple[int, int]] | None = None
    ) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """(clearance, s, t, unit direction from the second core to the first) of every pair
        (default: the self-collision pairs)."""
        a, b = self.proxy_ends(q)
        i, j = np.array(self.self_pairs if pairs is None else pairs).T
        s_, t_, c1, c2 = closest_segment_segment(a[i], b[i], a[j], b[j])
        v = c1 - c2
        d = np.linalg.norm(v, axis=1)
        n = np.where(d[:, None] > 1e-12, v / np.maximum(d, 1e-300)[:, None], [0.0, 1.0, 0.0])
        return d - self.radii[i] - self.radii[j], s_, t_, n

    def relinearise_self(self, q: NDArray, p_old: NDArray | None) -> tuple[NDArray, bool]:
        """The closest points of the self-collision pairs at q, and whether ``p_old`` agreed."""
        exact, s_, t_, n = self._self_closest(q)
        far = exact > self.margin + SEARCH_M
        table = np.column_stack([s_, t_, n, np.zeros(len(n))])
        table[far, 2:5] = 0.0
        table[far, 5] = _PARK
        params = table.ravel()
        if p_old is None:
            return params, False
        seen = self._self_seen(q, p_old)
        band = (np.minimum(seen, exact) <= self.margin + BAND_M) & ~far
        settled = bool(np.all(exact >= self.margin - SETTLE_TOL_M) and np.all(np.abs(seen - exact)[band] <= SETTLE_TOL_M))
        return params, settled

    def _self_seen(self, q: NDArray, params: NDArray) -> NDArray:
        a, b = self.proxy_ends(q)
        out = np.empty(len(self.self_pairs))
        for k, (i, j) in enumerate(self.self_pairs):
            s_, t_, n, park = params[6 * k], params[6 * k + 1], params[6 * k + 2: 6 * k + 5], params[6 * k + 5]
            p1, p2 = a[i] + s_ * (b[i] - a[i]), a[j] + t_ * (b[j] - a[j])
            out[k] = n @ (p1 - p2) - self.radii[i] - self.radii[j] + park
        return out

    def _proxy_ends(self, kin: Kinematics, q: ca.SX) -> ca.SX:
        """Every proxy's ends (3, 2 n_proxies) as expressions of q: a, b of each in turn."""
        return kin.points_function([(p.body, x) for p in self.proxies for x in (p.a, p.b)])(q)

    def _through_ends(self, kin: Kinematics, q: ca.SX, rows_of_ends: Callable[[ca.SX], ca.SX]) -> ca.SX:
        """The Jacobian with respect to q of rows that depend on q through the proxies' ends
        only, by the chain rule: ``(d rows / d ends)(ends(q)) @ d ends / d q``. Each row depends on
        the six coordinates of one proxy's ends, so the first factor takes six directional
        derivatives of the rows, where CasADi's differentiation of the rows as functions of q
        propagates one per colour of q (about as many as a body's chain has coordinates)
        through the ends and the rows together: the built-in human's 63 rows of one box,
        with its markers, 54 -> 39 thousand instructions per evaluation of the fast path's
        Function (278 -> 230 us), the same values to round-off."""
        ends = self._proxy_ends(kin, q)
        e = ca.SX.sym("ends", 3, 2 * len(self.proxies))
        d_rows = ca.substitute([ca.jacobian(ca.vec(rows_of_ends(e)), ca.vec(e))], [e], [ends])[0]
        return ca.mtimes(d_rows, ca.jacobian(ca.vec(ends), q))

    def _analytic_rows(self, kin: Kinematics, q: ca.SX) -> ca.SX:
        return self._analytic_rows_of_ends(self._proxy_ends(kin, q))

    def _analytic_jacobian(self, kin: Kinematics, q: ca.SX) -> ca.SX:
        return self._through_ends(kin, q, self._analytic_rows_of_ends)

    def _analytic_rows_of_ends(self, ends: ca.SX) -> ca.SX:
        """The analytic obstacles' rows (see the module) from the proxies' ends (3, 2 n_proxies)."""
        rows = []
        for i, p in enumerate(self.proxies):
            a, b = ends[:, 2 * i], ends[:, 2 * i + 1]
            for o in self.analytic:
                value = o.segment_clearance(a, b, p.radius)
                rows.append(value[0] if p.is_sphere and value.numel() > 1 else value)
        return ca.vertcat(*rows)

    def _linearised_rows(self, kin: Kinematics, q: ca.SX, params: ca.SX) -> ca.SX:
        """Per pair, the clearance of the proxy's core from the obstacle's closest features, by the
        expression exact for that pair of features: two rows for a capsule (its core's two ends
        against a face's plane, or its closest feature, an edge or a vertex, and the nearest other
        one), one for a sphere. Parameters per pair (:data:`PAIR_PARAMS`): a block per row,
        ``[s, z (3), u (3), w (4), offset]``, then ``planes``. With ``d = b - a`` the core's
        direction, ``x = a + s d`` one of its points and ``v = x - z``, a row is
        ``sum_k w_k f_k - radius - offset`` over:

        - ``u . v``: the height of x over the plane through z of normal u (a face: x an end of
          the core, s = 0 or 1);
        - ``|v - (u . v) u|``: x from the line through z along u (an end of the core at an edge),
          or from the point z (u = 0: an end at a vertex);
        - ``|(a - z) . (d x u)| / |d x u|``: the core's line from the edge's line (the inside of
          the core at the inside of an edge: exact while the closest points stay inside both);
        - ``|(z - a) x d| / |d|``: the core's line from the point z (the inside of the core at a
          vertex).

        A capsule held off an edge or a vertex of a box or a mesh has its second row on the
        obstacle's nearest other edge or vertex (see
        :meth:`casmocap.collision.scene.Box.second_features`). An offset of a kilometre parks a
        row that is not in use; ``planes`` is not in the rows (see :meth:`relinearise`).
        """
        return self._rows_function(self._proxy_ends(kin, q), params)

    def _linearised_jacobian(self, kin: Kinematics, q: ca.SX, params: ca.SX) -> ca.SX:
        return self._through_ends(kin, q, lambda ends: self._rows_function(ends, params))

    @cached_property
    def _rows_function(self) -> ca.Function:
        """(proxy ends (3, 2 n_proxies): a, b of each in turn, params) -> the linearised rows (see
        :meth:`_linearised_rows`): the one expression of the rows, for the NLP and for what
        they give at a posture (:meth:`_seen`)."""
        ends = ca.SX.sym("ends", 3, 2 * len(self.proxies))
        params = ca.SX.sym("p", PAIR_PARAMS * len(self._lin_pairs))
        rows = []
        eps = 1e-24

        def row(a: ca.SX, b: ca.SX, r: float, block: ca.SX) -> ca.SX:
            s_, z, u, w, offset = block[0], block[1:4], block[4:7], block[7:11], block[11]
            d = b - a
            v = a + s_ * d - z
            uv = ca.dot(u, v)
            az = a - z
            du = ca.cross(d, u)
            terms = [
                uv,
                ca.sqrt(ca.fmax(ca.dot(v, v) - uv**2, 0.0) + eps),
                ca.sqrt(ca.dot(az, du) ** 2 + eps) / ca.sqrt(ca.dot(du, du) + eps),
                ca.sqrt(ca.sumsqr(ca.cross(az, d)) + eps) / ca.sqrt(ca.dot(d, d) + eps),
            ]
            return w[0] * terms[0] + w[1] * terms[1] + w[2] * terms[2] + w[3] * terms[3] - r - offset

        for k, (i, _) in enumerate(self._lin_pairs):
            a, b = ends[:, 2 * i], ends[:, 2 * i + 1]
            r = self.proxies[i].radius
            base = PAIR_PARAMS * k
            for j in range(1 if self.proxies[i].is_sphere else 2):
                rows.append(row(a, b, r, params[base + _BLOCK * j: base + _BLOCK * (j + 1)]))
        return ca.Function("linearised_rows", [ends, params], [ca.vertcat(*rows)])

    # -- numeric ----------------------------------------------------------------------------------
    def proxy_ends(self, q: NDArray) -> tuple[NDArray, NDArray]:
        """World positions of every proxy's ends a, b (n_proxies, 3) at posture q [m]."""
        ends = self._ends(q)
        return ends[0::2].copy(), ends[1::2].copy()

    def _ends(self, q: NDArray) -> NDArray:
        """Every proxy's ends at q, a then b for each proxy (2 n_proxies, 3) [m]; the last
        posture's kept (a frame asks several times per posture). Not to be written to."""
        q = np.asarray(q, dtype=float)
        key = q.tobytes()
        if self._ends_memo is None or self._ends_memo[0] != key:
            self._ends_memo = (key, self._ends_buffered(q)[0].T.copy())
        return self._ends_memo[1]

    def _beyond_reach(self, q: NDArray) -> bool:
        """Whether every proxy-obstacle pair at q is beyond the broad phase's reach (every
        clearance >= margin + :data:`SEARCH_M`), shown by one box around all the proxies' cores
        grown by the largest reach: conservative (False says nothing), two array operations and a
        few numbers per obstacle, where the pairs' own tests take a few array operations per
        obstacle and pair kind. Self pairs are not covered: False where there are any."""
        if self.self_pairs:
            return False
        key = np.asarray(q, dtype=float).tobytes()
        if self._beyond_memo is not None and self._beyond_memo[0] == key:  # a frame asks twice at its start
            return self._beyond_memo[1]
        lo, hi = self._cores_box(q)
        beyond = all(self._coarse_far(j, lo, hi) for j in range(len(self._coarse)))
        self._beyond_memo = (key, beyond)
        return beyond

    def _cores_box(self, q: NDArray) -> tuple[list[float], list[float]]:
        """The axis-aligned box (low, high corners) around every proxy's core at q [m]."""
        ends = self._ends(q)
        return ends.min(axis=0).tolist(), ends.max(axis=0).tolist()

    def _coarse_far(self, j: int, lo: list[float], hi: list[float]) -> bool:
        """Whether obstacle j is beyond the largest reach from every point of the box lo-hi
        (around the proxies' cores): then every proxy's pair with it is beyond the broad phase."""
        kind, x, y = self._coarse[j]
        reach = self._reach_max
        if kind == "plane":
            # the lowest signed distance over the box: at the corner the unit normal y points away from
            assert isinstance(y, list)
            return sum(n * ((lo_k if n > 0 else hi_k) - p) for n, lo_k, hi_k, p in zip(y, lo, hi, x)) >= reach
        if kind == "sphere":
            assert isinstance(y, float)
            gap2 = sum(max(lo_k - c, 0.0, c - hi_k) ** 2 for c, lo_k, hi_k in zip(x, lo, hi))
            return bool(gap2**0.5 - y >= reach)
        assert isinstance(y, list)
        return not all(hi_k + reach >= b0 and lo_k - reach <= b1 for lo_k, hi_k, b0, b1 in zip(lo, hi, x, y))

    def _features(self, a: NDArray, b: NDArray, o: Obstacle) -> tuple[NDArray, Features]:
        """(near, closest features) of every proxy against a linearised obstacle (the features of
        a proxy not near it are not computed: ``sd`` inf). The last few postures' are kept: a
        frame asks at its start and at its solution for both the rows and the clearances. Not
        to be written to."""
        key = (id(o), a.tobytes(), b.tobytes())
        for k, kept in self._closest_memo:
            if k == key:
                return kept
        kept = self._features_uncached(a, b, o)
        self._closest_memo = [(key, kept), *self._closest_memo[: 2 * len(self.linearised) - 1]]
        return kept

    def _near(self, a: NDArray, b: NDArray, o: Obstacle) -> NDArray[np.bool_]:
        """The broad phase: the proxies whose core, grown by radius + margin + :data:`SEARCH_M`,
        meets the bounding box of linearised obstacle ``o`` (a proxy inside the obstacle, however
        large, is within its box: near)."""
        reach = self._reach
        lo, hi = self._bounds_of[id(o)]
        return np.all((np.maximum(a, b) + reach[:, None] >= lo) & (np.minimum(a, b) - reach[:, None] <= hi), axis=1)

    def _features_uncached(self, a: NDArray, b: NDArray, o: Obstacle) -> tuple[NDArray, Features]:
        reach = self._reach
        near = self._near(a, b, o)
        idx = np.flatnonzero(near)
        if not idx.size:
            return near, Features.none(len(a))
        if isinstance(o, MeshObstacle):
            f = o.segment_features(a[idx], b[idx], reach[idx])
        else:
            f = o.segment_features(a[idx], b[idx])  # type: ignore[union-attr]
        return near, f.among(len(a), idx)

    def _second_features(self, o: Obstacle, a: NDArray, b: NDArray, near: NDArray[np.bool_], f: Features) -> Features | None:
        """A box's or a mesh's second features (see ``second_features``) of the proxies near it
        (asked for the segments its closest features were computed for, whose distances to the
        edges a box keeps), in the proxies' order; None for other obstacles or none near."""
        idx = np.flatnonzero(near)
        # (only segments held off an edge or a vertex have one)
        if not (isinstance(o, (Box, MeshObstacle)) and np.any(near & (f.kind != PLANE) & np.isfinite(f.sd))):
            return None
        return o.second_features(a[idx], b[idx], f.of(idx), SECOND_BAND_M).among(len(a), idx)

    def _closest(self, a: NDArray, b: NDArray, o: Obstacle) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """(near, core signed distance, point, normal) of every proxy against a linearised obstacle."""
        near, f = self._features(a, b, o)
        return near, f.sd, f.p, f.normal

    @staticmethod
    def held_by_planes(params: NDArray) -> bool:
        """Whether rows with these parameters (:meth:`relinearise`'s) hold some pair by its
        separating plane in place of its closest edge or vertex: a half-space that excludes
        part of the free space round the edge (the rows are then safe, but an optimum on them
        may not be one of the obstacle's exact clearance)."""
        table = np.asarray(params).reshape(-1, PAIR_PARAMS)
        return bool(np.any(table[:, _PLANES] > 0.0))

    def relinearise(self, q: NDArray, p_old: NDArray | None) -> tuple[NDArray, bool]:
        """The rows' features at posture q (see :meth:`_linearised_rows`), and whether ``p_old``
        agreed with them there. A face holds both ends of the core on its side of the face's
        plane (exact: a linear function is smallest at an end). An edge or a vertex holds the
        core by its exact distance from that feature (a plane of fixed normal there would hold the
        core back from the edge's rounded side, each re-take moving it only part of the way: a
        contact sliding round an edge would settle slowly, if at all)."""
        a, b = self.proxy_ends(q)
        table = np.zeros((len(self._lin_pairs), PAIR_PARAMS))
        table[:, _OFFSET] = table[:, _BLOCK + _OFFSET] = -_PARK  # parked: every row a kilometre off
        exact = np.full(len(self._lin_pairs), np.inf)
        ab = b - a
        length2 = np.einsum("ij,ij->i", ab, ab)
        old = None if p_old is None else p_old.reshape(-1, PAIR_PARAMS)
        for j, o in enumerate(self.linearised):
            near, f = self._features(a, b, o)
            t = np.clip(np.einsum("ij,ij->i", f.p - a, ab) / np.maximum(length2, 1e-300), 0.0, 1.0)
            second = self._second_features(o, a, b, near, f)
            found = near & np.isfinite(f.sd)
            face = found & (f.kind == PLANE)
            if face.any():  # (every such pair at once: a floor under the feet holds several)
                i_f = np.flatnonzero(face)
                k_f = i_f * len(self.linearised) + j
                exact[k_f] = f.sd[i_f] - self.radii[i_f]
                _plane_rows(table, k_f, f.y[i_f], f.normal[i_f], self._spheres[i_f])
            for i in np.flatnonzero(found & ~face):
                k = int(i) * len(self.linearised) + j
                exact[k] = f.sd[i] - self.radii[i]
                # an exact feature distance holds the core off that feature only: where the core
                # went into the obstacle beside it (into a face next to the edge it was held off),
                # the pair is held by the conservative plane for the rest of the frame's re-takes
                # (a face is held by its own plane anyway)
                held_off = old is not None and (_held_off_a_feature(old[k, :_BLOCK])
                                                or _held_off_a_feature(old[k, _BLOCK: 2 * _BLOCK]))
                planes = old is not None and (
                    bool(old[k, _PLANES]) or (held_off and exact[k] < self.margin - SETTLE_TOL_M))
                table[k] = _pair_params(f, int(i), float(t[i]), ab[i], bool(self.proxies[i].is_sphere), planes)
                if (second is not None and not self.proxies[i].is_sphere and _held_off_a_feature(table[k, :_BLOCK])
                        and np.isfinite(second.sd[i])):
                    t2 = float(np.clip((second.p[i] - a[i]) @ ab[i] / max(float(length2[i]), 1e-300), 0.0, 1.0))
                    block = _feature_block(second, int(i), t2, ab[i], False)
                    if block is not None:
                        table[k, _BLOCK: 2 * _BLOCK] = block
        params = table.ravel()
        if p_old is None:
            return params, False
        seen = self._seen(a, b, p_old)
        band = np.minimum(seen, exact) <= self.margin + BAND_M
        settled = bool(np.all(exact >= self.margin - SETTLE_TOL_M) and np.all(np.abs(seen - exact)[band] <= SETTLE_TOL_M))
        return params, settled

    def _seen(self, a: NDArray, b: NDArray, params: NDArray) -> NDArray:
        """Per linearised pair, the clearance its rows give at ends a, b [m] (the smallest row).
        The last one is kept: a frame's settle test and its record ask for the same. Not to be
        written to."""
        if not self._lin_pairs:
            return np.zeros(0)
        key = a.tobytes() + b.tobytes() + np.asarray(params, dtype=float).tobytes()
        if self._seen_memo is not None and self._seen_memo[0] == key:
            return self._seen_memo[1]
        ends = np.empty((2 * len(self.proxies), 3))  # column-major (3, 2 n_proxies): a, b of each in turn
        ends[0::2], ends[1::2] = a, b
        rows = self._rows_buffered(ends.ravel(), params)[0].ravel()
        seen = np.minimum.reduceat(rows, self._pair_starts)
        self._seen_memo = (key, seen)
        return seen

    @cached_property
    def _rows_buffered(self) -> BufferedFunction:
        return BufferedFunction(self._rows_function)

    @cached_property
    def _pair_starts(self) -> NDArray[np.intp]:
        """The first row of each linearised pair in :meth:`_rows_function`'s output."""
        sizes = [1 if self.proxies[i].is_sphere else 2 for i, _ in self._lin_pairs]
        return np.cumsum([0, *sizes[:-1]]).astype(np.intp)

    def closest_features(self, q: NDArray, band: float) -> list[tuple[int, float, float, NDArray]]:
        """The pairs whose clearance at posture q is below ``margin + band`` [m], each as
        (proxy index, clearance [m], parameter t of the proxy core's closest point, outward unit
        normal of the obstacle there): what a Jacobian method needs to push a proxy out."""
        a, b = self.proxy_ends(q)
        out: list[tuple[int, float, float, NDArray]] = []
        limit = self.margin + band
        for o in self.scene.obstacles:
            if isinstance(o, HalfSpace):
                da, db = o.signed_distance(a), o.signed_distance(b)
                for i in range(len(a)):
                    t = 0.0 if da[i] <= db[i] else 1.0
                    clear = float(min(da[i], db[i])) - self.radii[i]
                    if clear < limit:
                        out.append((i, clear, t, o.normal.copy()))
                continue
            if isinstance(o, Sphere):
                centre = np.broadcast_to(o.center, a.shape)
                t_all, _, p_all, _ = closest_segment_segment(a, b, centre, centre)
                sd_all = o.signed_distance(p_all)
                for i in range(len(a)):
                    clear = float(sd_all[i]) - self.radii[i]
                    if clear < limit:
                        v = p_all[i] - o.center
                        n = v / max(float(np.linalg.norm(v)), 1e-300)
                        out.append((i, clear, float(t_all[i]), n))
                continue
            near, sd, point, normal = self._closest(a, b, o)
            for k in np.flatnonzero(near):
                i = int(k)
                clear = float(sd[i]) - self.radii[i]
                if clear < limit:
                    ab = b[i] - a[i]
                    t = float(np.clip((point[i] - a[i]) @ ab / max(float(ab @ ab), 1e-300), 0.0, 1.0))
                    out.append((i, clear, t, normal[i].copy()))
        return out

    def proxy_end_jacobians(self, q: NDArray) -> tuple[NDArray, NDArray]:
        """Jacobians d a / d q and d b / d q (n_proxies, 3, n_q) of every proxy's ends at q."""
        if self._ends_jac_fn is None:
            qs = ca.SX.sym("q", self.kin.n_q)
            ends = ca.vec(self._ends_fn(qs))  # (x, y, z) of each end in turn
            self._ends_jac_fn = ca.Function("proxy_end_jacobians", [qs], [ca.densify(ca.jacobian(ends, qs))])
        jac = np.asarray(self._ends_jac_fn(np.asarray(q, dtype=float))).reshape(len(self.proxies), 2, 3, self.kin.n_q)
        return jac[:, 0], jac[:, 1]

    def project_outside(self, points: NDArray) -> NDArray:
        """``points`` (n, 3) with those inside an obstacle moved to its nearest surface point
        (NaN rows kept): the god-object's proxy of a target that went through a surface."""
        out = np.array(points, dtype=float)
        ok = np.all(np.isfinite(out), axis=1)
        for _ in range(3):  # a point pushed out of one obstacle may sit in another
            moved = False
            for o in self.scene.obstacles:
                idx = np.flatnonzero(ok)
                if not idx.size:
                    break
                sd = o.signed_distance(out[idx])
                inside = idx[sd < 0]
                if not inside.size:
                    continue
                moved = True
                if isinstance(o, HalfSpace):
                    out[inside] -= np.outer(o.signed_distance(out[inside]), o.normal)
                elif isinstance(o, Sphere):
                    v = out[inside] - o.center
                    out[inside] = o.center + o.radius * v / np.maximum(np.linalg.norm(v, axis=1), 1e-300)[:, None]
                elif isinstance(o, MeshObstacle):
                    out[inside] = trimesh.proximity.closest_point(o.mesh, out[inside])[0]
                else:
                    out[inside] = o._closest_surface(out[inside])[0]  # type: ignore[union-attr]
            if not moved:
                break
        return out

    def _min_clearance(self, q: NDArray) -> float:
        values = [float(self.clearances(q).min())] if self.scene.obstacles else []
        if self.self_pairs:
            values.append(float(self._self_closest(q)[0].min()))
        return min(values, default=np.inf)

    def penetrates(self, q: NDArray, tol: float = SETTLE_TOL_M) -> bool:
        """Whether a pair (self pairs included) is closer than the margin less ``tol`` at q."""
        if tol >= 0.0 and self._beyond_reach(q):
            return False
        return self._min_clearance(q) < self.margin - tol

    def far(self, q: NDArray) -> bool:
        """Whether every pair at q is beyond the broad phase's reach (margin + :data:`SEARCH_M`)."""
        if self._beyond_reach(q):
            return True
        return self._min_clearance(q) >= self.margin + SEARCH_M - 1e-9  # (the bound of pairs out of reach)

    def clearances(self, q: NDArray) -> NDArray[np.float64]:
        """Exact clearance of every pair (:attr:`pair_names` order) at posture q [m]; a pair farther
        than the broad phase looks gets a lower bound (>= :data:`SEARCH_M`)."""
        q = np.asarray(q, dtype=float)
        key = q.tobytes()
        cached = self._last_clearances
        if cached is not None and cached[0] == key:  # the driver asks twice per posture
            return cached[1].copy()
        out = self._clearances(q)
        self._last_clearances = (key, out)
        return out.copy()

    def _clearances(self, q: NDArray) -> NDArray[np.float64]:
        a, b = self.proxy_ends(q)
        n_o = len(self.scene.obstacles)
        out = np.empty(len(self.proxies) * n_o)
        # (every obstacle beyond the broad phase's reach where the frame's check at q said so)
        beyond = self._beyond_memo is not None and self._beyond_memo[0] == q.tobytes() and self._beyond_memo[1]
        lo, hi = self._cores_box(q) if not beyond else ([], [])
        for j, o in enumerate(self.scene.obstacles):
            if isinstance(o, (HalfSpace, Sphere)):  # exact wherever it is
                values = o.segment_distance(a, b) - self.radii
            elif beyond or self._coarse_far(j, lo, hi) or not self._near(a, b, o).any():
                # the broad phase alone: every proxy out of reach
                values = np.full(len(a), self.margin + SEARCH_M)
            else:
                near, sd, _, _ = self._closest(a, b, o)
                values = np.where(near, sd, self.margin + SEARCH_M + self.radii) - self.radii
            out[j::n_o] = values
        return out

    def report(self, q: NDArray, markers: NDArray, marker_names: tuple[str, ...],
               params: Mapping[str, NDArray] | None = None) -> ContactReport:
        """The contact diagnostics of posture q, with the measured ``markers`` (n, 3) [m] and the
        parameters the solver last saw (by inequality name), for the clearance error."""
        clear = self.clearances(q)
        names = self.pair_names
        errors = [0.0]
        params = params or {}
        if "non_penetration_linearised" in params:
            a, b = self.proxy_ends(q)
            seen = self._seen(a, b, params["non_penetration_linearised"])
            n_o = len(self.scene.obstacles)
            lin_cols = [j for j, o in enumerate(self.scene.obstacles) if not isinstance(o, (HalfSpace, Sphere))]
            exact = np.array([clear[i * n_o + lin_cols[j]] for i, j in self._lin_pairs])
            close = exact <= self.margin + BAND_M
            errors += list(np.abs(seen - exact)[close])
        if self.self_pairs:
            exact_self = self._self_closest(q)[0]
            if "self_collision" in params:
                seen_self = self._self_seen(q, params["self_collision"])
                close = exact_self <= self.margin + BAND_M
                errors += list(np.abs(seen_self - exact_self)[close])
            clear = np.concatenate([clear, exact_self])
            names = names + self.self_pair_names
        lowest = float(clear.min()) if clear.size else np.inf
        contacts = tuple(names[k] for k in np.flatnonzero(clear <= self.margin + CONTACT_M)) if (
            lowest <= self.margin + CONTACT_M) else ()
        infeasible = tuple(names[k] for k in np.flatnonzero(clear < self.margin - INFEASIBLE_M)) if (
            lowest < self.margin - INFEASIBLE_M) else ()
        visible = np.all(np.isfinite(markers), axis=1)
        inside: tuple[str, ...] = ()
        if visible.any() and self.scene.obstacles:
            inside = tuple(np.asarray(marker_names)[visible][self.scene.contains(markers[visible])])
        return ContactReport(lowest * 1e3, contacts, inside, float(max(errors)) * 1e3, infeasible)


#: an edge within this angle of the core's direction is held by the plane rows instead: the
#: distance between two nearly parallel lines is ill-conditioned [rad]
_PARALLEL_RAD = 0.1
_SIN_PARALLEL = math.sin(_PARALLEL_RAD)
#: a closest point within this fraction of the core's length of its end counts as at the end
_END_T = 1e-9


def _held_off_a_feature(block: NDArray) -> bool:
    """Whether a row's parameters (a block of :data:`PAIR_PARAMS`) hold the core off an edge or a
    vertex (in use, no plane)."""
    return bool(block[_OFFSET] > -_PARK and block[_W] == 0.0)


def _plane_rows(table: NDArray, k: NDArray[np.intp], y: NDArray, n: NDArray, sphere: NDArray[np.bool_]) -> None:
    """Pairs ``k`` of ``table`` (parked) held by the plane through y (m, 3) of normal n: a face's
    rows (both ends of the core, s = 0 and 1, on the plane's side; one row for a sphere)."""
    for s, rows, y_s, n_s in ((0.0, k, y, n), (1.0, k[~sphere], y[~sphere], n[~sphere])):
        c = 0 if s == 0.0 else _BLOCK
        table[rows, c] = s
        table[rows, c + 1: c + 4] = y_s
        table[rows, c + 4: c + 7] = n_s
        table[rows, c + _W] = 1.0
        table[rows, c + _OFFSET] = 0.0


def _feature_block(f: Features, i: int, t: float, d: NDArray, sphere: bool) -> NDArray | None:
    """A row's parameters ``[s, z (3), u (3), w (4), offset]`` (see
    :meth:`Contacts._linearised_rows`) for proxy i's feature in ``f``, its core's closest point at
    parameter t, d its direction; None where the plane rows hold it instead (a face, or an edge
    nearly parallel to the core)."""
    at_end = sphere or t <= _END_T or t >= 1.0 - _END_T
    kind = int(f.kind[i])
    if kind == LINE and not at_end:
        # (on the numbers: NumPy's cross and norm of 3-vectors cost 90 us here, per pair and re-take)
        (d0, d1, d2), (u0, u1, u2) = d.tolist(), f.u[i].tolist()
        cross2 = (d1 * u2 - d2 * u1) ** 2 + (d2 * u0 - d0 * u2) ** 2 + (d0 * u1 - d1 * u0) ** 2
        sin = math.sqrt(cross2) / max(math.sqrt(d0 * d0 + d1 * d1 + d2 * d2), 1e-300)
        if sin < _SIN_PARALLEL:
            return None  # nearly parallel to the edge: the plane of the contact holds both ends
    if kind == PLANE:
        return None
    out = np.zeros(_BLOCK)
    out[0] = (0.0 if (sphere or t <= 0.5) else 1.0) if at_end else 0.0
    out[1:4] = f.y[i]
    out[_OFFSET] = f.offset[i]
    if at_end:  # from the core's end: to the edge's line (u its direction) or the vertex (u = 0)
        out[4:7] = f.u[i] if kind == LINE else 0.0
        out[_W + 1] = 1.0
    elif kind == LINE:
        out[4:7] = f.u[i]
        out[_W + 2] = 1.0
    else:
        out[_W + 3] = 1.0
    return out


def _pair_params(f: Features, i: int, t: float, d: NDArray, sphere: bool, planes: bool = False) -> NDArray:
    """The parameters (:data:`PAIR_PARAMS`,) of proxy i's pair from its closest features (the
    separating plane whatever the feature where ``planes``): the plane at both ends of the core
    (at its one point for a sphere), or the feature's row and the second row parked."""
    out = np.zeros(PAIR_PARAMS)
    out[_OFFSET] = out[_BLOCK + _OFFSET] = -_PARK
    out[_PLANES] = float(planes)
    block = None if planes else _feature_block(f, i, t, d, sphere)
    if block is not None:
        out[:_BLOCK] = block
        return out
    _plane_rows(out[None, :], np.zeros(1, dtype=np.intp), f.y[i][None], f.normal[i][None], np.array([sphere]))
    return out


def with_environment(
    hierarchy: Hierarchy, model: Model, environment: Environment | Scene, margin: float | None = None,
    kin: Kinematics | None = None,
) -> Hierarchy:
    """``hierarchy`` with the environment's non-penetration added to level 0."""
    env = environment if isinstance(environment, Environment) else Environment(environment, margin=margin)
    if margin is not None:
        env = replace(env, margin=margin)
    contacts = Contacts(model, env, kin)
    constraints = hierarchy.constraints
    return replace(hierarchy, constraints=replace(
        constraints, inequalities=(*constraints.inequalities, *contacts.inequalities())))


def non_penetration(model: Model, scene: Scene, margin: float | None = None) -> tuple[Inequality, ...]:
    """The level-0 inequalities keeping ``model``'s proxies out of ``scene``."""
    return Contacts(model, Environment(scene, margin=margin)).inequalities()


def clearance_function(kin: Kinematics, scene: Scene):  # type: ignore[no-untyped-def]
    """q (n_q,) -> exact clearances (n_pairs,) [m] in :attr:`Contacts.pair_names` order."""
    contacts = Contacts(kin.model, Environment(scene), kin)
    return contacts.clearances


def pair_names(model: Model, scene: Scene) -> tuple[str, ...]:
    """One name per proxy-obstacle pair: ``<proxy>@<obstacle>``."""
    return Contacts(model, Environment(scene)).pair_names
