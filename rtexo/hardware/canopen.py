"""What every CANopen device's hardware interface shares: its config section (node id, EDS or DCF,
expected identity, the PDO mapping the master configures, parameters written at boot, SDO
timing), the boot description for the configuring master (rtexo/fieldbus/master.py), and the hot
path's view of its frames.

Hot path: each configured TPDO is decoded by the struct codec generated from the mapping the
master actually configured (the boot report's); the values land in ``values[(index, sub)]``. A
TPDO received after SYNC(k) and before the cycle closes belongs to cycle k; one received after the
cycle closed and before the next SYNC is late (counted, dropped). A TPDO of transmission type n
is due in the cycles whose SYNC counter says so (CiA 301: the SYNC start value, 0x18xx sub 6), so
lockstep knows when a cycle's frames are all in. Heartbeats carry the device's NMT state; a
boot-up message (a device that reset) or any state but operational after the boot is a fault;
EMCY 0x0000 is an error reset, any other code a fault.
"""
from __future__ import annotations

import re
from typing import Annotated, Union

import msgspec

from rtexo import resources
from rtexo.fieldbus import cia301
from rtexo.fieldbus.pdo import PdoEntry, PdoMap
from rtexo.schema import FieldError, Name, Section, integer, number

_OBJECT = re.compile(r"^(0x[0-9A-Fa-f]{1,4}|[0-9]+)(?::(0x[0-9A-Fa-f]{1,2}|[0-9]+))?$")

ObjectRef = Union[integer(ge=0, le=0xFFFF), Annotated[str, msgspec.Meta(pattern=_OBJECT.pattern)]]


def parse_object(ref) -> tuple[int, int]:
    """0x6064, "0x6064" or "0x608F:1" -> (index, subindex)."""
    if isinstance(ref, int):
        return ref, 0
    m = _OBJECT.match(ref.strip())
    return int(m.group(1), 0), int(m.group(2), 0) if m.group(2) else 0


class Identity(Section):
    """What 0x1000 (device type) and 0x1018 (identity) must hold; revision null accepts any."""
    vendor_id: integer(ge=0, le=0xFFFFFFFF)
    product_code: integer(ge=0, le=0xFFFFFFFF)
    device_type: integer(ge=0, le=0xFFFFFFFF)
    revision: integer(ge=0, le=0xFFFFFFFF) | None = None


class Pdo(Section):
    """One PDO as the master configures it: the objects mapped, in order, and its transmission
    type (1-240: every n-th SYNC; a TPDO of n > 1 starts at SYNC counter ``sync_start``)."""
    objects: tuple[ObjectRef, ...]
    transmission: integer(ge=1, le=240) = 1
    sync_start: integer(ge=0, le=240) = 0


class CanopenSettings(Section):
    """The fields of every CANopen device's section (plugins add their own)."""
    name: Name
    node_id: integer(ge=1, le=127)
    eds: str                                  # a packaged EDS (config/eds/) or a path to an EDS or DCF
    identity: Identity
    sdo_timeout_s: number(gt=0, le=10) = 0.3
    sdo_retries: integer(ge=0, le=10) = 1
    heartbeat_ms: integer(ge=0, le=65535) = 100
    writes: dict[str, integer(ge=-2**31, le=2**32 - 1)] = {}    # "0xIIII:SS": value, written at boot
    # the manufacturer object that takes the network time of cycle 0 (UNSIGNED64, us since 1984),
    # so that TIME gives the device the absolute cycle: the emulated devices' 0x2F00; null for a
    # device without one (nothing is written into a vendor's manufacturer area unasked)
    network_time_object: ObjectRef | None = None

    def __post_init__(self):
        for key in self.writes:
            if not _OBJECT.match(key):
                raise FieldError(f"writes.{key}", "an object as 0xIIII or 0xIIII:SS", key)

    def eds_path(self) -> str:
        path = resources.config_path("eds", self.eds)
        return str(path) if "/" not in self.eds and path.is_file() else self.eds


def pdo_maps(pdos, node_id: int, transmit: bool, od) -> tuple[PdoMap, ...]:
    """The configured PDOs as the master's PdoMaps, COB-IDs of the predefined connection set."""
    from rtexo.fieldbus.pdo import od_variable
    out = []
    for n, p in enumerate(pdos, start=1):
        entries = []
        for ref in p.objects:
            index, sub = parse_object(ref)
            var = od_variable(od, index, sub)
            bits = len(var) if var is not None else 0
            entries.append(PdoEntry(index, sub, bits))
        cob = (cia301.tpdo_id if transmit else cia301.rpdo_id)(n, node_id)
        out.append(PdoMap(cob, p.transmission, tuple(entries), True, p.sync_start if transmit else 0))
    return tuple(out)


class Tpdo:
    """One configured TPDO on the hot path: decode into ``values``, freshness by cycle.

    When it is due: a TPDO of transmission type n > 1 goes out on every n-th SYNC the device
    receives (CiA 301 7.5.2.35), the first on the SYNC whose counter is the SYNC start value
    (``start_counter``; 0: the first SYNC in Operational). The device counts SYNCs, not cycles:
    the cycles the loop skipped (no SYNC went out for them) move its phase on by as many, and a
    TPDO that arrives in cycle k says its phase is k mod n (so a SYNC lost on the bus costs one
    wait at most). Without this model, after the first skipped cycle every n-th cycle would wait
    the whole collect window for a frame not due until later."""

    __slots__ = ("cob_id", "codec", "keys", "every", "phase", "start_counter", "started", "rx_k", "name", "data")

    def __init__(self, cob_id: int, codec, every: int, start_counter: int, name: str):
        self.cob_id, self.codec = cob_id, codec
        self.keys = tuple((e.index, e.subindex) for e in codec.entries)
        self.every = every
        self.start_counter = start_counter
        self.started = every == 1           # the device has sent it on its first SYNC
        self.phase = 0                      # it goes out in the cycles k with k % every == phase
        self.rx_k: int | None = None        # the cycle it was last received in
        self.name = name
        self.data: tuple | None = None      # its values as last accepted

    def due(self, k: int) -> bool:
        return self.every == 1 or (self.started and k % self.every == self.phase)

    def on_sync(self, k: int, counter: int, skipped: int) -> None:
        """SYNC(k) with this counter went out, ``skipped`` cycles after the previous one's."""
        if self.started:
            if skipped:
                self.phase = (self.phase + skipped) % self.every
        elif not self.start_counter or counter == self.start_counter:
            self.started = True
            self.phase = k % self.every

    def received(self, k: int) -> None:
        """It came in cycle k (every > 1): the device's phase, whatever the model said."""
        self.started = True
        self.phase = k % self.every


class CanopenInterface:
    """The hot-path half every CANopen device's interface shares (subclasses decode and write)."""

    def __init__(self, settings: CanopenSettings, cfg, label: str):
        self.name, self.node_id, self.label = settings.name, settings.node_id, label
        self.settings = settings
        self.dt = cfg.cycle.dt
        self.sync_overflow = cfg.bus.sync_counter_overflow
        self.tpdos: list[Tpdo] = []
        self._every_sync: tuple[Tpdo, ...] = ()
        self.rpdos: list = []               # (cob_id, codec)
        self.hb_rx = 0                      # heartbeats since the last cycle
        self.hb_seen: int | None = None     # cycle of the last heartbeat
        self.hb_state: int | None = None    # the NMT state it last reported, once it was operational
        self.last_fresh: int | None = None
        self.fresh = False
        self.frames_bad = self.frames_late = self.emcy_count = 0
        self.late_k: int | None = None      # the last cycle whose due TPDO came after it closed
        self._k = 0                         # the cycle frames belong to (the last SYNC sent)
        self._sync_k: int | None = None     # the cycle of the last SYNC sent
        self._sparse: tuple[Tpdo, ...] = ()  # the TPDOs sent on every n-th SYNC, n > 1
        self._open = False                  # between SYNC(k) and the end of cycle k
        self.booted = False                 # the master configured and started it
        self.on_fault = None

    # -- boot ---------------------------------------------------------------------------------
    def device_spec(self, cfg, master_node: int):
        """The configuring master's description of this device (rtexo/fieldbus/master.py)."""
        from rtexo.fieldbus.master import DeviceSpec, Identity as BootIdentity
        from rtexo.fieldbus.od import load_od
        s = self.settings
        od = load_od(s.eds_path(), s.node_id)
        writes = tuple((*parse_object(k), v) for k, v in self.boot_writes(cfg).items())
        timeout_ms = max(1, int(round(cfg.safety.heartbeat_timeout_s * 1000)))
        return DeviceSpec(name=s.name, node_id=s.node_id, eds=s.eds_path(),
                          identity=BootIdentity(s.identity.device_type, s.identity.vendor_id, s.identity.product_code,
                                                s.identity.revision),
                          rpdos=pdo_maps(s.rpdo, s.node_id, False, od),
                          tpdos=pdo_maps(s.tpdo, s.node_id, True, od),
                          writes=writes, reads=self.boot_reads(), heartbeat_producer_ms=s.heartbeat_ms,
                          heartbeat_consumer=(master_node, timeout_ms) if cfg.bus.heartbeat_period_s else None,
                          sdo_timeout_s=s.sdo_timeout_s, sdo_retries=s.sdo_retries,
                          optional=frozenset(self.optional_objects()),
                          network_time_object=None if s.network_time_object is None
                          else parse_object(s.network_time_object))

    def boot_writes(self, cfg) -> dict:
        return dict(self.settings.writes)

    def boot_reads(self) -> tuple[tuple[int, int], ...]:
        return ()

    def optional_objects(self) -> tuple[int, ...]:
        return ()

    def configured(self, report) -> None:
        """The boot report of this device: the codecs of the mapping the master configured."""
        self.tpdos = [Tpdo(p.pdo.cob_id, p.codec, p.pdo.transmission_type,
                           p.pdo.sync_start if self.sync_overflow else 0, f"TPDO{p.number}")
                      for p in report.tpdos]
        self.rpdos = [(p.pdo.cob_id, p.codec) for p in report.rpdos]
        self._every_sync = tuple(t for t in self.tpdos if t.every == 1)
        self._sparse = tuple(t for t in self.tpdos if t.every > 1)
        self._sync_k = None
        if not self._every_sync:
            from rtexo.fieldbus.od import FieldbusConfigError
            raise FieldbusConfigError(f"{self.label} (node {self.node_id}): no TPDO is sent on every SYNC")
        self.booted = True

    # -- frames in ----------------------------------------------------------------------------
    def routes(self) -> dict:
        r = {t.cob_id: self._tpdo_handler(t) for t in self.tpdos}
        r[cia301.heartbeat_id(self.node_id)] = self._heartbeat
        r[cia301.emcy_id(self.node_id)] = self._emcy
        return r

    def own_ids(self) -> tuple[int, ...]:
        """The COB-IDs the master sends to this device (seen again on a shared bus)."""
        return (*(cob for cob, _ in self.rpdos), cia301.sdo_rx_id(self.node_id), cia301.sdo_tx_id(self.node_id))

    def _tpdo_handler(self, t: Tpdo):
        unpack = t.codec.unpack
        accept = self.plausibility(t)

        def on_tpdo(data: bytes) -> None:
            decoded = unpack(data)
            if decoded is None:
                self.frames_bad += 1
                return
            if not self._open:
                self.frames_late += 1       # after its cycle closed: never replaces fresh data
                if t.rx_k != self._k and t.due(self._k):
                    self.late_k = self._k   # the answer the cycle missed came, late
                if t.every > 1:
                    t.received(self._k)     # it answered SYNC(k) all the same
                return
            if t.rx_k == self._k:
                return                      # a duplicate within the cycle: the first one stands
            if accept is not None and not accept(decoded):
                self.frames_bad += 1
                return
            t.data = decoded
            t.rx_k = self._k
            if t.every > 1:
                t.received(self._k)
        return on_tpdo

    def locate(self, key: tuple[int, int]):
        """(TPDO, position in it) of a mapped object, or None: for reading it on the hot path."""
        for t in self.tpdos:
            if key in t.keys:
                return t, t.keys.index(key)
        return None

    def value(self, key: tuple[int, int]):
        """A mapped object's last accepted value (None before its TPDO came)."""
        where = self.locate(key)
        if where is None or where[0].data is None:
            return None
        return where[0].data[where[1]]

    @property
    def values(self) -> dict:
        """Every mapped object's last accepted value (for tools and tests)."""
        return {key: v for t in self.tpdos if t.data is not None for key, v in zip(t.keys, t.data)}

    def plausibility(self, tpdo: Tpdo):
        """A subclass's check of a decoded TPDO (-> False drops it), or None."""
        return None

    def _heartbeat(self, data: bytes) -> None:
        state = cia301.decode_heartbeat(data)
        if state is None:
            self.frames_bad += 1
            return
        self.hb_rx += 1
        if state == cia301.NmtState.INITIALISING and self.booted:
            self.on_fault(f"{self.label} (node {self.node_id}) rebooted: boot-up message during the run")
        # the heartbeat producer runs on its own timer (CiA 301 7.2.8.3.2.2), so a heartbeat sent
        # just before the device handled the master's NMT start still says pre-operational: the
        # reported state counts from the first operational heartbeat on
        if state == cia301.NmtState.OPERATIONAL or self.hb_state is not None:
            self.hb_state = state

    def _emcy(self, data: bytes) -> None:
        decoded = cia301.decode_emcy(data)
        if decoded is None:
            self.frames_bad += 1
            return
        if decoded[0] != cia301.EMCY_NO_ERROR:       # 0x0000: an error reset, not an error
            self.emcy_count += 1
            self.on_fault(f"EMCY 0x{decoded[0]:04X} from {self.label} (node {self.node_id})")

    # -- the cycle ----------------------------------------------------------------------------
    def expect(self, k: int) -> None:
        """SYNC(k) went out: TPDOs from now on belong to cycle k."""
        self._k = k
        self._open = True
        if self._sparse:
            last, self._sync_k = self._sync_k, k
            skipped = 0 if last is None or k <= last else k - last - 1
            counter = cia301.sync_counter(k, self.sync_overflow)
            for t in self._sparse:
                t.on_sync(k, counter, skipped)

    def complete(self, k: int) -> bool:
        for t in self.tpdos:
            if t.rx_k != k and t.due(k):
                return False
        return True

    def read(self, k: int) -> None:
        """Close cycle k: what arrived is what the cycle has (fresh: every TPDO sent on every SYNC
        came)."""
        self._open = False
        if self.hb_rx:
            self.hb_seen = k
            self.hb_rx = 0
        for t in self._every_sync:
            if t.rx_k != k:
                self.fresh = False
                return
        self.fresh = True
        self.last_fresh = k

    @property
    def operational(self) -> bool:
        return self.hb_state == cia301.NmtState.OPERATIONAL
