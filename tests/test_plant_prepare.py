"""The plant's answer made ahead of its SYNC (sim_plant/node.py, PlantNode.prepare): a plant that
prepares every answer once the commands are in, the way sim-plant's service does, sends the same
frames and the same truth as one that answers at the SYNC, cycle for cycle and bit for bit,
with the TIME before every 100th SYNC taken as it comes (and handed over again when what comes
after it puts the answer back: a lost SYNC, an SDO request, a TIME it cannot read), and also when
something else comes between (a late command, an SDO request, a SYNC counter
that jumped, the plant's own clock, a drive fault, an EMG block boundary, a power-on); and a device's
snapshot covers every attribute that its time or a SYNC can change."""
from __future__ import annotations

import time

from rtexo.config import load_config
from rtexo.cycle import Cycle
from rtexo.fieldbus import cia301
from sim_plant import wearers
from sim_plant.canopen_device import CanopenDevice
from sim_plant.config import plant_config
from sim_plant.faults import PlantFaults, parse_drive_faults
from sim_plant.inprocess import PlantBus
from sim_plant.node import PlantNode

CYCLES = 2600


def _plants():
    cfg = load_config()
    pc = plant_config(cfg)
    # drive 2 faults at 1.9 s of the run, inside a prepared cycle
    faults = [PlantFaults(cfg.cycle.dt, [], parse_drive_faults("emcy:2@1.9")) for _ in range(2)]
    a, b = (PlantNode(pc, wearers.make("synthetic", pc), faults=f) for f in faults)
    return cfg, a, b


class TeeBus(PlantBus):
    """The boot's frames to both plants; the first one's answers to the master, the second's
    held to them."""

    def __init__(self, plant, other):
        super().__init__(plant)
        self.other = other
        assert list(self._rx) == other.boot()

    def send_frame(self, can_id: int, data: bytes) -> None:
        # under the bus's (re-entrant) lock: the master's reader thread takes frames off _rx under
        # it too, and one taken between the send and the slice made the slice short (a race of
        # this test under load, not of the plants)
        with self._cond:
            before = len(self._rx)
            super().send_frame(can_id, data)
            answered = list(self._rx)[before:]
        if can_id == cia301.SYNC_ID:
            frames, _ = self.other.on_sync(cia301.decode_sync(data))
            self.other.advance()
        else:
            frames = self.other.on_frame(can_id, data)
        assert answered == frames


def _booted():
    """The master and the two plants after the boot: -> (controller cycle, plain, ahead)."""
    cfg, plain, ahead = _plants()
    ctrl = Cycle(cfg, "jsic")
    bus = TeeBus(plain, ahead)
    ctrl.boot(bus, time.time_ns(), log=lambda line: None)
    for can_id, data in bus.recv_frames():
        ctrl.receive(can_id, data)
    bus.shutdown()
    return ctrl, plain, ahead


def _hand_over(plain: PlantNode, ahead: PlantNode, frames, k: int):
    """The same frames to both plants, ``ahead`` answering a SYNC from its prepared answer when
    it has one -> (plain's answers, ahead's answers, SYNCs answered as prepared)."""
    frames_a, frames_b, taken = [], [], 0
    for can_id, data in frames:
        if can_id == cia301.SYNC_ID:
            counter = cia301.decode_sync(data)
            frames_a += plain.answer_sync(counter)
            got = ahead.take_prepared(counter)
            taken += got is not None
            frames_b += got if got is not None else ahead.answer_sync(counter)
            assert plain.finish_sync() == ahead.finish_sync(), k
        else:
            frames_a += plain.on_frame(can_id, data)
            frames_b += ahead.on_frame(can_id, data)
    return frames_a, frames_b, taken


def test_prepared_answers_are_the_answers():
    ctrl, plain, ahead = _booted()
    assert _same_state(plain, ahead)

    prepared = taken = 0
    sdo = (cia301.sdo_rx_id(plain.drive_nodes[0]), bytes([0x40, 0x41, 0x60, 0, 0, 0, 0, 0]))   # upload 0x6041
    # an SDO request between the prepare and the SYNC every 97th cycle, and when the prepared
    # answer is the one in which drive 2 faults, so that a prepared fault is put back too (the
    # plant's cycles run ahead of the master's after its own clock ran)
    fault_k = ahead._drive_due[0][0]
    fault_put_back = False
    k = 0
    while k < CYCLES:
        fault_prepared = ahead._prepared is not None and ahead.k == fault_k
        # what reaches both plants after the prepare
        between = [sdo] if k % 97 == 13 or fault_prepared else []
        sync_frames = ctrl.sync(k)
        if k % 389 == 200:                         # a SYNC counter that jumped: the master skipped one
            k += 1
            sync_frames = ctrl.sync(k)
        seq = between + sync_frames
        if sync_frames[0][0] == cia301.TIME_ID:      # every 100th cycle: TIME, then SYNC, and after it
            time_frame, sync_frame = sync_frames
            seq = between + [[time_frame],                                      # the SYNC lost
                             [time_frame, sdo, sync_frame],                     # an SDO request
                             [time_frame, (cia301.TIME_ID, b"\x00"), sync_frame],  # a TIME it cannot read
                             sync_frames][k // 100 % 4]
        frames_a, frames_b, n = _hand_over(plain, ahead, seq, k)
        taken += n
        assert frames_a == frames_b, f"cycle {k}: {frames_a} != {frames_b}"
        for can_id, data in frames_a:
            ctrl.receive(can_id, data)
        commands = ctrl.update(k)
        late = commands[-1:] if k % 151 == 77 else []    # a command that comes after the prepare
        for can_id, data in commands[:len(commands) - len(late)]:
            assert plain.on_frame(can_id, data) == ahead.on_frame(can_id, data)
        plain.advance()
        ahead.advance()
        if k % 500 == 250:                         # the master silent: the plant's own clock
            assert ahead.prepare() in (True, False)
            fa, ta = plain.run_without_sync(3)
            fb, tb = ahead.run_without_sync(3)
            assert (fa, ta) == (fb, tb), k
        prepared += ahead.prepare()
        for can_id, data in late:
            assert plain.on_frame(can_id, data) == ahead.on_frame(can_id, data)
        fault_put_back = fault_put_back or fault_prepared
        k += 1
    assert plain.truth() == ahead.truth()
    assert _same_state(plain, ahead)
    assert fault_put_back, "no prepared answer held drive 2's fault"
    # most cycles were answered from the prepared state; the disruptions fell back
    assert prepared > CYCLES * 0.8 and taken > CYCLES * 0.7, (prepared, taken)
    assert any(dr.state != plain.drives[0].state for dr in plain.drives), "drive 2's fault did not happen"
    # after a run (the master's heartbeat watched): what a device's time changes is put back
    for dev in ahead.devices:
        before = _fingerprint(dev)
        snap = dev.snapshot()
        dev.advance(0.25)                          # the master's heartbeat lost, timeouts, EMCYs
        dev.on_sync(0)
        dev.emcy(0x5000)
        assert _fingerprint(dev) != before
        dev.restore(snap)
        assert _fingerprint(dev) == before
    ahead.discard_prepared()
    plain.discard_prepared()
    assert ahead.prepare()                         # a power-on over a prepared answer
    assert plain.boot() == ahead.boot()
    assert _same_state(plain, ahead)


def _same_state(a: PlantNode, b: PlantNode) -> bool:
    if (a.k, a.arm.q, a.arm.dq, a.tau_e, a._applied) != (b.k, b.arm.q, b.arm.dq, b.tau_e, b._applied):
        return False
    if _scalars(a) != _scalars(b):
        return False
    for da, db in zip(a.devices, b.devices):
        if (da._values, da._errors, _scalars(da)) != (db._values, db._errors, _scalars(db)):
            return False
    return True


def _scalars(obj) -> dict:
    """The attributes that are plain values (numbers, states, None, tuples of them)."""
    plain = (int, float, str, bool, bytes, type(None))
    return {k: v for k, v in vars(obj).items()
            if isinstance(v, plain) or (isinstance(v, tuple) and all(isinstance(x, plain) for x in v))}


# The attributes a device's time and SYNC may change are in the snapshot; the other mutable ones
# are set up by the dictionary, the mapping (SDO in pre-operational, NMT resets) or the SDO
# server, all of them frames, never by time or SYNC.
CONFIGURED = {"_vars", "_indices", "_struct", "_power_on", "_readers", "_writers", "_rpdo_by_cob", "_sdo_buffer"}


def test_snapshot_covers_the_mutable_state():
    _, plant, _ = _plants()
    for dev in plant.devices:
        mutable = {name for name, v in vars(dev).items() if isinstance(v, (list, dict, set, bytearray))}
        unknown = mutable - CONFIGURED - set(CanopenDevice.SNAPSHOT_CONTAINERS)
        assert not unknown, (f"{type(dev).__name__} has mutable attributes the snapshot does not know: "
                             f"{sorted(unknown)}; add them to CanopenDevice.snapshot or to CONFIGURED")


def _fingerprint(dev) -> tuple:
    return (dict(vars(dev)) | {"_values": dict(dev._values), "_errors": dict(dev._errors), "_out": list(dev._out)},
            [(t.countdown, t.last, t.allowed_at, t.event_at) for t in dev._tpdos],
            [r.pending for r in dev._rpdos], [(c.last_us, c.lost) for c in dev._consumers.values()])


def _sdo_write(node: int, index: int, sub: int, value: int, size: int):
    return (cia301.sdo_rx_id(node), bytes([{1: 0x2F, 2: 0x2B, 4: 0x23}[size], index & 0xFF, index >> 8, sub])
            + value.to_bytes(4, "little"))


def test_a_time_that_a_device_takes_as_an_rpdo_puts_the_answer_back():
    """An RPDO that a master configured on 0x100 (not a restricted identifier) with the length of a
    TIME takes every TIME as its data, applied at the next SYNC: a prepared answer, which already
    passed that SYNC, must not stand (found by review: the torque was applied a cycle late)."""
    ctrl, plain, ahead = _booted()
    n = plain.drive_nodes[0]
    # drive 1, pre-operational for a moment: RPDO2 maps 0x6071 three times (6 bytes) on 0x100
    setup = [(cia301.NMT_ID, bytes([0x80, n])), *(_sdo_write(n, 0x1601, i, 0x60710010, 4) for i in (1, 2, 3)),
             _sdo_write(n, 0x1601, 0, 3, 1), _sdo_write(n, 0x1401, 1, 0x100, 4), (cia301.NMT_ID, bytes([0x01, n]))]
    times = 0
    for k in range(700):
        seq = (setup if k == 450 else []) + ctrl.sync(k)
        if k > 450 and seq[0][0] == cia301.TIME_ID:     # a TIME reaches a prepared answer
            times += ahead._prepared is not None
        frames_a, frames_b, _ = _hand_over(plain, ahead, seq, k)
        assert frames_a == frames_b, f"cycle {k}"
        for can_id, data in frames_a:
            ctrl.receive(can_id, data)
        for can_id, data in ctrl.update(k):
            assert plain.on_frame(can_id, data) == ahead.on_frame(can_id, data)
        plain.advance()
        ahead.advance()
        ahead.prepare()
    assert plain.drives[0].reads_as_time(cia301.TIME_ID) is False
    assert times >= 2, "no TIME came over a prepared answer after the RPDO moved to 0x100"
    assert plain.truth() == ahead.truth() and _same_state(plain, ahead)
