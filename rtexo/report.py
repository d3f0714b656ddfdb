"""Run reports: the paper's evaluation (60)-(61), the bounds the analysis claims, and the files
``report.json`` / ``report.md``. Pure computation on recorded columns plus file writing.

A bound is *binding* for a controller when that controller claims it: JS-IC claims (24) (its law
never asks for T_i or more), Assumption 4 (q_e, q_e', q_e'' inside B_ep, B_ev, B_ea, which (24)
rests on), (12) and the safety envelope. The runtime's clamp |tau_i| <= T_i binds every
controller. JS-TC and TS-IC claim none of the rest: their failures are the paper's findings
(TS-IC exceeds T_i at the start, JS-TC diverges once tau_e grows), so they are reported as
observations. A failed binding bound is a violation, and a violation means exit code 3.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from rtexo import controllers
from rtexo.bounds import derive
from rtexo.config import Config
from rtexo.supervisor import State
from rtexo.results import RunResult

FINAL_WINDOW_S = 5.0
# JS-TC's error growth: the wearer is quiet until 8 s (Fig. 1), so the error envelope over the
# second before 8 s is the reference; the growth time is the first instant after 8 s at which
# |xi2| exceeds ERROR_GROWTH_FACTOR times it. An envelope, not the value at 8 s itself, because
# a tracking error that oscillates may cross zero right at 8 s.
ERROR_GROWTH_REFERENCE_S = 8.0
ERROR_GROWTH_REFERENCE_WINDOW_S = 1.0
ERROR_GROWTH_FACTOR = 10.0
ERROR_GROWTH_DEFINITION = (
    f"first t >= {ERROR_GROWTH_REFERENCE_S:g} s with |xi2(t)| > {ERROR_GROWTH_FACTOR:g} x "
    f"max |xi2| over [{ERROR_GROWTH_REFERENCE_S - ERROR_GROWTH_REFERENCE_WINDOW_S:g}, "
    f"{ERROR_GROWTH_REFERENCE_S:g}) s; null if it never does")

# The phases of the paper run (SPEC section 11): the transient from the initial error, the quiet
# wearer (tau_e at its baseline until the synthetic profile's ramp_start_s = 8 s) and the growing
# tau_e. (61) normalises by the whole run's maximum, which the transient sets, so its RMS is mostly
# a measure of the first second; per phase the report gives that same normalised error's RMS over
# the phase and the RMS of the error itself in the law's own units (rad or m).
PHASES = (("transient", 0.0, 2.0), ("quiet", 2.0, 8.0), ("growing_tau_e", 8.0, math.inf))
PHASE_LABELS = {"transient": "transient 0-2 s", "quiet": "2-8 s", "growing_tau_e": "growing tau_e 8 s-end"}

# which controllers each kind of bound binds ("*": all)
_BINDS = {
    "clamp": "*",
    "law": {"jsic"},           # (24): |u_i| < T_i, and the analytic |u_i| <= M_P + M_D + B_D + M_e
    # Assumption 4 (q_e within B_ep, B_ev, B_ea) is a premise of (24), not a torque bound: a real
    # wearer's EMG can break it while |u_i| < T_i still holds, so it is reported, never exit 3
    "impedance": set(),
    "emg": {"jsic"},           # (12), (47)
    "envelope": {"jsic"},      # joints[i].position_limits / velocity_limit (SPEC 6 fault conditions)
}
# |tau_e| <= M_e holds by construction of sigma_s; allow for float rounding only
_TOL = 1e-9


def _binds(kind: str, controller: str) -> bool:
    who = _BINDS[kind]
    return who == "*" or controller in who


def _f(x) -> float | None:
    """A JSON-safe float: NaN and infinities become null."""
    x = float(x)
    return x if math.isfinite(x) else None


def _columns(samples: np.ndarray, fields, names) -> np.ndarray:
    """The named columns of samples, (cycles, len(names)): a view when they are adjacent fields
    (no copy: read it, never write it), else a stacked copy."""
    at = [fields.index(n) for n in names]
    if at and at == list(range(at[0], at[0] + len(at))):
        return samples[:, at[0]:at[0] + len(at)]
    return np.stack([samples[:, i] for i in at], axis=1)


def _cols(result: RunResult, *names: str) -> np.ndarray:
    return _columns(result.state, result.state_fields, names)


def _rows(mask: np.ndarray):
    """A boolean row mask as a slice when its True rows are one block (the RUNNING samples of a
    run are): indexing with it gives a view, not a copy, of the same rows."""
    at = np.flatnonzero(mask)
    if at.size and at[-1] - at[0] + 1 == at.size:
        return slice(int(at[0]), int(at[-1]) + 1)
    return mask


def _n_joints(result: RunResult) -> int:
    return sum(1 for f in result.state_fields if f.startswith("xi") and f[2:].isdigit())


def _joint_cols(result: RunResult, prefix: str, n: int | None = None) -> np.ndarray:
    """The columns prefix1..prefixN of the state samples, (cycles, N)."""
    n = _n_joints(result) if n is None else n
    return _cols(result, *(f"{prefix}{i}" for i in range(1, n + 1)))


def _wearer_joint(cfg: Config) -> int:
    """The joint the wearer acts on most (largest M_e): where the paper looks for error growth."""
    return max(range(cfg.n_joints), key=lambda i: cfg.emg.M_e[i])


def _by_column(f, a: np.ndarray) -> np.ndarray:
    """f(column) for each column of a (cycles, N) -> (N,): what f(a, axis=0) gives for f a max
    or a min (exact, in any order), column by column. numpy reduces a row-major array with few
    columns over axis 0 ~20x slower (paper run: 1.3 ms against 60 us), and the sweep computes
    these metrics once per lane."""
    return np.array([f(a[:, i]) for i in range(a.shape[1])], dtype=np.float64)


def _peak(a: np.ndarray) -> np.ndarray:
    """max |.| of each column of a (cycles, N)."""
    return _by_column(lambda c: np.max(np.abs(c)), a)


def _absmax(a: np.ndarray) -> list[float | None]:
    return [_f(v) for v in _peak(a)] if a.size else [None] * a.shape[1]


def running(result: RunResult) -> np.ndarray:
    """Mask of the samples taken in RUNNING: the paper's evaluation covers these, not the
    graceful stop's hold (or the FAULT samples) that may follow them."""
    if result.state.ndim != 2 or not result.state.shape[0]:
        return np.zeros(0, dtype=bool)
    return result.column("state") == State.RUNNING


def normalised_error(result: RunResult, _xi=None, _run=None) -> np.ndarray:
    """(61): each component of xi divided by its own max |.| over the RUNNING samples; (cycles, 2)
    for every sample. A component that is identically zero stays zero."""
    xi = _joint_cols(result, "xi") if _xi is None else _xi
    run = running(result) if _run is None else _run
    rows = xi[run]
    peak = _peak(rows) if len(rows) else np.zeros(xi.shape[1])
    return np.divide(xi, peak, out=np.zeros_like(xi), where=peak > 0)


def rms_normalised(result: RunResult, _e=None) -> tuple[float, tuple[float, ...]]:
    """(60): sqrt(mean ||e||^2) over the RUNNING samples (the integral form for uniform
    sampling), and the RMS of each normalised component."""
    e = normalised_error(result)[running(result)] if _e is None else _e
    if not e.size:
        return math.nan, (math.nan,) * _n_joints(result)
    per = np.mean(e * e, axis=0)
    return float(np.sqrt(per.sum())), tuple(float(np.sqrt(x)) for x in per)


def rms_phases(result: RunResult, _t=None, _xi=None, _e=None) -> list[dict]:
    """Per phase of PHASES (samples with from_s <= t < to_s among the RUNNING ones): the RMS of
    the (61)-normalised error over the phase (the whole-run normalisation, so the phases' squares
    add up to the total: sum of n_p rms_p^2 = N rms^2) and the RMS of the error itself,
    sqrt(mean ||xi||^2), in the law's units. (``_t``, ``_xi``, ``_e``: those of the RUNNING
    samples, when the caller has them.)"""
    if _t is None:
        run = running(result)
        _t = result.column("t")[run] if run.any() else np.zeros(0)
        _e = normalised_error(result)[run]
        _xi = _joint_cols(result, "xi")[run]
    t, e, xi = _t, _e, _xi
    out = []
    for name, lo, hi in PHASES:
        sel = (t >= lo - 1e-9) & (t < hi - 1e-9)
        n = int(np.count_nonzero(sel))
        out.append({"phase": name, "from_s": lo, "to_s": None if math.isinf(hi) else hi, "samples": n,
                    "rms_normalised": float(np.sqrt(np.mean(np.sum(e[sel] ** 2, axis=1)))) if n else None,
                    "rms_physical": float(np.sqrt(np.mean(np.sum(xi[sel] ** 2, axis=1)))) if n else None})
    return out


def _error_growth(t: np.ndarray, xi2: np.ndarray, tau_e2: np.ndarray) -> tuple:
    """(reference envelope, growth time, tau_e2 at that time); None where undefined."""
    ref_mask = (t >= ERROR_GROWTH_REFERENCE_S - ERROR_GROWTH_REFERENCE_WINDOW_S) & (t < ERROR_GROWTH_REFERENCE_S)
    if not ref_mask.any():
        return None, None, None
    ref = float(np.max(np.abs(xi2[ref_mask])))
    after = np.flatnonzero((t >= ERROR_GROWTH_REFERENCE_S) & (np.abs(xi2) > ERROR_GROWTH_FACTOR * ref))
    if not after.size:
        return ref, None, None
    i = after[0]
    return ref, float(t[i]), float(tau_e2[i])


def _error_space(name: str, cfg: Config) -> str:
    try:
        return controllers.module(name).Law.error_space
    except ValueError:
        return "unknown (not a registered controller)"


def _bound(kind: str, controller: str, name: str, value, limit, ok: bool, unit: str, detail: str = "") -> dict:
    return {"name": name, "kind": kind, "value": _f(value), "limit": _f(limit), "unit": unit,
            "ok": bool(ok), "binding": _binds(kind, controller), "detail": detail}


def metrics(result: RunResult, cfg: Config) -> dict:
    """The paper's metrics and the bound checks for one run (all values JSON-ready).

    The paper's metrics (RMS, final |xi|, error growth, duration) cover the RUNNING samples;
    the bounds cover every recorded sample, the graceful stop included."""
    name = result.controller
    cycles = int(result.state.shape[0]) if result.state.ndim == 2 else 0
    dt = cfg.cycle.dt
    T = cfg.torque_limits
    n = cfg.n_joints
    imp = cfg.impedance
    M_e = cfg.emg.M_e
    run = running(result)
    n_run = int(np.count_nonzero(run))
    counters = result.counters or {}
    m: dict = {"controller": name, "cycles": cycles, "running_cycles": n_run, "duration_s": n_run * dt,
               "final_state": counters.get("final_state"), "fault": counters.get("fault"),
               "wall_seconds": _f(result.wall_seconds),
               "realtime_factor": _f(cycles * dt / result.wall_seconds) if result.wall_seconds > 0 else None,
               "torque_limits": list(T), "B_ep": imp.B_ep, "B_ev": imp.B_ev, "B_ea": imp.B_ea,
               "M_e": list(M_e), "events": [list(e) for e in result.events]}
    if n_run == 0:
        m.update(bounds=[], violations=[], observations=["no RUNNING cycles were recorded"])
        return m

    t = result.column("t")
    xi = _joint_cols(result, "xi", n)
    u = _joint_cols(result, "u", n)
    tau = _joint_cols(result, "tau", n)
    tau_e = _joint_cols(result, "tau_e", n)
    run = _rows(run)
    e_run = normalised_error(result, xi, run)[run]
    rms, rms_parts = rms_normalised(result, e_run)
    t_run, xi_run = t[run], xi[run]
    final = xi_run[t_run >= t_run[-1] - FINAL_WINDOW_S + 0.5 * dt]
    final_parts = _peak(final)
    u_bound = derive(cfg).u_bound
    u_peak = _peak(u)
    tau_peak = _peak(tau)
    at_limit = [int(np.count_nonzero(np.abs(u[:, i]) >= T[i])) for i in range(n)]
    qe = _absmax(_joint_cols(result, "qe", n))
    dqe = _absmax(_joint_cols(result, "dqe", n))
    ddqe = _absmax(_joint_cols(result, "ddqe", n))
    tau_e_peak = _peak(tau_e)
    w = _wearer_joint(cfg)
    ref, t_grow, tau_grow = _error_growth(t_run, xi_run[:, w], tau_e[run, w])
    stale = result.column("stale").astype(np.int64)
    stale_bits = [(f"drive{i + 1}", 1 << i) for i in range(n)] + [("emg", 1 << n)]
    # the envelope is the plant's true motion: a recording without truth (the controller's own,
    # or a recorder's without a plant) has no envelope figures, and says so
    truth = result.truth.ndim == 2 and result.truth.shape[0] > 0
    if truth:
        q_true = _columns(result.truth, result.truth_fields, [f"q{i + 1}" for i in range(n)])
        dq_true = _columns(result.truth, result.truth_fields, [f"dq{i + 1}" for i in range(n)])
        q_lo, q_hi = _by_column(np.min, q_true), _by_column(np.max, q_true)
        dq_peak = _peak(dq_true)

    m.update({
        "error_space": _error_space(name, cfg),
        "rms": _f(rms), "rms_components": [_f(v) for v in rms_parts],
        "rms_phases": rms_phases(result, t_run, xi_run, e_run),
        "normalisation_max_abs_xi": _absmax(xi_run),
        "final_window_s": FINAL_WINDOW_S,
        "final_abs_xi": _f(final_parts.max()), "final_abs_xi_components": [_f(v) for v in final_parts],
        "max_abs_u": [_f(v) for v in u_peak], "max_abs_tau": [_f(v) for v in tau_peak],
        "max_abs_u_running": _absmax(u[run]), "max_abs_tau_running": _absmax(tau[run]),
        "cycles_u_at_or_beyond_T": at_limit, "u_bound_24": list(u_bound),
        "max_abs_qe": qe, "max_abs_dqe": dqe, "max_abs_ddqe": ddqe,
        "max_abs_tau_e": [_f(v) for v in tau_e_peak],
        "max_abs_tau_e_truth": [_f(np.max(np.abs(result.truth_column(f"tau_e{i + 1}")))) for i in range(n)]
                               if truth else None,
        "error_growth_definition": ERROR_GROWTH_DEFINITION,
        "error_growth_reference_abs_xi2": _f(ref) if ref is not None else None,
        "error_growth_time_s": t_grow, "error_growth_tau_e2_nm": tau_grow,
        "stale_cycles": int(np.count_nonzero(stale)),
        "stale_cycles_by_input": {k: int(np.count_nonzero(stale & bit)) for k, bit in stale_bits},
        "q_range": [[_f(q_lo[i]), _f(q_hi[i])] for i in range(n)] if truth else None,
        "max_abs_dq": [_f(v) for v in dq_peak] if truth else None,
    })

    bounds = []
    for i in range(n):
        j = i + 1
        bounds.append(_bound("clamp", name, f"clamp |tau{j}| <= T{j}", tau_peak[i], T[i],
                             tau_peak[i] <= T[i], "Nm"))
        bounds.append(_bound("law", name, f"(24) |u{j}| < T{j}", u_peak[i], T[i], at_limit[i] == 0, "Nm",
                             f"{at_limit[i]} cycles with |u{j}| >= T{j}"))
        bounds.append(_bound("law", name, f"(24) |u{j}| <= M_P + M_D + B_D + M_e", u_peak[i], u_bound[i],
                             u_peak[i] <= u_bound[i], "Nm"))
    for label, peaks, limit, unit in (("q_e", qe, imp.B_ep, "rad"), ("q_e'", dqe, imp.B_ev, "rad/s"),
                                      ("q_e''", ddqe, imp.B_ea, "rad/s^2")):
        sym = {"q_e": "B_ep", "q_e'": "B_ev", "q_e''": "B_ea"}[label]
        for i in range(n):
            bounds.append(_bound("impedance", name, f"Assumption 4 |{label}{i + 1}| <= {sym}", peaks[i], limit,
                                 peaks[i] <= limit, unit))
    for i in range(n):
        bounds.append(_bound("emg", name, f"(12) |tau_e{i + 1}| <= M_e{i + 1}", tau_e_peak[i], M_e[i],
                             tau_e_peak[i] <= M_e[i] + _TOL, "Nm"))
    for i, (lo, hi) in enumerate(cfg.position_limits if truth else ()):
        # report the side with the smaller margin (the exceeded one, if any)
        low_side = q_lo[i] - lo < hi - q_hi[i]
        worst, limit = (q_lo[i], lo) if low_side else (q_hi[i], hi)
        bounds.append(_bound("envelope", name, f"envelope q{i + 1} in [{lo:g}, {hi:g}]", worst, limit,
                             lo <= q_lo[i] and q_hi[i] <= hi, "rad"))
        vmax = cfg.velocity_limits[i]
        bounds.append(_bound("envelope", name, f"envelope |dq{i + 1}| <= {vmax:g}", dq_peak[i], vmax,
                             dq_peak[i] <= vmax, "rad/s"))

    def say(b):
        text = f"{b['name']}: {b['value']:.6g} {b['unit']} vs limit {b['limit']:.6g} {b['unit']}"
        return f"{text} ({b['detail']})" if b["detail"] else text
    m["bounds"] = bounds
    m["violations"] = [say(b) for b in bounds if not b["ok"] and b["binding"]]
    m["observations"] = [say(b) + " (not claimed by this controller)" for b in bounds
                         if not b["ok"] and not b["binding"]]
    m["unchecked"] = [] if truth else ["the envelope (q, dq): no plant truth was recorded"]
    return m


def bounds_violated(m: dict) -> bool:
    """True when a bound the controller claims failed (exit code 3)."""
    return bool(m.get("violations"))


# ----------------------------------------------------------------------------------------------
# files


def _gains(cfg: Config, name: str) -> dict:
    g = getattr(cfg.controllers, name, None)
    if g is None:
        return {}
    out = {"K_P": list(g.K_P), "K_D": list(g.K_D)}
    for extra in ("Gamma", "epsilon", "Gamma_d", "Gamma_k", "Lambda_k"):
        if hasattr(g, extra):
            v = getattr(g, extra)
            out[extra] = list(v) if isinstance(v, tuple) else v
    return out


GAINS_NOTE = ("Table 1 (the gains K_P, K_D, Gamma, epsilon, ...) is missing from the paper's text; "
              "the values here are this project's choices from the configuration file (see its "
              "comments). Any positive diagonal K_P, K_D satisfy JS-IC's analysis and (24) does not "
              "depend on them.")
TABLE2_NOTE = ("Table 2's values are not in the paper's text; the paper states that JS-IC's RMS is below "
               "TS-IC's by a small margin and that JS-TC diverges once tau_e grows.")
# the figures' file names (rtexo.figures writes them) and captions
FIGURES = (
    ("fig1_muscle_torque.png", "Fig. 1: elbow torque estimated from EMG, with the M_e2 bound"),
    ("fig2_errors.png", "Fig. 2: error components (normalised (61) when several controllers)"),
    ("fig3_torques.png", "Fig. 3: applied torques with +-T_i and a zoom of the first second"),
    ("fig4_impedance.png", "Fig. 4: q_e2, q_e2', q_e2'' with +-B_ep, +-B_ev, +-B_ea"),
)


def _clean(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        return _clean(obj.item())
    return obj


def write_reports(results: list[RunResult], cfg: Config, out_dir, extra: dict | None = None) -> dict:
    """Write ``out_dir/report.json`` and ``out_dir/report.md``; return the JSON document."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    per = {r.controller: metrics(r, cfg) for r in results}
    doc = {
        "config": cfg.source,
        "wearer": results[0].wearer if results else {},
        "dt_s": cfg.cycle.dt,
        "wall_seconds": {r.controller: _f(r.wall_seconds) for r in results},
        "wall_seconds_total": _f(sum(r.wall_seconds for r in results)),
        "error_definitions": {n: _error_space(n, cfg) for n in per},
        "gains": {n: _gains(cfg, n) for n in per},
        "gains_note": GAINS_NOTE,
        "controllers": per,
        "bounds_violated": any(bounds_violated(m) for m in per.values()),
        "figures": [f for f, _ in FIGURES if (out / f).exists()],
    }
    if any(r.wearer != doc["wearer"] for r in results):
        doc["wearers"] = {r.controller: r.wearer for r in results}
    if len(per) > 1:
        rms = {n: m.get("rms") for n, m in per.items()}
        doc["table2"] = {
            "quantity": "RMS of the normalised error (60)-(61) over each run's RUNNING samples",
            "running_duration_s": {n: m.get("duration_s") for n, m in per.items()},
            "rms": rms,
            "ranking": sorted((n for n in rms if rms[n] is not None), key=lambda n: rms[n]),
            "rms_phases": {n: {p["phase"]: {"rms_normalised": p["rms_normalised"], "rms_physical": p["rms_physical"]}
                               for p in m.get("rms_phases", [])} for n, m in per.items()},
            "note": TABLE2_NOTE,
        }
        # RMS values over runs of different length (one ended in FAULT) do not compare
        durations = {m.get("duration_s") for m in per.values()}
        doc["table2"]["comparable"] = len(durations) == 1 and not any(m.get("fault") for m in per.values())
        if rms.get("jsic") is not None and rms.get("tsic") is not None and doc["table2"]["comparable"]:
            doc["table2"]["jsic_below_tsic"] = rms["jsic"] < rms["tsic"]
        if "jstc" in per:
            doc["table2"]["jstc_error_growth_time_s"] = per["jstc"].get("error_growth_time_s")
    if extra:
        extra = dict(extra)
        if "loop" in extra:
            doc["loop"] = extra.pop("loop")
        doc["extra"] = extra
    doc = json.loads(json.dumps(_clean(doc), allow_nan=False, default=str))   # exactly what the file holds
    (out / "report.json").write_text(json.dumps(doc, indent=2, allow_nan=False, default=str) + "\n", encoding="utf-8")
    (out / "report.md").write_text(_markdown(doc, per, cfg), encoding="utf-8")
    return doc


def _label(name: str) -> str:
    return {"jsic": "JS-IC", "jstc": "JS-TC", "tsic": "TS-IC"}.get(name, name.upper())


def _num(v, fmt: str = ".4g") -> str:
    if v is None:
        return "–"
    if isinstance(v, (list, tuple)):
        return ", ".join(_num(x, fmt) for x in v)
    if isinstance(v, float):
        return format(v, fmt)
    return str(v)


def _row(cells: list[str]) -> str:
    """A Markdown table row; '|' inside a cell (|u1|) is escaped so it does not split the cell."""
    return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"


def _markdown(doc: dict, per: dict, cfg: Config) -> str:
    names = list(per)
    heads = [_label(n) for n in names]
    L: list[str] = ["# rtexo run report", ""]
    L.append(f"Config: `{doc['config']}`; cycle {cfg.cycle.dt * 1e3:g} ms; wearer: "
             + ", ".join(f"{k} = {v}" for k, v in doc["wearer"].items()) + ".")
    L.append("Simulation wall time: " + ", ".join(f"{_label(n)} {_num(s, '.2f')} s"
                                                  for n, s in doc["wall_seconds"].items()) + ".")
    L.append("")

    L += ["## Summary", ""]
    for n, m in per.items():
        verdict = "FAIL" if m["violations"] else "PASS"
        end = f"; the run ended in FAULT after {m['duration_s']:.3f} s: {m['fault']}" if m.get("fault") else ""
        end += "".join(f"; not checked: {what}" for what in m.get("unchecked", ()))
        L.append(f"- **{_label(n)}: {verdict}** ({len(m['violations'])} violated, "
                 f"{len(m['observations'])} exceeded but not claimed{end})")
    L.append("")
    bound_names = [b["name"] for b in next((m["bounds"] for m in per.values() if m["bounds"]), [])]
    if bound_names:
        L += ["PASS/FAIL: a bound the controller claims; `exceeded`: a bound it does not claim (the "
              "paper expects TS-IC beyond T_i at the start and JS-TC to diverge).", ""]
        L.append("| bound | " + " | ".join(heads) + " |")
        L.append("|---|" + "---|" * len(names))
        for i, bn in enumerate(bound_names):
            cells = []
            for m in per.values():
                if i >= len(m["bounds"]):
                    cells.append("–")
                    continue
                b = m["bounds"][i]
                tag = "PASS" if b["ok"] else ("**FAIL**" if b["binding"] else "exceeded")
                cells.append(f"{tag} ({_num(b['value'])} / {_num(b['limit'])} {b['unit']})")
            L.append(_row([bn] + cells))
        L.append("")
    for n, m in per.items():
        for v in m["violations"]:
            L.append(f"- {_label(n)} VIOLATION: {v}")
    L.append("")

    L += ["## Metrics", ""]
    rows = (("RUNNING duration (s)", "duration_s", ".4g"), ("cycles recorded (RUNNING)", "running_cycles", "d"),
            ("cycles recorded (all states)", "cycles", "d"), ("final state", "final_state", ""),
            ("RMS normalised error (60)-(61)", "rms", ".4g"), ("RMS per component", "rms_components", ".4g"),
            ("max abs xi (normalisation)", "normalisation_max_abs_xi", ".4g"),
            (f"final abs xi (max over last {FINAL_WINDOW_S:g} s)", "final_abs_xi", ".3e"),
            ("final abs xi per component", "final_abs_xi_components", ".3e"),
            ("max abs u, RUNNING (Nm)", "max_abs_u_running", ".4g"),
            ("max abs u, all states (Nm)", "max_abs_u", ".4g"),
            ("max abs tau, RUNNING (Nm)", "max_abs_tau_running", ".4g"),
            ("max abs tau, all states (Nm)", "max_abs_tau", ".4g"),
            ("cycles with abs u >= T", "cycles_u_at_or_beyond_T", "d"),
            ("max abs q_e (rad)", "max_abs_qe", ".4g"), ("max abs q_e' (rad/s)", "max_abs_dqe", ".4g"),
            ("max abs q_e'' (rad/s^2)", "max_abs_ddqe", ".4g"), ("max abs tau_e (Nm)", "max_abs_tau_e", ".4g"),
            ("max abs tau_e, plant truth (Nm)", "max_abs_tau_e_truth", ".4g"),
            ("error growth time (s)", "error_growth_time_s", ".4g"),
            ("tau_e2 at error growth (Nm)", "error_growth_tau_e2_nm", ".4g"),
            ("q range (rad, plant)", "q_range", ".4g"), ("max abs dq (rad/s, plant)", "max_abs_dq", ".4g"),
            ("stale-input cycles", "stale_cycles", "d"))
    L.append("| metric | " + " | ".join(heads) + " |")
    L.append("|---|" + "---|" * len(names))
    phase_rows = []
    for name, _, _ in PHASES:
        phase_rows.append(_row([f"RMS (61) over {PHASE_LABELS[name]}"] + [
            _num(next((p["rms_normalised"] for p in m.get("rms_phases", []) if p["phase"] == name), None))
            for m in per.values()]))
        phase_rows.append(_row([f"RMS of the error over {PHASE_LABELS[name]}"] + [
            _num(next((p["rms_physical"] for p in m.get("rms_phases", []) if p["phase"] == name), None))
            for m in per.values()]))
    for label, key, fmt in rows:
        cells = []
        for m in per.values():
            v = m.get(key)
            if key == "q_range" and v:
                cells.append("; ".join(f"[{_num(a)}, {_num(b)}]" for a, b in v))
            else:
                cells.append(_num(v, fmt) if fmt != "d" else _num(v))
        L.append(_row([label] + cells))
        if key == "rms_components":
            L += phase_rows
    L.append("")
    L.append(f"Bounds: T = {_num(list(cfg.torque_limits))} Nm; B_ep = {cfg.impedance.B_ep:g} rad, "
             f"B_ev = {cfg.impedance.B_ev:g} rad/s, B_ea = {cfg.impedance.B_ea:g} rad/s^2; "
             f"M_e = {_num(list(cfg.emg.M_e))} Nm. Error growth: {ERROR_GROWTH_DEFINITION}.")
    L.append("")

    L += ["## Error definitions", ""]
    for n, d in doc["error_definitions"].items():
        L.append(f"- {_label(n)}: {d}")
    L.append("")

    if "table2" in doc:
        t2 = doc["table2"]
        L += ["## Table 2: RMS of the normalised error", ""]
        L.append("| | " + " | ".join(_label(n) for n in t2["rms"]) + " |")
        L.append("|---|" + "---|" * len(t2["rms"]))
        L.append("| RMS (60)-(61) | " + " | ".join(_num(v) for v in t2["rms"].values()) + " |")
        for name, _, _ in PHASES:
            L.append(_row([f"RMS (61) over {PHASE_LABELS[name]}"]
                          + [_num(t2["rms_phases"][n].get(name, {}).get("rms_normalised")) for n in t2["rms"]]))
        for name, _, _ in PHASES:
            L.append(_row([f"RMS of the error over {PHASE_LABELS[name]} (rad or m)"]
                          + [_num(t2["rms_phases"][n].get(name, {}).get("rms_physical")) for n in t2["rms"]]))
        L.append("")
        L.append("Per phase: the (61)-normalised error's RMS over the phase (whole-run normalisation, "
                 "so the phases' squares add up to the total) and the error's own RMS in the law's units "
                 "(JS-IC, JS-TC: rad; TS-IC: m).")
        L.append("")
        L.append(f"Ranking (lowest first): {', '.join(_label(n) for n in t2['ranking'])}. {t2['note']}")
        for n, m in per.items():
            if m.get("fault"):
                L.append(f"{_label(n)}'s RMS covers {m['duration_s']:.3f} s only: the run ended in FAULT "
                         f"({m['fault']}).")
        if not t2["comparable"]:
            L.append("The runs differ in length, so their RMS values do not compare.")
        if "jsic_below_tsic" in t2:
            L.append(f"JS-IC below TS-IC here: {'yes' if t2['jsic_below_tsic'] else 'no'}.")
        if "jstc_error_growth_time_s" in t2:
            tg = t2["jstc_error_growth_time_s"]
            L.append("JS-TC's error grows from " + (f"t = {tg:.2f} s (tau_e2 = "
                     f"{_num(per['jstc'].get('error_growth_tau_e2_nm'), '.2f')} Nm)." if tg is not None
                     else "– (it did not grow tenfold in this run)."))
        L.append("")

    if doc["figures"]:
        L += ["## Figures", ""]
        captions = dict(FIGURES)
        for f in doc["figures"]:
            L += [f"![{captions[f]}]({f})", "", f"*{captions[f]}*", ""]

    L += ["## Gains", ""]
    for n, g in doc["gains"].items():
        L.append(f"- {_label(n)}: " + "; ".join(f"{k} = {_num(v)}" for k, v in g.items()))
    L += ["", doc["gains_note"], ""]
    if doc.get("loop"):
        L += _loop_markdown(doc["loop"])
    if doc.get("extra"):
        L += ["## Run", ""]
        L += [f"- {k}: {v}" for k, v in doc["extra"].items()]
        L.append("")
    return "\n".join(L)


def _loop_markdown(loop: dict) -> list[str]:
    """The realtime loop's statistics (rtexo.runtime.LoopStats.run_summary)."""
    L = ["## Loop timing", ""]
    rt = loop.get("realtime") or {}
    L.append(f"{loop.get('mode', '')} loop, {loop.get('cycles')} cycles; SCHED_FIFO "
             f"{'yes' if rt.get('sched_fifo') else 'no'}, mlockall {'yes' if rt.get('mlockall') else 'no'}, "
             f"CPU affinity {rt.get('affinity') or 'not set'}.")
    L += ["", "| quantity | min | mean | p50 | p99 | max |", "| --- | --- | --- | --- | --- | --- |"]
    for key, name in (("period_us", "period (us)"), ("latency_us", "wake-up latency (us)"),
                      ("compute_us", "compute per cycle (us)")):
        d = loop.get(key) or {}
        L.append(f"| {name} | " + " | ".join(_num(d.get(q)) for q in ("min", "mean", "p50", "p99", "max")) + " |")
    L += ["", "| counter | value |", "| --- | --- |"]
    for key, name in (("overruns", "overruns (late by more than a period)"),
                      ("overruns_after_cycle", "of which the loop was still busy after its commands"),
                      ("skipped", "skipped cycles"),
                      ("late_500us", "wake-ups later than 500 us"), ("stale_cycles", "cycles with stale feedback"),
                      ("stale_late_cycles", "of which the answer came after the collect window"),
                      ("frames_in", "frames in"), ("frames_bad", "malformed frames dropped"),
                      ("frames_unknown", "frames with unknown ids"),
                      ("frames_late", "frames answering an earlier SYNC"), ("send_errors", "send errors"),
                      ("final_state", "final state"), ("fault", "fault")):
        if key in loop:
            L.append(f"| {name} | {loop[key] if loop[key] is not None else '–'} |")
    L.append("")
    return L
