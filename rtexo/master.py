"""The controller's own CANopen services (SPEC section 4): the configuring boot, then per cycle
the SYNC producer (with the CiA 301 counter when 0x1019 asks for it), the TIME producer and the
heartbeat producer.

Boot: the devices' hardware interfaces describe themselves (node id, EDS, identity, mapping,
parameters) and rtexo/fieldbus/master.py configures them over SDO with the `canopen` package,
reads back, and starts them (NMT start); the interfaces then take the codecs of the mapping
actually configured.

Network time: cycle k's SYNC has the network time ``epoch + k dt``, the epoch (the wall clock at
cycle 0, microseconds since 1984-01-01, CiA 301 TIME_OF_DAY) written to every device's 0x2F00 at
boot. TIME goes out just before every ``time_every_cycles``-th SYNC (and the first), carrying
that SYNC's network time, so a device that missed SYNCs, or started its count late, knows the
absolute cycle k: the plant's truth, its fault schedules and the controller's samples all name
the same k.
"""
from __future__ import annotations

import time

from rtexo.fieldbus import cia301

CANOPEN_EPOCH_NS = cia301.CANOPEN_EPOCH_UNIX_S * 1_000_000_000


class Master:
    def __init__(self, cfg, devices):
        self.cfg = cfg
        self.devices = devices
        bus = cfg.bus
        self.node_id = bus.master_node_id
        self.dt = cfg.cycle.dt
        self.period_us = int(round(cfg.cycle.dt * 1e6))
        self.overflow = bus.sync_counter_overflow
        self.time_every = bus.time_every_cycles
        self.hb_period_cycles = max(1, int(round(bus.heartbeat_period_s / cfg.cycle.dt)))
        self._hb_due = 0
        self._heartbeat = (cia301.heartbeat_id(self.node_id), cia301.encode_heartbeat(cia301.NmtState.OPERATIONAL))
        self._sync = [cia301.encode_sync(c) for c in range(self.overflow + 1)] if self.overflow else None
        self._sync0 = cia301.encode_sync(0)
        self.epoch_ns: int | None = None      # the wall clock (Unix ns) of cycle 0
        self._first = True
        self.report = None

    # -- boot ---------------------------------------------------------------------------------
    def boot(self, bus, epoch_ns: int, log=print):
        """Configure and start every device; -> the boot report (timeline, values read).
        Raises rtexo.fieldbus.master.BootError / FieldbusConfigError with a one-line message."""
        from rtexo.fieldbus import master as fm
        self.epoch_ns = epoch_ns
        specs = [d.device_spec(self.cfg, self.node_id) for d in self.devices]
        spec = fm.MasterSpec(node_id=self.node_id, sync_period_us=self.period_us,
                             sync_counter_overflow=self.overflow, boot_timeout_s=self.cfg.bus.boot_timeout_s,
                             network_epoch_us=self.epoch_us)
        report = fm.boot(bus, spec, specs, log=log)
        for d in self.devices:
            d.configured(report.device(d.name))
        fm.start(bus, [d.node_id for d in self.devices])
        self.report = report
        return report

    @property
    def epoch_us(self) -> int:
        """The network time of cycle 0, microseconds since the CANopen epoch (0x2F00)."""
        return (self.epoch_ns - CANOPEN_EPOCH_NS) // 1000

    # -- per cycle ------------------------------------------------------------------------------
    def counter(self, k: int) -> int:
        """The SYNC counter of cycle k (CiA 301: 1..overflow), 0 when SYNC carries none."""
        return cia301.sync_counter(k, self.overflow)

    def sync_frames(self, k: int) -> list[tuple[int, bytes]]:
        """TIME when due (just before its SYNC), then SYNC(k)."""
        sync = (cia301.SYNC_ID, self._sync[cia301.sync_counter(k, self.overflow)] if self._sync else self._sync0)
        if self._first or k % self.time_every == 0:
            self._first = False
            return [(cia301.TIME_ID, cia301.encode_time_us(self.epoch_us + k * self.period_us)), sync]
        return [sync]

    def heartbeat(self, k: int):
        """The master's heartbeat when due (by the cycle count, not k % period: a stall that skips
        the cycle a heartbeat was due in must not drop it), else None."""
        if k >= self._hb_due:
            self._hb_due = k + self.hb_period_cycles
            return self._heartbeat
        return None

    def own_ids(self) -> tuple[int, ...]:
        return (cia301.SYNC_ID, cia301.TIME_ID, cia301.NMT_ID, cia301.heartbeat_id(self.node_id))


def wall_clock_ns() -> int:
    return time.time_ns()


def check_network(cfg) -> None:
    """The devices' sections against their EDS files, as the boot would check them; a problem is
    a ConfigError naming the device's key path (`rtexo check`, `rtexo bus-load`)."""
    from rtexo.config import ConfigError
    from rtexo.fieldbus import master as fm
    from rtexo.fieldbus.od import FieldbusConfigError
    try:
        spec, devices = network_description(cfg)
        for i, (dspec, _) in enumerate(devices):
            try:
                fm.check(spec, [dspec])
            except FieldbusConfigError as exc:
                raise ConfigError(cfg.source, f"devices[{i}]", f"a device the master can configure ({exc})") from None
    except FieldbusConfigError as exc:
        raise ConfigError(cfg.source, "devices", f"devices the master can configure ({exc})") from None


def network_description(cfg):
    """The network as the config describes it, without a bus: the master's spec and, per
    device, its boot description with the codecs of its configured PDOs -> (MasterSpec,
    [(DeviceSpec, {"TPDO": codecs, "RPDO": codecs})]); for the bus budget and the DBC."""
    from rtexo import hardware
    from rtexo.fieldbus import master as fm
    from rtexo.fieldbus.od import load_od
    from rtexo.fieldbus.pdo import PdoCodec
    cycle_dt = cfg.cycle.dt
    spec = fm.MasterSpec(node_id=cfg.bus.master_node_id, sync_period_us=int(round(cycle_dt * 1e6)),
                         sync_counter_overflow=cfg.bus.sync_counter_overflow, boot_timeout_s=cfg.bus.boot_timeout_s)
    out = []
    for i, d in enumerate(cfg.devices):
        if hardware.role(d) == "drive":
            joint = next(n for n, j in enumerate(cfg.joints) if j.drive == d.name)
            iface = hardware.make(d, cfg, joint=joint, max_step=0.0, max_dv=0.0)
        else:
            iface = hardware.make(d, cfg)
        dspec = iface.device_spec(cfg, cfg.bus.master_node_id)
        od = load_od(dspec.eds, dspec.node_id)
        out.append((dspec, {"TPDO": [PdoCodec.from_od(p.entries, od) for p in dspec.tpdos],
                            "RPDO": [PdoCodec.from_od(p.entries, od) for p in dspec.rpdos]}))
    return spec, out


def dbc(cfg) -> str:
    """The DBC of the configured network (`rtexo dbc`): the mapping the master configures, with
    physical factors from the actuator data the config (or else the EDS) gives."""
    from rtexo import hardware
    from rtexo.fieldbus.dbc import Physical, dbc_text, drive_scaling
    from rtexo.fieldbus.od import load_od
    master, devices = network_description(cfg)
    entries = []
    for (spec, _), settings in zip(devices, cfg.devices):
        od = load_od(spec.eds, spec.node_id)
        if hardware.role(settings) == "drive":
            values = {(i, s): od_default(od, i, s) for i, s in ((0x6076, 0), (0x608F, 1), (0x608F, 2), (0x6091, 1),
                                                                 (0x6091, 2))}
            written = {(i, s): v for i, s, v in spec.writes}
            scaling = drive_scaling({**values, **written})
        else:
            scaling = {(0x2000, j + 1): Physical(settings.scale_mV, "mV") for j in range(len(settings.channels))}
        entries.append((spec, od, scaling))
    return dbc_text(entries, master)


def od_default(od, index: int, subindex: int):
    from rtexo.fieldbus.pdo import od_variable
    var = od_variable(od, index, subindex)
    return None if var is None else (var.value if var.value is not None else var.default)
