"""The adaptive PBVS gains (Sec. V-A, Table II): each piece identified by a polynomial fit
(numpy) as the Table II polynomial, breakpoints (numpy's roots), known values and invariants."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dt2c_drake.cli import main as dt2c
from dt2c_drake.control import gains
from dt2c_drake.params import paper_params

P = paper_params().pbvs
KL, KFL, KO = P.k_l, P.k_fl, P.k_o

distances = st.floats(min_value=0.0, max_value=50.0, allow_nan=False)
speeds = st.floats(min_value=0.0, max_value=10.0, allow_nan=False)
angles = st.floats(min_value=-np.pi, max_value=np.pi, allow_nan=False)


def _positive_root(coefficients: list[float]) -> float:
    """The one positive real root of the polynomial (numpy's roots)."""
    roots = np.roots(coefficients)
    [root] = roots[(np.abs(roots.imag) < 1e-12) & (roots.real > 0.0)].real
    return float(root)


def _breakpoints_k_l() -> list[float]:
    """Where the active piece of k_l changes: quadratic = k_l_max (a_l t^2 + b_l t + c_l -
    k_l_max = 0) and hyperbola = k_l_max ((b_h - k_l_max) t + a_h = 0)."""
    return [_positive_root([KL.a_l, KL.b_l, KL.c_l - KL.k_l_max]),
            _positive_root([KL.b_h - KL.k_l_max, KL.a_h])]


def _fit(x: np.ndarray, y: np.ndarray, degree: int) -> np.ndarray:
    """The coefficients (highest power first) of the polynomial through the samples, which
    must fit it exactly (residual at rounding level)."""
    coefficients, residuals, *_ = np.polyfit(x, y, degree, full=True)
    assert residuals.size == 0 or residuals[0] < 1e-20, residuals
    return coefficients


def _assert_continuous(f, x0: float, h: float = 1e-7, tol: float = 1e-5) -> None:
    left, mid, right = f(x0 - h), f(x0), f(x0 + h)
    assert abs(left - mid) < tol and abs(right - mid) < tol, (x0, left, mid, right)


def test_k_l_closed_form_on_each_piece() -> None:
    """Near: the quadratic (a_l, b_l, c_l); between: k_l_max; far: the hyperbola a_h / t + b_h,
    i.e. t k_l(t) the line b_h t + a_h."""
    t_quad, t_hyp = _breakpoints_k_l()
    t = np.linspace(0.0, t_quad, 13)
    np.testing.assert_allclose(_fit(t, gains.k_l(t), 2), [KL.a_l, KL.b_l, KL.c_l], atol=1e-9)
    for t in np.linspace(t_quad, t_hyp, 7):
        assert gains.k_l(t) == pytest.approx(KL.k_l_max)
    t = np.linspace(t_hyp, 20.0, 13)
    np.testing.assert_allclose(_fit(t, t * gains.k_l(t), 1), [KL.b_h, KL.a_h], atol=1e-9)
    assert gains.k_l(0.0) == pytest.approx(KL.c_l)
    # The reading in paper_parameters.yaml: flat from ~0.22 m to ~3.58 m.
    assert t_quad == pytest.approx(0.22, abs=0.01) and t_hyp == pytest.approx(3.58, abs=0.01)


def test_k_l_continuous_at_breakpoints() -> None:
    for t0 in _breakpoints_k_l():
        _assert_continuous(gains.k_l, t0)
    _assert_continuous(gains.k_l, 1e-6)  # k_l(0+) = c_l despite the hyperbola


def test_trapezoid_closed_form() -> None:
    x_min, x_low, x_high, x_max = 1.0, 2.0, 4.0, 8.0
    xs = np.array([0.0, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 9.0])
    expected = [0.0, 0.0, 0.5, 1.0, 1.0, 1.0, 0.5, 0.0, 0.0]
    np.testing.assert_allclose(gains.trapezoid(xs, x_min, x_low, x_high, x_max), expected)


def test_trapezoid_rejects_unordered_breakpoints() -> None:
    with pytest.raises(ValueError, match="x_min < x_low"):
        gains.trapezoid(0.5, 1.0, 0.5, 2.0, 3.0)


def test_gammas_and_k_fl_continuous_at_breakpoints() -> None:
    for t0 in (KFL.t_min, KFL.t_low, KFL.t_high, KFL.t_max):
        _assert_continuous(gains.gamma_1, t0)
        _assert_continuous(lambda t: gains.k_fl(t, 0.5), t0)
    for v0 in (KFL.v_min, KFL.v_low, KFL.v_high, KFL.v_max):
        _assert_continuous(gains.gamma_2, v0)
        _assert_continuous(lambda v: gains.k_fl(0.5, v), v0)


def test_gamma_values_at_breakpoints() -> None:
    np.testing.assert_allclose(
        gains.gamma_1([KFL.t_min, KFL.t_low, KFL.t_high, KFL.t_max]), [0, 1, 1, 0], atol=1e-12
    )
    np.testing.assert_allclose(
        gains.gamma_2([KFL.v_min, KFL.v_low, KFL.v_high, KFL.v_max]), [0, 1, 1, 0], atol=1e-12
    )


def test_k_o_closed_form_and_continuity() -> None:
    """Below saturation the quadratic (a_o, b_o, c_o) in |theta|: even in theta."""
    theta_sat = _positive_root([KO.a_o, KO.b_o, KO.c_o - KO.k_o_max])
    theta = np.linspace(0.0, theta_sat, 13)
    np.testing.assert_allclose(_fit(theta, gains.k_o(theta), 2), [KO.a_o, KO.b_o, KO.c_o],
                               atol=1e-9)
    np.testing.assert_array_equal(gains.k_o(-theta), gains.k_o(theta))
    assert gains.k_o(np.pi) == pytest.approx(KO.k_o_max)
    assert gains.k_o(theta_sat + 0.1) == pytest.approx(KO.k_o_max)
    _assert_continuous(gains.k_o, theta_sat)
    _assert_continuous(gains.k_o, 0.0)


def test_vectorised_matches_scalar() -> None:
    ts = np.linspace(0.0, 6.0, 31)
    vs = np.linspace(0.0, 1.5, 31)
    np.testing.assert_allclose(gains.k_l(ts), [gains.k_l(t) for t in ts])
    np.testing.assert_allclose(
        gains.k_fl(ts, vs), [gains.k_fl(t, v) for t, v in zip(ts, vs, strict=True)]
    )


@given(distances)
def test_k_l_positive_and_bounded(t: float) -> None:
    k = gains.k_l(t)
    assert 0.0 < k <= KL.k_l_max
    assert k >= min(KL.c_l, KL.b_h)


@given(angles)
def test_k_o_positive_and_bounded(theta: float) -> None:
    assert KO.c_o <= gains.k_o(theta) <= KO.k_o_max


@given(distances, speeds)
def test_k_fl_bounded_and_on_exactly_inside_both_trapezoids(t: float, v: float) -> None:
    k = gains.k_fl(t, v)
    assert 0.0 <= k <= KFL.k_fl_max
    inside = KFL.t_min < t < KFL.t_max and KFL.v_min < v < KFL.v_max
    assert (k > 0.0) == inside, (t, v, k)


def test_k_fl_off_outside_and_saturated_on_plateau() -> None:
    assert gains.k_fl(0.5 * KFL.t_min, 0.5) == 0.0  # target reached: feedback suffices
    assert gains.k_fl(2.0 * KFL.t_max, 0.5) == 0.0  # far: estimate unreliable
    assert gains.k_fl(0.5, 0.5 * KFL.v_min) == 0.0  # slow target
    assert gains.k_fl(0.5, 2.0 * KFL.v_max) == 0.0  # implausibly fast estimate
    assert gains.k_fl(0.5, 0.5) == pytest.approx(KFL.k_fl_max)  # Gamma_1 Gamma_2 = 1 > max


def test_plot_gains_command_writes_a_png(tmp_path) -> None:
    out = tmp_path / "fig2" / "gains.png"
    assert dt2c(["plot", "gains", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@given(distances, speeds, angles)
def test_scalars_give_floats_equal_to_the_array_path(t: float, v: float, theta: float) -> None:
    """One formula for both: a float in gives a float out, bit for bit the array's entry."""
    for value, array in ((gains.k_l(t), gains.k_l(np.array([t]))),
                         (gains.k_fl(t, v), gains.k_fl(np.array([t]), np.array([v]))),
                         (gains.k_o(theta), gains.k_o(np.array([theta]))),
                         (gains.gamma_1(t), gains.gamma_1(np.array([t])))):
        assert type(value) is float and array.dtype == float and value == array[0]


def test_nan_in_gives_nan_out() -> None:
    assert np.isnan(gains.k_l(np.nan)) and np.isnan(gains.k_o(np.nan))
    assert np.isnan(gains.k_fl(np.nan, 0.5)) and np.isnan(gains.k_fl(0.5, np.nan))
    assert np.isnan(gains.k_l(np.array([0.5, np.nan]))[1])
