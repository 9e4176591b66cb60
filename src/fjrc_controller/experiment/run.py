"""``fjrc-run``: one closed-loop run of a scenario, recorded, measured and plotted.

Starts the recorder, the simulator, the trajectory node and the controller as four
processes, the way a user types ``ros2 run`` in four terminals (``--in-process``: the
same nodes in one process and one executor; ``--foxglove``: with ``fjrc-foxglove``, the run
live in Foxglove), under a condition of ``config/conditions/`` (``--conditions``, ``ideal`` by
default), waits for the simulator to reach the end
of the scenario, stops the others (SIGINT, then SIGTERM, then SIGKILL after timeouts),
and writes ``metrics.json`` and the figures from the bag. Exit code: non-zero if any
node failed or the run diverged.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import rclpy
import yaml
from rclpy.context import Context
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from fjrc_controller.experiment.idle_poll import IdlePollers
from fjrc_controller.experiment.scenario import (
    IDEAL,
    SETTLE_AFTER_REFERENCE_S,
    Condition,
    Scenario,
    available_conditions,
    available_scenarios,
    run_subdir,
)
from fjrc_msgs_bridge.parameters import ParameterError, config_dir
from fjrc_msgs_bridge.runtime.dds import use_dds_profile, use_isolated_domain
from fjrc_msgs_bridge.runtime.executor import make_executor
from fjrc_msgs_bridge.runtime.node import StopSignals, spin_until_any


@dataclass(frozen=True)
class NodeSpec:
    name: str  # ROS node name (the block in parameter files)
    executable: str  # console script
    factory: str  # "module:Class" for --in-process
    parameter_files: tuple[str, ...]


NODES = (
    NodeSpec(
        "fjrc_recorder",
        "fjrc-record",
        "fjrc_controller.recording.recorder_node:RecorderNode",
        ("recorder.yaml",),
    ),
    NodeSpec("fjrc_sim", "fjrc-sim", "fjrc_sim.node:SimulatorNode", ("simulator.yaml",)),
    NodeSpec(
        "fjrc_trajectory",
        "fjrc-trajectory",
        "fjrc_controller.trajectory.node:TrajectoryNode",
        ("trajectory.yaml",),
    ),
    NodeSpec(
        "fjrc_controller",
        "fjrc-controller",
        "fjrc_controller.control.node:ControllerNode",
        ("lmi.yaml", "controller.yaml"),
    ),
)
# fjrc-run --foxglove: the live view, started after the recorder, before the loop
FOXGLOVE = NodeSpec(
    "fjrc_foxglove",
    "fjrc-foxglove",
    "fjrc_controller.visualization.foxglove_node:FoxgloveNode",
    ("foxglove.yaml",),
)
DRAIN_S = 0.3  # wall time the recorder gets to take in what is in flight before it stops


@dataclass(frozen=True)
class RunPlan:
    scenario: Scenario
    law: str
    out_dir: Path
    duration_s: float
    run_parameter_file: Path
    condition: Condition

    @property
    def bag_dir(self) -> Path:
        return self.out_dir / "bag"

    def parameter_files(self, spec: NodeSpec) -> list[Path]:
        """The node's files in the order they apply (a later one wins): its own, the condition's,
        the scenario's, the run's. A node the condition has no block for takes nothing from it."""
        files = [config_dir() / "robot.yaml"] + [config_dir() / f for f in spec.parameter_files]
        return files + [self.condition.path, self.scenario.path, self.run_parameter_file]

    def ros_args(self, spec: NodeSpec) -> list[str]:
        files = self.parameter_files(spec)
        args = ["--ros-args"]
        for path in files:
            args += ["--params-file", str(path)]
        return args


def planned_reference(scenario: Scenario, condition: Condition | None = None):
    """The reference the trajectory node will publish in this scenario (under ``condition``: a
    condition has no trajectory block, so it plans the same), planned offline."""
    # the planner and the robot model (pinocchio: about 0.5 s to import) only once a run is planned
    from fjrc_controller.trajectory.planner import plan_from_files
    from fjrc_msgs_bridge.parameters import load_parameter_files
    from fjrc_sim.robot import FlexibleJointRobot, RobotDescription

    files = [config_dir() / "robot.yaml", config_dir() / "trajectory.yaml"]
    files += ([] if condition is None else [condition.path]) + [scenario.path]
    parameters = load_parameter_files(files, "fjrc_trajectory")
    robot = FlexibleJointRobot.build(RobotDescription.from_parameters(parameters))
    start_delay_s = float(parameters.get("start_delay_s", 0.0))
    return plan_from_files(robot, files), start_delay_s


def loop_cpu_parameters(cpu: int) -> dict[str, dict]:
    """``--loop-cpu``: the simulator and the controller on ``cpu`` under SCHED_BATCH, the recorder
    on the other CPUs (``ThreadPlacement``): per node, its run parameters."""
    available = sorted(os.sched_getaffinity(0))
    if cpu not in available:
        raise ParameterError(f"--loop-cpu {cpu}: this process may use CPUs {available} only")
    others = [c for c in available if c != cpu]
    loop = {
        node: {"cpu_affinity": [cpu], "batch_scheduling": True} for node in ("fjrc_sim", "fjrc_controller")
    }
    return {**loop, "fjrc_recorder": {"cpu_affinity": others} if others else {}}


def plan_run(
    scenario_name: str,
    law: str | None,
    out_dir: Path,
    duration_s: float | None,
    loop_cpu: int | None = None,
    foxglove_port: int | None = None,
    condition_name: str = IDEAL,
) -> RunPlan:
    scenario = Scenario.load(scenario_name)
    condition = Condition.load(condition_name)
    law = law or scenario.law
    out_dir = out_dir.resolve()
    if (out_dir / "bag").exists():
        raise FileExistsError(f"{out_dir / 'bag'} exists: choose another --out or remove it")
    out_dir.mkdir(parents=True, exist_ok=True)
    planned, start_delay_s = planned_reference(scenario, condition)
    if duration_s is None:
        duration_s = start_delay_s + planned.duration_s + SETTLE_AFTER_REFERENCE_S
    run_file = out_dir / "run_parameters.yaml"
    parameters = {
        "fjrc_recorder": {"bag_path": str(out_dir / "bag")},
        "fjrc_sim": {
            "duration_s": float(duration_s),
            # at rest where the reference starts, springs wound against gravity
            "initial_q_rad": planned.start_position_rad.tolist(),
        },
        "fjrc_controller": {"law": law},
    }
    if loop_cpu is not None:
        for node, placement in loop_cpu_parameters(loop_cpu).items():
            parameters[node].update(placement)
    if foxglove_port is not None:
        parameters["fjrc_foxglove"] = {"port": foxglove_port}
    run_file.write_text(
        yaml.safe_dump(
            {node: {"ros__parameters": values} for node, values in parameters.items()}, sort_keys=False
        )
    )
    return RunPlan(scenario, law, out_dir, float(duration_s), run_file, condition)


class _LoggedProcess:
    """A node process whose output goes to ``<out>/logs/<node>.log`` and is scanned for a line."""

    def __init__(self, spec: NodeSpec, args: list[str], log_path: Path, env: dict[str, str]) -> None:
        executable = Path(sys.executable).with_name(spec.executable)
        self.spec = spec
        self.log_path = log_path
        self._seen: list[str] = []
        self._lock = threading.Lock()
        self.process = subprocess.Popen(
            [str(executable), *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=env,
            text=True,
            start_new_session=True,
        )
        self._reader = threading.Thread(target=self._pump, daemon=True)
        self._reader.start()

    def _pump(self) -> None:
        with self.log_path.open("w") as log:
            for line in self.process.stdout:
                log.write(line)
                log.flush()
                with self._lock:
                    self._seen.append(line)

    def wait_for_line(self, text: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if any(text in line for line in self._seen):
                    return True
            if self.process.poll() is not None:
                return False
            time.sleep(0.02)
        return False

    def stop(self, grace_s: float = 10.0) -> int:
        """SIGINT, then SIGTERM, then SIGKILL; returns the exit code (negative: killed)."""
        for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
            if self.process.poll() is not None:
                break
            self.process.send_signal(sig)
            try:
                self.process.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                continue
        self._reader.join(timeout=5.0)
        return self.process.wait()


# Discovery between processes took seconds now and then under load: a recorder that had not yet
# found the simulator's topics when a short run ended recorded none of its states. The lockstep
# loop does not advance before the controller answers, so the controller (and trajectory) start
# only once the recorder records the states (or after this long, with a warning).
# The same at the end: a run stopped before the recorder has found the controller's or the
# trajectory node's topics has none of them (seen in 0.2 s runs with --loop-cpu: the recorder found
# the commands 0.5 s after the simulator had finished). Once it has, the writers' transient-local
# history brings it all, and each node stops only once its subscribers have taken everything
# (fjrc_msgs_bridge.runtime.delivery.deliver_pending).
# the simulator node's measured and true states (fjrc_sim.node's *_TOPIC names; importing it here would
# import pinocchio before anything is planned)
STATE_TOPICS = ("/joint_states", "/motor_states", "/sim/true_joint_states", "/sim/true_motor_states")
OUTPUT_TOPICS = (
    "/effort_controller/commands",
    "/effort_controller/internals",
    "/effort_controller/joint_trajectory",
    "/trajectory/tool_path",
)
RECORDER_DISCOVERY_WAIT_S = 30.0
STOP_DISCOVERY_WAIT_S = 10.0  # s: the same wait when a signal stops the run, shorter


def _wait_until_recorded(
    recorder: _LoggedProcess, topics: Sequence[str], timeout_s: float, then: str
) -> None:
    deadline = time.monotonic() + timeout_s
    for topic in topics:
        if not recorder.wait_for_line(f"recording {topic} ", max(0.0, deadline - time.monotonic())):
            print(
                f"fjrc-run: the recorder has not found {topic} after {timeout_s:.0f} s; {then}",
                file=sys.stderr,
            )
            return


def run_processes(plan: RunPlan, wall_timeout_s: float, nodes: Sequence[NodeSpec] = NODES) -> dict[str, int]:
    """The nodes (the four of a run, or ``nodes``) as separate processes; returns each node's exit code."""
    env = dict(os.environ)  # with the run's domain (main)
    logs = plan.out_dir / "logs"
    logs.mkdir(exist_ok=True)
    processes: dict[str, _LoggedProcess] = {}
    codes: dict[str, int] = {}
    try:
        for spec in nodes:
            processes[spec.name] = _LoggedProcess(spec, plan.ros_args(spec), logs / f"{spec.name}.log", env)
            if spec.name == "fjrc_recorder" and not processes[spec.name].wait_for_line("recording to", 60.0):
                raise RuntimeError(f"the recorder did not start: see {logs / 'fjrc_recorder.log'}")
            if spec.name == "fjrc_sim":
                _wait_until_recorded(
                    processes["fjrc_recorder"], STATE_TOPICS, RECORDER_DISCOVERY_WAIT_S, "starting anyway"
                )
        simulator = processes["fjrc_sim"].process
        try:
            codes["fjrc_sim"] = simulator.wait(timeout=wall_timeout_s)
        except subprocess.TimeoutExpired:
            print(
                f"fjrc-run: the simulator did not finish within {wall_timeout_s:.0f} s of wall time",
                file=sys.stderr,
            )
            codes["fjrc_sim"] = processes["fjrc_sim"].stop()
            codes["timeout"] = 1
        else:
            _wait_until_recorded(
                processes["fjrc_recorder"], OUTPUT_TOPICS, RECORDER_DISCOVERY_WAIT_S, "stopping anyway"
            )
    finally:
        recorder = processes.get("fjrc_recorder")
        if recorder is not None and "fjrc_sim" not in codes:
            # stopped by a signal before the run's end: as at the end, stop only once the recorder
            # records what the controller and the trajectory send (their history then brings it
            # every message it missed); a second signal skips the wait
            try:
                _wait_until_recorded(recorder, OUTPUT_TOPICS, STOP_DISCOVERY_WAIT_S, "stopping anyway")
            except KeyboardInterrupt:
                pass
        # Controller and trajectory first (together: each may wait up to a heartbeat period for
        # the recorder to acknowledge its last messages), the recorder last, so it sees everything.
        first = ("fjrc_controller", "fjrc_trajectory", FOXGLOVE.name)
        for names in (first, ("fjrc_sim",), ("fjrc_recorder",)):
            stopping = [processes[name] for name in names if name in processes]
            stoppers = [threading.Thread(target=process.stop) for process in stopping]
            for stopper in stoppers:
                stopper.start()
            for stopper in stoppers:
                stopper.join()
            for process in stopping:
                codes.setdefault(process.spec.name, process.process.wait())
    return codes


def run_in_process(plan: RunPlan, specs: Sequence[NodeSpec] = NODES) -> dict[str, int]:
    """The same nodes in this process, one executor, until the simulator ends the run.

    SIGINT and SIGTERM stop the nodes as over processes (what is in flight taken in, the bag
    finished: :class:`StopSignals`), then raise KeyboardInterrupt."""
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    executor = make_executor(context)
    nodes = {}
    codes = {spec.name: 0 for spec in specs}
    with StopSignals() as signals:
        try:
            for spec in specs:
                module, cls = spec.factory.split(":")
                node_class = getattr(importlib.import_module(module), cls)
                nodes[spec.name] = node_class(context=context, cli_args=plan.ros_args(spec))
                executor.add_node(nodes[spec.name])
            end = nodes["fjrc_sim"].stop_request
            spin_until_any(executor, context, [end.future, signals.future])
            if end.requested is not None:
                codes["fjrc_sim"] = end.requested.exit_code
                if end.requested.exit_code:
                    print(f"fjrc-run: {end.requested}", file=sys.stderr)
            else:
                # stopped mid-run: as over processes, the controller and the trajectory go first, so
                # the loop stalls (an executor kept busy does not return from the timed drains below)
                for name in ("fjrc_controller", "fjrc_trajectory"):
                    executor.remove_node(nodes[name])
        finally:
            # as over processes: what is in flight is answered and taken in (the controller answers
            # the simulator's last state), the nodes send their last counters, the recorder takes
            # those in, then everything stops (the stopped simulator advances no more)
            if context.ok():
                executor.spin_until_future_complete(Future(), timeout_sec=DRAIN_S)
                for node in nodes.values():
                    if hasattr(node, "on_stop"):
                        node.on_stop()
                executor.spin_until_future_complete(Future(), timeout_sec=DRAIN_S)
            for node in reversed(nodes.values()):
                node.destroy_node()
            executor.shutdown()
            context.try_shutdown()
    if signals.received and end.requested is None:
        raise KeyboardInterrupt
    return codes


def _raise_keyboard_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fjrc-run", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--scenario", default="nominal", help=f"one of {', '.join(available_scenarios())} or a YAML path"
    )
    parser.add_argument("--law", help="control law (default: the scenario's)")
    parser.add_argument(
        "--conditions",
        default=IDEAL,
        metavar="CONDITION",
        help=f"how the plant is measured and driven: one of {', '.join(available_conditions())} "
        f"(config/conditions/) or a YAML path (default {IDEAL})",
    )
    parser.add_argument(
        "--out",
        type=Path,
        help="output directory (default runs/<scenario>_<law>, under another condition "
        "runs/<condition>/<scenario>_<law>)",
    )
    parser.add_argument("--duration", type=float, help="sim seconds to run (default: the reference plus 1 s)")
    parser.add_argument("--in-process", action="store_true", help="all nodes in this process, one executor")
    parser.add_argument("--timeout", type=float, default=900.0, help="wall-time limit in s (default 900)")
    parser.add_argument("--no-report", action="store_true", help="skip metrics and figures")
    parser.add_argument(
        "--idle-poll",
        action="store_true",
        help="keep every CPU busy at idle priority while the run lasts, so that none halts between "
        "periods (for realtime runs on a VM: see fjrc_controller/experiment/idle_poll.py)",
    )
    parser.add_argument(
        "--loop-cpu",
        type=int,
        metavar="CPU",
        help="simulator and controller on this CPU under SCHED_BATCH, the recorder on the others: "
        "a lockstep loop over processes then runs in turn on one CPU (config/controller.yaml)",
    )
    parser.add_argument(
        "--foxglove", action="store_true", help="serve the run live to Foxglove as well (fjrc-foxglove)"
    )
    parser.add_argument(
        "--foxglove-port",
        type=int,
        metavar="PORT",
        help="with --foxglove: serve on this port (default: config/foxglove.yaml's)",
    )
    args = parser.parse_args(argv)
    if args.loop_cpu is not None and args.in_process:
        parser.error("--loop-cpu places the nodes' processes: not with --in-process")
    if args.foxglove_port is not None and not args.foxglove:
        parser.error("--foxglove-port is for --foxglove")
    nodes = NODES[:1] + (FOXGLOVE,) + NODES[1:] if args.foxglove else NODES
    try:
        scenario = Scenario.load(args.scenario)
        condition = Condition.load(args.conditions)
        law = args.law or scenario.law
        out = args.out or Path("runs") / run_subdir(scenario.name, law, condition.name)
        plan = plan_run(
            args.scenario, law, out, args.duration, args.loop_cpu, args.foxglove_port, args.conditions
        )
        if law == "ct_hinf":
            # the synthesis (cvxpy: about 4 s to import) only for the law that needs its certificate
            from fjrc_controller.synthesis.cli import default_parameter_files, ensure_certificate
            from fjrc_msgs_bridge.parameters import load_parameter_files

            ensure_certificate(load_parameter_files(default_parameter_files(), "fjrc_synthesize"))
    except (ParameterError, FileExistsError) as error:
        print(f"fjrc-run: {error}", file=sys.stderr)
        return 2
    # a domain of the run's own unless the user set one, for the node processes and in-process alike
    domain = use_isolated_domain("run")
    use_dds_profile()  # for the nodes it starts, and its own in-process ones
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    print(
        f"fjrc-run: {plan.scenario.name} with {plan.law}, condition {plan.condition.name}, "
        f"{plan.duration_s:.2f} s of sim time "
        f"-> {plan.out_dir} "
        f"(ROS_DOMAIN_ID {domain}{', idle polling' if args.idle_poll else ''}"
        f"{'' if args.loop_cpu is None else f', loop on CPU {args.loop_cpu}'})"
    )
    if args.foxglove:
        # the node's module (the Foxglove SDK, pinocchio) only for a run that serves Foxglove
        from fjrc_controller.visualization.foxglove_node import configured_url

        url = configured_url(args.foxglove_port)
        print(f"fjrc-run: live in Foxglove: Open connection > Foxglove WebSocket > {url}")
    started = time.monotonic()
    if not args.in_process:
        # SIGTERM takes the same way out as Ctrl-C: every node stopped, the bag finished
        # (in-process, run_in_process handles both). SIGINT too, explicitly: a process started in the
        # background by a non-interactive shell inherits SIGINT ignored, and Python then keeps it so
        signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)
        signal.signal(signal.SIGINT, _raise_keyboard_interrupt)
    try:
        with IdlePollers() if args.idle_poll else contextlib.nullcontext():
            if args.in_process:
                codes = run_in_process(plan, nodes)
            else:
                codes = run_processes(plan, args.timeout, nodes)
    except KeyboardInterrupt:
        print(f"fjrc-run: interrupted; nodes stopped, bag finished in {plan.bag_dir}", file=sys.stderr)
        return 130
    except ParameterError as error:  # in-process, a node refused its parameters (over processes: exit code)
        print(f"fjrc-run: {error}", file=sys.stderr)
        return 2
    wall_s = time.monotonic() - started
    # the robot model (pinocchio: about 0.5 s to import) only once there is a bag to draw it in
    from fjrc_controller.recording.robot_in_bag import RobotInBagError, add_configured_robot_to_bag

    try:
        add_configured_robot_to_bag(plan.bag_dir)
    except (RobotInBagError, ParameterError, OSError) as error:
        print(f"fjrc-run: the robot (/robot_description, /tf) is not in the bag: {error}", file=sys.stderr)
    failed = {name: code for name, code in codes.items() if code != 0}
    print(f"fjrc-run: nodes finished after {wall_s:.1f} s of wall time: {codes}")
    status = {
        "exit_codes": codes,
        "wall_time_s": wall_s,
        "diverged": codes.get("fjrc_sim", 0) != 0,
        "idle_poll": args.idle_poll,
        "loop_cpu": args.loop_cpu,
    }
    (plan.out_dir / "run_status.json").write_text(json.dumps(status, indent=2))
    if not args.no_report:
        # the metrics and figures (matplotlib: about 1.5 s to import) only when they are made
        from fjrc_controller.experiment.metrics import stop_note, write_run_results

        metrics = write_run_results(
            plan.bag_dir,
            plan.out_dir,
            scenario=plan.scenario.name,
            law=plan.law,
            condition=plan.condition.name,
            status=status,
        )
        print(
            f"fjrc-run: {metrics['duration_s']:.2f} s simulated ({metrics['duration_s'] / wall_s:.2f}x real "
            f"time); tool error RMS {metrics['cartesian_error_rms_m'] * 1e3:.4f} mm, max "
            f"{metrics['cartesian_error_max_m'] * 1e3:.4f} mm; metrics in {plan.out_dir / 'metrics.json'}"
        )
        if metrics["stopped_tracking_lost"]:
            until = ""
            if "cartesian_error_rms_until_stop_m" in metrics:
                until = (
                    f" (RMS {metrics['cartesian_error_rms_until_stop_m'] * 1e3:.4f} mm, max "
                    f"{metrics['cartesian_error_max_until_stop_m'] * 1e3:.4f} mm)"
                )
            print(
                f"fjrc-run: {stop_note(metrics)}{until}; the whole-run errors above include the hold after it"
            )
    if failed:
        print(f"fjrc-run: failed: {failed}", file=sys.stderr)
        return 1
    return 0
