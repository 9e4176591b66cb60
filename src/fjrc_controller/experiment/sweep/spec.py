"""A sweep's spec (``config/sweeps/*.yaml``), read and validated: every bad key named.

A spec is a YAML mapping::

    laws: [ct_hinf, ct_rigid]      # built-in laws, or a law class of one's own as package.module:Class
    conditions: [ideal]            # optional, [ideal] by default (the only condition a sweep runs)
    scenario: nominal              # optional: the plant and law files runs start from (config/scenarios/)
    sampler: sobol                 # sobol (default) | lhs (scipy.stats.qmc, scrambled) | grid
    samples: 1000                  # sobol and lhs; a grid has the product of its points
    seed: 1                        # sobol and lhs (optional for a grid, stored with every row)
    duration_s: 10.8               # optional: sim seconds per run; default as fjrc-run, the reference's
                                   # start delay + its duration + 1 s
    certificate_metrics: true      # optional: the L2 ratio and certified share of ct_hinf runs
    parameters:                    # what varies (names: fjrc_controller.experiment.sweep.variables)
      link_mass_scale.link_2: {distribution: uniform, low: 0.7, high: 1.3}
      stiffness_scale.joint_5: {distribution: normal, mean: 1.0, std: 0.1, low: 0.7, high: 1.3}
      path_speed_scale: {distribution: log_uniform, low: 0.5, high: 2.0}
      # grid: points per parameter, evenly spaced over [low, high] (log-spaced for log_uniform)
    overrides:                     # optional, flat dotted node parameters applied to every run
      simulator: {substeps: 4}
      controller: {ct_hinf.lambda1_per_s: 50.0}
      trajectory: {start_delay_s: 0.1}

A ``normal`` is truncated to its bounds (not clipped: clipping would pile the tails' mass onto
the bounds and give many plants exactly at them). Parameters may also be nested
(``link_mass_scale: {link_2: {...}}``). Overrides are checked at load against the nodes' own
parameters (a key they do not have is refused, a bad value named as the node would).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.special import ndtr, ndtri

from fjrc_controller.control.gains import LAW_NAMES, ControllerGains, is_law_class
from fjrc_controller.control.laws import load_law_class
from fjrc_controller.control.supervisor import SupervisorConfig
from fjrc_controller.experiment.closed_loop import (
    CONTROLLER_NODE,
    controller_parameters,
    scenario_files,
    sim_parameters,
)
from fjrc_controller.experiment.scenario import Scenario
from fjrc_controller.experiment.sweep.variables import Catalogue
from fjrc_controller.trajectory.planner import NODE_NAME as TRAJECTORY_NODE
from fjrc_controller.trajectory.planner import PREFIX, TrajectorySettings
from fjrc_msgs_bridge.parameters import (
    ParameterError,
    ParameterReader,
    config_dir,
    flatten,
    load_parameter_files,
)
from fjrc_sim.robot import FlexibleJointRobot, RobotDescription
from fjrc_sim.simulator import read_configuration

SAMPLERS = ("sobol", "lhs", "grid")
DISTRIBUTIONS = ("uniform", "normal", "log_uniform")
CONDITIONS = ("ideal",)
# conditions of config/conditions/ that a sweep does not run: refused with where to run them
PLANNED_CONDITIONS = {
    "practical": "sweeps run the ideal condition only; fjrc-report --conditions practical runs this one"
}
OVERRIDE_NODES = ("simulator", "controller", "trajectory")
TOP_LEVEL = (
    "laws",
    "conditions",
    "scenario",
    "sampler",
    "samples",
    "seed",
    "duration_s",
    "certificate_metrics",
    "parameters",
    "overrides",
)


def sweeps_dir() -> Path:
    return config_dir() / "sweeps"


@dataclass(frozen=True)
class Distribution:
    """How one parameter is drawn: from a point u of the unit interval, or on a grid."""

    kind: str  # one of DISTRIBUTIONS
    low: float
    high: float
    mean: float | None = None  # normal
    std: float | None = None  # normal
    points: int | None = None  # grid

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        """Values for points ``u`` in [0, 1) (inverse CDF), each in [low, high]."""
        u = np.asarray(u, dtype=float)
        if self.kind == "uniform":
            values = self.low + u * (self.high - self.low)
        elif self.kind == "log_uniform":
            values = np.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        else:
            a, b = ndtr((self.low - self.mean) / self.std), ndtr((self.high - self.mean) / self.std)
            values = self.mean + self.std * ndtri(a + u * (b - a))
        return np.clip(values, self.low, self.high)  # the last bit of rounding

    def grid(self) -> np.ndarray:
        """``points`` values from low to high, both included (log-spaced for log_uniform), to 12
        significant digits: 0.8, not the 0.7999999999999999 of linspace, the value a scenario writes."""
        spaced = np.geomspace if self.kind == "log_uniform" else np.linspace
        return np.array([float(f"{value:.12g}") for value in spaced(self.low, self.high, self.points)])


@dataclass(frozen=True)
class SweepSpec:
    """A validated spec (module docstring). ``parameters`` by canonical name, in the file's order."""

    name: str
    laws: tuple[str, ...]
    conditions: tuple[str, ...]
    scenario: str
    sampler: str
    samples: int
    seed: int
    parameters: dict[str, Distribution]
    duration_s: float | None
    certificate_metrics: bool
    simulator_overrides: dict[str, Any] = field(default_factory=dict)
    controller_overrides: dict[str, Any] = field(default_factory=dict)
    trajectory_overrides: dict[str, Any] = field(default_factory=dict)
    document: dict[str, Any] = field(default_factory=dict)  # the YAML as read, stored with the results

    @property
    def digest(self) -> str:
        """A hash of what the spec says (not of its comments): a resumed sweep must have the same."""
        text = json.dumps(self.document, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def runs(self) -> int:
        return self.samples * len(self.conditions) * len(self.laws)


def load_spec(path_or_name: str | Path) -> SweepSpec:
    """The spec at ``path_or_name`` (a path, or the name of a file of ``config/sweeps/``)."""
    path = Path(path_or_name)
    if not path.suffix:
        path = sweeps_dir() / f"{path_or_name}.yaml"
    if not path.is_file():
        available = ", ".join(sorted(p.stem for p in sweeps_dir().glob("*.yaml")))
        raise ParameterError(f"no sweep spec {str(path_or_name)!r}: expected {path} (shipped: {available})")
    try:
        document = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as error:
        raise ParameterError(f"cannot read sweep spec {path}: {error}") from error
    return spec_from_document(document, name=path.stem, source=f"sweep spec {path}")


def spec_from_document(document: Any, *, name: str = "sweep", source: str = "sweep spec") -> SweepSpec:
    """A spec from its YAML mapping (module docstring); a ParameterError names what is wrong."""
    if not isinstance(document, Mapping):
        raise ParameterError(f"{source}: must be a mapping of {', '.join(TOP_LEVEL)}")
    document = dict(document)
    unknown = sorted(str(key) for key in document if key not in TOP_LEVEL)
    if unknown:
        raise ParameterError(f"{source}: unknown key(s) {', '.join(unknown)}; known: {', '.join(TOP_LEVEL)}")
    scalars = {key: value for key, value in document.items() if key not in ("parameters", "overrides")}
    read = ParameterReader(scalars, source)
    laws = _laws(read, source)
    conditions = _conditions(read, source)
    scenario = read.string("scenario", default="nominal")
    try:
        Scenario.load(scenario)
    except ParameterError as error:
        raise ParameterError(f"{source}: 'scenario': {error}") from error
    sampler = read.string("sampler", default="sobol", choices=SAMPLERS)
    grid = sampler == "grid"
    if grid and "samples" in scalars:
        raise ParameterError(f"{source}: 'samples': a grid has the product of its points; remove it")
    samples = 0 if grid else read.integer("samples", minimum=1)
    seed = read.integer("seed", default=0, minimum=0) if grid else read.integer("seed", minimum=0)
    duration_s = read.number("duration_s", positive=True) if "duration_s" in scalars else None
    certificate = read.boolean("certificate_metrics", default=True)
    nominal = FlexibleJointRobot.build(
        RobotDescription.from_parameters(load_parameter_files([config_dir() / "robot.yaml"], "fjrc_sweep"))
    )
    parameters = _parameters(document.get("parameters"), Catalogue(nominal), grid, source)
    if grid:
        samples = math.prod(d.points for d in parameters.values())
    overrides = _overrides(document.get("overrides"), scenario, laws, source)
    return SweepSpec(
        name=name,
        laws=laws,
        conditions=conditions,
        scenario=scenario,
        sampler=sampler,
        samples=samples,
        seed=seed,
        parameters=parameters,
        duration_s=duration_s,
        certificate_metrics=certificate,
        simulator_overrides=overrides["simulator"],
        controller_overrides=overrides["controller"],
        trajectory_overrides=overrides["trajectory"],
        document=document,
    )


def _laws(read: ParameterReader, source: str) -> tuple[str, ...]:
    laws = read.string_list("laws")
    if not laws or len(set(laws)) != len(laws):
        raise ParameterError(f"{source}: 'laws' must be a non-empty list of distinct laws, got {laws!r}")
    for law in laws:
        if is_law_class(law):
            load_law_class(law)  # a ParameterError naming the law if it cannot be imported
        elif law not in LAW_NAMES:
            raise ParameterError(
                f"{source}: 'laws': unknown law {law!r}; built in: {', '.join(LAW_NAMES)}, or a law "
                "class of one's own as package.module:ClassName"
            )
    return tuple(laws)


def _conditions(read: ParameterReader, source: str) -> tuple[str, ...]:
    conditions = read.string_list("conditions", default=list(CONDITIONS))
    if not conditions or len(set(conditions)) != len(conditions):
        raise ParameterError(f"{source}: 'conditions' must be a non-empty list of distinct conditions")
    for condition in conditions:
        if condition in PLANNED_CONDITIONS:
            raise ParameterError(
                f"{source}: 'conditions': {condition!r}: {PLANNED_CONDITIONS[condition]}; "
                f"the conditions are {list(CONDITIONS)}"
            )
        if condition not in CONDITIONS:
            raise ParameterError(
                f"{source}: 'conditions': unknown condition {condition!r}; "
                f"the conditions are {list(CONDITIONS)}"
            )
    return tuple(conditions)


def _flat_parameters(tree: Mapping, prefix: str = "") -> dict[str, Any]:
    """``{name: entry}`` with nested groups (``link_mass_scale: {link_2: {...}}``) as dotted names:
    an entry is a mapping with a ``distribution``."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, Mapping) and "distribution" not in value and value:
            flat.update(_flat_parameters(value, name))
        else:
            flat[name] = value
    return flat


def _parameters(tree: Any, catalogue: Catalogue, grid: bool, source: str) -> dict[str, Distribution]:
    if not isinstance(tree, Mapping) or not tree:
        raise ParameterError(f"{source}: 'parameters' must be a non-empty mapping of parameter: distribution")
    parameters: dict[str, Distribution] = {}
    for given, entry in _flat_parameters(tree).items():
        where = f"{source}: 'parameters.{given}'"
        name = catalogue.canonical(given)
        if name is None:
            raise ParameterError(
                f"{where}: not a parameter a sweep varies; known: {', '.join(catalogue.known())}"
            )
        if name in parameters:
            raise ParameterError(f"{where}: {name} is given twice")
        if not isinstance(entry, Mapping):
            raise ParameterError(f"{where} must be a mapping with a distribution, got {entry!r}")
        parameters[name] = _distribution(entry, catalogue.variables[name], grid, where)
    conflict = catalogue.conflict(list(parameters))
    if conflict:
        raise ParameterError(f"{source}: 'parameters': {conflict}")
    return parameters


def _distribution(entry: Mapping, variable, grid: bool, where: str) -> Distribution:
    read = ParameterReader(dict(entry), where)
    kind = read.string("distribution", choices=DISTRIBUTIONS)
    low, high = read.number("low"), read.number("high")
    if not low < high:
        raise ParameterError(f"{where}: 'low' ({low:g}) must be below 'high' ({high:g})")
    problem = variable.check_bounds(low, high)
    if problem:
        raise ParameterError(f"{where}: {problem}")
    mean = std = points = None
    if kind == "log_uniform" and low <= 0.0:
        raise ParameterError(f"{where}: a log_uniform needs 'low' > 0, got {low:g}")
    if kind == "normal":
        if grid:
            raise ParameterError(f"{where}: a grid takes uniform or log_uniform parameters, not normal")
        mean, std = read.number("mean"), read.number("std", positive=True)
        if not low <= mean <= high:
            raise ParameterError(f"{where}: 'mean' ({mean:g}) must lie in [low, high] = [{low:g}, {high:g}]")
    if grid:
        points = read.integer("points", minimum=2)
    elif "points" in entry:
        raise ParameterError(f"{where}: 'points' is for a grid; sobol and lhs draw 'samples'")
    read.reject_unknown()
    return Distribution(kind, low, high, mean, std, points)


def _overrides(tree: Any, scenario: str, laws: tuple[str, ...], source: str) -> dict[str, dict[str, Any]]:
    """Each node's overrides, flat, checked against the node's parameters."""
    tree = {} if tree is None else tree
    if not isinstance(tree, Mapping):
        raise ParameterError(f"{source}: 'overrides' must be a mapping of {', '.join(OVERRIDE_NODES)}")
    unknown = sorted(str(key) for key in tree if key not in OVERRIDE_NODES)
    if unknown:
        raise ParameterError(
            f"{source}: 'overrides': unknown node(s) {unknown}; known: {list(OVERRIDE_NODES)}"
        )
    flat: dict[str, dict[str, Any]] = {}
    for node in OVERRIDE_NODES:
        block = tree.get(node) or {}
        if not isinstance(block, Mapping):
            raise ParameterError(f"{source}: 'overrides.{node}' must be a mapping of parameter: value")
        flat[node] = {}
        flatten(block, "", flat[node])
    where = f"{source}: 'overrides"
    try:
        read_configuration(sim_parameters(scenario, flat["simulator"]))
    except ParameterError as error:
        raise ParameterError(f"{where}.simulator': {error}") from error
    known = controller_parameters(scenario)
    for key in flat["controller"]:
        if key not in known:
            raise ParameterError(f"{where}.controller': the controller has no parameter {key!r}")
    for law in laws:
        read = ParameterReader(
            controller_parameters(scenario, {**flat["controller"], "law": law}), CONTROLLER_NODE
        )
        try:
            ControllerGains.from_parameters(read)
            SupervisorConfig.from_parameters(read)
        except ParameterError as error:
            raise ParameterError(f"{where}.controller': {error}") from error
    known = trajectory_parameters(scenario)
    for key in flat["trajectory"]:
        if key not in known:
            raise ParameterError(f"{where}.trajectory': the trajectory node has no parameter {key!r}")
    try:
        TrajectoryStart.from_parameters(ParameterReader({**known, **flat["trajectory"]}, TRAJECTORY_NODE))
        trajectory_settings({**known, **flat["trajectory"]})
    except ParameterError as error:
        raise ParameterError(f"{where}.trajectory': {error}") from error
    return flat


def trajectory_parameters(scenario: str, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The trajectory node's flat parameters in a run of ``scenario``, then ``overrides``."""
    files = [config_dir() / "robot.yaml", config_dir() / "trajectory.yaml", *scenario_files(scenario)]
    return {**load_parameter_files(files, TRAJECTORY_NODE), **(overrides or {})}


def trajectory_settings(params: Mapping[str, Any]) -> TrajectorySettings:
    """The planner's settings from the trajectory node's flat parameters, unknown ``trajectory.*``
    keys refused (``plan_from_files``)."""
    read = ParameterReader({k: v for k, v in params.items() if k.startswith(PREFIX)}, "trajectory parameters")
    settings = TrajectorySettings.from_parameters(read)
    read.reject_unknown()
    return settings


@dataclass(frozen=True)
class TrajectoryStart:
    """When the trajectory node starts the reference (``fjrc_controller.trajectory.node``)."""

    start_mode: str  # at_time | on_controller_ready
    start_time_s: float
    start_delay_s: float

    @classmethod
    def from_parameters(cls, read: ParameterReader) -> TrajectoryStart:
        return cls(
            start_mode=read.string("start_mode", choices=("at_time", "on_controller_ready")),
            start_time_s=read.number("start_time_s", non_negative=True),
            start_delay_s=read.number("start_delay_s", positive=True),
        )
