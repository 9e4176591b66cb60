"""Scenarios and conditions: ROS 2 parameter files applied on top of each node's own.

A node's parameter files, in the order every tool layers them (``fjrc-run``, ``fjrc-report``,
:meth:`fjrc_controller.experiment.closed_loop.ClosedLoop.from_files`): its own files of
``config/``, then the condition's, then the scenario's, then the run's own; a later file wins.

A condition (``config/conditions/``) says how the plant is measured and driven and what the
controller knows of that: encoders, drive velocity estimates, friction, actuation delay
(``fjrc_sim``) and the controller parameters that go with them (``fjrc_controller``). ``ideal``
changes nothing. Layered before the scenario, a condition composes with any scenario.

A scenario (``config/scenarios/``) names the plant's scale factors (``fjrc_sim``), the law
(``fjrc_controller``) and, if it wants, trajectory parameters (``fjrc_trajectory``). A run adds
its own file (law from the command line, bag path, duration) last, so it wins.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from fjrc_msgs_bridge.parameters import ParameterError, config_dir, load_parameter_files

NODE_NAMES = ("fjrc_recorder", "fjrc_sim", "fjrc_trajectory", "fjrc_controller")
CONDITION_NODE_NAMES = ("fjrc_sim", "fjrc_controller")  # the blocks a condition file may have
IDEAL = "ideal"  # the default condition: exact states, no friction beyond D, no delay

SETTLE_AFTER_REFERENCE_S = 1.0  # s: a run goes on this long after its reference ends (fjrc-run, fjrc-sweep)


def scenario_dir() -> Path:
    return config_dir() / "scenarios"


def available_scenarios() -> list[str]:
    return sorted(p.stem for p in scenario_dir().glob("*.yaml"))


def condition_dir() -> Path:
    return config_dir() / "conditions"


def available_conditions() -> list[str]:
    return sorted(p.stem for p in condition_dir().glob("*.yaml"))


def _parameter_file(kind: str, name_or_path: str | Path, directory: Path, available: list[str]):
    """(path, document) of a scenario's or a condition's file: a name of ``directory`` or a path;
    refused, naming the available ones, if there is no such file, and if it is not a mapping."""
    path = Path(name_or_path)
    if not path.suffix:
        path = directory / f"{name_or_path}.yaml"
    if not path.is_file():
        raise ParameterError(
            f"no {kind} {str(name_or_path)!r}: expected {path} (available: {', '.join(available)})"
        )
    document = yaml.safe_load(path.read_text()) or {}
    if not isinstance(document, dict):
        raise ParameterError(f"{kind} {path}: not a mapping of node names")
    return path, document


def run_subdir(scenario: str, law: str, condition: str = IDEAL) -> Path:
    """Where a run of ``scenario`` with ``law`` under ``condition`` goes, under a runs directory:
    ``<scenario>_<law>`` for the ideal condition, ``<condition>/<scenario>_<law>`` for any other."""
    name = Path(f"{scenario}_{law}")
    return name if condition == IDEAL else Path(condition) / name


@dataclass(frozen=True)
class Scenario:
    name: str
    path: Path
    law: str

    @classmethod
    def load(cls, name_or_path: str) -> "Scenario":
        path, document = _parameter_file("scenario", name_or_path, scenario_dir(), available_scenarios())
        unknown = sorted(set(document) - set(NODE_NAMES))
        if unknown:
            raise ParameterError(
                f"scenario {path}: unknown node block(s) {unknown}; known: {list(NODE_NAMES)}"
            )
        law = (document.get("fjrc_controller", {}) or {}).get("ros__parameters", {}).get("law", "ct_hinf")
        return cls(name=path.stem, path=path, law=law)


@dataclass(frozen=True)
class Condition:
    name: str
    path: Path

    @classmethod
    def load(cls, name_or_path: str | Path) -> "Condition":
        """A condition by name (``config/conditions/<name>.yaml``) or by path; refused, naming the
        available ones, if there is no such file, and if it has blocks for other nodes than
        :data:`CONDITION_NODE_NAMES` or a block without ``ros__parameters``."""
        path, document = _parameter_file("condition", name_or_path, condition_dir(), available_conditions())
        unknown = sorted(str(key) for key in set(document) - set(CONDITION_NODE_NAMES))
        if unknown:
            raise ParameterError(
                f"condition {path}: unknown node block(s) {unknown}; known: {list(CONDITION_NODE_NAMES)}"
            )
        for node, block in document.items():
            if not isinstance(block, dict) or "ros__parameters" not in block:
                raise ParameterError(f"condition {path}: block '{node}' has no 'ros__parameters'")
        return cls(name=path.stem, path=path)

    def parameters(self, node: str) -> dict[str, Any]:
        """The flat parameters this condition sets for ``node`` (empty if none)."""
        return load_parameter_files([self.path], node)
