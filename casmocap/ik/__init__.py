"""IK methods behind one :class:`casmocap.ik.base.Solver` protocol.

The core: :mod:`casmocap.ik.lexicographic` (one IPOPT NLP per priority level, the reference
formulation) and :mod:`casmocap.ik.gauss_newton` (the hierarchical Newton fast path, with
:mod:`casmocap.ik._hierarchical_step`). The baselines it is compared with live in
:mod:`casmocap.ik.baselines`.
"""
