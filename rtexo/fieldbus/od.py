"""Object dictionaries from EDS/DCF files (CiA 306), parsed by the ``canopen`` package.

``packaged_eds(name)`` is the one place that knows where the shipped EDS files live;
``load_od(path, node_id)`` turns an EDS into a ``canopen.objectdictionary.ObjectDictionary``
with ``$NODEID`` resolved, or raises a one-line ``FieldbusConfigError``.
"""
from __future__ import annotations

import configparser
import functools
import logging
from pathlib import Path

from canopen.objectdictionary import ObjectDictionary, ObjectDictionaryError, datatypes, import_od

from rtexo import resources
from rtexo.fieldbus import cia301

EDS_DIR = resources.config_path("eds")

# objects every CiA 301 device has (CiA 301: device type, error register, identity)
MANDATORY_OBJECTS = (0x1000, 0x1001, 0x1018)

# struct format of each fixed-size, byte-aligned CiA 301 data type (CiA 301 7.1)
STRUCT_FORMAT = {
    datatypes.INTEGER8: "b", datatypes.INTEGER16: "h", datatypes.INTEGER32: "i",
    datatypes.INTEGER64: "q",
    datatypes.UNSIGNED8: "B", datatypes.UNSIGNED16: "H", datatypes.UNSIGNED32: "I",
    datatypes.UNSIGNED64: "Q",
    datatypes.REAL32: "f", datatypes.REAL64: "d",
}

DATA_TYPE_NAME = {
    datatypes.BOOLEAN: "BOOLEAN", datatypes.INTEGER8: "INTEGER8", datatypes.INTEGER16: "INTEGER16",
    datatypes.INTEGER24: "INTEGER24", datatypes.INTEGER32: "INTEGER32",
    datatypes.INTEGER64: "INTEGER64", datatypes.UNSIGNED8: "UNSIGNED8",
    datatypes.UNSIGNED16: "UNSIGNED16", datatypes.UNSIGNED24: "UNSIGNED24",
    datatypes.UNSIGNED32: "UNSIGNED32", datatypes.UNSIGNED64: "UNSIGNED64",
    datatypes.REAL32: "REAL32", datatypes.REAL64: "REAL64",
    datatypes.VISIBLE_STRING: "VISIBLE_STRING", datatypes.OCTET_STRING: "OCTET_STRING",
    datatypes.UNICODE_STRING: "UNICODE_STRING", datatypes.DOMAIN: "DOMAIN",
}


class FieldbusConfigError(ValueError):
    """A device description or mapping that cannot be used; the message is one line."""


def packaged_eds(name: str) -> Path:
    """The path of an EDS shipped with rtexo, by file name (``.eds`` may be left out)."""
    file = name if name.lower().endswith((".eds", ".dcf")) else f"{name}.eds"
    path = EDS_DIR / file
    if not path.is_file():
        have = ", ".join(sorted(p.name for p in EDS_DIR.glob("*.eds"))) or "none"
        raise FieldbusConfigError(f"EDS {name!r} is not shipped in {EDS_DIR} (have: {have})")
    return path


def load_od(eds: str | Path, node_id: int) -> ObjectDictionary:
    """Parse an EDS or DCF for the device at ``node_id`` (``$NODEID`` in COB-IDs resolved).

    The result is shared between callers that load the same unchanged file for the same node id
    (a process builds the master's and the devices' view of each device from it, and parsing an
    EDS costs tens of ms): treat it as read-only, a description. Devices keep their values apart
    (sim_plant/canopen_device.py), the master its plan."""
    path = Path(eds)
    if not cia301.NODE_ID_MIN <= node_id <= cia301.NODE_ID_MAX:
        raise FieldbusConfigError(f"{path}: node id {node_id} is outside 1..127")
    if not path.is_file():
        raise FieldbusConfigError(f"{path}: no such EDS file")
    if path.suffix.lower() not in (".eds", ".dcf"):
        raise FieldbusConfigError(f"{path}: not an EDS/DCF file (expected a .eds or .dcf name)")
    stat = path.stat()
    return _parse(str(path.resolve()), stat.st_mtime_ns, stat.st_size, node_id, str(path))


@functools.lru_cache(maxsize=64)
def _parse(resolved: str, mtime_ns: int, size: int, node_id: int, shown: str) -> ObjectDictionary:
    path = Path(shown)
    # canopen logs (not raises) a missing [DeviceInfo]; we check what we need ourselves
    log = logging.getLogger("canopen.objectdictionary.eds")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        od = import_od(str(path), node_id)
    except (configparser.Error, ObjectDictionaryError, KeyError, ValueError, UnicodeDecodeError) as e:
        reason = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise FieldbusConfigError(f"{path}: not a valid EDS ({reason})") from None
    finally:
        log.setLevel(level)
    missing = [f"0x{i:04X}" for i in MANDATORY_OBJECTS if i not in od]
    if missing:
        raise FieldbusConfigError(f"{path}: not a CANopen EDS (lacks mandatory object {', '.join(missing)})")
    return od


def data_type_name(data_type: int | None) -> str:
    return DATA_TYPE_NAME.get(data_type, f"0x{data_type or 0:04X}")
