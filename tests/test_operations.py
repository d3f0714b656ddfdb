"""Operations over real processes (udp_loopback, zenoh on 127.0.0.1): recordings on the wall
clock. The recorder process takes the controller's clock from its timing messages (or estimates
one, and starts a new part for a new controller run), read with the mcap package's own reader.
(`rtexo run --record` with the units' strftime pattern, a file per start on the network epoch:
test_systemd_units.py; the rehearsal's run.mcap on the wall clock: test_foxglove.py.)

The helpers here (Service, plant, controller) also serve test_logs.py and test_sdnotify.py."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from ports import free_port

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
ROBOT = "paper2dof"


def channel() -> str:
    return f"udp_loopback:239.74.163.2:{free_port()}"


def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


class Service:
    """A process whose stderr lines are collected by a thread (so its pipe never fills);
    ``wait_line`` waits for a line, generously: start-up takes seconds on a busy host."""

    def __init__(self, *args: str, env: dict | None = None):
        self.proc = subprocess.Popen([PY, *args], cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, text=True,
                                     env=dict(os.environ if env is None else env, PYTHONUNBUFFERED="1"))
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in iter(self.proc.stderr.readline, ""):
            self.lines.append(line.rstrip("\n"))

    def wait_line(self, text: str, timeout: float = 30.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = next((line for line in list(self.lines) if text in line), None)
            if found is not None:
                return found
            if self.proc.poll() is not None:
                self._reader.join(timeout=2)
                found = next((line for line in self.lines if text in line), None)
                if found is not None:
                    return found
                break
            time.sleep(0.01)
        raise AssertionError(f"no line with {text!r}:\n" + "\n".join(self.lines[-30:]))

    def wait(self, timeout: float = 60.0) -> int:
        code = self.proc.wait(timeout=timeout)
        self._reader.join(timeout=5)
        return code

    def stop(self, sig=signal.SIGTERM, timeout: float = 20.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.wait(10)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.kill()
            self.proc.wait(timeout=10)


def plant(bus: str, *extra: str) -> Service:
    p = Service("-m", "sim_plant", "run", "--bus", bus, *extra)
    try:
        p.wait_line("ready on")
    except AssertionError:
        p.kill()
        raise
    return p


def controller(bus: str, *extra: str, env: dict | None = None) -> Service:
    return Service("-m", "rtexo", "run", "--bus", bus, *extra, env=env)


def tolerant_config(folder: Path, limit_s: float = 0.5) -> str:
    """config/paper.yaml with the safety limits on stale feedback and lost heartbeats, and the
    drives' command timeout, at ``limit_s``: these tests are about operations, and the host stalls
    for tens of ms when other tests run beside them (the paper's 0.1 s limits then fault the run,
    correctly). The file's path, for --config."""
    import yaml
    from rtexo.config import read_yaml
    raw = read_yaml(ROOT / "config" / "paper.yaml")
    raw["safety"].update(stale_limit_s=limit_s, emg_stale_limit_s=limit_s,
                         heartbeat_timeout_s=min(10.0, max(0.25, 2.5 * limit_s)))
    raw["plant"]["drives"]["command_timeout_s"] = limit_s
    path = folder / f"tolerant-{limit_s:g}.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False), encoding="utf-8")
    return str(path)


def log_times(path: Path) -> dict[str, list[int]]:
    """log_time of every message, per topic, as the mcap package reads them."""
    out: dict[str, list[int]] = {}
    with open(path, "rb") as f:
        for _, channel_, message in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel_.topic, []).append(message.log_time)
    return out


@pytest.mark.realtime
def test_the_recorder_takes_the_controllers_clock(tmp_path):
    """rtexo-telemetry record, started before the controller (as a rehearsal starts it): its
    file has the controller's epoch and run_k0, so a state sample and the truth of its cycle
    share one log_time, as in the controller's own recording."""
    bus, zc, zp, config = channel(), endpoint(), endpoint(), tolerant_config(tmp_path)
    out, rec_stats, loop_stats = tmp_path / "live-%H%M%S.mcap", tmp_path / "rec.json", tmp_path / "loop.json"
    recorder = Service("-m", "rtexo_tools.telemetry", "record", "--out", str(out), "--connect", zc, zp,
                       "--stats", str(rec_stats))
    sim = None
    try:
        recorder.wait_line("waiting for the publishers")
        sim = plant(bus, "--config", config, "--zenoh-listen", zp)
        ctrl = controller(bus, "--config", config, "--zenoh-listen", zc, "--duration", "1.0", "--wait-subscriber", "10",
                          "--stats", str(loop_stats))
        assert ctrl.wait() == 0, "\n".join(ctrl.lines)
        time.sleep(0.3)
    finally:
        if sim is not None:
            sim.stop()
        assert recorder.stop(signal.SIGINT) == 0, "\n".join(recorder.lines)
    loop, rec = json.loads(loop_stats.read_text()), json.loads(rec_stats.read_text())
    assert (rec["epoch_ns"], rec["run_k0"], rec["epoch_source"]) == (loop["epoch_ns"], loop["run_k0"], "controller")
    (path,) = [Path(f) for f in rec["files"]]
    assert "%" not in path.name and path.exists()
    from rtexo.recording import read_meta, read_run
    assert read_meta(path)["epoch_ns"] == loop["epoch_ns"]
    run = read_run(path)
    times = log_times(path)
    stamp_of_state = dict(zip((run.column("k").astype(int) + loop["run_k0"]).tolist(),
                              times[f"rtexo/{ROBOT}/state"]))
    stamp_of_truth = dict(zip(run.truth[:, 1].astype(int).tolist(), times[f"rtexo/{ROBOT}/plant/truth"]))
    shared = sorted(set(stamp_of_state) & set(stamp_of_truth))
    assert len(shared) > 1000
    assert all(abs(stamp_of_state[k] - stamp_of_truth[k]) < 1000 for k in shared)
    assert all(abs(stamp_of_state[k] - (loop["epoch_ns"] + k * 1_000_000)) <= 1 for k in shared)
    # the events at their own cycle: RUNNING began at run_k0
    running = next(e for e in run.events if e[2].startswith("ENABLING -> RUNNING"))
    assert running[0] == loop["run_k0"]


# -- the recorder's clock, without processes ------------------------------------------------------

class _Payload:
    def __init__(self, data: bytes):
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class _Sample:
    """What a zenoh subscriber hands the recorder: a key expression and a payload."""

    def __init__(self, key: str, data: bytes):
        self.key_expr, self.payload = key, _Payload(data)


def _state(k: int) -> tuple:
    from rtexo.fields import INT_FIELDS, STATE_FIELDS
    return tuple(float(k) if n in INT_FIELDS else k * 1e-3 if n == "t" else 0.5 for n in STATE_FIELDS)


def _batch(k0: int, n: int = 10) -> _Sample:
    from rtexo.telemetry import KIND_STATE, encode_batch
    return _Sample(f"rtexo/{ROBOT}/state", encode_batch(KIND_STATE, k0, [_state(k) for k in range(k0, k0 + n)]))


def _timing(**fields) -> _Sample:
    return _Sample(f"rtexo/{ROBOT}/timing", json.dumps({"t": 0.0, "overruns": 0, **fields}).encode())


def _event(k: int, text: str, t: float) -> _Sample:
    return _Sample(f"rtexo/{ROBOT}/event", json.dumps({"k": k, "kind": "state", "text": text, "t": t}).encode())


def test_the_recorder_holds_messages_until_the_controller_clock_and_restarts_with_a_new_run(tmp_path):
    from rtexo.recording import read_meta, read_run
    from rtexo_tools.recorder import Recorder, RotatingRecording
    out = tmp_path / "rec.mcap"
    recording = RotatingRecording(out, ROBOT, {"mode": "record"})
    recorder = Recorder(recording, ROBOT)
    epoch = 1_800_000_000_000_000_000
    recorder.take(_event(150, "ENABLING -> RUNNING", 0.0), arrival_ns=epoch + 150_000_000)
    for k0 in range(0, 300, 10):
        recorder.take(_batch(k0), arrival_ns=epoch + 10**9)
    assert recorder.clock is None and recording.writer.bytes_written < 2000      # all held, nothing written
    recorder.take(_timing(epoch_ns=epoch, run_k0=150, dt=0.001, t=0.3))
    assert (recorder.clock.epoch_ns, recorder.clock.run_k0, recorder.clock.source) == (epoch, 150, "controller")
    for k0 in range(300, 500, 10):
        recorder.take(_batch(k0))
    # the controller starts again: its numbering restarts; held until its own clock comes
    for k0 in range(0, 100, 10):
        recorder.take(_batch(k0), arrival_ns=epoch + 60 * 10**9)
    assert recorder.clock.epoch_ns == epoch and recording.paths == [out]
    recorder.take(_timing(epoch_ns=epoch + 59 * 10**9, run_k0=90, dt=0.001, t=0.01))
    recorder.finish()
    recording.close()
    assert recording.paths == [out, tmp_path / "rec-001.mcap"] and recorder.clocks == 2
    first, second = (read_run(p) for p in recording.paths)
    assert first.column("k").tolist() == list(range(500)) and second.column("k").tolist() == list(range(100))
    assert read_meta(out)["epoch_ns"] == epoch and read_meta(out)["epoch_source"] == "controller"
    times = log_times(out)
    # state k at epoch + (k + run_k0) ms, the event at its cycle, not when it was sent
    assert times[f"rtexo/{ROBOT}/state"][:3] == [epoch + 150_000_000 + k * 1_000_000 for k in range(3)]
    assert times[f"rtexo/{ROBOT}/log"] == [epoch + 150_000_000]
    assert log_times(recording.paths[1])[f"rtexo/{ROBOT}/state"][0] == epoch + 59 * 10**9 + 90_000_000


def test_without_a_controller_clock_the_epoch_is_estimated_from_arrivals(tmp_path):
    from rtexo.recording import read_meta
    from rtexo_tools.recorder import Recorder, RotatingRecording
    out = tmp_path / "fake.mcap"
    recording = RotatingRecording(out, ROBOT, {"mode": "record"})
    recorder = Recorder(recording, ROBOT)
    wall = 1_900_000_000_000_000_000
    recorder.take(_timing(t=0.0), arrival_ns=wall + 5_000_000)    # a publisher that names no clock
    assert recorder.clock is None                                 # nothing to estimate from yet
    recorder.take(_batch(0), arrival_ns=wall + 12_000_000)        # t of its newest sample: 9 ms
    # arrival less t, the least delayed message: the batch (3 ms) before the timing (5 ms)
    assert recorder.clock.source == "estimate" and recorder.clock.epoch_ns == wall + 3_000_000
    recorder.take(_batch(10), arrival_ns=wall + 15_000_000)       # written at once, on that clock
    recorder.finish()
    recording.close()
    assert recording.paths == [out]
    assert read_meta(out)["epoch_source"] == "estimate"
    assert log_times(out)[f"rtexo/{ROBOT}/state"][:2] == [wall + 3_000_000, wall + 4_000_000]
