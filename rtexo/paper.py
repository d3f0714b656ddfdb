"""``make paper`` (``python -m rtexo.paper``): the figures docs/science.md quotes, from fresh runs.

Runs, every one the `rtexo simulate` run of its config (in parallel processes, rtexo/sweep.py):
- Table 2 with the project's gains (config/paper.yaml): JS-IC, JS-TC, TS-IC with its bounded PD,
  and TS-IC as printed (unbounded PD) for reference;
- Table 2 with the tuned gains (config/tuned/<controller>.yaml, made by `rtexo tune` and kept, so
  this does not tune again);
- model mismatch (sim_plant/truth.py) for each controller: f_M0 off, an electromechanical delay,
  activation dynamics, EMG sensor noise; the real-EMG replay under mismatch (JS-IC); the
  activation torque source.

Writes docs/results.md (tables, the ranking paragraph, the data as JSON at its end),
docs/results_mismatch.png, and refreshes the blocks of docs/science.md between
``<!-- paper:NAME -->`` and ``<!-- /paper:NAME -->`` with the blocks of the same name, so the
figures science.md quotes are these. tests/test_results_doc.py holds both files to fresh runs.
"""
from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAPER_YAML = ROOT / "config" / "paper.yaml"
TUNED = ROOT / "config" / "tuned"
REPLAY = ROOT.parent / "shared" / "data" / "biceps_bursts_1khz.csv"
CONTROLLERS = ("jsic", "jstc", "tsic")
LABEL = {"jsic": "JS-IC", "jstc": "JS-TC", "tsic": "TS-IC", "tsic_printed": "TS-IC as printed"}
MM = "plant.wearer.mismatch."
# the mismatch levels: (knob, x value for the figure, the run's keys)
MISMATCH = (
    [("f_M0", x, {MM + "hill.f_M0": x}) for x in (-0.3, -0.15, 0.15, 0.3)]
    + [("delay_ms", x, {MM + "delay_ms": x}) for x in (25.0, 50.0, 100.0)]
    + [("emg_noise_mV", x, {MM + "emg_noise_mV": x}) for x in (0.005, 0.02)]
    + [("activation", 1, {MM + "activation.tau_act_ms": 15.0, MM + "activation.tau_deact_ms": 50.0})]
)
KNOB_LABEL = {"f_M0": "true f_M0 off by (fraction)", "delay_ms": "electromechanical delay (ms)",
              "emg_noise_mV": "EMG sensor noise (mV)", "activation": "activation dynamics (15 / 50 ms)"}
BLOCK = re.compile(r"<!-- paper:(?P<name>[a-z0-9-]+) -->\n(?P<body>.*?)<!-- /paper:(?P=name) -->", re.S)


# ----------------------------------------------------------------------------------------------
# the runs


def _extra(cfg, result) -> dict:
    """Figures of a run the report does not give: the estimate against the plant's truth, the
    residual of (14) in the recorded columns."""
    import numpy as np

    from rtexo import report
    run = report.running(result)
    est, true = result.column("tau_e2")[run], result.truth_column("tau_e2")[run]
    imp = cfg.impedance
    lhs = imp.H_E[1] * result.column("ddqe2") + imp.D_E[1] * result.column("dqe2") + imp.K_E[1] * result.column("qe2")
    i0 = int(np.flatnonzero(run)[0])
    return {"run_k0": (result.counters or {}).get("run_k0"),
            "q0": [float(result.truth_column(f"q{i}")[i0]) for i in (1, 2)],
            "dq0": [float(result.truth_column(f"dq{i}")[i0]) for i in (1, 2)],
            "tau_e2_0": float(result.column("tau_e2")[i0]),
            "estimate_minus_truth_max_nm": float(np.max(np.abs(est - true))),
            "estimate_minus_next_truth_max_nm": float(np.max(np.abs(est[:-1] - true[1:]))),
            "residual_14_max": float(np.max(np.abs(lhs - result.column("tau_e2"))[run]))}


def _task(task):
    """One run -> (name, the report's metrics, the sweep row); quiet, in a worker process."""
    from rtexo import report, sweep
    name, raw, source, run, controller = task
    t0 = time.perf_counter()
    cfg, result = sweep.simulate_run(raw, source, run, controller, None)
    m = report.metrics(result, cfg)
    m.pop("events", None)
    m["extra"] = _extra(cfg, result)
    return name, m, sweep.row_of(0, run, cfg, result, time.perf_counter() - t0)


def _scaled(raw: dict, controller: str, keys, factor: float) -> dict:
    return {f"controllers.{controller}.{k}": [factor * g for g in raw["controllers"][controller][k]] for k in keys}


def variants(raw: dict) -> list[tuple[str, dict, str]]:
    """The single-key variants science.md discusses (its section 2): (name, keys, controller)."""
    pi = 3.141592653589793
    return [
        ("jsic/K_P=50,30", {"controllers.jsic.K_P": [50.0, 30.0]}, "jsic"),
        ("jsic/lowpass=6", {"emg.lowpass_hz": 6.0}, "jsic"),
        ("jsic/lowpass=2.5", {"emg.lowpass_hz": 2.5}, "jsic"),
        ("jsic/substeps=2", {"plant.substeps": 2}, "jsic"),
        ("jsic/substeps=4", {"plant.substeps": 4}, "jsic"),
        ("jstc/Gamma x10", _scaled(raw, "jstc", ("Gamma",), 10.0), "jstc"),
        ("jstc/Gamma x0.1", _scaled(raw, "jstc", ("Gamma",), 0.1), "jstc"),
        ("jstc/epsilon=0.1", {"controllers.jstc.epsilon": 0.1}, "jstc"),
        ("jstc/K_P=50,30", {"controllers.jstc.K_P": [50.0, 30.0]}, "jstc"),
        ("jstc/limits=+-pi", {"joints[0].position_limits": [-pi, pi], "joints[1].position_limits": [-pi, pi]}, "jstc"),
        ("tsic/adaptation x0", _scaled(raw, "tsic", ("Gamma_d", "Gamma_k"), 0.0), "tsic"),
        ("tsic/adaptation x3", _scaled(raw, "tsic", ("Gamma_d", "Gamma_k"), 3.0), "tsic"),
        ("tsic/adaptation x10", _scaled(raw, "tsic", ("Gamma_d", "Gamma_k"), 10.0), "tsic"),
        ("tsic/K_P=400,K_D=40", {"controllers.tsic.K_P": [400.0, 400.0], "controllers.tsic.K_D": [40.0, 40.0]}, "tsic"),
    ]


def tasks(tuned_dir: Path = TUNED) -> list[tuple]:
    from rtexo.config import read_yaml
    raw = read_yaml(PAPER_YAML)
    src = str(PAPER_YAML.relative_to(ROOT))
    out = [(f"project/{c}", raw, src, {}, c) for c in CONTROLLERS]
    out.append(("project/tsic_printed", raw, src, {"controllers.tsic.M_P": None, "controllers.tsic.M_D": None}, "tsic"))
    for c in CONTROLLERS:
        path = tuned_dir / f"{c}.yaml"
        if path.exists():
            out.append((f"tuned/{c}", read_yaml(path), str(path.relative_to(ROOT)), {}, c))
    for c in CONTROLLERS:
        for knob, x, keys in MISMATCH:
            out.append((f"mismatch/{c}/{knob}={x:g}", raw, src, keys, c))
    out.append(("torque_source/jsic/activation", raw, src, {"plant.wearer.torque_source": "activation"}, "jsic"))
    out.append(("torque_source/tsic/activation", raw, src, {"plant.wearer.torque_source": "activation"}, "tsic"))
    for name, keys, c in variants(raw):
        out.append((f"variant/{name}", raw, src, keys, c))
    if REPLAY.exists():
        human = f"replay:{REPLAY}"
        out.append(("replay/jsic/none", raw, src, {"human": human}, "jsic"))
        for knob, x, keys in (MISMATCH[3], MISMATCH[5], MISMATCH[-1]):
            out.append((f"replay/jsic/{knob}={x:g}", raw, src, {"human": human, **keys}, "jsic"))
    return out


def run_all(workers: int | None = None, tuned_dir: Path = TUNED, progress=None, only=None) -> dict:
    """-> {name: metrics} for every task (or those whose name starts with one of ``only``)."""
    import os

    from rtexo import sweep
    todo = [t for t in tasks(tuned_dir) if only is None or t[0].startswith(tuple(only))]
    done = sweep.run_local(todo, min(workers or os.cpu_count() or 1, len(todo)), progress, fn=_task)
    by_name = {name: m for name, m, _ in done}
    # in the tasks' order, not the order the workers finished them in: results.md is the same
    # document from run to run
    return {t[0]: by_name[t[0]] for t in todo if t[0] in by_name}


# ----------------------------------------------------------------------------------------------
# figures of the runs


def _g(v, digits: int = 4) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1e-3 and a < 1e5:
        return f"{v:.{digits}g}"
    return f"{v:.{max(1, digits - 1)}e}"


def phase(m: dict, name: str, kind: str = "rms_normalised"):
    return next((p[kind] for p in m.get("rms_phases", []) if p["phase"] == name), None)


def figures(m: dict) -> dict:
    """The numbers of one run the tables quote."""
    q_range = m.get("q_range") or [[None, None]] * 2
    return {
        "rms": m.get("rms"),
        "rms_transient": phase(m, "transient"), "rms_quiet": phase(m, "quiet"),
        "rms_growing": phase(m, "growing_tau_e"),
        "error_transient": phase(m, "transient", "rms_physical"), "error_quiet": phase(m, "quiet", "rms_physical"),
        "error_growing": phase(m, "growing_tau_e", "rms_physical"),
        "max_abs_u": m.get("max_abs_u"), "cycles_u_ge_T": m.get("cycles_u_at_or_beyond_T"),
        "final_abs_xi": m.get("final_abs_xi_components"),
        "max_abs_ddqe2": (m.get("max_abs_ddqe") or [None, None])[1],
        "q2_range": q_range[1] if len(q_range) > 1 else None,
        "error_growth_time_s": m.get("error_growth_time_s"), "error_growth_tau_e2_nm": m.get("error_growth_tau_e2_nm"),
        "violations": len(m.get("violations", [])), "observations": len(m.get("observations", [])),
        "fault": m.get("fault"), "duration_s": m.get("duration_s"),
        "error_space": m.get("error_space"),
        "max_abs_u_running": m.get("max_abs_u_running"), "max_abs_dqe2": (m.get("max_abs_dqe") or [None, None])[1],
        "max_abs_qe2": (m.get("max_abs_qe") or [None, None])[1], "max_abs_tau_e2": (m.get("max_abs_tau_e") or [0, 0])[1],
        "max_abs_dq": m.get("max_abs_dq"), **(m.get("extra") or {}),
    }


def data_of(metrics: dict) -> dict:
    return {name: figures(m) for name, m in metrics.items()}


# ----------------------------------------------------------------------------------------------
# the document


def _table2(d: dict, prefix: str, names: list[str]) -> list[str]:
    cols = [n for n in names if f"{prefix}/{n}" in d]
    if not cols:
        return ["(no runs)"]
    L = ["| | " + " | ".join(LABEL[c] for c in cols) + " |", "|---|" + "---|" * len(cols)]

    def row(label, fn):
        L.append("| " + label + " | " + " | ".join(fn(d[f"{prefix}/{c}"]) for c in cols) + " |")

    row("RMS (60)-(61), Table 2", lambda f: f"**{_g(f['rms'])}**")
    row("RMS (61) over 0-2 s / 2-8 s / 8-36 s",
        lambda f: " / ".join(_g(f[k], 3) for k in ("rms_transient", "rms_quiet", "rms_growing")))
    row("RMS of the error over 0-2 s / 2-8 s / 8-36 s (rad; TS-IC m)",
        lambda f: " / ".join(_g(f[k], 3) for k in ("error_transient", "error_quiet", "error_growing")))
    row("final \\|error\\| (max over the last 5 s), per component",
        lambda f: ", ".join(_g(x, 3) for x in f["final_abs_xi"] or []))
    row("max \\|u_i\\| (unclamped, every cycle), Nm", lambda f: ", ".join(_g(x) for x in f["max_abs_u"] or []))
    row("cycles with \\|u_i\\| >= T_i", lambda f: ", ".join(str(x) for x in f["cycles_u_ge_T"] or []))
    row("elbow range q2 (rad)", lambda f: "[" + ", ".join(_g(x) for x in f["q2_range"] or []) + "]")
    row("error growth time (s) / tau_e2 there (Nm)",
        lambda f: f"{_g(f['error_growth_time_s'])} / {_g(f['error_growth_tau_e2_nm'])}")
    row("bounds the law claims: violated", lambda f: str(f["violations"]))
    return L


def _ranking(d: dict, prefix: str) -> list[str]:
    r = {c: d[f"{prefix}/{c}"]["rms"] for c in CONTROLLERS if f"{prefix}/{c}" in d}
    return sorted(r, key=lambda c: r[c])


def _gains_text(tuned_dir: Path) -> list[str]:
    L = []
    for c in CONTROLLERS:
        path = tuned_dir / f"{c}.tune.json"
        if not path.exists():
            continue
        doc = json.loads(path.read_text())
        b, s = doc["best"], doc["start"]
        L.append(f"- {LABEL[c]}: " + ", ".join(f"{k} = {_g(v)}" for k, v in doc["gains"].items())
                 + f" ({doc['evaluations']} runs; RMS (61) {_g(s.get('rms'))} -> {_g(b.get('rms'))}; "
                 f"feasible: {_g(bool(b['feasible']))}; start feasible: {_g(bool(s['feasible']))})")
    return L or ["(no tuned configs in config/tuned/)"]


def _mismatch_table(d: dict) -> list[str]:
    L = ["| mismatch | " + " | ".join(f"{LABEL[c]} RMS (61) | {LABEL[c]} final \\|error\\|" for c in CONTROLLERS) + " |",
         "|---|" + "---|---|" * len(CONTROLLERS)]
    rows = [("none", {c: f"project/{c}" for c in CONTROLLERS})]
    for knob, x, _ in MISMATCH:
        label = {"f_M0": f"f_M0 {x:+.0%}", "delay_ms": f"delay {x:g} ms", "emg_noise_mV": f"EMG noise {x:g} mV",
                 "activation": "activation dynamics 15 / 50 ms"}[knob]
        rows.append((label, {c: f"mismatch/{c}/{knob}={x:g}" for c in CONTROLLERS}))
    for label, names in rows:
        cells = []
        for c in CONTROLLERS:
            f = d.get(names[c])
            if f is None:
                cells += ["–", "–"]
                continue
            flag = "" if f["violations"] == 0 else " (violates its bounds)"
            cells += [_g(f["rms"]) + flag, _g(max(f["final_abs_xi"] or [0.0]), 3)]
        L.append(f"| {label} | " + " | ".join(cells) + " |")
    return L


def _replay_table(d: dict) -> list[str]:
    names = [n for n in d if n.startswith("replay/")]
    if not names:
        return [f"(the replay file {REPLAY} is not here)"]
    L = ["| JS-IC on the real biceps bursts | RMS (61) | final \\|error\\| (rad) | max \\|u_i\\| (Nm) | max \\|q_e2''\\| "
         "(B_ea 0.3) | bounds violated |", "|---|---|---|---|---|---|"]
    for n in names:
        f = d[n]
        L.append(f"| {n.split('/')[-1]} | {_g(f['rms'])} | {_g(max(f['final_abs_xi'] or [0.0]), 3)} | "
                 f"{', '.join(_g(x) for x in f['max_abs_u'] or [])} | {_g(f['max_abs_ddqe2'])} | {f['violations']} |")
    return L


def _variants_table(d: dict) -> list[str]:
    L = ["| run (config/paper.yaml with one change) | RMS (61) | final \\|error\\| per component | max \\|u_i\\| (Nm) | "
         "max \\|q_e2'\\|, \\|q_e2''\\| | error growth (s) / tau_e2 (Nm) | min q2 (rad) | end |",
         "|---|---|---|---|---|---|---|---|"]
    names = [f"project/{c}" for c in CONTROLLERS] + [n for n in d if n.startswith("variant/")]
    for n in names:
        f = d[n]
        label = n.split("/", 1)[1] if n.startswith("variant/") else f"{n.split('/')[1]} (as configured)"
        end = f"STOPPED after {_g(f['duration_s'])} s" if not f["fault"] else f"FAULT at {_g(f['duration_s'])} s: {f['fault']}"
        L.append(f"| {label} | {_g(f['rms'])} | {', '.join(_g(x, 3) for x in f['final_abs_xi'] or [])} | "
                 f"{', '.join(_g(x) for x in f['max_abs_u'] or [])} | {_g(f['max_abs_dqe2'])}, {_g(f['max_abs_ddqe2'])} | "
                 f"{_g(f['error_growth_time_s'])} / {_g(f['error_growth_tau_e2_nm'])} | "
                 f"{_g((f['q2_range'] or [None])[0])} | {end} |")
    return L


def _details(d: dict) -> list[str]:
    ji = d.get("project/jsic")
    if not ji:
        return ["–"]
    L = [f"- The start (JS-IC run): RUNNING begins at cycle k = {ji['run_k0']} (boot, heartbeats, the CiA 402 "
         f"enable sequence before it); the plant's q(0) = ({', '.join(_g(x, 6) for x in ji['q0'])}) rad, "
         f"q'(0) = ({', '.join(_g(x, 3) for x in ji['dq0'])}) rad/s (it falls under gravity for a few cycles "
         f"between the drives' enable and the first command), tau_e2(0) = {_g(ji['tau_e2_0'], 3)} Nm.",
         f"- JS-IC: max |u_i| over RUNNING {', '.join(_g(x) for x in ji['max_abs_u_running'])} Nm, over every "
         f"recorded cycle (the stop's hold included) {', '.join(_g(x) for x in ji['max_abs_u'])} Nm; max |q_e2|, "
         f"|q_e2'|, |q_e2''| = {_g(ji['max_abs_qe2'])}, {_g(ji['max_abs_dqe2'])}, {_g(ji['max_abs_ddqe2'])} "
         f"(B_ep 0.85, B_ev 0.15, B_ea 0.3); max tau_e2 {_g(ji['max_abs_tau_e2'])} Nm (M_e2 8.5).",
         f"- The estimate against the plant's truth (emg_model, JS-IC run): max |tau_e2 - truth| "
         f"{_g(ji['estimate_minus_truth_max_nm'], 3)} Nm at the same cycle, "
         f"{_g(ji['estimate_minus_next_truth_max_nm'], 3)} Nm against the next cycle's truth (the one the command "
         f"meets); the recorded columns satisfy (14) to {_g(ji['residual_14_max'], 2)} Nm.",
         ]
    for c in ("jstc", "tsic"):
        f = d.get(f"project/{c}")
        if f:
            L.append(f"- {LABEL[c]}: elbow range q2 [{', '.join(_g(x) for x in f['q2_range'])}] rad, max |dq_i| "
                     f"{', '.join(_g(x) for x in f['max_abs_dq'])} rad/s (envelope: +-20 rad, 15 rad/s).")
    return L


def ranking_paragraph(d: dict) -> list[str]:
    """Where our ranking differs from the paper's, and why: generated from the numbers."""
    p = {c: d[f"project/{c}"] for c in CONTROLLERS}
    printed = d.get("project/tsic_printed")
    order = _ranking(d, "project")
    tuned = _ranking(d, "tuned")
    ji, ts = p["jsic"], p["tsic"]
    share = lambda f: (2.0 * f["rms_transient"] ** 2) / (f["duration_s"] * f["rms"] ** 2)  # noqa: E731
    scores = ", ".join(LABEL[c] + " " + _g(p[c]["rms"]) for c in order)
    text = [
        "The paper states that JS-IC's RMS (61) is slightly below TS-IC's and that JS-TC diverges once tau_e grows. "
        f"With the project's gains our order is {' < '.join(LABEL[c] for c in order)} ({scores})"
        + (f", and with the tuned gains {' < '.join(LABEL[c] for c in tuned)}" if tuned else "") + ". ",
        ("This is the paper's order only because TS-IC's Cartesian PD is bounded here: "
         if order.index("jsic") < order.index("tsic") else "TS-IC ranks above JS-IC here: ")
        + (f"as printed (unbounded) TS-IC scores {_g(printed['rms'])}, better than JS-IC, "
           f"by commanding up to {', '.join(_g(x) for x in printed['max_abs_u'])} Nm that only the drives' "
           f"clamp at T = (200, 15) Nm holds. " if printed else ""),
        f"Three things decide (61). First, it divides each component by its own maximum over the run, which the "
        f"initial error sets, so it measures the transient: the first 2 s hold all but a fraction "
        f"{_g(1.0 - share(ji), 2)} of JS-IC's sum of squares, and {share(ts):.1%} of TS-IC's. Second, JS-IC's transient is slow by design: (24) bounds its P "
        f"action at M_P2 = 2 Nm, and the tuner cannot move that bound (it tunes K_P, K_D only, within the same "
        f"constraints for every controller). Third, after the transient the order is the opposite of what the "
        f"totals suggest: over 8-36 s, while tau_e grows, JS-IC's error RMS is {_g(ji['error_growing'], 3)} rad "
        f"against TS-IC's {_g(ts['error_growing'], 3)} m, and its final error "
        f"{_g(max(ji['final_abs_xi']), 3)} rad against {_g(max(ts['final_abs_xi']), 3)} m. ",
        f"JS-TC's error grows from {_g(p['jstc']['error_growth_time_s'])} s (tau_e2 = "
        f"{_g(p['jstc']['error_growth_tau_e2_nm'])} Nm, later than the paper's 1.5 Nm: the onset is set by M_P2 = 4 Nm "
        f"and the gains of the missing Table 1) and its elbow reaches {_g(min(p['jstc']['q2_range']))} rad; "
        f"(61) normalises that divergence by itself, so JS-TC's total ({_g(p['jstc']['rms'])}) stays close to the "
        f"others'. Where the paper and we differ, the difference is in the metric and the bounded start, not in "
        f"the tracking once the start is over.",
    ]
    return ["".join(text)]


def document(metrics: dict, tuned_dir: Path = TUNED, figure: str | None = "results_mismatch.png") -> str:
    """docs/results.md of the runs' metrics (``run_all``)."""
    return render(data_of(metrics), tuned_dir, figure)


def render(d: dict, tuned_dir: Path = TUNED, figure: str | None = "results_mismatch.png") -> str:
    """docs/results.md of the runs' figures (``data_of``; what its paper-data block holds)."""
    blocks = {}
    blocks["table2-project"] = (["Table 2 with the project's gains (config/paper.yaml). TS-IC's Cartesian PD is "
                                 "bounded (controllers.tsic.M_P, M_D = 10 m/s^2); the last column is TS-IC as "
                                 "printed, unbounded, for reference.", ""]
                                + _table2(d, "project", ["jsic", "jstc", "tsic", "tsic_printed"]))
    blocks["table2-tuned"] = (["Table 2 with the tuned gains (config/tuned/*.yaml, `rtexo tune`, 60 runs each, "
                               "the same constraints for every controller).", ""]
                              + _table2(d, "tuned", list(CONTROLLERS)) + ["", "Tuned gains:", ""]
                              + _gains_text(tuned_dir))
    blocks["ranking"] = ranking_paragraph(d) if all(f"project/{c}" in d for c in CONTROLLERS) else ["–"]
    tsb, tsp = d.get("project/tsic"), d.get("project/tsic_printed")
    blocks["tsic-bound"] = [
        f"TS-IC's largest unclamped command: as printed {', '.join(_g(x) for x in tsp['max_abs_u'])} Nm "
        f"({', '.join(str(x) for x in tsp['cycles_u_ge_T'])} cycles at or beyond T_i); with the bounded PD "
        f"{', '.join(_g(x) for x in tsb['max_abs_u'])} Nm ({', '.join(str(x) for x in tsb['cycles_u_ge_T'])} cycles). "
        f"RMS (61) {_g(tsp['rms'])} -> {_g(tsb['rms'])}."] if tsb and tsp else ["–"]
    blocks["mismatch"] = (["RMS (61) and the final error (max over the last 5 s, rad or m) under model mismatch "
                           "(plant.wearer.mismatch, sim_plant/truth.py); the controllers' estimate is unchanged. "
                           "A flag marks a run that violates a bound its controller claims.", ""]
                          + _mismatch_table(d)
                          + ([f"", f"![RMS and final error against the mismatch]({figure})"] if figure else []))
    blocks["variants"] = _variants_table(d)
    blocks["details"] = _details(d)
    act = d.get("torque_source/jsic/activation")
    blocks["replay"] = _replay_table(d) + ([
        "", f"JS-IC with plant.wearer.torque_source: activation (the Hill model of the prescribed activation acts on "
        f"the arm, so the estimate's noise is a disturbance): final error {_g(max(act['final_abs_xi']), 3)} rad "
        f"against {_g(max(d['project/jsic']['final_abs_xi']), 3)} with emg_model, max |u| "
        f"{', '.join(_g(x) for x in act['max_abs_u'])} Nm."] if act else [])
    L = ["# Results", "",
         "Generated by `make paper` (`python -m rtexo.paper`) from fresh runs of config/paper.yaml and "
         "config/tuned/*.yaml; do not edit by hand. docs/science.md quotes these blocks; "
         "tests/test_results_doc.py checks both against fresh runs. Each run is `rtexo simulate` of its config "
         "(36 s of RUNNING at 1 kHz, then the 0.2 s stop).", ""]
    for name, title in (("table2-project", "Table 2, project gains"), ("table2-tuned", "Table 2, tuned gains"),
                        ("ranking", "Where our ranking differs from the paper's"),
                        ("tsic-bound", "TS-IC's bounded PD"), ("mismatch", "A wearer who is not the model"),
                        ("replay", "Real EMG and the activation torque source"),
                        ("variants", "One key changed (docs/science.md section 2)"),
                        ("details", "Details of the paper runs")):
        L += [f"## {title}", "", f"<!-- paper:{name} -->"] + blocks[name] + [f"<!-- /paper:{name} -->", ""]
    L += ["<!-- paper-data", json.dumps(d, sort_keys=True, indent=1, default=str), "-->", ""]
    return "\n".join(L)


def read_data(text: str) -> dict:
    m = re.search(r"<!-- paper-data\n(.*?)\n-->", text, re.S)
    return json.loads(m.group(1)) if m else {}


def blocks_of(text: str) -> dict[str, str]:
    return {m.group("name"): m.group("body") for m in BLOCK.finditer(text)}


def refresh(target: str, source: str) -> str:
    """``target`` with each paper block replaced by the block of the same name in ``source``."""
    new = blocks_of(source)
    return BLOCK.sub(lambda m: m.group(0) if m.group("name") not in new else
                     f"<!-- paper:{m.group('name')} -->\n{new[m.group('name')]}<!-- /paper:{m.group('name')} -->", target)


def mismatch_figure(d: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    knobs = ("f_M0", "delay_ms", "emg_noise_mV", "activation")
    fig, axes = plt.subplots(2, len(knobs), figsize=(13, 6), sharey="row")
    for j, knob in enumerate(knobs):
        for c, color in zip(CONTROLLERS, ("C0", "C1", "C2")):
            pts = [(0.0, d[f"project/{c}"])] + [(x, d[f"mismatch/{c}/{k}={x:g}"]) for k, x, _ in MISMATCH
                                                 if k == knob and f"mismatch/{c}/{k}={x:g}" in d]
            pts.sort(key=lambda p: p[0])
            xs = [p[0] for p in pts]
            for i, (key, fn) in enumerate((("rms", lambda f: f["rms"]),
                                           ("final", lambda f: max(f["final_abs_xi"] or [math.nan])))):
                ax = axes[i, j]
                ax.plot(xs, [fn(f) for _, f in pts], "o-", color=color, label=LABEL[c])
                bad = [(x, fn(f)) for x, f in pts if f["violations"]]
                if bad:
                    ax.plot(*zip(*bad), "x", color="red", ms=10, mew=2)
        axes[0, j].set_title(KNOB_LABEL[knob], fontsize=9)
        axes[1, j].set_xlabel("off / on" if knob == "activation" else knob)
        axes[1, j].set_yscale("log")
    axes[0, 0].set_ylabel("RMS (61)")
    axes[1, 0].set_ylabel("final |error| (rad; TS-IC m)")
    axes[0, 0].legend(fontsize=8)
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    fig.suptitle("Model mismatch: RMS (61) and final error per controller (red x: a bound the controller claims "
                 "is violated)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rtexo.paper", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(DOCS), help="folder for results.md and the figure (default docs/)")
    ap.add_argument("--workers", type=int, help="local processes (default: the CPU count)")
    ap.add_argument("--no-science", action="store_true", help="leave docs/science.md alone")
    ap.add_argument("--render-only", action="store_true", help="no runs: render results.md again from the figures "
                    "its paper-data block holds (after a change to the text, not to the code)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    def progress(done, total):
        print(f"paper: {done}/{total} runs ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)

    if args.render_only:
        data = read_data((out / "results.md").read_text(encoding="utf-8"))
        order = [t[0] for t in tasks()]
        data = {n: data[n] for n in sorted(data, key=lambda n: (order.index(n) if n in order else len(order), n))}
    else:
        data = data_of(run_all(args.workers, progress=progress))
    text = render(data)
    (out / "results.md").write_text(text, encoding="utf-8")
    mismatch_figure(data, out / "results_mismatch.png")
    science = DOCS / "science.md"
    if not args.no_science and science.exists():
        science.write_text(refresh(science.read_text(encoding="utf-8"), text), encoding="utf-8")
    print(f"paper: wrote {out / 'results.md'}, {out / 'results_mismatch.png'}"
          + ("" if args.no_science else f", refreshed {science}") + f" in {time.perf_counter() - t0:.0f} s",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
