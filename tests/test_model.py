"""rtexo.model: H, C, F, g and the regressor (45) of the paper's 2-DOF arm, against
PAPER-NOTES section 1 at hand-picked states and against Properties 2-8 of the paper."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rtexo import model

SQRT3_2 = math.sqrt(3.0) / 2.0

angle = st.floats(-2 * math.pi, 2 * math.pi)
rate = st.floats(-20.0, 20.0)
accel = st.floats(-100.0, 100.0)


def _H(theta, q2):
    return np.array(model.H(theta, q2))


def _C(theta, q2, v1, v2):
    return np.array(model.C(theta, q2, v1, v2))


def _F(theta):
    return np.diag([theta[3], theta[4]])


def _g(theta, q1, q2):
    return np.array(model.g(theta, q1, q2))


# ------------------------------------------------------------------------------------------------
# hand-picked states; theta = [2.351, 0.084, 0.102, 2.288, 0.175, 38.465, 1.825]


def test_paper_theta(theta):
    assert theta == (2.351, 0.084, 0.102, 2.288, 0.175, 38.465, 1.825)


def test_state_a_by_hand(theta):
    """q = (pi/6, pi/3), dq = (1, -2), ddq = (0.5, 1.5): c2 = 0.5, s2 = sqrt(3)/2, s1 = 0.5, s12 = 1."""
    q1, q2, dq1, dq2, a1, a2 = math.pi / 6, math.pi / 3, 1.0, -2.0, 0.5, 1.5
    # H11 = 2.351 + 2 * 0.084 * 0.5 = 2.435; H12 = 0.084 * 0.5 + 0.102 = 0.144; H22 = 0.102
    np.testing.assert_allclose(_H(theta, q2), [[2.435, 0.144], [0.144, 0.102]], rtol=1e-14)
    # h = -0.084 * sqrt(3)/2 = -0.072746133917892...; C = [[h dq2, h (dq1 + dq2)], [-h dq1, 0]]
    h = -0.084 * SQRT3_2
    assert h == pytest.approx(-0.07274613391789284, rel=1e-15)
    np.testing.assert_allclose(_C(theta, q2, dq1, dq2), [[0.14549226783578568, 0.07274613391789284],
                                                         [0.07274613391789284, 0.0]], rtol=1e-14)
    # g1 = 38.465 * 0.5 + 1.825 * 1 = 21.0575; g2 = 1.825
    np.testing.assert_allclose(_g(theta, q1, q2), [21.0575, 1.825], rtol=1e-14)
    # Y theta, row 1: H ddq = 2.435*0.5 + 0.144*1.5 = 1.4335; C dq = 0.145492 - 2*0.072746 = 0;
    #   F dq = 2.288; g = 21.0575 -> 24.779
    # row 2: H ddq = 0.144*0.5 + 0.102*1.5 = 0.225; C dq = 0.072746...; F dq = -0.35; g = 1.825
    #   -> 1.7727461339178928
    y = model.Y_theta(theta, q1, q2, dq1, dq2, a1, a2)
    assert y[0] == pytest.approx(24.779, rel=1e-14)
    assert y[1] == pytest.approx(1.7727461339178928, rel=1e-14)
    # regressor rows (45): [ddq1, (2 ddq1 + ddq2) c2 - dq2 (2 dq1 + dq2) s2, ddq2, dq1, 0, s1, s12]
    #   = [0.5, 2.5 * 0.5 - (-2)(0) s2, 1.5, 1, 0, 0.5, 1];
    # [0, ddq1 c2 + dq1^2 s2, ddq1 + ddq2, 0, dq2, 0, s12] = [0, 0.25 + 0.8660254, 2, 0, -2, 0, 1]
    row1, row2 = model.regressor(q1, q2, dq1, dq2, a1, a2)
    np.testing.assert_allclose(row1, [0.5, 1.25, 1.5, 1.0, 0.0, 0.5, 1.0], rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(row2, [0.0, 0.25 + SQRT3_2, 2.0, 0.0, -2.0, 0.0, 1.0], rtol=1e-14, atol=1e-15)
    # row1 . theta = 1.1755 + 0.105 + 0.153 + 2.288 + 0 + 19.2325 + 1.825 = 24.779
    assert float(np.dot(row1, theta)) == pytest.approx(24.779, rel=1e-14)


def test_state_b_arm_horizontal_gravity_is_maximal(theta):
    """q = (pi/2, 0): c2 = 1, s2 = 0 so C = 0; g1 = 38.465 + 1.825 = 40.29 = B_g1, g2 = 1.825."""
    np.testing.assert_allclose(_H(theta, 0.0), [[2.519, 0.186], [0.186, 0.102]], rtol=1e-14)
    np.testing.assert_array_equal(_C(theta, 0.0, 3.0, -4.0), np.zeros((2, 2)))
    np.testing.assert_allclose(_g(theta, math.pi / 2, 0.0), [40.29, 1.825], rtol=1e-14)
    # ddq = 0, dq = (1, 1): Y theta = F dq + g = (2.288 + 40.29, 0.175 + 1.825) = (42.578, 2.0)
    assert model.Y_theta(theta, math.pi / 2, 0.0, 1.0, 1.0, 0.0, 0.0) == pytest.approx((42.578, 2.0), rel=1e-14)


def test_state_c_folded_arm(theta):
    """q = (0, pi): c2 = -1: H11 = 2.351 - 0.168 = 2.183, H12 = -0.084 + 0.102 = 0.018; g = 0."""
    np.testing.assert_allclose(_H(theta, math.pi), [[2.183, 0.018], [0.018, 0.102]], rtol=1e-13)
    np.testing.assert_allclose(_g(theta, 0.0, math.pi), [0.0, 0.0], atol=1e-14)
    # s2 = sin(pi/2) = 1 at q2 = pi/2, dq = (2, 0): h = -0.084, C = [[0, -0.168], [0.168, 0]]
    np.testing.assert_allclose(_C(theta, math.pi / 2, 2.0, 0.0), [[0.0, -0.168], [0.168, 0.0]], atol=1e-15)


# ------------------------------------------------------------------------------------------------
# regressor and the expanded Y theta agree with H ddq + C dq + F dq + g


@given(q1=angle, q2=angle, dq1=rate, dq2=rate, a1=accel, a2=accel)
def test_regressor_equals_Y_theta_equals_dynamics(theta, q1, q2, dq1, dq2, a1, a2):
    dq, ddq = np.array([dq1, dq2]), np.array([a1, a2])
    direct = _H(theta, q2) @ ddq + _C(theta, q2, dq1, dq2) @ dq + _F(theta) @ dq + _g(theta, q1, q2)
    via_regressor = np.array(model.regressor(q1, q2, dq1, dq2, a1, a2)) @ np.array(theta)
    expanded = np.array(model.Y_theta(theta, q1, q2, dq1, dq2, a1, a2))
    scale = 1.0 + np.abs(direct).max() + 300.0   # terms up to ~|theta| (|ddq| + |dq|^2) cancel
    np.testing.assert_allclose(via_regressor, direct, rtol=0, atol=1e-13 * scale)
    np.testing.assert_allclose(expanded, direct, rtol=0, atol=1e-13 * scale)


@given(q1=angle, q2=angle, dq1=rate, dq2=rate, tau1=st.floats(-300, 300), tau2=st.floats(-30, 30))
def test_forward_dynamics_inverts_Y_theta(theta, q1, q2, dq1, dq2, tau1, tau2):
    a1, a2 = model.forward_dynamics(theta, q1, q2, dq1, dq2, tau1, tau2)
    y1, y2 = model.Y_theta(theta, q1, q2, dq1, dq2, a1, a2)
    scale = 1.0 + abs(tau1) + abs(tau2) + 50.0 + 3.0 * (dq1 * dq1 + dq2 * dq2)
    assert y1 == pytest.approx(tau1, abs=1e-11 * scale)
    assert y2 == pytest.approx(tau2, abs=1e-11 * scale)


# ------------------------------------------------------------------------------------------------
# Property 2: mu_m I <= H(q) <= mu_M I

Q2_GRID = np.linspace(-math.pi, math.pi, 20001)


def _eigen_range(theta):
    ev = np.array([np.linalg.eigvalsh(_H(theta, q2)) for q2 in Q2_GRID])
    return ev.min(), ev.max()


def test_largest_eigenvalue_of_H_at_c2_1(theta, cfg):
    # at c2 = 1: trace 2.621, det 2.519 * 0.102 - 0.186^2 = 0.222342,
    # lambda_max = (2.621 + sqrt(2.621^2 - 4 * 0.222342)) / 2 = 2.53323
    by_hand = (2.621 + math.sqrt(2.621 ** 2 - 4 * 0.222342)) / 2
    lam = np.linalg.eigvalsh(_H(theta, 0.0)).max()
    assert lam == pytest.approx(by_hand, rel=1e-12)
    assert round(lam, 3) == 2.533 == cfg.robot.properties.mu_M
    # and that is the largest over every q2
    assert _eigen_range(theta)[1] == pytest.approx(lam, rel=1e-9)


def test_smallest_eigenvalue_of_H_is_mu_m_to_three_decimals(theta, cfg):
    # the minimum is also at c2 = 1: (2.621 - sqrt(5.980273)) / 2 = 0.087770
    lo, _ = _eigen_range(theta)
    assert lo == pytest.approx((2.621 - math.sqrt(2.621 ** 2 - 4 * 0.222342)) / 2, rel=1e-9)
    assert round(lo, 3) == cfg.robot.properties.mu_m == 0.088


def test_paper_mu_bounds_are_rounded_to_nearest(theta, cfg):
    """The paper's mu_m, mu_M are the true extremes rounded to nearest, not outward: documented in
    docs/science.md; the check command reports the exact values beside them."""
    lo, hi = _eigen_range(theta)
    assert lo < cfg.robot.properties.mu_m and hi > cfg.robot.properties.mu_M
    assert abs(lo - cfg.robot.properties.mu_m) < 5e-4 and abs(hi - cfg.robot.properties.mu_M) < 5e-4


def test_property_3_row_norms_of_H(theta, cfg):
    rows = np.array([[np.linalg.norm(_H(theta, q2)[i]) for i in range(2)] for q2 in Q2_GRID[::10]])
    mu_Mi = cfg.robot.properties.mu_Mi
    assert rows[:, 0].max() <= mu_Mi[0] and rows[:, 1].max() <= mu_Mi[1]
    # and they are tight: sqrt(2.519^2 + 0.186^2) = 2.52586, sqrt(0.186^2 + 0.102^2) = 0.21213
    assert rows.max(axis=0) == pytest.approx([2.52586, 0.21213], abs=1e-5)


# ------------------------------------------------------------------------------------------------
# Property 4: skew symmetry


@given(q2=angle, dq1=rate, dq2=rate, x1=rate, x2=rate)
def test_H_dot_minus_2C_is_skew_and_H_dot_is_C_plus_CT(theta, q2, dq1, dq2, x1, x2):
    Hd = np.array(model.H_dot(theta, q2, dq2))
    Cm = _C(theta, q2, dq1, dq2)
    x = np.array([x1, x2])
    scale = 1e-15 * (1.0 + abs(dq1) + abs(dq2)) * (1.0 + x @ x)
    assert abs(x @ (Hd - 2.0 * Cm) @ x) <= 10 * scale
    np.testing.assert_allclose(Hd, Cm + Cm.T, rtol=0, atol=1e-15 * (1.0 + abs(dq1) + abs(dq2)))


@given(q2=angle, dq2=st.floats(-10.0, 10.0))
def test_H_dot_is_the_time_derivative_of_H_along_the_motion(theta, q2, dq2):
    eps = 1e-6
    fd = (_H(theta, q2 + eps * dq2) - _H(theta, q2 - eps * dq2)) / (2 * eps)
    np.testing.assert_allclose(np.array(model.H_dot(theta, q2, dq2)), fd, rtol=0, atol=1e-8 * (1 + abs(dq2)))


# ------------------------------------------------------------------------------------------------
# Properties 6-8: Coriolis, friction and gravity bounds

vec = st.tuples(rate, rate).filter(lambda v: math.hypot(*v) > 1e-6)   # no underflow in |v|^2


@given(q2=angle, y=vec, z=vec)
def test_property_6_coriolis_bounds(theta, cfg, q2, y, z):
    p = cfg.robot.properties
    Cz = _C(theta, q2, y[0], y[1]) @ np.array(z)
    ny, nz = math.hypot(*y), math.hypot(*z)
    slack = 1e-12 * ny * nz
    assert abs(Cz[0]) <= p.k_ci[0] * ny * nz + slack
    assert abs(Cz[1]) <= p.k_ci[1] * ny * nz + slack
    assert np.linalg.norm(Cz) <= p.k_c * ny * nz + slack


@given(x=vec)
def test_property_7_friction_bounds(theta, cfg, x):
    p = cfg.robot.properties
    xv = np.array(x)
    quad = xv @ _F(theta) @ xv
    assert p.f_m * (xv @ xv) * (1 - 1e-12) <= quad <= p.f_M * (xv @ xv) * (1 + 1e-12)
    n = np.linalg.norm(xv)
    assert abs(theta[3] * x[0]) <= p.f_Mi[0] * n * (1 + 1e-12)
    assert abs(theta[4] * x[1]) <= p.f_Mi[1] * n * (1 + 1e-12)


@settings(max_examples=300)
@given(q1=angle, q2=angle)
def test_property_8_gravity_bounds(theta, cfg, q1, q2):
    B_g = cfg.robot.properties.B_gi
    g1, g2 = model.g(theta, q1, q2)
    # 38.465 + 1.825 is 40.290000000000006 in floating point: allow one rounding
    assert abs(g1) <= B_g[0] * (1 + 1e-15)
    assert abs(g2) <= B_g[1] * (1 + 1e-15)
