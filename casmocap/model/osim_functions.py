"""OpenSim's scalar functions read from XML as casmocap coupling functions, evaluated as OpenSim does.

OpenSim drives the axes of a CustomJoint's SpatialTransform and the dependent coordinate of a
CoordinateCouplerConstraint with ``OpenSim::Function`` objects. Each supported type becomes a
:class:`~casmocap.model.functions.CouplingFunction` with the same values:

============================  ==========================================================================
OpenSim                       casmocap
============================  ==========================================================================
Constant                      :class:`Constant`
LinearFunction                :class:`Linear` (``coefficients`` = slope, intercept)
PolynomialFunction            :class:`Polynomial` (coefficients from the highest power down)
MultiplierFunction            :class:`Scaled` (``scale`` times the inner function)
PiecewiseLinearFunction       :func:`piecewise_linear` (end segments extended)
SimmSpline                    :func:`simm_spline`
NaturalCubicSpline            :func:`simm_spline`: OpenSim 4 registers this name (and the older
                              ``natCubicSpline``) as an alias of SimmSpline, not as a natural spline
                              (opensim-core, ``RegisterTypes_osimCommon.cpp``)
============================  ==========================================================================

SimmSpline is the cubic spline of Forsythe, Malcolm and Moler (*Computer Methods for Mathematical
Computations*, 1977, routine SPLINE), as implemented in opensim-core's ``SimmSpline.cpp``: at each
end, the spline's third derivative equals that of the cubic through the four nearest points (so a
cubic is reproduced exactly); with three points the second derivative is constant; with two points
the function is the line through them. Outside its points it continues along the tangent at the
nearest end. Other types (GCVSpline, StepFunction, Sine, ExpressionBasedFunction, multivariate
functions, ...) raise :class:`~casmocap.errors.UnsupportedElementError`.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from casmocap.model.functions import (
    Constant,
    CouplingFunction,
    Linear,
    PiecewisePolynomial,
    Polynomial,
    Scaled,
    piecewise_linear,
)
from casmocap.model.osim_xml import XmlDocument, floats, number

#: Tags of the OpenSim function types this module reads.
SUPPORTED_FUNCTIONS = (
    "Constant",
    "LinearFunction",
    "PolynomialFunction",
    "MultiplierFunction",
    "PiecewiseLinearFunction",
    "SimmSpline",
    "NaturalCubicSpline",
    "natCubicSpline",
)
_SPLINE_TAGS = frozenset({"SimmSpline", "NaturalCubicSpline", "natCubicSpline"})

#: OpenSim function types known to exist but not representable here.
UNSUPPORTED_FUNCTIONS = (
    "GCVSpline",
    "StepFunction",
    "Sine",
    "PiecewiseConstantFunction",
    "ExpressionBasedFunction",
    "MultivariatePolynomialFunction",
    "LinearFunctionND",
    "FunctionAdapter",
)


def simm_spline(x: ArrayLike, y: ArrayLike) -> PiecewisePolynomial:
    """OpenSim's SimmSpline through the points (x, y), with its linear extrapolation.

    Args:
        x: (n,) strictly increasing abscissae, n >= 2.
        y: (n,) ordinates.

    Returns:
        A piecewise cubic on the n - 1 intervals, continued linearly beyond ``x[0]`` and ``x[-1]``.

    Raises:
        ValueError: fewer than 2 points, mismatched lengths or x not strictly increasing.
    """
    xs = np.asarray(x, dtype=float).reshape(-1)
    ys = np.asarray(y, dtype=float).reshape(-1)
    if xs.size != ys.size:
        raise ValueError(f"a spline needs as many x as y values, got {xs.size} and {ys.size}")
    if xs.size < 2:
        raise ValueError(f"a spline needs at least 2 points, got {xs.size}")
    h = np.diff(xs)
    if np.any(h <= 0):
        raise ValueError("spline x values must be strictly increasing")
    if xs.size == 2:
        return piecewise_linear(xs, ys)
    sigma = _fmm_second_derivatives_over_6(xs, ys, h)
    slope = np.diff(ys) / h
    b = slope - h * (sigma[1:] + 2.0 * sigma[:-1])
    c = 3.0 * sigma[:-1]
    d = np.diff(sigma) / h
    return PiecewisePolynomial(xs, np.column_stack([ys[:-1], b, c, d]), "linear")


def _fmm_second_derivatives_over_6(xs: np.ndarray, ys: np.ndarray, h: np.ndarray) -> np.ndarray:
    """sigma_i = s''(x_i) / 6 of the Forsythe-Malcolm-Moler spline (n >= 3 points)."""
    n = xs.size
    slope = np.diff(ys) / h
    matrix = np.zeros((n, n))
    rhs = np.zeros(n)
    for i in range(1, n - 1):  # continuity of the first derivative at interior points
        matrix[i, i - 1 : i + 2] = (h[i - 1], 2.0 * (h[i - 1] + h[i]), h[i])
        rhs[i] = slope[i] - slope[i - 1]
    # end rows: sigma_1 - sigma_0 = h_0 * f[x0..x3] (third derivatives matched), or 0 for n = 3
    matrix[0, :2] = (-h[0], h[0])
    matrix[-1, -2:] = (h[-1], -h[-1])
    if n > 3:
        rhs[0] = h[0] ** 2 * _third_divided_difference(xs[:4], ys[:4])
        rhs[-1] = -(h[-1] ** 2) * _third_divided_difference(xs[-4:], ys[-4:])
    return np.linalg.solve(matrix, rhs)


def _third_divided_difference(x: np.ndarray, y: np.ndarray) -> float:
    """f[x0, x1, x2, x3] by Newton's recursion."""
    table = np.array(y, dtype=float)
    for order in range(1, 4):
        table = (table[1:] - table[:-1]) / (x[order:] - x[:-order])
    return float(table[0])


@dataclass(frozen=True, eq=False)
class Composed(CouplingFunction):
    """f(x) = outer(inner(x)): a coupler whose independent coordinate is itself coupled."""

    outer: CouplingFunction
    inner: CouplingFunction

    def expression(self, x: Any) -> Any:
        return self.outer.expression(self.inner.expression(x))


def find_function(
    doc: XmlDocument, parent: ET.Element, wrapper: str = "function"
) -> ET.Element | None:
    """The element holding the function of ``parent``, in either document layout.

    Version 3 documents wrap it in a property (``<function><LinearFunction>...``); version 4
    documents name it after the property (``<LinearFunction name="function">``).
    """
    holder = parent.find(wrapper)
    if holder is not None:
        inner = [c for c in holder if isinstance(c.tag, str)]
        if len(inner) > 1:
            raise doc.model_error(holder, f"<{wrapper}> holds {len(inner)} functions; give one")
        return inner[0] if inner else None
    known = (*SUPPORTED_FUNCTIONS, *UNSUPPORTED_FUNCTIONS)
    for child in parent:
        if child.tag in known or (child.get("name") == wrapper and child.tag[:1].isupper()):
            return child
    return None


def function_from_xml(doc: XmlDocument, element: ET.Element) -> CouplingFunction:
    """The coupling function described by an OpenSim function element.

    Raises:
        UnsupportedElementError: a function type casmocap does not represent.
        ModelError: invalid parameters (e.g. spline x not increasing, empty polynomial).
        FileFormatError: malformed numbers.
    """
    tag = element.tag
    if tag == "Constant":
        return Constant(number(doc, element, "value", default=0.0))
    if tag == "LinearFunction":
        slope, intercept = floats(doc, element, "coefficients", count=2, default=(1.0, 0.0))
        return Linear(float(slope), float(intercept))
    if tag == "PolynomialFunction":
        coefficients = floats(doc, element, "coefficients", default=(1.0,))
        if coefficients.size == 0:
            raise doc.model_error(element, "a polynomial needs at least one coefficient")
        return Polynomial(tuple(float(c) for c in coefficients))
    if tag == "MultiplierFunction":
        inner = find_function(doc, element)
        if inner is None:
            raise doc.model_error(element, "a MultiplierFunction needs an inner <function>")
        return Scaled(function_from_xml(doc, inner), number(doc, element, "scale", default=1.0))
    if tag == "PiecewiseLinearFunction" or tag in _SPLINE_TAGS:
        x, y = floats(doc, element, "x"), floats(doc, element, "y")
        try:
            if tag == "PiecewiseLinearFunction":
                if x.size < 2 or x.size != y.size or np.any(np.diff(x) <= 0):
                    raise ValueError(
                        "needs at least 2 points, as many x as y, x strictly increasing"
                    )
                return piecewise_linear(x, y)
            return simm_spline(x, y)
        except ValueError as exc:
            raise doc.model_error(element, f"{exc}; fix its <x>/<y> points") from None
    raise doc.model_error(
        element,
        f"OpenSim function type '{tag}' is not supported (supported: "
        f"{', '.join(SUPPORTED_FUNCTIONS)}); replace it, e.g. by a SimmSpline through its values",
        unsupported=True,
    )
