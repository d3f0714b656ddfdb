"""The traffic is decodable by tools the project did not write (SPEC section 4): config/rtexo.dbc
is what `rtexo dbc` writes for the paper's configuration, and a raw trace `rtexo run --can-log`
takes with python-can's own logger reads back with python-can and decodes with cantools."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import cantools
import can
from ports import free_port

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable


def test_the_shipped_dbc_is_the_configured_mapping():
    res = subprocess.run([PY, "-m", "rtexo", "dbc", "config/paper.yaml"], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout == (ROOT / "config" / "rtexo.dbc").read_text(), \
        "config/rtexo.dbc differs from `rtexo dbc config/paper.yaml`: regenerate it"


def test_a_can_log_trace_reads_back_and_decodes_with_the_dbc(tmp_path):
    port = free_port()
    bus = f"udp_loopback:239.74.163.2:{port}"
    trace = tmp_path / "trace.log"
    plant = subprocess.Popen([PY, "-m", "sim_plant", "run", "--bus", bus, "--mode", "lockstep", "--quiet",
                              "--no-telemetry"], cwd=ROOT, stdin=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(1.0)
        res = subprocess.run([PY, "-m", "rtexo", "run", "--bus", bus, "--mode", "lockstep", "--duration", "0.5",
                              "--no-telemetry", "--can-log", str(trace)], cwd=ROOT, capture_output=True, text=True,
                             timeout=120)
    finally:
        plant.terminate()
        plant.wait(timeout=15)
    assert res.returncode == 0, res.stderr[-3000:]
    frames = list(can.LogReader(str(trace)))
    ids = [m.arbitration_id for m in frames]
    syncs = ids.count(0x080)
    assert syncs > 500, f"expected the trace to hold the run's SYNCs (> 500), got {syncs}"
    assert 0x601 in ids and 0x581 in ids, "expected the boot's SDO exchange with node 1 in the trace"
    db = cantools.database.load_file(str(ROOT / "config" / "rtexo.dbc"))
    tpdo = next(m for m in frames if m.arbitration_id == 0x182)                    # drive 2: position, velocity
    decoded = db.decode_message(0x182, bytes(tpdo.data))
    position = next(v for name, v in decoded.items() if "position" in name.lower())
    assert -4.0 < position < 4.0, f"expected drive 2's position in rad within a turn, got {decoded}"
    rpdo = [m for m in frames if m.arbitration_id == 0x201]
    torques = [next(v for name, v in db.decode_message(0x201, bytes(m.data)).items() if "torque" in name.lower())
               for m in rpdo]
    assert rpdo and max(abs(t) for t in torques) <= 200.0 and any(abs(t) > 1.0 for t in torques), torques[-5:]
