"""Benchmark: sense -> actuate latency over udp_loopback, beside its anchor run in the same
invocation. Prints JSON.

- rtexo: ``sim-plant run`` + ``rtexo run`` in realtime for ``--duration`` s. Latency of cycle k =
  the monotonic time the plant receives the torque command answering SYNC(k) minus the time the
  controller sent SYNC(k) (CLOCK_MONOTONIC is one clock for every process on the host). It spans
  SYNC on the bus, the plant's sampling and state frames, the controller's collect, EMG pipeline,
  law and codec, and the command on the bus.
- anchor: the same exchange with no work at all (ANCHORS.md, "closed loop (3 state frames out,
  torque back)"): a master sends SYNC at 1 kHz, an echo process answers with three 8-byte frames,
  the master answers those with one frame, the echo process stamps its arrival.
"""
from __future__ import annotations

import argparse
import json
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

ECHO = r"""
import sys, time, numpy as np, can
from rtexo.transport import Transport
tx = Transport(can.Bus(interface="udp_loopback", channel=sys.argv[1]))
n = int(sys.argv[2]); out = sys.argv[3]
got = np.zeros((n, 2)); i = 0
print("ready", flush=True)
deadline = time.monotonic() + 120
while i < n and time.monotonic() < deadline:
    tx.wait(0.05)
    for cid, data in tx.poll():
        if cid == 0x80:
            c = data[0]
            for node in (0x181, 0x182, 0x183):
                tx.send(node, bytes([0] * 7 + [c]))
        elif cid == 0x201:
            got[i] = (data[4], time.monotonic()); i += 1
        elif cid == 0x7FF:
            n = i
np.save(out, got[:i])
tx.close()
"""


def anchor(seconds: float) -> dict:
    channel = f"239.74.163.2:{random.randint(20000, 59999)}"
    n = int(seconds * 1000)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "echo.npy"
        echo = subprocess.Popen([sys.executable, "-c", ECHO, channel, str(n), str(out)], cwd=ROOT,
                                stdout=subprocess.PIPE, text=True)
        assert echo.stdout.readline().strip() == "ready"
        import can

        from rtexo.transport import Transport
        tx = Transport(can.Bus(interface="udp_loopback", channel=channel))
        sent = np.zeros(n)
        t0 = time.monotonic() + 0.01
        for k in range(n):
            deadline = t0 + k * 1e-3
            while time.monotonic() < deadline:
                left = deadline - time.monotonic()
                if left > 2e-4:
                    time.sleep(left - 1e-4)
            sent[k] = time.monotonic()
            tx.send(0x80, bytes([k & 0xFF]))
            answers = 0
            until = deadline + 0.0008
            while answers < 3 and time.monotonic() < until:
                tx.wait(until - time.monotonic())
                for cid, data in tx.poll():
                    if cid in (0x181, 0x182, 0x183) and data[7] == (k & 0xFF):
                        answers += 1
            if answers == 3:
                tx.send(0x201, bytes([0, 0, 0, 0, k & 0xFF]))
        time.sleep(0.05)
        tx.send(0x7FF, b"")
        echo.wait(timeout=30)
        tx.close()
        got = np.load(out)
    # join by counter: the echo's commands arrive in order, each answering the SYNC with its counter
    lat = []
    j = 0
    for c, t in got:
        while j < n and (j & 0xFF) != int(c):
            j += 1
        if j < n:
            lat.append(t - sent[j])
            j += 1
    lat = np.array(lat) * 1e6
    return {"p50_us": round(float(np.median(lat)), 1), "p99_us": round(float(np.percentile(lat, 99)), 1),
            "cycles": int(len(lat))}


def rtexo(seconds: float) -> dict:
    channel = f"udp_loopback:239.74.163.2:{random.randint(20000, 59999)}"
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        plant = subprocess.Popen([sys.executable, "-m", "sim_plant", "run", "--bus", channel, "--quiet",
                                  "--latency", str(tmp / "cmd.npy")], cwd=ROOT, stderr=subprocess.PIPE, text=True)
        time.sleep(1.5)
        ctrl = subprocess.run([sys.executable, "-m", "rtexo", "run", "--bus", channel, "--duration", str(seconds),
                               "--stats", str(tmp / "loop.json"), "--quiet"], cwd=ROOT, capture_output=True,
                              text=True, timeout=seconds * 2 + 60)
        plant.terminate()
        plant.wait(timeout=20)
        if ctrl.returncode != 0:
            raise SystemExit(f"rtexo run failed ({ctrl.returncode}): {ctrl.stderr[-2000:]}")
        cmd = np.load(tmp / "cmd.npy")
        sync = np.load(tmp / "loop.json.sync.npy")
        loop = json.loads((tmp / "loop.json").read_text())
    sent = dict(zip(sync[:, 0].astype(int), sync[:, 1]))
    lat = np.array([t - sent[int(k)] for k, t in cmd if int(k) in sent]) * 1e6
    return {"p50_us": round(float(np.median(lat)), 1), "p99_us": round(float(np.percentile(lat, 99)), 1),
            "max_us": round(float(lat.max()), 1), "cycles": int(len(lat)),
            "loop": {k: loop[k] for k in ("period_us", "latency_us", "compute_us", "overruns", "skipped",
                                          "stale_cycles", "late_500us", "realtime")}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--anchor-duration", type=float, default=10.0)
    args = ap.parse_args(argv)
    a = anchor(args.anchor_duration)
    r = rtexo(args.duration)
    out = {"latency.p50_us": r["p50_us"], "latency.p99_us": r["p99_us"], "latency.max_us": r["max_us"],
           "latency.cycles": r["cycles"], "latency.anchor_p50_us": a["p50_us"], "latency.anchor_p99_us": a["p99_us"],
           "latency.p99_ratio_to_anchor": round(r["p99_us"] / a["p99_us"], 2), "loop": r["loop"]}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
