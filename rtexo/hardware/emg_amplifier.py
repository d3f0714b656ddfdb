"""The hardware interface of the EMG amplifier, a CANopen device (SPEC section 4): raw channels
in the manufacturer objects 0x2000:1.. (INTEGER16, ``scale_mV`` per bit), its status in 0x2001
(bit j: lead-off of channel j + 1; bit j + 4: channel j + 1 at the ADC rail), one sample per
channel per SYNC in its TPDOs (default: TPDO1 = channels 1-2 and the status on every SYNC).
"""
from __future__ import annotations

from rtexo.hardware.canopen import CanopenInterface, CanopenSettings, Identity, Pdo, parse_object
from rtexo.schema import FieldError, Name, Positive

ROLE = "emg"
CHANNELS, STATUS = 0x2000, (0x2001, 0)
LEAD_OFF_MASK = 0x0F


class Settings(CanopenSettings, tag="emg_amplifier", tag_field="kind"):
    eds: str = "rtexo-emg-amplifier.eds"
    identity: Identity = Identity(vendor_id=0x5254584F, product_code=0x301, device_type=0)
    channels: tuple[Name, ...] = ()       # the muscle (emg.muscles name) on channel 1, 2, ...
    scale_mV: Positive = 1e-4             # mV per bit of 0x2000
    rpdo: tuple[Pdo, ...] = ()
    tpdo: tuple[Pdo, ...] = (Pdo(objects=("0x2000:1", "0x2000:2", "0x2001")),)

    def __post_init__(self):
        super().__post_init__()
        tx = [parse_object(o) for p in self.tpdo for o in p.objects]
        for j in range(len(self.channels)):
            if (CHANNELS, j + 1) not in tx:
                raise FieldError("tpdo", f"a TPDO mapping 0x2000:{j + 1}, the sample of channels[{j}] "
                                 f"({self.channels[j]})", [list(p.objects) for p in self.tpdo])
        for i, p in enumerate(self.tpdo):
            if p.transmission != 1:
                raise FieldError(f"tpdo[{i}].transmission", "1: one EMG sample per SYNC", p.transmission)
        if self.rpdo:
            raise FieldError("rpdo", "no RPDO: the controller sends the amplifier nothing", [list(p.objects)
                                                                                            for p in self.rpdo])


class Interface(CanopenInterface):
    role = ROLE

    def __init__(self, settings: Settings, cfg):
        super().__init__(settings, cfg, f"EMG amplifier {settings.name}")
        self.channels = settings.channels
        self.scale = settings.scale_mV
        self._keys = tuple((CHANNELS, j + 1) for j in range(len(settings.channels)))
        self.lead_off = 0

    def configured(self, report) -> None:
        super().configured(report)
        self._channels = [self.locate(key) for key in self._keys]
        self._status = self.locate(STATUS)

    def read(self, k: int) -> None:
        CanopenInterface.read(self, k)      # (not super(): the compiled build, rtexo/hardware/*.pxd)
        where = self._status
        self.lead_off = where[0].data[where[1]] & LEAD_OFF_MASK if where and where[0].data else 0

    def samples(self) -> list[float]:
        """This cycle's raw samples (mV), one per configured channel."""
        scale = self.scale
        return [t.data[i] * scale if t.data is not None else 0.0 for t, i in self._channels]
