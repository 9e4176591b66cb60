"""``fjrc-sweep report DIR [--out OUT]``: a sweep's results as a report, from its dataset alone.

    fjrc-sweep report runs/paper30                        # -> runs/paper30/report/
    fjrc-sweep report runs/paper30 --out docs/robustness

Reads the rows (``DIR/rows``) and the spec the sweep stored with them (``DIR/sweep.json``), runs
nothing, and writes into ``OUT`` (``DIR/report`` by default):

- ``summary.md``: per law, the share of plants that stay stable and the median / 95th percentile /
  worst RMS tool error over every plant and over the stable ones; the share of plants on which
  each law is best; how the LMI certificate's region relates to the outcome; the worst plants of
  each law with their parameters, each a file to run alone; the runs that raised, by reason.
  ``summary.json``: the same figures as numbers (m; Infinity: a diverged plant counts).
- the figures (:mod:`.report_figures`): ``cdf_rms_tool_error.png``, ``error_vs_<parameter>.png``
  per sampled parameter, and for a grid ``robustness_map.png``.
- ``worst/<law>_<k>.yaml``: the k-th worst plant of a law as a scenario file, the parameter file
  ``fjrc-run --scenario FILE`` takes: the spec's scenario with the row's sampled plant, the spec's
  overrides, the path speed and the law, every parameter as the sweep's worker set it
  (:class:`~.worker.WorkerState`): ``ClosedLoop.from_files(FILE)`` with the sweep's timing gives
  the row's run to the bit, and ``fjrc-run --scenario FILE --in-process`` runs it over ROS. That
  run's controller receives the reference one or two ticks after the sweep's closed loop hands it
  over (:mod:`.worker`: DDS delivery); on a plant off the nominal model the arm is not at rest on
  the nominal model's reference, the hold and the law's torque differ over those ticks, and the
  ROS run's start, and so its figures, differ from the row's a little (:data:`REPRODUCTION_NOTE`).

What each figure means (stable, score, best, inside the region): :mod:`.report_data`. The plants
and the LMI's region are read with the configuration as it is now (``config/``); the summary says
when the rows were made with another.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shlex
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fjrc_controller.experiment.closed_loop import CONTROLLER_NODE, controller_parameters, sim_parameters
from fjrc_controller.experiment.scenario import NODE_NAMES, Scenario
from fjrc_controller.experiment.sweep.report_data import (
    Group,
    ReportError,
    SweepRows,
    best_laws,
    group_statistics,
    load_rows,
    raised,
    region_statistics,
    worst_rows,
)
from fjrc_controller.experiment.sweep.report_figures import draw_figures
from fjrc_controller.experiment.sweep.spec import trajectory_parameters
from fjrc_controller.experiment.sweep.variables import Catalogue, speed_scale_of, trajectory_overrides
from fjrc_controller.experiment.sweep.worker import config_digest
from fjrc_controller.trajectory.planner import NODE_NAME as TRAJECTORY_NODE
from fjrc_msgs_bridge.parameters import ParameterError, ParameterReader, load_parameter_files, nest
from fjrc_sim.robot import FlexibleJointRobot, RobotDescription
from fjrc_sim.simulator import NODE_NAME as SIM_NODE
from fjrc_sim.simulator import read_configuration

WORST = 10
REPRODUCTION_NOTE = (
    "`ClosedLoop.from_files(FILE)` with the sweep's timing gives the row's run to the bit; `fjrc-run "
    "--in-process` hands the controller the reference one or two ticks later (DDS delivery), which on "
    "a plant off the nominal model changes the start a little: its errors and peak torques come out "
    "near the row's, not equal to them."
)
REGION_KEY = "lmi.region.link_inertia_scale"
# the spec's override blocks (spec.OVERRIDE_NODES) and the nodes they go to
OVERRIDE_NODES = {"simulator": SIM_NODE, "controller": CONTROLLER_NODE, "trajectory": TRAJECTORY_NODE}


def _flat(tree: Mapping, prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, Mapping):
            flat.update(_flat(value, name))
        else:
            flat[name] = value
    return flat


class SweepPlants:
    """The plants of a sweep's rows as its worker built them (:class:`~.worker.WorkerState`),
    from the spec as stored: each row's link scales, and its run as a scenario file."""

    def __init__(self, document: Mapping[str, Any]) -> None:
        self.scenario = Scenario.load(str(document.get("scenario") or "nominal"))
        overrides = document.get("overrides") or {}
        self.overrides = {node: _flat(overrides.get(key) or {}) for key, node in OVERRIDE_NODES.items()}
        self.duration_s = document.get("duration_s")
        config, _ = read_configuration(sim_parameters(self.scenario, self.overrides[SIM_NODE]))
        self.base_plant = config.plant
        controller = controller_parameters(self.scenario, self.overrides[CONTROLLER_NODE])
        nominal = FlexibleJointRobot.build(RobotDescription.from_parameters(ParameterReader(controller)))
        self.catalogue = Catalogue(nominal)
        region = controller.get(REGION_KEY)
        self.region = (float(region[0]), float(region[1])) if region is not None else None
        self.trajectory = trajectory_parameters(self.scenario, self.overrides[TRAJECTORY_NODE])

    def link_scales(self, values: Mapping[str, float]) -> np.ndarray:
        """The six link mass scales of a plant with the sampled ``values``."""
        plant = self.catalogue.plant_overrides(values, self.base_plant)
        return np.asarray(plant["plant.link_inertia_scale"], dtype=float)

    def scenario_document(self, values: Mapping[str, float], law: str) -> dict[str, Any]:
        """The scenario file of a run of ``law`` on the plant with ``values`` (module docstring)."""
        blocks = {node: load_parameter_files([self.scenario.path], node) for node in NODE_NAMES}
        for node, overrides in self.overrides.items():
            blocks[node].update(overrides)
        blocks[SIM_NODE].update(self.catalogue.plant_overrides(values, self.base_plant))
        blocks[TRAJECTORY_NODE].update(trajectory_overrides(self.trajectory, speed_scale_of(values)))
        blocks[CONTROLLER_NODE]["law"] = law
        return {node: {"ros__parameters": nest(flat)} for node, flat in blocks.items() if flat}


def _mm(value: float) -> str:
    if math.isnan(value):
        return "—"
    return "diverged" if math.isinf(value) else f"{value * 1e3:.4g}"


def _share(count: int, total: int) -> str:
    return f"{count}/{total} ({100.0 * count / total:.1f} %)" if total else "—"


def _cell(text: Any, limit: int = 90) -> str:
    text = " ".join(str(text).split())
    text = text if len(text) <= limit else text[: limit - 1] + "…"
    return text.replace("|", "\\|")


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]], limit: int = 90) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(_cell(cell, limit) for cell in row) + " |" for row in rows]


def _samples(samples: Sequence[int], shown: int = 8) -> str:
    return ", ".join(map(str, samples[:shown])) + (", …" if len(samples) > shown else "")


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_")


class Report:
    """The report of the sweep in ``directory`` (module docstring), computed at construction."""

    def __init__(
        self, directory: str | os.PathLike, out_dir: str | os.PathLike | None = None, worst: int = WORST
    ) -> None:
        self.rows: SweepRows = load_rows(directory)
        self.out_dir = Path(out_dir) if out_dir is not None else self.rows.directory / "report"
        self.worst_count = worst
        self.plants = SweepPlants(self.rows.document)
        self.statistics = group_statistics(self.rows)
        self.best = best_laws(self.rows)
        self.link_scales = np.array(
            [self.plants.link_scales(self.rows.values(k)) for k in range(len(self.rows.sample))]
        )
        if self.plants.region is not None:
            low, high = self.plants.region
            self.inside = np.all((self.link_scales >= low) & (self.link_scales <= high), axis=1)
            self.region = region_statistics(self.rows, self.inside)
        else:
            self.inside, self.region = None, []
        self.worst = {group.label: worst_rows(self.rows, group, worst) for group in self.rows.groups}
        self.raised = {group.label: raised(self.rows, group) for group in self.rows.groups}

    def worst_stem(self, group: Group, rank: int) -> str:
        condition = f"_{group.condition}" if len(self.rows.conditions) > 1 else ""
        return f"{_safe(group.law)}{condition}_{rank}"

    def command(self, stem: str) -> str:
        args = ["fjrc-run", "--scenario", f"worst/{stem}.yaml", "--in-process"]
        if self.plants.duration_s is not None:
            args += ["--duration", repr(float(self.plants.duration_s))]
        return shlex.join(args + ["--out", f"runs/{_safe(self.rows.name)}_worst/{stem}"])

    def write(self) -> Path:
        """Every file of the report; the path of ``summary.md``."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        worst_dir = self.out_dir / "worst"
        worst_dir.mkdir(exist_ok=True)
        for stale in worst_dir.glob("*.yaml"):  # a previous report's: this one lists its own
            stale.unlink()
        for group in self.rows.groups:
            for rank, row in enumerate(self.worst[group.label], start=1):
                self._write_scenario(worst_dir / f"{self.worst_stem(group, rank)}.yaml", group, rank, row)
        figures = draw_figures(self.rows, self.out_dir)
        path = self.out_dir / "summary.md"
        path.write_text("\n".join(self.markdown(figures)) + "\n")
        (self.out_dir / "summary.json").write_text(json.dumps(self.numbers(), indent=2, default=str) + "\n")
        return path

    def _write_scenario(self, path: Path, group: Group, rank: int, row: int) -> None:
        rows = self.rows
        document = self.plants.scenario_document(rows.values(row), group.law)
        header = [
            f"fjrc-sweep {rows.name}: worst plant {rank} of {group.label}: sample {rows.sample[row]}, "
            f"condition {rows.condition[row]}, status {rows.status[row]}, "
            f"RMS tool error {_mm(rows.score[row])} mm",
            "The sweep's run of this plant and law as a scenario file; over ROS, from the report's",
            "directory:",
            f"  {self.command(path.stem)}",
            "ClosedLoop.from_files(this file) with the sweep's timing gives the row's run to the bit;",
            "the ROS run receives the reference a tick or two later, and on a plant off the nominal",
            "model its start and figures differ from the row's a little.",
        ]
        text = "".join(f"# {line}\n" for line in header)
        path.write_text(text + yaml.safe_dump(document, sort_keys=False, default_flow_style=None))

    def numbers(self) -> dict[str, Any]:
        rows = self.rows
        worst = {
            label: [
                {
                    "sample": int(rows.sample[row]),
                    "status": str(rows.status[row]),
                    "score_m": float(rows.score[row]),
                    "values": rows.values(row),
                }
                for row in found
            ]
            for label, found in self.worst.items()
        }
        best = [
            {**entry, "best": {str(law): count for law, count in entry["best"].items()}}
            for entry in self.best
        ]
        return {
            "sweep": rows.name,
            "rows": len(rows.sample),
            "runs": rows.runs,
            "laws": self.statistics,
            "best": best,
            "region": {"link_inertia_scale": self.plants.region, "laws": self.region},
            "worst": worst,
        }

    def markdown(self, figures: Sequence[Path]) -> list[str]:
        rows, document = self.rows, self.rows.document
        sampler = document.get("sampler", "sobol")
        samples = len(np.unique(rows.sample))
        drawn = (
            "a grid"
            if sampler == "grid"
            else f"{sampler}, {document.get('samples')} samples, seed {document.get('seed')}"
        )
        lines = [
            f"# fjrc-sweep report: {rows.name}",
            "",
            f"{len(rows.sample)} rows of the sweep's {rows.runs} runs ({samples} plants: {drawn}; laws "
            f"{', '.join(rows.laws)}; condition(s) {', '.join(rows.conditions)}), from `{rows.directory}`.",
            f"Code: {'; '.join(rows.code_versions)}. Configuration: {', '.join(rows.config_versions)}.",
        ]
        current = config_digest()
        if set(rows.config_versions) != {current}:
            lines.append(
                f"**The rows were made with another configuration than config/ holds now ({current}):** the "
                "LMI region and the worst plants' files below are read with the configuration as it is now."
            )
        lines += [
            "",
            "RMS tool error: |FK(q_ref) - FK(q)| of the nominal model, RMS over the run, mm. "
            "*Stable*: status ok (not diverged, not stopped by the supervisor's tracking-error stop, "
            "did not raise). *All plants*: every run with an outcome, a diverged plant counted as "
            "worse than any (its figures read `diverged` where they reach one); the runs that raised "
            "have no outcome and are left out. "
            "Percentiles: linear between order statistics (numpy's default).",
            "",
            "## Stability and RMS tool error per law",
            "",
        ]
        header = [
            "law",
            "plants",
            "stable",
            "stopped",
            "diverged",
            "raised",
            "median (all)",
            "p95 (all)",
            "worst (all)",
            "median (stable)",
            "p95 (stable)",
            "worst (stable)",
        ]
        body = []
        for entry in self.statistics:
            every, stable = entry["all"], entry["stable"]
            body.append(
                [
                    entry["label"],
                    entry["rows"],
                    _share(entry["ok"], entry["rows"]),
                    entry["stopped"],
                    entry["diverged"],
                    entry["error"],
                    _mm(every["median_m"]),
                    _mm(every["p95_m"]),
                    _mm(every["worst_m"]),
                    _mm(stable["median_m"]),
                    _mm(stable["p95_m"]),
                    _mm(stable["worst_m"]),
                ]
            )
        lines += _table(header, body)
        lines += [
            "",
            "## Best law per plant",
            "",
            "On each plant, the law with the lowest RMS tool error among the laws run on it (a diverged "
            "run is worse than any; a run that raised has no figure; a tie goes to the law first in the "
            "spec).",
            "",
        ]
        for entry in self.best:
            if len(self.best) > 1:
                lines += [f"Condition {entry['condition']}:", ""]
            body = [
                [
                    law if law is not None else "none (every law diverged or raised)",
                    _share(count, entry["samples"]),
                ]
                for law, count in entry["best"].items()
            ]
            lines += _table(["law", "best on"], body) + [""]
        lines += self._region_markdown()
        lines += self._worst_markdown()
        lines += ["## Figures", ""]
        lines += [f"![{path.stem}]({path.name})" for path in figures]
        return lines

    def _region_markdown(self) -> list[str]:
        rows, plants = self.rows, self.plants
        lines = ["## The LMI certificate's region and the outcome", ""]
        if plants.region is None:
            return lines + [f"The configuration has no `{REGION_KEY}`: no region to compare with.", ""]
        low, high = plants.region
        first = np.unique(rows.sample, return_index=True)[1]  # one row per sample: its plant
        inside = self.inside[first]
        scales = self.link_scales[first]
        alike = inside & np.all(scales == scales[:, :1], axis=1)
        not_covered = [name for name in rows.params if not name.startswith("link_mass_scale")]
        lines += [
            f"The certificate (config/lmi.yaml `{REGION_KEY}`: [{low:g}, {high:g}]) covers the nominal model "
            "with every link's mass and inertia scaled by one factor in that range, all links at once, the "
            "payload excluded. A plant is *inside* when every link's mass scale lies in the range: "
            f"**{_share(int(inside.sum()), inside.size)}** of the sampled plants; {int(alike.sum())} of "
            "them have all six links scaled alike, the plants the LMI's vertices span. A plant with unequal "
            "link scales within the range is inside the box the range gives each link but off the one-factor "
            "segment the certificate was computed on: *inside* is wider than what the certificate proves.",
            "",
            "Not in the region at all: the joint stiffness and damping (the LMI is on the rigid-body model, "
            "stiffness does not enter it), the payload (its mass and centre of mass are the nominal model's "
            "at every vertex) and the path speed (the region's joint box holds the default reference; "
            "`certified_share`, ct_hinf's only, is the share of a run's ticks at which the certificate's "
            "inequality (18) holds)."
            + (
                f" Sampled here and outside the region's reach: {', '.join(not_covered)}."
                if not_covered
                else ""
            ),
            "",
        ]
        header = [
            "law",
            "inside: plants",
            "stable",
            "median (all)",
            "certified share (median)",
            "outside: plants",
            "stable",
            "median (all)",
            "certified share (median)",
        ]
        body = []
        for entry in self.region:
            cells = [entry["label"]]
            for side in ("inside", "outside"):
                figures = entry[side]
                certified = figures["certified_share_median"]
                cells += [
                    figures["plants"],
                    _share(figures["stable"], figures["plants"]),
                    _mm(figures["median_m"]),
                    "—" if math.isnan(certified) else f"{certified:.3f}",
                ]
            body.append(cells)
        return lines + _table(header, body) + ["", "Median RMS tool error in mm, as above.", ""]

    def _worst_markdown(self) -> list[str]:
        rows = self.rows
        lines = [
            f"## The worst plants per law (at most {self.worst_count})",
            "",
            "Diverged first (the earliest divergence first), then by RMS tool error. Each is a scenario file "
            "in `worst/`: the row's plant, law and the spec's overrides, the parameter file `fjrc-run "
            "--scenario FILE` takes; the commands below run them from this directory. " + REPRODUCTION_NOTE,
            "",
        ]
        for group in rows.groups:
            found = self.worst[group.label]
            lines += [f"### {group.label}", ""]
            if not found:
                lines += ["No run with an outcome.", ""]
            else:
                lines += self._worst_table(group, found)
            failures = self.raised[group.label]
            if failures:
                lines += [f"Runs of {group.label} that raised (no outcome), by reason:", ""]
                body = [
                    [entry["reason"], len(entry["samples"]), _samples(entry["samples"])] for entry in failures
                ]
                lines += _table(["reason", "runs", "samples"], body, limit=240) + [""]
        return lines

    def _worst_table(self, group: Group, found: list[int]) -> list[str]:
        rows, names = self.rows, list(self.rows.params)
        header = ["#", "sample", "status", "RMS tool error, mm", "max tool error, mm", *names, "file"]
        body, commands = [], []
        for rank, row in enumerate(found, start=1):
            stem = self.worst_stem(group, rank)
            status = str(rows.status[row])
            if status != "ok" and rows.reason[row]:
                status = f"{status}: {rows.reason[row]}"
            diverged = rows.status[row] == "diverged"  # its errors so far are no outcome
            body.append(
                [
                    rank,
                    int(rows.sample[row]),
                    _cell(status, 60),
                    _mm(rows.score[row]),
                    "—" if diverged else _mm(rows.max_m[row]),
                    *(f"{rows.params[name][row]:.4g}" for name in names),
                    f"[{stem}.yaml](worst/{stem}.yaml)",
                ]
            )
            commands.append(self.command(stem))
        return _table(header, body) + ["", "```sh", *commands, "```", ""]


def write_report(
    directory: str | os.PathLike, out_dir: str | os.PathLike | None = None, worst: int = WORST
) -> Path:
    """The report of the sweep in ``directory`` into ``out_dir`` (``directory/report`` by default):
    the path of its ``summary.md``. Raises :class:`~.report_data.ReportError` if ``directory``
    holds no sweep or no rows, ParameterError if its spec no longer reads with this configuration."""
    return Report(directory, out_dir, worst).write()


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fjrc-sweep report", description=__doc__.split("\n\n")[0])
    parser.add_argument("directory", type=Path, help="a sweep's results (the --out of fjrc-sweep SPEC)")
    parser.add_argument("--out", type=Path, help="where the report goes (default DIRECTORY/report)")
    parser.add_argument("--worst", type=int, default=WORST, help=f"worst plants per law (default {WORST})")
    args = parser.parse_args(argv)
    if args.worst < 0:
        parser.error("--worst must be >= 0")
    try:
        path = write_report(args.directory, args.out, args.worst)
    except (ReportError, ParameterError) as error:
        print(f"fjrc-sweep report: {error}", file=sys.stderr)
        return 2
    print(f"fjrc-sweep report: {path} (figures and worst/ beside it)")
    return 0
