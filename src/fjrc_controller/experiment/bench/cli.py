"""``fjrc-bench``: what the simulator, the laws, the closed loop, the LMI and the recorder cost here.

    fjrc-bench --json bench.json           # everything, about 4 minutes on 2 cores
    fjrc-bench --quick --json /tmp/b.json  # tiny sizes: every part runs, the numbers mean little

Prints a table of every figure and the targets, and writes them to ``--json``; what each figure
is: :mod:`fjrc_controller.experiment.bench`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from fjrc_controller.experiment.bench.cores import bench_bag, bench_laws, bench_lmi, bench_simulator
from fjrc_controller.experiment.bench.loops import LOOP_CPU, ROS_KEYS, bench_lockstep, bench_realtime
from fjrc_controller.experiment.bench.machine import bench_machine
from fjrc_controller.experiment.bench.offline_loop import bench_offline_loop
from fjrc_controller.experiment.bench.timing import FULL, QUICK, SCENARIO
from fjrc_controller.experiment.scenario import Scenario
from fjrc_msgs_bridge.parameters import config_dir
from fjrc_msgs_bridge.runtime.dds import use_dds_profile, use_isolated_domain

TARGETS = {
    "controller_tick_us_median": ("<=", 100.0),
    "sim_step_us_median": ("<=", 150.0),
    # friction's 31 sub-steps: the simulator's period still leaves most of 1 ms to the loop
    "sim_step_us_median_practical": ("<=", 700.0),
    "lockstep_rtf.in_process": (">=", 2.0),
    "offline_loop_rtf": (">=", 10.0),
    "lockstep_rtf.processes": (">=", 1.5),
    "realtime_rate_hz": (">=", 990.0),
    "deadline_miss_ratio": ("<=", 0.01),
    "latency_us_p99": ("<=", 1000.0),
    "lockstep_rtf_loop_cpu.processes": (">=", 1.5),
    "realtime_idle_poll.rate_hz": (">=", 990.0),
    "realtime_idle_poll.deadline_miss_ratio": ("<=", 0.01),
    "realtime_idle_poll.latency_us_p99": ("<=", 1000.0),
    'lmi_solve_s."64"': ("<=", 2.0),
    'lmi_solve_s."256"': ("<=", 10.0),
}


def lookup(results: dict[str, Any], dotted: str) -> Any:
    value: Any = results
    for part in dotted.replace('"', "").split("."):
        value = value.get(part) if isinstance(value, dict) else None
    return value


def format_value(value: Any) -> str:
    if isinstance(value, dict):
        return ", ".join(f"{k}: {format_value(v)}" for k, v in value.items())
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def table(results: dict[str, Any]) -> str:
    lines = []
    for key, value in results.items():
        if key in ("meta", "lockstep_runs", "lockstep_runs_loop_cpu", "realtime_run", "targets"):
            continue
        lines.append(f"{key:48s} {format_value(value)}")
    lines.append("")
    lines.append("targets:")
    for key, (relation, bound) in TARGETS.items():
        value = lookup(results, key)
        if isinstance(value, (int, float)) and math.isfinite(value):
            met = value <= bound if relation == "<=" else value >= bound
            verdict = "met" if met else "MISSED"
            lines.append(f"  {key:40s} {value:10.4g} {relation} {bound:g}: {verdict}")
        else:
            lines.append(f"  {key:40s} {'-':>10s} {relation} {bound:g}: not measured")
    return "\n".join(lines)


def without_nan(value: Any) -> Any:
    """JSON-ready: numpy scalars as Python numbers, NaN (not measured) as null."""
    if isinstance(value, dict):
        return {key: without_nan(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [without_nan(item) for item in value]
    if isinstance(value, (float, np.floating)):
        return None if math.isnan(value) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    return value


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fjrc-bench", description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path, required=True, help="write the results here")
    parser.add_argument("--quick", action="store_true", help="tiny sizes: check that every part runs")
    parser.add_argument("--repeats", type=int, help="repeats of each core measurement (default 5)")
    parser.add_argument(
        "--law", help="law of the lockstep and realtime runs (default: the nominal scenario's)"
    )
    parser.add_argument("--skip-ros", action="store_true", help="cores only: no lockstep or realtime runs")
    parser.add_argument("--work", type=Path, help="keep runs and logs here (default: a temporary directory)")
    args = parser.parse_args(argv)
    sizes = QUICK if args.quick else FULL
    if args.repeats:
        sizes = dataclasses.replace(sizes, repeats=args.repeats)
    law = args.law or Scenario.load(SCENARIO).law
    use_isolated_domain("run")
    use_dds_profile()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="fjrc-bench-") as scratch:
        work = (args.work or Path(scratch)).resolve()
        (work / "logs").mkdir(parents=True, exist_ok=True)
        results: dict[str, Any] = {}
        parts: list[tuple[str, Callable[[], dict[str, Any]]]] = [
            ("simulator core", lambda: bench_simulator(sizes)),
            ("control laws", lambda: bench_laws(sizes, law)),
            ("LMI", lambda: bench_lmi(sizes)),
            ("bag writer", lambda: bench_bag(sizes, work)),
            ("machine", lambda: bench_machine(sizes)),
            ("offline closed loop", lambda: bench_offline_loop(sizes, law)),
        ]
        if args.skip_ros:
            results.update({key: None for key in ROS_KEYS})
        else:
            parts += [
                ("lockstep runs", lambda: bench_lockstep(sizes, law, work)),
                ("realtime run", lambda: bench_realtime(sizes, law, work)),
                ("realtime run in one process", lambda: bench_realtime(sizes, law, work, in_process=True)),
                (
                    "lockstep runs, loop on one CPU",
                    lambda: bench_lockstep(sizes, law, work, loop_cpu=LOOP_CPU),
                ),
                ("realtime run, idle polling", lambda: bench_realtime(sizes, law, work, idle_poll=True)),
            ]
        for name, part in parts:
            part_start = time.monotonic()
            print(f"fjrc-bench: {name} ...", file=sys.stderr, flush=True)
            results.update(part())
            print(
                f"fjrc-bench: {name} took {time.monotonic() - part_start:.1f} s", file=sys.stderr, flush=True
            )
        in_process = lookup(results, "lockstep_rtf.in_process")
        results["offline_loop_rtf_over_in_process_lockstep"] = (
            results["offline_loop_rtf"] / in_process
            if isinstance(in_process, (int, float)) and math.isfinite(in_process) and in_process > 0
            else None
        )
        results["meta"] = {
            "config_dir": str(config_dir()),
            "law": law,
            "sizes": dataclasses.asdict(sizes),
            "python": platform.python_version(),
            "pinocchio": pin.__version__,
            "cpus": os.cpu_count(),
            "load_average": os.getloadavg(),
            "wall_s": time.monotonic() - started,
        }
    args.json.write_text(json.dumps(without_nan(results), indent=2))
    print(table(results))
    print(f"fjrc-bench: {results['meta']['wall_s']:.0f} s; results in {args.json}")
    return 0
