"""The adaptive gains of the Adaptive(-Predictive) PBVS (Sec. V-A, Table II, Fig. 2).

Plain functions, vectorised over numpy arrays (a scalar in gives a numpy scalar out).
Parameters default to ``paper_params().pbvs``; pass a ``KlParams`` / ``KflParams`` /
``KoParams`` to evaluate another tuning.

The arguments are norms: ``t = ||C_t_C||`` (the translation error between {C} and {C*},
equal to ``||C_t_C*||``), ``v = ||C_v_C*,FF||`` with ``C_v_C*,FF = C_v_C*,KF + C_v_C_hat``,
and ``theta`` the angle of the axis-angle of ``C*_R_C``.
"""

import numpy as np
from numpy.typing import ArrayLike

from dt2c_drake.params import KflParams, KlParams, KoParams, paper_params


def k_l(t: ArrayLike, params: KlParams | None = None) -> np.ndarray:
    """Linear gain: quadratic, constant and hyperbolic pieces (Sec. V-A (I), Fig. 2).

    Our reading of the piecewise definition (paper_parameters.yaml, pbvs.readings.k_l):
        k_l(t) = min(a_l t^2 + b_l t + c_l, k_l_max, a_h / t + b_h),  t = ||C_t_C|| >= 0.
    The hyperbola is +inf at t = 0, so k_l(0) = c_l. Continuous (a min of continuous pieces).
    """
    p = params or paper_params().pbvs.k_l
    t = np.abs(np.asarray(t, dtype=float))
    quadratic = p.a_l * t**2 + p.b_l * t + p.c_l
    with np.errstate(divide="ignore", over="ignore"):
        hyperbolic = p.a_h / t + p.b_h  # +inf at t = 0
    return np.minimum(np.minimum(quadratic, p.k_l_max), hyperbolic)


def trapezoid(x: ArrayLike, x_min: float, x_low: float, x_high: float, x_max: float) -> np.ndarray:
    """Flat-top trapezoid of height 1 (the shape of Gamma_1 and Gamma_2, Fig. 2).

        0                              x <= x_min
        (x - x_min) / (x_low - x_min)  x_min < x < x_low
        1                              x_low <= x <= x_high
        (x_max - x) / (x_max - x_high) x_high < x < x_max
        0                              x >= x_max
    Requires x_min < x_low <= x_high < x_max.
    """
    if not x_min < x_low <= x_high < x_max:
        raise ValueError(
            "trapezoid needs x_min < x_low <= x_high < x_max, got "
            f"{x_min}, {x_low}, {x_high}, {x_max}"
        )
    x = np.asarray(x, dtype=float)
    rising = (x - x_min) / (x_low - x_min)
    falling = (x_max - x) / (x_max - x_high)
    return np.clip(np.minimum(rising, falling), 0.0, 1.0)


def gamma_1(t: ArrayLike, params: KflParams | None = None) -> np.ndarray:
    """Gamma_1(||C_t_C||): trapezoid on (t_min, t_low, t_high, t_max) (Sec. V-A (II))."""
    p = params or paper_params().pbvs.k_fl
    return trapezoid(t, p.t_min, p.t_low, p.t_high, p.t_max)


def gamma_2(v: ArrayLike, params: KflParams | None = None) -> np.ndarray:
    """Gamma_2(||C_v_C*,FF||): trapezoid on (v_min, v_low, v_high, v_max) (Sec. V-A (II))."""
    p = params or paper_params().pbvs.k_fl
    return trapezoid(v, p.v_min, p.v_low, p.v_high, p.v_max)


def k_fl(t: ArrayLike, v: ArrayLike, params: KflParams | None = None) -> np.ndarray:
    """Feedforward gain k_fl = min(Gamma_1(t) Gamma_2(v), k_fl_max) (Sec. V-A (II)).

    Zero (feedforward off) when t or v lies outside its open interval (min, max).
    """
    p = params or paper_params().pbvs.k_fl
    return np.minimum(gamma_1(t, p) * gamma_2(v, p), p.k_fl_max)


def k_o(theta: ArrayLike, params: KoParams | None = None) -> np.ndarray:
    """Angular gain k_o = min(a_o theta^2 + b_o |theta| + c_o, k_o_max) (Sec. V-A (III))."""
    p = params or paper_params().pbvs.k_o
    theta = np.asarray(theta, dtype=float)
    return np.minimum(p.a_o * theta**2 + p.b_o * np.abs(theta) + p.c_o, p.k_o_max)
