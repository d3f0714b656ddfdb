"""Benchmark: the compiled hot path against the same code interpreted, in one invocation.

setup.py compiles the modules that have a .pxd beside them (Cython, from their own .py); with
RTEXO_INTERPRETED=1 the same modules run as Python (rtexo/compiled.py). Three figures, each an
alternation of the two so that both see the same hour of this shared host:
- the live loop (sim-plant + rtexo run in realtime, paper config): compute (frames in -> commands
  on the bus) and its Cycle.update part, p50 and p99, ``rounds`` rounds of ``seconds`` each way;
- one controller cycle in-process, back to back (bench/run_all.py: compute), in a fresh process;
- ``rtexo.simulate.simulate`` of the 36 s paper run (no recording), in a fresh process.
Ratios are compiled / interpreted (below 1: the compiled build is faster). Prints JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

_INPROCESS = """
import json, sys
sys.path.insert(0, "bench")
import run_all, rtexo.compiled as c
r = run_all.compute(int(sys.argv[1]))
print(json.dumps({"p50_us": r["p50_us"], "p99_us": r["p99_us"], "mode": c.summary()}))
"""

_SIMULATE = """
import json, time
from rtexo.config import load_config
from rtexo.simulate import simulate
import rtexo.compiled as c
cfg = load_config(None)
t0 = time.perf_counter()
simulate(cfg, "jsic", "synthetic", log=lambda *a, **k: None)
print(json.dumps({"seconds": round(time.perf_counter() - t0, 3), "mode": c.summary()}))
"""


def _env(interpreted: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "RTEXO_INTERPRETED"}
    if interpreted:
        env["RTEXO_INTERPRETED"] = "1"
    return env


def _child(code: str, *args: str, interpreted: bool) -> dict:
    res = subprocess.run([sys.executable, "-c", code, *args], cwd=ROOT, env=_env(interpreted), capture_output=True,
                         text=True, timeout=600)
    if res.returncode != 0:
        raise RuntimeError(res.stderr[-500:])
    return json.loads(res.stdout.strip().splitlines()[-1])


def _live(seconds: float, interpreted: bool) -> dict:
    from run_all import realtime_run
    saved = os.environ.get("RTEXO_INTERPRETED")
    os.environ.pop("RTEXO_INTERPRETED", None)
    if interpreted:
        os.environ["RTEXO_INTERPRETED"] = "1"
    try:
        r = realtime_run(seconds)
    finally:
        os.environ.pop("RTEXO_INTERPRETED", None)
        if saved is not None:
            os.environ["RTEXO_INTERPRETED"] = saved
    if "error" in r:
        raise RuntimeError(r["error"])
    return {"compute_p50": r["compute_us"]["p50"], "compute_p99": r["compute_us"]["p99"],
            "update_p50": r["compute_update_us"]["p50"], "update_p99": r["compute_update_us"]["p99"]}


def run(rounds: int = 2, seconds: float = 10.0, cycles: int = 8000) -> dict:
    from rtexo.compiled import hot_modules
    out: dict = {"compiled.hot_modules": len(hot_modules())}
    live = {False: [], True: []}
    inproc = {False: [], True: []}
    sim = {False: [], True: []}
    modes = {}
    for _ in range(rounds):
        for interpreted in (False, True):
            live[interpreted].append(_live(seconds, interpreted))
            r = _child(_INPROCESS, str(cycles), interpreted=interpreted)
            modes[interpreted] = r["mode"]
            inproc[interpreted].append(r)
    for interpreted in (False, True):
        sim[interpreted].append(_child(_SIMULATE, interpreted=interpreted)["seconds"])
    med = statistics.median
    for key in ("compute_p50", "compute_p99", "update_p50", "update_p99"):
        c, i = med(x[key] for x in live[False]), med(x[key] for x in live[True])
        out[f"compiled.live_{key}_us"] = round(c, 2)
        out[f"compiled.live_{key}_us_interpreted"] = round(i, 2)
        out[f"compiled.live_{key}_ratio"] = round(c / i, 3)
    for key in ("p50_us", "p99_us"):
        c, i = med(x[key] for x in inproc[False]), med(x[key] for x in inproc[True])
        out[f"compiled.inprocess_{key}"] = round(c, 2)
        out[f"compiled.inprocess_{key}_interpreted"] = round(i, 2)
        out[f"compiled.inprocess_{key.split('_')[0]}_ratio"] = round(c / i, 3)
    c, i = sim[False][0], sim[True][0]
    out.update({"compiled.simulate_seconds": c, "compiled.simulate_seconds_interpreted": i,
                "compiled.simulate_ratio": round(c / i, 3), "compiled.mode": modes[False],
                "compiled.mode_interpreted": modes[True]})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds of the live loop (default 2)")
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds of each live round (default 10)")
    args = ap.parse_args(argv)
    print(json.dumps(run(args.rounds, args.seconds), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
