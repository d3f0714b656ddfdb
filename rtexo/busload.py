"""Bus budget: bits per frame with worst-case bit stuffing, and the load of the cyclic schedule.

Frame sizes come from the DBC (the one definition of the protocol); rates from the schedule:
per cycle SYNC, one state TPDO per drive, the EMG TPDO and one torque RPDO per drive; the drive
status TPDO every ``status_every_cycles``; every node's heartbeat each ``heartbeat_period_s``.
"""
from __future__ import annotations

from dataclasses import dataclass

import cantools

from rtexo.config import Config
from rtexo.protocol import DBC_PATH


def frame_bits(n_bytes: int) -> int:
    """Classic CAN, 11-bit identifier, worst-case stuffing: 8n + 47 + floor((34 + 8n - 1) / 4)."""
    return 8 * n_bytes + 47 + (34 + 8 * n_bytes - 1) // 4


@dataclass(frozen=True)
class Row:
    name: str
    frame_id: int
    length: int
    bits: int
    per_second: float

    @property
    def bits_per_second(self) -> float:
        return self.bits * self.per_second


def schedule(cfg: Config) -> list[Row]:
    db = cantools.database.load_file(str(DBC_PATH))
    rate = 1.0 / cfg.cycle.dt
    rates = {"SYNC": rate, "STATE_DRIVE1": rate, "STATE_DRIVE2": rate, "EMG_SAMPLE": rate,
             "CMD_DRIVE1": rate, "CMD_DRIVE2": rate,
             "STATUS_DRIVE1": rate / cfg.bus.status_every_cycles,
             "STATUS_DRIVE2": rate / cfg.bus.status_every_cycles}
    for name in ("HEARTBEAT_DRIVE1", "HEARTBEAT_DRIVE2", "HEARTBEAT_EMG", "HEARTBEAT_CONTROLLER"):
        rates[name] = 1.0 / cfg.bus.heartbeat_period_s
    rows = []
    for name, per_second in rates.items():
        m = db.get_message_by_name(name)
        rows.append(Row(name, m.frame_id, m.length, frame_bits(m.length), per_second))
    return rows


def load_percent(cfg: Config, rows: list[Row] | None = None) -> float:
    rows = rows if rows is not None else schedule(cfg)
    return 100.0 * sum(r.bits_per_second for r in rows) / cfg.bus.bitrate
