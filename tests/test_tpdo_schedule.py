"""When the controller expects a TPDO sent on every n-th SYNC (rtexo/hardware/canopen.py, Tpdo):
a device counts the SYNCs it receives, so cycles the loop skipped (no SYNC went out) move the
TPDO's phase. The controller's model follows, so a cycle's frames are complete when the device's
answer is in, and no cycle waits out its collect window for a frame that is not coming (before
the model, every 10th cycle did after the first skip: the statusword TPDO)."""
from __future__ import annotations

from nodes import NodePair

from rtexo.supervisor import State


def _complete_after_answer(pair: NodePair, k: int) -> bool:
    frames = []
    for can_id, data in pair.c.sync(k):
        frames += pair.p.on_frame(can_id, data)
    pair.p.advance()
    for can_id, data in frames:
        pair.c.receive(can_id, data)
    complete = pair.c.complete(k)
    for can_id, data in pair.c.update(k):
        pair.p.on_frame(can_id, data)
    pair.k = k + 1
    return complete


def test_the_every_10th_sync_statusword_is_expected_where_the_drive_sends_it_after_skipped_cycles():
    pair = NodePair().until_running(extra=50)
    drive = pair.c.drives[0]
    sparse = [t for t in drive.tpdos if t.every > 1]
    assert sparse and sparse[0].every == 10, [t.every for t in drive.tpdos]
    k = pair.k
    incomplete = []
    for skip in (0, 3, 1, 7, 0, 12):                 # SYNCs the loop did not send, then 40 cycles
        k += skip
        for _ in range(40):
            if not _complete_after_answer(pair, k):
                incomplete.append(k)
            k += 1
    assert pair.c.state == State.RUNNING, pair.c.fault_reason
    assert not incomplete, f"cycles waiting for a TPDO the drive did not send: {incomplete[:10]}"
    # and the statusword kept coming, every 10th SYNC the drive received
    assert sparse[0].rx_k is not None and k - sparse[0].rx_k <= 10


def test_a_statusword_seen_off_the_model_resets_its_phase():
    pair = NodePair().until_running(extra=50)
    t = next(t for t in pair.c.drives[0].tpdos if t.every > 1)
    t.phase = (t.phase + 4) % t.every                  # as after a SYNC lost on the bus
    misses = sum(not _complete_after_answer(pair, pair.k) for _ in range(30))
    assert misses <= 1, f"{misses} incomplete cycles: the phase was not taken from the frame"


def test_without_a_sync_start_value_the_drive_counts_from_its_first_sync_and_the_controller_too(tmp_path):
    # a drive without 0x1800:6 (docs/canopen.md, EPOS4 caveat 5): TPDO2 every 10th SYNC from the
    # first SYNC in operational
    import yaml

    from rtexo.config import load_config
    from rtexo.resources import config_path
    raw = yaml.safe_load(config_path("paper.yaml").read_text())
    for dev in raw["devices"]:
        if dev["kind"] == "cia402":
            dev["tpdo"] = [{"objects": [0x6064, 0x606C]}, {"objects": [0x6041], "transmission": 10}]
    path = tmp_path / "no_sync_start.yaml"
    path.write_text(yaml.safe_dump(raw))
    pair = NodePair(load_config(path))
    k = 0
    incomplete = []
    while pair.c.state != State.RUNNING:
        pair.step()
        assert pair.k < 400, pair.c.state.name
    k = pair.k + 7                                      # some SYNCs not sent
    for _ in range(60):
        if not _complete_after_answer(pair, k):
            incomplete.append(k)
        k += 1
    assert not incomplete, incomplete[:10]
