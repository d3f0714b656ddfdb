"""The plant node's frame routing and its split SYNC answer (sim_plant/node.py): a frame reaches
only the devices that consume its identifier, and a service that sends the answer to SYNC before
the cycle's bookkeeping (answer_sync, then finish_sync) gets the same run as on_sync, frame for
frame and bit for bit."""
from __future__ import annotations

import time

from rtexo.config import load_config
from rtexo.cycle import Cycle
from rtexo.fieldbus import cia301
from sim_plant import wearers
from sim_plant.config import plant_config
from sim_plant.canopen_device import ROUTING_EPOCH
from sim_plant.inprocess import PlantBus
from sim_plant.node import PlantNode


class BroadcastPlant(PlantNode):
    """The plant as it was before routing: every frame to every device."""

    def on_frame(self, can_id, data):
        if can_id == cia301.SYNC_ID:
            counter = cia301.decode_sync(data)
            if counter is None:
                return []
            return self.on_sync(counter)[0]
        if self._unsettled:
            self._settle()
        if can_id == cia301.TIME_ID:
            self._on_time(data)
        out = []
        for dev in self.devices:
            out += dev.on_frame(can_id, data)
        return out


def _run(plant_class, split: bool, cycles: int):
    """The controller and a plant of ``plant_class`` in one process -> (frames each way, the
    plant's truth per cycle, the controller's samples)."""
    cfg = load_config()
    pc = plant_config(cfg)
    ctrl, plant = Cycle(cfg, "jsic"), plant_class(pc, wearers.make("synthetic", pc))
    bus = PlantBus(plant)
    ctrl.boot(bus, time.time_ns(), log=lambda line: None)
    for can_id, data in bus.recv_frames():
        ctrl.receive(can_id, data)
    bus.shutdown()
    to_ctrl, truths, samples = [], [], []
    for k in range(cycles):
        frames = []
        truth = None
        for can_id, data in ctrl.sync(k):
            if split and can_id == cia301.SYNC_ID:
                frames += plant.answer_sync(cia301.decode_sync(data))
                truth = plant.finish_sync()
            elif can_id == cia301.SYNC_ID:
                answer, truth = plant.on_sync(cia301.decode_sync(data))
                frames += answer
            else:
                frames += plant.on_frame(can_id, data)
        plant.advance()
        to_ctrl.append(list(frames))
        truths.append(truth)
        for can_id, data in frames:
            ctrl.receive(can_id, data)
        for can_id, data in ctrl.update(k):
            to_ctrl[-1] += plant.on_frame(can_id, data)
        samples.append(ctrl.sample())
    assert ctrl.state.name == "RUNNING", ctrl.state.name
    return to_ctrl, truths, samples


def test_routed_frames_and_the_split_answer_give_the_run_of_broadcast_frames_and_on_sync():
    # 1500 cycles: boot, the enable sequence, RUNNING with TIME every 100th SYNC and heartbeats
    reference = _run(BroadcastPlant, split=False, cycles=1500)
    routed = _run(PlantNode, split=True, cycles=1500)
    for name, a, b in zip(("frames from the plant", "truth", "samples"), reference, routed):
        assert a == b, f"{name} differ from cycle {next(k for k, (x, y) in enumerate(zip(a, b)) if x != y)}"


def test_a_device_consumes_what_its_configuration_says_and_routing_follows_a_remap():
    cfg = load_config()
    pc = plant_config(cfg)
    plant = PlantNode(pc, wearers.make("synthetic", pc))
    drive1, drive2, amp = plant.devices
    assert not drive1.consumes(cia301.NMT_ID)              # not powered on: nothing
    plant.boot()
    rpdo1 = cia301.rpdo_id(1, drive1.node_id)
    for dev in plant.devices:
        assert dev.consumes(cia301.NMT_ID) and dev.consumes(cia301.SYNC_ID)
        assert dev.consumes(cia301.sdo_rx_id(dev.node_id))
        assert not dev.consumes(cia301.sdo_rx_id(dev.node_id % 3 + 1))
    assert drive1.consumes(rpdo1) and not drive2.consumes(rpdo1) and not amp.consumes(rpdo1)
    assert plant.on_frame(rpdo1, bytes(6)) == []                                   # routed, nothing to say
    assert plant._routes[rpdo1] == (drive1,)
    # RPDO1 of drive 1 to another identifier over its own SDO rules (pre-operational): invalid,
    # then valid at 0x2FF
    epoch = ROUTING_EPOCH[0]
    drive1._sdo_write(0x1400, 1, (rpdo1 | 0x80000000).to_bytes(4, "little"))
    drive1._sdo_write(0x1400, 1, (0x2FF).to_bytes(4, "little"))
    assert ROUTING_EPOCH[0] != epoch
    assert drive1.consumes(0x2FF) and not drive1.consumes(rpdo1)
    plant.on_frame(0x2FF, bytes(6))
    assert plant._routes[0x2FF] == (drive1,) and rpdo1 not in plant._routes        # the table was rebuilt
