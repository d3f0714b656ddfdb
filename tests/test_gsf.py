"""rtexo.gsf: actuator saturation (3) and the generalized saturation functions (42)-(44),
against hand-computed values and the properties of Definition 1."""
from __future__ import annotations

import math

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.integrate import quad

from rtexo.gsf import actuator, sat, sigma_h, sigma_s, sigma_s_prime

# ------------------------------------------------------------------------------------------------
# hand-computed values


@pytest.mark.parametrize("x, expected", [(0.0, 0.0), (0.5, 0.5), (-0.25, -0.25), (1.0, 1.0), (2.0, 1.0),
                                         (-3.0, -1.0), (1e300, 1.0), (-math.inf, -1.0)])
def test_sat_values(x, expected):
    assert sat(x) == expected


@pytest.mark.parametrize("u, T, expected", [(250.0, 200.0, 200.0), (-16.0, 15.0, -15.0), (14.9, 15.0, 14.9),
                                            (-199.0, 200.0, -199.0), (15.0, 15.0, 15.0)])
def test_actuator_values(u, T, expected):
    assert actuator(u, T) == expected


@given(u=st.floats(-1e6, 1e6), T=st.floats(1e-3, 1e4))
def test_actuator_is_T_sat_u_over_T_and_never_exceeds_T(u, T):
    tau = actuator(u, T)
    assert abs(tau) <= T                                        # exactly, no rounding overshoot
    assert tau == pytest.approx(T * sat(u / T), rel=1e-15, abs=1e-300)


@pytest.mark.parametrize("x, M, expected", [(3.0, 2.0, 2.0), (-50.0, 40.0, -40.0), (1.5, 2.0, 1.5),
                                            (-1.5, 2.0, -1.5), (40.0, 40.0, 40.0)])
def test_sigma_h_values(x, M, expected):
    assert sigma_h(x, M) == expected


def test_sigma_s_hand_values():
    # (43): x = 38 is past L = 36: 36 + (40 - 36) tanh((38 - 36) / (40 - 36)) = 36 + 4 tanh(0.5)
    assert sigma_s(38.0, 36.0, 40.0) == pytest.approx(36.0 + 4.0 * 0.46211715726000974, rel=1e-15)
    assert sigma_s(38.0, 36.0, 40.0) == pytest.approx(37.848468629040039, rel=1e-15)
    # negative tail: -36 + 4 tanh((-50 + 36) / 4) = -36 - 4 tanh(3.5), tanh(3.5) = 0.99817789761119...
    assert sigma_s(-50.0, 36.0, 40.0) == pytest.approx(-36.0 - 4.0 * 0.99817789761119870, rel=1e-15)
    assert sigma_s(-50.0, 36.0, 40.0) == pytest.approx(-39.992711590444795, rel=1e-15)
    # joint 2 of (50): L = 1.8, M = 2: 1.8 + 0.2 tanh(1) = 1.8 + 0.2 * 0.76159415595576...
    assert sigma_s(2.0, 1.8, 2.0) == pytest.approx(1.9523188311911530, rel=1e-15)
    # inside +-L it is the identity, bit for bit
    assert sigma_s(35.999, 36.0, 40.0) == 35.999
    assert sigma_s(-36.0, 36.0, 40.0) == -36.0
    # L = M degenerates to the hard saturation
    assert sigma_s(7.0, 5.0, 5.0) == 5.0 and sigma_s(-7.0, 5.0, 5.0) == -5.0


def test_sigma_s_prime_hand_values():
    # sech^2(0.5) = 1 / cosh(0.5)^2 = 1 / 1.1276259652063807^2
    assert sigma_s_prime(38.0, 36.0, 40.0) == pytest.approx(0.78644773296592741, rel=1e-14)
    assert sigma_s_prime(-38.0, 36.0, 40.0) == pytest.approx(0.78644773296592741, rel=1e-14)
    assert sigma_s_prime(10.0, 36.0, 40.0) == 1.0
    # property 1 of Definition 1: D+ sigma -> 0 as |x| -> infinity (and no overflow on the way)
    assert sigma_s_prime(36.0 + 4.0 * 20.0, 36.0, 40.0) < 1e-16
    assert sigma_s_prime(1e12, 36.0, 40.0) == 0.0
    assert sigma_s_prime(7.0, 5.0, 5.0) == 0.0


# ------------------------------------------------------------------------------------------------
# Definition 1, with random 0 < L <= M

M_values = st.floats(0.01, 100.0)
ratio_any = st.one_of(st.just(1.0), st.floats(0.01, 0.99))   # L / M, including L = M
ratio_strict = st.floats(0.01, 0.99)                         # L < M: sigma_s strictly increasing
x_values = st.floats(-1e6, 1e6)


def _both(M: float, ratio: float):
    """The two GSFs with their linear-region bound L: sigma_h is an L-GSF with L = M."""
    L = ratio * M
    return [("sigma_h", lambda x: sigma_h(x, M), M), ("sigma_s", lambda x: sigma_s(x, L, M), L)]


@given(M=M_values, ratio=ratio_any, x=x_values)
def test_definition_1_a_b_c(M, ratio, x):
    for name, sigma, L in _both(M, ratio):
        y = sigma(x)
        if abs(x) >= 1e-150:                                 # x^2 does not underflow
            assert x * y > 0, name                           # (a)
        # (b): exact for sigma_h; sigma_s may overshoot by the rounding of L + (M - L) * 1.0, see below
        assert abs(y) <= (M if name == "sigma_h" else M + 2 * math.ulp(M)), name
        if abs(x) <= L:
            assert y == x, name                              # (c)


def test_sigma_s_paper_bounds_are_exact():
    # the (L, M) pairs of the config: far in the tail sigma_s rounds to exactly +-M, never beyond
    for L, M in ((36.0, 40.0), (1.8, 2.0), (3.6, 4.0), (0.9 * 8.5, 8.5), (0.9 * 48.081, 48.081)):
        assert sigma_s(1e9, L, M) == M and sigma_s(-1e9, L, M) == -M


def test_sigma_s_never_exceeds_M_in_floating_point():
    M = 1.6445488487548434
    L = 0.24101604916919744 * M
    assert sigma_s(25.0, L, M) <= M
    assert sigma_s(-25.0, L, M) >= -M


@given(M=M_values, ratio=ratio_any, x=x_values, y=x_values)
def test_nondecreasing_and_lipschitz_1(M, ratio, x, y):
    x, y = min(x, y), max(x, y)
    for name, sigma, _ in _both(M, ratio):
        sx, sy = sigma(x), sigma(y)
        assert sx <= sy, name
        slack = 4 * 2.2e-16 * max(M, abs(x), abs(y))         # rounding of L + (M - L) tanh(.)
        assert sy - sx <= (y - x) + slack, name


@given(M=M_values, ratio=ratio_strict, a=st.floats(-1.0, 1.0), gap=st.floats(1e-6, 10.0))
def test_sigma_s_strictly_increasing(M, ratio, a, gap):
    # span the tails up to 5 (M - L) past L, where tanh has not yet rounded to 1
    L = ratio * M
    reach = L + 5.0 * (M - L)
    x = a * reach
    y = x + gap * M
    assume(y <= reach)
    assert sigma_s(x, L, M) < sigma_s(y, L, M)


@given(M=M_values, ratio=ratio_strict, a=st.floats(-1.0, 1.0))
def test_sigma_s_prime_matches_central_difference(M, ratio, a):
    L = ratio * M
    x = a * (L + 6.0 * (M - L))
    h = 1e-5 * (M - L)
    fd = (sigma_s(x + h, L, M) - sigma_s(x - h, L, M)) / (2 * h)
    d = sigma_s_prime(x, L, M)
    assert 0.0 <= d <= 1.0                                   # property 2 with sigma'_M = 1
    assert d == pytest.approx(fd, abs=1e-6)


def _integral(sigma, k: float, x: float) -> float:
    """int_0^x sigma(k r) dr."""
    return quad(lambda r: sigma(k * r), 0.0, x, limit=200, epsabs=1e-13, epsrel=1e-11)[0]


@settings(max_examples=150)
@given(M=M_values, ratio=ratio_any, k=st.floats(0.01, 100.0), x=st.floats(-50.0, 50.0))
def test_definition_1_property_3_integral_bounds(M, ratio, k, x):
    # sigma(k x)^2 / (2 k sigma'_M) <= int_0^x sigma(k r) dr <= k sigma'_M x^2 / 2, sigma'_M = 1;
    # inside the linear region all three are k x^2 / 2, so allow quad's error in both directions
    for name, sigma, _ in _both(M, ratio):
        integral = _integral(sigma, k, x)
        lower = sigma(k * x) ** 2 / (2.0 * k)
        upper = k * x * x / 2.0
        tol = 1e-9 * max(1.0, upper)
        assert lower <= integral + tol, name
        assert integral <= upper + tol, name
        if x != 0.0 and abs(k * x) > 1e-6:
            assert integral > 0.0, name                      # property 4


@given(M=M_values, ratio=ratio_strict, a=st.floats(-1.0, 1.0), b=st.floats(-1.0, 1.0),
       sign=st.sampled_from((-1.0, 1.0)))
def test_definition_1_property_6a_for_sigma_s(M, ratio, a, b, sign):
    # x [sigma(x + eta) - sigma(eta)] > 0 for x != 0: eta and x + eta kept where tanh < 1 in floats
    L = ratio * M
    reach = L + 5.0 * (M - L)
    eta = a * reach
    x = sign * (1e-3 * (M - L) + abs(b) * reach)
    assume(abs(x + eta) <= reach)
    assert x * (sigma_s(x + eta, L, M) - sigma_s(eta, L, M)) > 0
