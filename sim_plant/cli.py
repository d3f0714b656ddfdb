"""The ``sim-plant`` command line."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rtexo.config import DEFAULT_CONFIG, ConfigError, load_config

EPILOG = """\
examples:
  sim-plant emg --duration 36 --out emg.csv        the synthetic wearer's raw EMG (replayable)
  sim-plant emg --human replay:../shared/data/biceps_bursts_1khz.csv --duration 5 --out x.csv

exit codes: 0 ok, 1 runtime failure, 2 usage or config error.
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sim-plant", formatter_class=argparse.RawDescriptionHelpFormatter,
                                     description="The plant simulator: CiA 402-like drives, the 2-DOF arm "
                                                 "and the wearer's EMG.", epilog=EPILOG)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    p = sub.add_parser("emg", help="write the wearer model's raw EMG to CSV (time_s, <muscle>_mV, ...)",
                       description="Write the raw EMG the EMG node would send, one row per cycle, in the "
                                   "CSV format that replay reads; with a synthetic wearer also the "
                                   "prescribed torque and the activation torque.")
    p.add_argument("--config", default=str(DEFAULT_CONFIG), metavar="FILE")
    p.add_argument("--human", default=None, metavar="MODEL", help="synthetic or replay:CSV")
    p.add_argument("--duration", type=float, default=None, metavar="S")
    p.add_argument("--out", required=True, metavar="CSV")
    p.set_defaults(func=cmd_emg)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from sim_plant.wearers.replay import ReplayError
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"sim-plant: config error: {exc}", file=sys.stderr)
        return 2
    except (ReplayError, ValueError) as exc:
        print(f"sim-plant: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"sim-plant: error: {exc}", file=sys.stderr)
        return 2


def cmd_emg(args) -> int:
    from sim_plant import wearers
    cfg = load_config(args.config)
    wearer = wearers.make(args.human or cfg.wearer.model, cfg)
    duration = args.duration if args.duration is not None else cfg.cycle.duration
    if not 0 < duration <= 86400:
        raise ValueError(f"--duration {duration:g}: expected seconds in (0, 86400]")
    steps = int(round(duration / cfg.cycle.dt))
    names = [m.name for m in cfg.emg.muscles]
    has_torque = wearer.activation_torque(0) is not None
    with Path(args.out).open("w", encoding="utf-8") as fh:
        fh.write(",".join(["time_s"] + [f"{n}_mV" for n in names] + (["tau_e2_activation"] if has_torque else [])) + "\n")
        for k in range(steps):
            row = [f"{k * cfg.cycle.dt:.3f}"] + [f"{x:.6f}" for x in wearer.sample(k)]
            if has_torque:
                row.append(f"{wearer.activation_torque(k)[1]:.6f}")
            fh.write(",".join(row) + "\n")
    print(f"wrote {steps} samples of {', '.join(names)} to {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
