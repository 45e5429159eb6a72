"""The step of the hierarchical Newton path: lexicographic least squares with active constraints.

Given, at the current posture ``q``, every level's weighted residual ``r_k`` (m_k,), its Jacobian
``J_k`` (m_k, n_q) and optionally its residual curvature ``S_k = sum_i r_ki * hess(r_ki)`` (n_q, n_q),
the quadratic model of level ``k``'s objective ``F_k = ||r_k||^2`` around ``q`` is::

    F_k(q + dq) ~ F_k + 2 g_k' dq + dq' H_k dq,   g_k = J_k' r_k,   H_k = J_k' J_k + S_k

The step minimises the models in priority order: level 0 (active constraints, linearised, as
equalities ``A dq = b``), then level 1 in the null space of level 0, level 2 in the null space of
levels 0 and 1, and so on. A level's null space is spanned by the eigenvectors of its projected
``J_k' J_k`` whose eigenvalues are negligible (below ``rank_tol**2`` times the largest): the
directions in which its residuals do not change to first order, which it leaves to the levels
below. In the other directions (its range) the level takes a Newton step on ``H_k`` when its
curvature is given (quadratic convergence where its optimum is not zero, as on real marker data),
else a Gauss-Newton step.

Where a level's Jacobian is rank deficient on its free directions but its residual curvature is
given, range and null space are those of the Newton model ``H_k`` (as in the hierarchical Newton
method of Pfeiffer, Escande, Gergondet & Kheddar, IEEE Trans. Control Syst. Technol. 2023): a
direction along which the level's objective curves at second order only (the feet's markers on a
nearly straight knee) stays with the level, because a lower level moving along it would raise the
level's objective at second order, by more than its tolerance delta_j (which the solver's step
acceptance checks): with the first-order split such steps were rejected one after the other (27
iterations, or IPOPT, instead of 6 on straight-knee frames of the Gait2392 walk, pelvis and feet
first). Where the curvature would make a level's model less than half as convex as Gauss-Newton's
in some direction (ill-conditioned levels, far from an optimum) the level takes the Gauss-Newton
split and step instead. Each level's step is Levenberg-Marquardt damped by ``lam`` times its largest
curvature. Where a level's null space is structural (the variables its residuals do not depend
on), the step is found by Cholesky factorisations on the variables, without eigendecomposition;
under active level-0 rows likewise on the basis of their null space, which keeps the free variables
the rows do not involve as coordinate axes.

Written by hand: the hierarchical least-squares solvers of the literature (lexls, the NIPM-HLSP
code) are C++ libraries without Python packages, and the problems here are small (n_q <= ~60).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray


@dataclass
class LinearisedLevel:
    """One level at the current posture.

    Attributes:
        residual: (m,) weighted residual.
        jacobian: (m, n_q).
        curvature: (n_q, n_q) residual curvature ``sum_i r_i hess(r_i)``, or None.
        coupling: (n_q, n_q) Lagrangian curvature of the constraints the level moves on (level 0,
            higher levels that fit exactly), or None. It may make the model less convex than
            Gauss-Newton's (a curved constraint set): it is used wherever the total stays positive
            definite, where the residual curvature must keep half of Gauss-Newton's.
    """

    residual: NDArray[np.float64]
    jacobian: NDArray[np.float64]
    curvature: NDArray[np.float64] | None = None
    coupling: NDArray[np.float64] | None = None
    #: ``J' J`` (n_q, n_q) and ``J' r`` (n_q,), where the evaluation gave them (the fast path's
    #: CasADi Function forms them on the Jacobian's sparsity, several times cheaper than a dense
    #: product of a marker Jacobian, whose rows depend on one chain each); else formed here when
    #: first needed
    normal: NDArray[np.float64] | None = None
    gradient: NDArray[np.float64] | None = None

    @property
    def jtj(self) -> NDArray[np.float64]:
        """``J' J`` (n_q, n_q), formed on first use (a trial point that is rejected needs none)."""
        if self.normal is None:
            self.normal = self.jacobian.T @ self.jacobian
        return self.normal

    def model_gradient(self, dq: NDArray[np.float64]) -> NDArray[np.float64]:
        """Gauss-Newton gradient of the model at ``q + dq``: ``J' (r + J dq)``."""
        if self.gradient is None:
            self.gradient = self.jacobian.T @ self.residual
        return self.gradient + self.jtj @ dq


def _newton_system(
    gn: NDArray, g: NDArray, dq: NDArray, level: LinearisedLevel, directions: NDArray, damping: float,
    keep: float = 0.5,
) -> tuple[NDArray, NDArray, NDArray | None]:
    """The system matrix and gradient of a level's step on some directions.

    ``gn`` is Gauss-Newton's curvature on the directions, ``g`` the model gradient there;
    ``directions`` is either an index array of variables (the directions are coordinate axes) or
    an (n_q, k) matrix of orthonormal columns. Returns (matrix, gradient, the second-order terms
    used (n_q, n_q), or None where the step is Gauss-Newton's).
    """
    if directions.ndim == 1:
        def project(m: NDArray) -> NDArray:
            return _principal(m, directions)

        def project_vec(v: NDArray) -> NDArray:
            return v[directions]
    else:
        def project(m: NDArray) -> NDArray:
            return directions.T @ m @ directions

        def project_vec(v: NDArray) -> NDArray:
            return directions.T @ v
    s_d = None if level.curvature is None else project(level.curvature)
    c_d = None if level.coupling is None else project(level.coupling)
    # Newton where the curvature keeps the model at least half as convex as Gauss-Newton's; a
    # coupling alone (a level with linear residuals on a curved set) only needs the total convex
    terms: list[NDArray] = []
    system = gn
    if c_d is not None and level.coupling is not None:
        full = c_d if s_d is None else c_d + s_d
        if _positive_definite(keep * gn + full) or _positive_definite_shifted(gn + full, -damping):
            terms = [level.coupling] if level.curvature is None else [level.coupling, level.curvature]
            system = gn + full
    if not terms and s_d is not None and level.curvature is not None and _positive_definite(keep * gn + s_d):
        terms, system = [level.curvature], gn + s_d
    for t in terms:
        g = g + project_vec(t @ dq)
    used = None if not terms else (terms[0] if len(terms) == 1 else terms[0] + terms[1])
    return _shifted(system, damping), g, used


def min_norm_solve(a: NDArray, b: NDArray, rank_tol: float) -> tuple[NDArray, NDArray]:
    """Least-norm least-squares solution of ``a z = b`` and an orthonormal basis of null(a)."""
    u, s, vt = np.linalg.svd(a, full_matrices=True)
    top = float(s[0]) if s.size else 0.0
    rank = int(np.count_nonzero(s > rank_tol * top)) if top > 0 else 0
    z = vt[:rank].T @ ((u[:, :rank].T @ b) / s[:rank])
    return z, vt[rank:].T


def _shifted(m: NDArray, shift: float) -> NDArray:
    """``m + shift * I`` (a new array)."""
    out = np.array(m, dtype=float)
    out.flat[:: out.shape[0] + 1] += shift
    return out


# NumPy's Cholesky, not SciPy's LAPACK wrappers: scipy.linalg.lapack calls dpotrf for a few
# microseconds less per factorisation of these 20-40-variable systems (3 against 8 us), but
# importing scipy.linalg costs about 0.15 s of every command's start-up (more than its calls save on
# a trial of a thousand frames: about 0.1 ms per frame) and brings a second OpenBLAS for
# single_threaded() to limit.
def _positive_definite(m: NDArray) -> bool:
    """Whether the symmetric matrix ``m`` is positive definite (its Cholesky factorisation exists)."""
    if m.shape[0] == 0:
        return True
    try:
        np.linalg.cholesky(m)
    except np.linalg.LinAlgError:
        return False
    return True


def _positive_definite_shifted(m: NDArray, shift: float) -> bool:
    """Whether ``m + shift * I`` is positive definite (factorised in a copy, ``m`` unchanged)."""
    return _positive_definite(_shifted(m, shift))


def _spd_solve(m: NDArray, b: NDArray) -> NDArray:
    """``m^-1 b`` for a symmetric positive definite ``m`` (LU: NumPy has no Cholesky solve, and at
    these sizes the factorisation is not where the time goes)."""
    return np.linalg.solve(m, b)


def _principal(m: NDArray, mask: NDArray) -> NDArray:
    """The principal submatrix of ``m`` on ``mask`` (an index or boolean array)."""
    idx = np.flatnonzero(mask) if mask.dtype == bool else mask
    return m[idx[:, None], idx]  # a broadcast index: np.ix_ costs more than the copy here


def structural_null_space(level: LinearisedLevel, free: NDArray[np.bool_], rank_tol: float) -> bool:
    """Whether the null space of the level's Jacobian on the free variables is spanned by the
    variables it does not depend on (zero columns): the other columns linearly independent."""
    n = _principal(level.jtj, free)
    norms = np.diag(n)
    threshold = rank_tol**2 * float(norms.sum())
    observed = norms > threshold
    return not observed.any() or _positive_definite_shifted(_principal(n, observed), -threshold)


def _selected_level(
    level: LinearisedLevel, selected: NDArray[np.intp], dq: NDArray, lam: float, rank_tol: float, keep: float = 0.5
) -> tuple[NDArray, NDArray[np.bool_], NDArray | None] | None:
    """A level's step on a set of variables by Cholesky, when its null space is structural.

    The level's null space within the selected variables is spanned by the variables its
    residuals do not depend on (zero Jacobian columns) when the other columns are linearly
    independent; ``cholesky(J'J - threshold I)`` proves that (it succeeds iff the smallest
    eigenvalue exceeds the rank threshold). Then the step needs no eigendecomposition: about 15x
    cheaper for 47 variables. Returns (step on the selected variables, which ones the level
    observes), or None where the eigendecomposition is needed.
    """
    jtj = level.jtj
    everything = selected.size == dq.size
    norms = jtj.diagonal() if everything else jtj.diagonal()[selected]
    scale = float(norms.sum())
    if scale <= 0.0:
        return np.zeros(selected.size), np.zeros(selected.size, dtype=bool), None
    threshold = rank_tol**2 * scale  # trace >= largest eigenvalue: a slightly stricter test
    observed = norms > threshold
    if observed.all():
        idx = selected
        m = jtj if everything else _principal(jtj, idx)
    else:
        idx = selected[observed]
        m = _principal(jtj, idx)
    g = level.model_gradient(dq)[idx]
    if level.curvature is None and level.coupling is None and not np.any(m - np.diag(m.diagonal())):
        # a diagonal J'J (a coordinate or posture task: one residual per coordinate), positive
        # definite on the observed variables by their choice: the damped step is a division
        d = m.diagonal()
        step = np.zeros(selected.size)
        step[observed] = -g / (d + lam * float(d.max()))
        return step, observed, None
    if not _positive_definite_shifted(m, -threshold):
        return None
    system, g, used = _newton_system(m, g, dq, level, idx, lam * float(m.diagonal().max()), keep)
    step = np.zeros(selected.size)
    step[observed] = -_spd_solve(system, g)
    return step, observed, used


def _curvature_terms(level: LinearisedLevel) -> NDArray | None:
    """The level's second-order terms beyond ``J'J`` (its residual curvature plus the Lagrangian
    curvature of the constraints it moves on), or None where it has neither."""
    terms = [t for t in (level.curvature, level.coupling) if t is not None]
    if not terms:
        return None
    return terms[0] if len(terms) == 1 else terms[0] + terms[1]


def _top_bound(m: NDArray) -> float:
    """An upper bound of the largest eigenvalue of the symmetric positive definite ``m`` that is
    close to it (its Frobenius norm: within a factor sqrt(n)), for the damping of a step that is
    found without the eigenvalues (the eigendecomposition's steps are damped relative to it)."""
    return float(np.sqrt(np.sum(m * m)))


def _basis_split(
    gn: NDArray, basis: NDArray, rank_tol: float
) -> tuple[NDArray[np.bool_], NDArray, float, bool, NDArray] | None:
    """What :func:`_basis_level` decides from the level's projected ``J'J`` alone: (the columns
    it sees, ``gn`` on them, the rank threshold, whether ``gn`` is positive definite on them
    beyond it, those columns of ``basis``); None where the level sees none."""
    norms = gn.diagonal()
    scale = float(norms.sum())
    if scale <= 0.0:
        return None
    threshold = rank_tol**2 * scale
    observed = norms > threshold
    m = gn if observed.all() else _principal(gn, observed)
    return observed, m, threshold, _positive_definite_shifted(m, -threshold), basis[:, observed]


def _basis_level(
    level: LinearisedLevel, gn: NDArray, gp: NDArray, basis: NDArray, dq: NDArray, lam: float, rank_tol: float,
    keep: float = 0.5, split: tuple[NDArray[np.bool_], NDArray, float, bool, NDArray] | None = None,
) -> tuple[NDArray, NDArray[np.bool_], NDArray | None] | None:
    """:func:`_selected_level` on the columns of an orthonormal ``basis`` (the free directions
    left by active level-0 rows): where the level's projected ``J'J`` (``gn``) is positive
    definite on the columns it sees (a Cholesky factorisation proves it), its null space is
    spanned by the columns it does not see (a zero diagonal entry of a positive semi-definite
    matrix has a zero row and column), and its step needs no eigendecomposition. A level with
    curvature terms takes the Newton step where the split on its Newton model would (the
    admissibility test of :func:`_second_order_split`), else the step of the eigendecomposition's
    fallback (:func:`_newton_system` on its range, here every seen column).
    The damping is relative to :func:`_top_bound` (the trace, also a bound, damps a step that
    went beyond the model's reach so much more than the eigendecomposition's that the frames of
    the Gait2392 walk against a box took 8 iterations instead of 6). Returns (step on the seen
    columns, which columns it sees, the second-order terms used or None), or None."""
    split = _basis_split(gn, basis, rank_tol) if split is None else split
    if split is None:
        return np.zeros(0), np.zeros(gn.shape[0], dtype=bool), None
    observed, m, threshold, definite, seen = split
    if not definite:
        return None
    g = gp[observed]
    extra = _curvature_terms(level)
    if extra is not None:
        c = seen.T @ extra @ seen
        if _positive_definite_shifted(keep * m + c, threshold):
            newton = m + c
            return -_spd_solve(_shifted(newton, lam * _top_bound(newton)), g + seen.T @ (extra @ dq)), observed, extra
    # the eigendecomposition's fallback on a range that is every seen column
    system, g, used = _newton_system(m, g, dq, level, seen, lam * _top_bound(m), keep)
    return -_spd_solve(system, g), observed, used


def _second_order_split(
    level: LinearisedLevel, gn: NDArray, basis: NDArray, dq: NDArray, rank_tol: float, keep: float = 0.5
) -> tuple[NDArray, NDArray, NDArray] | None:
    """Eigendecomposition of a level's Newton model on an orthonormal ``basis``, where it is
    admissible: (eigenvalues, eigenvectors, the curvature terms' part of the model gradient), or
    None (no curvature, or one that makes the model less than half as convex as Gauss-Newton's
    in some direction: the split then stays that of ``J'J``).

    A level with a non-zero optimum curves along directions its Jacobian barely sees (a nearly
    straight knee: the feet's markers fix the leg's length to first order only); there the
    residual curvature decides what the level's objective does. Splitting range and null space
    on ``J'J`` alone would give such a direction to the levels below, whose steps along it would
    then raise this level at second order by more than its tolerance (steps rejected one after
    the other, linear convergence); on the Newton model it stays with the level, as the tolerance
    rule asks (a lower level moves the higher one's objective only within its tolerance).
    """
    extra = _curvature_terms(level)
    if extra is None or gn.shape[0] == 0:
        return None
    c = basis.T @ extra @ basis
    scale = max(float(np.max(np.diag(gn))), 1e-300)
    # positive semi-definite up to the rank threshold: a Cholesky factorisation, not eigenvalues
    if not _positive_definite_shifted(keep * gn + c, rank_tol**2 * scale):
        return None
    evals, evecs = np.linalg.eigh(gn + c)
    if float(evals[-1]) <= 0.0:
        return None
    return evals, evecs, basis.T @ (extra @ dq)


@dataclass(frozen=True)
class RowSpace:
    """Where the levels of a step move: the step so far (``dq0`` and the level-0 rows' least-norm
    step), the free variables as a selection, or the orthonormal basis of the free directions the
    rows leave (None: every selected variable is free)."""

    dq: NDArray[np.float64]
    selected: NDArray[np.intp]
    basis: NDArray[np.float64] | None
    #: per (level's ``J'J``, basis) met in a step on these rows, what depends on them alone (the
    #: projected ``J'J``, its split, the basis left to the levels below), for the step's re-solves
    #: on the same rows (with the constraints' curvature, with the levels' coupling): each
    #: level's projection and Cholesky test are made once per step instead of once per solve
    memo: dict = field(default_factory=dict, compare=False, repr=False)


def row_space(
    free: NDArray[np.bool_],
    dq0: NDArray[np.float64],
    rank_tol: float,
    eq_rows: NDArray[np.float64] | None = None,
    eq_rhs: NDArray[np.float64] | None = None,
) -> RowSpace:
    """The :class:`RowSpace` of a step (see :func:`hierarchical_step`): computed once where the
    same rows serve several steps (the constraints' curvature taken again on the same rows)."""
    dq = dq0.copy()
    selected = np.flatnonzero(free)
    basis: NDArray | None = None
    if eq_rows is not None and eq_rhs is not None and eq_rows.shape[0] and selected.size:
        # the rows' least-norm step and null space on the variables they involve; the free
        # variables they do not involve stay coordinate axes of the basis (a level that does not
        # see them then leaves them to the levels below without an eigendecomposition)
        involved = np.any(eq_rows[:, selected] != 0.0, axis=0)
        rows_on, rest = selected[involved], selected[~involved]
        z0, null = min_norm_solve(eq_rows[:, rows_on], eq_rhs - eq_rows @ dq, rank_tol)
        dq[rows_on] += z0
        basis = np.zeros((dq.size, null.shape[1] + rest.size))
        basis[rows_on, : null.shape[1]] = null
        basis[rest, null.shape[1]:] = np.eye(rest.size)
    return RowSpace(dq, selected, basis)


def _level_step(
    level: LinearisedLevel,
    dq: NDArray[np.float64],
    selected: NDArray[np.intp],
    basis: NDArray[np.float64] | None,
    lam: float,
    rank_tol: float,
    inplace: bool = False,
    keep: float = 0.5,
    memo: dict | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.intp], NDArray[np.float64] | None, NDArray | None] | None:
    """One level's part of :func:`hierarchical_step`: from the step so far ``dq`` and where the
    level may move (the variables ``selected`` or the orthonormal ``basis``), the step with the
    level's part added, where the levels below may move, and the second-order terms of the model
    the level's step minimised (None: Gauss-Newton's); None where nothing is left to move. The
    inputs are not changed, except ``dq`` where ``inplace`` (no copy: the common case, a step with
    no guarded variable, whose levels never take a part again)."""
    if basis is None:
        if selected.size == 0:
            return None
        fast = _selected_level(level, selected, dq, lam, rank_tol, keep)
        if fast is not None:
            step, observed, used = fast
            if not inplace:
                dq = dq.copy()
            dq[selected] += step
            return dq, selected[~observed], None, used
        basis = np.eye(dq.size)[:, selected]
    if basis.shape[1] == 0:
        return None
    gp = basis.T @ level.model_gradient(dq)
    jtj = level.jtj
    key = (id(jtj), id(basis))
    entry = memo.get(key) if memo is not None else None
    if entry is None or entry[0] is not jtj or entry[1] is not basis:
        gn = basis.T @ jtj @ basis
        # (the arrays themselves are kept in the entry: their ids cannot be reused meanwhile)
        entry = [jtj, basis, gn, _basis_split(gn, basis, rank_tol), None]
        if memo is not None:
            memo[key] = entry
    gn = entry[2]
    fast_basis = _basis_level(level, gn, gp, basis, dq, lam, rank_tol, keep, entry[3])
    if fast_basis is not None:
        z, observed, used = fast_basis
        if entry[4] is None:
            entry[4] = basis[:, ~observed]
        return dq + basis[:, observed] @ z, selected, entry[4], used
    newton = _second_order_split(level, gn, basis, dq, rank_tol, keep)
    if newton is not None:
        # range and null space of the level's Newton model: directions along which its
        # objective curves (at second order) belong to it, whatever its Jacobian's rank
        evals, evecs, g_extra = newton
        top = float(evals[-1])
        observed = evals > rank_tol**2 * top
        rng = evecs[:, observed]
        z = -(rng / (evals[observed] + lam * top)) @ (rng.T @ (gp + g_extra))
        return dq + basis @ z, selected, basis @ evecs[:, ~observed], _curvature_terms(level)
    evals, evecs = np.linalg.eigh(gn)
    top = float(evals[-1])
    if top <= 0.0:
        return dq, selected, basis, None  # the level does not depend on the free directions
    observed = evals > rank_tol**2 * top
    rng = evecs[:, observed]
    used = None
    if level.curvature is None and level.coupling is None:
        z = -(rng / (evals[observed] + lam * top)) @ (rng.T @ gp)
    else:
        system, g_r, used = _newton_system(np.diag(evals[observed]), rng.T @ gp, dq, level, basis @ rng, lam * top,
                                           keep)
        z = -rng @ _spd_solve(system, g_r)
    return dq + basis @ z, selected, basis @ evecs[:, ~observed], used


def _pin(
    dq: NDArray[np.float64],
    selected: NDArray[np.intp],
    basis: NDArray[np.float64] | None,
    idx: NDArray[np.intp],
    target: NDArray[np.float64],
    rank_tol: float,
) -> tuple[NDArray[np.float64], NDArray[np.intp], NDArray[np.float64] | None]:
    """The step so far moved so that the variables ``idx`` take the step ``target``, within
    where the level may move (the least-norm move there), and that space without them: they
    are held for this level and the levels below."""
    dq = dq.copy()
    if basis is None:
        movable = np.isin(idx, selected)
        dq[idx[movable]] = target[movable]
        return dq, selected[~np.isin(selected, idx)], None
    z0, null = min_norm_solve(basis[idx, :], target - dq[idx], rank_tol)
    return dq + basis @ z0, selected, basis @ null


def hierarchical_step(
    levels: list[LinearisedLevel],
    free: NDArray[np.bool_],
    dq0: NDArray[np.float64],
    lam: float,
    rank_tol: float,
    eq_rows: NDArray[np.float64] | None = None,
    eq_rhs: NDArray[np.float64] | None = None,
    rows: RowSpace | None = None,
    guard: tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.float64]] | None = None,
    models: list[NDArray | None] | None = None,
    newton_keep: float = 0.5,
) -> NDArray[np.float64]:
    """One hierarchical (Gauss-)Newton step.

    Args:
        levels: the levels, highest priority first.
        free: (n_q,) the variables the step may move; the other components of the step are
            those of ``dq0``.
        dq0: (n_q,) prescribed part of the step (e.g. moves of variables onto their bounds).
        lam: Levenberg-Marquardt damping relative to each level's largest curvature.
        rank_tol: relative singular-value threshold of the null spaces.
        eq_rows: (n_eq, n_q) active level-0 constraints, linearised: ``eq_rows @ dq = eq_rhs``.
        eq_rhs: (n_eq,).
        rows: the :func:`row_space` of (free, dq0, eq_rows, eq_rhs), where already computed.
        guard: free variables (indices) and the lowest and highest step each may take (a
            bound): where a level's step takes one beyond, the level's step is taken again with
            it held there, for that level and the levels below (a bound that only a lower level
            pushes against is held for the lower levels only, the higher ones keeping the move
            away from it that they asked for).
        models: where given, filled with each level's second-order terms beyond ``J'J`` that
            its step minimised (None: a Gauss-Newton step, or a level that did not move), for
            the multipliers of the levels' models at the step.
        newton_keep: a level with curvature terms takes its Newton step where its Newton model
            stays above this fraction of Gauss-Newton's (``keep * J'J + S`` positive definite):
            0.5, half as convex, by default; 1.0 asks only that the Newton model be positive
            definite.

    Returns:
        dq: (n_q,) the step [rad, m].
    """
    if rows is None:
        rows = row_space(free, dq0, rank_tol, eq_rows, eq_rhs)
    dq = rows.dq.copy()
    selected = rows.selected
    basis = rows.basis  # a general orthonormal basis once the free set is no selection
    held = np.zeros(0, dtype=np.intp) if guard is not None else None
    if models is not None:
        models[:] = [None] * len(levels)
    for k, level in enumerate(levels):
        if level.residual.size == 0:
            continue
        out = _level_step(level, dq, selected, basis, lam, rank_tol, inplace=guard is None, keep=newton_keep,
                          memo=rows.memo)
        if out is None:
            break
        if guard is not None and held is not None:
            idx, low, high = guard
            for _ in range(idx.size):
                beyond = ((out[0][idx] < low) | (out[0][idx] > high)) & ~np.isin(idx, held)
                if not beyond.any():
                    break
                pinned = idx[beyond]
                target = np.where(out[0][pinned] < low[beyond], low[beyond], high[beyond])
                dq, selected, basis = _pin(dq, selected, basis, pinned, target, rank_tol)
                held = np.concatenate([held, pinned])
                out = _level_step(level, dq, selected, basis, lam, rank_tol, keep=newton_keep)
                if out is None:
                    break
            if out is None:
                break
        dq, selected, basis, used = out
        if models is not None:
            models[k] = used
    return dq
