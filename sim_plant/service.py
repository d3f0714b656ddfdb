"""The plant service: the PlantNode on a CAN bus, clocked by the controller's SYNC.

It answers every SYNC at once. When the SYNC stops (the controller died or stopped) the plant
does not stop with it: after the silence limit the arm and the drives' protections run on the
wall clock (the drives see no command: EMCY, quick stop, fault), so a dead controller is a
realistic fault, not a frozen world. Runs until SIGTERM/SIGINT.

Logs through ``logging`` (rtexo/logs.py; logger ``sim_plant.service``): a drive's state change is
notice, a drive entering its fault reaction or FAULT and a SYNC that stopped are warnings (the
plant itself is fine: it simulates drives reacting to a lost master). ``tick(now)`` is called
from every pass of the loop (at least every 2 ms), for the systemd watchdog.
"""
from __future__ import annotations

import logging
import time

from rtexo.fieldbus import cia301
from rtexo.cia402 import DriveState
from rtexo.config import Config
from rtexo.logs import NOTICE
from rtexo.stall_log import StallLog
from rtexo.transport import Transport
from sim_plant.node import EPOCH, PlantNode


SPIN_COMMANDS_S = 0.0005   # after an answer: poll this long for its commands, then block
SPIN_LATE_S = 0.0003       # poll this long past the SYNC's due time, then block


class PlantService:
    def __init__(self, cfg: Config, plant: PlantNode, transport: Transport, mode: str = "realtime",
                 truth_sink=None, logger: logging.Logger | None = None, stop=None, tick=None):
        self.cfg, self.plant, self.tx, self.mode = cfg, plant, transport, mode
        self.truth_sink = truth_sink
        self.logger = logger or logging.getLogger("sim_plant.service")
        self.stop = stop
        self.tick = tick                          # tick(monotonic now) from every pass of the loop
        self.dt = cfg.cycle.dt
        # silence after which the plant runs on its own clock
        self.silence_s = plant.command_timeout_s if mode == "realtime" else cfg.timing.lockstep_timeout_s
        self.syncs = 0
        self.frames_in = 0
        self.bad_syncs = 0
        # at the first SYNC: the wall clock (Unix ns), the plant cycle and the network time of cycle
        # 0 the master wrote to the devices (0x2F00, us since 1984; None without one): the truth's
        # epoch. Taken then: a later controller run writes its own, while the plant keeps its count
        self.first_sync: tuple[int, int, int | None] | None = None
        self._drive_states = plant.drive_states
        # (plant cycle, monotonic time) of the first torque command answering each SYNC, taken when
        # it came off the bus (before the drive handles it): with the controller's SYNC times this
        # gives the sense -> actuate latency (bench/bench_latency.py)
        from array import array
        self.cmd_k = array("q")
        self.cmd_t = array("d")
        self._cmd_seen = -1
        # the longest time the loop was off its schedule (beyond the wait it asked for): a plant
        # stalled by the host shows here, so tests can tell a host stall from a defect
        self.longest_stall_s = 0.0
        self.stalls_10ms = 0
        self.stall_log = StallLog("sim-plant")      # each one over a period, for $RTEXO_STALL_LOG
        # busy-poll around the frames' due times (realtime mode under SCHED_FIFO, config
        # plant.spin_poll); set by the caller once it knows the scheduling it got
        self.spin = False
        self.spin_lead_s = 0.0002
        # make the answer to the next SYNC once the commands are in (PlantNode.prepare; config
        # plant.prepare_answer): it goes out as soon as the SYNC comes
        self.prepare = True
        self.prepared_answers = 0                 # SYNCs answered with the answer made ahead

    def _report_drives(self) -> None:
        now = self.plant.drive_states
        for i, (old, new) in enumerate(zip(self._drive_states, now)):
            if old != new:
                state = DriveState(new)
                bad = state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE, DriveState.QUICK_STOP_ACTIVE)
                self.logger.log(logging.WARNING if bad else NOTICE,
                                f"drive {i + 1}: {DriveState(old).name} -> {state.name} at cycle {self.plant.k}",
                                extra={"k": self.plant.k, "state": state.name, "drive": i + 1})
        self._drive_states = now

    def _network_epoch_us(self) -> int | None:
        for dev in self.plant.devices:
            try:
                epoch_us = int(dev.get(*EPOCH))
            except (KeyError, TypeError, ValueError):       # a device without the object
                continue
            if epoch_us > 0:
                return epoch_us
        return None

    def _send(self, frames) -> None:
        self.tx.send_many(frames)

    def run(self) -> int:
        plant, tx, sink = self.plant, self.tx, self.truth_sink
        self._send(plant.boot())
        clock = time.monotonic
        dt = self.dt
        last_sync = None
        free_from = None          # wall time the free-running clock counts from
        advance_by = None         # after an answer: integrate once the commands are in, or by then
        cmds_in = set()
        cmd_ids = plant.command_ids
        pending = None            # the last answer's truth: handed to the sink once the arm advanced
        sync_rx = 0.0             # when the last SYNC came in
        commanding = False        # the master commanded the last cycle: poll for this one's too
        spin, lead = self.spin, self.spin_lead_s
        prepare = self.prepare
        while self.stop is None or not self.stop():
            t_wait = clock()
            timeout = 0.002 if advance_by is None else max(0.0, advance_by - t_wait)
            if spin and last_sync is not None and free_from is None:
                # busy-poll while frames are due: from just before the next SYNC until it is in,
                # and from an answer until its commands are in (real drives answer in hardware;
                # a blocking wait adds the VM's wake-up of a halted vCPU, ~70 us, to each hop)
                # (the next SYNC is due a period after this one arrived: the master's deadlines are
                # absolute, and a SYNC that arrived while the plant slept is late by less than lead)
                if advance_by is not None:
                    if commanding and t_wait < sync_rx + SPIN_COMMANDS_S:
                        timeout = 0.0
                elif t_wait < sync_rx + dt - lead:
                    timeout = min(timeout, sync_rx + dt - lead - t_wait)
                elif t_wait < sync_rx + dt + SPIN_LATE_S:
                    timeout = 0.0
            if timeout > 0.0:
                tx.wait(timeout)
            batch = tx.poll()
            received = clock()                 # when these frames were taken off the bus
            for can_id, data in batch:
                self.frames_in += 1
                if can_id == cia301.SYNC_ID:
                    sync_rx = clock()
                    counter = cia301.decode_sync(data)
                    if counter is None:
                        self.bad_syncs += 1
                        continue
                    if advance_by is not None:
                        plant.advance()
                        advance_by = None
                    commanding = len(cmds_in) == len(cmd_ids)    # the last cycle's commands all came
                    # the answer goes out first (made ahead when nothing came between: prepare);
                    # the cycle's bookkeeping (the applied and the wearer's torques, the truth)
                    # is done after it, before anything else
                    frames = plant.take_prepared(counter)
                    if frames is None:
                        frames = plant.answer_sync(counter)
                    else:
                        self.prepared_answers += 1
                    self._send(frames)
                    truth = plant.finish_sync()
                    if self.first_sync is None and plant.k is not None:
                        self.first_sync = (time.time_ns(), plant.k, self._network_epoch_us())
                    # the arm is integrated over [k, k+1] after this cycle's commands came in (they
                    # apply from SYNC(k+1) and do not change it), so integrating never delays them
                    advance_by = clock() + 0.0007
                    cmds_in.clear()
                    self.syncs += 1
                    last_sync = clock()
                    free_from = None
                    if pending is not None and sink is not None:
                        sink(pending)
                    pending = truth
                    if plant.drive_states != self._drive_states:
                        self._report_drives()
                else:
                    out = plant.on_frame(can_id, data)
                    if out:
                        self._send(out)
                    if can_id in cmd_ids and plant.k is not None:
                        if can_id == cmd_ids[0] and plant.k != self._cmd_seen:
                            self._cmd_seen = plant.k
                            if len(self.cmd_t) < 10_000_000:
                                self.cmd_k.append(plant.k)
                                self.cmd_t.append(received)
                        cmds_in.add(can_id)
                        if advance_by is not None and len(cmds_in) == len(cmd_ids):
                            plant.advance()
                            advance_by = None
            if advance_by is not None and clock() >= advance_by:
                plant.advance()
                advance_by = None
            if advance_by is None and pending is not None:
                if sink is not None:           # in the slack: the commands are in, the arm advanced
                    sink(pending)
                pending = None
            if last_sync is not None:
                now = clock()
                if now - last_sync > self.silence_s:
                    if free_from is None:
                        plant.discard_prepared()      # the SYNC it was made for did not come
                        free_from = last_sync + dt
                        self.logger.warning(f"no SYNC for {1000 * (now - last_sync):.0f} ms: the plant runs on "
                                            "its own clock", extra={"k": plant.k})
                    n = int((now - free_from) / dt)
                    if n > 0:
                        frames, truths = plant.run_without_sync(n)
                        free_from += n * dt
                        self._send(frames)
                        if sink is not None:
                            for truth in truths:
                                sink(truth)
                        if plant.drive_states != self._drive_states:
                            self._report_drives()
            if self.tick is not None:
                self.tick(clock())
            if prepare:
                # the next SYNC's answer, once the arm advanced (the cycle's commands are in, or
                # their time is up) and nothing is prepared (PlantNode.prepare checks both; the
                # status line's read of the plant above puts a prepared answer back)
                plant.prepare()
            # the pass took longer than the wait it asked for: a stall (the host, a SIGSTOP). Measured
            # over the whole pass, the answer made ahead included: a stall during any of it counts
            over = clock() - t_wait - timeout
            if over > self.longest_stall_s:
                self.longest_stall_s = over
            if over > 0.010:
                self.stalls_10ms += 1
            if over > dt:
                self.stall_log.note(t_wait + timeout + over, over)
                if len(self.stall_log.pending) >= 100 or self.syncs % 1000 == 0:
                    self.stall_log.flush()
        if pending is not None and sink is not None:
            sink(pending)
        self.stall_log.flush()
        return 0
