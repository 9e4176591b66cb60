"""ros2msg schema text and RIHS01 type hashes for recorded message types.

rosbag2 stores, per channel, the type's ``.msg`` text followed by the text of every type
it depends on (each after a line of 80 ``=`` and ``MSG: pkg/Name``). The message wheels
install the ``.msg`` and type-description ``.json`` files under ``<prefix>/share``.
"""

from __future__ import annotations

import importlib
import json
import re
import sys
from functools import lru_cache
from pathlib import Path

_SEPARATOR = "=" * 80


def _share_file(type_name: str, suffix: str) -> Path:
    package, kind, name = _split(type_name)
    for prefix in (Path(sys.prefix), Path(sys.base_prefix)):
        path = prefix / "share" / package / kind / f"{name}{suffix}"
        if path.is_file():
            return path
    raise FileNotFoundError(f"no {suffix} definition for {type_name} under {sys.prefix}/share")


def _split(type_name: str) -> tuple[str, str, str]:
    parts = type_name.split("/")
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise ValueError(f"not a ROS type name: {type_name!r}")


def message_class(type_name: str) -> type:
    """``sensor_msgs/msg/JointState`` -> the rclpy message class."""
    package, kind, name = _split(type_name)
    return getattr(importlib.import_module(f"{package}.{kind}"), name)


def _nested_types(type_name: str) -> list[str]:
    fields = message_class(type_name).get_fields_and_field_types()
    nested = []
    for field_type in fields.values():
        base = re.sub(r"^sequence<(.+?)(, \d+)?>$", r"\1", field_type)
        base = re.sub(r"\[\d*\]$", "", base)
        if "/" in base:
            package, name = base.split("/")
            nested.append(f"{package}/msg/{name}")
    return nested


@lru_cache(maxsize=None)
def ros2msg_schema(type_name: str) -> str:
    """The concatenated ``.msg`` text rosbag2 writes as an MCAP ``ros2msg`` schema."""
    parts = [_share_file(type_name, ".msg").read_text()]
    seen = {type_name}
    pending = _nested_types(type_name)
    while pending:
        dependency = pending.pop(0)
        if dependency in seen:
            continue
        seen.add(dependency)
        package, _, name = _split(dependency)
        parts.append(f"{_SEPARATOR}\nMSG: {package}/{name}\n{_share_file(dependency, '.msg').read_text()}")
        pending.extend(_nested_types(dependency))
    return "\n".join(parts)


@lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """RIHS01 hash of the type, as ``ros2 bag`` records it."""
    description = json.loads(_share_file(type_name, ".json").read_text())
    for entry in description["type_hashes"]:
        if entry["type_name"] == type_name:
            return entry["hash_string"]
    raise KeyError(f"{type_name} has no type hash in its description")
