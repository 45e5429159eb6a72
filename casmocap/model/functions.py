"""Coupling functions: scalar functions of one coordinate, written once as CasADi expressions.

They drive the spatial-transform axes of custom joints (e.g. the knee translation of Gait2392 is a
spline of the knee angle) and the dependent coordinates of coupler constraints. Each function
builds its expression with CasADi operations, so the same formula serves symbolic graphs and
numeric evaluation (``f(0.3)`` returns a float).

Piecewise functions are evaluated by an ``if_else`` chain over their break points; beyond the first
and last break points they extrapolate as their ``extrapolation`` says.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any, Literal

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

Extrapolation = Literal["polynomial", "linear", "constant"]


class CouplingFunction:
    """Base class: subclasses implement :meth:`expression`."""

    def expression(self, x: Any) -> Any:
        """CasADi expression of the function at ``x`` (SX, MX or DM scalar)."""
        raise NotImplementedError

    @cached_property
    def _function(self) -> ca.Function:
        x = ca.SX.sym("x")
        return ca.Function("f", [x], [self.expression(x)])

    @cached_property
    def _derivative(self) -> ca.Function:
        x = ca.SX.sym("x")
        return ca.Function("df", [x], [ca.jacobian(self.expression(x), x)])

    def __call__(self, x: float) -> float:
        return float(self._function(x))

    def derivative(self, x: float) -> float:
        """First derivative at ``x``."""
        return float(self._derivative(x))

    def evaluate(self, x: ArrayLike) -> NDArray[np.float64]:
        """Vectorised numeric evaluation at an array of points."""
        xs = np.asarray(x, dtype=float)
        out = self._function.map(xs.size)(xs.reshape(1, -1))
        return np.asarray(out).reshape(xs.shape)


@dataclass(frozen=True, eq=False)
class Constant(CouplingFunction):
    """f(x) = value."""

    value: float

    def expression(self, x: Any) -> Any:
        return 0.0 * x + self.value


@dataclass(frozen=True, eq=False)
class Linear(CouplingFunction):
    """f(x) = slope * x + intercept."""

    slope: float = 1.0
    intercept: float = 0.0

    def expression(self, x: Any) -> Any:
        return self.slope * x + self.intercept


@dataclass(frozen=True, eq=False)
class Polynomial(CouplingFunction):
    """f(x) = c[0] x^n + c[1] x^(n-1) + ... + c[n] (coefficients in decreasing power)."""

    coefficients: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.coefficients) == 0:
            raise ValueError("Polynomial needs at least one coefficient")

    def expression(self, x: Any) -> Any:
        result: Any = 0.0 * x + self.coefficients[0]
        for c in self.coefficients[1:]:  # Horner's scheme
            result = result * x + c
        return result


@dataclass(frozen=True, eq=False)
class Scaled(CouplingFunction):
    """f(x) = scale * inner(x) (OpenSim's MultiplierFunction)."""

    inner: CouplingFunction
    scale: float

    def expression(self, x: Any) -> Any:
        return self.scale * self.inner.expression(x)


@dataclass(frozen=True, eq=False)
class PiecewisePolynomial(CouplingFunction):
    """Piecewise polynomial on break points ``x[0] < ... < x[n]``.

    On ``[x[i], x[i+1]]`` the value is ``sum_k coefficients[i, k] * (t - x[i])**k`` (increasing power).

    Attributes:
        breaks: (n + 1,) break points.
        coefficients: (n, degree + 1) coefficients, increasing power, one row per interval.
        extrapolation: beyond the ends, continue the end polynomial, its tangent line, or its value.
    """

    breaks: NDArray[np.float64]
    coefficients: NDArray[np.float64]
    extrapolation: Extrapolation = "polynomial"

    def __post_init__(self) -> None:
        b = np.asarray(self.breaks, dtype=float)
        c = np.atleast_2d(np.asarray(self.coefficients, dtype=float))
        if b.ndim != 1 or len(b) < 2 or np.any(np.diff(b) <= 0):
            raise ValueError("break points must be strictly increasing, at least 2")
        if c.shape[0] != len(b) - 1:
            raise ValueError(f"{len(b) - 1} intervals need as many coefficient rows, got {c.shape[0]}")
        object.__setattr__(self, "breaks", b)
        object.__setattr__(self, "coefficients", c)

    def _piece(self, i: int, x: Any) -> Any:
        dx = x - self.breaks[i]
        result: Any = 0.0 * x + self.coefficients[i, -1]
        for c in self.coefficients[i, -2::-1]:
            result = result * dx + c
        return result

    def _end_value_slope(self, i: int, at: float) -> tuple[float, float]:
        dx = at - self.breaks[i]
        c = self.coefficients[i]
        value = float(sum(ck * dx**k for k, ck in enumerate(c)))
        slope = float(sum(k * ck * dx ** (k - 1) for k, ck in enumerate(c) if k > 0))
        return value, slope

    def expression(self, x: Any) -> Any:
        n = len(self.breaks) - 1
        lo, hi = self.breaks[0], self.breaks[-1]
        result = self._piece(n - 1, x)
        if self.extrapolation != "polynomial":
            v, s = self._end_value_slope(n - 1, hi)
            right = v + (s if self.extrapolation == "linear" else 0.0) * (x - hi)
            result = ca.if_else(x > hi, right, result)
        for i in range(n - 2, -1, -1):
            result = ca.if_else(x < self.breaks[i + 1], self._piece(i, x), result)
        if self.extrapolation != "polynomial":
            v, s = self._end_value_slope(0, lo)
            left = v + (s if self.extrapolation == "linear" else 0.0) * (x - lo)
            result = ca.if_else(x < lo, left, result)
        return result


def piecewise_linear(x: ArrayLike, y: ArrayLike) -> PiecewisePolynomial:
    """Linear interpolation through (x, y), extrapolated along the end segments."""
    xs, ys = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    slopes = np.diff(ys) / np.diff(xs)
    return PiecewisePolynomial(xs, np.column_stack([ys[:-1], slopes]), "polynomial")


def natural_cubic_spline(
    x: ArrayLike, y: ArrayLike, extrapolation: Extrapolation = "linear"
) -> PiecewisePolynomial:
    """Natural cubic spline (zero second derivative at both ends) through (x, y)."""
    from scipy.interpolate import CubicSpline

    xs, ys = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if len(xs) == 2:
        return piecewise_linear(xs, ys)
    spline = CubicSpline(xs, ys, bc_type="natural")
    return PiecewisePolynomial(xs, spline.c[::-1].T.copy(), extrapolation)
