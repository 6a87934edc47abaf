"""The adaptive gains of the Adaptive(-Predictive) PBVS (Sec. V-A, Table II, Fig. 2).

Plain functions of floats: a float (or any numpy scalar) in gives a float out, computed with
Python arithmetic (the control-rate path: a numpy ufunc costs about a microsecond on a
scalar); an array in gives a float array out, element by element with the same formula
(``np.vectorize``; for plots and tests). Parameters default to ``paper_params().pbvs``; pass
a ``KlParams`` / ``KflParams`` / ``KoParams`` to evaluate another tuning. NaN in gives NaN
out.

The arguments are norms: ``t = ||C_t_C||`` (the translation error between {C} and {C*},
equal to ``||C_t_C*||``), ``v = ||C_v_C*,FF||`` with ``C_v_C*,FF = C_v_C*,KF + C_v_C_hat``,
and ``theta`` the angle of the axis-angle of ``C*_R_C``.
"""

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from dt2c_drake.params import KflParams, KlParams, KoParams, paper_params


def _elementwise(f: Callable[..., float], p: object, *args: ArrayLike) -> float | np.ndarray:
    """``f(*args, p)`` on floats; on arrays, element by element (broadcast) into a float
    array."""
    if all(np.ndim(a) == 0 for a in args):
        return f(*(float(a) for a in args), p)
    with np.errstate(invalid="ignore", over="ignore"):  # NaN compared, a_h / tiny t
        return np.vectorize(lambda *x: f(*x, p), otypes=[float])(*args)


def _k_l(t: float, p: KlParams) -> float:
    t = abs(t)
    quadratic = p.a_l * (t * t) + p.b_l * t + p.c_l
    hyperbolic = p.a_h / t + p.b_h if t != 0.0 else math.inf
    return min(quadratic, p.k_l_max, hyperbolic)  # NaN first: propagated


def k_l(t: ArrayLike, params: KlParams | None = None) -> float | np.ndarray:
    """Linear gain: quadratic, constant and hyperbolic pieces (Sec. V-A (I), Fig. 2).

    Our reading of the piecewise definition (paper_parameters.yaml, pbvs.readings.k_l):
        k_l(t) = min(a_l t^2 + b_l t + c_l, k_l_max, a_h / t + b_h),  t = ||C_t_C|| >= 0.
    The hyperbola is +inf at t = 0, so k_l(0) = c_l. Continuous (a min of continuous pieces).
    """
    p = params or paper_params().pbvs.k_l
    return _k_l(t, p) if type(t) is float else _elementwise(_k_l, p, t)


def _check_trapezoid(x_min: float, x_low: float, x_high: float, x_max: float) -> None:
    if not x_min < x_low <= x_high < x_max:
        raise ValueError(
            "trapezoid needs x_min < x_low <= x_high < x_max, got "
            f"{x_min}, {x_low}, {x_high}, {x_max}"
        )


def _trapezoid(x: float, shape: tuple[float, float, float, float]) -> float:
    x_min, x_low, x_high, x_max = shape
    rising = (x - x_min) / (x_low - x_min)
    falling = (x_max - x) / (x_max - x_high)
    return min(max(min(rising, falling), 0.0), 1.0)  # NaN first: propagated


def trapezoid(x: ArrayLike, x_min: float, x_low: float, x_high: float, x_max: float
              ) -> float | np.ndarray:
    """Flat-top trapezoid of height 1 (the shape of Gamma_1 and Gamma_2, Fig. 2).

        0                              x <= x_min
        (x - x_min) / (x_low - x_min)  x_min < x < x_low
        1                              x_low <= x <= x_high
        (x_max - x) / (x_max - x_high) x_high < x < x_max
        0                              x >= x_max
    Requires x_min < x_low <= x_high < x_max.
    """
    _check_trapezoid(x_min, x_low, x_high, x_max)
    return _elementwise(_trapezoid, (x_min, x_low, x_high, x_max), x)


def gamma_1(t: ArrayLike, params: KflParams | None = None) -> float | np.ndarray:
    """Gamma_1(||C_t_C||): trapezoid on (t_min, t_low, t_high, t_max) (Sec. V-A (II))."""
    p = params or paper_params().pbvs.k_fl
    return trapezoid(t, p.t_min, p.t_low, p.t_high, p.t_max)


def gamma_2(v: ArrayLike, params: KflParams | None = None) -> float | np.ndarray:
    """Gamma_2(||C_v_C*,FF||): trapezoid on (v_min, v_low, v_high, v_max) (Sec. V-A (II))."""
    p = params or paper_params().pbvs.k_fl
    return trapezoid(v, p.v_min, p.v_low, p.v_high, p.v_max)


def _k_fl(t: float, v: float, p: KflParams) -> float:
    product = (_trapezoid(t, (p.t_min, p.t_low, p.t_high, p.t_max))
               * _trapezoid(v, (p.v_min, p.v_low, p.v_high, p.v_max)))
    return min(product, p.k_fl_max)


def k_fl(t: ArrayLike, v: ArrayLike, params: KflParams | None = None) -> float | np.ndarray:
    """Feedforward gain k_fl = min(Gamma_1(t) Gamma_2(v), k_fl_max) (Sec. V-A (II)).

    Zero (feedforward off) when t or v lies outside its open interval (min, max).
    """
    p = params or paper_params().pbvs.k_fl
    _check_trapezoid(p.t_min, p.t_low, p.t_high, p.t_max)
    _check_trapezoid(p.v_min, p.v_low, p.v_high, p.v_max)
    if type(t) is float and type(v) is float:
        return _k_fl(t, v, p)
    return _elementwise(_k_fl, p, t, v)


def _k_o(theta: float, p: KoParams) -> float:
    return min(p.a_o * (theta * theta) + p.b_o * abs(theta) + p.c_o, p.k_o_max)


def k_o(theta: ArrayLike, params: KoParams | None = None) -> float | np.ndarray:
    """Angular gain k_o = min(a_o theta^2 + b_o |theta| + c_o, k_o_max) (Sec. V-A (III))."""
    p = params or paper_params().pbvs.k_o
    return _k_o(theta, p) if type(theta) is float else _elementwise(_k_o, p, theta)
