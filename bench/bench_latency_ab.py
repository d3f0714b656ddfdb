"""Benchmark: sense -> actuate of this checkout against the last commit before standard CANopen
(108ae87, the project protocol with a SYNC counter in every frame), on the same host in the same
run, each beside its own no-work echo anchors: issue 10's "no worse than before".

The pre-CANopen tree is checked out from this repository's own history into a temporary git
worktree and run with this checkout's venv (its packages are a superset); bench/bench_latency.py
is the same file in both trees. The two alternate, ``--rounds`` times each, so slow minutes of a
shared host fall on both. Prints JSON: each run's figures and the medians per tree, with the
p99 ratio to the polling anchor (the host's floor for a SYNC, three answers and a command).

    .venv/bin/python bench/bench_latency_ab.py [--rounds 3] [--duration 20]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BEFORE = "108ae87"          # "Seams complete", the commit before the standard-CANopen work began

KEYS = ("latency.p50_us", "latency.p99_us", "latency.anchor_spin_p50_us", "latency.anchor_spin_p99_us",
        "latency.anchor_p99_us", "latency.p99_ratio_to_anchor_spin")


def _run(tree: Path, pythonpath: Path, duration: float, anchor: float) -> dict:
    env = {**os.environ, "PYTHONPATH": str(pythonpath)}
    out = subprocess.run([sys.executable, str(tree / "bench" / "bench_latency.py"), "--duration", str(duration),
                          "--anchor-duration", str(anchor)], cwd=tree, env=env, capture_output=True, text=True,
                         timeout=duration * 4 + anchor * 4 + 120)
    if out.returncode != 0:
        raise SystemExit(f"bench_latency.py in {tree} failed ({out.returncode}): {out.stderr[-1500:]}")
    r = json.loads(out.stdout)
    return {**{k: r[k] for k in KEYS}, **{f"latency.{p}": r[f"latency.{p}"] for p in ("answers", "compute", "delivery")}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--anchor-duration", type=float, default=8.0)
    args = ap.parse_args(argv)
    print(json.dumps(run(args.rounds, args.duration, args.anchor_duration), indent=2))
    return 0


def summary(result: dict) -> dict:
    """The figures bench/run_all.py keeps: each tree's medians and the p99 ratio now / before."""
    now, before = result["median"]["now"], result["median"]["before"]
    out = {"latency_ab.before_commit": result["before_commit"], "latency_ab.rounds": len(result["runs"]["now"])}
    for name, med in (("now", now), ("before", before)):
        out[f"latency_ab.{name}_p50_us"] = med["latency.p50_us"]
        out[f"latency_ab.{name}_p99_us"] = med["latency.p99_us"]
        out[f"latency_ab.{name}_anchor_spin_p99_us"] = med["latency.anchor_spin_p99_us"]
    out["latency_ab.p99_ratio_now_to_before"] = round(now["latency.p99_us"] / before["latency.p99_us"], 3)
    return out


def run(rounds: int, duration: float, anchor_duration: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        old = tmp / "before"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(old), BEFORE], check=True,
                       capture_output=True)
        try:
            # the old tree's packages under their installed names (rtexo_config is config/)
            path = tmp / "path"
            path.mkdir()
            for name, target in (("rtexo", "rtexo"), ("sim_plant", "sim_plant"), ("rtexo_config", "config"),
                                 ("rtexo_tools", "tools")):
                (path / name).symlink_to(old / target)
            runs = {"now": [], "before": []}
            for i in range(rounds):
                for name, tree, pp in (("now", ROOT, ROOT), ("before", old, path)):
                    print(f"bench: sense -> actuate, {name}, round {i + 1} of {rounds} ...", file=sys.stderr,
                          flush=True)
                    runs[name].append(_run(tree, pp, duration, anchor_duration))
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)], capture_output=True)
    med = {name: {k: statistics.median(r[k] for r in rs) for k in KEYS} for name, rs in runs.items()}
    return {"before_commit": BEFORE, "median": med, "runs": runs}


if __name__ == "__main__":
    sys.exit(main())
