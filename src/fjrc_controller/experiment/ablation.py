"""``fjrc-report --ablation``: what each non-ideality of the practical condition does on its own.

The practical condition (``config/conditions/practical.yaml``) changes the plant and its
measurement in several ways at once. Each way is a group of its ``fjrc_sim`` keys
(:data:`ABLATION_GROUPS`: a key belongs to a group when it starts with one of the group's
prefixes), and every key of the condition must belong to a group, so that a non-ideality added
to the condition is never silently left out of the ablation:

- ``friction``: ``friction.*``, the motor-side friction the controller does not know;
- ``encoders``: ``sensors.motor_encoder_counts_per_rev``, ``sensors.link_encoder_counts_per_rev``,
  the quantization of the positions;
- ``noise``: ``sensors.noise_*`` together with the encoders' keys: the noise is in counts of a
  quantized encoder (the simulator refuses noise on an exact one), so this row is encoders plus
  noise, and the noise's own share is this row against ``encoders``;
- ``velocity_estimate``: ``sensors.velocity*``, the drives' velocity from differenced positions
  through a low-pass instead of the exact velocity;
- ``delay``: ``actuation_delay_periods``.

One row a group: a condition file of that group's keys alone with the practical condition's
controller section (its gains; written to ``<out>/ablation/<group>.yaml``, so ``fjrc-run
--conditions <that file>`` makes the same run over the nodes); one row a group left out
(``all_but_<group>``: every other group's keys; none for a group all of whose keys another group
has, as noise has the encoders'), since the non-idealities interact (a velocity
estimated from quantized, noisy positions is rougher than either alone); and rows for the ideal
condition, for the practical condition's controller section on the ideal plant (if it has one),
and for the whole practical condition. A group's controller keys
(:attr:`AblationGroup.controller_prefixes`: friction's is the controller's friction model) are in a
row only with that group's plant keys: a friction compensation on a plant without friction would be
an error of its own. Each on :data:`ABLATION_SCENARIOS` with every law, in the ROS-free
closed loop (:class:`~fjrc_controller.experiment.closed_loop.ClosedLoop`, equal to the nodes to
the bit) timed as ``fjrc-run`` times a run (the sweep's timing:
:mod:`fjrc_controller.experiment.sweep.worker`), in a pool of :data:`PROCESSES` worker processes.
The errors are of the plant's true state (the loop's record).
"""

from __future__ import annotations

import json
import multiprocessing
import signal
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import yaml
from tqdm import tqdm

from fjrc_controller.experiment.closed_loop import ClosedLoop, LoopOptions
from fjrc_controller.experiment.scenario import (
    IDEAL,
    SETTLE_AFTER_REFERENCE_S,
    Condition,
)
from fjrc_controller.experiment.sweep.spec import TrajectoryStart, trajectory_parameters, trajectory_settings
from fjrc_controller.experiment.sweep.worker import REFERENCE_PUBLISHED_S
from fjrc_controller.trajectory.planner import NODE_NAME as TRAJECTORY_NODE
from fjrc_controller.trajectory.planner import PlannedTrajectory, plan
from fjrc_msgs_bridge.parameters import ParameterError, ParameterReader, nest
from fjrc_sim.robot import FlexibleJointRobot, RobotDescription

PRACTICAL = "practical"
ABLATION_SCENARIOS = ("nominal", "inertia_plus_30")
PROCESSES = 2
RESULTS_FILE = "ablation.json"


@dataclass(frozen=True)
class AblationGroup:
    """One non-ideality: the ``fjrc_sim`` keys of a condition that start with one of ``prefixes``."""

    name: str
    prefixes: tuple[str, ...]
    what: str  # a few words for the results document
    # the controller's keys that answer this non-ideality (its friction model answers friction): in
    # a row only with the plant keys of their group
    controller_prefixes: tuple[str, ...] = ()

    def takes(self, key: str) -> bool:
        return key.startswith(self.prefixes)

    def answers(self, key: str) -> bool:
        return bool(self.controller_prefixes) and key.startswith(self.controller_prefixes)


ENCODER_KEYS = ("sensors.motor_encoder_counts_per_rev", "sensors.link_encoder_counts_per_rev")
ABLATION_GROUPS = (
    AblationGroup("friction", ("friction.",), "motor-side friction", ("friction_compensation.",)),
    AblationGroup("encoders", ENCODER_KEYS, "encoder quantization"),
    AblationGroup("noise", ("sensors.noise_", *ENCODER_KEYS), "encoder noise, on the quantized encoders"),
    AblationGroup("velocity_estimate", ("sensors.velocity",), "drive velocity estimate"),
    AblationGroup("delay", ("actuation_delay_periods",), "actuation delay"),
)


@dataclass(frozen=True)
class AblationRow:
    """A condition of the ablation: its name in the table, what it has, its parameter file."""

    name: str
    what: str
    condition: Path


@dataclass(frozen=True)
class AblationCase:
    row: str
    condition: str  # the condition file's path
    scenario: str
    law: str


def ablation_rows(
    directory: Path,
    practical: Condition,
    ideal: Condition,
    groups: Sequence[AblationGroup] | None = None,
) -> list[AblationRow]:
    """The rows (module docstring), writing each group's condition file into ``directory``;
    ``groups``: :data:`ABLATION_GROUPS` unless given.

    Refused (:class:`ParameterError`) if a ``fjrc_sim`` key of ``practical`` belongs to no group,
    or a group takes no key of it."""
    groups = ABLATION_GROUPS if groups is None else groups
    plant = practical.parameters("fjrc_sim")
    controller = practical.parameters("fjrc_controller")
    untaken = sorted(key for key in plant if not any(group.takes(key) for group in groups))
    if untaken:
        raise ParameterError(
            f"condition {practical.path}: no ablation group takes {untaken} "
            "(fjrc_controller.experiment.ablation.ABLATION_GROUPS)"
        )
    directory.mkdir(parents=True, exist_ok=True)

    def controller_for(present: Sequence[AblationGroup]) -> dict[str, Any]:
        """The condition's controller section without the keys answering groups not in ``present``."""
        absent = [group for group in groups if group not in present]
        return {k: v for k, v in controller.items() if not any(group.answers(k) for group in absent)}

    rows = [AblationRow(IDEAL, "the ideal condition", ideal.path)]
    if controller:
        what = f"{practical.name}'s controller parameters on the ideal plant"
        rows.append(_write_row(directory, "gains", what, {}, controller_for([])))
    for group in groups:
        keys = {key: value for key, value in plant.items() if group.takes(key)}
        if not keys:
            raise ParameterError(
                f"condition {practical.path}: the ablation group {group.name!r} takes no key of it"
            )
        rows.append(_write_row(directory, group.name, group.what, keys, controller_for([group])))
    for group in groups:  # leave one out: what the whole condition costs without this non-ideality
        others = [other for other in groups if other is not group]
        keys = {key: value for key, value in plant.items() if any(other.takes(key) for other in others)}
        if len(keys) == len(plant):  # every key of it is another group's too (encoders: noise's)
            continue
        what = f"the whole {practical.name} condition but {group.what}"
        rows.append(_write_row(directory, f"all_but_{group.name}", what, keys, controller_for(others)))
    rows.append(AblationRow(practical.name, f"the whole {practical.name} condition", practical.path))
    return rows


def _write_row(
    directory: Path, name: str, what: str, plant: Mapping[str, Any], controller: Mapping[str, Any]
) -> AblationRow:
    path = directory / f"{name}.yaml"
    header = (
        f"# The ablation's condition {name!r} ({what}): written by fjrc-report --ablation\n"
        "# (fjrc_controller/experiment/ablation.py); fjrc-run --conditions <this file> runs it.\n"
    )
    document = {
        node: {"ros__parameters": nest(values)}
        for node, values in (("fjrc_sim", plant), ("fjrc_controller", controller))
    }
    path.write_text(header + yaml.safe_dump(document, sort_keys=False))
    return AblationRow(name, what, Condition.load(path).path)


def ablation_cases(
    rows: Sequence[AblationRow], scenarios: Sequence[str], laws: Sequence[str]
) -> list[AblationCase]:
    return [
        AblationCase(row.name, str(row.condition), scenario, law)
        for scenario in scenarios
        for law in laws
        for row in rows
    ]


def _stamped(seconds: float) -> float:
    """``seconds`` as a message's stamp carries them (whole nanoseconds), as the controller reads
    the reference's start (as :mod:`fjrc_controller.experiment.sweep.worker` does)."""
    return round(seconds * 1e9) / 1e9


def planned_run(scenario: str) -> tuple[PlannedTrajectory, LoopOptions]:
    """The reference of ``scenario`` and ``fjrc-run``'s timing of a run over it (the sweep's:
    :meth:`fjrc_controller.experiment.sweep.worker.WorkerState.loop_options`). A condition has no
    trajectory block: the reference is the same under every condition."""
    params = trajectory_parameters(scenario)
    start = TrajectoryStart.from_parameters(ParameterReader(params, TRAJECTORY_NODE))
    robot = FlexibleJointRobot.build(RobotDescription.from_parameters(ParameterReader(params)))
    planned = plan(trajectory_settings(params), robot)
    duration_s = start.start_delay_s + planned.duration_s + SETTLE_AFTER_REFERENCE_S
    if start.start_mode == "at_time":  # latched at start-up: the controller has it from the first state
        arrives_s, start_s = 0.0, _stamped(start.start_time_s)
    else:  # the trajectory node's sum: its clock's now (whole ns) as seconds plus the delay
        arrives_s = REFERENCE_PUBLISHED_S
        start_s = _stamped(round(REFERENCE_PUBLISHED_S * 1e9) * 1e-9 + start.start_delay_s)
    return planned, LoopOptions(duration_s, arrives_s=arrives_s, start_s=start_s, internals=())


_PLANNED: dict[str, tuple[PlannedTrajectory, LoopOptions]] = {}  # per process: planned once a scenario


def run_case(case: AblationCase) -> dict[str, Any]:
    """The row of one case: its true tool errors (up to the supervisor's stop, as the results
    table gives a stopped run's), its torque rate, how it ended; an exception is an error row."""
    started = time.perf_counter()
    row: dict[str, Any] = asdict(case)
    try:
        if case.scenario not in _PLANNED:
            _PLANNED[case.scenario] = planned_run(case.scenario)
        planned, options = _PLANNED[case.scenario]
        loop = ClosedLoop.from_files(
            case.scenario, law=case.law, initial_q_rad=planned.start_position_rad, condition=case.condition
        )
        run = loop.run(planned.reference, options)
        summary = run.summary
        t, tool = run.t[1:], run.tool_error_m[1:]
        stopped_at = summary.tracking_lost_at_s
        if stopped_at is not None:
            tool = tool[t <= stopped_at]
        rates = summary.torque_rate_rms_percent
        row.update(
            outcome="diverged" if summary.diverged else "stopped" if stopped_at is not None else "stable",
            tool_rms_m=float(np.sqrt(np.mean(tool**2))) if tool.size else None,
            tool_max_m=float(tool.max()) if tool.size else None,
            torque_rate_rms_percent=[float(r) if np.isfinite(r) else None for r in rates],
            torque_rate_rms_percent_max=float(rates.max()) if np.isfinite(rates).all() else None,
            tracking_lost_at_s=stopped_at,
            divergence=summary.divergence,
            periods=summary.periods,
        )
    except Exception as error:  # a case that raises is a row, never the end of the ablation
        row.update(outcome="error", error=f"{type(error).__name__}: {error}")
    row["wall_s"] = time.perf_counter() - started
    return row


def _ignore_sigint() -> None:
    # the parent decides on Ctrl-C (a terminal's reaches the whole process group)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_cases(
    cases: Sequence[AblationCase],
    processes: int,
    stream: TextIO,
    run: Callable[[AblationCase], dict[str, Any]] | None = None,
) -> list[dict[str, Any]]:
    """Every case's row (``run``, :func:`run_case` unless given: a module-level function, for the
    pool), in the order of ``cases``; one tqdm bar (on a terminal). ``processes`` 0: in this
    process, one after the other; else a pool of that many spawned workers."""
    run = run_case if run is None else run
    rows: dict[int, dict[str, Any]] = {}
    bar = tqdm(total=len(cases), file=stream, disable=None, desc="ablation", unit="run", dynamic_ncols=True)
    try:
        if processes == 0:
            for index, case in enumerate(cases):
                rows[index] = run(case)
                bar.update(1)
        else:
            context = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(processes, mp_context=context, initializer=_ignore_sigint) as pool:
                futures = {pool.submit(run, case): index for index, case in enumerate(cases)}
                try:
                    for future in as_completed(futures):
                        rows[futures[future]] = future.result()
                        bar.update(1)
                except KeyboardInterrupt:
                    pool.shutdown(wait=False, cancel_futures=True)
                    raise
    finally:
        bar.close()
    return [rows[index] for index in range(len(cases))]


def run_ablation(
    out_dir: Path,
    *,
    practical: str | Path = PRACTICAL,
    ideal: str | Path = IDEAL,
    scenarios: Sequence[str] = ABLATION_SCENARIOS,
    laws: Sequence[str],
    groups: Sequence[AblationGroup] | None = None,
    processes: int = PROCESSES,
    stream: TextIO,
) -> tuple[list[AblationRow], list[dict[str, Any]]]:
    """The ablation's rows and their runs' results, also written to ``<out_dir>/ablation.json``
    (the condition files in ``<out_dir>/ablation/``)."""
    rows = ablation_rows(out_dir / "ablation", Condition.load(practical), Condition.load(ideal), groups)
    cases = ablation_cases(rows, scenarios, laws)
    started = time.monotonic()
    print(
        f"fjrc-report: ablation, {len(cases)} runs of the ROS-free closed loop "
        f"({len(rows)} conditions x {len(scenarios)} scenarios x {len(laws)} laws, "
        f"{processes or 'no'} worker processes)",
        file=stream,
        flush=True,
    )
    results = run_cases(cases, processes, stream)
    print(f"fjrc-report: ablation done in {tqdm.format_interval(time.monotonic() - started)}", file=stream)
    (out_dir / RESULTS_FILE).write_text(json.dumps(results, indent=2))
    return rows, results


def collect_ablation(
    out_dir: Path,
    practical: Condition,
    laws: Sequence[str],
    scenarios: Sequence[str] = ABLATION_SCENARIOS,
    groups: Sequence[AblationGroup] | None = None,
) -> tuple[list[AblationRow], list[dict[str, Any]] | None]:
    """The rows and the results of ``<out_dir>/ablation.json`` without running anything; None for
    the results unless that file has every case of these rows, scenarios and laws."""
    rows = ablation_rows(out_dir / "ablation", practical, Condition.load(IDEAL), groups)
    file = out_dir / RESULTS_FILE
    if not file.is_file():
        return rows, None
    stored = {(r["row"], r["scenario"], r["law"]): r for r in json.loads(file.read_text())}
    wanted = [(case.row, case.scenario, case.law) for case in ablation_cases(rows, scenarios, laws)]
    if any(key not in stored for key in wanted):
        return rows, None
    return rows, [stored[key] for key in wanted]


def _millimetres(value: float | None) -> str:
    return "-" if value is None else f"{value * 1e3:.4f}"


def _outcome(result: Mapping[str, Any]) -> str:
    outcome = result["outcome"]
    if outcome == "stopped":
        return f"stopped at t = {result['tracking_lost_at_s']:.3f} s; errors up to the stop"
    if outcome == "error":
        return f"error: {result['error']}"
    return outcome


def ablation_table(results: Iterable[Mapping[str, Any]]) -> str:
    """One line a case, in the order given (scenario, law, then the rows)."""
    lines = [
        "| scenario | law | condition | RMS tool error [mm] | max tool error [mm] "
        "| RMS torque rate [%] (joint) | outcome |",
        "|---|---|---|---:|---:|---:|---|",
    ]
    for result in results:
        rates = result.get("torque_rate_rms_percent")
        rate = "-"
        if rates and all(r is not None for r in rates):
            axis = int(np.argmax(rates))
            rate = f"{rates[axis]:.4f} ({axis + 1})"
        rms, worst = _millimetres(result.get("tool_rms_m")), _millimetres(result.get("tool_max_m"))
        lines.append(
            f"| {result['scenario']} | {result['law']} | {result['row']} | {rms} | {worst} | {rate} "
            f"| {_outcome(result)} |"
        )
    return "\n".join(lines) + "\n"


def ablation_section(
    rows: Sequence[AblationRow],
    results: Sequence[Mapping[str, Any]],
    practical: Condition,
    groups: Sequence[AblationGroup] | None = None,
) -> str:
    """The results document's section: what each row has, then the table."""
    groups = ABLATION_GROUPS if groups is None else groups
    plant = practical.parameters("fjrc_sim")
    by_name = {group.name: group for group in groups}
    described = []
    for row in rows:
        group = by_name.get(row.name)
        keys = f": {', '.join(sorted(k for k in plant if group.takes(k)))}" if group else ""
        described.append(f"- `{row.name}`: {row.what}{keys}")
    return (
        f"### Ablation: each non-ideality of the {practical.name} condition alone, and all but one\n\n"
        "Each row's plant has one group of the condition's simulator parameters, or all groups but "
        f"one (fjrc_controller/experiment/ablation.py), with the {practical.name} condition's controller "
        "parameters (those answering a non-ideality, its friction model, only where that non-ideality "
        "is); in the ROS-free closed loop, errors of the true tool position.\n\n"
        + "\n".join(described)
        + "\n\n"
        + ablation_table(results)
    )
