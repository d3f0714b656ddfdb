"""The plant node: the configured devices as real CANopen slaves (a CiA 402 drive per joint,
sim_plant/cia402_device.py, and the EMG amplifier, sim_plant/emg_device.py, each serving its
EDS), the arm and the wearer, behind CAN frames, with no clock and no I/O (the service or the
in-process bus moves frames and time).

On SYNC(k) (k: the absolute cycle, from the TIME before it and the SYNC counter; SPEC section
4): the arm has been integrated up to this instant; the drives get the joint state, the devices'
clocks advance to it, the EMG amplifier gets this cycle's samples, the SYNC is delivered (the
drives latch the RPDO received since SYNC(k-1)) and the devices answer with their TPDOs; the
torques they apply then act on [k, k+1], with the wearer's torque. A gap in the SYNC counter
means missed SYNCs: the arm and the devices' clocks advance over them. Until a TIME says which
cycle a SYNC is, the plant counts its own cycles and publishes no truth (its k would not be the
controller's). A SYNC that resumes after the plant ran on its own clock (``run_without_sync``) is
answered at once, the world having moved on. The plant's own faults (EMG amplifier, drive
errors: sim_plant/faults.py) are scheduled in absolute cycles. A service answers SYNC in two
halves (``answer_sync``: the frames, sent at once; ``finish_sync``: the applied and the wearer's
torques, the truth), with the results of ``on_sync``, which does both.
"""
from __future__ import annotations

import math

import numpy as np

from rtexo import hardware
from rtexo.fieldbus import cia301
from rtexo.fieldbus.od import load_od
from sim_plant import truth
from sim_plant.arm import Arm
from sim_plant.canopen_device import ROUTING_EPOCH
from sim_plant.cia402_device import EMCY_ENCODER, Cia402Drive, DriveLimits
from sim_plant.emg_device import SCALE_MV, EmgAmplifier

BLOCK = 1000   # the wearer's EMG comes in blocks of this many cycles
# A block takes ~1.2 ms to make (the wearer's activations ~0.4 ms, its raw EMG ~0.35 ms, the true
# torque's pre-processing ~0.5 ms): more than the slack between a cycle's commands and the next SYNC. It is made in
# stages over the last PREFETCH cycles of the block before, one stage a cycle, so the answer to
# no SYNC waits for it (in one cycle, the answers after each block boundary came up to 0.6 ms
# late: the collect window).
PREFETCH = 4
EPOCH, PERIOD = (0x2F00, 0), (0x1006, 0)


class PlantNode:
    def __init__(self, pc, wearer, faults=None):
        cfg, plant = pc.cfg, pc.plant
        self.cfg = cfg
        self.dt = dt = cfg.cycle.dt
        self.arm = Arm(pc.model(), plant.initial_q, plant.initial_dq, plant.substeps)
        self.wearer = wearer
        d = plant.drives
        self.drives = []
        for i, j in enumerate(cfg.joints):
            s = cfg.device(j.drive)
            limits = DriveLimits(j.torque_limit, d.quick_stop_damping[i], d.command_timeout_s, d.quick_stop_max_s,
                                 d.standstill_velocity)
            self.drives.append(Cia402Drive(load_od(s.eds_path(), s.node_id), s.node_id, limits))
        amplifiers = [s for s in cfg.devices if hardware.role(s) == "emg"]
        self.amplifier = None
        self._channel_of: tuple[int, ...] = ()
        if amplifiers:
            s = amplifiers[0]
            self.amplifier = EmgAmplifier(load_od(s.eds_path(), s.node_id), s.node_id)
            names = [m.name for m in cfg.emg.muscles]
            self._channel_of = tuple(names.index(ch) for ch in s.channels)   # channel -> muscle row
        self.devices = (*self.drives, *((self.amplifier,) if self.amplifier else ()))
        self.drive_nodes = tuple(dr.node_id for dr in self.drives)
        self.emg_node = self.amplifier.node_id if self.amplifier else None
        self.command_timeout_s = d.command_timeout_s
        self.n_emg = len(cfg.emg.muscles)
        self.use_activation = plant.wearer.torque_source == "activation"
        if self.use_activation and wearer.activation_torque(0) is None:
            raise ValueError(f"wearer model {wearer.name!r} has no activation torque; "
                             "use plant.wearer.torque_source: emg_model")
        self.truth_emg = truth.make(pc)            # the wearer's true torque from its EMG (sim_plant/truth.py)
        self._block = -1
        self._pending: dict | None = None     # the next block, made in stages (PREFETCH)
        self._emg_q: list[list[float]] = []
        self._tau_true: list[list[float]] = []
        self.tau_e = [0.0] * cfg.n_joints
        self._applied = [0.0] * cfg.n_joints       # what the drives apply over the current interval
        self._braked = [True] * cfg.n_joints
        self.k: int | None = None                  # the cycle of the last SYNC (own count until aligned)
        self.aligned = False                       # k is the master's absolute cycle
        self._time_k: int | None = None            # the cycle the last TIME named for the next SYNC
        self._counter = 0                          # the last SYNC's counter
        self._advanced = False                     # [k, k+1] already integrated
        self.own_clock_cycles = 0                  # cycles run without SYNC since the last one
        self.faults = faults if faults else None
        self._drive_due = list(faults.drive_due) if faults else []
        self._emg_status_block: list[int] | None = None
        self.emg_status = 0
        self.overflow = cfg.bus.sync_counter_overflow
        self.time_tolerance = max(1, int(round(1.0 / dt)))
        self.bad_times = 0                         # TIMEs that disagreed with the cycle count
        self.gap = 1
        self.command_ids = tuple(cia301.rpdo_id(1, n) for n in self.drive_nodes)
        self._routes: dict[int, tuple] = {}       # identifier -> the devices consuming it
        self._routes_epoch = -1                   # ... for the devices' routing as it was then
        # the instant of the last SYNC answered before its bookkeeping (answer_sync): the applied
        # torques, the wearer's torque and the truth are settled before anything else happens
        self._unsettled = False
        self._truth_due = False
        # the answer to the SYNC expected next, made ahead of it (prepare): (counter, frames, the
        # state to go back to when something else comes first, the TIMEs taken while it stood)
        self._prepared: tuple | None = None

    # -- frames in --------------------------------------------------------------------------
    def boot(self):
        """Power on: every device initialises and sends its boot-up message (CiA 301)."""
        if self._prepared is not None:
            self.discard_prepared()
        out = []
        for dev in self.devices:
            out += dev.power_on()
        return out

    def on_frame(self, can_id: int, data: bytes):
        """One frame from the bus -> the frames the devices answer (a SYNC: the cycle's TPDOs).
        A frame goes to the devices that consume its identifier (CanopenDevice.consumes)."""
        if self._prepared is not None:
            if can_id == cia301.TIME_ID:
                out = self._time_while_prepared(data)
                if out is not None:
                    return out
            else:
                self.discard_prepared()
        if can_id == cia301.SYNC_ID:
            counter = cia301.decode_sync(data)
            if counter is None:
                return []
            frames, _ = self.on_sync(counter)
            return frames
        if self._unsettled:
            self._settle()
        if can_id == cia301.TIME_ID:
            self._on_time(data)
        out = []
        for dev in self._consumers_of(can_id):
            out += dev.on_frame(can_id, data)
        return out

    def _consumers_of(self, can_id: int) -> tuple:
        if ROUTING_EPOCH[0] != self._routes_epoch:
            self._routes = {}
            self._routes_epoch = ROUTING_EPOCH[0]
        devices = self._routes.get(can_id)
        if devices is None:
            devices = self._routes[can_id] = tuple(dev for dev in self.devices if dev.consumes(can_id))
        return devices

    def _time_while_prepared(self, data: bytes):
        """A TIME before the SYNC whose answer is prepared (the master sends one before every
        ``bus.time_every_cycles``-th SYNC). When it names that SYNC's cycle, the one the plant and
        every device counted, handling it before the answer would have changed nothing in the
        answer: it is handled now, what it names is dropped as already counted, and it is kept
        with the answer, so that a later ``discard_prepared`` hands it over again as it came
        -> the frames. Otherwise the state is put back (-> None; the caller handles it as
        usual). Only when every device that consumes the identifier reads it as a TIME (an RPDO
        configured on 0x100 applies at the SYNC the answer already passed)."""
        devices = self._consumers_of(cia301.TIME_ID)
        if not all(dev.reads_as_time(cia301.TIME_ID) for dev in devices):
            self.discard_prepared()
            return None
        self._on_time(data)
        out = []
        fits = self._time_k == self.k
        for dev in devices:
            out += dev.on_frame(cia301.TIME_ID, data)
            fits = fits and dev.time_names_counted_cycle()
        if not fits or out:
            self.discard_prepared()
            return None
        self._time_k = None
        p = self._prepared
        self._prepared = (*p[:3], p[3] + (data,))
        return out

    def _on_time(self, data: bytes) -> None:
        """TIME carries the network time of the coming SYNC: its absolute cycle (0x2F00, 0x1006)."""
        us = cia301.decode_time_us(data)
        dev = self.devices[0] if self.devices else None
        if us is None or dev is None:
            return
        epoch, period = dev.get(*EPOCH), dev.get(*PERIOD)
        if period:
            k = -((epoch - us) // period)                     # ceil((T - t0) / period)
            if k >= 0:                                        # before cycle 0: no cycle of this run
                self._time_k = k
            else:
                self.bad_times += 1

    # -- time -------------------------------------------------------------------------------
    def _step(self) -> None:
        """Integrate the arm over one cycle with the applied torques and the wearer's torque."""
        self.arm.advance([a - te for a, te in zip(self._applied, self.tau_e)], self.dt, self._braked)

    def advance(self) -> None:
        """Integrate [k, k+1] now (after the answer to SYNC(k) went out: the torques the drives
        latched at SYNC(k) and the wearer's are known), and load the next EMG block when due."""
        if self._prepared is not None:
            self.discard_prepared()
        if self._unsettled:
            self._settle()
        if self.k is None or self._advanced:
            return
        self._step()
        self._advanced = True
        b, i = divmod(self.k + 1, BLOCK)
        if b != self._block:
            self._load_block(b)
        elif i >= BLOCK - PREFETCH:
            self._prefetch(b + 1, i - (BLOCK - PREFETCH))

    def _next_k(self, counter: int) -> int:
        """The cycle of a SYNC with this counter: TIME's when one came (once aligned, a TIME that
        disagrees with the count by more than a second of cycles is not believed), else counted
        on from the SYNC counter."""
        n = self.overflow
        gap = (counter - self._counter) % n if n and counter and self._counter else 1
        self.gap = gap or n                        # the SYNCs since the last one received
        # counted on from the cycle of the last SYNC received, not from the cycles the plant has
        # run on its own clock since (those are part of the counter's jump)
        counted = None if self.k is None else self.k - self.own_clock_cycles + gap
        if self._time_k is not None:
            k, self._time_k = self._time_k, None
            if not self.aligned or counted is None or abs(k - counted) <= self.time_tolerance:
                self.aligned = True
                return k
            self.bad_times += 1
        return 0 if counted is None else counted

    def on_sync(self, counter: int):
        """SYNC with this counter -> (frames to send, truth tuple or None before the cycle is the
        master's). The arm was integrated to the previous interval's end (or is here)."""
        frames = self.answer_sync(counter)
        return frames, self.finish_sync()

    def answer_sync(self, counter: int):
        """The first half of ``on_sync``: the devices' answer to SYNC (-> the frames to send),
        ahead of the cycle's bookkeeping that ``finish_sync`` (or whatever comes next) does, so
        that a service sends the answer first. Either way the results are the same."""
        if self._prepared is not None:
            self.discard_prepared()
        if self._unsettled:
            self._settle()
        self._truth_due = False
        was_aligned = self.aligned
        k = self._next_k(counter)
        self._counter = counter
        if self.k is not None and self.aligned and not was_aligned:
            self.k = k - self.gap                  # the first TIME relabels the own count
        if self.k is not None:
            if k <= self.k:
                # a SYNC behind the plant's clock (the master resumes after the plant ran on its own
                # clock past it, or a repeated SYNC): the world cannot go back, so the devices
                # answer with what is there now and the cycle count stays
                self.own_clock_cycles = 0
                return self._deliver(counter)
            # the cycles to integrate: up to the SYNC's cycle from the plant's (those run on the
            # own clock are done; a first TIME relabels the count above, it adds no time)
            steps = k - self.k
            for j in range(steps):
                if j or not self._advanced:
                    self._step()                    # the cycles whose SYNC was missed, and the last
                if j < steps - 1:
                    self._tick(self.k + 1 + j, deliver=False)
        self.own_clock_cycles = 0
        frames = self._tick(k, counter=counter)
        self._truth_due = self.aligned
        return frames

    # -- the answer made ahead ------------------------------------------------------------------
    def prepare(self) -> bool:
        """Make the answer to the SYNC expected next (the next cycle, its counter one on) now,
        ahead of it, and keep it with the state it started from: a service calls this once the
        arm advanced over [k, k+1] (the cycle's commands are in), in the slack before the SYNC,
        so the answer goes out as soon as that SYNC comes (``take_prepared``), as a real drive's
        does from hardware, instead of after ~30-70 us of the devices' Python. A TIME naming
        that cycle leaves it standing (``_time_while_prepared``). If anything else comes first (a
        late command, an SDO, a TIME naming another cycle, another counter, the plant's own
        clock), every entry point puts the state back before it handles it
        (``discard_prepared``), so the plant does exactly what it did without this. -> whether
        an answer was made (not before the cycle is the master's, nor when the next SYNC starts
        an EMG block or a TIME is pending)."""
        if (self._prepared is not None or self.k is None or not self.aligned or not self._advanced
                or self._unsettled or self._time_k is not None or self.own_clock_cycles
                or (self.k + 1) // BLOCK != self._block):
            return False
        n = self.overflow
        if n and not self._counter:
            return False
        counter = self._counter % n + 1 if n else 0
        snap = (self.__dict__.copy(), list(self._drive_due), [dev.snapshot() for dev in self.devices])
        frames = self.answer_sync(counter)
        self._prepared = (counter, frames, snap, ())
        return True

    def take_prepared(self, counter: int):
        """SYNC with this counter came: the prepared answer if it was for it (-> its frames; the
        plant is then where ``answer_sync(counter)`` would have left it), else None with the
        state put back (the caller goes on with ``answer_sync``)."""
        p = self._prepared
        if p is None:
            return None
        if counter != p[0]:
            self.discard_prepared()
            return None
        self._prepared = None
        return p[1]

    def discard_prepared(self) -> None:
        """Put the state back to where ``prepare`` found it, then hand over the TIMEs that came
        since as they came (as if the answer had never been made; a TIME sends nothing)."""
        p, self._prepared = self._prepared, None
        if p is None:
            return
        attrs, drive_due, devices = p[2]
        self.__dict__.clear()
        self.__dict__.update(attrs)
        self._drive_due = drive_due
        for dev, snap in zip(self.devices, devices):
            dev.restore(snap)
        for data in p[3]:
            self.on_frame(cia301.TIME_ID, data)

    def finish_sync(self):
        """The second half of ``on_sync``: the torques the drives apply over [k, k+1], the
        wearer's -> the cycle's truth tuple, or None before the cycle is the master's."""
        if self._prepared is not None:
            self.discard_prepared()
        if self._unsettled:
            self._settle()
        due, self._truth_due = self._truth_due, False
        return self.truth() if due else None

    def _tick(self, k: int, deliver: bool = True, counter: int = 0):
        """The instant of cycle k: device clocks, the drives' joint state and fault schedule, the
        EMG samples, then (``deliver``) the SYNC; -> the devices' frames."""
        self.k = k
        self._advanced = False
        out = []
        dt = self.dt
        arm = self.arm
        while self._drive_due and self.aligned and k >= self._drive_due[0][0]:
            _, kind, i, code = self._drive_due.pop(0)
            if kind == "emcy":
                self.drives[i].fault(code)
            else:
                self.drives[i].fault(EMCY_ENCODER)        # the encoder reading turned non-finite
        q, dq = arm.q, arm.dq
        for i, dr in enumerate(self.drives):
            dr.set_joint_state(q[i], dq[i])
        for dev in self.devices:
            out += dev.advance(dt)
        b, i = divmod(k, BLOCK)
        if b != self._block:
            self._load_block(b)
        if self.amplifier is not None:
            rows = self._emg_q
            self.amplifier.set_samples([rows[m][i] for m in self._channel_of], self._status_at(i))
        if deliver:
            out += self._deliver(counter)
            self._unsettled = True             # _settle() before anything else happens
        else:
            self._settle()
        return out

    def _settle(self) -> None:
        """The rest of the instant of cycle k, after the answer: the wearer's torque and what
        the drives apply over [k, k+1] (latched at the SYNC)."""
        self._unsettled = False
        self.tau_e = (self.wearer.activation_torque(self.k) if self.use_activation
                      else [t[self.k % BLOCK] for t in self._tau_true])
        self._applied = [dr.applied_torque for dr in self.drives]
        self._braked = [dr.braked for dr in self.drives]

    def _deliver(self, counter: int):
        """SYNC to every device (its counter decoded once: on_sync where the device's SYNC
        identifier is the standard one, else the frame as it came)."""
        out = []
        sync = None
        for dev in self.devices:
            if dev.sync_cob == cia301.SYNC_ID:
                out += dev.on_sync(counter)
            else:
                if sync is None:
                    sync = cia301.encode_sync(counter)
                out += dev.on_frame(cia301.SYNC_ID, sync)
        return out

    def _status_at(self, i: int) -> int:
        s = self._emg_status_block
        self.emg_status = s[i] if s is not None else 0
        return self.emg_status

    def _load_block(self, b: int) -> None:
        """The EMG amplifier's samples as it quantises them (0.1 uV, 16 bit) and the wearer's
        true torque: the muscle model of that EMG through the same pre-processing (its filters
        carry their state from block to block). Block b as prefetched when it was (the same
        arithmetic in the same order), else made now."""
        p, self._pending = self._pending, None
        if p is None or p["b"] != b:
            # a jump (or the first block): the truth's filters go on from whatever block they
            # processed last, as they would have without the prefetch
            p = {"b": b, "next": 0}
        self._run_stages(p, PREFETCH - 1)             # what a lost SYNC left undone, or all
        self._emg_status_block = p["status"]
        self._emg_q = p["q"]
        self._tau_true = p["tau_true"]
        self._block = b

    def _prefetch(self, b: int, stage: int) -> None:
        p = self._pending
        if p is None or p["b"] != b:
            p = self._pending = {"b": b, "next": 0}
        self._run_stages(p, stage)

    def _run_stages(self, p: dict, last: int) -> None:
        """The stages of block p["b"] up to ``last``, in order: a cycle whose SYNC was lost ran
        no advance(), so the next one does its stage too."""
        while p["next"] <= last:
            self._stage(p, p["next"])
            p["next"] += 1

    def _stage(self, p: dict, stage: int) -> None:
        b = p["b"]
        if stage == 0:                                   # what the wearer can make ahead
            prepare = getattr(self.wearer, "prepare", None)
            if prepare is not None:
                prepare(b)
        elif stage == 1:                                 # the wearer's raw EMG
            p["raw"] = self.wearer.block(b)
        elif stage == 2:                                 # the amplifier's quanta, the true torque
            p["q"] = np.clip(np.round(p["raw"] / SCALE_MV), -32768, 32767) * SCALE_MV
            p["truth"] = self.truth_emg.process(p["q"])
        else:
            q, status = p["q"], None
            if self.faults is not None:    # the amplifier's faults: after the truth, which they do not touch
                sent, status = self.faults.emg_block(b, p["raw"], 32767 * SCALE_MV)
                q = np.clip(np.round(sent / SCALE_MV), -32768, 32767) * SCALE_MV
            p["q"], p["status"] = q.tolist(), status
            p["tau_true"] = [t.tolist() for t in p["truth"]]

    def run_without_sync(self, cycles: int):
        """The master is silent (wall clock, no SYNC): the arm and the devices' protections go on.
        -> (frames to send, truth tuples). The virtual cycles count on, so a SYNC that resumes
        later is not counted twice."""
        if self._prepared is not None:
            self.discard_prepared()
        frames, truths = [], []
        if self.k is None:
            return frames, truths
        for _ in range(cycles):
            self.advance()
            frames += self._tick(self.k + 1, deliver=False)
            self.own_clock_cycles += 1
            if self.aligned:
                truths.append(self.truth())
        return frames, truths

    # -- frames out -------------------------------------------------------------------------
    def truth(self):
        if self._prepared is not None:
            self.discard_prepared()
        if self._unsettled:
            self._settle()
        arm, d = self.arm, self.drives
        return (self.k * self.dt, self.k, *arm.q, *arm.dq, *self.tau_e,
                *self._applied, *(int(dr.state) for dr in d))

    @property
    def drive_states(self) -> tuple:
        if self._prepared is not None:
            self.discard_prepared()
        return tuple(dr.state for dr in self.drives)

    @property
    def operational(self) -> bool:
        if self._prepared is not None:
            self.discard_prepared()
        return all(dev.nmt_state == cia301.NmtState.OPERATIONAL for dev in self.devices)
