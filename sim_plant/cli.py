"""The ``sim-plant`` command line."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rtexo.config import DEFAULT_CONFIG, ConfigError
from sim_plant.config import load
from rtexo import __version__

EPILOG = """\
examples:
  sim-plant run                                    drives, arm and EMG node on udp_loopback (config)
  sim-plant run --bus socketcan:vcan0 --faults drop=0.01,seed=3
  sim-plant run --human replay:../shared/data/biceps_bursts_1khz.csv --truth truth.mcap
  sim-plant run --emg-fault leadoff:ch1@2.0        electrode 1 off 2 s after the first SYNC
  sim-plant run --emg-fault hum:biceps@1.5+2=0.1   0.1 mV of 50 Hz hum on the biceps for 2 s
  sim-plant run --drive-fault emcy:1@3.0           drive 1 raises EMCY 0x1000 at 3 s, fault reaction
  sim-plant emg --duration 36 --out emg.csv        the synthetic wearer's raw EMG (replayable)
  sim-plant emg --human replay:../shared/data/biceps_bursts_1khz.csv --duration 5 --out x.csv

exit codes: 0 ok, 1 runtime failure, 2 usage or config error.
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sim-plant", formatter_class=argparse.RawDescriptionHelpFormatter,
                                     description="The plant simulator: CiA 402-like drives, the 2-DOF arm "
                                                 "and the wearer's EMG.", epilog=EPILOG)
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    p = sub.add_parser("run", help="the plant as a CAN node set: two CiA 402 drives, the arm, the EMG amplifier",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Answer the controller's SYNC as drives 1-2 and EMG node 3 (CANopen "
                                   "predefined connection set, layouts in config/rtexo.dbc). Runs until "
                                   "SIGTERM/SIGINT (exit 0). When SYNC stops, the plant keeps running on "
                                   "its own clock and the drives react to the lost master (EMCY, quick stop).")
    p.add_argument("--config", default=str(DEFAULT_CONFIG), metavar="FILE")
    p.add_argument("--bus", default=None, metavar="IF:CH",
                   help="python-can interface and channel (default: the config's bus, udp_loopback)")
    p.add_argument("--human", default=None, metavar="MODEL", help="synthetic or replay:CSV (default: config)")
    p.add_argument("--faults", default=None, metavar="SPEC",
                   help="inject faults on what the plant sends, e.g. drop=0.01,dup=0.01,seed=1 "
                        "(see rtexo/buses/faulty.py)")
    p.add_argument("--emg-fault", default=None, metavar="SPEC",
                   help="EMG amplifier faults KIND:CHANNEL@START[+DURATION][=VALUE], comma-separated; "
                        "KIND: leadoff (flat 0 and the frame's lead-off status bit), flat (=mV, default 0), "
                        "clip (gain, default 1000, clipped at the ADC rail), offset (=mV, default 1), "
                        "hum (50 Hz, =mV amplitude, default 0.05); CHANNEL: ch1, ch2 or a muscle name; "
                        "times in s of plant time (SYNC count x dt), e.g. leadoff:ch1@2.0 "
                        "(see sim_plant/faults.py)")
    p.add_argument("--drive-fault", default=None, metavar="SPEC",
                   help="drive errors, comma-separated: emcy:DRIVE@START[=CODE] (the drive sends EMCY CODE, "
                        "default 0x1000, and runs its fault reaction), nan:DRIVE@START (its encoder reading "
                        "turns non-finite: the state frame's position on its rail), e.g. emcy:1@2.0")
    p.add_argument("--mode", default="realtime", choices=("realtime", "lockstep"),
                   help="lockstep: wait longer before running on the own clock (default: realtime)")
    p.add_argument("--truth", default=None, metavar="FILE.mcap",
                   help="record the plant's ground truth; strftime fields are filled in at the start, e.g. "
                        "truth-%%Y%%m%%d-%%H%%M%%S.mcap")
    p.add_argument("--zenoh", metavar="FILE.json5", help="zenoh session config (default: config/zenoh-plant.json5)")
    p.add_argument("--zenoh-listen", metavar="ENDPOINT", help="listen endpoint, e.g. tcp/127.0.0.1:7448")
    p.add_argument("--no-telemetry", action="store_true", help="do not publish the plant's truth over zenoh")
    p.add_argument("--latency", default=None, metavar="FILE.npy",
                   help="write (cycle, receive time) of each cycle's first torque command (benchmarks)")
    p.add_argument("--log-format", default="text", choices=("text", "json"),
                   help="log lines as text (default; with journald's <N> priority prefix under systemd) or "
                        "one JSON object per line")
    p.add_argument("--quiet", action="store_true", help="no log lines")
    p.set_defaults(func=cmd_run)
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
    from rtexo.buses import BusSpecError
    from rtexo.buses.faulty import FaultSpecError
    from sim_plant.faults import PlantFaultSpecError
    from sim_plant.wearers.replay import ReplayError
    try:
        return args.func(args)
    except (BusSpecError, FaultSpecError, PlantFaultSpecError) as exc:
        print(f"sim-plant: error: {exc}", file=sys.stderr)
        return 2
    except ConfigError as exc:
        print(f"sim-plant: config error: {exc}", file=sys.stderr)
        return 2
    except (ReplayError, ValueError) as exc:
        print(f"sim-plant: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"sim-plant: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # a runtime failure: one clear line, not a traceback (as rtexo's CLI)
        print(f"sim-plant: failed: {exc.__class__.__name__}: {exc}", file=sys.stderr)
        return 1


def cmd_emg(args) -> int:
    from sim_plant import wearers
    pc = load(args.config)
    cfg = pc.cfg
    wearer = wearers.make(args.human or pc.wearer.model, pc)
    duration = args.duration if args.duration is not None else cfg.cycle.duration
    if not 0 < duration <= 86400:
        raise ValueError(f"--duration {duration:g}: expected seconds in (0, 86400]")
    steps = int(round(duration / cfg.cycle.dt))
    names = [m.name for m in cfg.emg.muscles]
    has_torque = wearer.activation_torque(0) is not None
    torque_cols = [f"tau_e{i + 1}_activation" for i in range(cfg.n_joints)] if has_torque else []
    with Path(args.out).open("w", encoding="utf-8") as fh:
        fh.write(",".join(["time_s"] + [f"{n}_mV" for n in names] + torque_cols) + "\n")
        for k in range(steps):
            row = [f"{k * cfg.cycle.dt:.3f}"] + [f"{x:.6f}" for x in wearer.sample(k)]
            if has_torque:
                row += [f"{x:.6f}" for x in wearer.activation_torque(k)]
            fh.write(",".join(row) + "\n")
    print(f"wrote {steps} samples of {', '.join(names)} to {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())


def cmd_run(args) -> int:
    import logging
    import signal

    import msgspec

    from rtexo.buses import open_bus, open_configured, parse_bus
    from rtexo.buses.faulty import FaultSpec
    from rtexo.cia402 import DriveState
    from rtexo.fields import truth_fields
    from rtexo.logs import NOTICE, setup_logging
    from rtexo.recording import SampleLog, log_to_mcap
    from rtexo.runtime import configure_realtime
    from rtexo.sdnotify import Notifier
    from rtexo.service import expand_path
    from rtexo.transport import Transport
    from sim_plant import wearers
    from sim_plant.node import PlantNode
    from sim_plant.service import PlantService

    from sim_plant.faults import PlantFaults, parse_drive_faults, parse_emg_faults

    pc = load(args.config)
    cfg = pc.cfg
    plant_faults = PlantFaults(cfg.cycle.dt,
                               parse_emg_faults(args.emg_fault or "", [m.name for m in cfg.emg.muscles]),
                               parse_drive_faults(args.drive_fault or ""))
    spec = args.human or pc.wearer.model
    wearer = wearers.make(spec, pc)
    interface, channel = parse_bus(args.bus) if args.bus else (cfg.bus.interface, cfg.bus.channel)
    if args.faults:
        FaultSpec.parse(args.faults)          # refuse a bad spec before opening anything
        bus = open_bus("faulty", f"{interface}:{channel}", faults=args.faults)
    else:
        bus = open_configured(cfg, args.bus)
    # quiet: the plant logs nothing at err (its drives' faults are the simulation's, warnings)
    setup_logging(args.log_format, logging.ERROR if args.quiet else logging.INFO, program="sim-plant",
                  logger="sim_plant", background=True)       # written by the writer thread (rtexo.background)
    logger = logging.getLogger("sim_plant.service")

    def log(msg: str) -> None:
        logger.log(logging.WARNING if " not permitted" in msg or " not set" in msg else logging.INFO, msg)

    stop = {"now": False}

    def on_signal(signum, frame):
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    plant = PlantNode(pc, wearer, faults=plant_faults)
    writer = None
    if args.truth:
        args.truth = expand_path(args.truth)
        try:
            writer = SampleLog(args.truth + ".samples", truth_fields(cfg.n_joints))
        except OSError as exc:
            bus.shutdown()
            raise ValueError(f"--truth {args.truth}: cannot create the recording ({exc.strerror})") from None
    publisher = session = None
    if not args.no_telemetry:
        from rtexo.telemetry import KIND_TRUTH, BatchPublisher, keys, open_session
        try:
            session = open_session("plant", args.zenoh, listen=[args.zenoh_listen] if args.zenoh_listen else None)
        except Exception as exc:
            bus.shutdown()
            if writer is not None:
                writer.close()
            raise ValueError(f"zenoh session could not open ({exc}); use --zenoh-listen tcp/127.0.0.1:PORT "
                             "or --no-telemetry") from None
        publisher = BatchPublisher(session, keys(cfg.robot.name)["truth"], KIND_TRUTH,
                                   fields=truth_fields(cfg.n_joints), lossless=args.mode == "lockstep")
    sinks = [f for f in (writer.add if writer else None, publisher.add if publisher else None) if f]
    if len(sinks) == 2:
        def sink(truth):
            sinks[0](truth)
            sinks[1](truth)
    else:
        sink = sinks[0] if sinks else None
    transport = Transport(bus)
    notifier = Notifier.from_environment()
    watchdog = notifier.watchdog()
    service = PlantService(cfg, plant, transport, args.mode, truth_sink=sink, logger=logger, stop=lambda: stop["now"])
    if notifier.enabled:
        status_due = [0.0]

        def tick(now: float) -> None:
            watchdog.tick(now)
            if now >= status_due[0]:            # once a second: what `systemctl status` shows
                status_due[0] = now + 1.0
                states = plant.drive_states           # (first: the plant's state, not a prepared answer's)
                notifier.status((f"{service.syncs} SYNCs, cycle {plant.k}" if service.syncs else "waiting for SYNC")
                                + "; drives " + " ".join(DriveState(s).name for s in states))
        service.tick = tick
    # the plant stands in for hardware: give it the realtime treatment too, one priority below
    rt = configure_realtime(cfg.replace(timing=msgspec.structs.replace(
        cfg.timing, sched_fifo_priority=max(0, cfg.timing.sched_fifo_priority - 1), mlockall=False)), log)
    service.spin = bool(pc.plant.spin_poll and rt["sched_fifo"] and args.mode == "realtime")
    service.prepare = pc.plant.prepare_answer
    logger.log(NOTICE, f"ready on {interface}:{channel} ({spec}; drives {', '.join(str(n) for n in plant.drive_nodes)}"
               + (f", EMG node {plant.emg_node})" if plant.emg_node is not None else ")")
               + (f", faults {args.faults}" if args.faults else "")
               + (f", EMG faults {args.emg_fault}" if args.emg_fault else "")
               + (f", drive faults {args.drive_fault}" if args.drive_fault else "")
               + (f"; truth to {args.truth}" if args.truth else ""))
    notifier.ready(f"ready on {interface}:{channel}")
    try:
        service.run()
    finally:
        notifier.stopping(f"stopping after {service.syncs} SYNCs")
        transport.close()
        if publisher is not None:
            publisher.flush()
            session.close()
        if writer is not None:
            writer.close()
            epoch_ns = _network_epoch_ns(service, cfg.cycle.dt)
            meta = {"process": "sim-plant", "config": str(Path(cfg.source).resolve()), "human": spec,
                    "wearer": wearer.describe(), "mode": args.mode, "dt": cfg.cycle.dt, "epoch_ns": epoch_ns}
            n = log_to_mcap(args.truth + ".samples", args.truth, meta, cfg.robot.name, kind="truth",
                            epoch_ns=epoch_ns)
            logger.info(f"recorded {n} truth samples to {args.truth}")
    if args.latency:
        import numpy as np
        np.save(args.latency, np.c_[np.frombuffer(service.cmd_k, dtype=np.int64).astype(float),
                                    np.frombuffer(service.cmd_t, dtype=np.float64)])
    notifier.close()
    logger.info(f"stopped after {service.syncs} SYNCs ({service.prepared_answers} answered as prepared), "
                f"{service.frames_in} frames in, {transport.frames_out} out; "
                f"longest stall {1000 * service.longest_stall_s:.1f} ms ({service.stalls_10ms} over 10 ms)")
    from rtexo import background
    background.drain()
    return 0


def _network_epoch_ns(service, dt: float) -> int | None:
    """The wall clock (Unix ns) at the network's cycle 0, the origin of the truth's log_time: the
    network time of cycle 0 the master wrote to the devices at boot (0x2F00, microseconds since
    the CANopen epoch 1984-01-01, as CiA 301 TIME_OF_DAY counts), as it was at the first SYNC;
    without one the wall clock of the first SYNC less its cycles; None before any SYNC (then the
    recording's own default, now)."""
    from rtexo.master import CANOPEN_EPOCH_NS
    if service.first_sync is None:
        return None
    wall_ns, k, epoch_us = service.first_sync
    if epoch_us is not None:
        return CANOPEN_EPOCH_NS + 1000 * epoch_us
    return wall_ns - int(round(k * dt * 1e9))
