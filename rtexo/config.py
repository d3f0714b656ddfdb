"""Configuration: YAML crosses into the program once, here, as validated frozen dataclasses.

Every error names the file, the key path and what was expected, and nothing deeper than this
module ever sees a raw dict. Field constraints live next to the fields (``meta(...)``), so the
schema reads like the YAML it validates.
"""
from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "config" / "paper.yaml"


class ConfigError(Exception):
    """A configuration that cannot be used; str() is the message shown to the user."""

    def __init__(self, source: str, path: str, expected: str, got: Any = dataclasses.MISSING):
        self.source, self.path, self.expected = source, path, expected
        where = f"{source}: {path}" if path else source
        msg = f"{where}: expected {expected}"
        if got is not dataclasses.MISSING:
            msg += f", got {_show(got)}"
        super().__init__(msg)


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def meta(*, ge: float | None = None, gt: float | None = None, le: float | None = None,
         lt: float | None = None, length: int | None = None, doc: str = "") -> dict:
    """Constraints for a numeric field (or every element of a numeric tuple)."""
    return {"ge": ge, "gt": gt, "le": le, "lt": lt, "length": length, "doc": doc}


def _f(default: Any = dataclasses.MISSING, **constraints) -> Any:
    kw = {"metadata": meta(**constraints)}
    if default is not dataclasses.MISSING:
        if isinstance(default, (list, dict)):
            kw["default_factory"] = lambda d=default: type(d)(d)
        else:
            kw["default"] = default
    return field(**kw)


Pair = tuple[float, float]


# ----------------------------------------------------------------------------------------------
# schema


@dataclass(frozen=True, kw_only=True)
class RobotProperties:
    """Sect. 4.1 constants satisfying Properties 2, 6, 7 and 8."""
    mu_m: float = _f(gt=0)
    mu_M: float = _f(gt=0)
    mu_Mi: Pair = _f(ge=0)
    k_c: float = _f(gt=0)          # Assumption 3 divides by it
    k_ci: Pair = _f(ge=0)
    f_m: float = _f(gt=0)
    f_M: float = _f(gt=0)
    f_Mi: Pair = _f(ge=0)
    B_gi: Pair = _f(ge=0)


@dataclass(frozen=True, kw_only=True)
class Robot:
    name: str
    theta: tuple[float, float, float, float, float, float, float] = _f()
    torque_limits: Pair = _f(gt=0)
    properties: RobotProperties = _f()
    position_limits: tuple[Pair, Pair] = _f()
    velocity_limits: Pair = _f(gt=0)


@dataclass(frozen=True, kw_only=True)
class Cycle:
    dt: float = _f(ge=1e-5, le=0.01)
    duration: float = _f(gt=0, le=86400.0)

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))


@dataclass(frozen=True, kw_only=True)
class Trajectory:
    omega: float = _f(gt=0, le=100.0)


@dataclass(frozen=True, kw_only=True)
class Plant:
    initial_q: Pair = _f()
    initial_dq: Pair = _f()
    substeps: int = _f(2, ge=1, le=100)
    theta: tuple[float, ...] | None = _f(None, length=7)
    spin_poll: bool = True       # busy-poll the bus while frames are due (realtime, SCHED_FIFO only)


@dataclass(frozen=True, kw_only=True)
class Impedance:
    H_E: Pair = _f(gt=0)
    D_E: Pair = _f(gt=0)
    K_E: Pair = _f(gt=0)
    B_ep: float = _f(gt=0)
    B_ev: float = _f(gt=0)
    B_ea: float = _f(gt=0)


@dataclass(frozen=True, kw_only=True)
class Quality:
    window_s: float = _f(0.25, gt=0, le=10)
    flat_rms_mV: float = _f(0.002, ge=0)
    clip_mV: float = _f(3.2, gt=0)
    clip_fraction: float = _f(0.02, gt=0, le=1)
    offset_mV: float = _f(0.5, gt=0)
    mains_hz: float = _f(50.0, gt=0)
    hum_fraction: float = _f(0.6, gt=0, le=1)


@dataclass(frozen=True, kw_only=True)
class Muscle:
    name: str
    joint: int = _f(ge=1, le=2)
    mvc: float | None = _f(None, gt=0)
    k_A: float = _f(ge=-3, lt=0)
    pennation_deg: float = _f(ge=0, lt=90)
    f_M0: float = _f(gt=0)
    h: tuple[float, float, float] = _f()
    l: float = _f(gt=0.5, le=1.5)  # normalised fibre length: f_A of (8) is defined on (0.5, 1.5]
    r: float = _f()


@dataclass(frozen=True, kw_only=True)
class Emg:
    sample_rate: float = _f(gt=0)
    highpass_hz: float = _f(ge=10, le=30)
    highpass_order: int = _f(4, ge=1, le=8)
    lowpass_hz: float = _f(ge=2, le=10)
    lowpass_order: int = _f(2, ge=1, le=8)
    M_e: Pair = _f(ge=0)
    L_e_ratio: float = _f(0.9, gt=0, le=1)
    quality: Quality = _f(Quality())
    on_bad_channel: Literal["degrade", "fault"] = "degrade"
    muscles: tuple[Muscle, ...] = ()


@dataclass(frozen=True, kw_only=True)
class Wearer:
    model: str = "synthetic"
    seed: int = _f(0, ge=0)
    baseline_nm: float = _f(0.4, ge=0)
    baseline_wobble_nm: float = _f(0.25, ge=0)
    wobble_hz: float = _f(0.35, ge=0)
    ramp_start_s: float = _f(8.0, ge=0)
    ramp_end_s: float = _f(36.0, gt=0)
    peak_nm: float = _f(8.3, ge=0)
    co_contraction: float = _f(0.6, ge=0, le=1)
    spectrum_f_low_hz: float = _f(60.0, gt=0)
    spectrum_f_high_hz: float = _f(120.0, gt=0)
    baseline_noise_mV: float = _f(0.004, ge=0)
    torque_source: Literal["emg_model", "activation"] = "emg_model"
    replay_csv: str | None = None


@dataclass(frozen=True, kw_only=True)
class JsicGains:
    K_P: Pair = _f(gt=0)
    K_D: Pair = _f(gt=0)
    M_P: Pair = _f(gt=0)
    L_P: Pair = _f(gt=0)
    M_D: Pair = _f(gt=0)


@dataclass(frozen=True, kw_only=True)
class JstcGains:
    K_P: Pair = _f(gt=0)
    K_D: Pair = _f(gt=0)
    M_P: Pair = _f(gt=0)
    L_P: Pair = _f(gt=0)
    M_D: Pair = _f(gt=0)
    M_a: tuple[float, ...] = _f(gt=0, length=7)
    L_a_ratio: float = _f(0.9, gt=0, lt=1)
    phi0: tuple[float, ...] = _f(length=7)
    Gamma: tuple[float, ...] = _f(gt=0, length=7)
    epsilon: float = _f(gt=0)


@dataclass(frozen=True, kw_only=True)
class TsicGains:
    theta_k: Pair = _f(gt=0)
    theta_k0: Pair = _f(gt=0)
    theta_d0: tuple[float, ...] = _f(length=5)
    H_E: Pair = _f(gt=0)
    D_E: Pair = _f(gt=0)
    K_E: Pair = _f(gt=0)
    lambda_: float = _f(gt=0)
    K_P: Pair = _f(gt=0)
    K_D: Pair = _f(gt=0)
    Gamma_d: tuple[float, ...] = _f(ge=0, length=5)
    Gamma_k: Pair = _f(ge=0)
    Lambda_k: Pair = _f(ge=0)
    jacobian_damping: float = _f(1e-4, ge=0)
    accel_filter_bandwidth: float = _f(100.0, gt=0)


@dataclass(frozen=True, kw_only=True)
class Bus:
    """The CAN bus and the cyclic schedule on it (SPEC section 4)."""
    interface: str = "udp_loopback"
    channel: str = "239.74.163.2"
    bitrate: int = _f(1_000_000, ge=10_000, le=1_000_000)
    heartbeat_period_s: float = _f(0.1, gt=0, le=10)
    status_every_cycles: int = _f(100, ge=1)


@dataclass(frozen=True, kw_only=True)
class Drives:
    """The emulated CiA 402 drives' own protections (sim_plant)."""
    command_timeout_s: float = _f(0.1, gt=0, le=10)
    heartbeat_consumer_s: float = _f(0.25, gt=0, le=10)
    quick_stop_damping: Pair = _f((200.0, 15.0), gt=0)
    quick_stop_max_s: float = _f(0.3, gt=0, le=10)
    standstill_velocity: float = _f(0.02, gt=0)


@dataclass(frozen=True, kw_only=True)
class Safety:
    """The controller's fault monitor and state machine timing (SPEC section 6)."""
    stale_limit_s: float = _f(0.1, gt=0, le=10)
    emg_stale_limit_s: float = _f(0.1, gt=0, le=10)
    heartbeat_timeout_s: float = _f(0.25, gt=0, le=10)
    connect_timeout_s: float = _f(5.0, gt=0, le=600)
    enable_timeout_s: float = _f(1.0, gt=0, le=60)
    stop_hold_s: float = _f(0.2, gt=0, le=10)
    fault_linger_s: float = _f(0.2, ge=0, le=10)


@dataclass(frozen=True, kw_only=True)
class Timing:
    """The realtime loop (SPEC section 5)."""
    collect_window_s: float = _f(0.0006, gt=0, lt=0.01)
    lockstep_timeout_s: float = _f(1.0, gt=0, le=60)
    sched_fifo_priority: int = _f(80, ge=0, le=99)
    cpu_affinity: tuple[int, ...] | None = None
    mlockall: bool = True
    spin_s: float = _f(0.0001, ge=0, lt=0.001)
    collect_spin: bool = True    # busy-poll the bus in the collect window (SCHED_FIFO only)


@dataclass(frozen=True, kw_only=True)
class Controllers:
    jsic: JsicGains
    jstc: JstcGains
    tsic: TsicGains


@dataclass(frozen=True, kw_only=True)
class Config:
    robot: Robot
    cycle: Cycle
    trajectory: Trajectory
    plant: Plant
    impedance: Impedance
    emg: Emg
    wearer: Wearer
    controllers: Controllers
    bus: Bus = _f(Bus())
    drives: Drives = _f(Drives())
    safety: Safety = _f(Safety())
    timing: Timing = _f(Timing())
    source: str = field(default="<memory>", compare=False)

    def replace(self, **changes) -> "Config":
        return dataclasses.replace(self, **changes)


# ----------------------------------------------------------------------------------------------
# loading

_YAML_ALIASES = {"lambda": "lambda_"}  # YAML keys that are Python keywords


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, reading 1e-3 and 1E+6 as numbers as YAML 1.2 does (YAML 1.1, which
    PyYAML follows, wants a dot: 1.0e-3), since people write constants that way."""


_Loader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                             |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                             |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                             |[-+]?\.(?:inf|Inf|INF)
                             |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def load_config(path: str | Path | None = None) -> Config:
    """Read and validate a YAML config; raises ConfigError with file, key path and expectation."""
    path = Path(path) if path is not None else DEFAULT_CONFIG
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(source, "", "an existing config file (no such file)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(source, "", f"a readable UTF-8 text file ({exc.__class__.__name__}: {exc})") from None
    try:
        raw = yaml.load(text, Loader=_Loader)  # noqa: S506 (a SafeLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(source, "", f"valid YAML ({problem}{where})") from None
    except ValueError as exc:       # e.g. an integer beyond Python's digit limit
        raise ConfigError(source, "", f"valid YAML ({exc})") from None
    return config_from_dict(raw, source)


def config_from_dict(raw: Any, source: str = "<memory>") -> Config:
    cfg = _build(Config, raw, source, "", skip={"source"})
    cfg = dataclasses.replace(cfg, source=source)
    _cross_checks(cfg)
    return cfg


def _build(cls: type, raw: Any, source: str, path: str, skip: set[str] = frozenset()) -> Any:
    if not isinstance(raw, dict):
        raise ConfigError(source, path or "(top level)", f"a mapping of {cls.__name__} fields", raw)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name not in skip}
    # YAML spellings of Python keywords map to the field; the Python-side name is not a YAML key
    keys = {_YAML_ALIASES.get(k, k) if isinstance(k, str) else k: k for k in raw
            if not (isinstance(k, str) and k in _YAML_ALIASES_INV)}
    python_side = [k for k in raw if isinstance(k, str) and k in _YAML_ALIASES_INV]
    if python_side:
        raise ConfigError(source, _join(path, python_side[0]),
                          f"the key {_YAML_ALIASES_INV[python_side[0]]!r} (not {python_side[0]!r})", "an unknown key")
    unknown = [orig for name, orig in keys.items() if name not in fields]
    if unknown:
        known = ", ".join(_YAML_ALIASES_INV.get(n, n) for n in fields)
        raise ConfigError(source, _join(path, str(unknown[0])), f"one of the known keys ({known})",
                          "an unknown key")
    values = {}
    for name, f in fields.items():
        key_path = _join(path, _YAML_ALIASES_INV.get(name, name))
        if name in keys:
            values[name] = _convert(hints[name], raw[keys[name]], source, key_path, f.metadata)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(source, key_path, "this key to be present (it is required)")
    return cls(**values)


_YAML_ALIASES_INV = {v: k for k, v in _YAML_ALIASES.items()}


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _convert(tp: Any, value: Any, source: str, path: str, md: typing.Mapping) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _convert(inner, value, source, path, md)
    if origin is Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            raise ConfigError(source, path, "one of " + ", ".join(map(repr, choices)), value)
        return value
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, source, path)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(source, path, f"a list ({_describe(tp, md)})", value)
        if len(args) == 2 and args[1] is Ellipsis:
            want = md.get("length") if md else None
            if want is not None and len(value) != want:
                raise ConfigError(source, path, f"a list of {want} items", value)
            return tuple(_convert(args[0], v, source, f"{path}[{i}]", md) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(source, path, f"a list of {len(args)} items", value)
        return tuple(_convert(a, v, source, f"{path}[{i}]", md) for i, (a, v) in enumerate(zip(args, value)))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, path, "true or false", value)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, path, "an integer" + _range_text(md), value)
        _check_range(value, source, path, md)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(source, path, "a number" + _range_text(md), value)
        try:
            value = float(value)
        except OverflowError:
            raise ConfigError(source, path, "a finite number" + _range_text(md), value) from None
        if not math.isfinite(value):
            raise ConfigError(source, path, "a finite number", value)
        _check_range(value, source, path, md)
        return value
    if tp is str:
        if not isinstance(value, str) or not value:
            raise ConfigError(source, path, "a non-empty string", value)
        return value
    raise TypeError(f"config schema uses an unsupported type {tp!r} at {path}")  # programming error


def _describe(tp: Any, md: typing.Mapping) -> str:
    args = typing.get_args(tp)
    n = md.get("length") if md else None
    if args and args[-1] is Ellipsis:
        return f"{n} numbers" if n else "numbers"
    return f"{len(args)} items"


def _range_text(md: typing.Mapping) -> str:
    if not md:
        return ""
    parts = [f"{sym} {md[k]:g}" for k, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<"))
             if md.get(k) is not None]
    return f" {' and '.join(parts)}" if parts else ""


# Every number of a config is a constant, gain, time or count of an arm exoskeleton: none needs
# more than MAX_MAGNITUDE, and a positive one none less than MIN_POSITIVE. Values beyond them pass
# a field's own range (1e308 > 0) yet overflow what is derived from them (mu_M**2, exp(...)).
MAX_MAGNITUDE = 1e6
MAX_INT = 2**31 - 1
MIN_POSITIVE = 1e-9


def _check_range(value: float, source: str, path: str, md: typing.Mapping) -> None:
    if isinstance(value, int):
        if abs(value) > MAX_INT:
            raise ConfigError(source, path, f"an integer{_range_text(md)} of magnitude <= {MAX_INT}", value)
    elif abs(value) > MAX_MAGNITUDE:
        raise ConfigError(source, path, f"a number{_range_text(md)} of magnitude <= {MAX_MAGNITUDE:g}", value)
    elif value != 0 and abs(value) < MIN_POSITIVE and md and (md.get("gt") == 0 or md.get("ge") == 0):
        raise ConfigError(source, path, f"0 or a magnitude >= {MIN_POSITIVE:g}" if md.get("ge") == 0
                          else f"a number >= {MIN_POSITIVE:g}", value)
    if not md:
        return
    bad = ((md.get("ge") is not None and value < md["ge"]) or (md.get("gt") is not None and value <= md["gt"])
           or (md.get("le") is not None and value > md["le"]) or (md.get("lt") is not None and value >= md["lt"]))
    if bad:
        raise ConfigError(source, path, "a number" + _range_text(md), value)


def _cross_checks(cfg: Config) -> None:
    """Relations between fields that no single field's constraint can express."""
    src = cfg.source
    for i, (lo, hi) in enumerate(cfg.robot.position_limits):
        if not lo < hi:
            raise ConfigError(src, f"robot.position_limits[{i}]", "[lower, upper] with lower < upper",
                              [lo, hi])
    for name in ("jsic", "jstc"):
        g = getattr(cfg.controllers, name)
        for i in range(2):
            if not g.L_P[i] <= g.M_P[i]:
                raise ConfigError(src, f"controllers.{name}.L_P[{i}]",
                                  f"L_P <= M_P = {g.M_P[i]:g} (Definition 1(c))", g.L_P[i])
    for i in range(2):
        if not 0 < cfg.emg.L_e_ratio <= 1:
            raise ConfigError(src, "emg.L_e_ratio", "0 < L_e_ratio <= 1", cfg.emg.L_e_ratio)
    if cfg.emg.highpass_hz >= cfg.emg.sample_rate / 2 or cfg.emg.lowpass_hz >= cfg.emg.sample_rate / 2:
        raise ConfigError(src, "emg.sample_rate", "more than twice the filter cut-offs", cfg.emg.sample_rate)
    if cfg.emg.quality.mains_hz >= cfg.emg.sample_rate / 2:
        raise ConfigError(src, "emg.quality.mains_hz", f"less than half the sample rate ({cfg.emg.sample_rate:g})",
                          cfg.emg.quality.mains_hz)
    names = [m.name for m in cfg.emg.muscles]
    if len(set(names)) != len(names):
        raise ConfigError(src, "emg.muscles", "unique muscle names", names)
    if len(names) > 2:
        raise ConfigError(src, "emg.muscles", "at most 2 muscles (the EMG frame carries 2 channels)", names)
    for i, m in enumerate(cfg.emg.muscles):
        if not m.name.isidentifier():
            raise ConfigError(src, f"emg.muscles[{i}].name", "a name of letters, digits and _", m.name)
    w = cfg.wearer
    if w.ramp_end_s <= w.ramp_start_s:
        raise ConfigError(src, "wearer.ramp_end_s", f"a time after ramp_start_s = {w.ramp_start_s:g}",
                          w.ramp_end_s)
    if w.spectrum_f_high_hz <= w.spectrum_f_low_hz:
        raise ConfigError(src, "wearer.spectrum_f_high_hz",
                          f"more than spectrum_f_low_hz = {w.spectrum_f_low_hz:g}", w.spectrum_f_high_hz)
    if cfg.plant.theta is not None and len(cfg.plant.theta) != 7:
        raise ConfigError(src, "plant.theta", "a list of 7 numbers", cfg.plant.theta)
