"""The ``rtexo`` command line. Exit codes: 0 ok, 1 runtime failure, 2 usage or config error,
3 safety bound violated."""
from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

from rtexo.config import DEFAULT_CONFIG, Config, ConfigError, load_config
from rtexo import __version__

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_BOUND = 0, 1, 2, 3

EPILOG = """\
examples:
  rtexo rehearse --duration 30                     plant + controller as processes over CAN, report
  rtexo rehearse --mode lockstep --duration 5      deterministic: identical to rtexo simulate
  rtexo run --bus socketcan:can0                   the controller as a service (CAN master)
  rtexo simulate                                   the paper's run (JS-IC, 36 s) into out/simulate
  rtexo simulate --controller all --out out/cmp    JS-IC, JS-TC and TS-IC side by side (Table 2)
  rtexo simulate --human replay:../shared/data/biceps_bursts_1khz.csv --duration 20
  rtexo check config/paper.yaml                    derived bounds (24), (16)-(18), Assumption 3
  rtexo bus-load config/paper.yaml                 CAN frames, worst-case bits and bus load

exit codes: 0 ok, 1 runtime failure, 2 usage or config error, 3 safety bound violated.
The default config everywhere is config/paper.yaml.
"""


# Commands that live in their own module: each has ``register(sub, config_arg)``, which only adds
# its argparse parser (it imports nothing heavy: `rtexo run` must not load the simulator or
# matplotlib) and sets ``func`` to a handler returning an exit code. The handler raises
# ConfigError or UsageError (from rtexo.cli) for bad input.
COMMAND_MODULES: tuple[str, ...] = ("rtexo.config_cli", "rtexo.sweep", "rtexo.tune")


class UsageError(Exception):
    """Bad input from the user (not a config file): message shown, exit 2."""


def _config_arg(p: argparse.ArgumentParser, positional: bool = False) -> None:
    if positional:
        p.add_argument("config", nargs="?", default=str(DEFAULT_CONFIG), metavar="FILE",
                       help="YAML config (default: config/paper.yaml)")
    else:
        p.add_argument("--config", default=str(DEFAULT_CONFIG), metavar="FILE",
                       help="YAML config (default: config/paper.yaml)")


def build_parser() -> argparse.ArgumentParser:
    from rtexo.controllers import NAMES
    parser = argparse.ArgumentParser(
        prog="rtexo", formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG,
        description="Bounded-action joint-space impedance control of an EMG-driven exoskeleton "
                    "(JS-IC): simulate, check the configuration, budget the CAN bus.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("simulate", help="controller and plant in one process; recording, report and figures",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Run controller and plant nodes in one process (the same node code the "
                                   "services run over CAN, with the one-cycle command delay of CiA 402 "
                                   "cyclic-synchronous torque). Writes DIR/run.mcap, DIR/report.json, "
                                   "DIR/report.md and DIR/fig*.png; with --controller all one recording per "
                                   "controller in DIR/<controller>/ and a combined report in DIR/.",
                       epilog="exit 3 when the chosen controller violates its safety bound "
                              "(JS-IC: any |u_i| >= T_i).")
    _config_arg(p)
    p.add_argument("--controller", default="jsic", choices=(*NAMES, "all"), help="control law (default: jsic)")
    p.add_argument("--duration", type=float, metavar="S", help="simulated seconds (default: cycle.duration)")
    p.add_argument("--human", default=None, metavar="MODEL",
                   help="wearer model: synthetic or replay:CSV (default: the config's wearer.model)")
    p.add_argument("--out", default="out/simulate", metavar="DIR", help="output folder (default: out/simulate)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("run", help="the controller as a service on a CAN bus (SYNC master, 1 kHz)",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="The CAN master: SYNC every cycle, CiA 402 enable sequence, the control "
                                   "law with the torque clamp, the fault monitor (SPEC 6) and per-second loop "
                                   "statistics on stderr. With --duration it stops gracefully after that many "
                                   "seconds of RUNNING and exits 0; SIGTERM/SIGINT do the same; a fault exits 1.",
                       epilog="modes: realtime (wall clock, absolute deadlines, missed cycles skipped) or "
                              "lockstep (as fast as the plant answers, deterministic).")
    _config_arg(p)
    p.add_argument("--bus", default=None, metavar="IF:CH",
                   help="python-can interface:channel, e.g. udp_loopback:239.74.163.2, socketcan:can0 "
                        "(default: the config's bus)")
    p.add_argument("--mode", default="realtime", choices=("realtime", "lockstep"))
    p.add_argument("--controller", default="jsic", choices=NAMES)
    p.add_argument("--duration", type=float, metavar="S", help="seconds of RUNNING, then stop (default: until stopped)")
    p.add_argument("--record", metavar="FILE.mcap", help="record samples and events to an MCAP file; strftime "
                   "fields are filled in at the start, e.g. out/run-%%Y%%m%%d-%%H%%M%%S.mcap")
    p.add_argument("--stats", metavar="FILE.json", help="write the run's loop statistics as JSON at exit")
    p.add_argument("--can-log", metavar="FILE", help="a raw CAN trace by python-can's logger in its own process "
                   "(.blf, .asc, .log as candump, .csv), the boot included")
    p.add_argument("--zenoh", metavar="FILE.json5", help="zenoh session config (default: config/zenoh-controller.json5)")
    p.add_argument("--zenoh-listen", metavar="ENDPOINT", help="listen endpoint, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--no-telemetry", action="store_true", help="no zenoh session: no telemetry, no network e-stop")
    p.add_argument("--wait-subscriber", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for a telemetry subscriber (a recorder) before starting")
    p.add_argument("--log-format", default="text", choices=("text", "json"),
                   help="log lines as text (default; with journald's <N> priority prefix under systemd) or "
                        "one JSON object per line (priority, kind, message, k, state, ...)")
    p.add_argument("--quiet", action="store_true", help="log only faults")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("rehearse", help="plant and controller as processes over CAN: the one-command HIL rehearsal",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Start sim-plant and the controller as separate processes on a private "
                                   "udp_loopback channel, show progress, stop them and write DIR/run.mcap, "
                                   "DIR/report.json, DIR/report.md (with loop statistics) and the figures.",
                       epilog="exit 3 when a safety bound was violated, 1 when a process failed or faulted.")
    _config_arg(p)
    p.add_argument("--mode", default="realtime", choices=("realtime", "lockstep"))
    p.add_argument("--controller", default="jsic", choices=NAMES)
    p.add_argument("--duration", type=float, default=None, metavar="S", help="seconds (default: cycle.duration)")
    p.add_argument("--human", default=None, metavar="MODEL", help="synthetic or replay:CSV (default: config)")
    p.add_argument("--faults", default=None, metavar="SPEC", help="faults on the plant's bus (sim-plant --faults)")
    p.add_argument("--out", default="out/rehearse", metavar="DIR", help="output folder (default: out/rehearse)")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_rehearse)

    p = sub.add_parser("check", help="validate a config and print the derived bounds",
                       description="Validate FILE and print the derived numbers of the analysis: B_D of (25), "
                                   "the boundedness condition (24), the tuning criteria (16)-(18), the "
                                   "Assumption 3 bound on omega, epsilon_1 (33) and epsilon_2 (41). "
                                   "Exit 2 when one fails.")
    _config_arg(p, positional=True)
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("bus-load", help="CAN frames, worst-case bits per frame and the bus load",
                       description="Per-frame worst-case bits (classic CAN, 11-bit id, worst-case stuffing) "
                                   "of the network the config describes (the PDO mapping the master "
                                   "configures, SYNC, TIME, heartbeats) and the total load at the configured "
                                   "bit rate. Exit 3 above 70 %% worst case.")
    _config_arg(p, positional=True)
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(func=cmd_bus_load)

    p = sub.add_parser("dbc", help="the DBC of the configured CANopen network (cantools, can.logger, candump)",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Write the DBC of the network FILE describes: one message per PDO the master "
                                   "configures, a signal per mapped object (names, lengths and signedness from "
                                   "the EDS, factors to rad, rad/s and Nm from the actuator data), SYNC, TIME, "
                                   "NMT, heartbeats and EMCYs. config/rtexo.dbc is this output for "
                                   "config/paper.yaml.",
                       epilog="example: rtexo dbc config/paper.yaml --out rtexo.dbc; "
                              "python -m can.logger -i udp_loopback -c 239.74.163.2 ... ; "
                              "cantools decode rtexo.dbc < candump.log")
    _config_arg(p, positional=True)
    p.add_argument("--out", metavar="FILE.dbc", help="write here (default: standard output)")
    p.set_defaults(func=cmd_dbc)

    import importlib
    for module in COMMAND_MODULES:
        importlib.import_module(module).register(sub, _config_arg)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"rtexo: config error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except UsageError as exc:
        print(f"rtexo: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        return EXIT_OK
    except Exception as exc:  # a runtime failure: one clear line, not a traceback
        print(f"rtexo: failed: {exc.__class__.__name__}: {exc}", file=sys.stderr)
        return EXIT_FAILURE


# ----------------------------------------------------------------------------------------------


def _wearer_spec(args, cfg: Config) -> str:
    """The wearer model the plant will run (--human or the config's), checked now: a bad file
    is a usage error before any process starts."""
    from sim_plant import wearers
    from sim_plant.config import plant_config
    from sim_plant.wearers.replay import ReplayError
    pc = plant_config(cfg)
    spec = args.human or pc.wearer.model
    name, arg = wearers.parse_spec(spec)
    if name not in wearers.REGISTRY:
        raise UsageError(f"--human {spec!r}: expected synthetic or replay:CSV")
    if name == "replay" and not (arg or pc.wearer_section("replay").csv):
        raise UsageError("--human replay needs a file: replay:PATH.csv")
    try:
        wearers.make(spec, pc)       # fail early, with the file's own message
    except ReplayError as exc:
        raise UsageError(str(exc)) from None
    return spec


class _Progress:
    def __init__(self, label: str, quiet: bool):
        self.label, self.quiet = label, quiet
        self.tty = sys.stderr.isatty()
        self.last = -1

    def __call__(self, k: int, steps: int) -> None:
        if self.quiet:
            return
        pct = int(100 * k / steps)
        if self.tty:
            print(f"\r{self.label}: {pct:3d} %", end="", file=sys.stderr, flush=True)
        elif pct // 25 != self.last:
            self.last = pct // 25
            print(f"{self.label}: {pct:3d} %", file=sys.stderr, flush=True)

    def done(self, wall: float, simulated: float) -> None:
        if not self.quiet:
            end = "\r" if self.tty else ""
            print(f"{end}{self.label}: {simulated:.1f} s simulated in {wall:.2f} s "
                  f"({simulated / wall if wall > 0 else 0:.0f}x real time)", file=sys.stderr)


class _StopFlag:
    """SIGINT / SIGTERM end a run early; what was simulated is still written out."""

    def __init__(self):
        self.stopped = False
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        self.stopped = True

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)

    def __call__(self) -> bool:
        return self.stopped


def cmd_simulate(args) -> int:
    from rtexo import report
    from rtexo.controllers import NAMES
    from rtexo.recording import write_run
    from rtexo.simulate import simulate

    cfg = load_config(args.config)
    if args.duration is not None and not (0 < args.duration <= 86400):
        raise UsageError(f"--duration {args.duration:g}: expected seconds in (0, 86400]")
    spec = _wearer_spec(args, cfg)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot create the folder ({exc.strerror})") from None
    names = list(NAMES) if args.controller == "all" else [args.controller]
    results = []
    writing = 0.0                        # seconds spent writing the recordings
    with _StopFlag() as stop:
        for name in names:
            progress = _Progress(f"simulate {name}", args.quiet)
            result = simulate(cfg, name, spec, args.duration, progress=progress, stop=stop)
            progress.done(result.wall_seconds, result.state.shape[0] * cfg.cycle.dt)
            run_dir = out / name if len(names) > 1 else out
            run_dir.mkdir(parents=True, exist_ok=True)
            meta = {"controller": name, "config": str(Path(cfg.source).resolve()), "human": spec,
                    "mode": "simulate", "wearer": result.wearer, "dt": cfg.cycle.dt,
                    "interrupted": stop.stopped}
            t_write = time.perf_counter()
            write_run(run_dir / "run.mcap", result, meta, robot=cfg.robot.name)
            writing += time.perf_counter() - t_write
            results.append(result)
            if stop.stopped:
                break
    t0 = time.perf_counter()
    if not args.no_figures:
        from rtexo.figures import write_figures
        write_figures(results, cfg, out)
    summary = report.write_reports(results, cfg, out, extra={"human": spec, "interrupted": stop.stopped})
    if not args.quiet:
        written = "report.md, report.json" + ("" if args.no_figures else ", figures")
        print(f"wrote {out}/: the recording in {writing:.1f} s, {written} in {time.perf_counter() - t0:.1f} s",
              file=sys.stderr)
        _print_summary(summary)
    return EXIT_BOUND if any(report.bounds_violated(report.metrics(r, cfg)) for r in results) else EXIT_OK


def _print_summary(summary: dict) -> None:
    for name, m in summary.get("controllers", {}).items():
        viol = m.get("violations") or []
        print(f"{name}: RMS {m.get('rms', float('nan')):.4f}, max|u| "
              f"{', '.join(f'{v:.2f}' for v in m.get('max_abs_u', []))} Nm, final |xi| "
              f"{m.get('final_abs_xi', float('nan')):.2e}, "
              + ("bounds OK" if not viol else "VIOLATED: " + "; ".join(viol)))


def _duration(value: float | None) -> None:
    if value is not None and not (0 < value <= 86400):
        raise UsageError(f"--duration {value:g}: expected seconds in (0, 86400]")


def cmd_run(args) -> int:
    from rtexo.buses import BusSpecError
    from rtexo.service import RecordPathError, TelemetryUnavailable, run_controller
    from rtexo.telemetry import TelemetryConfigError
    cfg = load_config(args.config)
    _duration(args.duration)
    try:
        return run_controller(cfg, bus=args.bus, mode=args.mode, controller=args.controller,
                              duration=args.duration, record=args.record, stats_path=args.stats, quiet=args.quiet,
                              telemetry=not args.no_telemetry, zenoh_config=args.zenoh, zenoh_listen=args.zenoh_listen,
                              wait_subscriber_s=args.wait_subscriber, can_log=args.can_log,
                              log_format=args.log_format)
    except (BusSpecError, TelemetryConfigError, TelemetryUnavailable, RecordPathError) as exc:
        raise UsageError(str(exc)) from None


def cmd_rehearse(args) -> int:
    from rtexo import report
    from rtexo.rehearse import RehearsalError, rehearse
    cfg = load_config(args.config)
    _duration(args.duration)
    spec = _wearer_spec(args, cfg)
    if args.faults:
        from rtexo.buses.faulty import FaultSpec, FaultSpecError
        try:
            FaultSpec.parse(args.faults)
        except FaultSpecError as exc:
            raise UsageError(str(exc)) from None
    duration = args.duration if args.duration is not None else cfg.cycle.duration
    out = Path(args.out)

    def progress(who: str, line: str) -> None:
        if args.quiet:
            return
        if who == "controller" and (" t=" in line or "state:" in line or "fault" in line or "warning" in line):
            print(f"  {line}", file=sys.stderr, flush=True)
        elif who == "plant" and ("drive" in line or "no SYNC" in line or "ready" in line):
            print(f"  {line}", file=sys.stderr, flush=True)

    if not args.quiet:
        print(f"rehearse: {args.controller} {args.mode} for {duration:g} s, plant and controller over "
              f"udp_loopback; writing {out}/", file=sys.stderr)
    try:
        res = rehearse(cfg, mode=args.mode, controller=args.controller, duration=duration, out=out, human=spec,
                       faults=args.faults, quiet=args.quiet, progress=progress)
    except RehearsalError as exc:
        print(f"rtexo: rehearsal failed: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    result = res["result"]
    if not args.no_figures:
        from rtexo.figures import write_figures
        write_figures([result], cfg, out)
    loop = {k: v for k, v in res["loop"].items() if k != "windows"}
    rec_state = (res.get("recorder") or {}).get("state") or {}
    summary = report.write_reports([result], cfg, out, extra={
        "human": spec, "mode": f"rehearse/{args.mode}", "loop": loop, "recorded_by": res.get("source"),
        "recorder_samples": rec_state.get("samples"), "recorder_lost_samples": rec_state.get("lost")})
    if not args.quiet:
        _print_summary(summary)
        lat, per = loop.get("latency_us", {}), loop.get("period_us", {})
        print(f"loop: {loop.get('cycles')} cycles, period p99 {per.get('p99')} us max {per.get('max')} us, "
              f"wake-up latency p99 {lat.get('p99')} us, overruns {loop.get('overruns')}, skipped "
              f"{loop.get('skipped')}, stale {loop.get('stale_cycles')}; controller exit {res['controller_exit']}, "
              f"plant exit {res['plant_exit']}", file=sys.stderr)
        print(f"recorder ({res.get('source')}): {rec_state.get('samples')} samples, {rec_state.get('lost')} lost "
              f"by sequence number", file=sys.stderr)
    if res["controller_exit"] != 0 or res["plant_exit"] != 0:
        why = res["loop"].get("fault") or "see raw/controller.log and raw/plant.log"
        print(f"rtexo: rehearsal failed: controller exit {res['controller_exit']}, plant exit "
              f"{res['plant_exit']}: {why}", file=sys.stderr)
        return EXIT_FAILURE
    return EXIT_BOUND if report.bounds_violated(report.metrics(result, cfg)) else EXIT_OK


def cmd_check(args) -> int:
    from rtexo.bounds import derive
    cfg = load_config(args.config)
    try:
        from sim_plant.config import plant_config
    except ImportError:           # a controller-only install: the plant's section is not ours to check
        plant_config = None
    if plant_config is not None and cfg.plant:
        plant_config(cfg)
    from rtexo.master import check_network
    check_network(cfg)
    d = derive(cfg)
    if args.json:
        print(json.dumps({"B_D": d.B_D, "u_bound": d.u_bound, "B_hv": d.B_hv, "B_ha": d.B_ha,
                          "omega_max": d.omega_max, "epsilon_1": d.epsilon_1, "epsilon_2": d.epsilon_2,
                          "conditions": [{"name": c.name, "text": c.text, "holds": c.holds} for c in d.conditions],
                          "ok": d.ok}, indent=2))
        return EXIT_OK if d.ok else EXIT_USAGE
    T = cfg.torque_limits
    print(f"{cfg.source}: valid")
    print(f"  B_dv = {d.B_dv:.4g}  B_da = {d.B_da:.4g}  B_hv = {d.B_hv:.4g}  B_ha = {d.B_ha:.4g}   (25)")
    print("  " + "  ".join(f"B_D{i + 1} = {b:.3f}" for i, b in enumerate(d.B_D)))
    print("  JS-IC can ask for at most " + ", ".join(
        f"|u{i + 1}| <= {u:.3f} of T{i + 1} = {t:g} Nm" for i, (u, t) in enumerate(zip(d.u_bound, T))))
    print(f"  omega < {d.omega_max:.4f} rad/s (Assumptions 3-4)")
    print(f"  beta_P = {d.beta_P:g}  kappa = {d.kappa:g}  B_P = {d.B_P:.4f}")
    print(f"  epsilon_1 = {d.epsilon_1:.4g} (33)  epsilon_2 = {d.epsilon_2:.4g} (41)")
    for c in d.conditions:
        print(f"  [{'ok' if c.holds else 'FAIL'}] {c.name}: {c.text}")
    if not d.ok:
        print(f"rtexo: {sum(not c.holds for c in d.conditions)} condition(s) violated", file=sys.stderr)
        return EXIT_USAGE
    return EXIT_OK


def cmd_bus_load(args) -> int:
    from rtexo.busload import load_percent, schedule
    from rtexo.master import check_network
    cfg = load_config(args.config)
    check_network(cfg)
    rows = schedule(cfg)
    load = load_percent(cfg, rows)
    if args.json:
        print(json.dumps({"bitrate": cfg.bus.bitrate, "worst_case_percent": load,
                          "frames": [{"name": r.name, "id": r.frame_id, "bytes": r.length, "bits": r.bits,
                                      "per_second": r.per_second} for r in rows]}, indent=2))
    else:
        print(f"{'frame':<22}{'id':>7}{'bytes':>7}{'bits':>6}{'per s':>9}{'kbit/s':>9}")
        for r in rows:
            print(f"{r.name:<22}{r.frame_id:>#7x}{r.length:>7}{r.bits:>6}{r.per_second:>9g}"
                  f"{r.bits_per_second / 1000:>9.2f}")
        print(f"worst-case load at {cfg.bus.bitrate / 1e6:g} Mbit/s: {load:.1f} % (limit 70 %)")
    return EXIT_OK if load <= 70.0 else EXIT_BOUND


def cmd_dbc(args) -> int:
    from rtexo.master import dbc
    cfg = load_config(args.config)
    text = dbc(cfg)
    if args.out:
        try:
            Path(args.out).write_text(text, encoding="utf-8")
        except OSError as exc:
            raise UsageError(f"--out {args.out}: cannot write ({exc.strerror})") from None
    else:
        sys.stdout.write(text)
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
