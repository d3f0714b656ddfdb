"""The 4-DOF upper-limb exoskeleton (config/exo4dof.yaml on config/urdf/exo4dof.urdf): its gains
pass `rtexo check`, its bus budget fits classic CAN at 500 Hz and not at 1 kHz, the reaching
reference and its bounds, the model registry's refusals, and the arm in simulation and over CAN
in realtime with four CiA 402 drives and the EMG amplifier: |tau_i| <= T_i and bound (24) per
joint, the EMG path at 500 Hz."""
from __future__ import annotations

import copy
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rtexo import busload, dynamics, report
from rtexo.bounds import derive
from rtexo.config import ConfigError, config_from_dict, load_config, read_yaml
from rtexo.trajectories import reach
from ports import free_port

ROOT = Path(__file__).resolve().parents[1]
EXO_YAML = ROOT / "config" / "exo4dof.yaml"
PY = sys.executable
JOINTS = ("shoulder_flexion", "shoulder_abduction", "shoulder_rotation", "elbow_flexion")


@pytest.fixture(scope="module")
def exo():
    return load_config(EXO_YAML)


@pytest.fixture(scope="module")
def raw():
    return read_yaml(EXO_YAML)


def mutated(raw, change) -> dict:
    doc = copy.deepcopy(raw)
    change(doc)
    return doc


def rtexo(*args):
    return subprocess.run([PY, "-m", "rtexo", *args], cwd=ROOT, capture_output=True, text=True, timeout=300)


def rtexo_here(capsys, *args) -> tuple[int, str, str]:
    """The command line in this process (its startup is a second of imports a subprocess)."""
    from rtexo.cli import main
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


# ----------------------------------------------------------------------------------------------
# the configuration


def test_the_config_is_the_urdf_arm_with_four_drives_and_three_muscles(exo):
    assert exo.joint_names == JOINTS
    model = dynamics.make(exo)
    assert isinstance(model, dynamics.UrdfModel) and model.joint_names == JOINTS
    assert exo.torque_limits == model.effort_limits == (50.0, 50.0, 15.0, 15.0)
    assert exo.position_limits == model.position_limits
    drives = [exo.device(j.drive) for j in exo.joints]
    assert [d.node_id for d in drives] == [1, 2, 3, 4] and all(d.tag == "cia402" for d in drives)
    biceps = next(m for m in exo.emg.muscles if m.name == "biceps")
    assert set(biceps.moment_arms) == {"shoulder_flexion", "elbow_flexion"}       # biarticular


def test_the_config_validates_against_the_json_schema_editors_use(raw):
    import jsonschema
    from rtexo.config import json_schema
    schema = json_schema()
    jsonschema.validate(raw, schema)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(mutated(raw, lambda d: d["robot"]["model"].update(kind="sdf")), schema)


def test_rtexo_check_passes_with_every_condition_per_joint(capsys):
    code, out, err = rtexo_here(capsys, "check", str(EXO_YAML))
    assert code == 0, out + err
    for j in range(1, 5):
        assert f"[ok] (24) joint {j}:" in out and f"B_D{j} = " in out
    assert "FAIL" not in out


def test_the_configured_constants_cover_a_quick_search_of_the_model(exo):
    from rtexo.bounds import model_conditions
    quick = dynamics.bounding_constants(dynamics.make(exo), samples=512, refine_from=1)
    conditions = model_conditions(exo, quick)
    assert len(conditions) == 5 + 4 * 4 and all(c.holds for c in conditions), [c for c in conditions if not c.holds]


@pytest.mark.slow
def test_the_configured_constants_hold_for_the_model(exo):
    """robot.properties cover what bounding_constants finds on the URDF (1 % margin, rounded
    outwards), so (24) and Assumption 3 are derived from this arm, not from the paper's."""
    d = derive(exo, model=True)
    model = [c for c in d.conditions if c.name.startswith("Sect. 4.1")]
    assert len(model) == 5 + 4 * 4 and all(c.holds for c in model), [c for c in model if not c.holds]
    assert d.ok
    b = d.model_bounds
    assert b.mu_m == pytest.approx(0.007373, rel=1e-3) and b.k_c == pytest.approx(0.4755, rel=1e-3)
    # Assumption 3 is this arm's tight one: f_m / k_c - B_ev leaves 0.52 rad/s for the reach
    assert d.B_dv < d.omega_max < 0.53


def test_the_bus_fits_at_500_hz_and_not_at_1_khz(exo, capsys):
    load = busload.load_percent(exo)
    fast = exo.replace(cycle=exo.cycle.__class__(dt=0.001, duration=exo.cycle.duration))
    assert 55.0 < load <= 70.0                           # 57.4 % worst case (docs/models.md)
    assert busload.load_percent(fast) > 100.0            # 114 %: four drives do not fit at 1 kHz
    code, out, _ = rtexo_here(capsys, "bus-load", str(EXO_YAML))
    assert code == 0 and "57.4 %" in out, out


def test_joints_must_name_the_urdf_s_movable_joints(raw):
    bad = mutated(raw, lambda d: d["joints"][3].update(name="wrist"))
    bad["emg"]["muscles"] = [dict(m, moment_arms={"shoulder_flexion": 0.02}) for m in bad["emg"]["muscles"]]
    bad["plant"]["wearer"]["synthetic"]["joint"] = "shoulder_flexion"
    with pytest.raises(ConfigError) as caught:
        dynamics.make(config_from_dict(bad, "bad.yaml"))
    message = str(caught.value)
    assert message.startswith("bad.yaml: joints[3].name: expected a movable joint of ")
    assert "(shoulder_flexion, shoulder_abduction, shoulder_rotation, elbow_flexion), got 'wrist'" in message


@pytest.mark.parametrize("change, where, text", [
    (lambda d: d["joints"][0].update(torque_limit=60.0), "joints[0].torque_limit",
     "at most the <limit effort> of joint 'shoulder_flexion'"),
    (lambda d: d["robot"]["model"].update(path="no_such.urdf"), "robot.model.path", "cannot read the URDF"),
    (lambda d: d["robot"]["model"].update(end_effector="hand"), "robot.model.end_effector", "a link of "),
    (lambda d: d["robot"]["model"].pop("end_effector"), "robot.model.end_effector",
     "the end-effector link of "),
    (lambda d: d["robot"].update(model={"kind": "paper2dof", "theta": [1, 1, 1, 1, 1, 1, 1]}), "robot.model.kind",
     "a model of the 4 joints in joints"),
    (lambda d: d["robot"]["model"].update(viscous=[1.0, 1.0]), "robot.model.viscous", "a list of 4 items"),
    (lambda d: d["plant"].update(theta=[1.0] * 7), "plant.theta", "no theta here unless robot.model is the closed"),
])
def test_model_errors_are_one_line_naming_the_key(raw, change, where, text):
    from sim_plant.config import plant_config
    with pytest.raises(ConfigError) as caught:
        plant_config(config_from_dict(mutated(raw, change), "exo.yaml"))
    message = str(caught.value)
    assert message.startswith(f"exo.yaml: {where}: expected ") and text in message and "\n" not in message


def test_tsic_is_refused_in_one_line(capsys, tmp_path):
    """TS-IC is ref. [15]'s planar 2-DOF law; its module refuses other arms (and this config has
    no tsic section)."""
    code, _, err = rtexo_here(capsys, "simulate", "--config", str(EXO_YAML), "--controller", "tsic",
                              "--duration", "0.1", "--out", str(tmp_path), "--quiet")
    assert code == 2 and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and "tsic" in err, err


# ----------------------------------------------------------------------------------------------
# the reaching reference


def test_reach_is_minimum_jerk_there_and_back_with_exact_bounds(exo):
    tr = reach.Trajectory(exo.trajectory)
    s = exo.trajectory
    t = np.arange(0.0, tr.period, 1e-3)
    q, dq, ddq = (np.array(x) for x in zip(*(tr(float(x)) for x in t)))
    assert np.allclose(q[0], s.start) and np.allclose(tr(s.move_s)[0], s.target)
    assert np.allclose(tr(s.move_s + s.hold_s + s.move_s)[0], s.start)
    assert np.allclose(tr(tr.period + 1.234)[0], tr(1.234)[0])                     # periodic
    # derivatives are the derivatives (central differences), and continuous through the rests
    h = 1e-6
    for x in (0.3, 2.5, 4.9, 5.5, 7.7, 11.2):
        for i in range(4):
            assert (tr(x + h)[0][i] - tr(x - h)[0][i]) / (2 * h) == pytest.approx(tr(x)[1][i], abs=1e-6)
            assert (tr(x + h)[1][i] - tr(x - h)[1][i]) / (2 * h) == pytest.approx(tr(x)[2][i], abs=1e-5)
    speed, accel = np.linalg.norm(dq, axis=1), np.linalg.norm(ddq, axis=1)
    assert speed.max() <= tr.B_dv and speed.max() == pytest.approx(tr.B_dv, rel=1e-6)
    assert accel.max() <= tr.B_da and accel.max() == pytest.approx(tr.B_da, rel=1e-4)
    assert tr.B_dv == pytest.approx(15 / 8 * 1.1 / 5.0) and tr.B_da == pytest.approx(10 / math.sqrt(3) * 1.1 / 25.0)


def test_reach_refuses_a_target_of_another_length(raw):
    with pytest.raises(ConfigError, match=r"trajectory.target: expected a list of 4 items"):
        config_from_dict(mutated(raw, lambda d: d["trajectory"].update(target=[0.1, 0.2])), "exo.yaml")


# ----------------------------------------------------------------------------------------------
# the arm, simulated (the plant integrates the URDF through pinocchio's ABA)


@pytest.fixture(scope="module")
def simulated(exo):
    from rtexo.simulate import simulate
    return simulate(exo, "jsic")


def _bounds(run, cfg):
    u_bound = derive(cfg).u_bound
    running = run.column("state") == 3
    for i, T in enumerate(cfg.torque_limits):
        tau, u = run.column(f"tau{i + 1}"), run.column(f"u{i + 1}")
        assert np.abs(tau).max() <= T                                       # the clamp (3)
        assert np.abs(u[running]).max() < T                                # (24): the law itself
        assert np.abs(u[running]).max() <= u_bound[i]                       # M_P + M_D + B_D + M_e
    if run.truth.shape[0]:                        # the controller's own recording holds no truth
        assert not report.bounds_violated(report.metrics(run, cfg))


def test_the_simulated_reach_meets_its_bounds_and_tracks(simulated, exo):
    run = simulated
    assert run.counters["final_state"] == "STOPPED" and run.counters["fault"] is None
    running = run.column("state") == 3
    assert running.sum() == round(exo.cycle.duration / exo.cycle.dt)
    _bounds(run, exo)
    # the impedance error (15) settles to a fraction of a milliradian at the second reach's end
    last = running & (run.column("t") > 22.5)
    for i in range(1, 5):
        assert np.abs(run.column(f"xi{i}")[last]).max() < 1e-3, i
    # the arm really reaches: the elbow extends from 1.4 towards 0.6 + its compliance q_e
    assert run.truth_column("q4").min() < 0.8


def test_the_emg_path_works_at_500_hz(simulated, exo):
    """One EMG sample per SYNC at 500 Hz: the estimate the controller makes from the CAN frames
    is the wearer's true torque of the same cycle (its samples travel in that cycle's TPDO), on
    both joints the muscles act on (the biceps on both), to the 0.1 uV quantisation; and it
    follows the torque the wearer means, about 110 ms behind (the 2 Hz envelope)."""
    from sim_plant import wearers
    from sim_plant.config import plant_config
    run = simulated
    rows = np.flatnonzero(run.column("state") == 3)[1:]
    for i in (1, 4):
        estimate, truth = run.column(f"tau_e{i}")[rows], run.truth_column(f"tau_e{i}")[rows]
        assert np.abs(estimate - truth).max() < 1e-3, i
        assert estimate.max() > 0.5 * exo.emg.M_e[i - 1]              # the wearer pushes
    assert not run.column("tau_e2").any() and not run.column("tau_e3").any()   # no muscle there
    wearer = wearers.make("synthetic", plant_config(exo))
    k = (run.column("k")[rows] + run.counters["run_k0"]).astype(int)
    lag = int(round(0.11 / exo.cycle.dt))
    meant = np.array([wearer.activation_torque(int(x))[3] for x in k[:-lag:25]])
    got = run.column("tau_e4")[rows][lag::25]
    assert np.corrcoef(meant, got)[0, 1] > 0.95
    assert np.abs(got - meant).max() < 0.2 * exo.emg.M_e[3]


# ----------------------------------------------------------------------------------------------
# over CAN, in realtime: four CiA 402 drives and the EMG amplifier as CANopen slaves in sim-plant


@pytest.fixture(scope="module")
def realtime(exo, tmp_path_factory):
    """sim-plant and rtexo run as processes on a private udp_loopback channel, 3 s of RUNNING;
    once more if the host stalled the VM past the 0.1 s stale limit (tests/test_timing.py)."""
    out = tmp_path_factory.mktemp("exo-rt")
    for attempt in range(2):
        channel = f"udp_loopback:239.74.163.2:{free_port()}"
        plant = subprocess.Popen([PY, "-m", "sim_plant", "run", "--config", str(EXO_YAML), "--bus", channel,
                                  "--no-telemetry"], cwd=ROOT, stderr=subprocess.PIPE, text=True)
        try:
            # the controller boots once the plant listens (its interpreter and pinocchio may take
            # seconds on a busy host, longer than the 2 s the master waits for boot-ups)
            deadline = time.monotonic() + 60
            for line in iter(plant.stderr.readline, ""):
                if "ready on" in line or time.monotonic() > deadline:
                    break
            res = subprocess.run([PY, "-m", "rtexo", "run", "--config", str(EXO_YAML), "--bus", channel,
                                  "--duration", "3", "--no-telemetry", "--quiet", "--record", str(out / "run.mcap"),
                                  "--stats", str(out / "loop.json")], cwd=ROOT, capture_output=True, text=True,
                                 timeout=120)
        finally:
            plant.terminate()
            plant.wait(timeout=10)
        stats = json.loads((out / "loop.json").read_text())
        fault = stats.get("fault") or ""
        if res.returncode == 0 or not any(w in fault for w in ("stale", "stalled", "EMCY 0x8130", "EMCY 0x8250")):
            break
    return res, stats, out / "run.mcap"


@pytest.mark.realtime
def test_realtime_over_can_with_four_drives_meets_the_bounds(realtime, exo):
    from rtexo.recording import read_run
    res, stats, record = realtime
    assert res.returncode == 0, res.stderr
    assert stats["final_state"] == "STOPPED" and stats["frames_bad"] == 0 and stats["frames_unknown"] == 0
    run = read_run(record)
    assert run.state_fields == exo_fields(exo)
    running = run.column("state") == 3
    assert running.sum() >= 0.9 * 3.0 / exo.cycle.dt          # 3 s of RUNNING less the cycles a stall skips
    _bounds(run, exo)
    assert np.abs(run.column("tau_e4")[running]).max() > 0.1  # the EMG amplifier's frames arrived
    # the controller's recording draws the arm too: its URDF and 50 Hz of frames
    from mcap.reader import make_reader
    with open(record, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        names = [a.name for a in reader.iter_attachments()]
    counts = {c.topic: summary.statistics.channel_message_counts.get(c.id, 0) for c in summary.channels.values()}
    assert names == ["exo4dof.urdf"] and counts["rtexo/exo4dof/robot_description"] == 1
    assert abs(counts["rtexo/exo4dof/transforms"] - run.state.shape[0] / 10) <= 0.2 * run.state.shape[0] / 10


def exo_fields(cfg):
    from rtexo import fields
    return fields.for_config(cfg)[0]


def test_rehearse_runs_the_exoskeleton(tmp_path, capsys):
    """rtexo rehearse of the 4-joint arm, plant, controller and recorder as processes: the
    telemetry batches name their 62 state and 22 truth fields (rtexo.telemetry, format version
    2), so the recorder's file, the merged run and its export carry the arm's fields. Lockstep:
    every cycle of the 1 s is there (500 at 500 Hz)."""
    from mcap.reader import make_reader
    from rtexo import fields
    from rtexo.recording import read_run
    from rtexo_tools.telemetry import main as telemetry
    exo = load_config(EXO_YAML)
    out = tmp_path / "r"
    res = rtexo("rehearse", "--config", "config/exo4dof.yaml", "--mode", "lockstep", "--duration", "1",
                "--out", str(out), "--no-figures", "--quiet")
    assert res.returncode == 0, res.stderr[-2000:]
    state_names, truth_names = fields.for_config(exo)
    recorder = json.loads((out / "raw" / "recorder.json").read_text())
    assert recorder["files"] == [str(out / "raw" / "telemetry.mcap")]        # one part: named before writing
    assert recorder["fields"] == {"state": list(state_names), "truth": list(truth_names)}
    assert recorder["state"]["lost"] == 0 and recorder["unnamed"] == {"state": 0, "truth": 0} and not recorder["bad"]
    with open(out / "raw" / "telemetry.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = {c.topic: list(json.loads(summary.schemas[c.schema_id].data)["properties"])
               for c in summary.channels.values() if c.topic.endswith(("/state", "/truth"))}
    assert schemas == {"rtexo/exo4dof/state": [*state_names, "seq"], "rtexo/exo4dof/plant/truth": [*truth_names, "seq"]}
    run = read_run(out / "run.mcap")
    assert run.state_fields == exo_fields(exo) and run.truth_fields == truth_names
    running = run.column("state") == 3
    assert running.sum() == round(1.0 / exo.cycle.dt)
    assert run.truth.shape[0] >= running.sum()               # the plant's truth, aligned by cycle
    _bounds(run, exo)
    document = json.loads((out / "report.json").read_text())
    assert len(document["controllers"]["jsic"]["max_abs_u"]) == 4
    assert telemetry(["export", str(out / "run.mcap"), "--truth", "--csv", "-"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == ",".join(truth_names) and len(lines) == 1 + run.truth.shape[0]
