"""The services over real processes and real CAN frames (udp_loopback): the rehearsal, the
determinism of lockstep, the reactions to killed and stopped processes, and bad frames."""
from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rtexo.config import load_config
from rtexo.supervisor import State
from rtexo.recording import read_run
from ports import free_port

pytestmark = pytest.mark.realtime     # conftest: run once more after a failure during a host stall

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable


def _channel() -> str:
    return f"udp_loopback:239.74.163.2:{free_port()}"


def _spawn(*args) -> subprocess.Popen:
    return subprocess.Popen([PY, *args], cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _zenoh() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def _plant(channel: str, *extra) -> subprocess.Popen:
    p = _spawn("-m", "sim_plant", "run", "--bus", channel, "--zenoh-listen", _zenoh(), *extra)
    deadline = time.monotonic() + 30
    for line in iter(p.stderr.readline, ""):
        if "ready on" in line:
            return p
        if time.monotonic() > deadline:
            break
    p.kill()
    raise AssertionError("sim-plant did not get ready")


def _controller(channel: str, *extra) -> subprocess.Popen:
    return _spawn("-m", "rtexo", "run", "--bus", channel, "--zenoh-listen", _zenoh(), *extra)


def _running(ctrl: subprocess.Popen, timeout: float = 30) -> None:
    """Read the controller's log until it is RUNNING (start-up takes longer on a busy host)."""
    deadline = time.monotonic() + timeout
    seen = []
    for line in iter(ctrl.stderr.readline, ""):
        seen.append(line)
        if "-> RUNNING" in line:
            return
        if time.monotonic() > deadline:
            break
    raise AssertionError("the controller never got to RUNNING:\n" + "".join(seen[-30:]))


def _stop(p: subprocess.Popen, sig=signal.SIGTERM, timeout=10) -> int:
    if p.poll() is None:
        p.send_signal(sig)
    try:
        return p.wait(timeout=timeout)
    finally:
        if p.poll() is None:
            p.kill()


def _rehearse(out: Path, *args) -> subprocess.CompletedProcess:
    return subprocess.run([PY, "-m", "rtexo", "rehearse", "--out", str(out), "--quiet", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)


def _export(mcap: Path, csv: Path) -> bytes:
    # the export command in this process (as its own process: test_simulate's paper run)
    from rtexo_tools.telemetry import main as telemetry
    assert telemetry(["export", str(mcap), "--csv", str(csv)]) == 0
    return csv.read_bytes()


@pytest.mark.off_schedule
def test_lockstep_rehearsal_is_bit_identical_to_simulate(tmp_path):
    """SPEC 3: a lockstep rehearsal over CAN between two processes and the in-process simulation
    of the same config give the same samples, bit for bit."""
    res = _rehearse(tmp_path / "rehearse", "--mode", "lockstep", "--duration", "3", "--no-figures")
    assert res.returncode == 0, res.stderr
    sim = subprocess.run([PY, "-m", "rtexo", "simulate", "--duration", "3", "--out", str(tmp_path / "sim"),
                          "--quiet", "--no-figures"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert sim.returncode == 0, sim.stderr
    a = _export(tmp_path / "rehearse" / "run.mcap", tmp_path / "a.csv")
    b = _export(tmp_path / "sim" / "run.mcap", tmp_path / "b.csv")
    assert a.count(b"\n") == 3000 + 200 + 1 + 1          # RUNNING, the 0.2 s hold, STOPPED, header
    assert a == b
    # the paper's figures regenerate from the rehearsal's recording alone
    from rtexo_tools.telemetry import main as telemetry
    assert telemetry(["plot", str(tmp_path / "rehearse" / "run.mcap"), "--out", str(tmp_path / "plots")]) == 0
    for n in ("fig1_muscle_torque", "fig2_errors", "fig3_torques", "fig4_impedance"):
        png = (tmp_path / "plots" / f"{n}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


REALTIME_S = 6.0


def _plant_stall_cycles(out: Path) -> int:
    """The plant's own record of its stalls (its exit line: the longest, and how many over 10 ms),
    as an upper bound of the cycles they can have cost: longest x count."""
    text = (out / "raw" / "plant.log").read_text()
    m = re.search(r"longest stall ([0-9.]+) ms \((\d+) over 10 ms\)", text)
    assert m, f"expected the plant's stall record in its exit line, got {text[-300:]!r}"
    return int(np.ceil(float(m.group(1)))) * max(1, int(m.group(2)))


def _realtime_problems(out: Path) -> list[str]:
    """What is wrong with a realtime rehearsal in ``out`` (empty: all good). Every tolerance for
    the host is what this run recorded of its own stalls: the cycles the controller skipped, the
    plant's stall record."""
    report = json.loads((out / "report.json").read_text())
    loop = report["loop"]
    cfg = load_config()
    problems = []
    cycles, skipped = loop["cycles"], loop["skipped"]
    # 1 kHz: the periods between SYNCs add up to the cycles run and those skipped after a stall
    expected_mean = 1000.0 * (cycles - 1 + skipped) / max(1, cycles - 1)
    if abs(loop["period_us"]["mean"] - expected_mean) >= 0.005 * expected_mean:
        problems.append(f"mean period {loop['period_us']['mean']:.2f} us, expected {expected_mean:.2f} us "
                        f"(1000 us x (cycles run + {skipped} skipped) / cycles run) within 0.5 %")
    planned = int(round((REALTIME_S + cfg.safety.stop_hold_s) / cfg.cycle.dt))
    if cycles + skipped < planned:
        problems.append(f"{cycles} cycles run + {skipped} skipped < the {planned} of {REALTIME_S:g} s and the stop hold")
    r = read_run(out / "run.mcap")
    running = r.column("state") == int(State.RUNNING)
    stale = int((r.column("stale")[running] != 0).sum())
    # a stale cycle's answer came late (after the collect window: the controller counted those,
    # stale_late_cycles, the run's own answer latency) or was lost. Lost: 0.5 % of the cycles,
    # plus every cycle the run's own stalls can explain (the plant late past the next SYNC, the
    # controller back from a skip)
    late = loop["stale_late_cycles"]         # counted from RUNNING on (the stop hold too): at most 1 more
    lost = max(0, stale - late)
    allowed = int(0.005 * running.sum()) + _plant_stall_cycles(out) + skipped
    if lost > allowed:
        problems.append(f"{lost} RUNNING cycles lost their feedback ({stale} stale, {late} of them answered late), "
                        f"expected at most {allowed} (0.5 % of {int(running.sum())} + the plant's stalls + "
                        f"{skipped} skipped)")
    # late answers are a timing figure (make bench); the sanity line: fresh feedback in 95 % of cycles
    if late > 0.05 * running.sum():
        problems.append(f"{late} of {int(running.sum())} RUNNING cycles answered after the collect window, "
                        f"expected at most 5 %")
    T = cfg.torque_limits
    for i in (1, 2):
        u = float(np.abs(r.column(f"u{i}")).max())
        if u >= T[i - 1]:
            problems.append(f"|u{i}| reached {u:.2f} Nm >= T{i} = {T[i - 1]} Nm")
    if np.max(np.abs(r.column("qe2"))) > 0.85:
        problems.append(f"|q_e2| {np.max(np.abs(r.column('qe2'))):.3f} rad > 0.85 rad")
    for key in ("p99", "max"):
        if loop["period_us"][key] is None or loop["latency_us"][key] is None:
            problems.append(f"no {key} in the loop statistics")
    md = (out / "report.md").read_text().lower()
    if "overruns" not in md or "skipped" not in md:
        problems.append("report.md lacks the loop statistics")
    return problems


def test_realtime_rehearsal_runs_at_1khz_with_fresh_feedback(tmp_path):
    """One realtime rehearsal; its outcome (a correct stop, the bounds) is exact, its timing is
    judged against its own stall record. A stale FAULT after a stall past the 100 ms limit is a
    correct reaction, not a defect: the suite's rerun takes it (the loop's stall log)."""
    res = _rehearse(tmp_path, "--mode", "realtime", "--duration", f"{REALTIME_S:g}")
    assert res.returncode == 0, f"expected exit 0, got {res.returncode}: {res.stderr[-600:]}"
    problems = _realtime_problems(tmp_path)
    assert not problems, problems


# A killed plant (the controller faults on stale feedback and exits 1) and a killed controller
# (the drives time out the command stream and quick stop on their own) are cases of the fault
# matrix: tests/test_faults.py, test_killed_plant_faults_the_controller_on_stale_feedback and
# test_killed_controller_makes_the_drives_quick_stop_on_their_own.


def test_sigterm_stops_the_controller_gracefully(tmp_path):
    ch = _channel()
    plant = _plant(ch)
    ctrl = _controller(ch, "--record", str(tmp_path / "c.mcap"))
    try:
        _running(ctrl)
        time.sleep(0.5)
        code = _stop(ctrl)
        plant_code = _stop(plant)
    finally:
        _stop(ctrl, signal.SIGKILL)
        _stop(plant, signal.SIGKILL)
    assert code == 0 and plant_code == 0
    r = read_run(tmp_path / "c.mcap")
    assert r.column("state")[-1] == int(State.STOPPED)
    hold = r.column("k")[r.column("state") == int(State.STOPPING)]     # the hold before the brakes,
    assert len(hold) and hold[-1] - hold[0] + 1 >= 195                     # in cycles (0.2 s)


@pytest.mark.parametrize("faults", ["corrupt=0.05,dup=0.05,reorder=0.02,seed=3", "babble=300,seed=5"])
def test_bad_frames_are_counted_and_never_crash_the_loop(tmp_path, faults):
    """Malformed, duplicated, reordered and random frames on the controller's IDs: counted and
    ignored (or, where they reach the fault monitor, a defined fault), never a crash, and the
    torque stays within +-T_i throughout."""
    res = _rehearse(tmp_path, "--mode", "realtime", "--duration", "2", "--faults", faults, "--no-figures")
    assert res.returncode in (0, 1, 3), res.stderr
    assert "Traceback" not in res.stderr
    loop = json.loads((tmp_path / "raw" / "loop.json").read_text())
    r = read_run(tmp_path / "run.mcap")
    T = load_config().torque_limits
    assert np.all(np.abs(r.column("tau1")) <= T[0]) and np.all(np.abs(r.column("tau2")) <= T[1])
    if res.returncode == 1:
        assert loop["fault"], "a failed run names its fault"
    if faults.startswith("corrupt"):
        assert loop["frames_bad"] > 0


@pytest.mark.off_schedule
def test_bad_bus_and_faults_are_usage_errors(tmp_path):
    for args in (["-m", "rtexo", "run", "--bus", "nonsense"], ["-m", "rtexo", "run", "--bus", "udp_multicast:239.1.1.1"],
                 ["-m", "sim_plant", "run", "--faults", "drop=2"], ["-m", "sim_plant", "run", "--bus", "udp_loopback:1.2.3.4"]):
        res = subprocess.run([PY, *args], cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert res.returncode == 2, (args, res.stderr)
        assert "Traceback" not in res.stderr and res.stderr.strip()

