"""``fjrc-sim``: the simulator node (``fjrc_sim``) around :class:`fjrc_sim.simulator.Simulator`.

Subscribes ``/effort_controller/commands`` (6 motor torques); publishes ``/clock`` (every
``clock_period_s`` of sim time and with every re-published state, before the state of that
instant), ``/joint_states`` (link side: q, q', elastic torque h = K (theta - q)) and
``/motor_states`` (motor side: theta, theta', applied torque) as the drives measure them
(``Simulator.measured_vector``, ``sensors.*``: h from the measured positions), the same two for
the true state on ``/sim/true_joint_states`` and ``/sim/true_motor_states`` (for measurement
and recording only: no controller subscribes them; equal to the measured ones with exact
sensors), all stamped in simulated time, and its counters on ``/diagnostics`` (among them the
drives' protection, ``fjrc_sim.drive``: periods rate-limited, gearbox trips and periods of
protective hold per joint; each trip is logged as an ERROR, each recovery as a WARN, once, with
the joint and its elastic torque). The simulator is the clock source: it runs on wall time
itself and refuses ``use_sim_time: true``.

- ``mode: lockstep``: the initial state is published at start; each accepted command advances
  one control period and the new state is published. Whenever a whole
  ``lockstep_republish_period_s`` (wall) passes without a command, the current state is
  published again (same stamp; counted as ``republished_states``): before the first command,
  so late subscribers get it, and after a lost command or a controller restart, so the loop
  resumes. The controller answers a state it has already answered with the same command,
  without computing again (fjrc_controller.control.node). A command that says which state it answers
  (``fjrc_msgs_bridge.commands``) is applied only to that state: a late or re-sent one for a
  state already advanced past is dropped (``stale_commands``), so each state gets one command.
- ``mode: realtime``: the node's threads run under SCHED_FIFO at ``realtime_thread_priority``
  (when the process may: else it says so and runs on), and a wall timer at the control rate
  advances with the last command held (the newest by the state it answers: one answering an older
  state than the command in force, overtaken on its way, is dropped and counted as
  ``superseded_commands``, and does not restart the command timeout);
  with none yet, or none for ``command_timeout_s``, the motors hold (simulator.py). Each tick
  advances sim time by exactly one period: a late tick delays sim time, it never skips.
  From the first command on, the node also measures the loop (:class:`RealtimeLoopStats`,
  published with the counters): a period misses its deadline when no command answering the
  state published at its start has arrived by the next tick; the latency of a command is the
  wall time from the publication of the state it answers to its receipt here. And per period,
  the age of the command in force (``fjrc_msgs_bridge.runtime.latency.CommandAge``: the
  period's index minus that of the state the command answers, 0 when it answers the state the
  period starts from; periods without a fresh command), published on
  ``/fjrc_sim/command_latency`` (``fjrc_msgs_bridge.scalars``, the figures
  ``COMMAND_AGE_FIGURES``) and, over the last ``latency.window_s``, with the counters. In
  lockstep every command answers the state it advances from (age 0): nothing is measured.

The node says its mode (``lockstep`` or ``realtime``, std_msgs/String) on the latched
``/fjrc_sim/mode``: the controller's scheduling follows it (``realtime_thread_priority`` there).

A command of the wrong length or with a non-finite value is rejected (counted per check,
warned about at most once a second) and the last good one stays. A diverged state is never
published: the node logs why (FATAL) and stops with exit code 1. With ``duration_s`` > 0 it
logs the end (INFO) and stops with exit code 0 once sim time reaches it. Either way it ends
through its ``stop_request`` (``fjrc_msgs_bridge.runtime.node.StopRequest``), nothing raised.

``fjrc-sim --print-modes [--q q1,..,q6] [--ros-args --params-file ...]`` prints the elastic
modes of the simulated plant and the integrator choice, and exits.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from fjrc_msgs_bridge.commands import CommandDecoder
from fjrc_msgs_bridge.diagnostics import ERROR, OK, WARN, diagnostics_msg
from fjrc_msgs_bridge.errors import MessageRejected
from fjrc_msgs_bridge.parameters import ParameterError, ParameterReader, load_parameter_files
from fjrc_msgs_bridge.runtime.latency import COMMAND_AGE_FIGURES, WINDOW_KEY, CommandAge, window_periods
from fjrc_msgs_bridge.runtime.node import (
    LogThrottle,
    StopRequest,
    default_parameter_files,
    node_parameters,
    run_node,
)
from fjrc_msgs_bridge.runtime.scheduling import LOOP_MODE_TOPIC, ThreadPlacement, use_fifo_scheduling
from fjrc_msgs_bridge.scalars import ScalarsEncoder
from fjrc_msgs_bridge.serialized import ClockLayout, JointStateLayout
from fjrc_sim.drive import DriveMode
from fjrc_sim.modes import elastic_modes, format_modes
from fjrc_sim.robot import N_JOINTS, RobotDescription
from fjrc_sim.simulator import (
    NODE_NAME,
    SimulationDiverged,
    Simulator,
    SimulatorConfig,
    build_plant_robot,
    choose_substeps,
    read_configuration,
)

PARAMETER_FILES = ["simulator.yaml"]
PUBLISHER_DEPTH = 10_000  # states kept for slow subscribers (the recorder): 10 s at 1 kHz, ~3 MB a topic
COMMAND_TOPIC = "/effort_controller/commands"
JOINT_STATES_TOPIC = "/joint_states"  # measured link side
MOTOR_STATES_TOPIC = "/motor_states"  # measured motor side
TRUE_JOINT_STATES_TOPIC = "/sim/true_joint_states"  # true link side, same layout
TRUE_MOTOR_STATES_TOPIC = "/sim/true_motor_states"  # true motor side, same layout
COMMAND_LATENCY_TOPIC = "/fjrc_sim/command_latency"


class RealtimeLoopStats:
    """Deadline misses, command latency and tick jitter of the realtime loop (wall clock, s).

    The node calls :meth:`tick` at the start of each timer tick, :meth:`published` when it
    publishes a state and :meth:`command` when a command arrives. Counting starts with the
    first command. A period (tick to tick) misses when the state published at its start got no
    answer before its end. A command that names the state it answers
    (``fjrc_msgs_bridge.commands``) is matched to that state's publication; one that does not is
    taken to answer the latest state. Latencies and tick intervals go into 10 us bins (up to
    50 ms; beyond, into an overflow count), so percentiles cost nothing per tick.
    """

    BIN_S = 1e-5
    BINS = 5000
    RING = 1024  # publications remembered for matching answers (1 s at 1 kHz)

    def __init__(self, period_ns: int) -> None:
        self._period_ns = period_ns
        self._ring_stamps = [-1] * self.RING
        self._ring_walls = [0.0] * self.RING
        self._latency_bins = np.zeros(self.BINS + 1, dtype=np.int64)  # last: overflow or unmatched
        self._interval_bins = np.zeros(self.BINS + 1, dtype=np.int64)
        self._latest_ns = -1
        self._latest_answered = False
        self._first_command_s: float | None = None
        self._last_tick_s: float | None = None
        self.periods = 0
        self.misses = 0
        self.commands = 0

    def _bin(self, seconds: float) -> int:
        return min(int(seconds / self.BIN_S), self.BINS)

    def tick(self, wall_s: float) -> None:
        if self._first_command_s is not None and self._last_tick_s is not None:
            self.periods += 1
            if not self._latest_answered:
                self.misses += 1
            self._interval_bins[self._bin(wall_s - self._last_tick_s)] += 1
        self._last_tick_s = wall_s

    def published(self, stamp_ns: int, wall_s: float) -> None:
        slot = (stamp_ns // self._period_ns) % self.RING
        self._ring_stamps[slot] = stamp_ns
        self._ring_walls[slot] = wall_s
        self._latest_ns = stamp_ns
        self._latest_answered = False

    def command(self, answers_ns: int | None, wall_s: float) -> tuple[int, float]:
        """(the stamp the command answers, its latency in s, NaN if its state is not remembered)."""
        if self._first_command_s is None:
            self._first_command_s = wall_s
        self.commands += 1
        stamp = self._latest_ns if answers_ns is None else answers_ns
        slot = (stamp // self._period_ns) % self.RING
        latency_s = float("nan")
        if stamp >= 0 and self._ring_stamps[slot] == stamp:
            latency_s = wall_s - self._ring_walls[slot]
            self._latency_bins[self._bin(latency_s)] += 1
        else:
            self._latency_bins[self.BINS] += 1
        if stamp == self._latest_ns:
            self._latest_answered = True
        return stamp, latency_s

    @classmethod
    def _percentile_us(cls, bins: np.ndarray, q: float) -> float:
        """Upper edge of the bin holding the q-th percentile, us (inf if in the overflow)."""
        total = int(bins.sum())
        if total == 0:
            return float("nan")
        index = int(np.searchsorted(np.cumsum(bins), q / 100.0 * total))
        return float("inf") if index >= cls.BINS else (index + 1) * cls.BIN_S * 1e6

    def counters(self) -> dict[str, int | float]:
        window_s = 0.0
        if self._first_command_s is not None and self._last_tick_s is not None:
            window_s = max(0.0, self._last_tick_s - self._first_command_s)
        rate = (lambda count: count / window_s) if window_s > 0.0 else (lambda count: 0.0)
        return {
            "realtime_window_s": window_s,
            "realtime_periods": self.periods,
            "deadline_misses": self.misses,
            "deadline_miss_ratio": self.misses / self.periods if self.periods else 0.0,
            "control_rate_hz": rate(self.periods - self.misses),
            "tick_rate_hz": rate(self.periods),
            "commands_received": self.commands,
            "command_latency_us_p50": self._percentile_us(self._latency_bins, 50),
            "command_latency_us_p99": self._percentile_us(self._latency_bins, 99),
            "command_latency_us_max": self._percentile_us(self._latency_bins, 100),
            "commands_unmatched_or_over_50ms": int(self._latency_bins[self.BINS]),
            "tick_interval_us_p99": self._percentile_us(self._interval_bins, 99),
            "tick_interval_us_max": self._percentile_us(self._interval_bins, 100),
        }


def read_node_configuration(
    params: Mapping[str, Any],
) -> tuple[SimulatorConfig, RobotDescription, ThreadPlacement, int]:
    """As :func:`fjrc_sim.simulator.read_configuration`, the simulator keeps wall time, where
    the node's threads run, and the latency window in control periods."""
    if params.get("use_sim_time", False) is not False:
        raise ParameterError(f"{NODE_NAME}: 'use_sim_time' must be false: the simulator publishes /clock")
    config, description = read_configuration(params)
    read = ParameterReader(params, NODE_NAME)
    window = window_periods(read.number(WINDOW_KEY), config.control_period_s, WINDOW_KEY, NODE_NAME)
    return config, description, ThreadPlacement.from_parameters(read), window


class SimulatorNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, automatically_declare_parameters_from_overrides=True, **kwargs)
        self.config, description, placement, window = read_node_configuration(node_parameters(self))
        self.sim = Simulator(self.config, description)
        self.rejected: Counter[str] = Counter()
        self._log = LogThrottle()
        self._stiffness = self.sim.robot.stiffness_nm_per_rad
        self._duration_ns = round(self.config.duration_s * 1e9)
        self._stopped = False  # at the end of duration_s or diverged: advances no more
        self.stop_request = StopRequest()
        self._diagnostics_period_ns = round(self.config.diagnostics_period_s * 1e9)
        self._next_diagnostics_ns = self._diagnostics_period_ns
        self._next_clock_ns = 0
        self._clock_period_ns = self.config.clock_period_ns  # a property that rounds: read once

        qos = QoSProfile(depth=10)  # reliable: a lost state would stall the lockstep loop
        # Reliable only covers what the writer still holds: a subscriber that falls behind by more
        # than the depth (a recorder busy for 80 ms lost 115 states at depth 10) misses the rest.
        # Transient-local: a transient-local subscriber that matches late (the recorder, after a
        # restart of this node) still gets what was sent before; volatile ones (the controller) do not.
        outputs = QoSProfile(depth=PUBLISHER_DEPTH, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._clock_pub = self.create_publisher(Clock, "/clock", outputs)
        self._link_pub = self.create_publisher(JointState, JOINT_STATES_TOPIC, outputs)
        self._motor_pub = self.create_publisher(JointState, MOTOR_STATES_TOPIC, outputs)
        self._true_link_pub = self.create_publisher(JointState, TRUE_JOINT_STATES_TOPIC, outputs)
        self._true_motor_pub = self.create_publisher(JointState, TRUE_MOTOR_STATES_TOPIC, outputs)
        # volatile like every node's: a recorder that subscribed transient-local would be
        # incompatible with the other nodes' /diagnostics publishers
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", qos)
        # serialized in and out (fjrc_msgs_bridge.serialized): rclpy's message conversions are most
        # of a period's messaging cost
        self._clock_msg = ClockLayout()
        self._link_msg = JointStateLayout(description.joint_names)
        self._motor_msg = JointStateLayout(description.joint_names)
        self._commands = CommandDecoder(N_JOINTS)
        self.create_subscription(Float64MultiArray, COMMAND_TOPIC, self._on_command, qos, raw=True)

        self.republished_states = 0
        self.stale_commands = 0
        self.superseded_commands = 0  # realtime: answers to older states than the command in force
        self._newest_answer_ns = -1
        self.realtime_stats: RealtimeLoopStats | None = None
        self.command_age: CommandAge | None = None
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._mode_pub = self.create_publisher(String, LOOP_MODE_TOPIC, latched)
        self._mode_pub.publish(String(data=self.config.mode))
        placed = placement.apply()
        if placed:
            self.get_logger().info(placed)
        if self.config.mode == "realtime":
            self.realtime_stats = RealtimeLoopStats(self.config.control_period_ns)
            self.command_age = CommandAge(self.config.control_period_ns, window)
            self._latency_msg = ScalarsEncoder(COMMAND_AGE_FIGURES)
            self._latency_pub = self.create_publisher(Float64MultiArray, COMMAND_LATENCY_TOPIC, outputs)
            if self.config.realtime_thread_priority:
                refused = use_fifo_scheduling(self.config.realtime_thread_priority)
                if refused:
                    self.get_logger().warning(refused)
        self._step_at_last_republish_check = 0
        if self.config.mode == "lockstep":
            self.create_timer(self.config.lockstep_republish_period_s, self._republish_if_stalled)
        else:
            self.create_timer(self.config.control_period_s, self._on_realtime_tick)
        scaling = self.config.plant
        length = f"{self.config.duration_s:g} s of sim time" if self._duration_ns else "until stopped"
        self.get_logger().info(
            f"{self.config.mode} mode, {length}; plant: link inertia x{scaling.link_inertia_scale.tolist()}, "
            f"payload {scaling.payload_mass_kg:g} kg, its centre of mass moved by "
            f"{scaling.payload_com_offset_m.tolist()} m, "
            f"stiffness x{scaling.stiffness_scale.tolist()}, damping x{scaling.damping_scale.tolist()}; "
            f"{self.sim.integrator.summary(self.config.control_period_s)}; "
            f"{self.config.sensors.summary()}, actuation delay {self.config.actuation_delay_periods} periods"
        )
        self._started_wall_s = time.monotonic()
        self._publish_state()

    # -- callbacks --------------------------------------------------------------------
    def _on_command(self, data: bytes) -> None:
        try:
            command, answers_ns = self._commands.decode(data)
        except MessageRejected as error:
            self.rejected[error.check] += 1
            if self._log.due("rejected command", 1.0):
                self.get_logger().warning(f"rejected command ({error}); keeping the last good one")
            return
        if self.realtime_stats is not None:
            if answers_ns is not None and answers_ns < self._newest_answer_ns:
                self.superseded_commands += 1
                return
            if answers_ns is not None:
                self._newest_answer_ns = answers_ns
            now_s = time.monotonic()
            self.command_age.received(*self.realtime_stats.command(answers_ns, now_s))
            self.sim.submit(command, now_s)
            return
        if answers_ns is not None and answers_ns != self.sim.time_ns:
            self.stale_commands += 1
            return
        self._advance(command)

    def _on_realtime_tick(self) -> None:
        self.realtime_stats.tick(time.monotonic())
        period, holds = self.sim.step_count, self.sim.hold_periods
        self._advance(None)
        stepped = self.sim.step_count == period + 1  # no period runs once stopped (the end, a divergence)
        if stepped and self.command_age.applied(period, commanded=self.sim.hold_periods == holds):
            self._latency_pub.publish(self._latency_msg.encode(self.command_age.figures(period)))

    def _republish_if_stalled(self) -> None:
        if self.sim.step_count == self._step_at_last_republish_check and not self._stopped:
            self.republished_states += 1
            self._publish_state(republished=True)
        self._step_at_last_republish_check = self.sim.step_count

    def _advance(self, command: np.ndarray | None) -> None:
        if self._stopped:  # composed in one process the node outlives its end: it stays there
            return
        try:
            if command is None:
                self.sim.advance_realtime(time.monotonic())
            else:
                self.sim.advance(command)
        except SimulationDiverged as error:
            reason = f"simulation diverged, stopping: {error}"
            self._stopped = True
            self.get_logger().fatal(reason)
            self._publish_diagnostics(ERROR, reason)
            self.stop_request.request(1, reason)
            return
        for event in self.sim.drive_events:  # a gearbox trip or recovery: said once, as it happens
            describe = event.describe(self.sim.robot.description.joint_names)
            if event.mode is DriveMode.GEARBOX_HOLD:
                self.get_logger().error(describe)
            else:
                self.get_logger().warning(describe)
        self._publish_state()
        now_ns = self.sim.time_ns
        if self._duration_ns and now_ns >= self._duration_ns:
            wall_s = time.monotonic() - self._started_wall_s
            reason = (
                f"end of run: reached duration_s = {self.config.duration_s:g} s of sim time after "
                f"{wall_s:.2f} s of wall time ({self.config.duration_s / wall_s:.2f}x real time)"
            )
            self._stopped = True
            self.get_logger().info(reason)
            self._publish_diagnostics(OK, reason)
            self.stop_request.request(0, reason)
            return
        if now_ns >= self._next_diagnostics_ns:
            self._next_diagnostics_ns += self._diagnostics_period_ns
            self._publish_diagnostics()

    @property
    def sim_time_s(self) -> float:
        """Where the simulation is (``run_node`` says it when the node stops on a signal)."""
        return self.sim.time_s

    # -- publishing -------------------------------------------------------------------
    def _publish_state(self, republished: bool = False) -> None:
        stamp = self.sim.time_ns
        n, k, applied = N_JOINTS, self._stiffness, self.sim.applied_torque
        if self.realtime_stats is not None:
            self.realtime_stats.published(stamp, time.monotonic())
        # the first state of each clock period, and every re-published one: a stalled loop says
        # its time again with its state
        if stamp >= self._next_clock_ns or republished:
            self._next_clock_ns = stamp + self._clock_period_ns
            self._clock_pub.publish(self._clock_msg.fill(stamp))
        # measured first (the controller waits for it), then the true state; each fill is a copy
        for x, link_pub, motor_pub in (
            (self.sim.measured_vector, self._link_pub, self._motor_pub),
            (self.sim.plant.state_vector, self._true_link_pub, self._true_motor_pub),
        ):
            q, theta = x[:n], x[2 * n : 3 * n]
            link_pub.publish(self._link_msg.fill(stamp, q, x[n : 2 * n], k * (theta - q)))
            motor_pub.publish(self._motor_msg.fill(stamp, theta, x[3 * n :], applied))

    def counters(self) -> dict[str, int | float]:
        """Everything the node counts, as published on /diagnostics."""
        values: dict[str, int | float] = {
            "sim_time_s": self.sim.time_s,
            "substeps": self.sim.integrator.substeps,
            "rejected_messages": sum(self.rejected.values()),
        }
        values.update({f"rejected_{check}": count for check, count in sorted(self.rejected.items())})
        for name, count in zip(self.sim.robot.description.joint_names, self.sim.saturations):
            values[f"saturated_periods_{name}"] = int(count)
        for name, limited, trips, held in zip(
            self.sim.robot.description.joint_names,
            self.sim.rate_limited,
            self.sim.gearbox_trips,
            self.sim.gearbox_hold_periods,
        ):
            values[f"rate_limited_periods_{name}"] = int(limited)
            values[f"gearbox_trips_{name}"] = int(trips)
            values[f"gearbox_hold_periods_{name}"] = int(held)
        values["gearbox_trips"] = int(self.sim.gearbox_trips.sum())
        values["axes_in_gearbox_hold"] = sum(mode is DriveMode.GEARBOX_HOLD for mode in self.sim.drive_state)
        values["hold_periods"] = self.sim.hold_periods
        values["command_timeouts"] = self.sim.command_timeouts
        values["republished_states"] = self.republished_states
        values["stale_commands"] = self.stale_commands
        values["superseded_commands"] = self.superseded_commands
        if self.realtime_stats is not None:
            values.update(self.realtime_stats.counters())
            values.update(self.command_age.counters())
        return values

    def _publish_diagnostics(self, level: bytes | None = None, message: str = "") -> None:
        counters = self.counters()
        if level is None:
            troubled = (
                counters["rejected_messages"]
                or self.sim.saturations.any()
                or self.sim.command_timeouts
                or counters["gearbox_trips"]
            )
            level = WARN if troubled else OK
        self._diagnostics_pub.publish(diagnostics_msg(self.sim.time_s, NODE_NAME, counters, level, message))


def print_modes(argv: Sequence[str]) -> int:
    """``--print-modes``: elastic modes of the simulated plant at a pose, then exit."""
    parser = argparse.ArgumentParser(prog="fjrc-sim --print-modes", description=print_modes.__doc__)
    parser.add_argument("--print-modes", action="store_true")
    parser.add_argument("--q", help="pose q1,..,q6 in rad (default: initial_q_rad)")
    ours, ros_args = parser.parse_known_args(argv)
    files = [ros_args[i + 1] for i, arg in enumerate(ros_args[:-1]) if arg == "--params-file"]
    try:
        config, description, _, _ = read_node_configuration(
            load_parameter_files(files or default_parameter_files(PARAMETER_FILES), NODE_NAME)
        )
        q = config.initial_q_rad
        if ours.q is not None:
            q = np.array([float(v) for v in ours.q.split(",")])
            if q.shape != (N_JOINTS,):
                raise ParameterError(f"--q needs {N_JOINTS} comma-separated angles, got {ours.q!r}")
        robot = build_plant_robot(description, config.plant)
        integrator = choose_substeps(robot, config)
    except (ParameterError, ValueError) as error:
        print(f"fjrc-sim: {error}", file=sys.stderr)
        return 2
    print(format_modes(elastic_modes(robot, q), config.control_period_s, integrator.substeps))
    print(f"over the workspace: {integrator.summary(config.control_period_s)}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv if argv is None else argv)
    if "--print-modes" in args:
        return print_modes(args[1:])
    return run_node(SimulatorNode, PARAMETER_FILES, args)
