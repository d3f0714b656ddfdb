"""``rtexo rehearse``: the hardware-in-the-loop rehearsal in one command.

Starts the plant (``sim-plant run``) and the controller (``rtexo run``) as separate processes on
a private udp_loopback channel (a random port, so rehearsals never hear each other), shows
progress, stops them, and writes the same outputs as ``rtexo simulate``: DIR/run.mcap (the
controller's samples and events with the plant's truth), DIR/report.json, DIR/report.md with
the loop statistics, and the figures. The raw per-process recordings stay in DIR/raw/.
"""
from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from rtexo.config import Config
from rtexo.fields import TRUTH_FIELDS


class RehearsalError(RuntimeError):
    pass


def _reader(stream, lines: list, echo, prefix: str):
    for line in iter(stream.readline, ""):
        lines.append(line)
        if echo is not None:
            echo(prefix, line.rstrip("\n"))
    stream.close()


def rehearse(cfg: Config, *, mode: str, controller: str, duration: float, out: Path, human: str,
             faults: str | None = None, quiet: bool = False, progress=None) -> dict:
    """Run the rehearsal; -> {"controller_exit", "plant_exit", "result" (RunResult), "loop" (stats)}."""
    out.mkdir(parents=True, exist_ok=True)
    raw = out / "raw"
    raw.mkdir(exist_ok=True)
    port = random.randint(20000, 59999)
    channel = f"udp_loopback:{cfg.bus.channel}:{port}"
    # private zenoh endpoints too: a rehearsal never meets another one's peers
    z_ctrl, z_plant = (f"tcp/127.0.0.1:{random.randint(20000, 59999)}" for _ in range(2))
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    py = sys.executable
    plant_cmd = [py, "-m", "sim_plant", "run", "--config", cfg.source, "--bus", channel, "--mode", mode,
                 "--human", human, "--truth", str(raw / "truth.mcap"), "--zenoh-listen", z_plant]
    if faults:
        plant_cmd += ["--faults", faults]
    ctrl_cmd = [py, "-m", "rtexo", "run", "--config", cfg.source, "--bus", channel, "--mode", mode,
                "--controller", controller, "--duration", repr(duration), "--record", str(raw / "controller.mcap"),
                "--stats", str(raw / "loop.json"), "--zenoh-listen", z_ctrl]

    def echo(prefix, line):
        if progress is not None:
            progress(prefix, line)

    plant_lines: list[str] = []
    ctrl_lines: list[str] = []
    plant = subprocess.Popen(plant_cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             text=True, env=env)
    pt = threading.Thread(target=_reader, args=(plant.stderr, plant_lines, echo, "plant"), daemon=True)
    pt.start()
    try:
        deadline = time.monotonic() + 30.0
        while not any("ready on" in line for line in plant_lines):
            if plant.poll() is not None:
                raise RehearsalError("sim-plant exited before it was ready:\n" + "".join(plant_lines[-20:]))
            if time.monotonic() > deadline:
                raise RehearsalError("sim-plant did not get ready within 30 s")
            time.sleep(0.01)
        ctrl = subprocess.Popen(ctrl_cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True, env=env)
        ct = threading.Thread(target=_reader, args=(ctrl.stderr, ctrl_lines, echo, "controller"), daemon=True)
        ct.start()
        limit = duration * (40.0 if mode == "lockstep" else 1.5) + 60.0
        try:
            ctrl_exit = ctrl.wait(timeout=limit)
        except subprocess.TimeoutExpired:
            ctrl.terminate()
            ctrl_exit = ctrl.wait(timeout=10)
            raise RehearsalError(f"the controller did not finish within {limit:.0f} s")
        finally:
            ct.join(timeout=5)
    finally:
        if plant.poll() is None:
            plant.terminate()
            try:
                plant.wait(timeout=10)
            except subprocess.TimeoutExpired:
                plant.kill()
                plant.wait()
        pt.join(timeout=5)
    plant_exit = plant.returncode
    (raw / "controller.log").write_text("".join(ctrl_lines))
    (raw / "plant.log").write_text("".join(plant_lines))
    if not (raw / "controller.mcap").exists():
        raise RehearsalError("the controller wrote no recording:\n" + "".join(ctrl_lines[-20:]))
    result, meta, loop = merge(cfg, raw, out / "run.mcap", controller=controller, mode=mode, human=human)
    return {"controller_exit": ctrl_exit, "plant_exit": plant_exit, "result": result, "loop": loop,
            "meta": meta}


def merge(cfg: Config, raw: Path, target: Path, *, controller: str, mode: str, human: str):
    """The controller's recording and the plant's truth -> one recording, truth aligned by cycle."""
    from rtexo.recording import read_meta, read_run, write_run
    state = read_run(raw / "controller.mcap", allow_truncated=True)
    loop = json.loads((raw / "loop.json").read_text()) if (raw / "loop.json").exists() else {}
    run_k0 = loop.get("run_k0")
    truth = np.full((state.state.shape[0], len(TRUTH_FIELDS)), np.nan)
    if (raw / "truth.mcap").exists() and run_k0 is not None:
        plant = read_run(raw / "truth.mcap", allow_truncated=True)
        by_k = {int(k): i for i, k in enumerate(plant.truth[:, TRUTH_FIELDS.index("k")])}
        ks = state.column("k").astype(int) + run_k0
        for row, k in enumerate(ks):
            i = by_k.get(int(k))
            if i is not None:
                truth[row] = plant.truth[i]
        state.wearer = read_meta(raw / "truth.mcap").get("wearer", {})
    state.truth = truth
    state.controller = controller
    state.counters = {k: loop.get(k) for k in ("final_state", "fault", "frames_in", "frames_bad",
                                               "frames_unknown", "stale_inputs", "run_k0")}
    meta = {"controller": controller, "config": str(Path(cfg.source).resolve()), "human": human,
            "mode": f"rehearse/{mode}", "wearer": state.wearer, "dt": cfg.cycle.dt,
            "loop": {k: v for k, v in loop.items() if k != "windows"}}
    write_run(target, state, meta, robot=cfg.robot.name)
    return state, meta, loop
