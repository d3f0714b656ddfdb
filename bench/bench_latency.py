"""Benchmark: sense -> actuate latency over udp_loopback, beside its anchor run in the same
invocation. Prints JSON.

- rtexo: ``sim-plant run`` + ``rtexo run`` in realtime for ``--duration`` s. Latency of cycle k =
  the monotonic time the plant receives the torque command answering SYNC(k) minus the time the
  controller sent SYNC(k) (CLOCK_MONOTONIC is one clock for every process on the host). It spans
  SYNC on the bus, the plant's sampling and state frames, the controller's collect, EMG pipeline,
  law and codec, and the command on the bus.
- anchor: the same exchange with no work at all (ANCHORS.md, "closed loop (3 state frames out,
  torque back)"): a master sends SYNC at 1 kHz, an echo process answers with three 8-byte frames,
  the master answers those with one frame, the echo process stamps its arrival. Two variants:
  both ends sleeping in select() between frames (ANCHORS.md's setting), and both ends under
  SCHED_FIFO polling the bus while frames are due, as rtexo and sim-plant do (timing.collect_spin,
  plant.spin_poll): the floor for rtexo's own setting.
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
import os, sys, time, numpy as np, can
from rtexo.transport import Transport
spin = sys.argv[4] == "spin"
if spin:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(79))
tx = Transport(can.Bus(interface="udp_loopback", channel=sys.argv[1]))
n = int(sys.argv[2]); out = sys.argv[3]
got = np.zeros((n, 2)); i = 0
print("ready", flush=True)
deadline = time.monotonic() + 120
while i < n and time.monotonic() < deadline:
    if not spin:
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


def anchor(seconds: float, spin: bool = False) -> dict:
    """The no-work echo; ``spin``: both ends SCHED_FIFO and polling while frames are due."""
    import os
    channel = f"239.74.163.2:{random.randint(20000, 59999)}"
    n = int(seconds * 1000)
    policy = os.sched_getscheduler(0), os.sched_getparam(0)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "echo.npy"
        echo = subprocess.Popen([sys.executable, "-c", ECHO, channel, str(n), str(out), "spin" if spin else "block"],
                                cwd=ROOT, stdout=subprocess.PIPE, text=True)
        assert echo.stdout.readline().strip() == "ready"
        import can

        from rtexo.transport import Transport
        tx = Transport(can.Bus(interface="udp_loopback", channel=channel))
        if spin:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(80))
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
                if not spin:
                    tx.wait(until - time.monotonic())
                for cid, data in tx.poll():
                    if cid in (0x181, 0x182, 0x183) and data[7] == (k & 0xFF):
                        answers += 1
            if answers == 3:
                tx.send(0x201, bytes([0, 0, 0, 0, k & 0xFF]))
        if spin:
            os.sched_setscheduler(0, *policy)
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


def split(sync: np.ndarray, cmd: np.ndarray) -> dict:
    """Sense -> actuate of every cycle the plant stamped, and its parts (microseconds, p50/p99/max).

    ``sync``: the controller's ``--stats`` rows (k, SYNC sent, its answers in, commands out);
    ``cmd``: the plant's ``--latency`` rows (k, first command received). ``total`` = command at
    the plant - SYNC sent; ``answers`` = SYNC sent -> the cycle's frames in at the controller (the
    bus both ways and the plant's sampling); ``compute`` = frames in -> commands sent (ingest, EMG,
    law, codec, two sends); ``delivery`` = commands sent -> first command at the plant."""
    rows = {int(k): i for i, k in enumerate(sync[:, 0])}
    idx = np.array([rows.get(int(k), -1) for k in cmd[:, 0]])
    ok = idx >= 0
    s, t = sync[idx[ok]], cmd[ok, 1]
    parts = {"total": t - s[:, 1], "answers": s[:, 2] - s[:, 1], "compute": s[:, 3] - s[:, 2],
             "delivery": t - s[:, 3]}
    out = {"cycles": int(ok.sum())}
    for name, v in parts.items():
        v = v * 1e6
        out[name] = {"p50_us": round(float(np.median(v)), 1), "p99_us": round(float(np.percentile(v, 99)), 1),
                     "max_us": round(float(v.max()), 1)}
    return out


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
    parts = split(sync, cmd)
    return {**parts["total"], "cycles": parts["cycles"], "parts": parts,
            "loop": {k: loop[k] for k in ("period_us", "latency_us", "compute_us", "overruns", "skipped",
                                          "stale_cycles", "late_500us", "realtime")}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--anchor-duration", type=float, default=10.0)
    args = ap.parse_args(argv)
    a = anchor(args.anchor_duration)
    a_spin = anchor(args.anchor_duration, spin=True)
    r = rtexo(args.duration)
    out = {"latency.p50_us": r["p50_us"], "latency.p99_us": r["p99_us"], "latency.max_us": r["max_us"],
           "latency.cycles": r["cycles"], "latency.anchor_p50_us": a["p50_us"], "latency.anchor_p99_us": a["p99_us"],
           "latency.anchor_spin_p50_us": a_spin["p50_us"], "latency.anchor_spin_p99_us": a_spin["p99_us"],
           "latency.p99_ratio_to_anchor": round(r["p99_us"] / a["p99_us"], 2),
           "latency.p99_ratio_to_anchor_spin": round(r["p99_us"] / a_spin["p99_us"], 2),
           **{f"latency.{name}": r["parts"][name] for name in ("answers", "compute", "delivery")}, "loop": r["loop"]}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
