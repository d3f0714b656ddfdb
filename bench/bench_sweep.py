"""Benchmark: rtexo sweep's throughput on this machine against the serial anchor measured in the
same invocation: the same kind of run (36 s of JS-IC on config/paper.yaml) one after another on
the cycle code.

- ``sweep.runs_per_s``: ``--runs`` JS-IC runs over a grid of K_P, K_D (the vectorised lanes of
  rtexo/sweep.py, one group per core; each lane is its single run bit for bit);
- ``sweep.processes_runs_per_s``: the same kind of runs, one process per run (``--no-vectorise``);
- ``sweep.serial_runs_per_s``: ``--serial-runs`` runs one after another in one process;
- ``sweep.speedup_vs_serial`` = runs_per_s / serial_runs_per_s.
Prints JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time


def grid(n: int) -> list[dict]:
    """n JS-IC gain sets: K_P scaled over [0.5, 1.5] of the paper's, K_D2 over [1, 3]."""
    return [{"controllers.jsic.K_P": [400.0 * (0.5 + i / n), 120.0 * (0.5 + ((i * 7) % n) / n)],
             "controllers.jsic.K_D[1]": 1.0 + 2.0 * ((i * 13) % n) / n} for i in range(n)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=36.0, help="seconds of RUNNING per run (default 36)")
    ap.add_argument("--runs", type=int, default=1000, help="runs of the vectorised sweep (default 1000)")
    ap.add_argument("--process-runs", type=int, default=4, help="runs of the one-process-per-run sweep (default 4)")
    ap.add_argument("--serial-runs", type=int, default=2, help="runs one after another (default 2)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args(argv)
    from rtexo import sweep
    from rtexo.config import DEFAULT_CONFIG, read_yaml
    raw, src = read_yaml(DEFAULT_CONFIG), str(DEFAULT_CONFIG)
    out = {"sweep.duration_s": args.duration, "sweep.workers": args.workers}

    def timed(runs, **kw):
        t0 = time.perf_counter()
        res = sweep.sweep(raw, src, runs, "jsic", args.duration, **kw)
        return time.perf_counter() - t0, res

    t, res = timed(grid(args.runs), workers=args.workers)
    out.update({"sweep.runs": args.runs, "sweep.seconds": round(t, 3), "sweep.runs_per_s": round(args.runs / t, 3),
                "sweep.vectorised_lanes": res["meta"]["vectorised_lanes"], "sweep.executor": res["meta"]["executor"]})
    errors = res["meta"]["errors"]
    if args.process_runs:
        t, res = timed(grid(args.process_runs), workers=args.workers, vectorise=False)
        out.update({"sweep.processes_runs": args.process_runs, "sweep.processes_seconds": round(t, 3),
                    "sweep.processes_runs_per_s": round(args.process_runs / t, 4)})
        errors += res["meta"]["errors"]
    t, res = timed(grid(args.serial_runs), workers=1, vectorise=False)
    errors += res["meta"]["errors"]
    serial = args.serial_runs / t
    out.update({"sweep.serial_runs": args.serial_runs, "sweep.serial_seconds": round(t, 3),
                "sweep.serial_runs_per_s": round(serial, 4),
                "sweep.speedup_vs_serial": round(out["sweep.runs_per_s"] / serial, 1),
                "sweep.seconds_for_1000_runs": round(1000 / out["sweep.runs_per_s"], 1), "sweep.errors": errors})
    print(json.dumps(out, indent=2))
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
