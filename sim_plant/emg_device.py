"""An emulated surface-EMG amplifier: a CANopen slave (CanopenDevice) whose object dictionary comes
from config/eds/rtexo-emg-amplifier.eds.

Manufacturer-specific objects: 0x2000 raw samples (ARRAY of INTEGER16, sub 0 = the number of
channels, 0.1 uV per bit = 1e-4 mV, the ADC's full scale +-3.2767 mV) and 0x2001 channel status
(UNSIGNED8: bit n-1 lead-off of channel n, bit n+3 channel n at the ADC rail). The plant hands
the samples of the coming SYNC to ``set_samples``; the TPDOs carry them (transmission type 1 in
the EDS: every SYNC).
"""
from __future__ import annotations

from typing import Mapping, Sequence

from canopen.objectdictionary import ObjectDictionary

from sim_plant.canopen_device import CanopenDevice, od_key

SAMPLES, CHANNEL_STATUS = 0x2000, 0x2001
SCALE_MV = 1e-4                 # mV per bit (0.1 uV; the controller's emg_amplifier scale_mV)
RAW_MIN, RAW_MAX = -(1 << 15), (1 << 15) - 1
RAIL_SHIFT = 4                  # status bit of channel n's rail: n - 1 + 4


class EmgAmplifier(CanopenDevice):
    """A surface-EMG amplifier at ``node_id``; see the module docstring."""

    def __init__(self, od: ObjectDictionary, node_id: int,
                 parameters: Mapping[tuple[int, int], int] | None = None):
        super().__init__(od, node_id, parameters)
        self.channels = self.get(SAMPLES, 0)
        self._lead_off_mask = (1 << min(self.channels, RAIL_SHIFT)) - 1
        self._sample_keys = tuple(od_key(SAMPLES, i + 1) for i in range(self.channels))
        self._status_key = od_key(CHANNEL_STATUS, 0)

    def set_samples(self, values_mV: Sequence[float], status_bits: int = 0) -> None:
        """This SYNC's sample per channel (mV; missing channels read 0) and the lead-off bits
        (bit n-1: channel n). A sample beyond full scale, or not finite, reads at the rail and
        sets its rail bit."""
        if len(values_mV) > self.channels:
            raise ValueError(f"EMG amplifier node {self.node_id}: {len(values_mV)} samples for "
                             f"{self.channels} channels")
        status = status_bits & self._lead_off_mask
        values = self._values                      # the firmware's own writes (_store)
        n = len(values_mV)
        for i, key in enumerate(self._sample_keys):
            x = values_mV[i] / SCALE_MV if i < n else 0.0
            if x != x:                             # NaN
                raw, railed = 0, True
            else:
                raw = RAW_MAX if x >= RAW_MAX else (RAW_MIN if x <= RAW_MIN else round(x))
                railed = raw == RAW_MAX or raw == RAW_MIN
            if railed and i < RAIL_SHIFT:
                status |= 1 << (RAIL_SHIFT + i)
            values[key] = raw
        values[self._status_key] = status

    @property
    def samples_mV(self) -> tuple[float, ...]:
        """The samples as the TPDOs carry them (quantised to 0.1 uV)."""
        return tuple(self.get(SAMPLES, i + 1) * SCALE_MV for i in range(self.channels))

    @property
    def status(self) -> int:
        return self.get(CHANNEL_STATUS)
