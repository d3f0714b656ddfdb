"""The live view (SPEC section 7): zenoh telemetry in, Foxglove's WebSocket protocol out, through
the foxglove-sdk package's server (``foxglove.start_server``).

A process of its own, like the recorder: one subscriber on ``rtexo/<robot>/**`` with a FIFO
handler polled from the main thread. The controller never waits for it: its publishers use
congestion control DROP, so a bridge that falls behind (or a browser that does) loses samples,
counted from the sequence numbers, and the loop goes on.

Channels, named as in the recordings so one Foxglove layout (config/foxglove/rtexo.json) serves
both: ``rtexo/<robot>/state`` and ``.../plant/truth`` (one JSON message per sample, the
recording's schemas for the stream's own fields: advertised at the start with the paper's, the
default everywhere, and again with the stream's own once a batch names others, rtexo.telemetry,
0.1 s at most at 1 kHz after the bridge joins; a 4-joint arm's view has its 4-joint schema), ``.../timing`` (the 1 Hz loop statistics), ``.../event`` and, for the Log
panel, ``.../log`` (foxglove.Log). Messages are encoded only while a client subscribes.

Stamps: the wall clock, as in recordings. Once the controller's 1 Hz timing message has come
(it carries ``epoch_ns``, the wall clock at network cycle 0, ``run_k0`` and ``dt``), every message
is stamped at its network time exactly as the recordings stamp it. Before that (the first second)
a batch carries its samples' cycle time t but not the wall clock, so each stream's epoch (the
wall clock at its t = 0) is estimated from the arrival of its batches: arrival minus the newest
sample's t, the smallest value seen (the least delayed batch), started over when the publisher
restarts; events and timing are stamped on arrival then.
"""
from __future__ import annotations

import ipaddress
import json
import signal
import sys
import time

import msgspec

from rtexo.fields import int_fields
from rtexo.recording import (EVENT_SCHEMA, LOG_SCHEMA, TIMING_SCHEMA, log_message, log_topic, state_schema,
                             truth_schema)
from rtexo.telemetry import DEFAULT_FIELDS, KIND_STATE, KIND_TRUTH, StreamDecoder, keys, session_config

from .recorder import FIFO_CAPACITY, IDLE_SLEEP_S, SequenceCount

DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765
# per client: 10 s of state and truth at 1 kHz; beyond it the server drops the oldest messages
BACKLOG = 20_000
_ENCODE = msgspec.json.Encoder().encode      # non-finite floats become null, as in recordings


class BridgeError(ValueError):
    """A bridge that cannot start as asked (the message says why): a usage error."""


def check_host(host: str, allow_remote: bool) -> None:
    """The live view has no authentication: it listens on a loopback address unless the user
    says otherwise with ``allow_remote`` (as the zenoh configs refuse listening everywhere)."""
    if allow_remote:
        return
    name = host.strip("[]")
    try:
        loopback = name == "localhost" or ipaddress.ip_address(name).is_loopback
    except ValueError:
        loopback = False
    if not loopback:
        what = "every interface" if name in ("", "0.0.0.0", "::", "*") else name
        raise BridgeError(f"--host {host}: serving the live view on {what} lets anyone on that network "
                          "watch (the WebSocket has no authentication); pass --allow-remote to mean it, "
                          "or use 127.0.0.1 and an SSH tunnel (config/foxglove/README.md)")


class StreamClock:
    """Wall-clock stamps (ns since the Unix epoch) for one batched stream, from its cycle time t.
    Stamps never go backwards."""

    def __init__(self):
        self.epoch: int | None = None
        self.fixed = False                # the epoch came from the controller, not from arrivals
        self._last_seq: int | None = None
        self._last_stamp = 0

    def fix(self, epoch_ns: int) -> None:
        """The stream's epoch as the controller states it: estimates no longer change it."""
        self.epoch, self.fixed = int(epoch_ns), True

    def batch(self, seq0: int, n: int, t_newest: float, arrival_ns: int) -> None:
        if self._last_seq is not None and seq0 <= self._last_seq:      # the publisher restarted
            self.epoch, self._last_stamp, self.fixed = None, 0, False
        self._last_seq = seq0 + n - 1
        if self.fixed:
            return
        try:
            estimate = arrival_ns - int(round(t_newest * 1e9))
        except (ValueError, OverflowError):
            return
        if self.epoch is None or estimate < self.epoch:
            self.epoch = estimate

    def stamp(self, t: float, fallback_ns: int) -> int:
        try:
            stamp = (fallback_ns if self.epoch is None else self.epoch) + int(round(t * 1e9))
        except (ValueError, OverflowError):            # a non-finite t: with the previous one
            stamp = self._last_stamp or fallback_ns
        self._last_stamp = stamp = max(stamp, self._last_stamp)
        return stamp


class _Stream:
    """One batched topic: its decoder, Foxglove channel of the stream's fields, clock and
    sequence count."""

    def __init__(self, topic: str, kind: int, context):
        self.topic, self.kind, self.context = topic, kind, context
        self.decoder = StreamDecoder(kind)
        self.channel = None
        self.fields: tuple[str, ...] | None = None
        self.clock = StreamClock()
        self.count = SequenceCount()
        self.sent = 0
        self.unnamed = 0              # samples that came before their stream's names: not sent
        # advertised from the start (a viewer can subscribe before the controller runs) with the
        # paper's fields, as a publisher sends them unless given its run's
        self.name(DEFAULT_FIELDS[kind])

    def name(self, fields: tuple[str, ...]) -> None:
        """Advertise the channel with the schema of ``fields`` (again, if they changed)."""
        if fields == self.fields:
            return
        import foxglove
        if self.channel is not None:
            self.channel.close()
        schema = state_schema(fields) if self.kind == KIND_STATE else truth_schema(fields)
        self.channel = foxglove.Channel(self.topic, schema=schema, context=self.context)
        self.fields, self.names = fields, (*fields, "seq")
        integers = int_fields(fields)
        self.int_indices = tuple(i for i, name in enumerate(fields) if name in integers)
        self.t_index = fields.index("t") if "t" in fields else None


class Bridge:
    """Turns received zenoh samples into Foxglove messages on channels of ``context``."""

    def __init__(self, robot: str, context):
        import foxglove
        k = keys(robot)
        self._streams = {k["state"]: (KIND_STATE, _Stream(k["state"], KIND_STATE, context)),
                         k["truth"]: (KIND_TRUTH, _Stream(k["truth"], KIND_TRUTH, context))}
        self._event_key, self._timing_key = k["event"], k["timing"]
        self._event = foxglove.Channel(k["event"], schema=json.loads(EVENT_SCHEMA), context=context)
        self._log = foxglove.Channel(log_topic(robot), schema=LOG_SCHEMA, context=context)
        self._timing = foxglove.Channel(k["timing"], schema=TIMING_SCHEMA, context=context)
        self.events = self.timing = self.bad = 0
        self.problems: list[str] = []
        self.clock: tuple[int, int, float] | None = None     # the controller's epoch_ns, run_k0, dt

    def take(self, key: str, payload: bytes, arrival_ns: int) -> None:
        try:
            if key in self._streams:
                self._batch(key, payload, arrival_ns)
            elif key == self._event_key:
                self._take_event(json.loads(payload), arrival_ns)
            elif key == self._timing_key:
                self._take_timing(json.loads(payload), arrival_ns)
        except (ValueError, KeyError, TypeError, OverflowError) as exc:   # malformed: counted, not fatal
            self.bad += 1
            if len(self.problems) < 10:
                self.problems.append(f"{key}: {exc}")

    def _batch(self, key: str, payload: bytes, arrival_ns: int) -> None:
        kind, stream = self._streams[key]
        _, seq0, samples, fields = stream.decoder.decode(payload)
        if not samples:
            return
        stream.count.take(seq0, len(samples))
        if fields is None:            # a live view shows what comes after the names, holds nothing
            stream.unnamed += len(samples)
            return
        stream.name(fields)
        if stream.t_index is None:
            raise ValueError(f"fields {','.join(fields)} have no t")
        t = stream.t_index
        stream.clock.batch(seq0, len(samples), samples[-1][t], arrival_ns)
        channel = stream.channel
        if not channel.has_sinks():
            return
        names, ints, clock = stream.names, stream.int_indices, stream.clock
        for i, sample in enumerate(samples):
            values = list(sample)
            for j in ints:
                if values[j] == values[j]:          # a nan stays a float, and becomes null
                    values[j] = int(values[j])
            values.append(seq0 + i)
            channel.log(_ENCODE(dict(zip(names, values))), log_time=clock.stamp(sample[t], arrival_ns))
        stream.sent += len(samples)

    def _take_event(self, event: dict, arrival_ns: int) -> None:
        item = (int(event["k"]), str(event["kind"]), str(event["text"]))
        stamp = arrival_ns if self.clock is None else self.clock[0] + int(round(item[0] * self.clock[2] * 1e9))
        self._event.log(_ENCODE({"k": item[0], "kind": item[1], "text": item[2], "seq": self.events}),
                        log_time=stamp)
        self._log.log(_ENCODE(log_message(item, stamp)), log_time=stamp)
        self.events += 1

    def _take_timing(self, timing: dict, arrival_ns: int) -> None:
        if not isinstance(timing, dict):
            raise ValueError("not a JSON object")
        epoch, run_k0, dt = timing.get("epoch_ns"), timing.get("run_k0"), timing.get("dt")
        stamp = arrival_ns
        if isinstance(epoch, int) and isinstance(run_k0, int) and isinstance(dt, (int, float)) and dt > 0:
            self.clock = (epoch, run_k0, float(dt))
            state_epoch = epoch + int(round(run_k0 * dt * 1e9))      # the state samples count from RUNNING
            for kind, stream in self._streams.values():
                stream.clock.fix(state_epoch if kind == KIND_STATE else epoch)
            t = timing.get("t")
            if isinstance(t, (int, float)) and t == t:
                stamp = state_epoch + int(round(t * 1e9))
        self._timing.log(_ENCODE({**timing, "seq": self.timing}), log_time=stamp)
        self.timing += 1

    def stats(self) -> dict:
        out = {}
        for key, (kind, stream) in self._streams.items():
            out["state" if kind == KIND_STATE else "truth"] = {**stream.count.summary(), "sent": stream.sent,
                                                               "unnamed": stream.unnamed,
                                                               "fields": len(stream.fields or ())}
        out.update(events=self.events, timing=self.timing, bad=self.bad, problems=self.problems)
        return out


def serve(host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, robot: str = "paper2dof", *,
          connect: list[str] | None = None, zenoh_config: str | None = None, allow_remote: bool = False,
          log=None) -> dict:
    """Serve the live view until SIGINT or SIGTERM; -> the counts (per stream: samples, lost,
    sent to clients; events, timing, bad messages). The session's connect endpoints retry, so
    the bridge may start before the controller."""
    import foxglove
    import zenoh
    log = log or (lambda message: print(message, file=sys.stderr, flush=True))
    check_host(host, allow_remote)
    conf = session_config("tools", zenoh_config, connect=connect)
    stop: list[int] = []
    previous = {s: signal.signal(s, lambda signum, frame: stop.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    context = foxglove.Context()
    bridge = Bridge(robot, context)
    server = session = None
    try:
        try:
            server = foxglove.start_server(name=f"rtexo {robot}", host=host, port=port, context=context,
                                           message_backlog_size=BACKLOG)
        except Exception as exc:      # the SDK raises its own error types for a taken port, a bad host
            raise BridgeError(f"--host {host} --port {port}: cannot serve the live view ({exc})") from None
        session = zenoh.open(conf)
        subscriber = session.declare_subscriber(f"rtexo/{robot}/**", zenoh.handlers.FifoChannel(FIFO_CAPACITY))
        receiver = subscriber.handler
        log(f"serving the live view of rtexo/{robot}/** on ws://{host}:{server.port} "
            "(Foxglove: Open connection, Foxglove WebSocket)")
        while not stop:
            sample = receiver.try_recv()
            if sample is None:
                time.sleep(IDLE_SLEEP_S)
                continue
            bridge.take(str(sample.key_expr), bytes(sample.payload.to_bytes()), time.time_ns())
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        if session is not None:
            try:
                session.close()
            except Exception:
                pass
        if server is not None:
            server.stop()
    stats = bridge.stats()
    stats["signal"] = signal.Signals(stop[0]).name if stop else None
    return stats


def summary_line(stats: dict) -> str:
    state, truth = stats["state"], stats["truth"]
    return (f"state {state['samples']} samples ({state['lost']} lost, {state['sent']} sent), truth "
            f"{truth['samples']} ({truth['lost']} lost, {truth['sent']} sent), {stats['events']} events, "
            f"{stats['timing']} timing, {stats['bad']} bad")
