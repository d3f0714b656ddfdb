"""``rtexo sweep``: many simulated runs of one config at once (SPEC section 11), over config keys,
wearers (synthetic seeds, replay files), model mismatch and the plant's faults.

A run is the config with some keys replaced: dotted paths into the YAML (``controllers.jsic.K_P``,
``plant.wearer.mismatch.hill.f_M0``, ``emg.lowpass_hz``, list items as ``K_P[1]``; sections that
are absent are created) plus a few keys that are not in the file:

| key | what | values |
| --- | --- | --- |
| ``controller`` | the law | jsic, jstc, tsic |
| ``human`` | the wearer model | synthetic, replay:FILE.csv |
| ``seed`` | short for ``plant.wearer.synthetic.seed`` | integers |
| ``emg_fault``, ``drive_fault`` | the plant's own faults (sim_plant/faults.py specs) | a spec or none |
| ``duration`` | seconds of RUNNING | numbers |

``--grid SPEC`` is ``KEY=VALUES`` items separated by ``;`` (or a YAML file ``@FILE`` mapping keys
to lists). VALUES is a YAML list (``[1, 2]``, ``[[400, 120], [200, 60]]``), one value, an integer
range ``A..B`` (inclusive), ``lin(LO, HI, N)`` or ``log(LO, HI, N)``. The grid is every
combination; with ``--sample N`` it is N runs drawn at random (``--seed``): a list is a uniform
choice, and ``uniform(LO, HI)``, ``loguniform(LO, HI)``, ``randint(LO, HI)`` are distributions.

Two ways to run, each row the single ``rtexo simulate`` run of its config (tests/test_sweep.py):
- **vectorised lanes** (``JsicLanes``), when every run is JS-IC on the paper's closed-form arm and
  the runs differ only in controllers.jsic's gains and saturations: one run of the cycle code (the
  pilot) gives everything the gains do not change, then numpy runs every lane's gain-dependent
  path at once, the same arithmetic in the same order, so each lane's samples are the single run's
  bit for bit (numpy's sin and cos are libm's on this machine; tanh is taken per element from
  math). The pilot lane is checked against the pilot run to the bit, and a lane that would fault
  runs on the cycle code. One group of lanes per worker process (or Dask worker).
- **one process per run** otherwise (``--no-vectorise`` forces it): the cycle code itself (CANopen
  frames, state machines, the plant), in parallel over the local cores (concurrent.futures,
  ``--workers``) or on a Dask cluster with ``--cluster ADDRESS`` (dask.distributed).

Output in ``--out DIR``: ``sweep.csv`` (one row per run: its keys, RMS (61) and per phase, max
|u_i|, the bound verdicts, faults), ``sweep.json`` (the same rows and the sweep's meta) and
``sweep_*.png`` (RMS and max |u| against each numeric key).
"""
from __future__ import annotations

import copy
import csv
import itertools
import json
import math
import os
import re
import sys
import time
from pathlib import Path

SPECIAL = ("controller", "human", "emg_fault", "drive_fault", "duration")
ALIASES = {"seed": "plant.wearer.synthetic.seed"}
_STEP = re.compile(r"([^.\[\]]+)|\[(-?\d+)\]")
_RANGE = re.compile(r"^\s*(-?\d+)\s*\.\.\s*(-?\d+)\s*$")
_FUNC = re.compile(r"^\s*(lin|log|uniform|loguniform|randint)\s*\((.*)\)\s*$")


class SweepError(ValueError):
    """A bad --grid (or --sample) spec: one line naming the item."""


# ----------------------------------------------------------------------------------------------
# the grid


def _split(spec: str) -> list[str]:
    """Split on ';' outside brackets and quotes."""
    items, depth, quote, cur = [], 0, None, []
    for ch in spec:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "[({":
            depth += 1
        elif ch in "])}":
            depth -= 1
        elif ch == ";" and depth == 0:
            items.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    items.append("".join(cur))
    return [i.strip() for i in items if i.strip()]


def _numbers(item: str, args: str, count: int) -> list[float]:
    import yaml
    try:
        values = yaml.safe_load(f"[{args}]")
    except yaml.YAMLError:
        values = None
    if not isinstance(values, list) or len(values) != count or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values):
        raise SweepError(f"--grid item {item!r}: expected {count} numbers in the parentheses")
    return values


class Distribution:
    """A value drawn at random for --sample."""

    def __init__(self, kind: str, lo: float, hi: float):
        self.kind, self.lo, self.hi = kind, lo, hi

    def draw(self, rng):
        if self.kind == "uniform":
            return float(rng.uniform(self.lo, self.hi))
        if self.kind == "loguniform":
            return float(math.exp(rng.uniform(math.log(self.lo), math.log(self.hi))))
        return int(rng.integers(int(self.lo), int(self.hi) + 1))

    def __repr__(self):
        return f"{self.kind}({self.lo:g}, {self.hi:g})"


def _values(item: str, key: str, text: str):
    """VALUES of one item -> a list of values or a Distribution."""
    import numpy as np
    import yaml
    m = _RANGE.match(text)
    if m:
        a, b = int(m.group(1)), int(m.group(2))
        if b < a:
            raise SweepError(f"--grid item {item!r}: the range {a}..{b} is empty")
        return list(range(a, b + 1))
    m = _FUNC.match(text)
    if m:
        kind, args = m.group(1), m.group(2)
        if kind in ("lin", "log"):
            lo, hi, n = _numbers(item, args, 3)
            if n != int(n) or n < 1:
                raise SweepError(f"--grid item {item!r}: N must be a positive integer")
            if kind == "log" and not (lo > 0 and hi > 0):
                raise SweepError(f"--grid item {item!r}: log needs positive LO and HI")
            arr = np.linspace(lo, hi, int(n)) if kind == "lin" else np.geomspace(lo, hi, int(n))
            return [float(v) for v in arr]
        lo, hi = _numbers(item, args, 2)
        if not lo < hi or (kind == "loguniform" and lo <= 0):
            raise SweepError(f"--grid item {item!r}: expected LO < HI" + (" and LO > 0" if kind == "loguniform" else ""))
        return Distribution(kind, lo, hi)
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SweepError(f"--grid item {item!r}: not YAML ({str(exc).splitlines()[0]})") from None
    if isinstance(value, list):
        if not value:
            raise SweepError(f"--grid item {item!r}: the list of values is empty")
        return value
    return [value]


_KEY = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*|\[-?\d+\])*$")


def _check_key(item: str, key: str) -> str:
    key = ALIASES.get(key, key)
    if key in SPECIAL:
        return key
    if not _KEY.match(key):
        raise SweepError(f"--grid item {item!r}: {key!r} is not a dotted config key (e.g. controllers.jsic.K_P, "
                         f"controllers.jsic.K_P[1]) nor one of {', '.join(SPECIAL + tuple(ALIASES))}")
    return key


def parse_grid(spec: str) -> dict:
    """--grid SPEC -> {key: list of values or Distribution}, keys in the order given."""
    import yaml
    spec = spec.strip()
    if not spec:
        raise SweepError("--grid is empty: expected KEY=VALUES[;KEY=VALUES...] or @FILE.yaml")
    out: dict = {}
    if spec.startswith("@"):
        path = Path(spec[1:])
        try:
            doc = yaml.safe_load(path.read_text(encoding="utf-8"))
        except (OSError, yaml.YAMLError) as exc:
            raise SweepError(f"--grid {spec}: cannot read it ({exc.__class__.__name__})") from None
        if not isinstance(doc, dict) or not doc:
            raise SweepError(f"--grid {spec}: expected a mapping of keys to lists of values")
        for key, values in doc.items():
            item = f"{key} in {path}"
            key = _check_key(item, str(key))
            out[key] = _values(item, key, values) if isinstance(values, str) else (
                values if isinstance(values, list) and values else [values])
        return out
    for item in _split(spec):
        key, eq, text = item.partition("=")
        if not eq or not key.strip() or not text.strip():
            raise SweepError(f"--grid item {item!r}: expected KEY=VALUES")
        key = _check_key(item, key.strip())
        if key in out:
            raise SweepError(f"--grid item {item!r}: {key} is given twice")
        out[key] = _values(item, key, text.strip())
    return out


def expand(grid: dict, sample: int | None = None, seed: int = 0) -> list[dict]:
    """The runs: every combination of the lists (the first key varies slowest), or ``sample``
    random draws."""
    import numpy as np
    if sample is None:
        bad = [k for k, v in grid.items() if isinstance(v, Distribution)]
        if bad:
            raise SweepError(f"--grid {bad[0]}={grid[bad[0]]!r}: a distribution needs --sample N")
        keys = list(grid)
        return [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]
    if sample < 1:
        raise SweepError(f"--sample {sample}: expected a positive number of runs")
    rng = np.random.default_rng(seed)
    runs = []
    for _ in range(sample):
        run = {}
        for k, v in grid.items():
            run[k] = v.draw(rng) if isinstance(v, Distribution) else v[int(rng.integers(len(v)))]
        runs.append(run)
    return runs


# ----------------------------------------------------------------------------------------------
# one run


def set_path(raw: dict, key: str, value) -> None:
    """raw[key] = value for a dotted key with [i] list items; absent mappings are created."""
    steps = [(s, int(i) if i else None) for s, i in _STEP.findall(key)]
    node = raw
    for n, (name, index) in enumerate(steps):
        last = n == len(steps) - 1
        if index is None:
            if not isinstance(node, dict):
                raise SweepError(f"--grid {key}: {name!r} is below a value that is not a mapping")
            if last:
                node[name] = value
                return
            if not isinstance(node.get(name), (dict, list)):
                node[name] = {}
            node = node[name]
        else:
            if not isinstance(node, list) or not -len(node) <= index < len(node):
                raise SweepError(f"--grid {key}: [{index}] is not an item of a list there")
            if last:
                node[index] = value
                return
            node = node[index]


def run_config(raw: dict, source: str, run: dict):
    """The validated config of a run (its config keys applied to ``raw``) -> Config; ConfigError
    or SweepError for a bad one."""
    from rtexo.config import config_from_dict
    raw = copy.deepcopy(raw)
    for key, value in run.items():
        if key not in SPECIAL:
            set_path(raw, key, value)
    cfg = config_from_dict(raw, source)
    from sim_plant.config import plant_config
    plant_config(cfg)
    return cfg


def _none(v) -> bool:
    return v is None or (isinstance(v, str) and v.strip().lower() in ("", "none", "null"))


def simulate_run(raw: dict, source: str, run: dict, controller: str, duration: float | None):
    """(cfg, RunResult) of one run, quiet."""
    from rtexo.simulate import plant_faults, simulate
    cfg = run_config(raw, source, run)
    faults = plant_faults(cfg, None if _none(run.get("emg_fault")) else run.get("emg_fault"),
                          None if _none(run.get("drive_fault")) else run.get("drive_fault"))
    human = run.get("human")
    result = simulate(cfg, run.get("controller", controller), None if _none(human) else human,
                      run.get("duration", duration), faults=faults, log=lambda *a, **k: None)
    return cfg, result


def row_of(index: int, run: dict, cfg, result, wall: float, digests: bool = False) -> dict:
    """The sweep table's row of one run: its keys, then the metrics (rtexo/report.py)."""
    import hashlib

    import numpy as np

    from rtexo import report
    m = report.metrics(result, cfg)
    row = {"run": index}
    for k, v in run.items():
        row[k] = v if isinstance(v, (int, float, str)) or v is None else json.dumps(v)
    row["controller"] = result.controller
    row["duration_s"] = m.get("duration_s")
    row["rms"] = m.get("rms")
    for p in m.get("rms_phases", []):
        row[f"rms_{p['phase']}"] = p["rms_normalised"]
    for p in m.get("rms_phases", []):
        row[f"rms_error_{p['phase']}"] = p["rms_physical"]
    row["final_abs_xi"] = m.get("final_abs_xi")
    for i, v in enumerate(m.get("max_abs_u", [])):
        row[f"max_abs_u{i + 1}"] = v
    for i, v in enumerate(m.get("cycles_u_at_or_beyond_T", [])):
        row[f"cycles_u{i + 1}_ge_T"] = v
    bounds = m.get("bounds", [])
    for kind in ("clamp", "law", "impedance", "emg", "envelope"):
        of_kind = [b for b in bounds if b["kind"] == kind]
        row[f"{kind}_ok"] = all(b["ok"] for b in of_kind) if of_kind else None
    row["u_within_T"] = all(c == 0 for c in m.get("cycles_u_at_or_beyond_T", [])) if bounds else None
    row["violations"] = len(m.get("violations", []))
    row["bounds_ok"] = not m.get("violations")
    row["final_state"] = m.get("final_state")
    row["fault"] = m.get("fault")
    row["wall_s"] = round(wall, 3)
    if digests:   # the run's arrays, to hold the row to `rtexo simulate` of its config (--digests)
        row["state_sha256"] = hashlib.sha256(np.ascontiguousarray(result.state).tobytes()).hexdigest()
        row["truth_sha256"] = hashlib.sha256(np.ascontiguousarray(result.truth).tobytes()).hexdigest()
    return row


def run_task(task) -> dict:
    """One lane of the sweep (a process or a Dask worker): -> its row, or a row with ``error``."""
    index, raw, source, run, controller, duration, digests = task
    t0 = time.perf_counter()
    try:
        cfg, result = simulate_run(raw, source, run, controller, duration)
    except Exception as exc:      # a lane that fails is a row that says why, not a lost sweep
        row = {"run": index, **{k: v if isinstance(v, (int, float, str)) or v is None else json.dumps(v)
                                for k, v in run.items()}}
        row["error"] = f"{exc.__class__.__name__}: {exc}"
        return row
    return row_of(index, run, cfg, result, time.perf_counter() - t0, digests)


# ----------------------------------------------------------------------------------------------
# vectorised lanes: numpy over runs


_LANE_KEY = re.compile(r"^controllers\.jsic\.(K_P|K_D|M_P|L_P|M_D)(\[\d+\])?$")


def vector_lanes(raw: dict, runs: list[dict], controller: str) -> bool:
    """Runs the vectorised JS-IC lanes can take: JS-IC on the paper's closed-form arm, the lanes
    differing only in controllers.jsic's gains and saturations (the wearer, the plant, the timing
    and everything else shared), no faults."""
    if ((raw.get("robot") or {}).get("model") or {}).get("kind") != "paper2dof":
        return False
    for run in runs:
        if run.get("controller", controller) != "jsic":
            return False
        for key in run:
            if key not in ("controller", "duration") and not _LANE_KEY.match(key):
                return False
    return len({run.get("duration") for run in runs}) == 1


def _sigma_s(x, L, M):
    """(43)-(44) elementwise, rtexo.gsf.sigma_s's arithmetic: numpy where it is exact (the
    identity inside +-L), math.tanh per element outside (numpy's tanh may differ in the last bit)."""
    import numpy as np

    from rtexo.gsf import sigma_s
    out = x.copy()
    outside = np.flatnonzero((x > L) | (x < -L))
    if outside.size:
        xs, Ls, Ms = x.ravel(), np.broadcast_to(L, x.shape).ravel(), np.broadcast_to(M, x.shape).ravel()
        flat = out.ravel()
        for i in outside.tolist():
            flat[i] = sigma_s(xs[i], float(Ls[i]), float(Ms[i]))
    return out


def lane_config(cfg0, raw: dict, run: dict):
    """The config of a lane: ``cfg0`` (the config with no keys applied) with the run's
    controllers.jsic keys validated as that section alone (the other sections are cfg0's, the
    same objects): what run_config gives for such a run, without validating the whole file again."""
    import msgspec

    from rtexo.config import ConfigError, convert, per_joint_fields
    from rtexo.controllers import jsic
    section = copy.deepcopy(raw["controllers"]["jsic"])
    holder = {"controllers": {"jsic": section}}
    for key, value in run.items():
        if key not in SPECIAL:
            set_path(holder, key, value)
    settings = convert(holder["controllers"]["jsic"], jsic.Settings, cfg0.source, "controllers.jsic")
    n = cfg0.n_joints
    for path, value in per_joint_fields(settings, "controllers.jsic"):
        if value is not None and len(value) != n:
            raise ConfigError(cfg0.source, path, f"a list of {n} items, one per joint in joints "
                              f"({', '.join(cfg0.joint_names)})", list(value))
    return msgspec.structs.replace(cfg0, controllers=msgspec.structs.replace(cfg0.controllers, jsic=settings))


class JsicLanes:
    """Many JS-IC runs of one config at once, numpy over the runs (the lanes), each lane's samples
    bit for bit those of `rtexo simulate` of its config (tests/test_sweep.py).

    One run of the cycle code, the pilot (the first lane's config), gives what every lane shares
    because it does not depend on the gains: the boot and the state machine, the reference, the
    EMG estimate tau_e and the impedance filter q_e (the wearer's EMG does not depend on the arm),
    the plant's true tau_e, the state at RUNNING's start (before it every command is zero). The
    lanes then repeat, per cycle and in numpy over lanes, the arithmetic of the cycle code's
    gain-dependent path in the same order: the drives' encoders (rounding to increments), the law
    (21)-(22) (rtexo.model.Y_theta; sigma_s's tanh per element), the clamp (3), the per-mille
    command and the drive's torque, the plant's RK4 of rtexo.model.forward_dynamics. numpy's sin
    and cos are libm's here (float64, as math's); exp and tanh are not used vectorised.

    A lane whose run would leave that path (a fault: the envelope, a frame the drive's plausibility
    check refuses, a non-finite torque) is marked and run on the cycle code instead; the pilot
    lane is checked against the pilot run to the bit, and any difference runs every lane on the
    cycle code (``self.verified``)."""

    STATE_COLS = ("q1", "q2", "dq1", "dq2", "xi1", "xi2", "dxi1", "dxi2", "u1", "u2", "tau1", "tau2")
    TRUTH_COLS = ("q1", "q2", "dq1", "dq2", "tau1", "tau2")

    def __init__(self, raw: dict, source: str, runs: list[dict], duration: float | None):
        from rtexo.simulate import simulate
        self.runs = runs
        cfg0 = run_config(raw, source, {})
        self.cfgs = [lane_config(cfg0, raw, run) for run in runs]
        self.duration = runs[0].get("duration", duration) if runs else duration
        keep: dict = {}
        t0 = time.perf_counter()
        self.pilot = simulate(self.cfgs[0], "jsic", duration=self.duration, log=lambda *a, **k: None, keep=keep)
        self.pilot_seconds = time.perf_counter() - t0
        self.cycle, self.plant = keep["cycle"], keep["plant"]
        self.verified = True

    def run(self, lanes: list[int] | None = None) -> list[int]:
        """Run ``lanes`` (indices into the runs, default all) -> those the vectorised path ran
        (``arrays(n)`` gives their samples); ``self.fallback``: the others; ``self.verified``:
        False when the pilot lane was among them and differs from the pilot run."""
        import numpy as np

        from rtexo.supervisor import State
        lanes = list(range(len(self.runs))) if lanes is None else lanes
        pilot, cycle, plant = self.pilot, self.cycle, self.plant
        cfg0 = self.cfgs[0]
        S, Tr = pilot.state, pilot.truth
        sc, tc = pilot.state_fields.index, pilot.truth_fields.index
        R, L = S.shape[0], len(lanes)
        # shared columns (one value per cycle)
        qd = [S[:, sc(f"qd{i}")] for i in (1, 2)]
        qe = [S[:, sc(f"qe{i}")] for i in (1, 2)]
        v = [S[:, sc(f"dqd{i}")] + S[:, sc(f"dqe{i}")] for i in (1, 2)]
        a = [S[:, sc(f"ddqd{i}")] + S[:, sc(f"ddqe{i}")] for i in (1, 2)]
        te = [S[:, sc(f"tau_e{i}")] for i in (1, 2)]
        te_true = [Tr[:, tc(f"tau_e{i}")] for i in (1, 2)]
        stopped = S[:, sc("state")] == State.STOPPED
        # per-lane gains (lanes x 2)
        g = {k: np.array([getattr(self.cfgs[n].controllers.jsic, k) for n in lanes], dtype=np.float64)
             for k in ("K_P", "K_D", "L_P", "M_P", "M_D")}
        # the drives' and the plant's constants, the floats the cycle code computes
        ctrl, dev = cycle.drives, plant.drives
        rad = [d.rad_per_increment for d in ctrl]
        vel = [d.rad_s_per_velocity_unit for d in ctrl]
        inv_q = [d._inv_q for d in ctrl]
        raw_max = [d._raw_max for d in ctrl]
        step = [d.max_step + 1e-3 for d in ctrl]
        dv = [d.max_dv + 1e-2 for d in ctrl]
        ipr = [d._increments_per_rad() for d in dev]
        nm = [d._nm_per_mille() for d in dev]
        lim = [d.torque_limit_nm for d in dev]
        T = list(cfg0.torque_limits)
        pos_lim, vel_lim = cfg0.position_limits, cfg0.velocity_limits
        th = tuple(cfg0.robot.model.theta)
        pth = tuple(plant.arm.model.theta)
        h = cfg0.cycle.dt / plant.arm.substeps
        substeps = plant.arm.substeps
        i32 = 2 ** 31 - 1
        out_s = np.empty((len(self.STATE_COLS), R, L))
        out_t = np.empty((len(self.TRUTH_COLS), R, L))
        bad = np.zeros(L, dtype=bool)
        q = [np.full(L, Tr[0, tc(f"q{i}")]) for i in (1, 2)]
        dq = [np.full(L, Tr[0, tc(f"dq{i}")]) for i in (1, 2)]
        applied = [np.full(L, Tr[0, tc(f"tau{i}")]) for i in (1, 2)]
        qm_prev = dqm_prev = None
        cmd = None
        t1, t2, t3, t4, t5, t6, t7 = th
        p1, p2, p3, p4, p5, p6, p7 = pth
        sin, cos = np.sin, np.cos

        def accel(q1, q2, dq1, dq2, tau1, tau2):          # rtexo.model.forward_dynamics
            c2, s2 = cos(q2), sin(q2)
            s12 = p7 * sin(q1 + q2)
            h11 = p1 + 2.0 * p2 * c2
            h12 = p2 * c2 + p3
            hh = -p2 * s2
            b1 = tau1 - (hh * dq2 * dq1 + hh * (dq1 + dq2) * dq2 + p4 * dq1 + p6 * sin(q1) + s12)
            b2 = tau2 - (-hh * dq1 * dq1 + p5 * dq2 + s12)
            det = h11 * p3 - h12 * h12
            return (p3 * b1 - h12 * b2) / det, (h11 * b2 - h12 * b1) / det

        for r in range(R):
            if r:
                applied = [np.clip(cmd[i] * nm[i], -lim[i], lim[i]) for i in range(2)]    # the drive: raw x Nm per mille
            out_t[0, r], out_t[1, r], out_t[2, r], out_t[3, r] = q[0], q[1], dq[0], dq[1]
            out_t[4, r], out_t[5, r] = applied
            # the encoders and the controller's decoding
            # (+ 0.0: an integer count has no sign of zero, numpy's rint of -0.3 is -0.0)
            qm = [(np.clip(np.rint(q[i] * ipr[i]), -i32 - 1, i32) + 0.0) * rad[i] for i in range(2)]
            dqm = [(np.clip(np.rint(dq[i] * ipr[i]), -i32 - 1, i32) + 0.0) * vel[i] for i in range(2)]
            for i in range(2):
                lo, hi = pos_lim[i]
                bad |= (qm[i] < lo) | (qm[i] > hi) | (dqm[i] > vel_lim[i]) | (dqm[i] < -vel_lim[i])
                if qm_prev is not None:
                    bad |= (np.abs(qm[i] - qm_prev[i]) > step[i]) | (np.abs(dqm[i] - dqm_prev[i]) > dv[i])
            qm_prev, dqm_prev = qm, dqm
            # (21)-(22): rtexo/controllers/jsic.py with rtexo.model.Y_theta
            xi = [qm[i] - qd[i][r] - qe[i][r] for i in range(2)]
            dxi = [dqm[i] - v[i][r] for i in range(2)]
            v1, v2, a1, a2 = v[0][r], v[1][r], a[0][r], a[1][r]
            c2, s2 = cos(qm[1]), sin(qm[1])
            s12 = t7 * sin(qm[0] + qm[1])
            h12 = t2 * c2 + t3
            hh = -t2 * s2
            y1 = (t1 + 2.0 * t2 * c2) * a1 + h12 * a2 + hh * v2 * v1 + hh * (v1 + v2) * v2 + t4 * v1 \
                + t6 * sin(qm[0]) + s12
            y2 = h12 * a1 + t3 * a2 - hh * v1 * v1 + t5 * v2 + s12
            u = []
            for i, y in ((0, y1), (1, y2)):
                sP = _sigma_s(g["K_P"][:, i] * xi[i], g["L_P"][:, i], g["M_P"][:, i])
                sD = np.clip(g["K_D"][:, i] * dxi[i], -g["M_D"][:, i], g["M_D"][:, i])
                u.append(-sP - sD + y + te[i][r])
            bad |= ~(np.isfinite(u[0]) & np.isfinite(u[1]))
            tau = [np.zeros(L), np.zeros(L)] if stopped[r] else [np.clip(u[i], -T[i], T[i]) for i in range(2)]
            cmd = [np.clip(np.rint(tau[i] * inv_q[i]), -raw_max[i], raw_max[i]) + 0.0 for i in range(2)]
            cols = (qm[0], qm[1], dqm[0], dqm[1], xi[0], xi[1], dxi[0], dxi[1], u[0], u[1], tau[0], tau[1])
            for j, c in enumerate(cols):
                out_s[j, r] = c
            if r == R - 1:
                break
            # the plant over [k, k + 1]: sim_plant/arm.py's RK4 with the net torque held
            n1, n2 = applied[0] - te_true[0][r], applied[1] - te_true[1][r]
            x1, x2, w1, w2 = q[0], q[1], dq[0], dq[1]
            for _ in range(substeps):
                k1 = accel(x1, x2, w1, w2, n1, n2)
                wa = (w1 + 0.5 * h * k1[0], w2 + 0.5 * h * k1[1])
                k2 = accel(x1 + 0.5 * h * w1, x2 + 0.5 * h * w2, wa[0], wa[1], n1, n2)
                wb = (w1 + 0.5 * h * k2[0], w2 + 0.5 * h * k2[1])
                k3 = accel(x1 + 0.5 * h * wa[0], x2 + 0.5 * h * wa[1], wb[0], wb[1], n1, n2)
                wc = (w1 + h * k3[0], w2 + h * k3[1])
                k4 = accel(x1 + h * wb[0], x2 + h * wb[1], wc[0], wc[1], n1, n2)
                x1, x2 = (x1 + h / 6.0 * (w1 + 2.0 * wa[0] + 2.0 * wb[0] + wc[0]),
                          x2 + h / 6.0 * (w2 + 2.0 * wa[1] + 2.0 * wb[1] + wc[1]))
                w1, w2 = (w1 + h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
                          w2 + h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]))
            q, dq = [x1, x2], [w1, w2]

        self._out = (lanes, out_s, out_t, bad)
        self.fallback = [n for j, n in enumerate(lanes) if bad[j]]
        if 0 in lanes and not bad[lanes.index(0)]:
            # the pilot lane against the pilot run, to the bit: else nothing here is trusted
            state, truth = self.arrays(0)
            self.verified = state.tobytes() == S.tobytes() and truth.tobytes() == Tr.tobytes()
        return [n for j, n in enumerate(lanes) if not bad[j]]

    def arrays(self, n: int, into=None):
        """(state, truth) of lane ``n`` of the last ``run``: the pilot's arrays with the lane's
        own columns; ``into``: a (state, truth) pair of copies of the pilot's to fill instead of
        new copies (their lane columns are overwritten by the next call)."""
        lanes, out_s, out_t, _ = self._out
        j = lanes.index(n)
        p = self.pilot
        state, truth = (p.state.copy(), p.truth.copy()) if into is None else into
        for c, col in zip(self.STATE_COLS, out_s[:, :, j]):
            state[:, p.state_fields.index(c)] = col
        for c, col in zip(self.TRUTH_COLS, out_t[:, :, j]):
            truth[:, p.truth_fields.index(c)] = col
        return state, truth


# the lanes of one numpy pass: as many as fit this many bytes of samples (18 columns x 36 201
# cycles x 8 bytes = 5.2 MB a lane for the paper run: 590 lanes). Each numpy call of a cycle costs
# ~1 us plus its elements, so fewer, wider passes are faster: 1000 runs on 2 cores took 65 s in
# passes of 200 lanes, 44 s in one pass per core (bench/bench_sweep.py)
LANE_BYTES = 3 << 30


def run_lanes(raw: dict, source: str, runs: list[dict], controller: str, duration: float | None,
              index0: int = 0, digests: bool = False, progress=None) -> list[dict]:
    """The runs as vectorised JS-IC lanes (JsicLanes, the first run the pilot), their rows; lanes
    it cannot take (and every lane, when the pilot check fails) run on the cycle code here."""
    from rtexo.results import RunResult
    t0 = time.perf_counter()
    engine = JsicLanes(raw, source, runs, duration)
    p = engine.pilot
    rows: list = [None] * len(runs)
    done = 0
    per_lane = (len(JsicLanes.STATE_COLS) + len(JsicLanes.TRUTH_COLS)) * p.state.shape[0] * 8
    lanes_per_pass = max(1, LANE_BYTES // per_lane)
    for start in range(0, len(runs), lanes_per_pass):
        chunk = list(range(start, min(len(runs), start + lanes_per_pass)))
        ok = engine.run(chunk)
        if not engine.verified:
            break
        wall = (time.perf_counter() - t0) / (start + len(chunk))
        buffers = (p.state.copy(), p.truth.copy())         # one lane's arrays at a time
        for n in ok:
            state, truth = engine.arrays(n, buffers)
            result = RunResult("jsic", state, truth, p.wearer, wall, p.counters, p.events, p.state_fields,
                               p.truth_fields)
            row = row_of(index0 + n, runs[n], engine.cfgs[n], result, wall, digests)
            row["lane"] = "vectorised"
            rows[n] = row
            done += 1
            if progress:
                progress(done, len(runs))
    for n, run in enumerate(runs):
        if rows[n] is None:
            rows[n] = run_task((index0 + n, raw, source, run, controller, duration, digests))
            rows[n]["lane"] = "cycle code"
            done += 1
            if progress:
                progress(done, len(runs))
    return rows


def _lanes_task(task) -> list[dict]:
    index0, raw, source, runs, controller, duration, digests = task
    return run_lanes(raw, source, runs, controller, duration, index0, digests)


# ----------------------------------------------------------------------------------------------
# many runs


def run_local(tasks: list, workers: int, progress=None, fn=run_task) -> list:
    """``fn`` of each task over ``workers`` local processes (forked: no re-import per lane), in
    the tasks' order."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    rows = [None] * len(tasks)
    if workers <= 1:
        for n, task in enumerate(tasks):
            rows[n] = fn(task)
            if progress:
                progress(n + 1, len(tasks))
        return rows
    ctx = multiprocessing.get_context("fork")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futures = {pool.submit(fn, task): n for n, task in enumerate(tasks)}
        for done, fut in enumerate(as_completed(futures), start=1):
            rows[futures[fut]] = fut.result()
            if progress:
                progress(done, len(tasks))
    return rows


def dask_client(address: str):
    """A dask.distributed Client of the cluster at ``address``; SweepError when dask is missing."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise SweepError("--cluster needs dask.distributed, which is not installed: "
                         "pip install 'dask[distributed]'") from None
    try:
        return Client(address, timeout="10s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise SweepError(f"--cluster {address}: cannot connect ({exc.__class__.__name__}: {exc})") from None


def run_dask(tasks: list, address: str, progress=None, fn=run_task) -> list:
    """``fn`` of each task on the Dask cluster at ``address``, in the tasks' order."""
    client = dask_client(address)
    try:
        from dask.distributed import as_completed
        futures = client.map(fn, tasks, pure=False)
        index = {f.key: n for n, f in enumerate(futures)}
        rows = [None] * len(tasks)
        for done, fut in enumerate(as_completed(futures), start=1):
            rows[index[fut.key]] = fut.result()
            if progress:
                progress(done, len(tasks))
        return rows
    finally:
        client.close()


def sweep(raw: dict, source: str, runs: list[dict], controller: str = "jsic", duration: float | None = None,
          workers: int | None = None, cluster: str | None = None, progress=None, vectorise: bool = True,
          digests: bool = False) -> dict:
    """Every run validated first (a bad one is a SweepError naming it, before any runs), then run:
    as vectorised JS-IC lanes when they all fit (``vector_lanes``; one group of lanes per worker,
    each with its own pilot), else one process per run. -> {"rows": [...], "meta": {...}}."""
    from rtexo.config import ConfigError
    from rtexo.simulate import plant_faults
    from sim_plant.faults import PlantFaultSpecError
    lanes = vectorise and len(runs) > 1 and vector_lanes(raw, runs, controller)
    cfg0 = None
    for n, run in enumerate(runs):
        try:
            if lanes:
                cfg0 = cfg0 or run_config(raw, source, {})
                lane_config(cfg0, raw, run)
                continue
            cfg = run_config(raw, source, run)
            plant_faults(cfg, None if _none(run.get("emg_fault")) else run.get("emg_fault"),
                         None if _none(run.get("drive_fault")) else run.get("drive_fault"))
        except (ConfigError, PlantFaultSpecError) as exc:
            raise SweepError(f"--grid run {n} ({_describe(run)}): {exc}") from None
        c = run.get("controller", controller)
        from rtexo.controllers import NAMES
        if c not in NAMES:
            raise SweepError(f"--grid run {n}: controller {c!r}: expected one of {', '.join(NAMES)}")
        d = run.get("duration", duration)
        if d is not None and not (isinstance(d, (int, float)) and 0 < d <= 86400):
            raise SweepError(f"--grid run {n}: duration {d!r}: expected seconds in (0, 86400]")
    workers = workers or os.cpu_count() or 1
    t0 = time.perf_counter()
    if lanes:
        groups = min(workers, len(runs))
        if cluster:                     # a group per worker of the cluster
            with dask_client(cluster) as client:
                groups = max(1, min(len(runs), len(client.scheduler_info()["workers"])))
        size = -(-len(runs) // groups)
        tasks = [(g, raw, source, runs[g:g + size], controller, duration, digests) for g in range(0, len(runs), size)]
        done = run_dask(tasks, cluster, None, fn=_lanes_task) if cluster else run_local(tasks, len(tasks), None,
                                                                                          fn=_lanes_task)
        rows = [row for group in done for row in group]
        if progress:
            progress(len(rows), len(rows))
        executor = f"vectorised lanes, {len(tasks)} groups on " + (f"dask {cluster}" if cluster
                                                                    else f"local processes x {len(tasks)}")
    else:
        tasks = [(n, raw, source, run, controller, duration, digests) for n, run in enumerate(runs)]
        rows = run_dask(tasks, cluster, progress) if cluster else run_local(tasks, min(workers, len(tasks)), progress)
        executor = f"dask {cluster}" if cluster else f"local processes x {min(workers, len(tasks))}"
    wall = time.perf_counter() - t0
    meta = {"config": source, "runs": len(runs), "wall_seconds": round(wall, 3),
            "runs_per_s": round(len(runs) / wall, 4) if wall > 0 else None, "executor": executor,
            "vectorised": bool(lanes), "vectorised_lanes": sum(1 for r in rows if r.get("lane") == "vectorised"),
            "controller": controller, "duration_s": duration, "errors": sum(1 for r in rows if "error" in r)}
    return {"rows": rows, "meta": meta}


def _describe(run: dict) -> str:
    return ", ".join(f"{k}={json.dumps(v) if not isinstance(v, str) else v}" for k, v in run.items()) or "no keys"


# ----------------------------------------------------------------------------------------------
# output


def write_table(rows: list[dict], path: Path) -> None:
    """The tidy table: one row per run, the union of the rows' columns in first-seen order."""
    cols: list[str] = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})


def write_plots(rows: list[dict], keys: list[str], out: Path) -> list[str]:
    """RMS (61) and max |u_i| against each numeric swept key (one line per controller)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    files = []
    good = [r for r in rows if "error" not in r and r.get("rms") is not None]
    for key in keys:
        have = [r for r in good if isinstance(r.get(key), (int, float)) and not isinstance(r.get(key), bool)]
        if len(have) < 2:
            continue
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
        for c in sorted({r["controller"] for r in have}):
            sel = sorted((r for r in have if r["controller"] == c), key=lambda r: r[key])
            x = [r[key] for r in sel]
            axes[0].plot(x, [r["rms"] for r in sel], "o-", label=c)
            us = sorted(k for k in sel[0] if k.startswith("max_abs_u"))
            for u in us:
                axes[1].plot(x, [r[u] for r in sel], "o-", label=f"{c} {u[8:]}")
        axes[0].set(xlabel=key, ylabel="RMS (61)", title="RMS of the normalised error")
        axes[1].set(xlabel=key, ylabel="Nm", title="max |u_i| (unclamped)", yscale="log")
        for ax in axes:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        fig.tight_layout()
        name = "sweep_" + re.sub(r"[^A-Za-z0-9_]+", "_", key).strip("_") + ".png"
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        files.append(name)
    return files


def write_outputs(result: dict, keys: list[str], out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    write_table(result["rows"], out / "sweep.csv")
    result["meta"]["plots"] = write_plots(result["rows"], keys, out)
    (out / "sweep.json").write_text(json.dumps(result, indent=2, default=str) + "\n", encoding="utf-8")
    return result


# ----------------------------------------------------------------------------------------------
# command line


def register(sub, config_arg) -> None:
    import argparse
    p = sub.add_parser("sweep", help="many simulated runs over config keys, wearers, mismatch and faults",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Run the config once per combination of the --grid values (or --sample N "
                                   "random draws), each run the single `rtexo simulate` of its config, in "
                                   "parallel over local processes or a Dask cluster. Writes DIR/sweep.csv (a "
                                   "row per run: its keys, RMS (61) and per phase, max |u_i|, bound verdicts, "
                                   "faults), DIR/sweep.json and DIR/sweep_*.png.",
                       epilog="examples:\n"
                              "  rtexo sweep --grid 'controllers.jsic.K_P=[[400,120],[200,60]];seed=1..4'\n"
                              "  rtexo sweep --grid 'controller=[jsic,tsic];plant.wearer.mismatch.hill.f_M0=lin(-0.3,0.3,7)'\n"
                              "  rtexo sweep --grid 'plant.wearer.mismatch.delay_ms=uniform(0,100)' --sample 50\n"
                              "  rtexo sweep --grid 'emg_fault=[none, \"leadoff:biceps@10+2\"]' --duration 20\n"
                              "  rtexo sweep --grid @grid.yaml --cluster tcp://127.0.0.1:8786\n"
                              "keys: dotted config paths (list items as K_P[1]) or controller, human "
                              "(synthetic | replay:CSV), seed, emg_fault, drive_fault, duration; values: YAML "
                              "list, A..B, lin(LO,HI,N), log(LO,HI,N); with --sample also uniform(LO,HI), "
                              "loguniform(LO,HI), randint(LO,HI).")
    config_arg(p)
    p.add_argument("--grid", required=True, metavar="SPEC", help="KEY=VALUES[;KEY=VALUES...] or @FILE.yaml")
    p.add_argument("--sample", type=int, metavar="N", help="N random runs instead of the whole grid")
    p.add_argument("--seed", type=int, default=0, help="the random draws' seed (default 0)")
    p.add_argument("--controller", default="jsic", help="the law where the grid has no controller key (default jsic)")
    p.add_argument("--duration", type=float, metavar="S", help="seconds of RUNNING (default: cycle.duration)")
    p.add_argument("--workers", type=int, metavar="N", help="local processes (default: the CPU count)")
    p.add_argument("--cluster", metavar="ADDRESS", help="run on this dask.distributed scheduler "
                   "(e.g. tcp://127.0.0.1:8786; needs pip install 'dask[distributed]')")
    p.add_argument("--no-vectorise", action="store_true", help="one process per run even where the vectorised "
                   "JS-IC lanes could take them")
    p.add_argument("--digests", action="store_true", help="add each run's SHA-256 of its state and truth arrays "
                   "to its row (to hold a row to `rtexo simulate` of its config)")
    p.add_argument("--out", default="out/sweep", metavar="DIR", help="output folder (default: out/sweep)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_sweep)


class _Progress:
    def __init__(self, quiet: bool):
        self.quiet, self.t0, self.last = quiet, time.perf_counter(), 0.0

    def __call__(self, done: int, total: int) -> None:
        now = time.perf_counter()
        if self.quiet or (done < total and now - self.last < 1.0):
            return
        self.last = now
        rate = done / (now - self.t0) if now > self.t0 else 0.0
        print(f"sweep: {done}/{total} runs ({rate:.2f} runs/s)", file=sys.stderr, flush=True)


def cmd_sweep(args) -> int:
    from rtexo.cli import UsageError
    from rtexo.config import read_yaml
    from rtexo.controllers import NAMES
    if args.controller not in NAMES:
        raise UsageError(f"--controller {args.controller!r}: expected one of {', '.join(NAMES)}")
    if args.duration is not None and not (0 < args.duration <= 86400):
        raise UsageError(f"--duration {args.duration:g}: expected seconds in (0, 86400]")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers {args.workers}: expected at least 1")
    raw = read_yaml(args.config)
    try:
        grid = parse_grid(args.grid)
        runs = expand(grid, args.sample, args.seed)
        if args.cluster:                   # before any run: the missing package is the user's to fix
            try:
                import dask.distributed  # noqa: F401
            except ImportError:
                raise SweepError("--cluster needs dask.distributed, which is not installed: "
                                 "pip install 'dask[distributed]'") from None
        out = Path(args.out)
        if not args.quiet:
            print(f"sweep: {len(runs)} runs of {args.config} "
                  f"({'dask ' + args.cluster if args.cluster else f'{min(args.workers or os.cpu_count() or 1, len(runs))} local processes'})",
                  file=sys.stderr, flush=True)
        result = sweep(raw, str(args.config), runs, args.controller, args.duration, args.workers, args.cluster,
                       _Progress(args.quiet), vectorise=not args.no_vectorise, digests=args.digests)
    except SweepError as exc:
        raise UsageError(str(exc)) from None
    try:
        write_outputs(result, list(grid), out)
    except OSError as exc:
        raise UsageError(f"--out {args.out}: cannot write ({exc.strerror})") from None
    meta = result["meta"]
    if not args.quiet:
        print(f"sweep: {meta['runs']} runs in {meta['wall_seconds']:.1f} s ({meta['runs_per_s']:.2f} runs/s), "
              f"{meta['errors']} failed; wrote {out}/sweep.csv, sweep.json"
              + (", " + ", ".join(meta["plots"]) if meta["plots"] else ""), file=sys.stderr)
    return 1 if meta["errors"] else 0
