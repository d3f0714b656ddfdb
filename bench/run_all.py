"""All benchmarks in one invocation, each beside its anchor measured in the same run:
cyclictest for the loop's wake-up jitter, a no-work echo for the sense -> actuate latency, a
naive numpy loop for the simulation speed. Writes bench/results.json and bench/results.md.

    make bench            # about 8 minutes
    make bench-long       # the same with 10-minute realtime runs

Definitions (all microseconds):
- loop jitter: wake-up latency of the controller's cycle = time it woke minus its absolute
  deadline (what cyclictest measures for its own thread); late_500us_per_10k: cycles later than
  500 us, per 10 000.
- loop.compute_p50_us / loop.compute_p99_us: what users get: the live loop's own figure in the
  realtime run below, from the cycle's frames complete to its commands on the bus (Cycle.update
  and the send), as the loop's statistics measure it; loop.compute_update_* and
  loop.compute_send_* are its two parts (the send: the bus's system call, on udp_loopback a
  multicast datagram delivered to every member socket).
- compute: one cycle of the controller (frames in decoded, EMG pipeline, impedance filter, law,
  clamp, frames out encoded), in-process without a bus, back to back (the isolated figure), and
  compute.after_sleep: the same with a 0.7 ms sleep before each update, as the live loop sleeps
  between cycles: the difference between the isolated and the live figure is mostly this (the
  process's working set goes cold while its vCPU halts).
- latency: SYNC(k) sent by the controller -> torque command for k received by the plant;
  latency.parts splits it (bench_latency.split); anchors: the no-work echo sleeping in select()
  and polling under SCHED_FIFO (rtexo's own setting, docs/timing.md "Polling").
- compiled: the compiled hot path (setup.py) against the same modules with RTEXO_INTERPRETED=1,
  alternating: the live loop's compute and update, one cycle in-process, the paper simulation;
  ratios compiled / interpreted (bench/bench_compiled.py).
- latency_ab: the same sense -> actuate (bench/bench_latency.py) of this checkout and of the last
  commit before standard CANopen (bench/bench_latency_ab.py), alternating in 2 rounds each, each
  round beside its own polling echo; medians, and the p99 ratio now / before (issue 10).
- telemetry.put_p99_us: zenoh put() of a state batch, inside the loop.
- exo4dof.loop.compute_p50/p99_us: the live loop's compute of config/exo4dof.yaml (4 drives,
  3 muscles, pinocchio's model, 500 Hz) in a 10 s realtime run of its own.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))


def pct(a, q):
    return round(float(np.percentile(a, q)), 2) if len(a) else None


def _cyclictest_hist(exe: str, seconds: float) -> tuple[np.ndarray, int]:
    loops = int(seconds * 1000)
    res = subprocess.run([exe, "-m", "-p", "80", "-i", "1000", "-l", str(loops), "-q", "-h", "20000"],
                         capture_output=True, text=True, timeout=seconds + 60)
    hist = np.zeros(20001)
    overflows = 0
    for line in res.stdout.splitlines():
        if line.startswith("#"):
            if line.startswith("# Histogram Overflows:"):
                overflows = int(line.split(":")[1].split()[0])
            continue
        parts = line.split()
        if len(parts) >= 2 and parts[0].isdigit():
            hist[int(parts[0])] += int(parts[1])
    return hist, overflows


def cyclictest(seconds: float, then=None) -> tuple[dict, object]:
    """cyclictest -m -p 80 at 1 kHz for ``seconds`` in two halves, bracketing ``then()`` (the loop
    under test) so both sample the same stretch of this host's noise. -> (figures, then's result)"""
    exe = shutil.which("cyclictest")
    if exe is None:
        return {"error": "cyclictest not installed (apt-get install rt-tests)"}, then() if then else None
    hist, overflows = _cyclictest_hist(exe, seconds / 2)
    between = then() if then else None
    h2, o2 = _cyclictest_hist(exe, seconds / 2)
    hist, overflows = hist + h2, overflows + o2
    n = int(hist.sum()) + overflows
    cdf = np.cumsum(hist) / max(n, 1)
    q = lambda p: int(np.searchsorted(cdf, p))  # noqa: E731
    mx = max((i for i in range(len(hist)) if hist[i]), default=0)
    late = int(hist[500:].sum()) + overflows
    return {"cycles": n, "p99_us": q(0.99), "p999_us": q(0.999), "max_us": mx if not overflows else ">20000",
            "late_500us_per_10k": round(late * 1e4 / max(n, 1), 2)}, between


def realtime_run(seconds: float, config: str | None = None) -> dict:
    """sim-plant + rtexo run in realtime, with telemetry on, for ``seconds`` of RUNNING (of
    ``config``, default config/paper.yaml)."""
    cfg_args = ["--config", config] if config else []
    channel = f"udp_loopback:239.74.163.2:{random.randint(20000, 59999)}"
    zc, zp = (f"tcp/127.0.0.1:{random.randint(20000, 59999)}" for _ in range(2))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        plant = subprocess.Popen([sys.executable, "-m", "sim_plant", "run", *cfg_args, "--bus", channel, "--quiet",
                                  "--zenoh-listen", zp, "--latency", str(tmp / "cmd.npy")], cwd=ROOT,
                                 stderr=subprocess.DEVNULL)
        time.sleep(1.5)
        ctrl = subprocess.run([sys.executable, "-m", "rtexo", "run", *cfg_args, "--bus", channel, "--duration", str(seconds),
                               "--stats", str(tmp / "loop.json"), "--zenoh-listen", zc, "--quiet"], cwd=ROOT,
                              capture_output=True, text=True, timeout=seconds * 2 + 60)
        plant.terminate()
        plant.wait(timeout=20)
        if ctrl.returncode != 0:
            return {"error": f"rtexo run exited {ctrl.returncode}: {ctrl.stderr[-500:]}"}
        loop = json.loads((tmp / "loop.json").read_text())
        lat = np.load(tmp / "loop.json.latency.npy") * 1e6
        sync = np.load(tmp / "loop.json.sync.npy")
        cmd = np.load(tmp / "cmd.npy")
    from bench_latency import split
    parts = split(sync, cmd)
    return {"cycles": int(len(lat)), "p99_jitter_us": pct(lat, 99), "p999_jitter_us": pct(lat, 99.9),
            "max_jitter_us": round(float(lat.max()), 2), "late_500us_per_10k": round(float((lat > 500).sum()) * 1e4 / len(lat), 2),
            "cpu_percent": loop.get("cpu_percent"), "overruns": loop.get("overruns"), "skipped": loop.get("skipped"),
            "overruns_after_cycle": loop.get("overruns_after_cycle"),
            "stale_cycles": loop.get("stale_cycles"), "realtime": loop.get("realtime"),
            "compute_us": loop.get("compute_us"), "compute_update_us": loop.get("compute_update_us"),
            "compute_send_us": loop.get("compute_send_us"),
            "latency_p50_us": parts["total"]["p50_us"], "latency_p99_us": parts["total"]["p99_us"],
            "latency_parts": {name: parts[name] for name in ("answers", "compute", "delivery")},
            "put_p99_us": (loop.get("publish") or {}).get("p99_us"), "put_max_us": (loop.get("publish") or {}).get("max_us"),
            "period_us": loop.get("period_us")}


def compute(cycles: int = 20000, sleep_s: float = 0.0, config: Path | None = None, skip: int = 100) -> dict:
    """One controller cycle in-process, the isolated figure: receive the plant's frames,
    update(); no bus; ``sleep_s`` before each update (0: back to back); of ``config`` (default
    config/paper.yaml), the first ``skip`` cycles left out. The live loop's own figure is
    loop.compute_p99_us."""
    sys.path.insert(0, str(ROOT / "tests"))
    from nodes import NodePair

    from rtexo.config import load_config
    pair = NodePair(load_config(config) if config is not None else None)
    ctrl, plant = pair.c, pair.p
    times = np.zeros(cycles)
    clock = time.perf_counter
    import gc
    gc.collect()
    gc.freeze()
    for k in range(cycles):
        frames = []
        for cid, d in ctrl.sync(k):
            frames += plant.on_frame(cid, d)
        plant.advance()
        if sleep_s:
            time.sleep(sleep_s)
        t0 = clock()
        for cid, d in frames:
            ctrl.receive(cid, d)
        cmds = ctrl.update(k)
        times[k] = clock() - t0
        for cid, d in cmds:
            plant.on_frame(cid, d)
    gc.unfreeze()
    t = times[skip:] * 1e6
    return {"p50_us": pct(t, 50), "p99_us": pct(t, 99), "max_us": round(float(t.max()), 2), "cycles": len(t)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="rtexo benchmarks; writes bench/results.json and results.md")
    ap.add_argument("--long", action="store_true", help="10-minute realtime runs")
    ap.add_argument("--out", default=str(ROOT / "bench"))
    args = ap.parse_args(argv)
    rt_s = 600.0 if args.long else 30.0
    ct_s = 600.0 if args.long else 30.0
    t_all = time.monotonic()
    def loop_run():
        print(f"bench: rtexo realtime loop {rt_s:g} s (plant + controller, telemetry on) ...", file=sys.stderr,
              flush=True)
        return realtime_run(rt_s)
    print(f"bench: cyclictest {ct_s / 2:g} s, the loop, cyclictest {ct_s / 2:g} s ...", file=sys.stderr, flush=True)
    ct, rt = cyclictest(ct_s, then=loop_run)
    print("bench: latency anchors (no-work echo, sleeping and polling) 2 x 10 s ...", file=sys.stderr, flush=True)
    from bench_latency import anchor
    an = anchor(10.0)
    an_spin = anchor(10.0, spin=True)
    print("bench: compute per cycle, back to back and after a sleep ...", file=sys.stderr, flush=True)
    cp = compute()
    cp_sleep = compute(5000, sleep_s=0.0007)
    print("bench: the Foxglove bridge beside the loop, 2 x (8 s alone, 8 s attached) ...", file=sys.stderr, flush=True)
    import bench_foxglove
    try:
        fox = bench_foxglove.run(8.0, 2)
    except Exception as exc:          # noqa: BLE001 - a failed part is reported, the rest still runs
        fox = {"foxglove.error": f"{type(exc).__name__}: {exc}"}
    print("bench: the 4-DOF exoskeleton's live loop (config/exo4dof.yaml, 500 Hz) 10 s ...", file=sys.stderr, flush=True)
    rt4 = realtime_run(10.0, str(ROOT / "config" / "exo4dof.yaml"))
    print("bench: rigid-body models (closed form, URDF, 4-DOF) ...", file=sys.stderr, flush=True)
    import bench_models
    with contextlib.redirect_stdout(io.StringIO()):
        models = bench_models.main(["--calls", "5000"])
    print("bench: simulation vs naive numpy ...", file=sys.stderr, flush=True)
    import bench_simulate
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        bench_simulate.main(["--repeat", "3"])
    sim = json.loads(buf.getvalue())
    print("bench: rtexo sweep (vectorised lanes, one process per run, serial) ...", file=sys.stderr, flush=True)
    import bench_sweep
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        # issue 13 asks for 1000 runs in 60 s: measured, not extrapolated from fewer (each group's
        # pilot run is a fixed cost that fewer runs would overweight)
        bench_sweep.main(["--runs", "1000", "--process-runs", "2", "--serial-runs", "1"])
    sweep = json.loads(buf.getvalue())
    print("bench: sense -> actuate against the pre-CANopen code, 2 x 2 alternating rounds of 15 s ...",
          file=sys.stderr, flush=True)
    import bench_latency_ab
    try:
        with contextlib.redirect_stderr(io.StringIO()):
            ab = bench_latency_ab.summary(bench_latency_ab.run(2, 15.0, 6.0))
    except (Exception, SystemExit) as exc:     # noqa: BLE001 - e.g. a clone without the history
        ab = {"latency_ab.error": f"{type(exc).__name__}: {exc}"}
    print("bench: the compiled hot path against the same modules interpreted, 2 alternating rounds ...",
          file=sys.stderr, flush=True)
    import bench_compiled
    try:
        with contextlib.redirect_stderr(io.StringIO()):
            compiled = bench_compiled.run(2, 10.0)
    except Exception as exc:          # noqa: BLE001 - a failed part is reported, the rest still runs
        compiled = {"compiled.error": f"{type(exc).__name__}: {exc}"}
    from rtexo.busload import load_percent
    from rtexo.config import load_config
    results = {
        "loop.p99_jitter_us": rt.get("p99_jitter_us"), "loop.p999_jitter_us": rt.get("p999_jitter_us"),
        "loop.max_jitter_us": rt.get("max_jitter_us"), "loop.late_500us_per_10k": rt.get("late_500us_per_10k"),
        "loop.cyclictest_p99_us": ct.get("p99_us"), "loop.cyclictest_p999_us": ct.get("p999_us"),
        "loop.cyclictest_max_us": ct.get("max_us"),
        "loop.cyclictest_late_500us_per_10k": ct.get("late_500us_per_10k"),
        "loop.p99_ratio_to_cyclictest": (round(rt["p99_jitter_us"] / ct["p99_us"], 2)
                                         if rt.get("p99_jitter_us") and ct.get("p99_us") else None),
        "loop.cpu_percent": rt.get("cpu_percent"), "loop.overruns": rt.get("overruns"),
        "loop.skipped": rt.get("skipped"), "loop.stale_cycles": rt.get("stale_cycles"), "loop.cycles": rt.get("cycles"),
        "loop.sched_fifo": (rt.get("realtime") or {}).get("sched_fifo"),
        "loop.compute_p50_us": (rt.get("compute_us") or {}).get("p50"),
        "loop.compute_p99_us": (rt.get("compute_us") or {}).get("p99"),
        # its two parts: Cycle.update, and the send of the commands (the bus's system call)
        "loop.compute_update_p50_us": (rt.get("compute_update_us") or {}).get("p50"),
        "loop.compute_update_p99_us": (rt.get("compute_update_us") or {}).get("p99"),
        "loop.compute_send_p50_us": (rt.get("compute_send_us") or {}).get("p50"),
        "loop.compute_send_p99_us": (rt.get("compute_send_us") or {}).get("p99"),
        "compute.p50_us": cp["p50_us"], "compute.p99_us": cp["p99_us"], "compute.max_us": cp["max_us"],
        "compute.after_sleep_p50_us": cp_sleep["p50_us"], "compute.after_sleep_p99_us": cp_sleep["p99_us"],
        "latency.p50_us": rt.get("latency_p50_us"), "latency.p99_us": rt.get("latency_p99_us"),
        "latency.anchor_p50_us": an["p50_us"], "latency.anchor_p99_us": an["p99_us"],
        "latency.anchor_spin_p50_us": an_spin["p50_us"], "latency.anchor_spin_p99_us": an_spin["p99_us"],
        "latency.parts": rt.get("latency_parts"),
        **ab,
        **compiled,
        "loop.overruns_after_cycle": rt.get("overruns_after_cycle"),
        **{k: v for k, v in sim.items() if k.startswith("simulate.") and k != "simulate.runs"
           and k != "simulate.end_to_end_runs"},
        **sweep,
        "telemetry.put_p99_us": rt.get("put_p99_us"), "telemetry.put_max_us": rt.get("put_max_us"),
        "bus_load.worst_case_percent": round(load_percent(load_config()), 2),
        **fox,
        "models.simulate_36s": models.get("simulate_36s"),
        "models.per_cycle": models.get("per_cycle"),
        "models.exo4dof_cycle": models.get("exo4dof_cycle"),
        "exo4dof.loop.compute_p50_us": (rt4.get("compute_us") or {}).get("p50"),
        "exo4dof.loop.compute_p99_us": (rt4.get("compute_us") or {}).get("p99"),
        "exo4dof.loop.compute_update_p99_us": (rt4.get("compute_update_us") or {}).get("p99"),
        "exo4dof.loop.compute_send_p99_us": (rt4.get("compute_send_us") or {}).get("p99"),
        "exo4dof.loop.p99_jitter_us": rt4.get("p99_jitter_us"), "exo4dof.loop.overruns": rt4.get("overruns"),
        "exo4dof.loop.stale_cycles": rt4.get("stale_cycles"), "exo4dof.error": rt4.get("error"),
        "meta.long": args.long, "meta.seconds": round(time.monotonic() - t_all, 1),
        "meta.host": os.uname().nodename, "meta.errors": [x["error"] for x in (ct, rt, rt4) if "error" in x],
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    lines = ["| key | value |", "| --- | --- |"] + [f"| `{k}` | {v} |" for k, v in results.items()]
    (out / "results.md").write_text("# rtexo benchmarks\n\n" + "\n".join(lines) + "\n")
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
