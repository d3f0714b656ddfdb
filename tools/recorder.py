"""The recorder process (SPEC section 7): zenoh telemetry in, rotating MCAP recordings out.

One subscriber on ``rtexo/<robot>/**`` with a FIFO handler, polled from the main thread, so every
file write happens in one thread and nothing runs on zenoh's threads but the handler's push.
State and truth batches become one MCAP message per sample, keeping the publisher's sequence
numbers; events and the 1 Hz timing are JSON messages on their own channels. Samples lost on the
way (the publishers drop rather than block) show as gaps between consecutive batches.

Fields: the batches name their fields (rtexo.telemetry: a publisher's first batch and every
NAMES_EVERY-th), and the recording's channels are opened with those names (RunWriter's
state_fields, truth_fields), so a 4-joint arm's recording has its 4-joint schema. A batch that
comes before its stream's names (a recorder that joins a running publisher) waits for them,
0.1 s at most at 1 kHz. A part's state and truth channels are registered with their first sample
(or at the part's close), so they take the names that came by then, whatever other messages the
part already holds; a stream whose names never came gets the fields the other stream's joint
count implies (rtexo.fields). Samples of other fields than their channel's begin the next part.

Time (SPEC section 7): log_time is the wall clock of the controller's network, as in the
controller's own recording. The controller's 1 Hz timing messages carry ``epoch_ns`` (the wall
clock at network cycle 0), ``run_k0`` (the cycle RUNNING began, where the state samples' t = 0)
and ``dt``; until the first one with all three arrives (about a second into the run) the
recorder holds what it receives in memory, then opens the file with that clock and writes it
all. When no such message comes (a publisher that sends no clock, or none within PENDING_MAX_S,
15 s while the controller is still starting, or the stop), the epoch is estimated from the arrival of the held messages (arrival less their
t, the least delayed one), and the meta says so (``epoch_source``). A controller that starts again
(its state numbering restarts, or its timing names another epoch) gets a new part with its own
clock.
"""
from __future__ import annotations

import json
import resource
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from rtexo import fields as field_names
from rtexo.recording import CHUNK_BYTES, TIMING_SCHEMA, RunWriter, timing_topic
from rtexo.telemetry import DEFAULT_FIELDS, KIND_STATE, KIND_TRUTH, StreamDecoder, keys, session_config

# zenoh's default FIFO holds 256 messages, 1.3 s of state and truth at 1 kHz in batches of 10; a
# full FIFO stalls zenoh's receive thread and then the publishers drop. 8192 messages ride out a
# 40 s stall (about 25 MB at most).
FIFO_CAPACITY = 8192
DRAIN_QUIET_S = 0.3     # after SIGINT/SIGTERM: record until the stream is quiet this long,
DRAIN_MAX_S = 2.0       # or this long at most
IDLE_SLEEP_S = 0.005          # poll period when the FIFO is empty (a batch comes every 10 ms)
PROGRESS_S = 5.0
# longest the recorder holds messages waiting for the controller's clock: its first timing
# message comes a second after the loop starts, with run_k0 once RUNNING began; a controller whose
# timing names its epoch but not yet run_k0 is still connecting or enabling (safety
# connect_timeout_s 5 s and enable_timeout_s 1 s in the paper's config), so it gets longer
PENDING_MAX_S = 5.0
PENDING_MAX_STARTING_S = 15.0


@dataclass(frozen=True)
class RunClock:
    """The origin of a recording's log_time: ``epoch_ns`` the wall clock at network cycle 0;
    ``run_k0`` and ``dt`` put a state sample at its network time (without them, at its own t);
    ``source``: "controller" (from its timing messages) or "estimate" (from arrivals)."""
    epoch_ns: int
    run_k0: int | None = None
    dt: float | None = None
    source: str = "controller"

    @property
    def exact(self) -> bool:
        return self.run_k0 is not None and bool(self.dt)


@dataclass
class SequenceCount:
    """Samples received on one batched topic and the samples lost, counted from the gaps between
    consecutive batches (none before the first batch received)."""
    samples: int = 0
    lost: int = 0
    first_seq: int | None = None
    last_seq: int | None = None
    restarts: int = 0             # a batch numbered at or before the last one: the publisher restarted

    def take(self, seq0: int, n: int) -> None:
        if self.last_seq is None:
            self.first_seq = seq0
        elif seq0 > self.last_seq + 1:
            self.lost += seq0 - self.last_seq - 1
        elif seq0 <= self.last_seq:
            self.restarts += 1
        self.samples += n
        self.last_seq = seq0 + n - 1

    def summary(self) -> dict:
        return {"samples": self.samples, "lost": self.lost, "first_seq": self.first_seq,
                "last_seq": self.last_seq, "restarts": self.restarts}


_TOPIC_KIND = {KIND_STATE: "state", KIND_TRUTH: "truth"}


def part_path(out: Path, index: int) -> Path:
    """FILE.mcap, then FILE-001.mcap, FILE-002.mcap, ..."""
    return out if index == 0 else out.with_name(f"{out.stem}-{index:03d}{out.suffix}")


class RotatingRecording:
    """RunWriter files in sequence: a new one once the current one holds more than ``max_bytes``
    on disk (it can exceed them by one compressed chunk, at most an eighth of them) or spans more
    than ``max_seconds`` since its first message, or when a stream's fields change (``name``). A
    batch is never split across files, so the files' sequence numbers follow on without a gap.
    ``fields``: the streams' field names where known ({KIND_STATE: ..., KIND_TRUTH: ...})."""

    def __init__(self, out: Path, robot: str, meta: dict, max_bytes: float | None = None,
                 max_seconds: float | None = None, clock: RunClock | None = None,
                 fields: dict[int, tuple[str, ...]] | None = None):
        self.out, self.robot, self.meta = out, robot, meta
        self.max_bytes, self.max_seconds = max_bytes, max_seconds
        self.clock = clock
        self._named = {kind: tuple(names) for kind, names in (fields or {}).items()}
        # a file can outgrow max_bytes by the chunk being filled: keep that a small part of it
        self.chunk_bytes = CHUNK_BYTES if max_bytes is None else int(min(CHUNK_BYTES, max(1 << 16, max_bytes / 8)))
        self.paths: list[Path] = []
        self._open()

    def _open(self) -> None:
        path = part_path(self.out, len(self.paths))
        clock = self.clock
        meta = {**self.meta, "part": len(self.paths), "opened": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "epoch_source": clock.source if clock else "recorder start"}
        if clock is not None and clock.exact:
            meta.update(run_k0=clock.run_k0, dt=clock.dt)
        self.part_fields = {kind: self.fields_of(kind) for kind in (KIND_STATE, KIND_TRUTH)}
        self.writer = RunWriter(path, meta, self.robot, chunk_bytes=self.chunk_bytes,
                                epoch_ns=clock.epoch_ns if clock else None,
                                run_k0=clock.run_k0 if clock and clock.exact else 0,
                                dt=clock.dt if clock and clock.exact else None,
                                state_fields=self.part_fields[KIND_STATE], truth_fields=self.part_fields[KIND_TRUTH])
        self._timing = self.writer.add_json_channel(timing_topic(self.robot), TIMING_SCHEMA)
        self.paths.append(path)
        self._first_message_at: float | None = None

    def fields_of(self, kind: int) -> tuple[str, ...]:
        """The fields a part opens ``kind``'s channel with: its stream's names; before they are
        known, those of the other stream's joint count (rtexo.fields; the paper's without any)."""
        names = self._named.get(kind)
        if names is not None:
            return names
        n = field_names.joint_count(self._named.get(1 - kind, ()))
        if not n:
            return DEFAULT_FIELDS[kind]
        return field_names.truth_fields(n) if kind == KIND_TRUTH else field_names.state_fields(n, 0)

    def name(self, kind: int, names: tuple[str, ...]) -> None:
        """``kind``'s stream has these fields: the part's channels take them (and the other
        stream's, if it implies others) while they hold no sample (RunWriter registers a
        channel with its first one); a channel with samples of other fields begins the next part."""
        if self._named.get(kind) == names:
            return
        self._named[kind] = names
        wanted = {k: self.fields_of(k) for k in self.part_fields}
        changed = {k: f for k, f in wanted.items() if f != self.part_fields[k]}
        if any(self.writer.fields_written(_TOPIC_KIND[k]) for k in changed):
            self.writer.close()
            self._open()
            return
        self.writer.set_fields(state_fields=changed.get(KIND_STATE), truth_fields=changed.get(KIND_TRUTH))
        self.part_fields.update(changed)

    def restart(self, clock: RunClock) -> None:
        """Go on with ``clock``: the current part again if it holds no message yet (a file
        opened before the clock was known), else the next part."""
        self.writer.close()
        if self._first_message_at is None:
            self.paths.pop()
        self.clock = clock
        self._open()

    def _before_message(self) -> None:
        now = time.monotonic()
        if self._first_message_at is None:
            self._first_message_at = now
            return
        if ((self.max_seconds is not None and now - self._first_message_at >= self.max_seconds)
                or (self.max_bytes is not None and self.writer.bytes_written >= self.max_bytes)):
            self.writer.close()
            self._open()
            self._first_message_at = now

    def add_batch(self, kind: int, seq0: int, samples: list) -> None:
        """Samples in the part's fields of ``kind`` (name them first)."""
        self._before_message()
        add = self.writer.add_state if kind == KIND_STATE else self.writer.add_truth
        for i, sample in enumerate(samples):
            add(sample, seq0 + i)

    def add_event(self, event: tuple[int, str, str], t: float) -> None:
        self._before_message()
        self.writer.add_event(event, t)

    def add_timing(self, message: dict, t: float) -> None:
        self._before_message()
        self.writer.add_json(self._timing, message, t)

    def close(self) -> None:
        self.writer.close()


class Recorder:
    """Turns received zenoh samples into recording messages and keeps the counts."""

    def __init__(self, recording: RotatingRecording, robot: str):
        k = keys(robot)
        self.recording = recording
        self._batch_keys = {k["state"]: KIND_STATE, k["truth"]: KIND_TRUTH}
        self._timing_key, self._event_key = k["timing"], k["event"]
        self.counts = {KIND_STATE: SequenceCount(), KIND_TRUTH: SequenceCount()}
        self.decoders = {kind: StreamDecoder(kind) for kind in (KIND_STATE, KIND_TRUTH)}
        # batches that came before their stream's names: (body, arrival ns), until the names come
        self._unnamed: dict[int, list] = {KIND_STATE: [], KIND_TRUTH: []}
        self.unnamed = {KIND_STATE: 0, KIND_TRUTH: 0}     # samples never named, so not recorded
        self.events = self.timing = self.ignored = self.bad = 0
        self.last_t = 0.0             # the latest sample time: the stamp of messages without one
        self.problems: list[str] = []
        self.clock: RunClock | None = None
        self.clocks = 0               # clocks the recording went on with (controller starts)
        # held until the clock is known: (what, body, t, arrival ns, monotonic s); None once writing
        self._pending: list | None = []
        self._epoch_alone: int | None = None     # a timing message's epoch without run_k0 yet
        self._no_clock = False                   # a timing message without any clock came

    def take(self, sample, arrival_ns: int | None = None) -> None:
        key = str(sample.key_expr)
        try:
            message = self._parse(key, sample.payload.to_bytes())
        except (ValueError, KeyError, TypeError) as exc:
            self.bad += 1
            if len(self.problems) < 10:
                self.problems.append(f"{key}: {exc}")
            return
        what, body, t = message
        arrival_ns = time.time_ns() if arrival_ns is None else arrival_ns
        if what == "batch":
            kind, seq0, samples, names = body
            count = self.counts[kind]
            restarts = count.restarts
            count.take(seq0, len(samples))
            if kind == KIND_STATE and count.restarts != restarts and self._pending is None:
                self._pending = []                 # another controller run: wait for its clock
            if names is None:
                self._unnamed[kind].append((body, arrival_ns))
                return
            for held, arrived in self._named_now(kind, names):
                self._batch(held, arrived)
            self._batch(body, arrival_ns)
            return
        if what == "event":
            self.events += 1
        elif what == "timing":
            self.timing += 1
            self._clock_from(body)
        else:
            self.ignored += 1         # e.g. cmd/estop, seen when routed through this session
            return
        self._route(what, body, t, arrival_ns)

    def _batch(self, body: tuple, arrival_ns: int) -> None:
        kind, _, samples, names = body
        t = samples[-1][names.index("t")] if "t" in names else self.last_t
        if kind == KIND_STATE:
            self.last_t = t
        self._route("batch", body, t, arrival_ns)

    def _route(self, what: str, body, t, arrival_ns: int) -> None:
        if self._pending is None:
            self._write(what, body, t)
            return
        self._pending.append((what, body, t, arrival_ns, time.monotonic()))
        self.poll()

    def _named_now(self, kind: int, names: tuple[str, ...]) -> list:
        """The batches that waited for ``kind``'s names, with them (those of another width: a
        publisher that stopped before its names came, counted and left out)."""
        held, self._unnamed[kind] = self._unnamed[kind], []
        out = []
        for (k, seq0, samples, _), arrived in held:
            if len(samples[0]) == len(names):
                out.append(((k, seq0, samples, names), arrived))
            else:
                self._never_named(kind, [samples], f"they have {len(samples[0])} values, the names that came "
                                                   f"after them {len(names)}")
        return out

    def _never_named(self, kind: int, batches: list, why: str) -> None:
        n = sum(len(samples) for samples in batches)
        self.unnamed[kind] += n
        if len(self.problems) < 10:
            key = next(key for key, k in self._batch_keys.items() if k == kind)
            self.problems.append(f"{key}: {n} samples came before their stream's field names ({why}): not recorded")

    def _clock_from(self, timing: dict) -> None:
        """The controller's clock from its timing message (rtexo/service.py), if it has one."""
        epoch, run_k0, dt = timing.get("epoch_ns"), timing.get("run_k0"), timing.get("dt")
        if not (isinstance(epoch, int) and epoch > 0):
            self._no_clock = True
            return
        if isinstance(run_k0, int) and isinstance(dt, (int, float)) and dt > 0:
            clock = RunClock(epoch, run_k0, float(dt))
            if clock != self.clock:
                self._go_on(clock)
        else:
            self._epoch_alone = epoch

    def poll(self) -> None:
        """Decide on a clock for held messages that waited long enough, or whose publisher sends
        none; called for every message and while idle."""
        pending = self._pending
        if not pending:
            return
        batches = any(item[0] == "batch" for item in pending)
        limit = PENDING_MAX_S if self._epoch_alone is None else PENDING_MAX_STARTING_S
        if (self._no_clock and batches) or time.monotonic() - pending[0][4] >= limit:
            self._go_on(self._estimate())

    def finish(self) -> None:
        """Write what is still held (at the stop), with the best clock there is."""
        for kind, held in self._unnamed.items():
            if held:
                self._never_named(kind, [body[2] for body, _ in held], "no batch naming them came")
                held.clear()
        if self._pending:
            self._go_on(self._estimate())
        self._pending = None

    def _estimate(self) -> RunClock:
        """The epoch from the held messages: arrival less their t, the least delayed; run-time
        stamps (state, events, timing) before the plant's network-time ones."""
        if self._epoch_alone is not None:
            return RunClock(self._epoch_alone, source="controller (no run_k0)")
        by_run_time = [a - int(round(t * 1e9)) for what, body, t, a, _ in self._pending
                       if isinstance(t, (int, float)) and t == t and not (what == "batch" and body[0] == KIND_TRUTH)]
        by_network_time = [a - int(round(t * 1e9)) for what, body, t, a, _ in self._pending
                           if what == "batch" and body[0] == KIND_TRUTH and t == t]
        estimates = by_run_time or by_network_time
        return RunClock(min(estimates) if estimates else self._pending[0][3], source="estimate")

    def _go_on(self, clock: RunClock) -> None:
        self.clock = clock
        self.clocks += 1
        self._epoch_alone = None
        self.recording.restart(clock)
        pending, self._pending = self._pending, None
        for what, body, t, _, _ in pending or ():
            self._write(what, body, t)

    def _write(self, what: str, body, t) -> None:
        if what == "batch":
            kind, seq0, samples, names = body
            self.recording.name(kind, names)
            self.recording.add_batch(kind, seq0, samples)
        elif what == "event":
            clock = self.clock
            if clock is not None and clock.exact:     # at its own cycle, not when it was sent
                t = (body[0] - clock.run_k0) * clock.dt
            self.recording.add_event(body, t)
        else:
            self.recording.add_timing(body, t)

    def _parse(self, key: str, payload: bytes) -> tuple:
        """-> (what, body, t); raises ValueError, KeyError or TypeError on a malformed message
        (counted as bad, never written: a write error is an error)."""
        if key in self._batch_keys:
            kind, seq0, samples, names = self.decoders[self._batch_keys[key]].decode(payload)
            return ("batch", (kind, seq0, samples, names), None) if samples else ("empty", None, None)
        if key == self._event_key:
            event = json.loads(payload)
            return "event", (int(event["k"]), str(event["kind"]), str(event["text"])), _time(event.get("t"), self.last_t)
        if key == self._timing_key:
            timing = json.loads(payload)
            if not isinstance(timing, dict):
                raise ValueError("not a JSON object")
            return "timing", timing, _time(timing.get("t"), self.last_t)
        return "other", None, None

    def progress(self) -> str:
        state, truth = self.counts[KIND_STATE], self.counts[KIND_TRUTH]
        return (f"{self.recording.paths[-1].name}: state {state.samples} samples ({state.lost} lost), "
                f"truth {truth.samples} ({truth.lost} lost), {self.events} events, {self.timing} timing")

    def stats(self) -> dict:
        clock = self.clock
        return {"state": self.counts[KIND_STATE].summary(), "truth": self.counts[KIND_TRUTH].summary(),
                "fields": {"state": self.decoders[KIND_STATE].fields, "truth": self.decoders[KIND_TRUTH].fields},
                "unnamed": {"state": self.unnamed[KIND_STATE], "truth": self.unnamed[KIND_TRUTH]},
                "events": self.events, "timing": self.timing, "ignored": self.ignored, "bad": self.bad,
                "problems": self.problems, "files": [str(p) for p in self.recording.paths],
                "epoch_ns": clock.epoch_ns if clock else None, "run_k0": clock.run_k0 if clock else None,
                "epoch_source": clock.source if clock else None, "clocks": self.clocks}


def _time(value, default: float) -> float:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else default


def record(out: Path, robot: str, *, connect: list[str] | None = None, zenoh_config: str | None = None,
           max_bytes: float | None = None, max_seconds: float | None = None, quiet: bool = False,
           log=None) -> dict:
    """Record until SIGINT or SIGTERM; -> the stats (counts per topic, files, CPU time).

    The first file is created before the session opens, so a bad --out fails at once; the
    session's connect endpoints retry, so the publishers may start after the recorder."""
    import zenoh
    log = log or (lambda message: print(message, file=sys.stderr, flush=True))
    stop: list[int] = []

    def on_signal(signum, frame) -> None:
        stop.append(signum)

    conf = session_config("tools", zenoh_config, connect=connect)     # a bad config leaves no file
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    started, cpu0 = time.monotonic(), _cpu_seconds()
    try:
        recording = RotatingRecording(out, robot, {"process": "rtexo-telemetry record", "mode": "record",
                                                   "connect": connect}, max_bytes, max_seconds)
    except BaseException:
        _restore(previous)
        raise
    recorder = Recorder(recording, robot)
    session = None
    try:
        session = zenoh.open(conf)
        subscriber = session.declare_subscriber(f"rtexo/{robot}/**", zenoh.handlers.FifoChannel(FIFO_CAPACITY))
        receiver = subscriber.handler
        if not quiet:
            log(f"recording rtexo/{robot}/** to {out} (waiting for the publishers)")
        next_progress = time.monotonic() + PROGRESS_S
        received = 0
        while not stop:
            if not quiet and time.monotonic() >= next_progress:
                log(recorder.progress())
                next_progress = time.monotonic() + PROGRESS_S
            sample = receiver.try_recv()
            if sample is None:
                recorder.poll()
                time.sleep(IDLE_SLEEP_S)
                continue
            recorder.take(sample)
            received += 1
            if received == 1 and not quiet:
                log(f"receiving on {sample.key_expr}")
        # batches still on their way when the stop came (the publishers just exited, a stalled
        # host): keep taking them until the stream has been quiet DRAIN_QUIET_S, DRAIN_MAX_S at
        # most; a second signal ends at once
        signals, quiet_since, drain_end = len(stop), time.monotonic(), time.monotonic() + DRAIN_MAX_S
        while len(stop) == signals and time.monotonic() < drain_end:
            sample = receiver.try_recv()
            if sample is None:
                if time.monotonic() - quiet_since >= DRAIN_QUIET_S:
                    break
                time.sleep(IDLE_SLEEP_S)
                continue
            recorder.take(sample)
            quiet_since = time.monotonic()
        # what zenoh has already handed over is part of the run; the closed, empty FIFO raises
        subscriber.undeclare()
        try:
            while (sample := receiver.try_recv()) is not None:
                recorder.take(sample)
        except zenoh.ZError:
            pass
    finally:
        try:
            try:
                recorder.finish()
            finally:
                recording.close()
        finally:
            if session is not None:
                try:
                    session.close()
                except Exception:
                    pass
            _restore(previous)
    stats = recorder.stats()
    wall, cpu = time.monotonic() - started, _cpu_seconds() - cpu0
    stats.update({"seconds": round(wall, 3), "cpu_seconds": round(cpu, 3),
                  "cpu_percent": round(100 * cpu / wall, 2) if wall > 0 else None,
                  "signal": signal.Signals(stop[0]).name if stop else None})
    return stats


def _restore(handlers: dict) -> None:
    for signum, handler in handlers.items():
        signal.signal(signum, handler)


def _cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def summary_line(stats: dict) -> str:
    state, truth = stats["state"], stats["truth"]
    files = stats["files"]
    return (f"recorded state {state['samples']} samples, {state['lost']} lost; truth {truth['samples']} "
            f"samples, {truth['lost']} lost; {stats['events']} events, {stats['timing']} timing; "
            f"{len(files)} file{'s' if len(files) != 1 else ''} ({', '.join(files)}); "
            f"CPU {stats['cpu_percent']} % over {stats['seconds']} s")
