"""``fjrc-report``: every scenario with every law under each condition, one table and the paper's figures 3-8.

Runs what is missing (``fjrc-run`` for each condition x scenario x law into ``--runs``: by default
every run composed in this process, ``--processes`` for four node processes a run; the ideal
condition's runs in ``<runs>/<scenario>_<law>``, another's in ``<runs>/<condition>/<scenario>_<law>``),
or reuses runs whose ``metrics.json`` exists, then writes ``results.md`` (the README's table: one
row a condition x scenario x law; the claims per condition) and the figures (each condition's: the
ideal one's without a suffix, another's file names ending in ``_<condition>``; every
run has its ``animation.gif`` too: :mod:`.animation`; a reused run without one gets it). While it
runs it shows one progress bar for the whole job (on a terminal; elsewhere one line per run); each
run's own output goes to ``<run>/logs/`` and a failing run's reason is printed. ``--bag BAG``
instead makes the single-run metrics, figures and animation from a bag alone, so a replayed or shared
recording gives the same plots; a bag without the robot (/robot_description, /tf_static, /tf)
gets it added, so that a viewer draws the arm. ``--ablation`` adds what each non-ideality of the
practical condition does alone (:mod:`.ablation`: the ROS-free closed loop in a process pool, one
progress bar of its own) as a section of ``results.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import TextIO

import numpy as np
from tqdm import tqdm

from fjrc_controller.experiment.ablation import (
    PRACTICAL,
    ablation_section,
    collect_ablation,
    run_ablation,
)
from fjrc_controller.experiment.ablation import PROCESSES as ABLATION_PROCESSES
from fjrc_controller.experiment.ablation import RESULTS_FILE as ABLATION_RESULTS
from fjrc_controller.experiment.animation import ANIMATION_FILE, animate_run
from fjrc_controller.experiment.metrics import (
    compute_metrics,
    nominal_robot,
    plot_run,
    stop_note,
    tracking_errors,
)
from fjrc_controller.experiment.overlays import plot_overlays
from fjrc_controller.experiment.results import (
    LAWS,
    RunKey,
    claims_section,
    corner_statistics,
    of_condition,
    results_table,
)
from fjrc_controller.experiment.run import main as run_main
from fjrc_controller.experiment.scenario import (
    IDEAL,
    Condition,
    available_conditions,
    available_scenarios,
    run_subdir,
)
from fjrc_controller.experiment.series import RunSeries, load_run
from fjrc_controller.experiment.torque_rate import torque_rate_rms_percent
from fjrc_controller.recording.robot_in_bag import ROBOT_TOPICS, RobotInBagError, add_robot_to_bag
from fjrc_msgs_bridge.parameters import ParameterError

RUN_LOG = "fjrc-run.log"  # in <run>/logs/: what fjrc-run and, composed in one process, its nodes print
INTERRUPTED = 130  # fjrc-run's exit code after Ctrl-C or SIGTERM


def run_dir(runs: Path, scenario: str, law: str, condition: str = IDEAL) -> Path:
    return runs / run_subdir(scenario, law, condition)


def run_label(condition: str, scenario: str) -> str:
    """How the progress output names a run's scenario: ``<condition>/<scenario>`` but for the ideal
    condition's runs, named by their scenario alone."""
    return scenario if condition == IDEAL else f"{condition}/{scenario}"


@contextlib.contextmanager
def output_to(path: Path) -> Iterator[None]:
    """Everything this process writes to its stdout and stderr goes to ``path`` meanwhile: Python's
    (``sys.stdout``, ``sys.stderr``, line by line) and C's alike (rclpy's log lines are written by
    rcutils straight to file descriptor 2)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    try:
        with path.open("a", buffering=1) as log:
            os.dup2(log.fileno(), 1)
            os.dup2(log.fileno(), 2)
            try:
                with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
                    yield
            finally:
                os.dup2(saved[0], 1)
                os.dup2(saved[1], 2)
    finally:
        for descriptor in saved:
            os.close(descriptor)


def failure_reason(logs: Path) -> str:
    """Why a run failed, from its logs: the first FATAL or ERROR line (fjrc-run's log first, then
    the nodes'), else fjrc-run's last line."""
    files = [logs / RUN_LOG] + sorted(path for path in logs.glob("*.log") if path.name != RUN_LOG)
    lines = [
        line for path in files if path.is_file() for line in path.read_text(errors="replace").splitlines()
    ]
    for line in lines:
        if "[FATAL]" in line or "[ERROR]" in line:
            return line.strip()
    return lines[-1].strip() if lines else "no output"


def ensure_run(
    runs: Path,
    scenario: str,
    law: str,
    processes: bool,
    progress: Progress,
    condition: str = IDEAL,
    condition_file: str | Path | None = None,
) -> dict | None:
    """The run's metrics: those on disk, or a new run's (its output in ``<run>/logs/``). A run left
    unfinished (a bag, no metrics) is run again from scratch. Ctrl-C in a run raises KeyboardInterrupt.
    ``condition``: the condition's name, ``condition_file`` its name or file as ``fjrc-run
    --conditions`` takes it (default: the name)."""
    directory = run_dir(runs, scenario, law, condition)
    metrics_file = directory / "metrics.json"
    if metrics_file.is_file():
        return json.loads(metrics_file.read_text())
    label = run_label(condition, scenario)
    if directory.exists():
        progress.note(f"fjrc-report: {label}/{law}: discarding the unfinished run in {directory}")
        shutil.rmtree(directory)
    logs = directory / "logs"
    logs.mkdir(parents=True)
    args = ["--scenario", scenario, "--law", law, "--conditions", str(condition_file or condition)]
    args += ["--out", str(directory)]
    with output_to(logs / RUN_LOG):
        code = run_main(args + ([] if processes else ["--in-process"]))
    if code == INTERRUPTED:
        raise KeyboardInterrupt
    if code != 0 or not metrics_file.is_file():
        outcome = "no metrics" if not metrics_file.is_file() else "tabled with its note"
        progress.note(
            f"fjrc-report: {label}/{law} exited {code} ({outcome}): {failure_reason(logs)}"
            f"\n  its logs: {logs}"
        )
    return json.loads(metrics_file.read_text()) if metrics_file.is_file() else None


class Progress:
    """One line for the whole job when ``stream`` is a terminal: a tqdm bar with the step i of n,
    its scenario/law, the time elapsed and the time left, redrawn every second. Elsewhere (a CI
    log, where a bar's carriage returns garble) one plain line per finished step instead.

    A step makes a run or reuses one, then reads its bag. The time left is, for each step to come,
    the mean time of the finished steps of its kind (made or reused): the two differ tenfold."""

    def __init__(self, steps: Sequence[tuple[str, str, bool]], stream: TextIO) -> None:
        """``steps``: (scenario, law, whether the run is to be made) in order."""
        self.steps = list(steps)
        self.stream = stream
        self._took: dict[bool, list[float]] = {True: [], False: []}
        self._index = 0
        self._step_started = self._started = time.monotonic()
        self._width = max((len(f"{s}/{law}") for s, law, _ in self.steps), default=0)
        self._lock = threading.Lock()
        self.bar = tqdm(
            total=len(self.steps),
            file=stream,
            disable=None,  # no bar unless the stream is a terminal
            dynamic_ncols=True,
            desc=self._description(0),
            postfix="?",  # the time left: tqdm writes it as ", <postfix>"
            bar_format="{desc} {percentage:3.0f}%|{bar}| {elapsed} elapsed{postfix} left",
        )
        self._stop = threading.Event()
        if not self.bar.disable:
            threading.Thread(target=self._tick, daemon=True).start()

    def _mean(self, make: bool) -> float | None:
        took = self._took[make]
        if took:
            return sum(took) / len(took)
        return None if make else 0.0  # a reused step before any: reading a bag, a second or so

    def left_s(self) -> float | None:
        """Seconds left (None: not known yet, no run made so far)."""
        with self._lock:
            total = 0.0
            for i, (_, _, make) in enumerate(self.steps[self._index :]):
                mean = self._mean(make)
                if mean is None:
                    return None
                if i == 0:
                    mean = max(0.0, mean - (time.monotonic() - self._step_started))
                total += mean
            return total

    def _left_text(self) -> str:
        left = self.left_s()
        return "?" if left is None else tqdm.format_interval(left)

    def _tick(self) -> None:
        while not self._stop.wait(1.0):
            self.bar.set_postfix_str(self._left_text(), refresh=True)

    def _description(self, index: int) -> str:
        if index >= len(self.steps):
            return ""
        scenario, law, _ = self.steps[index]
        counter = f"{index + 1:>{len(str(len(self.steps)))}}/{len(self.steps)}"
        return f"run {counter} {f'{scenario}/{law}':<{self._width}}"

    def start(self, index: int) -> None:
        """Step ``index`` (from 0) begins."""
        with self._lock:
            self._index, self._step_started = index, time.monotonic()
        self.bar.set_description_str(self._description(index), refresh=False)
        self.bar.set_postfix_str(self._left_text())

    def finished(self, result: str) -> None:
        """The current step is done; ``result`` says how, in a few words."""
        scenario, law, make = self.steps[self._index]
        with self._lock:
            seconds = time.monotonic() - self._step_started
            self._took[make].append(seconds)
            self._index += 1
            self._step_started = time.monotonic()
        self.bar.set_postfix_str(self._left_text(), refresh=False)
        self.bar.update(1)
        if self.bar.disable:
            how = f"made in {seconds:.0f} s" if make else "reused"
            elapsed = tqdm.format_interval(time.monotonic() - self._started)
            print(
                f"fjrc-report: run {self._index}/{len(self.steps)} {scenario}/{law} {how}: {result} "
                f"({elapsed} elapsed, {self._left_text()} left)",
                file=self.stream,
                flush=True,
            )

    def note(self, text: str) -> None:
        """A line above the bar (or among the plain lines)."""
        if self.bar.disable:
            print(text, file=self.stream, flush=True)
        else:
            self.bar.write(text, file=self.stream)

    def close(self) -> None:
        self._stop.set()
        self.bar.close()


def animate_missing(runs: Path, series: dict[RunKey, RunSeries], robot) -> None:
    """The animation of every run that has none (``fjrc-run`` makes one with its figures; a run
    made with ``--no-report`` has none)."""
    started, made = time.monotonic(), 0
    for (condition, scenario, law), run in series.items():
        path = run_dir(runs, scenario, law, condition) / ANIMATION_FILE
        if not path.is_file():
            under = "" if condition == IDEAL else f", {condition}"
            animate_run(run, robot, path, f"{scenario}, {law}{under}")
            made += 1
    if made:
        print(
            f"fjrc-report: animated {_runs(made)} that had no {ANIMATION_FILE} "
            f"({time.monotonic() - started:.0f} s)",
            file=sys.stderr,
        )


def _runs(count: int) -> str:
    return f"{count} run{'' if count == 1 else 's'}"


def _result_words(metrics: dict | None) -> str:
    """A finished run in a few words, for the progress output."""
    if metrics is None:
        return "no result"
    if metrics.get("diverged"):
        return "DIVERGED (stopped)"
    rms, note = metrics["cartesian_error_rms_m"], ""
    if metrics.get("stopped_tracking_lost"):  # as in the table: the errors up to the stop
        rms, note = metrics.get("cartesian_error_rms_until_stop_m", rms), f"; {stop_note(metrics)}"
    return f"RMS tool error {rms * 1e3:.4f} mm{note}"


def collect(
    runs: Path,
    keys: Sequence[RunKey],
    make: bool,
    processes: bool,
    robot,
    progress_stream: TextIO,
    condition_files: Mapping[str, str | Path] | None = None,
) -> tuple[dict, dict, dict]:
    """Every run's metrics (made first where missing and ``make``), its series and corner statistics,
    keyed (condition, scenario, law); ``condition_files``: what ``fjrc-run --conditions`` gets for
    each condition, by its name (default: the name). A run whose metrics lack the torque rate gets
    it from its bag."""
    files = condition_files or {}
    metrics: dict[RunKey, dict | None] = {}
    series: dict[RunKey, RunSeries] = {}
    corner_stats: dict[RunKey, dict[str, float]] = {}
    to_make = [make and not (run_dir(runs, s, law, c) / "metrics.json").is_file() for c, s, law in keys]
    steps = [(run_label(c, s), law, made) for (c, s, law), made in zip(keys, to_make)]
    missing = sum(to_make)
    how = "four node processes a run" if processes else "composed in this process"
    print(
        f"fjrc-report: {_runs(len(keys))} into {runs}/: {missing} to make ({how}), {len(keys) - missing} "
        f"there already; each run's output in {runs}/[<condition>/]<scenario>_<law>/logs/",
        file=progress_stream,
        flush=True,
    )
    progress = Progress(steps, progress_stream)
    try:
        for index, key in enumerate(keys):
            condition, scenario, law = key
            progress.start(index)
            if to_make[index]:
                metrics[key] = ensure_run(
                    runs, scenario, law, processes, progress, condition, files.get(condition)
                )
            else:
                file = run_dir(runs, scenario, law, condition) / "metrics.json"
                metrics[key] = json.loads(file.read_text()) if file.is_file() else None
            bag = run_dir(runs, scenario, law, condition) / "bag"
            if metrics[key] is not None and bag.exists():
                series[key] = load_run(bag, robot.description)
                corner_stats[key] = corner_statistics(series[key], tracking_errors(series[key], robot))
                if "torque_rate_rms_percent" not in metrics[key]:
                    rates = torque_rate_rms_percent(series[key].command_nm)
                    metrics[key]["torque_rate_rms_percent"] = [
                        float(r) if np.isfinite(r) else None for r in rates
                    ]
            progress.finished(_result_words(metrics[key]))
    finally:
        progress.close()
    return metrics, series, corner_stats


def _ablation(args, out: Path, terminal: TextIO) -> tuple[str, int]:
    """The ablation's section of results.md: its runs made (or, ``--collect-only``, those of
    ``<out>/ablation.json``), their table; "" without ``--ablation``. And how many of its runs
    raised (their rows say why)."""
    if not args.ablation:
        return "", 0
    practical = Condition.load(args.ablation_of)
    if args.collect_only:
        rows, results = collect_ablation(out, practical, args.laws)
        if results is None:
            print(f"fjrc-report: no ablation results in {out / ABLATION_RESULTS} to collect", file=terminal)
            return "", 0
    else:
        rows, results = run_ablation(
            out, practical=practical.path, laws=args.laws, processes=args.ablation_processes, stream=terminal
        )
    failed = sum(result["outcome"] == "error" for result in results)
    return "\n" + ablation_section(rows, results, practical), failed


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fjrc-report", description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=Path, default=Path("runs"), help="directory of runs (default runs/)")
    parser.add_argument(
        "--scenarios", nargs="+", default=None, help="default: every scenario in config/scenarios"
    )
    parser.add_argument("--laws", nargs="+", default=list(LAWS))
    parser.add_argument(
        "--conditions",
        nargs="+",
        default=[IDEAL],
        metavar="CONDITION",
        help=f"each a name of config/conditions ({', '.join(available_conditions())}) or a YAML path "
        f"(default: {IDEAL} only)",
    )
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument(
        "--in-process",
        dest="processes",
        action="store_false",
        default=False,
        help="make missing runs with their nodes composed in this process, one executor (the default)",
    )
    mode.add_argument(
        "--processes",
        dest="processes",
        action="store_true",
        default=False,
        help="make missing runs with each node a process of its own, as a user starts them (slower)",
    )
    parser.add_argument("--collect-only", action="store_true", help="do not run anything, use what is there")
    parser.add_argument("--bag", type=Path, help="metrics and figures of this one bag only")
    parser.add_argument("--out", type=Path, help="output directory (default: --runs, or the bag's directory)")
    parser.add_argument(
        "--scenario-label", default="unknown", help="with --bag: scenario name for metrics.json"
    )
    parser.add_argument("--law-label", default="ct_hinf", help="with --bag: law name for metrics.json")
    parser.add_argument(
        "--condition-label", default="unknown", help="with --bag: condition name for metrics.json"
    )
    parser.add_argument(
        "--ablation",
        action="store_true",
        help="also each non-ideality of --ablation-of alone, in the ROS-free closed loop (a section of "
        "results.md; fjrc_controller/experiment/ablation.py)",
    )
    parser.add_argument(
        "--ablation-of", default=PRACTICAL, metavar="CONDITION", help=f"default {PRACTICAL}"
    )
    parser.add_argument(
        "--ablation-processes",
        type=int,
        default=ABLATION_PROCESSES,
        metavar="N",
        help=f"worker processes of the ablation (default {ABLATION_PROCESSES}; 0: in this process)",
    )
    args = parser.parse_args(argv)
    if args.ablation_processes < 0:
        parser.error("--ablation-processes must be >= 0")
    robot = nominal_robot()
    if args.bag:
        out = args.out or args.bag.parent
        out.mkdir(parents=True, exist_ok=True)
        bag_dir = args.bag if args.bag.is_dir() else args.bag.parent
        try:
            urdf_text = Path(robot.description.urdf_path).read_text()
            if add_robot_to_bag(bag_dir, urdf_text, robot):
                print(f"fjrc-report: added {', '.join(ROBOT_TOPICS)} to {bag_dir}")
        except (RobotInBagError, OSError) as error:
            print(f"fjrc-report: the robot is not in the bag: {error}", file=sys.stderr)
        run = load_run(args.bag, robot.description)
        metrics = compute_metrics(
            run, robot, scenario=args.scenario_label, law=args.law_label, condition=args.condition_label
        )
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
        title = f"{args.scenario_label}, {args.law_label}"
        for path in [*plot_run(run, robot, out, title), animate_run(run, robot, out / ANIMATION_FILE, title)]:
            print(f"fjrc-report: wrote {path}")
        print(
            f"fjrc-report: RMS {metrics['cartesian_error_rms_m'] * 1e3:.4f} mm, "
            f"max {metrics['cartesian_error_max_m'] * 1e3:.4f} mm"
        )
        return 0
    try:
        conditions = [Condition.load(name) for name in args.conditions]
        if args.ablation:
            Condition.load(args.ablation_of)
    except ParameterError as error:
        print(f"fjrc-report: {error}", file=sys.stderr)
        return 2
    names = list(dict.fromkeys(condition.name for condition in conditions))
    if len(names) != len(conditions):
        print(f"fjrc-report: --conditions names a condition twice: {args.conditions}", file=sys.stderr)
        return 2
    scenarios = args.scenarios or available_scenarios()
    out = args.out or args.runs
    out.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    keys = [(condition, scenario, law) for condition in names for scenario in scenarios for law in args.laws]
    # the progress goes to the terminal itself: a run's own output is sent to its log (output_to)
    with os.fdopen(os.dup(2), "w", buffering=1) as terminal:
        try:
            metrics, series, corner_stats = collect(
                args.runs,
                keys,
                not args.collect_only,
                args.processes,
                robot,
                terminal,
                # as the user named each: a name of config/conditions or a path
                {condition.name: given for condition, given in zip(conditions, args.conditions)},
            )
            ablation, ablation_failed = _ablation(args, out, terminal)
        except KeyboardInterrupt:
            print(
                f"fjrc-report: interrupted; the finished runs stay in {args.runs}/ and are reused next time",
                file=terminal,
            )
            return INTERRUPTED
    table = results_table(metrics, scenarios, args.laws, names)
    print("fjrc-report: writing the table and the figures", file=sys.stderr, flush=True)
    figures = [
        path
        for condition in names
        for path in plot_overlays(of_condition(series, condition), robot, out, condition)
    ]
    animate_missing(args.runs, series, robot)
    text = (
        "## Results\n\n"
        + table
        + "\n### The paper's claims, in numbers\n\n"
        + claims_section(metrics, corner_stats, names)
        + ablation
    )
    (out / "results.md").write_text(text)
    corners = {f"{run_label(c, s)}/{law}": v for (c, s, law), v in corner_stats.items()}
    (out / "corner_statistics.json").write_text(json.dumps(corners, indent=2))
    print(text)
    print(
        f"fjrc-report: {_runs(len(keys))} in {tqdm.format_interval(time.monotonic() - started)}; the table "
        f"in {out / 'results.md'}, the figures in {out}/*.png ({len(figures)})"
    )
    missing = [key for key, value in metrics.items() if value is None]
    if missing:
        listed = ", ".join(f"{run_label(c, s)}/{law}" for c, s, law in missing)
        print(f"fjrc-report: no result for {listed}", file=sys.stderr)
    if ablation_failed:
        print(f"fjrc-report: {_runs(ablation_failed)} of the ablation raised: see its table", file=sys.stderr)
    return 1 if missing or ablation_failed else 0
