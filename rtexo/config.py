"""Configuration: YAML crosses into the program once, here, as validated frozen msgspec Structs.

Every error names the file, the key path and what was expected. The joints are stated once
(`joints:`); every per-joint list is checked against them. Plugins own their sections: each
controller (rtexo/controllers), hardware interface (rtexo/hardware), muscle model (rtexo/muscles)
and reference (rtexo/trajectory) declares its own Struct, and this module assembles them from the
registries, so a new plugin is one module and one registry line. The plant simulator's section
(`plant:`) is validated by sim_plant/config.py: the controller never reads it.
`rtexo config schema` writes the JSON Schema of all of it (editors validate YAML against it).
"""
from __future__ import annotations

import functools
import math
import re
import typing
from pathlib import Path
from typing import Any, Literal, Union

import msgspec
import yaml

from rtexo import resources
from rtexo.schema import MIN_POSITIVE, MISSING, FieldError, Name, NonNegative, Number, Positive, Section, integer, number, per_joint

DEFAULT_CONFIG = resources.config_path("paper.yaml")


class ConfigError(Exception):
    """A configuration that cannot be used; str() is the message shown to the user."""

    _MISSING = MISSING

    def __init__(self, source: str, path: str, expected: str, got: Any = MISSING):
        self.source, self.path, self.expected = source, path, expected
        where = f"{source}: {path}" if path else source
        msg = f"{where}: expected {expected}"
        if got is not MISSING:
            msg += f", got {_show(got)}"
        super().__init__(msg)


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


# ----------------------------------------------------------------------------------------------
# the sections rtexo owns


def _model_type():
    from rtexo import dynamics
    kinds = list(dynamics.settings_types().values())
    return kinds[0] if len(kinds) == 1 else Union[tuple(kinds)]


# the rigid-body model, by kind (rtexo/dynamics: paper2dof, urdf)
RobotModel = _model_type()


class RobotProperties(Section):
    """Sect. 4.1 constants satisfying Properties 2, 6, 7 and 8."""
    mu_m: Positive
    mu_M: Positive
    mu_Mi: per_joint(NonNegative)
    k_c: Positive                   # Assumption 3 divides by it
    k_ci: per_joint(NonNegative)
    f_m: Positive
    f_M: Positive
    f_Mi: per_joint(NonNegative)
    B_gi: per_joint(NonNegative)


class Robot(Section):
    name: Name
    model: RobotModel
    properties: RobotProperties


class Joint(Section):
    """One joint: its drive (a device name), T_i of (3) and the fault monitor's envelope."""
    name: Name
    drive: Name
    torque_limit: Positive
    position_limits: tuple[Number, Number]
    velocity_limit: Positive

    def __post_init__(self):
        lo, hi = self.position_limits
        if not lo < hi:
            raise FieldError("position_limits", "[lower, upper] with lower < upper", [lo, hi])


class Cycle(Section):
    dt: number(ge=1e-5, le=0.01)
    duration: number(gt=0, le=86400.0)

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))


class Impedance(Section):
    H_E: per_joint(Positive)
    D_E: per_joint(Positive)
    K_E: per_joint(Positive)
    B_ep: Positive
    B_ev: Positive
    B_ea: Positive


class Quality(Section):
    window_s: number(gt=0, le=10) = 0.25
    flat_rms_mV: NonNegative = 0.002
    clip_mV: Positive = 3.2
    clip_fraction: number(gt=0, le=1) = 0.02
    offset_mV: Positive = 0.5
    mains_hz: Positive = 50.0
    hum_fraction: number(gt=0, le=1) = 0.6


class Bus(Section):
    """The CAN bus and the master's services on it (SPEC section 4). ``bitrate`` and ``options``
    (any python-can keyword, e.g. data_bitrate and fd for CAN FD, or an adapter's own) are passed
    to can.Bus; ``sync_counter_overflow`` is written to the devices' 0x1019 (0: SYNC without a
    counter, else the counter runs 1..n); TIME (CiA 301, COB-ID 0x100) goes out before every
    ``time_every_cycles``-th SYNC, carrying that SYNC's network time."""
    interface: Name = "udp_loopback"
    channel: str = "239.74.163.2"
    bitrate: integer(ge=10_000, le=8_000_000) = 1_000_000
    options: dict[str, Any] = {}
    master_node_id: integer(ge=1, le=127) = 127
    heartbeat_period_s: number(gt=0, le=10) = 0.1
    sync_counter_overflow: integer(ge=0, le=240) = 240
    time_every_cycles: integer(ge=1, le=1_000_000) = 100
    boot_timeout_s: number(gt=0, le=600) = 2.0

    def __post_init__(self):
        if self.sync_counter_overflow == 1:
            raise FieldError("sync_counter_overflow", "0 (no counter) or 2..240 (CiA 301 0x1019)", 1)
        if "bitrate" in self.options or "channel" in self.options or "interface" in self.options:
            raise FieldError("options", "python-can keywords other than interface, channel and bitrate "
                             "(they have their own keys)", dict(self.options))


class Safety(Section):
    """The controller's fault monitor and state machine timing (SPEC section 6)."""
    stale_limit_s: number(gt=0, le=10) = 0.1
    emg_stale_limit_s: number(gt=0, le=10) = 0.1
    heartbeat_timeout_s: number(gt=0, le=10) = 0.25
    connect_timeout_s: number(gt=0, le=600) = 5.0
    enable_timeout_s: number(gt=0, le=60) = 1.0
    stop_hold_s: number(gt=0, le=10) = 0.2
    fault_linger_s: number(ge=0, le=10) = 0.2


class Timing(Section):
    """The realtime loop (SPEC section 5)."""
    collect_window_s: number(gt=0, lt=0.01) = 0.0006
    lockstep_timeout_s: number(gt=0, le=60) = 1.0
    sched_fifo_priority: integer(ge=0, le=99) = 80
    cpu_affinity: tuple[integer(ge=0, le=4095), ...] | None = None
    mlockall: bool = True
    spin_s: number(ge=0, lt=0.001) = 0.0001
    collect_spin: bool = True    # busy-poll the bus in the collect window (SCHED_FIFO only)
    # ... for at most this long after SYNC, then sleep in select(): a lower-priority process on
    # the same CPU (the plant of a rehearsal) is never starved of the time it needs to answer
    collect_spin_s: number(ge=0, lt=0.01) = 0.0003
    boot_budget_s: number(ge=0, le=60) = 0.3   # realtime: cycle 0 is this long after the boot begins


# ----------------------------------------------------------------------------------------------
# the sections plugins own, assembled from the registries


def _union(schemas: list[type]) -> Any:
    return schemas[0] if len(schemas) == 1 else Union[tuple(schemas)]


def _plugin_types():
    from rtexo import controllers, hardware, muscles, trajectories as trajectory
    ctrl = msgspec.defstruct("Controllers", [(name, Union[cls, None], None)
                                             for name, cls in controllers.settings_types().items()],
                             bases=(Section,), frozen=True, forbid_unknown_fields=True, kw_only=True)
    return (ctrl, _union(list(hardware.settings_types().values())), _union(list(muscles.settings_types().values())),
            _union(list(trajectory.settings_types().values())))


Controllers, Device, Muscle, Trajectory = _plugin_types()


class Emg(Section):
    sample_rate: Positive
    highpass_hz: number(ge=10, le=30)
    lowpass_hz: number(ge=2, le=10)
    M_e: per_joint(NonNegative)
    highpass_order: integer(ge=1, le=8) = 4
    lowpass_order: integer(ge=1, le=8) = 2
    L_e_ratio: number(gt=0, le=1) = 0.9
    quality: Quality = Quality()
    on_bad_channel: Literal["degrade", "fault"] = "degrade"
    muscles: tuple[Muscle, ...] = ()

    def __post_init__(self):
        nyquist = self.sample_rate / 2
        if self.highpass_hz >= nyquist or self.lowpass_hz >= nyquist:
            raise FieldError("sample_rate", "more than twice the filter cut-offs", self.sample_rate)
        if self.quality.mains_hz >= nyquist:
            raise FieldError("quality.mains_hz", f"less than half the sample rate ({self.sample_rate:g})",
                             self.quality.mains_hz)
        names = [m.name for m in self.muscles]
        if len(set(names)) != len(names):
            raise FieldError("muscles", "unique muscle names", names)


class Config(Section):
    robot: Robot
    joints: tuple[Joint, ...]
    devices: tuple[Device, ...]
    cycle: Cycle
    trajectory: Trajectory
    impedance: Impedance
    emg: Emg
    controllers: Controllers
    bus: Bus = Bus()
    safety: Safety = Safety()
    timing: Timing = Timing()
    plant: dict[str, Any] = {}     # the simulator's section, validated by sim_plant/config.py
    source: str = "<memory>"

    # -- the joints, stated once ------------------------------------------------------------
    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def torque_limits(self) -> tuple[float, ...]:
        return tuple(j.torque_limit for j in self.joints)

    @property
    def position_limits(self) -> tuple[tuple[float, float], ...]:
        return tuple(j.position_limits for j in self.joints)

    @property
    def velocity_limits(self) -> tuple[float, ...]:
        return tuple(j.velocity_limit for j in self.joints)

    def joint_index(self, name: str) -> int:
        return self.joint_names.index(name)

    def device(self, name: str):
        for d in self.devices:
            if d.name == name:
                return d
        raise KeyError(name)

    def replace(self, **changes) -> "Config":
        return msgspec.structs.replace(self, **changes)


# ----------------------------------------------------------------------------------------------
# loading


class _Loader(getattr(yaml, "CSafeLoader", yaml.SafeLoader)):
    """PyYAML's safe loader (its libyaml parser where the wheel has it: 10x faster, the same
    documents), reading 1e-3 and 1E+6 as numbers as YAML 1.2 does (YAML 1.1, which PyYAML
    follows, wants a dot: 1.0e-3), since people write constants that way."""


_Loader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                             |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                             |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                             |[-+]?\.(?:inf|Inf|INF)
                             |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def read_yaml(path: str | Path) -> Any:
    """The YAML document of ``path``; ConfigError for a missing, unreadable or malformed file."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(source, "", "an existing config file (no such file)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(source, "", f"a readable UTF-8 text file ({exc.__class__.__name__}: {exc})") from None
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 (a SafeLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(source, "", f"valid YAML ({problem}{where})") from None
    except ValueError as exc:       # e.g. an integer beyond Python's digit limit
        raise ConfigError(source, "", f"valid YAML ({exc})") from None


def load_config(path: str | Path | None = None) -> Config:
    """Read and validate a YAML config; raises ConfigError with file, key path and expectation."""
    path = Path(path) if path is not None else DEFAULT_CONFIG
    return config_from_dict(read_yaml(path), str(path))


def config_from_dict(raw: Any, source: str = "<memory>") -> Config:
    if isinstance(raw, dict) and "source" in raw:
        raise ConfigError(source, "source", "one of the known keys", "an unknown key")
    cfg = convert(raw, Config, source)
    cfg = msgspec.structs.replace(cfg, source=source)
    _check_numbers(cfg, source)
    _cross_checks(cfg)
    return cfg


def convert(raw: Any, cls: type, source: str, prefix: str = ""):
    """msgspec validation of ``raw`` into ``cls``, its errors turned into ConfigError."""
    try:
        return msgspec.convert(raw, cls, strict=True)
    except msgspec.ValidationError as exc:
        raise _config_error(exc, raw, cls, source, prefix) from None


_AT = re.compile(r"^(?P<what>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)
_TYPE_WORDS = {"float": "a number", "int": "an integer", "str": "a string", "bool": "true or false",
               "array": "a list", "object": "a mapping", "null": "null"}


def _config_error(exc: msgspec.ValidationError, raw: Any, cls: type, source: str, prefix: str) -> ConfigError:
    m = _AT.match(str(exc))
    what, path = m.group("what"), (m.group("path") or "")
    path = path[1:] if path.startswith(".") else path
    full = _join(prefix, path)
    cause = exc.__cause__
    if isinstance(cause, FieldError):
        sub = _join(full, cause.path)
        return ConfigError(source, sub, cause.expected, *(() if cause.got is ConfigError._MISSING else (cause.got,)))
    got = _lookup(raw, path)
    unknown = re.match(r"Object contains unknown field `(.+)`", what)
    if unknown:
        key = unknown.group(1)
        known = ", ".join(_known_keys(cls, path)) or "none"
        return ConfigError(source, _join(full, key), f"one of the known keys ({known})", "an unknown key")
    missing = re.match(r"Object missing required field `(.+)`", what)
    if missing:
        return ConfigError(source, _join(full, missing.group(1)), "this key to be present (it is required)")
    typed = re.match(r"Expected `([a-z]+)`(?: of length (\d+))?(?: (.*?))?(?:, got `[a-z]+`)?$", what)
    if typed:
        word = _TYPE_WORDS.get(typed.group(1), typed.group(1))
        if typed.group(2):
            word = f"a list of {typed.group(2)} items"
        if typed.group(3):
            word += " " + _bounds_text(typed.group(3))
        if typed.group(1) == "float" and isinstance(got, float) and not math.isfinite(got):
            word = "a finite number" + (" " + _bounds_text(typed.group(3)) if typed.group(3) else "")
        return ConfigError(source, full or "(top level)", word, got)
    invalid = re.match(r"Invalid (?:enum )?value (.+)$", what)
    if invalid:
        return ConfigError(source, full, "one of " + ", ".join(_choices(cls, path)) if _choices(cls, path)
                           else "a known value", got)
    return ConfigError(source, full or "(top level)", what[0].lower() + what[1:], got)


def _bounds_text(text: str) -> str:
    """msgspec's '>= 1e-09' / 'of length >= 1' phrases, kept readable."""
    return text.replace("`", "")


def _join(path: str, key: str) -> str:
    if not key:
        return path
    if not path:
        return key
    return f"{path}{key}" if key.startswith("[") else f"{path}.{key}"


_STEP = re.compile(r"\.?([^.\[\]]+)|\[(\d+)\]")


def _steps(path: str) -> list:
    return [int(i) if i else k for k, i in _STEP.findall(path)]


def _lookup(raw: Any, path: str) -> Any:
    node = raw
    for step in _steps(path):
        try:
            node = node[step]
        except (KeyError, IndexError, TypeError):
            return ConfigError._MISSING
    return node


def _type_at(cls: Any, path: str) -> Any:
    """The schema type at a path (for the known keys of an unknown-key error)."""
    node = cls
    for step in _steps(path):
        node = _strip(node)
        if isinstance(step, int):
            args = typing.get_args(node)
            node = args[0] if args else None
        elif isinstance(node, type) and issubclass(node, msgspec.Struct):
            node = typing.get_type_hints(node, include_extras=True).get(step)
        elif typing.get_origin(node) is Union:
            node = next((typing.get_type_hints(a, include_extras=True).get(step) for a in typing.get_args(node)
                         if isinstance(a, type) and issubclass(a, msgspec.Struct)
                         and step in a.__struct_fields__), None)
        else:
            return None
    return _strip(node)


def _strip(tp: Any) -> Any:
    while typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    if typing.get_origin(tp) is Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return _strip(args[0])
    return tp


def _known_keys(cls: Any, path: str) -> list[str]:
    tp = _type_at(cls, path)
    members = typing.get_args(tp) if typing.get_origin(tp) is Union else (tp,)
    keys: list[str] = []
    for m in members:
        if isinstance(m, type) and issubclass(m, msgspec.Struct):
            tag = m.__struct_config__.tag_field
            for k in ((tag,) if tag else ()) + m.__struct_fields__:
                if k not in keys and k != "source":
                    keys.append(k)
    return keys


def _choices(cls: Any, path: str) -> list[str]:
    parent, _, key = path.rpartition(".")
    tp = _type_at(cls, parent) if parent or key else cls
    members = typing.get_args(tp) if typing.get_origin(tp) is Union else (tp,)
    tags = [repr(m.__struct_config__.tag) for m in members
            if isinstance(m, type) and issubclass(m, msgspec.Struct) and m.__struct_config__.tag_field == key]
    if tags:
        return tags
    leaf = _type_at(cls, path)
    if typing.get_origin(leaf) is Literal:
        return [repr(c) for c in typing.get_args(leaf)]
    return []


def _check_numbers(cfg: Config, source: str) -> None:
    """Denormal-small numbers (0 < |x| < 1e-9) pass a field's sign yet overflow what is derived
    from them (1 / x); the schema's bounds cannot say "0 or at least 1e-9"."""
    def walk(node, path):
        if isinstance(node, msgspec.Struct):
            for name in node.__struct_fields__:
                if name != "source":
                    walk(getattr(node, name), _join(path, name))
        elif isinstance(node, tuple):
            for i, v in enumerate(node):
                walk(v, f"{path}[{i}]")
        elif isinstance(node, float) and 0.0 < abs(node) < MIN_POSITIVE:
            raise ConfigError(source, path, f"0 or a magnitude >= {MIN_POSITIVE:g}", node)
    walk(cfg, "")


def per_joint_fields(node: Any, path: str = ""):
    """(key path, value) of every per-joint list under ``node`` (plugin sections included)."""
    if not isinstance(node, msgspec.Struct):
        return
    per_joint = _per_joint_names(type(node))
    for name in node.__struct_fields__:
        value = getattr(node, name)
        sub = _join(path, name)
        if name in per_joint:
            yield sub, value
        elif isinstance(value, msgspec.Struct):
            yield from per_joint_fields(value, sub)
        elif isinstance(value, tuple):
            for i, v in enumerate(value):
                yield from per_joint_fields(v, f"{sub}[{i}]")


@functools.lru_cache(maxsize=None)
def _per_joint_names(cls: type) -> frozenset:
    """The per-joint fields of a section type (its type hints, resolved once per type)."""
    hints = typing.get_type_hints(cls, include_extras=True)
    return frozenset(name for name in cls.__struct_fields__ if _is_per_joint(hints.get(name)))


def _is_per_joint(tp: Any) -> bool:
    while True:
        if typing.get_origin(tp) is typing.Annotated:
            if any(getattr(m, "extra", None) and m.extra.get("per_joint") for m in tp.__metadata__):
                return True
            tp = typing.get_args(tp)[0]
        elif typing.get_origin(tp) is Union:
            return any(_is_per_joint(a) for a in typing.get_args(tp) if a is not type(None))
        else:
            return False


def _cross_checks(cfg: Config) -> None:
    """Relations across sections that no single section can check."""
    src, n = cfg.source, cfg.n_joints
    if n == 0:
        raise ConfigError(src, "joints", "at least one joint", [])
    names = cfg.joint_names
    if len(set(names)) != n:
        raise ConfigError(src, "joints", "unique joint names", list(names))
    for path, value in per_joint_fields(cfg):
        if value is not None and len(value) != n:
            raise ConfigError(src, path, f"a list of {n} items, one per joint in joints ({', '.join(names)})",
                              list(value))
    from rtexo import hardware
    devices = {}
    for i, d in enumerate(cfg.devices):
        if d.name in devices:
            raise ConfigError(src, f"devices[{i}].name", "a device name used once", d.name)
        if any(o.node_id == d.node_id for o in cfg.devices[:i]):
            raise ConfigError(src, f"devices[{i}].node_id", "a node id used by one device only", d.node_id)
        devices[d.name] = d
        n_sync = cfg.bus.sync_counter_overflow
        for t, pdo in enumerate(getattr(d, "tpdo", ())):
            # every n-th SYNC from its first SYNC in operational (sync_start 0), or from the SYNC
            # whose counter is sync_start: the master follows the device's count either way
            # (rtexo/hardware/canopen.py, Tpdo)
            if pdo.transmission > 1 and pdo.sync_start and not (n_sync and n_sync % pdo.transmission == 0 and
                                                                pdo.sync_start <= n_sync):
                raise ConfigError(src, f"devices[{i}].tpdo[{t}]", "for a TPDO sent every n-th SYNC (n > 1) from a "
                                  "sync_start: a SYNC counter (bus.sync_counter_overflow a multiple of n) and a "
                                  "sync_start in 1..sync_counter_overflow (or sync_start 0: from the first SYNC)",
                                  {"transmission": pdo.transmission, "sync_start": pdo.sync_start,
                                   "sync_counter_overflow": n_sync})
    for i, j in enumerate(cfg.joints):
        d = devices.get(j.drive)
        if d is None or hardware.role(d) != "drive":
            drives = [x.name for x in cfg.devices if hardware.role(x) == "drive"]
            raise ConfigError(src, f"joints[{i}].drive", f"the name of a drive in devices ({', '.join(drives)})",
                              j.drive)
        if any(o.drive == j.drive for o in cfg.joints[:i]):
            raise ConfigError(src, f"joints[{i}].drive", "a drive that moves one joint only", j.drive)
    muscles = [m.name for m in cfg.emg.muscles]
    for i, m in enumerate(cfg.emg.muscles):
        if not m.moment_arms:
            raise ConfigError(src, f"emg.muscles[{i}].moment_arms", "the moment arm of at least one joint", {})
        for joint in m.moment_arms:
            if joint not in names:
                raise ConfigError(src, f"emg.muscles[{i}].moment_arms.{joint}",
                                  f"a joint name ({', '.join(names)})", joint)
    amplifiers = [(i, d) for i, d in enumerate(cfg.devices) if hardware.role(d) == "emg"]
    if muscles and not amplifiers:
        raise ConfigError(src, "devices", "an EMG amplifier (kind: emg_amplifier) for the muscles in emg.muscles")
    if len(amplifiers) > 1:
        raise ConfigError(src, f"devices[{amplifiers[1][0]}]", "one EMG amplifier (the estimator reads one)",
                          amplifiers[1][1].name)
    for i, d in amplifiers:
        for c, ch in enumerate(d.channels):
            if ch not in muscles:
                raise ConfigError(src, f"devices[{i}].channels[{c}]",
                                  f"a muscle name from emg.muscles ({', '.join(muscles) or 'none configured'})", ch)
    on_channels = [ch for _, d in amplifiers for ch in d.channels]
    for i, m in enumerate(cfg.emg.muscles):
        if on_channels.count(m.name) != 1:
            raise ConfigError(src, f"emg.muscles[{i}].name", "a muscle on one channel of an EMG amplifier "
                              "(devices[].channels)", m.name)
    trajectory_n = getattr(cfg.trajectory, "n_joints", None)
    if trajectory_n is not None and trajectory_n != n:
        raise ConfigError(src, "trajectory.kind", f"a reference for {n} joints", cfg.trajectory.tag)


def json_schema() -> dict:
    """The JSON Schema (draft 2020-12) of a whole config file, the plant's section included when
    the simulator is installed: editors validate YAML against it (docs/configuration.md)."""
    types = [Config]
    try:
        from sim_plant.config import PlantSection
        types.append(PlantSection)
    except ImportError:           # a controller-only install: the plant's section stays free-form
        PlantSection = None
    _, components = msgspec.json.schema_components(types, ref_template="#/$defs/{name}")
    config = components["Config"]
    config["properties"].pop("source", None)
    if PlantSection is not None:
        config["properties"]["plant"] = {"$ref": "#/$defs/PlantSection"}
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": "rtexo configuration",
            "$ref": "#/$defs/Config", "$defs": components}
