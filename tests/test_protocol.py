"""rtexo.protocol: the hot-path struct codecs against config/rtexo.dbc read by cantools, the frame
ids of the CANopen predefined connection set, SPEC section 4's resolutions, and robustness."""
from __future__ import annotations

import math

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rtexo import protocol as P


@pytest.fixture(scope="module")
def db():
    return cantools.database.load_file(str(P.DBC_PATH))


# DBC message -> (our encoder, our decoder, the signals in the codec's argument order)
STATE = (P.encode_state, P.decode_state, ("position", "velocity", "sync_counter"))
CMD = (P.encode_command, P.decode_command, ("target_torque", "controlword", "sync_counter"))
STATUS = (P.encode_status, P.decode_status, ("statusword", "torque_actual", "sync_counter", "mode_display"))
EMCY = (P.encode_emcy, P.decode_emcy, ("error_code", "error_register", "sync_counter", "detail"))
HEARTBEAT = (P.encode_heartbeat, P.decode_heartbeat, ("state",))
CODECS = {
    "NMT": (P.encode_nmt, P.decode_nmt, ("command", "node_id")),
    "SYNC": (P.encode_sync, P.decode_sync, ("counter",)),
    "EMCY_DRIVE1": EMCY, "EMCY_DRIVE2": EMCY, "EMCY_EMG": EMCY,
    "STATE_DRIVE1": STATE, "STATE_DRIVE2": STATE,
    "EMG_SAMPLE": (P.encode_emg, P.decode_emg, ("ch1", "ch2", "status", "sync_counter")),
    "STATUS_DRIVE1": STATUS, "STATUS_DRIVE2": STATUS,
    "CMD_DRIVE1": CMD, "CMD_DRIVE2": CMD,
    "HEARTBEAT_DRIVE1": HEARTBEAT, "HEARTBEAT_DRIVE2": HEARTBEAT, "HEARTBEAT_EMG": HEARTBEAT,
    "HEARTBEAT_CONTROLLER": HEARTBEAT,
}
NAMES = sorted(CODECS)


def _as_tuple(decoded):
    return decoded if isinstance(decoded, tuple) else (decoded,)


def _raw_range(sig):
    """The raw integers whose physical value lies in the signal's declared [min|max]."""
    lo = math.ceil(round(sig.minimum / sig.scale, 6))
    hi = math.floor(round(sig.maximum / sig.scale, 6))
    return lo, hi


def _draw_physical(data, msg, signal_names):
    """Values on each signal's grid (raw integer times scale), so no rounding tie is possible."""
    values = {}
    for name in signal_names:
        sig = msg.get_signal_by_name(name)
        raw = data.draw(st.integers(*_raw_range(sig)), label=name)
        values[name] = raw if sig.scale == 1 else raw * sig.scale
    return values


def test_every_dbc_message_has_a_codec_with_its_signals(db):
    assert sorted(m.name for m in db.messages) == NAMES
    for m in db.messages:
        assert sorted(s.name for s in m.signals) == sorted(CODECS[m.name][2]), m.name


@pytest.mark.parametrize("name", NAMES)
def test_frame_lengths_match_the_dbc(db, name):
    msg = db.get_message_by_name(name)
    enc, _, signals = CODECS[name]
    assert len(enc(*[0] * len(signals))) == msg.length


@settings(max_examples=400)
@given(data=st.data(), name=st.sampled_from(NAMES))
def test_codec_agrees_with_cantools_both_ways(db, data, name):
    msg = db.get_message_by_name(name)
    enc, dec, signals = CODECS[name]
    phys = _draw_physical(data, msg, signals)
    args = [phys[s] for s in signals]
    ours = enc(*args)
    theirs = msg.encode(phys, strict=False)
    assert ours == theirs, (name, phys)
    # our bytes decoded by cantools, and cantools' bytes decoded by us, give the physical values
    decoded_by_cantools = msg.decode(ours, decode_choices=False)
    decoded_by_us = _as_tuple(dec(theirs))
    for s, value, mine in zip(signals, args, decoded_by_us):
        assert decoded_by_cantools[s] == pytest.approx(value, rel=1e-12, abs=1e-12), s
        assert mine == pytest.approx(value, rel=1e-12, abs=1e-12), s
        if msg.get_signal_by_name(s).scale == 1:
            assert isinstance(mine, int) and mine == value, s


def test_a_known_state_frame_byte_by_byte(db):
    # position -1.234567 rad = -1234567 = 0xFFED2979, velocity -3.2 rad/s = -32000 = 0xFF8300 (24 bit),
    # counter 7: little-endian 79 29 ED FF | 00 83 FF | 07
    frame = P.encode_state(-1.234567, -3.2, 7)
    assert frame.hex() == "7929edff0083ff07"
    assert P.decode_state(frame) == pytest.approx((-1.234567, -3.2, 7), rel=1e-12)
    assert db.get_message_by_name("STATE_DRIVE1").decode(frame) == pytest.approx(
        {"position": -1.234567, "velocity": -3.2, "sync_counter": 7})


# ------------------------------------------------------------------------------------------------
# frame ids


def test_frame_ids_match_the_dbc(db):
    fid = {m.name: m.frame_id for m in db.messages}
    assert P.NMT_ID == fid["NMT"] == 0x000
    assert P.SYNC_ID == fid["SYNC"] == 0x080
    assert P.STATE_IDS == (fid["STATE_DRIVE1"], fid["STATE_DRIVE2"]) == (0x181, 0x182)
    assert P.CMD_IDS == (fid["CMD_DRIVE1"], fid["CMD_DRIVE2"]) == (0x201, 0x202)
    assert P.STATUS_IDS == (fid["STATUS_DRIVE1"], fid["STATUS_DRIVE2"]) == (0x281, 0x282)
    assert P.EMG_ID == fid["EMG_SAMPLE"] == 0x183
    assert tuple(P.EMCY_BASE + n for n in (*P.DRIVE_NODES, P.EMG_NODE)) == (
        fid["EMCY_DRIVE1"], fid["EMCY_DRIVE2"], fid["EMCY_EMG"])
    assert tuple(P.HEARTBEAT_BASE + n for n in (*P.DRIVE_NODES, P.EMG_NODE, P.CONTROLLER_NODE)) == (
        fid["HEARTBEAT_DRIVE1"], fid["HEARTBEAT_DRIVE2"], fid["HEARTBEAT_EMG"], fid["HEARTBEAT_CONTROLLER"])
    assert fid["HEARTBEAT_CONTROLLER"] == 0x77F


def test_frame_ids_are_unique_and_standard(db):
    ids = [m.frame_id for m in db.messages]
    assert len(set(ids)) == len(ids)
    assert all(0 <= i < 0x800 and not m.is_extended_frame for i, m in zip(ids, db.messages))


# ------------------------------------------------------------------------------------------------
# SPEC section 4: resolutions


def test_scales_in_code_match_the_dbc_and_meet_spec_resolution(db):
    state = db.get_message_by_name("STATE_DRIVE1")
    assert state.get_signal_by_name("position").scale == P.POSITION_SCALE <= 1e-5
    assert state.get_signal_by_name("velocity").scale == P.VELOCITY_SCALE <= 1e-4
    for msg, sig in (("CMD_DRIVE1", "target_torque"), ("STATUS_DRIVE1", "torque_actual")):
        assert db.get_message_by_name(msg).get_signal_by_name(sig).scale == P.TORQUE_SCALE <= 0.01
    assert db.get_message_by_name("EMG_SAMPLE").get_signal_by_name("ch1").scale == P.EMG_SCALE


@given(p=st.floats(-100.0, 100.0), v=st.floats(-800.0, 800.0), tau=st.floats(-300.0, 300.0),
       x=st.floats(-3.2, 3.2))
def test_round_trip_error_is_at_most_half_a_bit(p, v, tau, x):
    pp, vv, _ = P.decode_state(P.encode_state(p, v, 0))
    assert abs(pp - p) <= 0.5e-6 * (1 + 1e-9) and abs(pp - p) <= 1e-5
    assert abs(vv - v) <= 0.5e-4 * (1 + 1e-9)
    tt, _, _ = P.decode_command(P.encode_command(tau, 0, 0))
    assert abs(tt - tau) <= 0.005 * (1 + 1e-9)
    assert abs(P.decode_status(P.encode_status(0, tau, 0))[1] - tau) <= 0.005 * (1 + 1e-9)
    assert abs(P.quantize_emg(x) - x) <= 0.5e-4 * (1 + 1e-9)
    assert P.decode_emg(P.encode_emg(x, -x, 0, 0))[0] == P.quantize_emg(x)


# ------------------------------------------------------------------------------------------------
# robustness: wrong lengths, random bytes, out-of-range values

@settings(max_examples=300)
@given(data=st.binary(min_size=0, max_size=16), which=st.sampled_from(NAMES))
def test_decoders_never_raise_and_reject_wrong_lengths(db, data, which):
    msg = db.get_message_by_name(which)
    enc, dec, _ = CODECS[which]
    out = dec(data)
    if len(data) != msg.length:
        assert out is None
        return
    assert out is not None
    # any frame of the right length re-encodes to itself (heartbeat: bit 7 is the toggle bit)
    again = enc(*_as_tuple(out))
    assert again == (bytes((data[0] & 0x7F,)) if CODECS[which] is HEARTBEAT else data)


@given(excess=st.floats(1.0, 1e12), sign=st.sampled_from((-1.0, 1.0)))
def test_encoders_saturate_instead_of_wrapping(excess, sign):
    lo_p, hi_p = -2147.483648, 2147.483647
    lo_v, hi_v = -838.8608, 838.8607
    lo_t, hi_t = -327.68, 327.67
    lo_e, hi_e = -3.2768, 3.2767
    pick = (lambda lo, hi: hi) if sign > 0 else (lambda lo, hi: lo)
    p, v, c = P.decode_state(P.encode_state(sign * (hi_p + excess), sign * (hi_v + excess), 5))
    assert p == pytest.approx(pick(lo_p, hi_p), abs=1e-9) and v == pytest.approx(pick(lo_v, hi_v), abs=1e-9)
    assert c == 5
    t, cw, _ = P.decode_command(P.encode_command(sign * (hi_t + excess), 0x000F, 9))
    assert t == pytest.approx(pick(lo_t, hi_t), abs=1e-9) and cw == 0x000F
    a, b, _, _ = P.decode_emg(P.encode_emg(sign * (hi_e + excess), -sign * (hi_e + excess), 0, 0))
    assert a == pytest.approx(pick(lo_e, hi_e), abs=1e-12) and b == pytest.approx(pick(hi_e, lo_e), abs=1e-12)
    assert P.decode_status(P.encode_status(0, sign * (hi_t + excess), 0))[1] == pytest.approx(pick(lo_t, hi_t))


@given(k=st.integers(0, 10 ** 9))
def test_sync_counters_wrap_modulo_256(k):
    # the counter (unlike a physical value) is k mod 256 by definition
    assert P.decode_sync(P.encode_sync(k)) == k % 256
    assert P.decode_state(P.encode_state(0.0, 0.0, k))[2] == k % 256
    assert P.decode_command(P.encode_command(0.0, 0, k))[2] == k % 256


def test_encode_status_saturates_an_out_of_range_mode():
    frame = P.encode_status(0x0237, 1.0, 3, mode=200)
    assert P.decode_status(frame)[3] == 127
