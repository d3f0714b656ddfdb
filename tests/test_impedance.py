"""rtexo.impedance: the impedance relation (13)-(14) H_E q_e'' + D_E q_e' + K_E q_e = tau_e,
its exact zero-order-hold discretisation, and the tuning criteria (16)-(18)."""
from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import signal

from rtexo.impedance import ImpedanceFilter
from rtexo.libm import expm


def _advance(f, joint: int, tau: float, cycles: int = 1) -> None:
    """One joint's torque held over ``cycles`` cycles (the other joints' torque 0)."""
    taus = [0.0] * len(f.h)
    taus[joint] = tau
    f.advance(taus, cycles * f.dt)

J2 = 1  # joint 2, the one the paper tunes


@pytest.fixture(scope="module")
def imp(cfg):
    return cfg.impedance


def _filter(cfg):
    i = cfg.impedance
    return ImpedanceFilter(i.H_E, i.D_E, i.K_E, cfg.cycle.dt)


def _step_response(cfg, tau: float, steps: int):
    f = _filter(cfg)
    q, v = np.empty(steps + 1), np.empty(steps + 1)
    q[0], v[0] = f.qe[J2], f.dqe[J2]
    for n in range(steps):
        _advance(f, J2, tau)
        q[n + 1], v[n + 1] = f.qe[J2], f.dqe[J2]
    return q, v


def test_paper_values_are_overdamped(imp):
    h, d, k = imp.H_E[J2], imp.D_E[J2], imp.K_E[J2]
    assert (h, d, k) == (2.0, 25.0, 10.0)
    # 2 s^2 + 25 s + 10: discriminant 625 - 80 = 545 > 0, roots (-25 +- 23.345) / 4 = -0.4137, -12.086
    assert d * d - 4 * h * k == 545.0
    roots = np.sort(np.roots([h, d, k]))
    np.testing.assert_allclose(roots, [(-25 - math.sqrt(545)) / 4, (-25 + math.sqrt(545)) / 4], rtol=1e-12)


def test_step_response_converges_to_tau_over_k_without_overshoot(cfg):
    q, v = _step_response(cfg, 8.5, 60_000)             # 60 s at 1 kHz; slow pole 0.4137 1/s
    assert q[-1] == pytest.approx(8.5 / 10.0, abs=1e-9)  # 0.85 = B_ep
    assert q.max() <= 0.85 + 1e-12                       # no overshoot
    assert (np.diff(q) >= -1e-15).all()                  # monotone rise
    assert (v >= -1e-15).all()


def _analytic_step(tau, h, d, k, t):
    """Closed form of h q'' + d q' + k q = tau, q(0) = q'(0) = 0 (overdamped)."""
    r1 = (-d + math.sqrt(d * d - 4 * h * k)) / (2 * h)
    r2 = (-d - math.sqrt(d * d - 4 * h * k)) / (2 * h)
    K = tau / k
    q = K * (1 + (r2 * np.exp(r1 * t) - r1 * np.exp(r2 * t)) / (r1 - r2))
    v = K * r1 * r2 * (np.exp(r1 * t) - np.exp(r2 * t)) / (r1 - r2)
    return q, v


def test_step_response_matches_the_analytic_solution_at_sample_instants(cfg, imp):
    steps = 20_000
    q, v = _step_response(cfg, 8.5, steps)
    t = np.arange(steps + 1) * cfg.cycle.dt
    qa, va = _analytic_step(8.5, imp.H_E[J2], imp.D_E[J2], imp.K_E[J2], t)
    np.testing.assert_allclose(q, qa, rtol=0, atol=1e-9)
    np.testing.assert_allclose(v, va, rtol=0, atol=1e-9)


def test_step_response_matches_scipy_lsim(cfg, imp):
    steps = 10_000
    q, _ = _step_response(cfg, 8.5, steps)
    t = np.arange(steps + 1) * cfg.cycle.dt
    _, y, _ = signal.lsim(([1.0], [imp.H_E[J2], imp.D_E[J2], imp.K_E[J2]]), np.full(steps + 1, 8.5), t)
    np.testing.assert_allclose(q, y, rtol=0, atol=1e-9)


def test_piecewise_constant_torque_matches_zero_order_hold_lsim(cfg, imp):
    # an EMG-like torque held over each cycle: exact ZOH discretisation is lsim with interp=False
    steps = 5000
    tau = 8.5 * np.abs(np.sin(np.arange(steps + 1) * 0.003)) * (0.8 + 0.2 * np.random.default_rng(5).random(steps + 1))
    f = _filter(cfg)
    q = np.empty(steps + 1)
    q[0] = 0.0
    for n in range(steps):
        _advance(f, J2, float(tau[n]))
        q[n + 1] = f.qe[J2]
    t = np.arange(steps + 1) * cfg.cycle.dt
    _, y, _ = signal.lsim(([1.0], [imp.H_E[J2], imp.D_E[J2], imp.K_E[J2]]), tau, t, interp=False)
    np.testing.assert_allclose(q, y, rtol=0, atol=1e-9)


def test_joints_are_independent(cfg):
    f = _filter(cfg)
    for _ in range(100):
        _advance(f, 1, 8.5)
    assert f.qe[0] == 0.0 and f.dqe[0] == 0.0 and f.qe[1] > 0.0


@given(qe=st.floats(-2.0, 2.0), dqe=st.floats(-2.0, 2.0), tau=st.floats(-10.0, 10.0), joint=st.sampled_from((0, 1)))
def test_accel_satisfies_14(cfg, qe, dqe, tau, joint):
    f = _filter(cfg)
    f.qe[joint], f.dqe[joint] = qe, dqe
    h, d, k = f.h[joint], f.d[joint], f.k[joint]
    a = f.accel(joint, tau)
    assert h * a + d * dqe + k * qe == pytest.approx(tau, abs=1e-12)


def test_accel_along_a_run_satisfies_14(cfg):
    f = _filter(cfg)
    worst = 0.0
    for n in range(3000):
        tau = 8.5 * math.sin(0.002 * n) ** 2
        a = f.accel(J2, tau)
        worst = max(worst, abs(f.h[J2] * a + f.d[J2] * f.dqe[J2] + f.k[J2] * f.qe[J2] - tau))
        _advance(f, J2, tau)
    assert worst <= 1e-12


def test_tuning_criteria_16_17_18_hold_with_equality(cfg, imp):
    M_e2 = cfg.emg.M_e[J2]
    h, d, k = imp.H_E[J2], imp.D_E[J2], imp.K_E[J2]
    # (16) k_E >= M_e / B_ep: 10 >= 8.5 / 0.85 = 10
    assert k == pytest.approx(M_e2 / imp.B_ep, rel=1e-12) and k >= M_e2 / imp.B_ep * (1 - 1e-12)
    # (17) h_E >= B_ea / B_ev: 2 >= 0.3 / 0.15 = 2
    assert h == pytest.approx(imp.B_ea / imp.B_ev, rel=1e-12) and h >= imp.B_ea / imp.B_ev * (1 - 1e-12)
    # (18) d_E >= 1.25 k_E h_E: 25 >= 1.25 * 10 * 2 = 25
    assert d == pytest.approx(1.25 * k * h, rel=1e-12) and d >= 1.25 * k * h * (1 - 1e-12)
    assert (M_e2, imp.B_ep, imp.B_ev, imp.B_ea) == (8.5, 0.85, 0.15, 0.3)


def test_a_step_over_skipped_cycles_is_the_elapsed_time_not_one_cycle(cfg):
    """After a stall the loop skips cycles; the filter advances by the elapsed time in one step:
    the same state as one step per cycle with the torque held (exact ZOH), not one cycle's."""
    one, many, stuck = _filter(cfg), _filter(cfg), _filter(cfg)
    for _ in range(37):
        _advance(one, J2, 4.0)
    _advance(many, J2, 4.0, cycles=37)
    assert many.qe[J2] == pytest.approx(one.qe[J2], rel=1e-12) and many.dqe[J2] == pytest.approx(one.dqe[J2], rel=1e-12)
    _advance(stuck, J2, 4.0)            # the bug: one cycle's worth for 37 cycles of time
    assert abs(stuck.qe[J2] - one.qe[J2]) > 100 * abs(many.qe[J2] - one.qe[J2]) + 1e-6


# --- the matrix exponential behind the ZOH matrices (rtexo.libm.expm) -------------------------

def _augmented(h: float, d: float, k: float, period: float) -> np.ndarray:
    return np.array([[0.0, 1.0, 0.0], [-k / h, -d / h, 1.0 / h], [0.0, 0.0, 0.0]]) * period


def test_expm_of_known_matrices():
    t = 0.7
    rot = expm([[0.0, -t], [t, 0.0]])
    assert rot[0][0] == pytest.approx(math.cos(t), rel=4e-16) and rot[1][0] == pytest.approx(math.sin(t), rel=4e-16)
    assert expm([[0.0, 3.0], [0.0, 0.0]]) == [[1.0, 3.0], [0.0, 1.0]]          # nilpotent: I + N
    big = expm([[-40.0, 0.0], [0.0, 2.5]])                                     # 7 squarings
    assert big[0][0] == pytest.approx(math.exp(-40.0), rel=1e-13) and big[1][1] == pytest.approx(math.exp(2.5), rel=1e-14)
    assert expm([[0.0]]) == [[1.0]]


@pytest.mark.parametrize("bad", [[[1.0, 2.0]], [[1.0, math.nan], [0.0, 1.0]], [[math.inf]]])
def test_expm_rejects_what_has_no_exponential(bad):
    with pytest.raises(ValueError, match="expm"):
        expm(bad)


@given(st.floats(0.05, 10.0), st.floats(0.1, 200.0), st.floats(0.0, 2000.0), st.integers(1, 8))
def test_expm_agrees_with_scipy_on_the_impedance_matrices(h, d, k, cycles):
    from scipy.linalg import expm as scipy_expm
    x = _augmented(h, d, k, cycles * 1e-3)
    ours, theirs = np.array(expm(x)), scipy_expm(x)
    np.testing.assert_allclose(ours, theirs, rtol=2e-12, atol=1e-15 * np.abs(theirs).max())


def test_the_zoh_matrices_are_the_analytic_ones(cfg, imp):
    """Ad and Bd of the paper's joint 2 against the closed form of an overdamped second-order
    system (roots r1, r2 of h s^2 + d s + k), entry by entry to 1e-12 relative (rtexo.libm.expm
    is within ~1e-14 of the exact exponential on such matrices, scipy's Pade form ~1e-12)."""
    h, d, k, dt = imp.H_E[J2], imp.D_E[J2], imp.K_E[J2], cfg.cycle.dt
    disc = math.sqrt(d * d - 4 * h * k)
    r1, r2 = (-d + disc) / (2 * h), (-d - disc) / (2 * h)
    e1, e2 = math.exp(r1 * dt), math.exp(r2 * dt)
    exact = {
        "a00": (r1 * e2 - r2 * e1) / (r1 - r2), "a01": (e1 - e2) / (r1 - r2),
        "a10": r1 * r2 * (e2 - e1) / (r1 - r2), "a11": (r1 * e1 - r2 * e2) / (r1 - r2),
        "b0": (1 / k) * (1 - (r1 * e2 - r2 * e1) / (r1 - r2)), "b1": (e1 - e2) / (h * (r1 - r2)),
    }
    got = dict(zip(("a00", "a01", "b0", "a10", "a11", "b1"), _filter(cfg)._coef[J2]))
    for name, value in exact.items():
        assert got[name] == pytest.approx(value, rel=1e-12), name


def test_the_zoh_matrices_do_not_depend_on_the_blas_kernels():
    """OpenBLAS picks its dgemm by the CPU; the filter's coefficients (and so a run's bits) must
    not follow it. Same bits under the AVX-512, AVX2 and SSE3 kernels (a machine without AVX-512
    runs the SkylakeX request on a kernel it has, which the check then covers twice)."""
    code = ("from rtexo.impedance import ImpedanceFilter as F; "
            "f = F([2.0, 0.3], [25.0, 4.0], [10.0, 900.0], 1e-3); "
            "print(repr([f._coefficients(n * 1e-3) for n in range(1, 12)]))")
    outs = {}
    for core in ("SkylakeX", "Haswell", "Prescott"):
        env = {**os.environ, "OPENBLAS_CORETYPE": core}
        run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
        assert run.returncode == 0, run.stderr
        outs[core] = run.stdout
    assert outs["SkylakeX"] == outs["Haswell"] == outs["Prescott"]
