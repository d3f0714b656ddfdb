"""The emulated CANopen devices (sim_plant.canopen_device, cia402_device, emg_device) against the
``canopen`` package as an independent master over python-can's virtual bus, and clockless where
time matters (the device has no clock: the test is its clock)."""
from __future__ import annotations

import dataclasses
import itertools
import math
import struct
import time

import canopen
import pytest
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from canopen_host import DeviceHost, barrier, wait_for
from rtexo import cia402
from rtexo.cia402 import DriveState
from rtexo.fieldbus import cia301 as c3
from rtexo.fieldbus.od import FieldbusConfigError, load_od, packaged_eds
from rtexo.fieldbus.pdo import PdoCodec, PdoEntry, pack_entry, unpack_entry
from sim_plant.cia402_device import Cia402Drive, DriveLimits
from sim_plant.emg_device import EmgAmplifier

DRIVE_EDS = packaged_eds("rtexo-cia402-drive")
EMG_EDS = packaged_eds("rtexo-emg-amplifier")
MASTER = 127
# the paper's drives (config/paper.yaml: T_i, quick stop damping, timeouts); the bus tests give the
# command timeout seconds of slack because a test thread may stall for tens of ms on this host
ELBOW = DriveLimits(torque_limit_nm=15.0, quick_stop_damping=15.0, command_timeout_s=0.1,
                    quick_stop_max_s=0.3, standstill_velocity=0.02)
SHOULDER = dataclasses.replace(ELBOW, torque_limit_nm=200.0, quick_stop_damping=200.0)
SHOULDER_PARAMETERS = {(0x6091, 1): 160, (0x6076, 0): 625}     # 160:1, 625 mNm
_channels = itertools.count()


# -- a bench: two drives and the EMG amplifier hosted on a virtual bus, canopen as the master ----
class Bench:
    def __init__(self, name: str, power: bool = True):
        channel = f"rtexo-canopen-{name}-{next(_channels)}"
        slack = dataclasses.replace
        self.drive1 = Cia402Drive(load_od(DRIVE_EDS, 1), 1, slack(SHOULDER, command_timeout_s=5.0),
                                  SHOULDER_PARAMETERS)
        self.drive2 = Cia402Drive(load_od(DRIVE_EDS, 2), 2, slack(ELBOW, command_timeout_s=5.0))
        self.emg = EmgAmplifier(load_od(EMG_EDS, 3), 3)
        self.network = canopen.Network()
        self.network.NOTIFIER_CYCLE = 0.02                  # a quick disconnect at teardown
        self.network.connect(interface="virtual", channel=channel)
        self.nodes = {n: self.network.add_node(n, str(eds))
                      for n, eds in ((1, DRIVE_EDS), (2, DRIVE_EDS), (3, EMG_EDS))}
        self.host = DeviceHost(channel, [self.drive1, self.drive2, self.emg]).__enter__()
        if power:
            for d in (self.drive1, self.drive2, self.emg):
                self.host.power_on(d)

    def close(self) -> None:
        self.host.__exit__()
        self.network.disconnect()


@pytest.fixture
def bench(request):
    b = Bench(request.node.name)
    yield b
    b.close()


def abort_code(fn) -> int:
    with pytest.raises(SdoAbortedError) as e:
        fn()
    return e.value.code


# -- clockless helpers: SDO frames straight into a device ------------------------------------------
def sdo(dev, request: bytes) -> bytes:
    out = [d for c, d in dev.on_frame(0x600 + dev.node_id, request) if c == 0x580 + dev.node_id]
    assert len(out) == 1
    return out[0]


def write(dev, index: int, sub: int, value: int, fmt: str) -> int:
    """Expedited download -> 0 or the abort code."""
    data = struct.pack("<" + fmt, value)
    r = sdo(dev, bytes((0x23 | (4 - len(data)) << 2, index & 0xFF, index >> 8, sub)) + data.ljust(4, b"\0"))
    return struct.unpack_from("<I", r, 4)[0] if r[0] == 0x80 else 0


def read(dev, index: int, sub: int, fmt: str):
    r = sdo(dev, bytes((0x40, index & 0xFF, index >> 8, sub, 0, 0, 0, 0)))
    assert r[0] & 0xE3 == 0x43, f"abort 0x{struct.unpack_from('<I', r, 4)[0]:08X}"
    return struct.unpack_from("<" + fmt, r, 4)[0]


def drive(limits=ELBOW, node_id=2) -> Cia402Drive:
    d = Cia402Drive(load_od(DRIVE_EDS, node_id), node_id, limits)
    d.power_on()
    return d


def enable(d: Cia402Drive) -> None:
    for cw in (cia402.CW_SHUTDOWN, cia402.CW_SWITCH_ON, cia402.CW_ENABLE_OPERATION):
        assert write(d, 0x6040, 0, cw, "H") == 0
    assert d.state == DriveState.OPERATION_ENABLED


def emcy_codes(frames, node_id=2) -> list[int]:
    return [c3.decode_emcy(data)[0] for c, data in frames if c == 0x80 + node_id]


# == the canopen package as the master ============================================================
def test_scanner_finds_every_node_after_its_boot_up(bench):
    for n in (1, 2, 3):
        assert bench.host.wait_frame(0x700 + n, b"\x00")
    bench.network.scanner.search()
    assert wait_for(lambda: {1, 2, 3} <= set(bench.network.scanner.nodes))


def test_identity_profile_and_a_segmented_upload(bench):
    d, e = bench.nodes[2], bench.nodes[3]
    assert d.sdo[0x1000].raw == 0x00020192                  # CiA 402, servo drive
    assert e.sdo[0x1000].raw == 0
    identity = [d.sdo[0x1018][s].raw for s in (1, 2, 3, 4)]
    assert identity == [0x5254584F, 0x00000402, 0x00010000, 2]
    assert [e.sdo[0x1018][s].raw for s in (1, 2, 4)] == [0x5254584F, 0x00000301, 3]
    assert d.sdo[0x6041].raw == cia402.statusword(DriveState.SWITCH_ON_DISABLED) == 0x0240
    assert d.sdo[0x6502].raw == 1 << 9                      # cyclic synchronous torque
    assert d.sdo[0x1008].raw == "rtexo emulated CiA 402 drive"   # 28 bytes: segmented
    assert e.sdo[0x2000][0].raw == 4


def test_mode_written_is_displayed_and_unsupported_modes_are_refused(bench):
    d = bench.nodes[2]
    assert d.sdo[0x6061].raw == 0
    d.sdo[0x6060].raw = 10
    assert d.sdo[0x6061].raw == 10
    assert abort_code(lambda: d.sdo[0x6060].__setattr__("raw", 3)) == c3.SDO_ABORT_VALUE
    assert d.sdo[0x6061].raw == 10


def test_cia402_state_machine_over_sdo(bench):
    node, dev = bench.nodes[2], bench.drive2

    def command(cw: int, expected: DriveState) -> None:
        node.sdo[0x6040].raw = cw
        sw = node.sdo[0x6041].raw
        assert cia402.state_from_statusword(sw) == expected, f"cw 0x{cw:04X} -> sw 0x{sw:04X}"

    command(cia402.CW_SHUTDOWN, DriveState.READY_TO_SWITCH_ON)
    command(cia402.CW_SWITCH_ON, DriveState.SWITCHED_ON)
    command(cia402.CW_ENABLE_OPERATION, DriveState.OPERATION_ENABLED)
    with bench.host.lock:
        dev.set_joint_state(0.2, 1.0)                       # moving: the quick stop damps
    command(cia402.CW_QUICK_STOP, DriveState.QUICK_STOP_ACTIVE)
    with bench.host.lock:
        assert dev.applied_torque == pytest.approx(-15.0)   # -b v = -15, at T_2 = 15
        dev.set_joint_state(0.2, 0.0)                       # standstill: done, brake on
    assert cia402.state_from_statusword(node.sdo[0x6041].raw) == DriveState.SWITCH_ON_DISABLED
    bench.host.run(lambda: dev.fault(0x5000))               # the plant's fault schedule
    assert wait_for(lambda: any(e.code == 0x5000 for e in node.emcy.log))
    assert cia402.state_from_statusword(node.sdo[0x6041].raw) == DriveState.FAULT
    assert node.sdo[0x603F].raw == 0x5000
    command(cia402.CW_FAULT_RESET, DriveState.SWITCH_ON_DISABLED)
    assert wait_for(lambda: node.emcy.log[-1].code == 0 and not node.emcy.active)
    assert node.sdo[0x603F].raw == 0 and node.sdo[0x1001].raw == 0


def test_pdo_remap_with_canopen_then_torque_through_the_new_mapping(bench):
    node, dev = bench.nodes[2], bench.drive2
    node.tpdo.read()
    node.rpdo.read()
    assert [v.index for v in node.tpdo[1].map] == [0x6041, 0x6061, 0x6077]   # the EDS default
    tp1, tp2, rp1 = node.tpdo[1], node.tpdo[2], node.rpdo[1]
    tp1.clear()
    tp1.add_variable(0x6041)
    tp1.add_variable(0x6064)
    tp2.clear()
    tp2.add_variable(0x6077)
    tp2.add_variable(0x606C)
    rp1.clear()
    rp1.add_variable(0x6071)
    rp1.add_variable(0x6060)
    rp1.add_variable(0x6040)
    for p in (tp1, tp2, rp1):
        p.trans_type = 1
        p.enabled = True
    node.tpdo.save()
    node.rpdo.save()
    assert node.sdo[0x1A00][2].raw == 0x60640020 and node.sdo[0x1600][0].raw == 3
    node.tpdo.read()                                        # the device kept what was written
    assert [(v.index, v.length) for v in node.tpdo[1].map] == [(0x6041, 16), (0x6064, 32)]
    node.nmt.state = "OPERATIONAL"
    per_rad = 16384 * 100 / (2 * math.pi)                   # 0x608F x 0x6091 per radian

    def cycle(q: float, dq: float) -> None:
        with bench.host.lock:
            dev.set_joint_state(q, dq)
        tp1.is_received = tp2.is_received = False
        bench.network.sync.transmit()
        assert wait_for(lambda: tp1.is_received and tp2.is_received)

    cycle(0.5, -0.25)
    assert tp1["Position actual value"].raw == round(0.5 * per_rad)
    assert tp2["Velocity actual value"].raw == round(-0.25 * per_rad)
    for cw, state in ((cia402.CW_SHUTDOWN, DriveState.READY_TO_SWITCH_ON),
                      (cia402.CW_SWITCH_ON, DriveState.SWITCHED_ON),
                      (cia402.CW_ENABLE_OPERATION, DriveState.OPERATION_ENABLED)):
        rp1["Controlword"].raw = cw
        rp1["Modes of operation"].raw = 10
        rp1["Target torque"].raw = 0
        rp1.transmit()
        cycle(0.5, 0.0)                                     # applied at this SYNC, seen next
        cycle(0.5, 0.0)
        assert cia402.state_from_statusword(tp1["Statusword"].raw) == state
    rp1["Target torque"].raw = 1000                         # 1000 per mille of 75 mNm x 100
    rp1.transmit()
    barrier(node)
    with bench.host.lock:
        assert dev.applied_torque == 0.0                    # synchronous: not before the SYNC
    cycle(0.5, 0.0)
    with bench.host.lock:
        assert dev.applied_torque == pytest.approx(7.5)
    cycle(0.5, 0.0)
    assert tp2["Torque actual value"].raw == 1000
    rp1["Target torque"].raw = 4000                         # 30 Nm asked, T_2 = 15 Nm holds
    rp1.transmit()
    cycle(0.5, 0.0)
    cycle(0.5, 0.0)
    assert tp2["Torque actual value"].raw == 2000
    with bench.host.lock:
        assert dev.applied_torque == 15.0


def test_shoulder_drive_parameters_scale_torque_to_the_paper_limit(bench):
    node, dev = bench.nodes[1], bench.drive1
    assert node.sdo[0x6091][1].raw == 160 and node.sdo[0x6076].raw == 625
    node.sdo[0x6060].raw = 10
    for cw in (cia402.CW_SHUTDOWN, cia402.CW_SWITCH_ON, cia402.CW_ENABLE_OPERATION):
        node.sdo[0x6040].raw = cw
    node.sdo[0x6071].raw = 2000                             # 2 x 625 mNm x 160 = T_1
    with bench.host.lock:
        assert dev.applied_torque == pytest.approx(200.0)
    node.sdo[0x6071].raw = 2400
    assert node.sdo[0x6077].raw == 2000                     # clamped at T_1 = 200 Nm
    node.sdo[0x6072].raw = 1000                             # max torque 100 Nm now binds
    with bench.host.lock:
        assert dev.applied_torque == pytest.approx(100.0)


ABORT_CASES = [
    ("object missing", lambda n: n.sdo.upload(0x1234, 0), c3.SDO_ABORT_NO_OBJECT),
    ("sub-index missing", lambda n: n.sdo.upload(0x1018, 9), c3.SDO_ABORT_NO_SUBINDEX),
    ("TPDO comm sub 4 (reserved)", lambda n: n.sdo.upload(0x1800, 4), c3.SDO_ABORT_NO_SUBINDEX),
    ("read-only", lambda n: n.sdo.download(0x1000, 0, b"\0\0\0\0"), c3.SDO_ABORT_READ_ONLY),
    ("read-only statusword", lambda n: n.sdo.download(0x6041, 0, b"\0\0"), c3.SDO_ABORT_READ_ONLY),
    ("length", lambda n: n.sdo.download(0x6040, 0, b"\x06"), c3.SDO_ABORT_LENGTH),
    ("segmented length", lambda n: n.sdo.download(0x2F00, 0, bytes(6)), c3.SDO_ABORT_LENGTH),
    ("above HighLimit", lambda n: n.sdo.download(0x6007, 0, struct.pack("<h", 4)), c3.SDO_ABORT_VALUE_HIGH),
    ("below LowLimit", lambda n: n.sdo.download(0x6007, 0, struct.pack("<h", -1)), c3.SDO_ABORT_VALUE_LOW),
    ("unsupported mode", lambda n: n.sdo.download(0x6060, 0, b"\x01"), c3.SDO_ABORT_VALUE),
    ("SYNC overflow 1", lambda n: n.sdo.download(0x1019, 0, b"\x01"), c3.SDO_ABORT_VALUE),
    ("history sub 0 != 0", lambda n: n.sdo.download(0x1003, 0, b"\x02"), c3.SDO_ABORT_VALUE),
    ("history beyond its errors", lambda n: n.sdo.upload(0x1003, 1), c3.SDO_ABORT_NO_DATA),
    ("mapping while the PDO is valid", lambda n: n.sdo.download(0x1A00, 1, struct.pack("<I", 0x60640020)),
     c3.SDO_ABORT_UNSUPPORTED_ACCESS),
    ("mapping count while valid", lambda n: n.sdo.download(0x1600, 0, b"\x00"), c3.SDO_ABORT_UNSUPPORTED_ACCESS),
    ("COB-ID change while valid", lambda n: n.sdo.download(0x1800, 1, struct.pack("<I", 0x40000190)),
     c3.SDO_ABORT_VALUE),
    ("restricted CAN-ID", lambda n: (n.sdo.download(0x1800, 1, struct.pack("<I", 0xC0000182)),
                                     n.sdo.download(0x1800, 1, struct.pack("<I", 0x40000702))), c3.SDO_ABORT_VALUE),
    ("enable an empty PDO", lambda n: n.sdo.download(0x1802, 1, struct.pack("<I", 0x40000382)), c3.SDO_ABORT_VALUE),
    ("29-bit COB-ID", lambda n: n.sdo.download(0x1802, 1, struct.pack("<I", 0xE0000382)), c3.SDO_ABORT_VALUE),
    ("reserved transmission type", lambda n: n.sdo.download(0x1800, 2, b"\xFC"), c3.SDO_ABORT_VALUE),
    ("inhibit time while valid", lambda n: n.sdo.download(0x1800, 3, b"\x0A\x00"), c3.SDO_ABORT_VALUE),
    ("block upload", lambda n: n.sdo.open(0x1008, 0, "rb", block_transfer=True).read(), c3.SDO_ABORT_COMMAND),
]


@pytest.mark.parametrize("what, access, code", ABORT_CASES, ids=[c[0] for c in ABORT_CASES])
def test_sdo_abort_codes(bench, what, access, code):
    assert abort_code(lambda: access(bench.nodes[2])) == code


MAPPING_CASES = [
    ("entry while sub 0 != 0", 0x1A02, [(1, 0x60640020)], c3.SDO_ABORT_UNSUPPORTED_ACCESS, True),
    ("not mappable (0x1000)", 0x1A02, [(0, 0), (1, 0x10000020)], c3.SDO_ABORT_NOT_MAPPABLE, False),
    ("read-only object in an RPDO", 0x1602, [(0, 0), (1, 0x60410010)], c3.SDO_ABORT_NOT_MAPPABLE, False),
    ("length other than the object's", 0x1A02, [(0, 0), (1, 0x60640010)], c3.SDO_ABORT_NOT_MAPPABLE, False),
    ("object missing", 0x1A02, [(0, 0), (1, 0x20000010)], c3.SDO_ABORT_NO_OBJECT, False),
    ("72 bits", 0x1A02, [(0, 0), (1, 0x60640020), (2, 0x606C0020), (3, 0x60610008), (0, 3)],
     c3.SDO_ABORT_PDO_LENGTH, False),
    ("9 entries", 0x1A02, [(0, 9)], c3.SDO_ABORT_PDO_LENGTH, False),
]


@pytest.mark.parametrize("what, mapping, writes, code, first_count", MAPPING_CASES, ids=[c[0] for c in MAPPING_CASES])
def test_mapping_abort_codes(bench, what, mapping, writes, code, first_count):
    """PDO 3 is invalid in the EDS; the last write of each case is refused with ``code``."""
    n = bench.nodes[2]
    if first_count:
        n.sdo.download(mapping, 1, struct.pack("<I", 0x60410010))
        n.sdo.download(mapping, 0, b"\x01")
    *ok, (sub, value) = writes
    for s, v in ok:
        n.sdo.download(mapping, s, struct.pack("<B" if s == 0 else "<I", v))
    assert abort_code(lambda: n.sdo.download(mapping, sub, struct.pack("<B" if sub == 0 else "<I", value))) == code


def test_pdo_parameters_are_refused_outside_pre_operational_and_sdo_is_silent_when_stopped(bench):
    n = bench.nodes[2]
    n.nmt.state = "OPERATIONAL"                             # the host keeps the frames' order
    for index, sub, data in ((0x1800, 2, b"\x01"), (0x1A00, 0, b"\x00"), (0x1600, 1, bytes(4)),
                             (0x1400, 1, struct.pack("<I", 0x80000202))):
        assert abort_code(lambda: n.sdo.download(index, sub, data)) == c3.SDO_ABORT_DEVICE_STATE
    assert n.sdo[0x1800][2].raw == 1                        # reading is fine
    n.nmt.state = "STOPPED"
    with pytest.raises(SdoCommunicationError):
        n.sdo.upload(0x1000, 0)
    n.nmt.state = "PRE-OPERATIONAL"
    n.sdo.download(0x1800, 2, b"\x05")
    assert n.sdo[0x1800][2].raw == 5


def test_heartbeat_producer_period_and_state(bench):
    n = bench.nodes[3]
    n.sdo[0x1017].raw = 50
    t0 = time.monotonic()
    time.sleep(0.6)
    n.nmt.state = "OPERATIONAL"
    time.sleep(0.3)
    beats = bench.host.frames(0x703, since=t0)
    states = [d[0] for _, d in beats]
    assert 10 <= len(beats) <= 19                           # 0.9 s / 50 ms; a host stall loses beats
    gaps = sorted(b[0] - a[0] for a, b in zip(beats, beats[1:]))
    assert 0.040 <= gaps[len(gaps) // 2] <= 0.060
    assert states[0] == 0x7F and states[-1] == 0x05


def test_heartbeat_lost_while_enabled_faults_with_emcy_and_history(bench):
    node, dev = bench.nodes[2], bench.drive2
    node.sdo[0x1016][1].raw = MASTER << 16 | 250            # the master's heartbeat, 250 ms
    hb = bench.network.send_periodic(0x700 + MASTER, b"\x05", 0.02)
    for cw in (cia402.CW_SHUTDOWN, cia402.CW_SWITCH_ON, cia402.CW_ENABLE_OPERATION):
        node.sdo[0x6040].raw = cw
    time.sleep(0.3)
    assert not node.emcy.log                                # heartbeats flowing: no error
    hb.stop()
    assert wait_for(lambda: node.emcy.log, timeout=2.0)
    e = node.emcy.log[0]
    assert (e.code, e.register) == (0x8130, 0x11)           # generic + communication
    assert cia402.state_from_statusword(node.sdo[0x6041].raw) == DriveState.FAULT   # 0x6007 = 1
    assert node.sdo[0x1001].raw == 0x11
    assert (node.sdo[0x1003][0].raw, node.sdo[0x1003][1].raw) == (1, 0x8130)
    node.sdo[0x1003][0].raw = 0                             # clear the history
    assert node.sdo[0x1003][0].raw == 0
    assert abort_code(lambda: node.sdo.upload(0x1003, 1)) == c3.SDO_ABORT_NO_DATA
    hb = bench.network.send_periodic(0x700 + MASTER, b"\x05", 0.02)
    time.sleep(0.1)
    barrier(node)
    assert len(node.emcy.log) == 1                          # the fault stays latched
    node.sdo[0x6040].raw = cia402.CW_FAULT_RESET
    assert wait_for(lambda: len(node.emcy.log) == 2 and node.emcy.log[1].code == 0)
    assert not node.emcy.active and node.sdo[0x1001].raw == 0
    hb.stop()


def test_heartbeat_lost_while_disabled_is_one_emcy_and_nothing_moves(bench):
    node = bench.nodes[2]
    node.sdo[0x1016][2].raw = MASTER << 16 | 250
    hb = bench.network.send_periodic(0x700 + MASTER, b"\x05", 0.02)
    time.sleep(0.1)
    hb.stop()
    assert wait_for(lambda: node.emcy.log)
    time.sleep(0.2)
    assert [e.code for e in node.emcy.log] == [0x8130]
    assert cia402.state_from_statusword(node.sdo[0x6041].raw) == DriveState.SWITCH_ON_DISABLED
    hb = bench.network.send_periodic(0x700 + MASTER, b"\x05", 0.02)
    assert wait_for(lambda: len(node.emcy.log) == 2)        # the error is gone: EMCY 0x0000
    assert node.emcy.log[1].code == 0 and node.sdo[0x1001].raw == 0
    hb.stop()


def test_time_and_sync_give_the_master_cycle_even_after_missed_syncs(bench):
    node, dev = bench.nodes[2], bench.drive2
    t0 = 1_325_376_000_000_000                              # 2026-01-01 in us since 1984-01-01
    node.sdo[0x1019].raw = 240                              # before 0x1006 (CiA 301 7.5.2.22)
    node.sdo[0x1006].raw = 1000
    assert abort_code(lambda: node.sdo.download(0x1019, 0, b"\x10")) == c3.SDO_ABORT_DEVICE_STATE
    node.sdo[0x2F00].raw = t0                               # UNSIGNED64: a segmented download
    assert node.sdo[0x2F00].raw == t0

    def sync(k: int) -> None:
        bench.network.sync.transmit(k % 240 + 1)

    def cycle() -> int | None:
        barrier(node)
        with bench.host.lock:
            return dev.cycle

    sync(4000)
    assert cycle() is None                                  # no TIME yet
    k = 4500                                                # canopen's own TIME producer
    bench.network.time.transmit(c3.CANOPEN_EPOCH_UNIX_S + (t0 + k * 1000) / 1e6)
    sync(k)
    assert cycle() == k
    sync(k + 1)
    assert cycle() == k + 1
    sync(k + 5)                                             # k+2..k+4 missed
    assert cycle() == k + 5
    sync(k + 240 + 7)                                       # the counter wrapped past 240
    assert cycle() == k + 7                                 # (a gap of 242 is 2 to a counter)
    node.sdo[0x2F00].raw = t0 + 600                         # cycle 0 at 0.6 ms past a millisecond
    k = 123_457                                             # our encoder: TIME truncates 0.6 ms
    bench.network.send_message(c3.TIME_ID, c3.encode_time_us(t0 + 600 + k * 1000))
    sync(k)
    assert cycle() == k                                     # ceil, not round (k - 0.6 -> k)


def test_a_device_that_boots_late_learns_the_cycle_from_time():
    late = Bench("late-boot", power=False)
    try:
        t0, node, dev = 1_000_000_000, late.nodes[1], late.drive1
        for k in range(3):                                  # SYNCs before the device is on
            late.network.sync.transmit()
        late.host.power_on(dev)
        node.sdo[0x1006].raw = 2000                         # a 2 ms cycle
        node.sdo[0x2F00].raw = t0
        for k in range(3, 10):
            if k == 7:
                late.network.send_message(c3.TIME_ID, c3.encode_time_us(t0 + k * 2000))
            late.network.sync.transmit()
        barrier(node)
        with late.host.lock:
            assert dev.cycle == 9                           # TIME at 7, then SYNCs 8 and 9
    finally:
        late.close()


def test_nmt_reset_communication_and_reset_node(bench):
    node = bench.nodes[2]
    node.sdo[0x1017].raw = 500
    node.sdo[0x6007].raw = 2
    t = time.monotonic()
    node.nmt.send_command(c3.NMT_RESET_COMMUNICATION)
    assert bench.host.wait_frame(0x702, b"\x00", since=t)
    assert node.sdo[0x1017].raw == 0                        # communication objects restored
    assert node.sdo[0x6007].raw == 2                        # the application kept its value
    t = time.monotonic()
    node.nmt.send_command(c3.NMT_RESET_NODE)
    assert bench.host.wait_frame(0x702, b"\x00", since=t)
    assert node.sdo[0x6007].raw == 1                        # EDS default again
    assert not bench.host.frames(0x701, since=t)            # only node 2 was addressed


def test_emg_samples_travel_in_the_tpdo(bench):
    node, emg = bench.nodes[3], bench.emg
    node.tpdo.read()
    node.nmt.state = "OPERATIONAL"
    tp = node.tpdo[1]
    for values, lead_off in (((0.5, -1.25), 0b10), ((-4.0, 0.0001), 0)):
        with bench.host.lock:
            emg.set_samples(values, lead_off)
        tp.is_received = False
        bench.network.sync.transmit()
        assert wait_for(lambda: tp.is_received)
        got = [tp[i].raw for i in range(3)]
        assert got[:2] == [max(-32768, round(v / 1e-4)) for v in values]
        assert got[2] == (lead_off | (0b10000 if values[0] < -3.2768 else 0))


# == clockless: the device is stepped by the test =================================================
def test_quick_stop_is_bounded_damping_then_the_brake():
    d = drive(dataclasses.replace(ELBOW, quick_stop_damping=20.0))
    assert write(d, 0x6060, 0, 10, "b") == 0
    enable(d)
    d.set_joint_state(0.0, 1.0)
    assert write(d, 0x6040, 0, cia402.CW_QUICK_STOP, "H") == 0
    assert d.state == DriveState.QUICK_STOP_ACTIVE and not d.braked
    assert d.applied_torque == -15.0                        # |b v| = 20 > T_2: bounded
    d.set_joint_state(0.0, 0.5)
    assert d.applied_torque == -10.0
    for _ in range(299):
        d.advance(0.001)
    assert d.state == DriveState.QUICK_STOP_ACTIVE
    d.advance(0.001)                                        # quick_stop_max_s: brake
    assert d.state == DriveState.SWITCH_ON_DISABLED and d.braked and d.applied_torque == 0.0


def test_quick_stop_option_0_disables_at_once():
    d = drive()
    assert write(d, 0x605A, 0, 0, "h") == 0
    enable(d)
    d.set_joint_state(0.0, 1.0)
    write(d, 0x6040, 0, cia402.CW_QUICK_STOP, "H")
    assert d.state == DriveState.SWITCH_ON_DISABLED and d.braked


def test_no_torque_without_cyclic_synchronous_torque_mode():
    d = drive()
    enable(d)
    write(d, 0x6071, 0, 1000, "h")
    assert d.applied_torque == 0.0 and d.braked             # mode 0: no mode
    write(d, 0x6060, 0, 10, "b")
    assert d.applied_torque == 7.5 and not d.braked


def operational_with_heartbeat(d: Cia402Drive, option: int, node_id=2) -> list:
    assert write(d, 0x1016, 1, MASTER << 16 | 50, "I") == 0
    assert write(d, 0x6007, 0, option, "h") == 0
    write(d, 0x6060, 0, 10, "b")
    d.on_frame(0, c3.encode_nmt(c3.NMT_START, node_id))
    d.on_frame(0x700 + MASTER, b"\x05")
    enable(d)
    d.set_joint_state(0.0, 1.0)
    frames = []
    for _ in range(60):
        d.on_frame(0x202, struct.pack("<Hh", cia402.CW_ENABLE_OPERATION, 0))   # the RPDO goes on
        frames += d.advance(0.001)
    return frames


@pytest.mark.parametrize("option, state", [(0, DriveState.OPERATION_ENABLED), (1, DriveState.FAULT_REACTION_ACTIVE),
                                           (2, DriveState.SWITCH_ON_DISABLED), (3, DriveState.QUICK_STOP_ACTIVE)])
def test_heartbeat_lost_reaction_follows_0x6007(option, state):
    d = drive()
    frames = operational_with_heartbeat(d, option)
    assert emcy_codes(frames) == [0x8130]
    assert d.state == state
    if state in (DriveState.FAULT_REACTION_ACTIVE, DriveState.QUICK_STOP_ACTIVE):
        assert d.applied_torque == -15.0                    # damping on the drive's own velocity
        d.set_joint_state(0.0, 0.0)
        d.advance(0.001)
        assert d.state == (DriveState.FAULT if option == 1 else DriveState.SWITCH_ON_DISABLED)


def test_command_timeout_is_emcy_8250_and_the_fault_reaction():
    d = drive()
    write(d, 0x6060, 0, 10, "b")
    d.on_frame(0, c3.encode_nmt(c3.NMT_START, 0))
    enable(d)
    d.set_joint_state(0.0, 0.0)
    frames = []
    for _ in range(100):                                    # RPDOs keep it enabled
        d.on_frame(0x202, struct.pack("<Hh", cia402.CW_ENABLE_OPERATION, 100))
        frames += d.on_sync() + d.advance(0.001)
    assert d.state == DriveState.OPERATION_ENABLED and not emcy_codes(frames)
    for _ in range(99):
        frames += d.on_sync() + d.advance(0.001)
    assert d.state == DriveState.OPERATION_ENABLED          # 100 ms since the last RPDO: not yet
    frames += d.on_sync() + d.advance(0.001)
    assert emcy_codes(frames) == [0x8250]
    assert d.state == DriveState.FAULT and d.get(0x603F) == 0x8250   # at standstill: done


def test_non_finite_encoder_reading_faults_and_holds_the_position():
    d = drive()
    write(d, 0x6060, 0, 10, "b")
    enable(d)
    d.set_joint_state(0.25, 0.0)
    held = d.get(0x6064)
    d.set_joint_state(math.nan, math.nan)
    assert d.state == DriveState.FAULT and d.get(0x603F) == 0x7305
    assert d.get(0x6064) == held == round(0.25 * 16384 * 100 / (2 * math.pi))
    assert emcy_codes(d.advance(0.001)) == [0x7305]


def test_rpdo_of_the_wrong_length_is_not_processed():
    d = drive()
    d.on_frame(0, c3.encode_nmt(c3.NMT_START, 0))
    frames = d.on_frame(0x202, b"\x06")
    d.on_sync()
    assert emcy_codes(frames) == [0x8210] and d.state == DriveState.SWITCH_ON_DISABLED
    frames = d.on_frame(0x202, struct.pack("<Hh", cia402.CW_SHUTDOWN, 0))
    d.on_sync()
    assert emcy_codes(frames) == [0] and d.state == DriveState.READY_TO_SWITCH_ON


def test_tpdo_transmission_types_and_sync_start_value():
    d = drive()
    assert write(d, 0x1019, 0, 10, "B") == 0
    # TPDO1: every 3rd SYNC from the SYNC counted 4; TPDO2: on change at SYNC (type 0)
    assert write(d, 0x1800, 1, 0xC0000182, "I") == 0
    assert write(d, 0x1800, 2, 3, "B") == 0
    assert write(d, 0x1800, 6, 4, "B") == 0
    assert write(d, 0x1800, 1, 0x40000182, "I") == 0
    assert write(d, 0x1801, 2, 0, "B") == 0
    d.on_frame(0, c3.encode_nmt(c3.NMT_START, 0))
    sent = {0x182: [], 0x282: []}
    for counter in range(1, 13):
        if counter == 8:
            d.set_joint_state(0.1, 0.0)                     # TPDO2's data changes
        for c, _ in d.on_sync(counter):
            sent[c].append(counter)
    assert sent[0x182] == [4, 7, 10]
    assert sent[0x282] == [1, 8]


def test_event_driven_tpdo_inhibit_time_and_event_timer():
    d = drive()
    for sub, value, fmt in ((1, 0xC0000182, "I"), (2, 255, "B"), (3, 50, "H"), (5, 20, "H"), (1, 0x40000182, "I")):
        assert write(d, 0x1800, sub, value, fmt) == 0       # inhibit 5 ms, event timer 20 ms
    d.on_frame(0, c3.encode_nmt(c3.NMT_START, 0))
    times = []
    for ms in range(1, 61):
        if ms in (2, 4, 40):
            write(d, 0x6040, 0, {2: 6, 4: 7, 40: 0}[ms], "H")   # statusword changes
        if any(c == 0x182 for c, _ in d.advance(0.001)):
            times.append(ms)
    # first at once; the change at 2 waits out the inhibit time to 6 (with 4's); the event timer
    # 20 ms later; 40's change at once (the inhibit time long over), the event timer again at 60
    assert times == [1, 6, 26, 40, 60]


def test_reset_node_restores_every_default_and_boots_up():
    d = drive()
    write(d, 0x6007, 0, 3, "h")
    write(d, 0x1017, 0, 100, "H")
    enable(d)
    frames = d.on_frame(0, c3.encode_nmt(c3.NMT_RESET_NODE, 2))
    assert frames == [(0x702, b"\x00")]
    assert d.nmt_state == c3.NmtState.PRE_OPERATIONAL and d.state == DriveState.SWITCH_ON_DISABLED
    assert (d.get(0x6007), d.get(0x1017)) == (1, 0)


# == the fieldbus codecs the devices and the controller share =======================================
def test_pdo_codec_and_mapping_entries():
    od = load_od(DRIVE_EDS, 1)
    entries = (PdoEntry(0x6041, 0, 16), PdoEntry(0x6064, 0, 32), PdoEntry(0x6060, 0, 8))
    assert [unpack_entry(pack_entry(e)) for e in entries] == list(entries)
    assert pack_entry(entries[1]) == 0x60640020
    codec = PdoCodec.from_od(entries, od)
    assert codec.size == 7
    assert codec.pack(0x0237, -5, 10) == bytes.fromhex("3702fbffffff0a")
    assert codec.unpack(bytes.fromhex("3702fbffffff0a")) == (0x0237, -5, 10)
    assert codec.unpack(bytes(6)) is None
    with pytest.raises(FieldbusConfigError, match="0x6041:00/8: 'Statusword' is UNSIGNED16"):
        PdoCodec.from_od([0x60410008], od)
    with pytest.raises(FieldbusConfigError, match="VISIBLE_STRING, not a byte-aligned number"):
        PdoCodec.from_od([0x10080000], od)
    with pytest.raises(FieldbusConfigError, match="96 bits"):
        PdoCodec.from_od([0x60640020] * 3, od)


def test_cia301_codecs_agree_with_canopen():
    from canopen.emcy import EMCY_STRUCT
    from canopen.timestamp import TIME_OF_DAY_STRUCT
    assert c3.encode_emcy(0x8130, 0x11, b"\x01\x02") == EMCY_STRUCT.pack(0x8130, 0x11, b"\x01\x02")
    assert c3.decode_emcy(c3.encode_emcy(0x8250, 0x11)) == (0x8250, 0x11, bytes(5))
    us = (13 * 86_400 + 3723) * 1_000_000 + 456_789           # day 13, 01:02:03.456789
    assert c3.encode_time_us(us) == TIME_OF_DAY_STRUCT.pack(3_723_456, 13)
    assert c3.decode_time_us(c3.encode_time_us(us)) == us - 789
    assert c3.decode_sync(b"") == 0 and c3.decode_sync(b"\x07") == 7 and c3.decode_sync(b"\x01\x02") is None
    assert c3.encode_sync(0) == b"" and c3.encode_sync(240) == b"\xf0"
    assert c3.decode_nmt(c3.encode_nmt(c3.NMT_RESET_COMMUNICATION, 5)) == (0x82, 5)
    assert c3.decode_heartbeat(c3.encode_heartbeat(c3.NmtState.PRE_OPERATIONAL)) == 0x7F
    # CiA 301 defines four states; any other byte (a corrupted frame) is no heartbeat
    assert [s for s in range(256) if c3.decode_heartbeat(bytes((s,))) is not None] == [0, 4, 5, 0x7F, 0x80, 0x84, 0x85, 0xFF]
    assert c3.decode_heartbeat(b"\x01") is None and c3.decode_heartbeat(b"\x05\x00") is None


def test_eds_errors_are_one_line(tmp_path):
    with pytest.raises(FieldbusConfigError, match="no such EDS file"):
        load_od(tmp_path / "missing.eds", 1)
    bad = tmp_path / "bad.eds"
    bad.write_text("not an ini file\n")
    with pytest.raises(FieldbusConfigError, match=r"bad.eds: not a valid EDS \(File contains no section headers"):
        load_od(bad, 1)
    with pytest.raises(FieldbusConfigError, match="is not shipped"):
        packaged_eds("no-such-device")
    with pytest.raises(FieldbusConfigError, match="node id 0"):
        load_od(DRIVE_EDS, 0)


def test_write_only_object_of_an_eds_is_not_readable(tmp_path):
    eds = tmp_path / "wo.eds"
    eds.write_text(DRIVE_EDS.read_text() + "\n[2F01]\nParameterName=Command\nObjectType=0x7\n"
                   "DataType=0x0006\nAccessType=wo\nDefaultValue=0\nPDOMapping=0\n")
    d = Cia402Drive(load_od(eds, 2), 2, ELBOW)
    d.power_on()
    r = sdo(d, bytes((0x40, 0x01, 0x2F, 0, 0, 0, 0, 0)))
    assert r[0] == 0x80 and struct.unpack_from("<I", r, 4)[0] == c3.SDO_ABORT_WRITE_ONLY
    assert write(d, 0x2F01, 0, 7, "H") == 0


def test_sdo_protocol_edges():
    d = drive()
    r = sdo(d, bytes((0x22, 0x40, 0x60, 0, 0x06, 0, 0xAA, 0xBB)))   # expedited, size not indicated
    assert r[0] == 0x60 and d.get(0x6040) == 6 and d.state == DriveState.READY_TO_SWITCH_ON
    r = sdo(d, bytes(8))                                    # a segment with no transfer open
    assert r[0] == 0x80 and struct.unpack_from("<I", r, 4)[0] == c3.SDO_ABORT_COMMAND
    assert sdo(d, bytes((0x40, 0x08, 0x10, 0)) + bytes(4))[0] == 0x41   # segmented upload
    r = sdo(d, bytes((0x70,)) + bytes(7))                   # toggle bit 1 first: wrong
    assert r[0] == 0x80 and struct.unpack_from("<I", r, 4)[0] == c3.SDO_ABORT_TOGGLE
    assert sdo(d, bytes((0x40, 0x08, 0x10, 0)) + bytes(4))[0] == 0x41
    assert d.on_frame(0x602, c3.encode_sdo_abort(0x1008, 0, c3.SDO_ABORT_TIMEOUT)) == []   # the client aborts
    r = sdo(d, bytes((0x60,)) + bytes(7))
    assert r[0] == 0x80 and struct.unpack_from("<I", r, 4)[0] == c3.SDO_ABORT_COMMAND


def test_nmt_stop_or_reset_communication_while_enabled_is_an_abort_connection():
    d = drive()
    write(d, 0x6060, 0, 10, "b")
    enable(d)
    d.set_joint_state(0.0, 1.0)
    assert d.on_frame(0, c3.encode_nmt(c3.NMT_STOP, 0)) == []   # no EMCY while Stopped
    assert d.state == DriveState.FAULT_REACTION_ACTIVE and d.error_active(0x8100)
    assert d.get(0x1001) == 0x11
    d = drive()
    write(d, 0x6007, 0, 0, "h")                              # no action
    write(d, 0x6060, 0, 10, "b")
    enable(d)
    assert d.on_frame(0, c3.encode_nmt(c3.NMT_RESET_COMMUNICATION, 2)) == [(0x702, b"\x00")]
    assert d.state == DriveState.OPERATION_ENABLED and d.get(0x6007) == 0


def test_stored_parameters_are_checked_against_the_eds():
    with pytest.raises(FieldbusConfigError, match=r"0x6091:01 \(Motor revolutions\) = 0: expected an integer in 1\.\."):
        Cia402Drive(load_od(DRIVE_EDS, 1), 1, ELBOW, {(0x6091, 1): 0})
    with pytest.raises(FieldbusConfigError, match="0x6999:00 is not in the object dictionary"):
        Cia402Drive(load_od(DRIVE_EDS, 1), 1, ELBOW, {(0x6999, 0): 1})
    with pytest.raises(ValueError, match="5 samples for 4 channels"):
        EmgAmplifier(load_od(EMG_EDS, 3), 3).set_samples([0.0] * 5)


def test_a_device_whose_eds_lacks_optional_objects(tmp_path):
    import configparser
    eds = configparser.RawConfigParser()
    eds.optionxform = str
    eds.read(DRIVE_EDS)
    optional = ("1003", "1012", "1016", "1017", "1019", "2F00", "1802", "1803", "1A02", "1A03")
    for section in eds.sections():
        if section.startswith(optional):
            eds.remove_section(section)
    path = tmp_path / "lean.eds"
    with path.open("w") as f:
        eds.write(f)
    d = Cia402Drive(load_od(path, 2), 2, ELBOW)
    assert d.power_on() == [(0x702, b"\x00")]
    assert read(d, 0x1000, 0, "I") == 0x00020192
    d.on_frame(0, c3.encode_nmt(c3.NMT_START, 0))
    assert [c for c, _ in d.on_sync()] == [0x182, 0x282]
    d.on_frame(c3.TIME_ID, c3.encode_time_us(10**9))        # no 0x1012: TIME is not consumed
    d.on_sync()
    assert d.cycle is None and d.network_time_us is None
    d.fault(0x5000)
    assert emcy_codes(d.advance(0.001)) == [0x5000]         # EMCY without a history
