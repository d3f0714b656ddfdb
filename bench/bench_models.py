"""Benchmark: the rigid-body models (rtexo.dynamics), all measured in one run: the closed-form
paper arm, the URDF of the same arm and the 4-DOF exoskeleton through pinocchio.

- ``<model>``: per-call time of every method (median, p99 in us), each call timed on its own
  with perf_counter_ns (its own cost, ``timer_overhead_us``, included), over random states within
  the joint limits, passed as lists of floats as the control laws pass them.
- ``per_cycle``: what a cycle pays for the model: the controller's JS-IC update (one
  inverse_dynamics, (22)) and the plant's one RK4 step (four forward_dynamics), median and p99 in
  us, as they run in the loop (``sim_plant.arm.Arm``, ``rtexo.controllers.jsic``).
- ``simulate_36s``: wall seconds of ``rtexo.simulate`` of config/paper.yaml (36 s, JS-IC) with the
  closed form and with ``robot.model: {kind: urdf, path: paper2dof.urdf}``, and their ratio:
  three rounds, the two alternating so that a slow minute of a shared host falls on both; the
  medians (one run of each swung the ratio between 1.25 and 1.48 on this host), each round's
  seconds in ``rounds``.
- ``exo4dof_cycle``: one controller cycle of config/exo4dof.yaml in-process (frames decoded, EMG,
  impedance filter, JS-IC through pinocchio, clamp, frames encoded), p50 / p99 / max in us.

    .venv/bin/python bench/bench_models.py [--calls 20000] [--no-simulate]
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from rtexo.dynamics import Paper2Dof, UrdfModel

ROOT = Path(__file__).resolve().parents[1]
THETA = (2.351, 0.084, 0.102, 2.288, 0.175, 38.465, 1.825)
METHODS = ("inverse_dynamics", "forward_dynamics", "mass_matrix", "coriolis_matrix", "gravity",
           "regressor", "forward_kinematics", "jacobian")


def models() -> dict:
    return {
        "closed_form_2dof": Paper2Dof(THETA),
        "urdf_2dof": UrdfModel(ROOT / "config/urdf/paper2dof.urdf", ["shoulder", "elbow"], "tool",
                               task_frame="plane", task_axes=(0, 1)),
        "urdf_4dof": UrdfModel(ROOT / "config/urdf/exo4dof.urdf",
                               ["shoulder_flexion", "shoulder_abduction", "shoulder_rotation", "elbow_flexion"],
                               "handle"),
    }


def _calls(model, method: str, states):
    f = getattr(model, method)
    if method in ("mass_matrix", "gravity", "forward_kinematics", "jacobian"):
        return [(f, (q,)) for q, _, _ in states]
    if method == "coriolis_matrix":
        return [(f, (q, v)) for q, v, _ in states]
    return [(f, (q, v, a)) for q, v, a in states]


def time_calls(model, method: str, calls: int, seed: int = 1) -> dict:
    rng = np.random.default_rng(seed)
    lo, hi = np.array(model.position_limits).T
    states = [(rng.uniform(lo, hi).tolist(), rng.uniform(-2, 2, model.n).tolist(), rng.uniform(-5, 5, model.n).tolist())
              for _ in range(256)]
    work = _calls(model, method, states)
    clock = time.perf_counter_ns
    out = np.empty(calls)
    for k in range(calls + 1000):                       # the first 1000 warm caches up
        f, args = work[k % 256]
        t0 = clock()
        f(*args)
        t1 = clock()
        if k >= 1000:
            out[k - 1000] = t1 - t0
    us = out / 1000.0
    return {"median_us": round(float(np.median(us)), 3), "p99_us": round(float(np.percentile(us, 99)), 3)}


def timer_overhead(calls: int) -> float:
    clock = time.perf_counter_ns
    out = np.empty(calls)
    for k in range(calls):
        t0 = clock()
        t1 = clock()
        out[k] = t1 - t0
    return round(float(np.median(out)) / 1000.0, 3)


def _summary(ns: np.ndarray) -> dict:
    us = ns / 1000.0
    return {"median_us": round(float(np.median(us)), 3), "p99_us": round(float(np.percentile(us, 99)), 3)}


def per_cycle(model, cycles: int, seed: int = 2) -> dict:
    """The JS-IC update and one plant RK4 step (dt 1 ms, one sub-step) on random states."""
    from rtexo.control import Reference
    from rtexo.controllers.jsic import Law, Settings
    from sim_plant.arm import Arm
    n = model.n
    law = Law(Settings(K_P=(100.0,) * n, K_D=(10.0,) * n, M_P=(10.0,) * n, L_P=(9.0,) * n, M_D=(10.0,) * n),
              type("Cfg", (), {"n_joints": n})(), model)
    arm = Arm(model, [0.5 * (lo + hi) for lo, hi in model.position_limits], [0.0] * n, 1)
    rng = np.random.default_rng(seed)
    lo, hi = np.array(model.position_limits).T
    states = [(rng.uniform(lo, hi).tolist(), rng.uniform(-2, 2, n).tolist(), rng.uniform(-5, 5, n).tolist())
              for _ in range(256)]
    zero = [0.0] * n
    clock = time.perf_counter_ns
    law_ns, arm_ns = np.empty(cycles), np.empty(cycles)
    for k in range(cycles + 1000):
        q, v, a = states[k % 256]
        ref = Reference(q, v, a, zero, zero, zero)
        t0 = clock()
        u, _, _ = law.update(q, v, ref, zero, 1e-3)
        t1 = clock()
        arm.q, arm.dq = q, v
        arm.advance(a, 1e-3)
        t2 = clock()
        if k >= 1000:
            law_ns[k - 1000], arm_ns[k - 1000] = t1 - t0, t2 - t1
    return {"controller_jsic_update": _summary(law_ns), "plant_rk4_step": _summary(arm_ns)}


def simulate_36s(rounds: int = 3) -> dict:
    import copy
    from rtexo.config import config_from_dict, load_config, read_yaml
    from rtexo.simulate import simulate
    raw = read_yaml(ROOT / "config/paper.yaml")
    urdf = copy.deepcopy(raw)
    urdf["robot"]["model"] = {"kind": "urdf", "path": "paper2dof.urdf"}
    runs = {"closed_form_2dof": load_config(ROOT / "config/paper.yaml"),
            "urdf_2dof": config_from_dict(urdf, "paper.yaml with the URDF")}
    seconds: dict = {name: [] for name in runs}
    with contextlib.redirect_stdout(sys.stderr):             # the boot's log lines: not the JSON
        for _ in range(rounds):
            for name, cfg in runs.items():
                seconds[name].append(simulate(cfg, "jsic").wall_seconds)
    out: dict = {name: round(float(np.median(s)), 2) for name, s in seconds.items()}
    out["urdf_over_closed_form"] = round(float(np.median(seconds["urdf_2dof"]) / np.median(seconds["closed_form_2dof"])), 3)
    out["rounds"] = {name: [round(x, 2) for x in s] for name, s in seconds.items()}
    return out


def exo4dof_cycle(cycles: int) -> dict:
    """One controller cycle in-process (bench/run_all.py's compute, on config/exo4dof.yaml, from
    RUNNING on)."""
    from run_all import compute
    return compute(cycles, config=ROOT / "config" / "exo4dof.yaml", skip=300)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--no-simulate", action="store_true", help="leave out the two 36 s simulations")
    args = ap.parse_args(argv)
    result = {"calls_per_figure": args.calls, "timer_overhead_us": timer_overhead(args.calls)}
    arms = models()
    for name, model in arms.items():
        result[name] = {method: time_calls(model, method, args.calls) for method in METHODS}
    result["per_cycle"] = {name: per_cycle(model, args.calls) for name, model in arms.items()}
    if not args.no_simulate:
        result["simulate_36s"] = simulate_36s()
    result["exo4dof_cycle"] = exo4dof_cycle(max(2000, args.calls // 2))
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
