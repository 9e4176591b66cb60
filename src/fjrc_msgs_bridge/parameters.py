"""ROS 2 parameter files read without rclpy, and the validation every node shares.

A node gets its parameters from rclpy; tests, the offline synthesis and the benchmarks
read the same YAML files through :func:`load_parameter_files`. Both paths hand a flat
``{"dotted.name": value}`` mapping to the same ``from_parameters`` constructors, so a
bad value is rejected the same way, with the offending key named, wherever it comes from.
"""

from __future__ import annotations

import array
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml


class ParameterError(ValueError):
    """A parameter is missing, of the wrong type, or outside its valid range."""


def config_dir() -> Path:
    """Directory holding the project's YAML files (``$FJRC_CONFIG_DIR`` overrides)."""
    override = os.environ.get("FJRC_CONFIG_DIR")
    if override:
        return Path(override)
    return Path(__file__).resolve().parents[2] / "config"


def flatten(tree: Mapping[str, Any], prefix: str = "", out: dict[str, Any] | None = None) -> dict[str, Any]:
    """A nested mapping as ``{"dotted.name": value}`` (into ``out`` if given), as rcl names parameters."""
    out = {} if out is None else out
    for key, value in tree.items():
        name = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, Mapping):
            flatten(value, name, out)
        else:
            out[name] = value
    return out


def nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    """Flat dotted parameter names as the nested mapping a parameter file writes (:func:`flatten`'s
    inverse); a name that is both a value and a group is a ParameterError."""
    tree: dict[str, Any] = {}
    for name, value in flat.items():
        *parents, leaf = name.split(".")
        node = tree
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ParameterError(f"parameter {name!r}: {part!r} is a value and a group")
        node[leaf] = value
    return tree


def load_parameter_files(paths: Iterable[str | os.PathLike], node_name: str) -> dict[str, Any]:
    """Merge ROS 2 ``--params-file`` YAML files the way rcl applies them to one node.

    Blocks for ``/**`` and for ``node_name`` (with or without a leading slash) apply;
    later files override earlier ones. Returns flat dotted parameter names.
    """
    params: dict[str, Any] = {}
    for path in paths:
        path = Path(path)
        try:
            document = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as error:
            raise ParameterError(f"cannot read parameter file {path}: {error}") from error
        if not isinstance(document, Mapping):
            raise ParameterError(f"parameter file {path} is not a mapping of node names")
        for node_key, block in document.items():
            if str(node_key).lstrip("/") not in ("**", node_name):
                continue
            if not isinstance(block, Mapping) or "ros__parameters" not in block:
                raise ParameterError(f"{path}: block '{node_key}' has no 'ros__parameters'")
            flatten(block["ros__parameters"] or {}, "", params)
    return params


# Where a node's threads run (fjrc_msgs_bridge.runtime.scheduling.ThreadPlacement): read by the nodes
# themselves, so the simulator's core configuration lets them pass
THREAD_PLACEMENT_KEYS = ("cpu_affinity", "batch_scheduling")


class ParameterReader:
    """Typed, checked access to a flat parameter mapping; remembers what was read.

    ``reject_unknown()`` then names any parameter nobody asked for, which is how a
    misspelt key in a YAML file is caught at start-up instead of being silently ignored.
    """

    def __init__(self, params: Mapping[str, Any], source: str = "parameters") -> None:
        self._params = dict(params)
        self._source = source
        self._used: set[str] = set()

    def _get(self, name: str, default: Any) -> Any:
        self._used.add(name)
        if name in self._params:
            value = self._params[name]
            # rclpy hands array parameters set at run time over as array.array
            return value.tolist() if isinstance(value, array.array) else value
        if default is not None:
            return default
        raise ParameterError(f"{self._source}: missing parameter '{name}'")

    def has(self, name: str) -> bool:
        return name in self._params

    def string(self, name: str, default: str | None = None, choices: Iterable[str] | None = None) -> str:
        value = self._get(name, default)
        if not isinstance(value, str):
            raise ParameterError(f"{self._source}: '{name}' must be a string, got {value!r}")
        if choices is not None and value not in set(choices):
            raise ParameterError(
                f"{self._source}: '{name}' must be one of {sorted(choices)}, got {value!r}"
            )
        return value

    def boolean(self, name: str, default: bool | None = None) -> bool:
        value = self._get(name, default)
        if not isinstance(value, bool):
            raise ParameterError(f"{self._source}: '{name}' must be true or false, got {value!r}")
        return value

    def integer(
        self, name: str, default: int | None = None, minimum: int | None = None, maximum: int | None = None
    ) -> int:
        value = self._get(name, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterError(f"{self._source}: '{name}' must be an integer, got {value!r}")
        if minimum is not None and value < minimum:
            raise ParameterError(f"{self._source}: '{name}' must be >= {minimum}, got {value}")
        if maximum is not None and value > maximum:
            raise ParameterError(f"{self._source}: '{name}' must be <= {maximum}, got {value}")
        return value

    def number(
        self,
        name: str,
        default: float | None = None,
        *,
        positive: bool = False,
        non_negative: bool = False,
    ) -> float:
        value = self._get(name, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{self._source}: '{name}' must be a number, got {value!r}")
        return float(_check_range(name, np.array([float(value)]), positive, non_negative, self._source)[0])

    def vector(
        self,
        name: str,
        size: int,
        default: Iterable[float] | None = None,
        *,
        positive: bool = False,
        non_negative: bool = False,
    ) -> np.ndarray:
        """A list of ``size`` numbers; a single number is broadcast to all entries."""
        value = self._get(name, None if default is None else list(default))
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value] * size
        if not isinstance(value, (list, tuple)) or any(
            isinstance(v, bool) or not isinstance(v, (int, float)) for v in value
        ):
            raise ParameterError(f"{self._source}: '{name}' must be a list of numbers, got {value!r}")
        if len(value) != size:
            raise ParameterError(
                f"{self._source}: '{name}' must have {size} entries, got {len(value)}"
            )
        return _check_range(name, np.array(value, dtype=float), positive, non_negative, self._source)

    def strings(self, name: str, size: int, default: Iterable[str] | None = None) -> list[str]:
        value = self._get(name, None if default is None else list(default))
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ParameterError(f"{self._source}: '{name}' must be a list of strings, got {value!r}")
        if len(value) != size:
            raise ParameterError(f"{self._source}: '{name}' must have {size} entries, got {len(value)}")
        if len(set(value)) != size:
            raise ParameterError(f"{self._source}: '{name}' has duplicate entries: {value!r}")
        return list(value)

    def string_list(self, name: str, default: Iterable[str] | None = None) -> list[str]:
        """A list of strings of any length (an empty list in YAML is read as such)."""
        value = self._get(name, None if default is None else list(default))
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ParameterError(f"{self._source}: '{name}' must be a list of strings, got {value!r}")
        return list(value)

    def integer_list(self, name: str, choices: Iterable[int]) -> list[int]:
        """A non-empty list of distinct integers, each one of ``choices``."""
        value = self._get(name, None)
        allowed = sorted(set(choices))
        if (
            not isinstance(value, (list, tuple))
            or not value
            or any(isinstance(v, bool) or not isinstance(v, int) for v in value)
        ):
            raise ParameterError(
                f"{self._source}: '{name}' must be a non-empty list of integers, got {value!r}"
            )
        outside = sorted(set(value) - set(allowed))
        if outside or len(set(value)) != len(value):
            raise ParameterError(
                f"{self._source}: '{name}' must list distinct values of {allowed}, got {list(value)!r}"
            )
        return list(value)

    def reject_unknown(self, allowed_prefixes: Iterable[str] = ()) -> None:
        prefixes = tuple(allowed_prefixes) + ("use_sim_time", "qos_overrides", "start_type_description_service")
        unknown = sorted(
            name for name in self._params if name not in self._used and not name.startswith(prefixes)
        )
        if unknown:
            raise ParameterError(f"{self._source}: unknown parameter(s) {', '.join(unknown)}")


def _check_range(name: str, values: np.ndarray, positive: bool, non_negative: bool, source: str) -> np.ndarray:
    if not np.all(np.isfinite(values)):
        raise ParameterError(f"{source}: '{name}' must be finite, got {values.tolist()}")
    if positive and not np.all(values > 0.0):
        raise ParameterError(f"{source}: '{name}' must be > 0, got {values.tolist()}")
    if non_negative and not np.all(values >= 0.0):
        raise ParameterError(f"{source}: '{name}' must be >= 0, got {values.tolist()}")
    return values
