"""The ``rtexo-telemetry`` command line: work with run recordings (SPEC sections 7 and 8).

Exit codes: 0 ok, 1 runtime failure, 2 usage, config or recording error, 3 safety bound violated.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from rtexo.config import DEFAULT_CONFIG, Config, ConfigError, load_config
from rtexo.fields import INT_FIELDS, STATE_FIELDS, TRUTH_FIELDS
from rtexo.recording import RecordingError, TruncatedRecordingError, read_meta, read_run
from rtexo.simulate import RunResult

EXIT_OK, EXIT_FAILURE, EXIT_USAGE, EXIT_BOUND = 0, 1, 2, 3
PROG = "rtexo-telemetry"

EPILOG = """\
examples:
  rtexo-telemetry export out/simulate/run.mcap --csv run.csv      state samples, one row per cycle
  rtexo-telemetry export run.mcap --truth --csv truth.csv          the plant's ground truth instead
  rtexo-telemetry export run.mcap --csv - | head                   CSV to standard output
  rtexo-telemetry export killed.mcap --allow-truncated --csv part.csv
                                                                   what a killed recorder left
  rtexo-telemetry report out/simulate/run.mcap                     report.json, report.md beside it
  rtexo-telemetry report jsic.mcap jstc.mcap tsic.mcap --out cmp   controllers side by side
  rtexo-telemetry plot run.mcap --out figs                         PNG figures of Figs. 1-4

A recording's own config (its "config" metadata) is used for reports and figures; if that file
no longer exists, config/paper.yaml is.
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
    try:
        return read_run(path)
    except TruncatedRecordingError as exc:
        if not allow_truncated:
            raise UsageError(f"{exc} (pass --allow-truncated to use them)") from None
        _note(f"warning: {exc}; using those")
        return read_run(path, allow_truncated=True)


def _config_of(path: str) -> Config:
    """The config a recording was made with, or the default config if that file is gone."""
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
    names, table = (TRUTH_FIELDS, result.truth) if args.truth else (STATE_FIELDS, result.state)
    integers = [i for i, name in enumerate(names) if name in INT_FIELDS]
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


def cmd_report(args) -> int:
    results = [_read(run, args.allow_truncated) for run in args.runs]
    cfg = _config_of(args.runs[0])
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
    cfg = _config_of(args.runs[0])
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


# ----------------------------------------------------------------------------------------------
# parser


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG,
        description="Work with rtexo run recordings (MCAP files with JSON messages, which also open "
                    "in Foxglove): export them to CSV, write the paper's report and figures.")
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
                   help="export the plant truth topic (" + ",".join(TRUTH_FIELDS) + ") instead")
    p.add_argument("--allow-truncated", action="store_true", help=truncated_help)
    p.set_defaults(func=cmd_export)

    for name, func, what in (("report", cmd_report, "report.json and report.md (paper metrics, bounds, timing)"),
                             ("plot", cmd_plot, "PNG figures of the paper's Figs. 1-4")):
        p = sub.add_parser(name, help=what, description=f"Write {what} from one or more recordings "
                                                        "(several: compared side by side).")
        p.add_argument("runs", nargs="+", metavar="RUN.mcap", help="recordings")
        p.add_argument("--out", metavar="DIR", help="output folder (default: the first recording's folder)")
        p.add_argument("--allow-truncated", action="store_true", help=truncated_help)
        p.set_defaults(func=func)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:           # --help (0) or a usage error (2), already printed
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    try:
        return args.func(args)
    except (UsageError, RecordingError, ConfigError) as exc:
        _error(str(exc))
        return EXIT_USAGE
    except KeyboardInterrupt:
        _error("interrupted")
        return EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())
