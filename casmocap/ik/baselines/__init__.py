"""Baseline IK methods, compared with the lexicographic solvers on the same model and data.

:mod:`~casmocap.ik.baselines.analytic` (2-link closed form, 7-DOF limb with the swivel angle),
:mod:`~casmocap.ik.baselines.fabrik` (chains and multi-end-effector trees),
:mod:`~casmocap.ik.baselines.ccd`, and :mod:`~casmocap.ik.baselines.jacobian` (pseudo-inverse /
damped least squares with null-space priorities); the modules with a leading underscore are their
shared geometry.
"""
