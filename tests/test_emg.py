"""rtexo.emg: activation (4), the Hill model (5)-(11) with the paper's constants, the bound (12),
the causal filters and the signal-quality monitor."""
from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from rtexo import emg
from rtexo.emg import CLIPPING, FLAT, HUM, OFFSET, OK, CausalSos, EmgBlockPipeline, EmgPipeline, joint_torques
from rtexo.muscles import make as make_muscle
from rtexo.muscles.hill import activation, inverse_activation

JOINTS = ("shoulder", "elbow")


class TorqueModel:
    """(11)-(12) written out unfolded from the muscle model's definition: the reference the
    pipeline's folded fast form is held equal to."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.muscles = [make_muscle(m) for m in cfg.muscles]

    def u_e(self, e):
        u = [0.0, 0.0]
        for m, ej in zip(self.muscles, e):
            for joint in m.moment_arms:
                u[JOINTS.index(joint)] += m.torque(ej, joint)
        return u

    def tau_e(self, e):
        return tuple(joint_torques(self.cfg, JOINTS, e))
from sim_plant.wearers.synthetic import Wearer as SyntheticWearer

# ------------------------------------------------------------------------------------------------
# activation (4)


@pytest.mark.parametrize("k_A", [-3.0, -2.0, -0.5, -0.01])
def test_activation_end_points(k_A):
    assert activation(0.0, k_A) == 0.0
    assert activation(1.0, k_A) == pytest.approx(1.0, rel=1e-15)


def test_activation_half_by_hand():
    # k_A = -2: (e^-1 - 1) / (e^-2 - 1) = (0.36787944 - 1) / (0.13533528 - 1) = 0.73105858 (= 1/(1+e^-1))
    assert activation(0.5, -2.0) == pytest.approx((math.exp(-1) - 1) / (math.exp(-2) - 1), rel=1e-15)
    assert activation(0.5, -2.0) == pytest.approx(0.7310585786300049, rel=1e-15)


@given(e=st.floats(0.0, 1.0), k_A=st.floats(-3.0, -0.01))
def test_inverse_activation_inverts_activation(e, k_A):
    assert inverse_activation(activation(e, k_A), k_A) == pytest.approx(e, abs=1e-12)
    a = e  # and the other way round, on [0, 1]
    assert activation(inverse_activation(a, k_A), k_A) == pytest.approx(a, abs=1e-12)


@given(e1=st.floats(0.0, 1.0), e2=st.floats(0.0, 1.0), k_A=st.floats(-3.0, -0.01))
def test_activation_is_increasing_and_above_the_identity(e1, e2, k_A):
    lo, hi = min(e1, e2), max(e1, e2)
    assert activation(lo, k_A) <= activation(hi, k_A)
    # k_A < 0: concave, a(e) >= e, to the rounding of (4): exp(k_A e) - 1 carries exp's error (up to
    # an ulp of 1, the subtraction is exact), divided by exp(k_A) - 1; an absolute 1e-15 was too
    # tight for small e and |k_A| (hypothesis found e = 2.6e-14, k_A = -0.03125: 1.05e-15 below)
    tol = 2.0 * sys.float_info.epsilon / abs(math.expm1(k_A))
    assert activation(lo, k_A) >= lo - tol


# ------------------------------------------------------------------------------------------------
# Hill model with the paper's constants (PAPER-NOTES section 4)


@pytest.fixture(scope="module")
def muscles(cfg):
    biceps, triceps = cfg.emg.muscles
    return make_muscle(biceps), make_muscle(triceps), biceps, triceps


def test_hill_force_length_constants(muscles):
    bic, tri, mb, mt = muscles
    # f_A(0.8) = -2.06 + 6.16 * 0.8 - 3.13 * 0.64 = -2.06 + 4.928 - 2.0032 = 0.8648
    # f_P(0.8) = exp(10 * 0.8 - 15) = exp(-7) = 9.1188e-4
    for m, cfg_m in ((bic, mb), (tri, mt)):
        cos_p = math.cos(math.radians(cfg_m.pennation_deg))
        assert m.active_gain / (cfg_m.f_M0 * cos_p) == pytest.approx(0.8648, rel=1e-12)
        assert m.passive_force / (cfg_m.f_M0 * cos_p) == pytest.approx(9.118819655545162e-4, rel=1e-12)
        assert round(m.passive_force / (cfg_m.f_M0 * cos_p), 7) == 9.119e-4
    assert mb.pennation_deg == 0.0 and mt.pennation_deg == 10.0


def test_full_activation_torques(muscles):
    bic, tri, _, _ = muscles
    # biceps: (0.8648 + 9.1188e-4) * 400 * 0.0153 = 346.2848 * 0.0153 = 5.29816 Nm
    # triceps: (0.8648 + 9.1188e-4) * 600 * cos(10 deg) * 0.01 = 519.4271 * 0.98481 * 0.01 = 5.11536 Nm
    assert round(bic.torque(1.0, "elbow"), 3) == 5.298
    assert round(tri.torque(1.0, "elbow"), 3) == 5.115
    assert bic.torque(1.0, "elbow") == pytest.approx((0.8648 + math.exp(-7)) * 400 * 0.0153, rel=1e-12)
    assert tri.torque(1.0, "elbow") == pytest.approx(
        (0.8648 + math.exp(-7)) * 600 * math.cos(math.radians(10)) * 0.01, rel=1e-12)
    # relaxed muscle: passive force only, exp(-7) * 400 * 0.0153 = 5.581e-3 Nm
    assert bic.torque(0.0, "elbow") == pytest.approx(math.exp(-7) * 400 * 0.0153, rel=1e-12)


@given(e=st.floats(0.0, 1.0))
def test_folded_form_equals_the_definition(muscles, e):
    """The 1 kHz loop's c1 exp(k_A e) + c0 is the Hill chain (4)-(11) rearranged."""
    for m in muscles[:2]:
        k_A, c1, c0 = m.folded("elbow")
        # the folded sum cancels terms of size |c1| (a few Nm): its rounding is a few ulps of |c1|
        assert c1 * math.exp(k_A * e) + c0 == pytest.approx(m.torque(e, "elbow"), rel=1e-13, abs=8 * 2.2e-16 * abs(c1))


def test_block_pipeline_is_the_sample_pipeline_on_arrays(cfg):
    """The plant's block form (numpy) and the controller's sample form give the same tau_e: one
    definition, two evaluations (numpy's exp and tanh may differ from math's in the last bit)."""
    rng = np.random.default_rng(5)
    raw = rng.normal(0.0, 0.15, (2, 2000))
    block = EmgBlockPipeline(cfg.emg, JOINTS).process(raw)
    p = EmgPipeline(cfg.emg, JOINTS)
    sample = np.array([p.step((float(raw[0, k]), float(raw[1, k]))) for k in range(raw.shape[1])])
    np.testing.assert_allclose(block[1], sample[:, 1], rtol=1e-12, atol=1e-15)
    assert np.all(block[0] == 0.0) and np.all(sample[:, 0] == 0.0)
    assert np.max(np.abs(block[1])) > 0.1


def test_torque_model_full_activation_by_hand(cfg):
    model = TorqueModel(cfg.emg)
    # u_e2 = 5.298157 + 5.115359 = 10.413516 > L_e2 = 0.9 * 8.5 = 7.65:
    # tau_e2 = 7.65 + 0.85 tanh((10.413516 - 7.65) / 0.85) = 7.65 + 0.85 tanh(3.25120) = 8.497454
    u = 5.298157 + 5.115359
    assert model.u_e((1.0, 1.0))[1] == pytest.approx(u, rel=1e-6)
    tau = model.tau_e((1.0, 1.0))
    assert tau[0] == 0.0
    assert tau[1] == pytest.approx(7.65 + 0.85 * math.tanh((u - 7.65) / 0.85), rel=1e-6)
    assert tau[1] == pytest.approx(8.497454, abs=1e-6)


@given(e1=st.floats(0.0, 1.0), e2=st.floats(0.0, 1.0))
def test_torque_model_bounded_by_8_5_and_shoulder_free(cfg, e1, e2):
    tau1, tau2 = TorqueModel(cfg.emg).tau_e((e1, e2))
    assert tau1 == 0.0                      # M_e1 = 0: the shoulder is free
    assert 0.0 <= tau2 <= 8.5               # both moment arms positive (the paper's quirk): tau_e2 >= 0


# ------------------------------------------------------------------------------------------------
# causal filters


@pytest.mark.parametrize("design", [emg.design_highpass, emg.design_lowpass])
def test_causal_sos_is_bitwise_sosfilt(cfg, design):
    sos = design(cfg.emg)
    x = np.random.default_rng(3).normal(size=4000)
    f = CausalSos(sos)
    y = np.array([f.step(float(v)) for v in x])
    np.testing.assert_array_equal(y, signal.sosfilt(sos, x))       # identical, not merely close
    f.reset()
    assert f.step(1.0) == signal.sosfilt(sos, [1.0])[0]


def test_filter_designs_follow_the_config(cfg):
    hp, lp = emg.design_highpass(cfg.emg), emg.design_lowpass(cfg.emg)
    assert hp.shape == ((cfg.emg.highpass_order + 1) // 2, 6) and lp.shape == ((cfg.emg.lowpass_order + 1) // 2, 6)
    # Butterworth: -3 dB at the cut-off
    for sos, fc in ((hp, cfg.emg.highpass_hz), (lp, cfg.emg.lowpass_hz)):
        _, h = signal.sosfreqz(sos, worN=[fc], fs=cfg.emg.sample_rate)
        assert abs(h[0]) == pytest.approx(1 / math.sqrt(2), rel=1e-6)


@pytest.mark.parametrize("btype", ["lowpass", "highpass"])
def test_butter_sos_is_scipys_butter_bit_for_bit(btype):
    """rtexo/butterworth.py is the path scipy.signal.butter takes, so the controller's filters are
    the ones the plant and the offline tools design with scipy: equal bytes, not merely close."""
    from rtexo.butterworth import butter_sos
    checked = 0
    for fs in (500.0, 1000.0, 1024.0, 2000.0):
        for frac in (0.0123, 0.05, 0.1, 0.2487, 0.4, 0.49):
            for order in range(1, 9):
                mine = butter_sos(order, frac * fs, btype, fs)
                ref = signal.butter(order, frac * fs, btype, fs=fs, output="sos")
                assert mine.shape == ref.shape and mine.dtype == ref.dtype, (order, frac * fs, fs)
                assert mine.tobytes() == ref.tobytes(), (
                    f"order {order}, {btype} at {frac * fs} Hz, fs {fs} Hz: max |diff| "
                    f"{np.max(np.abs(mine - ref)):.3g}")
                checked += 1
    assert checked == 4 * 6 * 8


@pytest.mark.parametrize("args, message", [
    ((4, 20.0, "bandpass", 1000.0), "btype"),
    ((0, 20.0, "lowpass", 1000.0), "order"),
    ((2.5, 20.0, "lowpass", 1000.0), "order"),
    ((4, 500.0, "lowpass", 1000.0), "Wn"),
    ((4, 0.0, "highpass", 1000.0), "Wn"),
])
def test_butter_sos_rejects_what_scipy_rejects(args, message):
    from rtexo.butterworth import butter_sos
    with pytest.raises(ValueError, match=message):
        butter_sos(*args)


def test_controller_path_imports_no_scipy_signal():
    """scipy.signal costs about 1 s of a controller's start-up; the live path designs its filters
    with rtexo.butterworth (the offline block pipeline still uses scipy's sosfilt)."""
    import subprocess
    import sys
    code = ("import sys, rtexo.service, rtexo.runtime, rtexo.master, rtexo.cli, rtexo.emg\n"
            "print(sorted(m for m in sys.modules if m.startswith(('scipy.signal', 'sim_plant'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", f"expected no scipy.signal / sim_plant module, loaded: {out.stdout.strip()}"


N_CAUSAL = 300


@pytest.fixture(scope="module")
def causal_input():
    rng = np.random.default_rng(11)
    # EMG-like: noise whose amplitude rises, both channels
    amp = np.linspace(0.01, 0.3, N_CAUSAL)
    return [(float(a * rng.normal()), float(0.8 * a * rng.normal())) for a in amp]


def _run_pipeline(cfg, samples):
    p = EmgPipeline(cfg.emg, JOINTS)
    return [(p.step(x), tuple(p.e), tuple(p.status)) for x in samples]


@settings(max_examples=60)
@given(k=st.integers(0, N_CAUSAL - 2),
       replacement=st.lists(st.tuples(st.floats(-3.2768, 3.2767), st.floats(-3.2768, 3.2767)),
                            min_size=1, max_size=N_CAUSAL))
def test_emg_pipeline_is_causal(cfg, causal_input, k, replacement):
    changed = list(causal_input)
    for j, x in enumerate(replacement):
        if k + 1 + j < N_CAUSAL:
            changed[k + 1 + j] = x
    a, b = _run_pipeline(cfg, causal_input), _run_pipeline(cfg, changed)
    assert a[: k + 1] == b[: k + 1]                  # bitwise: tau_e, e and status of samples 0..k


def test_emg_pipeline_output_depends_on_the_input(cfg, causal_input):
    # the causality test would pass for a pipeline that ignores its input: make sure it does not
    changed = list(causal_input)
    changed[200] = (2.0, 2.0)
    a, b = _run_pipeline(cfg, causal_input), _run_pipeline(cfg, changed)
    assert a[:200] == b[:200] and a[200][1] != b[200][1] and a[250] != b[250]


# ------------------------------------------------------------------------------------------------
# signal-quality monitor: each fault within two windows


@pytest.fixture(scope="module")
def synthetic_emg(cfg):
    from sim_plant.config import plant_config
    pc = plant_config(cfg)
    w = SyntheticWearer(pc, pc.wearer_section("synthetic"))
    return np.array([w.sample(k) for k in range(12000)])


def _statuses(cfg, raw):
    p = EmgPipeline(cfg.emg, JOINTS)
    out = []
    for row in raw:
        p.step((float(row[0]), float(row[1])))
        out.append(tuple(p.status))
    return np.array(out)


def _window(cfg):
    return int(round(cfg.emg.quality.window_s * cfg.emg.sample_rate))


def test_quality_ok_for_synthetic_emg(cfg, synthetic_emg):
    st_ = _statuses(cfg, synthetic_emg)
    assert _window(cfg) == 250
    assert (st_ == OK).all()                  # quiet phase (baseline noise) and rising activation alike


FAULTS = {
    "flat": (FLAT, lambda x: np.zeros_like(x)),
    "clipping": (CLIPPING, lambda x: np.full_like(x, 3.2767)),        # the EMG frame's rail
    "offset": (OFFSET, lambda x: x + 1.0),                             # 1 mV DC shift
}


@pytest.mark.parametrize("fault", sorted(FAULTS))
@pytest.mark.parametrize("onset", [0, 1000, 1100, 1249, 1250, 1251, 9999])
def test_quality_detects_fault_within_two_windows(cfg, synthetic_emg, fault, onset):
    code, corrupt = FAULTS[fault]
    raw = synthetic_emg.copy()
    raw[onset:] = corrupt(raw[onset:])
    st_ = _statuses(cfg, raw)
    n = _window(cfg)
    assert (st_[:onset] == OK).all()
    assert (st_[onset + 2 * n - 1:] == code).all(), _names(st_[onset + 2 * n - 1:])


def _names(codes) -> str:
    return ", ".join(sorted({emg.STATUS_NAMES[int(c)] for c in np.ravel(codes)}))


@pytest.mark.parametrize("mains_hz", [50.0, 60.0])
def test_quality_flags_hum_at_the_configured_mains_frequency_only(cfg, synthetic_emg, mains_hz):
    """0.05 mV of hum at the configured line frequency is flagged within two windows; the same hum
    at the other line frequency is not flagged as hum."""
    import msgspec
    n = _window(cfg)
    quality = msgspec.structs.replace(cfg.emg.quality, mains_hz=mains_hz)
    c = cfg.replace(emg=msgspec.structs.replace(cfg.emg, quality=quality))
    t = np.arange(len(synthetic_emg)) / cfg.emg.sample_rate
    for line_hz, flagged in ((mains_hz, True), (110.0 - mains_hz, False)):
        raw = synthetic_emg.copy()
        raw[1000:, 0] += 0.05 * np.sin(2 * np.pi * line_hz * t[1000:])
        st_ = _statuses(c, raw)
        assert (st_[:1000] == OK).all()
        if flagged:
            assert (st_[1000 + 2 * n - 1:, 0] == HUM).all(), _names(st_[1000 + 2 * n - 1:, 0])
            assert (st_[:, 1] == OK).all()
        else:
            assert not (st_[:, 0] == HUM).any()
