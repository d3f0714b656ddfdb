"""The ``rtexo-telemetry`` command line (SPEC sections 7 and 8): the live telemetry (record,
tail, estop over zenoh) and run recordings (export, report, plot).

Exit codes: 0 ok, 1 runtime failure, 2 usage, config or recording error, 3 safety bound violated.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from rtexo.config import DEFAULT_CONFIG, Config, ConfigError, load_config
from rtexo.fields import STATE_FIELDS, TRUTH_FIELDS, int_fields
from rtexo.telemetry import TelemetryConfigError
from rtexo import __version__

# rtexo.recording (and through it the simulation and scipy, 0.7 s) is imported by the commands
# that read or write recordings only: tail and estop start in a fraction of that.
if TYPE_CHECKING:
    from rtexo.results import RunResult

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_BOUND = 0, 1, 2, 3
PROG = "rtexo-telemetry"
DEFAULT_ROBOT = "paper2dof"           # the robot of config/paper.yaml

EPILOG = """\
examples:
  rtexo-telemetry record --out run.mcap                            until Ctrl-C; waits for the publishers
  rtexo-telemetry record --out run.mcap --max-duration 600 --stats rec.json
                                                                   run.mcap, run-001.mcap, ... 10 min each
  rtexo-telemetry tail --fields t,q1,q2,tau1,tau2 --rate 5         live table of the controller's state
  rtexo-telemetry tail truth                                       the plant's ground truth instead
  rtexo-telemetry estop --reason "wearer asked to stop"            e-stop the controller over zenoh
  rtexo-telemetry foxglove                                         live view for Foxglove on ws://127.0.0.1:8765
  rtexo-telemetry export out/simulate/run.mcap --csv run.csv      state samples, one row per cycle
  rtexo-telemetry export run.mcap --truth --csv truth.csv          the plant's ground truth instead
  rtexo-telemetry export run.mcap --csv - | head                   CSV to standard output
  rtexo-telemetry export killed.mcap --allow-truncated --csv part.csv
                                                                   what a killed recorder left
  rtexo-telemetry report out/simulate/run.mcap                     report.json, report.md beside it
  rtexo-telemetry report jsic.mcap jstc.mcap tsic.mcap --out cmp   controllers side by side
  rtexo-telemetry plot run.mcap --out figs                         PNG figures of Figs. 1-4

A recording's own config (its "config" metadata) is used for reports and figures; if that file
no longer exists, config/paper.yaml is. The live commands open a zenoh session from
config/zenoh-tools.json5 (loopback only, no scouting; connects to the controller on
tcp/127.0.0.1:7447 and the plant on tcp/127.0.0.1:7448) unless --zenoh or --connect say otherwise.
exit codes: 0 ok, 1 runtime failure, 2 usage, config or recording error, 3 safety bound violated.
"""


class UsageError(Exception):
    """Bad input from the user: message shown, exit 2."""


def _error(message: str) -> None:
    print(f"{PROG}: error: {message}", file=sys.stderr)


def _note(message: str) -> None:
    print(f"{PROG}: {message}", file=sys.stderr)


# ----------------------------------------------------------------------------------------------
# reading recordings


def _read(path: str, allow_truncated: bool) -> RunResult:
    from rtexo.recording import TruncatedRecordingError, read_run
    try:
        return read_run(path)
    except TruncatedRecordingError as exc:
        if not allow_truncated:
            raise UsageError(f"{exc} (pass --allow-truncated to use them)") from None
        _note(f"warning: {exc}; using those")
        return read_run(path, allow_truncated=True)


def _config_for(args, results) -> Config:
    """--config, else the config the first recording was made with; a UsageError when the
    recordings' joints are not the config's (a recorder's file names no config: the paper's
    would report 2 of a 4-joint arm's joints)."""
    from rtexo.fields import joint_count
    try:
        cfg = load_config(args.config) if args.config else _config_of(args.runs[0])
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    for path, result in zip(args.runs, results):
        n = joint_count(result.state_fields)
        if n != cfg.n_joints:
            raise UsageError(f"{path}: its samples are of {n} joints, the config {cfg.source} has {cfg.n_joints}; "
                             "pass --config with the run's config")
    return cfg


def _config_of(path: str) -> Config:
    """The config a recording was made with, or the default config if that file is gone."""
    from rtexo.recording import read_meta
    recorded = read_meta(path).get("config")
    if recorded and Path(recorded).is_file():
        return load_config(recorded)
    if recorded:
        _note(f"note: {path} was made with {recorded}, which no longer exists; using {DEFAULT_CONFIG}")
    return load_config()


def _out_dir(args) -> Path:
    return Path(args.out) if args.out is not None else Path(args.runs[0]).resolve().parent


# ----------------------------------------------------------------------------------------------
# subcommands


def cmd_export(args) -> int:
    result = _read(args.run, args.allow_truncated)
    # the recording's own fields: a 4-joint arm's columns, not the paper's
    names, table = (result.truth_fields, result.truth) if args.truth else (result.state_fields, result.state)
    integer_names = int_fields(names)
    integers = [i for i, name in enumerate(names) if name in integer_names]
    lines = [",".join(names)]
    for row in table.tolist():
        for i in integers:
            if row[i] == row[i]:        # nan stays nan
                row[i] = int(row[i])
        lines.append(",".join(map(repr, row)))
    text = "\n".join(lines) + "\n"
    if args.csv == "-":
        try:
            sys.stdout.write(text)
            sys.stdout.flush()
        except BrokenPipeError:         # `| head` closed the pipe: fine, and nothing more to say
            sys.stdout = open(os.devnull, "w")
        return EXIT_OK
    try:
        with open(args.csv, "w", encoding="ascii", newline="") as out:
            out.write(text)
    except OSError as exc:
        raise UsageError(f"--csv {args.csv}: cannot write ({exc.strerror})") from None
    return EXIT_OK


def cmd_layout(args) -> int:
    from rtexo_tools.layout import dumps
    cfg = load_config(args.config) if args.config else load_config()
    text = dumps(cfg)
    if args.out in (None, "-"):
        sys.stdout.write(text)
        return EXIT_OK
    try:
        Path(args.out).write_text(text, encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"--out {args.out}: cannot write ({exc.strerror})") from None
    _note(f"wrote {args.out}: import it in Foxglove (layout menu, Import from file...)")
    return EXIT_OK


def cmd_report(args) -> int:
    results = [_read(run, args.allow_truncated) for run in args.runs]
    cfg = _config_for(args, results)
    from rtexo.report import write_reports
    out = _out_dir(args)
    try:
        document = write_reports(results, cfg, out)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write the report ({exc.strerror})") from None
    _note(f"wrote {out / 'report.json'} and {out / 'report.md'}")
    return EXIT_BOUND if document.get("bounds_violated") else EXIT_OK


def cmd_plot(args) -> int:
    results = [_read(run, args.allow_truncated) for run in args.runs]
    cfg = _config_for(args, results)
    from rtexo.figures import write_figures
    out = _out_dir(args)
    try:
        paths = write_figures(results, cfg, out)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot write the figures ({exc.strerror})") from None
    if not paths:
        raise UsageError("the recordings hold no state samples to plot")
    for path in paths:
        _note(f"wrote {path}")
    return EXIT_OK


def cmd_record(args) -> int:
    from rtexo.service import expand_path
    from .recorder import record, summary_line
    out = Path(expand_path(args.out or f"{args.robot}-%Y%m%d-%H%M%S.mcap"))
    if args.stats:
        _check_writable(args.stats, "--stats")
    try:
        stats = record(out, args.robot, connect=args.connect, zenoh_config=args.zenoh,
                       max_bytes=args.max_size * 1e6 if args.max_size else None,
                       max_seconds=args.max_duration, quiet=args.quiet, log=lambda m: _note(f"record: {m}"))
    except OSError as exc:              # e.g. the disk filled up: what was written is closed
        _error(f"record: cannot write the recording ({exc.strerror or exc})")
        return EXIT_FAILURE
    _note(f"record: {summary_line(stats)}")
    for problem in stats["problems"]:
        _note(f"record: warning: a message could not be recorded: {problem}")
    if args.stats:
        try:
            Path(args.stats).write_text(json.dumps(stats, indent=1) + "\n", encoding="utf-8")
        except OSError as exc:
            raise UsageError(f"--stats {args.stats}: cannot write ({exc.strerror})") from None
    return EXIT_OK


def cmd_tail(args) -> int:
    from .tail import TailError, tail
    try:
        return tail(args.keyexpr, args.robot, args.fields, rate=args.rate, count=args.count,
                    connect=args.connect, zenoh_config=args.zenoh)
    except TailError as exc:
        raise UsageError(str(exc)) from None


def cmd_estop(args) -> int:
    """Send one e-stop and wait for the controller to confirm it (its FAULT event): an e-stop
    that a peer's access control dropped, or that reached no controller, must not look sent."""
    import json as _json

    import zenoh
    from rtexo.telemetry import keys, open_session
    k = keys(args.robot)
    key = k["estop"]
    reason = args.reason if args.reason is not None else f"rtexo-telemetry estop (pid {os.getpid()})"
    session = open_session("tools", args.zenoh, connect=args.connect)
    try:
        events = session.declare_subscriber(k["event"])
        publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                              priority=zenoh.Priority.REAL_TIME, express=True)
        # a put before the controller's subscriber is known here would go nowhere
        deadline = time.monotonic() + args.timeout
        while not publisher.matching_status.matching:
            if time.monotonic() >= deadline:
                _error(f"no controller subscribed to {key} within {args.timeout:g} s; nothing sent")
                return EXIT_FAILURE
            time.sleep(0.01)
        publisher.put(reason.encode("utf-8"))
        sent = time.monotonic()
        confirm_until = sent + args.timeout
        while time.monotonic() < confirm_until:
            sample = events.try_recv()
            if sample is None:
                time.sleep(0.005)
                continue
            try:
                event = _json.loads(bytes(sample.payload.to_bytes()))
            except ValueError:
                continue
            text = str(event.get("text", ""))
            if event.get("kind") == "fault":
                latency = 1e3 * (time.monotonic() - sent)
                if "e-stop" in text:
                    _note(f"e-stop confirmed by the controller in {latency:.1f} ms: {text}")
                else:
                    _note(f"the controller is in FAULT already ({text}); e-stop sent on {key}")
                return EXIT_OK
        _error(f"e-stop sent on {key} but the controller did not confirm a FAULT within {args.timeout:g} s "
               "(dropped by access control, or the controller is not running): STOP IT BY OTHER MEANS")
        return EXIT_FAILURE
    finally:
        session.close()


def cmd_foxglove(args) -> int:
    from .foxglove_bridge import BridgeError, check_host, serve, summary_line
    try:
        check_host(args.host, args.allow_remote)       # before anything opens
        stats = serve(args.host, args.port, args.robot, connect=args.connect, zenoh_config=args.zenoh,
                      allow_remote=args.allow_remote, log=lambda m: _note(f"foxglove: {m}"))
    except BridgeError as exc:
        raise UsageError(str(exc)) from None
    _note(f"foxglove: {summary_line(stats)}")
    return EXIT_OK


def _check_writable(path: str, option: str) -> None:
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    if target.is_dir():
        raise UsageError(f"{option} {path}: is a directory")
    if not folder.is_dir():
        raise UsageError(f"{option} {path}: folder {folder} does not exist")
    if not os.access(target if target.exists() else folder, os.W_OK):
        raise UsageError(f"{option} {path}: not writable")


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1, got {text!r}")
    return value


# ----------------------------------------------------------------------------------------------
# parser


def _live_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default=DEFAULT_ROBOT, metavar="NAME",
                   help=f"the robot's name in the keys rtexo/<robot>/... (default: {DEFAULT_ROBOT})")
    p.add_argument("--connect", nargs="+", action="extend", metavar="EP",
                   help="zenoh endpoints to connect to instead of the config's, e.g. "
                        "tcp/127.0.0.1:7447 tcp/127.0.0.1:7448")
    p.add_argument("--zenoh", metavar="CONFIG.json5",
                   help="zenoh session config (default: config/zenoh-tools.json5); scouting must be off")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG,
        description="Record, watch and e-stop the live telemetry (zenoh), and work with run "
                    "recordings (MCAP files with JSON messages, which also open in Foxglove): export "
                    "them to CSV, write the paper's report and figures.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    truncated_help = ("use what a recording cut short (recorder killed) holds, up to its last "
                      "complete chunk, instead of refusing it")

    p = sub.add_parser("export", help="a recording's samples as CSV",
                       description="Write the state samples (columns in SPEC section 7 order, then the "
                                   "extra columns) or the plant truth as CSV with a header line, one row "
                                   "per cycle. Numbers are written so that they parse back to the "
                                   "recorded doubles exactly: the same recording always gives the same "
                                   "bytes. Non-finite values (recorded as JSON null) are written as nan.")
    p.add_argument("run", metavar="RUN.mcap", help="the recording")
    p.add_argument("--csv", required=True, metavar="OUT.csv", help="output file, or - for standard output")
    p.add_argument("--truth", action="store_true",
                   help="export the plant truth topic (its fields; the paper's " + ",".join(TRUTH_FIELDS) + ") instead")
    p.add_argument("--allow-truncated", action="store_true", help=truncated_help)
    p.set_defaults(func=cmd_export)

    for name, func, what in (("report", cmd_report, "report.json and report.md (paper metrics, bounds, timing)"),
                             ("plot", cmd_plot, "PNG figures of the paper's Figs. 1-4")):
        p = sub.add_parser(name, help=what, description=f"Write {what} from one or more recordings "
                                                        "(several: compared side by side).")
        p.add_argument("runs", nargs="+", metavar="RUN.mcap", help="recordings")
        p.add_argument("--out", metavar="DIR", help="output folder (default: the first recording's folder)")
        p.add_argument("--config", metavar="FILE", help="the run's config (default: the one the first recording "
                                                        "names, else config/paper.yaml)")
        p.add_argument("--allow-truncated", action="store_true", help=truncated_help)
        p.set_defaults(func=func)

    p = sub.add_parser("record", help="record the live telemetry to MCAP (until Ctrl-C or SIGTERM)",
                       description="Subscribe to rtexo/<robot>/** and write the state and truth samples "
                                   "(with the publishers' sequence numbers), events and the 1 Hz timing to "
                                   "MCAP (JSON schemas, zstd chunks; opens in Foxglove). Waits for the "
                                   "publishers to appear. Samples lost on the way are counted from "
                                   "sequence gaps and reported at the end. SIGINT or SIGTERM closes the "
                                   "file cleanly (exit 0); a killed recorder leaves a file readable up to "
                                   "its last complete chunk.")
    p.add_argument("--out", metavar="FILE.mcap",
                   help="the recording; strftime fields are filled in at the start (e.g. "
                        "run-%%Y%%m%%d-%%H%%M%%S.mcap); parts after a rotation are FILE-001.mcap, FILE-002.mcap, "
                        "... (default: <robot>-<date>-<time>.mcap here)")
    p.add_argument("--max-size", type=_positive, metavar="MB",
                   help="start a new part once a file holds this many MB (10^6 bytes) on disk "
                        "(it may pass them by one compressed chunk, an eighth of them at most)")
    p.add_argument("--max-duration", type=_positive, metavar="S",
                   help="start a new part once a file spans this many seconds")
    p.add_argument("--stats", metavar="FILE.json",
                   help="write the counts at exit: per topic samples, lost, first_seq, last_seq; "
                        "events, files, CPU")
    p.add_argument("--quiet", action="store_true", help="no progress lines (the summary is still printed)")
    _live_options(p)
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("tail", help="a live table of chosen fields, decimated",
                       description="Print a header and then, every 1/RATE s, the latest sample's chosen "
                                   "fields in fixed-width columns; the controller's events as '# event' "
                                   "lines as they arrive. Ctrl-C stops.")
    p.add_argument("keyexpr", nargs="?", metavar="KEYEXPR",
                   help="state (default), truth, or a key expression ending in /state or /plant/truth")
    p.add_argument("--fields", metavar="F1,F2,...",
                   help="columns (default t, k and q, qd, tau of every joint, the paper's t,k,q1,q2,qd1,qd2,"
                        "tau1,tau2; truth: q, tau_e, tau); the stream's own fields, for the paper's 2 joints: "
                        + ",".join(STATE_FIELDS))
    p.add_argument("--rate", type=_positive, default=10.0, metavar="HZ", help="lines per second (default 10)")
    p.add_argument("--count", type=_count, metavar="N", help="exit after N lines")
    _live_options(p)
    p.set_defaults(func=cmd_tail)

    p = sub.add_parser("estop", help="e-stop the controller over zenoh",
                       description="Publish one e-stop on rtexo/<robot>/cmd/estop once the controller's "
                                   "subscriber is seen, and wait for the controller's FAULT event: exit 0 "
                                   "when it confirms, 1 when no controller appears or none confirms within "
                                   "--timeout (then stop the robot by other means).")
    p.add_argument("--reason", metavar="TEXT", help="the reason, shown in the controller's fault event")
    p.add_argument("--timeout", type=_positive, default=5.0, metavar="S",
                   help="how long to wait for the controller (default 5)")
    _live_options(p)
    p.set_defaults(func=cmd_estop)

    p = sub.add_parser("layout", help="a Foxglove layout for a config: the arm in 3D and the paper's figures per joint",
                       description="Write the Foxglove layout of a config: a 3D panel with the arm (its URDF from "
                                   "the recording's robot_description topic, posed by its transforms), Plot panels of "
                                   "the paper's Figs. 1-4 for every joint with the config's bounds (M_e, +-T_i), the "
                                   "loop timing, the events and the latest sample. It serves a recording and the "
                                   "live view alike. config/foxglove/rtexo.json is the paper's, "
                                   "config/foxglove/exo4dof.json the 4-DOF exoskeleton's.")
    p.add_argument("--config", metavar="CONFIG.yaml", help="the config (default: the paper's, config/paper.yaml)")
    p.add_argument("--out", metavar="LAYOUT.json", help="output file (default: standard output)")
    p.set_defaults(func=cmd_layout)

    p = sub.add_parser("foxglove", help="serve the live telemetry to Foxglove (WebSocket, until Ctrl-C)",
                       description="Subscribe to rtexo/<robot>/** and serve it with the Foxglove SDK's WebSocket "
                                   "server: the state and truth samples, the 1 Hz timing, the events (also as "
                                   "foxglove.Log), on the topics and with the schemas of the recordings, so "
                                   "config/foxglove/rtexo.json shows both. Stamps are the wall clock. Loopback "
                                   "only unless --allow-remote. The controller never waits for it (zenoh drops "
                                   "what a slow viewer cannot take); lost samples are counted at the end.")
    p.add_argument("--host", default="127.0.0.1", metavar="ADDRESS",
                   help="address to listen on (default 127.0.0.1; anything not loopback needs --allow-remote)")
    p.add_argument("--port", type=int, default=8765, metavar="PORT", help="TCP port (default 8765; 0: any free port)")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow a non-loopback --host: anyone who reaches it can watch (no authentication)")
    _live_options(p)
    p.add_argument("--zenoh-config", dest="zenoh", metavar="CONFIG.json5", help="the same as --zenoh")
    p.set_defaults(func=cmd_foxglove)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:           # --help (0) or a usage error (2), already printed
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    try:
        return args.func(args)
    except (UsageError, ConfigError, TelemetryConfigError) as exc:
        _error(str(exc))
        return EXIT_USAGE
    except KeyboardInterrupt:
        _error("interrupted")
        return EXIT_FAILURE
    except Exception as exc:
        recording = sys.modules.get("rtexo.recording")      # loaded if the command used recordings
        if recording is not None and isinstance(exc, recording.RecordingError):
            _error(str(exc))
            return EXIT_USAGE
        if type(exc).__name__ == "ZError":                  # e.g. a session whose port is taken
            _error(f"zenoh: {exc}")
            return EXIT_FAILURE
        raise


if __name__ == "__main__":
    sys.exit(main())
