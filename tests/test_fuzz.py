"""Bad input everywhere it enters (SPEC sections 4 and 6): random frames into every decoder and into
the controller and plant nodes, every field of config/paper.yaml mutated in type and range, bad
command lines, and damaged replay files. Nothing may escape but the defined error: None from a
decoder, a counted frame or a defined fault in a node, ConfigError naming the key path, exit 2
with a message and no traceback, ReplayError naming the file.

Hypothesis draws the shape of each batch (seed, lengths, id mix) and a seeded loop makes the
frames, so that the >= 100 000 frames take seconds, not minutes. The counts are printed
(pytest -s) and checked.
"""
from __future__ import annotations

import copy
import math
import random
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from nodes import NodePair

from rtexo.fieldbus import cia301
from rtexo.master import network_description
from rtexo.config import DEFAULT_CONFIG, ConfigError, config_from_dict, load_config
from rtexo.fields import STATE_FIELDS
from rtexo.cycle import Cycle
from rtexo.supervisor import State
from ports import free_port

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
CFG = load_config()
T = CFG.torque_limits
TAU1, TAU2 = STATE_FIELDS.index("tau1"), STATE_FIELDS.index("tau2")
COUNTS: dict[str, int] = {}


def _fast(examples: int):
    """Examples of a fixed count, no deadline, no example database (the counts are the point)."""
    return settings(max_examples=examples, deadline=None, suppress_health_check=[HealthCheck.too_slow],
                    database=None)


def _count(name: str, n: int) -> None:
    COUNTS[name] = COUNTS.get(name, 0) + n


# ----------------------------------------------------------------------------------------------
# frames: decoders


# the CiA 301 service codecs (rtexo/fieldbus/cia301.py) and the hot path's PDO codecs generated
# from the mapping the master configures: every decoder, and the frame length it takes
MASTER, NETWORK = network_description(CFG)
PDO_CODECS = {f"{spec.name}_{kind}{n}": codec for spec, codecs in NETWORK for kind in ("TPDO", "RPDO")
              for n, codec in enumerate(codecs[kind], start=1)}
DECODERS = {"sync": (cia301.decode_sync, (0, 1)), "time": (cia301.decode_time_us, (6,)),
            "emcy": (cia301.decode_emcy, (8,)), "heartbeat": (cia301.decode_heartbeat, (1,)),
            "nmt": (cia301.decode_nmt, (2,)),
            **{name: (codec.unpack, (codec.size,)) for name, codec in PDO_CODECS.items()}}
ENCODERS = {"sync": lambda d: cia301.encode_sync(d), "time": lambda d: cia301.encode_time_us(d),
            "emcy": lambda d: cia301.encode_emcy(*d), "heartbeat": lambda d: cia301.encode_heartbeat(d),
            "nmt": lambda d: cia301.encode_nmt(*d),
            **{name: (lambda codec: lambda d: codec.pack(*d))(codec) for name, codec in PDO_CODECS.items()}}


def _payload(rng: random.Random, length: int, style: int) -> bytes:
    if style == 0:
        return rng.randbytes(length)
    if style == 1:                                   # the rails and their neighbours
        return bytes(rng.choice((0x00, 0xFF, 0x7F, 0x80, 0x01, 0xFE)) for _ in range(length))
    return bytes(length) if style == 2 else b"\xff" * length


@_fast(200)
@given(seed=st.integers(0, 2**63), lengths=st.lists(st.integers(0, 16), min_size=1, max_size=6),
       style=st.integers(0, 3))
def test_decoders_never_raise_and_give_back_what_they_were_given(seed, lengths, style):
    """Every byte string: None for a wrong length (or a heartbeat of an undefined NMT state), else
    values that encode back to the very same bytes (the codecs are exact on their whole domain)."""
    rng = random.Random(seed)
    n = 400
    for _ in range(n):
        data = _payload(rng, rng.choice(lengths + [1, 2, 4, 5, 6, 8]), style if rng.random() < 0.5 else 0)
        for name, (decode, lengths_ok) in DECODERS.items():
            got = decode(data)
            if len(data) not in lengths_ok:
                assert got is None, (name, data)
                continue
            if name == "heartbeat" and data[0] & 0x7F not in (0x00, 0x04, 0x05, 0x7F):
                assert got is None, (name, data)     # a state CiA 301 does not define is no heartbeat
                continue
            assert got is not None, (name, data)
            back = ENCODERS[name](got)
            if name == "heartbeat":                  # the state is 7 bits; bit 7 is not carried
                assert back == bytes((data[0] & 0x7F,))
            elif name == "sync" and got == 0:        # a counter of 0 is no counter (CiA 301: 1..240)
                assert back == b""
            elif name == "time":                     # the 4 reserved bits are not carried; a millisecond
                ms, _ = cia301.decode_time(data)     # count of a day or more is no time of day
                if ms < cia301.MS_PER_DAY:
                    assert back == data[:3] + bytes((data[3] & 0x0F,)) + data[4:]
            else:
                assert back == data, (name, data, got, back)
    _count("decoders", n)


# ----------------------------------------------------------------------------------------------
# frames: the controller's cycle and the plant node


OUR_IDS = (cia301.NMT_ID, cia301.SYNC_ID, cia301.TIME_ID,
           *(cia301.emcy_id(spec.node_id) for spec, _ in NETWORK),
           *(p.cob_id for spec, _ in NETWORK for p in (*spec.tpdos, *spec.rpdos)),
           *(cia301.heartbeat_id(n) for n in (*(spec.node_id for spec, _ in NETWORK), CFG.bus.master_node_id)),
           *(cia301.sdo_rx_id(spec.node_id) for spec, _ in NETWORK),
           *(cia301.sdo_tx_id(spec.node_id) for spec, _ in NETWORK))
RPDO = {spec.tpdos and p.cob_id: (codecs["RPDO"][n], i) for i, (spec, codecs) in enumerate(NETWORK)
        for n, p in enumerate(spec.rpdos)}


def _random_frame(rng: random.Random) -> tuple[int, bytes]:
    can_id = rng.choice(OUR_IDS) if rng.random() < 0.7 else rng.randrange(0x800)
    length = rng.choice((0, 1, 2, 4, 5, 6, 8, rng.randrange(9)))
    return can_id, _payload(rng, length, rng.randrange(4) if rng.random() < 0.3 else 0)


def _mutate(rng: random.Random, frame: tuple[int, bytes]) -> list[tuple[int, bytes]]:
    """What a bad bus does to one genuine frame."""
    can_id, data = frame
    r = rng.random()
    if r < 0.3 and data:                          # one bit
        b = bytearray(data)
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        return [(can_id, bytes(b))]
    if r < 0.4:
        return [(can_id, data[: rng.randrange(len(data) + 1)])]
    if r < 0.5:
        return []
    if r < 0.6:
        return [frame, frame]
    if r < 0.7:
        return [(rng.randrange(0x800), data)]
    return [(can_id, rng.randbytes(len(data)))]


def _check_commands(pair, commands) -> None:
    """Every torque command, as the drive reads it (per mille of its rated torque x gear), is
    within +-T_i."""
    for can_id, data in commands:
        if can_id in pair.rpdo:
            codec, keys, quantum, limit = pair.rpdo[can_id]
            values = dict(zip(keys, codec.unpack(data)))
            assert abs(values[(0x6071, 0)] * quantum) <= limit, (can_id, values)


class _Pair(NodePair):
    """NodePair with each drive's RPDO decoding as the boot configured it."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.rpdo = {}
        for d in self.c.drives:
            cob, codec = d.rpdos[0]
            self.rpdo[cob] = (codec, [(e.index, e.subindex) for e in codec.entries], d.nm_per_permille, d.T)


@_fast(40)
@given(seed=st.integers(0, 2**63), per_cycle=st.integers(1, 12))
def test_controller_cycle_takes_any_frames_from_the_first_cycle(seed, per_cycle):
    """Random frames, on our COB-IDs and any other, from the first cycle on (any length, the
    rails): no exception, commands within +-T_i, only defined transitions."""
    rng = random.Random(seed)
    pair = _Pair()
    node = pair.c
    n = 0
    for k in range(150):
        node.sync(k)
        for _ in range(rng.randrange(per_cycle + 1)):
            node.receive(*_random_frame(rng))
            n += 1
        commands = node.update(k)
        sample = node.sample()
        _check_commands(pair, commands)
        if sample is not None:
            assert abs(sample[TAU1]) <= T[0] and abs(sample[TAU2]) <= T[1]
    assert node.state in State
    _count("controller from boot", n)


@_fast(60)
@given(seed=st.integers(0, 2**63), p_mutate=st.sampled_from([0.001, 0.01, 0.05, 0.2]),
       babble=st.integers(0, 6))
def test_controller_cycle_in_running_takes_mutated_and_random_frames(seed, p_mutate, babble):
    """RUNNING with the plant's genuine frames, some mutated (a bit, the length, lost, doubled, on
    another id, scrambled) and random ones added: never an exception; either it keeps running or
    it faults for a defined reason; commands within +-T_i; torque in every sample finite and
    bounded."""
    rng = random.Random(seed)
    loop = _Pair().until_running(extra=0)
    n = 0

    def edit(frames):
        out = []
        for f in frames:
            out.extend(_mutate(rng, f) if rng.random() < p_mutate else [f])
        for _ in range(rng.randrange(babble + 1)):
            out.insert(rng.randrange(len(out) + 1), _random_frame(rng))
        return out
    for _ in range(120):
        commands, sample = loop.step(edit)
        n += len(loop.frames)
        _check_commands(loop, commands)
        assert sample is not None
        assert math.isfinite(sample[TAU1]) and math.isfinite(sample[TAU2])
        assert abs(sample[TAU1]) <= T[0] and abs(sample[TAU2]) <= T[1]
        if loop.c.finished:
            reason = loop.c.fault_reason or ""
            assert loop.c.state == State.FAULT and any(w in reason for w in (
                "EMCY", "left Operation Enabled", "left operational", "rebooted", "stale", "heartbeat", "position",
                "velocity")), reason
            break
    _count("controller in RUNNING", n)


@_fast(20)
@given(seed=st.integers(0, 2**63))
def test_plant_node_takes_any_frames(seed):
    """The plant's side: random RPDOs, NMT, SDO requests, SYNC, TIME and heartbeats never raise;
    the torque the drives apply stays within +-T_i."""
    rng = random.Random(seed)
    pair = NodePair()
    plant = pair.p
    n = 0
    for k in range(100):
        # a jumped counter makes the plant run up to 255 cycles to reach it: a few per example
        counter = k % 240 + 1 if rng.random() < 0.97 else rng.randrange(256)
        plant.on_frame(cia301.SYNC_ID, cia301.encode_sync(counter))
        plant.advance()
        for _ in range(rng.randrange(16)):      # frames are cheap, the cycles a counter jump adds are not
            can_id, data = _random_frame(rng)
            plant.on_frame(can_id, data)
            n += 1
        for i, d in enumerate(plant.drives):
            assert abs(d.applied_torque) <= T[i]
    _count("plant", n)


def test_frame_counts_reach_100000():
    """Runs after the frame tests above (file order): the total they pushed through."""
    total = sum(COUNTS.get(k, 0) for k in ("decoders", "controller from boot", "controller in RUNNING", "plant"))
    print(f"fuzzed frames: {COUNTS} total {total}")
    assert COUNTS.get("decoders", 0) >= 50_000 and total >= 100_000, COUNTS


# ----------------------------------------------------------------------------------------------
# the config loader: every field of config/paper.yaml mutated in type and range


RAW = yaml.safe_load(DEFAULT_CONFIG.read_text(encoding="utf-8"))
TYPE_MUTATIONS = ["x", "", None, [], {}, True, [1, 2, 3], {"a": 1}]
RANGE_MUTATIONS = [-1, 0, -0.0, 1e-320, 1e308, -1e308, float("nan"), float("inf"), float("-inf")]
HUGE = 10 ** 400              # a YAML integer no double holds


def _leaves(node, path=""):
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _leaves(value, f"{path}.{key}" if path else str(key))
    elif isinstance(node, list):
        yield path, node
        for i, value in enumerate(node):
            yield from _leaves(value, f"{path}[{i}]")
    else:
        yield path, node


def _set(raw, path: str, value=None, delete: bool = False):
    parts = re.findall(r"[^.\[\]]+|\[\d+\]", path)
    node = raw
    for part in parts[:-1]:
        node = node[int(part[1:-1])] if part.startswith("[") else node[part]
    last = parts[-1]
    key = int(last[1:-1]) if last.startswith("[") else last
    if delete:
        del node[key]
    else:
        node[key] = value


def _mutations(value) -> list:
    """Wrong types, out-of-range numbers, wrong lengths, the key deleted."""
    out = TYPE_MUTATIONS + RANGE_MUTATIONS
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        out = out + [value * 1e6, -value, value / 1e6]
    if isinstance(value, list) and value:
        out = out + [value[:-1], value + value[-1:]]
    return out + ["<deleted>"]


def _named(err: ConfigError, path: str) -> bool:
    """The error names the mutated key, one that holds it, or (a relation between two fields,
    e.g. L_P <= M_P) names the other one and mentions this one by name."""
    if err.path == path or path.startswith(err.path + ".") or path.startswith(err.path + "[") \
            or err.path.startswith(path):
        return True
    leaf = re.split(r"[.\[]", path)[-1].rstrip("]")
    return leaf in str(err)


@pytest.fixture(scope="module")
def config_sweep():
    """Every mutation of every field, loaded once: -> [(path, mutation, ConfigError | Exception |
    Config)]."""
    out = []
    for path, value in list(_leaves(RAW)):
        for mutation in _mutations(value):
            raw = copy.deepcopy(RAW)
            try:
                _set(raw, path, copy.deepcopy(mutation), delete=mutation == "<deleted>")
            except (KeyError, IndexError, TypeError):
                continue
            try:
                out.append((path, mutation, config_from_dict(raw, "mutated.yaml")))
            except Exception as exc:          # noqa: BLE001 - sorted out by the tests
                out.append((path, mutation, exc))
    return out


def test_every_field_mutated_gives_a_config_error_naming_its_key_path(config_sweep):
    from rtexo.config import Config
    wrong = []
    refused = [(p, m, r) for p, m, r in config_sweep if isinstance(r, ConfigError)]
    for path, mutation, err in refused:
        if not _named(err, path) or not str(err).startswith("mutated.yaml: "):
            wrong.append((path, repr(mutation), err.path, str(err)))
    other = [(p, repr(m), f"{type(r).__name__}: {r}") for p, m, r in config_sweep
             if not isinstance(r, (ConfigError, Config))]
    valid = len(config_sweep) - len(refused) - len(other)
    print(f"config mutations: {len(config_sweep)} ({len(refused)} refused with ConfigError, {valid} still valid)")
    assert not wrong, wrong[:10]
    assert not other, other[:10]
    assert len(refused) > 3000


def test_an_integer_too_big_for_a_double_is_a_config_error():
    raw = copy.deepcopy(RAW)
    raw["cycle"]["dt"] = HUGE
    with pytest.raises(ConfigError) as err:
        config_from_dict(raw, "mutated.yaml")
    assert err.value.path == "cycle.dt"


def test_a_yaml_integer_of_5000_digits_is_a_config_error(tmp_path):
    path = tmp_path / "long.yaml"
    path.write_text(DEFAULT_CONFIG.read_text(encoding="utf-8").replace("dt: 0.001", "dt: " + "9" * 5000, 1))
    with pytest.raises(ConfigError):
        load_config(path)


# valid configurations on which something after loading fails (found by the sweep below)
# Configurations the loader accepted but that failed after it (fixed: the loader now refuses them
# with their key path): 1e308 in mu_M, k_c, f_M, B_ev and K_D overflowed bounds.derive; mu_M =
# 1e-320 underflowed it; dt = 1e-320 made round(seconds / dt) infinite; a muscle's l > 72
# overflowed exp(10 l - 15). None is known now.
KNOWN_DOWNSTREAM: dict = {}


def test_valid_mutations_derive_their_bounds_and_build_the_controller(config_sweep):
    """What `rtexo check` and `rtexo run` do after loading must not fail on any configuration the
    loader accepts. The failures found are listed in KNOWN_DOWNSTREAM (reported: the loader should
    refuse those values with their key path); anything else fails here."""
    from rtexo.bounds import derive
    from rtexo.config import Config
    failures = {}
    for path, mutation, cfg in config_sweep:
        if not isinstance(cfg, Config):
            continue
        try:
            derive(cfg)
            Cycle(cfg, "jsic")
        except Exception as exc:              # noqa: BLE001
            failures[(path, mutation)] = f"{type(exc).__name__}: {exc}"
    unknown = {k: v for k, v in failures.items() if k not in KNOWN_DOWNSTREAM}
    assert not unknown, unknown
    print(f"downstream failures on valid configs: {len(failures)} (known: {len(KNOWN_DOWNSTREAM)})")


def _write(tmp_path: Path, change, name: str) -> Path:
    raw = copy.deepcopy(RAW)
    change(raw)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(raw, sort_keys=False), encoding="utf-8")
    return path


@pytest.mark.parametrize("change, key_path", [
    (lambda r: r["joints"][1].update(torque_limit="fifteen"), "joints[1].torque_limit"),
    (lambda r: r["safety"].update(stale_limit_s=-0.1), "safety.stale_limit_s"),
    (lambda r: r["emg"]["quality"].update(window_ms=250), "emg.quality.window_ms"),
    (lambda r: r["emg"]["muscles"][1].pop("moment_arms"), "emg.muscles[1].moment_arms"),
    (lambda r: r["plant"]["drives"].update(quick_stop_damping=[20.0]), "plant.drives.quick_stop_damping"),
])
def test_rtexo_check_on_a_mutated_file_exits_2_naming_the_key_path(tmp_path, change, key_path):
    path = _write(tmp_path, change, "mutated.yaml")
    res = subprocess.run([PY, "-m", "rtexo", "check", str(path)], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 2, res.stderr
    assert f"{path}: {key_path}: expected" in res.stderr
    assert "Traceback" not in res.stderr and res.stdout == ""


def test_rtexo_check_refuses_k_c_zero_with_its_key_path(tmp_path):
    path = _write(tmp_path, lambda r: r["robot"]["properties"].update(k_c=0), "kc.yaml")
    res = subprocess.run([PY, "-m", "rtexo", "check", str(path)], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 2 and "robot.properties.k_c" in res.stderr, res.stderr


# ----------------------------------------------------------------------------------------------
# command lines: bad flags, missing files, unreadable CSV


def _free() -> int:
    return free_port()


def _cli(main, argv, capsys) -> tuple[int, str]:
    try:
        code = main(argv)
    except SystemExit as exc:                 # argparse's own usage errors
        code = exc.code
    return code, capsys.readouterr().err


def _bad_csvs(tmp_path: Path) -> dict[str, Path]:
    files = {
        "binary": bytes(random.Random(1).randbytes(4000)),
        "empty": b"",
        "header only": b"time_s,biceps_mV\n",
        "wrong columns": b"t,emg\n0,1\n0.001,2\n",
        "non-numeric": b"time_s,biceps_mV\n0,0.1\n0.001,abc\n",
        "truncated row": b"time_s,biceps_mV,triceps_mV\n0,0.1,0.2\n0.001,0.1\n",
        "time going back": b"time_s,biceps_mV\n0.002,0.1\n0.001,0.2\n",
        "huge value": b"time_s,biceps_mV\n0,1e300\n0.001,0.2\n",
        "infinite": b"time_s,biceps_mV\n0,inf\n0.001,0.2\n",
        "a field past csv's limit": b"time_s,biceps_mV\n0," + b"1" * 200_000 + b"\n0.001,0.2\n",
        "a year long": b"time_s,biceps_mV\n0,0.1\n31536000,0.2\n",
    }
    out = {}
    for i, (name, data) in enumerate(files.items()):
        out[name] = tmp_path / f"bad{i}.csv"
        out[name].write_bytes(data)
    (tmp_path / "adir.csv").mkdir()
    out["a folder"] = tmp_path / "adir.csv"
    out["missing"] = tmp_path / "missing.csv"
    return out


def test_bad_command_lines_exit_2_with_a_message(tmp_path, capsys):
    from rtexo.cli import main as rtexo
    from sim_plant.cli import main as sim_plant
    from rtexo_tools.telemetry import main as telemetry
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("robot: [unclosed\n")
    cases = [
        (rtexo, []), (rtexo, ["--bogus"]), (rtexo, ["simulate", "--duration", "abc"]),
        (rtexo, ["simulate", "--duration", "-1"]), (rtexo, ["simulate", "--duration", "nan"]),
        (rtexo, ["simulate", "--controller", "pid"]), (rtexo, ["simulate", "--config", str(tmp_path / "no.yaml")]),
        (rtexo, ["simulate", "--config", str(bad_yaml)]), (rtexo, ["simulate", "--human", "nobody"]),
        (rtexo, ["simulate", "--human", "replay:"]), (rtexo, ["check", str(tmp_path)]),
        (rtexo, ["bus-load", str(tmp_path / "no.yaml")]), (rtexo, ["run", "--bus", "nonsense"]),
        (rtexo, ["run", "--duration", "0"]),
        (rtexo, ["run", "--zenoh-listen", "udp/127.0.0.1:1", "--bus", f"udp_loopback:239.74.163.2:{_free()}"]),
        (rtexo, ["rehearse", "--faults", "drop=2"]), (rtexo, ["rehearse", "--faults", "warp=1"]),
        (sim_plant, []), (sim_plant, ["run", "--bogus"]), (sim_plant, ["run", "--faults", "burst=x"]),
        (sim_plant, ["run", "--emg-fault", "hum:ch1@x"]), (sim_plant, ["run", "--emg-fault", "melt:ch1@1"]),
        (sim_plant, ["run", "--emg-fault", "flat:ch9@1"]), (sim_plant, ["run", "--drive-fault", "emcy:3@1"]),
        (sim_plant, ["run", "--drive-fault", "nan:1@1=0x1000"]), (sim_plant, ["run", "--config", str(bad_yaml)]),
        (sim_plant, ["emg", "--duration", "-5", "--out", str(tmp_path / "e.csv")]),
        (sim_plant, ["emg", "--out", str(tmp_path / "no" / "e.csv"), "--duration", "0.01"]),
        (telemetry, []), (telemetry, ["export", str(tmp_path / "no.mcap"), "--csv", "-"]),
        (telemetry, ["export", str(bad_yaml), "--csv", "-"]), (telemetry, ["record", "--max-size", "-1"]),
        (telemetry, ["report", str(tmp_path)]),
    ]
    for name, path in _bad_csvs(tmp_path).items():
        cases.append((rtexo, ["simulate", "--human", f"replay:{path}", "--out", str(tmp_path / "o")]))
        cases.append((sim_plant, ["emg", "--human", f"replay:{path}", "--out", str(tmp_path / "e.csv")]))
    for main, argv in cases:
        code, err = _cli(main, argv, capsys)
        assert code == 2, (argv, code, err)
        assert err.strip() and "Traceback" not in err, (argv, err)
    print(f"bad command lines: {len(cases)}, each exit 2 with a message")


@pytest.mark.parametrize("argv", [
    ["-m", "rtexo", "simulate", "--human", "replay:{csv}", "--out", "{tmp}/o"],
    ["-m", "sim_plant", "run", "--human", "replay:{csv}", "--no-telemetry"],
    ["-m", "sim_plant", "run", "--truth", "/proc/no/such/dir/t.mcap", "--no-telemetry", "--bus",
     "udp_loopback:239.74.163.2:{port}"],
    ["-m", "rtexo_tools.telemetry", "export", "{csv}", "--csv", "-"],
])
def test_entry_points_print_no_traceback(tmp_path, argv):
    csv = tmp_path / "long.csv"
    csv.write_bytes(b"time_s,biceps_mV\n0," + b"1" * 200_000 + b"\n")
    argv = [a.format(csv=csv, tmp=tmp_path, port=_free()) for a in argv]
    res = subprocess.run([PY, *argv], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr and "not properly shut down" not in res.stderr, res.stderr


def test_an_unwritable_record_path_is_a_usage_error():
    res = subprocess.run([PY, "-m", "rtexo", "run", "--record", "/proc/no/such/dir/c.mcap", "--no-telemetry",
                          "--duration", "0.1", "--bus", f"udp_loopback:239.74.163.2:{free_port()}"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "not properly shut down" not in res.stderr, res.stderr


# ----------------------------------------------------------------------------------------------
# the replay reader


GOOD_CSV = "time_s,biceps_mV,triceps_mV\n" + "".join(
    f"{k / 1000:.3f},{0.05 * math.sin(k):.6f},{0.03 * math.cos(3 * k):.6f}\n" for k in range(40))


@_fast(300)
@given(cut=st.none() | st.integers(0, len(GOOD_CSV)), insert=st.binary(max_size=12) | st.sampled_from(
    [b"abc", b"nan", b"1e999", b"-1e308", b",,,", b"\n\n", b"\x00", b"\xff\xfe", b"\r", b'"', b"1e5", b";"]),
    at=st.integers(0, len(GOOD_CSV)), swap=st.booleans())
def test_replay_reader_refuses_damage_with_a_replay_error(tmp_path_factory, cut, insert, at, swap):
    """Truncated, with garbage inserted, columns swapped: a ReplayError naming the file, or a file
    that loads and replays finite samples within the reader's bound."""
    from sim_plant.config import plant_config
    from sim_plant.wearers.replay import MAX_EMG_MV, ReplayError, Wearer as ReplayWearer
    text = GOOD_CSV.encode()
    if swap:
        text = text.replace(b"biceps_mV", b"TMP").replace(b"triceps_mV", b"biceps_mV").replace(b"TMP", b"triceps_mV")
    text = text[:at] + insert + text[at:]
    if cut is not None:
        text = text[:cut]
    path = tmp_path_factory.mktemp("replay") / "damaged.csv"
    path.write_bytes(text)
    try:
        pc = plant_config(CFG)
        wearer = ReplayWearer(pc, pc.wearer_section("replay"), str(path))
    except ReplayError as err:
        assert str(path) in str(err)
        _count("replay refused", 1)
        return
    samples = np.array([wearer.sample(k) for k in range(60)])
    assert np.all(np.isfinite(samples)) and np.all(np.abs(samples) <= MAX_EMG_MV)
    assert all(m > 0 and math.isfinite(m) for m in wearer.mvc)
    _count("replay loaded", 1)


def _replay(path):
    from sim_plant.config import plant_config
    from sim_plant.wearers.replay import Wearer
    pc = plant_config(CFG)
    return Wearer(pc, pc.wearer_section("replay"), str(path))


def test_replay_reader_bad_files_each_name_the_file(tmp_path):
    from sim_plant.wearers.replay import ReplayError
    for name, path in _bad_csvs(tmp_path).items():
        with pytest.raises(ReplayError) as err:
            _replay(path)
        assert str(path) in str(err.value), (name, str(err.value))


def test_replay_reader_takes_a_spreadsheets_byte_order_mark(tmp_path):
    path = tmp_path / "excel.csv"
    path.write_bytes(b"\xef\xbb\xbf" + GOOD_CSV.replace("\n", "\r\n").encode())
    assert _replay(path).n == 40


def test_replay_with_huge_but_accepted_values_keeps_the_torque_finite_and_bounded(tmp_path):
    """Values at the reader's bound (1 V): the plant's truth and the controller's estimate stay
    finite and bounded; the controller's pipeline sees the EMG frame's rail (clipping)."""
    from rtexo.simulate import simulate
    cfg = CFG
    path = tmp_path / "loud.csv"
    path.write_text("time_s,biceps_mV\n" + "".join(f"{k / 1000:.3f},{1000.0 * (-1) ** k}\n" for k in range(3000)))
    result = simulate(cfg, "jsic", f"replay:{path}", duration=2.0)
    tau_e2 = result.column("tau_e2")
    assert np.all(np.isfinite(tau_e2)) and np.all(np.abs(tau_e2) <= cfg.emg.M_e[1])
    assert np.all(np.abs(result.column("tau1")) <= T[0]) and np.all(np.abs(result.column("tau2")) <= T[1])
    assert (result.column("emg_status1") == 2).mean() > 0.8           # CLIPPING
