"""Controller node ``fjrc_controller`` (console script ``fjrc-controller``).

Subscribes ``/joint_states`` and ``/motor_states`` (sensor_msgs/JointState) and the
reference on ``/effort_controller/joint_trajectory``; publishes motor torques on
``/effort_controller/commands`` once per new state pair (so it follows the simulator's
lockstep), its internals on ``/effort_controller/internals``, ``true`` on
``/effort_controller/ready`` once configured and fed a first state, and its counters on
``/diagnostics``. Everything it computes is in :class:`Supervisor` and the law.

Input: states and references are validated by the bridge (names matched by name, sizes,
finite values, stamps, plausible magnitudes: ``fjrc_msgs_bridge.limits``); a rejected message
is counted per check (``rejected_<check>``) and dropped, the last good sample stays. A state
pair whose stamp was already answered (the simulator re-publishes a state while the loop
stalls, e.g. after a lost command or a controller restart) is not computed again: the command
computed for it is sent again (``duplicate_states``), so a lockstep loop resumes and the law
sees each state once. Each command says which state it answers (``fjrc_msgs_bridge.commands``).

Latency: unless the simulator says its loop is lockstep (where the law computes on every state
before the loop goes on), each tick measures the age of its state when the command goes out,
from the quickest recent delivery, and the computation time
(``fjrc_msgs_bridge.runtime.latency.StateAge``), published per tick on
``/effort_controller/latency`` (``fjrc_msgs_bridge.scalars``, the figures ``STATE_AGE_FIGURES``)
and over the last ``latency.window_s`` with the counters.

Latency-tolerant mode (``latency_tolerant.*``, :mod:`fjrc_controller.control.latency_mode`): the
supervisor is fed the loop's actuation latency once per period, the drives' own report of the age
of the command in force (``/fjrc_sim/command_latency``, the figures ``COMMAND_AGE_FIGURES``, each
message checked: a malformed one is rejected and counted as ``rejected_command_latency_<check>``);
while none has come for ``DRIVE_REPORT_TIMEOUT_S``, its own state age per tick, floor(age) + 1
periods. A lockstep loop empties the window (no latency). Each switch of gains is logged once with
the p99 and the threshold; /diagnostics carries the latency mode (``latency_mode``: its index in
``LATENCY_MODES``: 0 normal, 1 latency_tolerant, 2 hold_latency), both p99s, the switches into each
mode (``switches_to_<mode>``), the sim seconds in each (``seconds_in_<mode>``), and
``latency_from_drive`` (1 while the drives' reports are the source).

Scheduling: ``thread_priority`` (SCHED_FIFO) at start; ``realtime_thread_priority`` once the
simulator says, on the latched ``/fjrc_sim/mode``, that the loop is realtime (back to
``thread_priority`` if it says lockstep). A refusal (no rtprio limit, no CAP_SYS_NICE) is said
once, with what to configure, and the node runs on at normal priority.

Start: for up to ``startup_wait_s`` (wall) after start-up the node answers no state
(``states_while_starting``) until its command publisher is matched with every subscriber
discovery knows of (the simulator, the recorder) and it has a reference, or the reference's
publisher has been matched for ``LATCHED_DELIVERY_S`` without delivering one (it has none yet: a
first start). A controller restarted mid-run so takes over with the latched reference instead of
first holding, which would brake an arm still moving along it, and its first commands reach the
recorder too; without a reference it holds, says ready, and the trajectory node starts the run.
"""

from __future__ import annotations

import math
import time
from collections import Counter

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, String
from trajectory_msgs.msg import JointTrajectory

from fjrc_controller.control.latency_mode import PREFIX as LATENCY_TOLERANT_PREFIX
from fjrc_controller.control.latency_mode import tolerant_law_from_parameters
from fjrc_controller.control.laws import law_from_parameters
from fjrc_controller.control.supervisor import Mode, Supervisor, SupervisorConfig
from fjrc_controller.trajectory.reference import reference_from_knots
from fjrc_msgs_bridge.commands import CommandEncoder
from fjrc_msgs_bridge.diagnostics import OK, WARN, diagnostics_msg
from fjrc_msgs_bridge.errors import MessageRejected
from fjrc_msgs_bridge.internals import InternalsEncoder
from fjrc_msgs_bridge.joint_state import JointSample, JointStateDecoder
from fjrc_msgs_bridge.limits import JointLimits, StateBounds
from fjrc_msgs_bridge.parameters import ParameterReader
from fjrc_msgs_bridge.runtime.delivery import matched_every_known_subscriber
from fjrc_msgs_bridge.runtime.latency import (
    COMMAND_AGE_FIGURES,
    STATE_AGE_FIGURES,
    WINDOW_KEY,
    StateAge,
    window_periods,
)
from fjrc_msgs_bridge.runtime.node import LogThrottle, node_parameters, run_node
from fjrc_msgs_bridge.runtime.scheduling import (
    LOOP_MODE_TOPIC,
    ThreadPlacement,
    fifo_priority_for,
    use_fifo_scheduling,
    use_normal_scheduling,
)
from fjrc_msgs_bridge.scalars import ScalarsEncoder
from fjrc_msgs_bridge.serialized import Float64MultiArrayLayout
from fjrc_msgs_bridge.trajectory import knots_from_msg
from fjrc_sim.node import COMMAND_LATENCY_TOPIC
from fjrc_sim.robot import FlexibleJointRobot, RobotDescription

LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
# A transient-local reader gets the writer's history within milliseconds of matching: a latched
# reference not delivered this long after the match does not exist.
LATCHED_DELIVERY_S = 1.0
# Depth 1: the law always computes on the newest state. With a deeper queue a controller that
# falls behind in realtime answers ever older states (measured: depth 10 held it 11 ms behind,
# and that delay destabilised the arm); in lockstep only one state is ever in flight.
STATE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
# What it publishes at the control rate: deep, so a subscriber that falls behind (the recorder)
# still gets every message (reliable delivery only covers what the writer still holds: a reader
# stalled 3 s under a 7,000-message burst lost 1,000 at depth 1,000, none at 10,000), and
# transient-local, so one that matches a restarted controller late (the recorder) gets its first
# commands too. Volatile subscribers (the simulator) never get old ones. 10 s at 1 kHz, ~2 MB.
OUTPUT_QOS = QoSProfile(
    depth=10_000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
# The drives' per-period latency reports: a stall of this node up to 100 periods loses none of them
DRIVE_REPORT_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
# s (wall): without a drive report for this long, the state age is the latency source
DRIVE_REPORT_TIMEOUT_S = 0.1
_AGE = COMMAND_AGE_FIGURES.index("age_periods")
_FRESH = COMMAND_AGE_FIGURES.index("fresh")


class ControllerNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("fjrc_controller", automatically_declare_parameters_from_overrides=True, **kwargs)
        params = node_parameters(self)
        read = ParameterReader(params, "fjrc_controller")
        description = RobotDescription.from_parameters(read)
        # the nominal ("hat") model: the controller never sees the plant's scale factors
        self.nominal = FlexibleJointRobot.build(description)
        self.law_name, law = law_from_parameters(read, self.nominal)
        tolerant = tolerant_law_from_parameters(params, self.nominal, law)
        self.supervisor = Supervisor(SupervisorConfig.from_parameters(read), law, self.nominal, tolerant)
        self._publish_internals = read.boolean("publish_internals", default=True)
        diagnostics_period_s = read.number("diagnostics_period_s", positive=True)
        startup_wait_s = read.number("startup_wait_s", non_negative=True)
        thread_priority = read.integer("thread_priority", minimum=0, maximum=99)
        realtime_priority = read.integer("realtime_thread_priority", minimum=0, maximum=99)
        period_s = self.supervisor.config.control_period_s
        window = window_periods(read.number(WINDOW_KEY), period_s, WINDOW_KEY, "fjrc_controller")
        placement = ThreadPlacement.from_parameters(read)
        # latency_tolerant.*: each key checked by tolerant_law_from_parameters
        read.reject_unknown(["robot.", "lmi.", LATENCY_TOLERANT_PREFIX])

        self._names = description.joint_names
        self._limits = JointLimits.of_robot(self.nominal)
        bounds = StateBounds.plausible(self._limits, description.plausibility)
        self._decoder = JointStateDecoder(self._names, bounds=bounds)
        self._link: JointSample | None = None
        self._motor: JointSample | None = None
        self.rejected: Counter[str] = Counter()
        self._log = LogThrottle()
        self.states_accepted = 0
        self.commands_sent = 0
        self.duplicate_states = 0
        self.states_while_starting = 0
        self._starting_until_s: float | None = time.monotonic() + startup_wait_s
        self._reference_source_matched_s: float | None = None
        self._last_tick_stamp_ns: int | None = None
        self._last_command: bytes | None = None
        # serialized in and out (fjrc_msgs_bridge.serialized): rclpy's message conversions cost a
        # third of this node's time per tick (py-spy)
        self._commands = CommandEncoder(len(self._names))
        self._internals = InternalsEncoder()
        self._ready_sent = False
        self._ros_clock = self.get_clock()  # sim time once /clock runs; read every tick
        self.loop_mode: str | None = None  # as the simulator says it (LOOP_MODE_TOPIC)
        self._priorities = (thread_priority, realtime_priority)
        self._batch = placement.batch
        self.thread_priority = 0  # the SCHED_FIFO priority asked for (0: normal scheduling)
        self.fifo_priority = 0  # the one in force
        self._fifo_refusal_said = False
        self.state_age = StateAge(round(period_s * 1e9), window)
        self._latency = ScalarsEncoder(STATE_AGE_FIGURES)
        figures = len(COMMAND_AGE_FIGURES)  # the layout the simulator's ScalarsEncoder writes
        self._drive_report = Float64MultiArrayLayout(
            [(",".join(COMMAND_AGE_FIGURES), figures, figures)], 0, figures
        )
        self.drive_reports = 0
        self._drive_report_s = -math.inf  # monotonic time of the last one

        self._command_pub = self.create_publisher(
            Float64MultiArray, "/effort_controller/commands", OUTPUT_QOS
        )
        self._internals_pub = self.create_publisher(
            Float64MultiArray, "/effort_controller/internals", OUTPUT_QOS
        )
        self._latency_pub = self.create_publisher(Float64MultiArray, "/effort_controller/latency", OUTPUT_QOS)
        self._ready_pub = self.create_publisher(Bool, "/effort_controller/ready", LATCHED)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(JointState, "/joint_states", self._on_link_state, STATE_QOS, raw=True)
        self.create_subscription(JointState, "/motor_states", self._on_motor_state, STATE_QOS, raw=True)
        self._trajectory_sub = self.create_subscription(
            JointTrajectory, "/effort_controller/joint_trajectory", self._on_trajectory, LATCHED
        )
        self.create_subscription(String, LOOP_MODE_TOPIC, self._on_loop_mode, LATCHED)
        self.create_subscription(
            Float64MultiArray, COMMAND_LATENCY_TOPIC, self._on_drive_report, DRIVE_REPORT_QOS, raw=True
        )
        self.create_timer(diagnostics_period_s, self.publish_diagnostics)
        placed = placement.apply()
        if placed:
            self.get_logger().info(placed)
        self._schedule(thread_priority, "thread_priority")
        self.get_logger().info(
            f"law {self.law_name}, {self._latency_mode_summary()}; waiting for a state and a reference"
        )

    def _latency_mode_summary(self) -> str:
        config = self.supervisor.latency.config
        if not config.active:
            reason = "off" if not config.enabled else "off for a law class (no delay margin known)"
            return f"latency-tolerant mode {reason}"
        limits = config.thresholds
        return (
            f"latency-tolerant gains above a command age p99 of {limits.enter_above_periods} periods, "
            f"the hold above {limits.hold_above_periods}"
        )

    # -- inputs -------------------------------------------------------------------------
    def _reject(self, topic: str, error: MessageRejected) -> None:
        self.rejected[f"rejected_{error.check}"] += 1
        if self._log.due(f"rejected {topic}", 1.0):
            self.get_logger().warning(f"rejected a message on {topic}: {error}")

    def _on_link_state(self, data: bytes) -> None:
        try:
            self._link = self._decoder.decode_serialized(data)
        except MessageRejected as error:
            self._reject("/joint_states", error)
            return
        self.states_accepted += 1
        self._tick_if_paired()

    def _on_motor_state(self, data: bytes) -> None:
        try:
            self._motor = self._decoder.decode_serialized(data)
        except MessageRejected as error:
            self._reject("/motor_states", error)
            return
        self.states_accepted += 1
        self._tick_if_paired()

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        try:
            knots = knots_from_msg(msg, self._names)
            reference = reference_from_knots(knots, self._limits)
        except MessageRejected as error:
            self._reject("/effort_controller/joint_trajectory", error)
            return
        refusal = self.supervisor.set_reference(knots.start_s, reference)
        if refusal:
            self._reject("/effort_controller/joint_trajectory", MessageRejected("far_reference", refusal))
            return
        self.get_logger().info(
            f"reference received: {len(msg.points)} points, {reference.duration_s:.3f} s long, starting at "
            f"sim time {knots.start_s:.3f} s"
        )

    def _on_drive_report(self, data: bytes) -> None:
        read = self._drive_report.read(data)
        if read is None:
            self._reject(COMMAND_LATENCY_TOPIC, MessageRejected("command_latency_layout", "not the figures"))
            return
        values = read[0]
        age, fresh = float(values[_AGE]), float(values[_FRESH])
        if math.isnan(age) or age < 0.0 or fresh not in (0.0, 1.0):
            detail = f"age_periods {age} (>= 0 or inf), fresh {fresh} (0 or 1)"
            self._reject(COMMAND_LATENCY_TOPIC, MessageRejected("command_latency_value", detail))
            return
        self.drive_reports += 1
        self._drive_report_s = time.monotonic()
        self.supervisor.latency_measured(age, fresh == 1.0)

    def _on_loop_mode(self, msg: String) -> None:
        self.loop_mode = msg.data
        if msg.data == "lockstep":  # each command answers the state it advances from: no latency
            self.supervisor.latency.reset_measurements()
        self._schedule(fifo_priority_for(msg.data, *self._priorities), f"{msg.data} loop")

    def _schedule(self, priority: int, why: str) -> None:
        """The threads to SCHED_FIFO at ``priority`` (0: normal scheduling), unless asked already;
        a refusal is said once."""
        if priority == self.thread_priority:
            return
        self.thread_priority = priority
        if not priority:
            refused = use_normal_scheduling(self._batch)
            if refused is None:
                self.fifo_priority = 0
                self.get_logger().info(f"{why}: threads back to normal scheduling")
            else:
                self.get_logger().warning(refused)
            return
        refused = use_fifo_scheduling(priority)
        if refused is None:
            self.fifo_priority = priority
            self.get_logger().info(f"{why}: threads under SCHED_FIFO priority {priority}")
        elif not self._fifo_refusal_said:
            self._fifo_refusal_said = True
            self.get_logger().warning(refused)

    # -- the tick -----------------------------------------------------------------------
    def _tick_if_paired(self) -> None:
        link, motor = self._link, self._motor
        if link is None or motor is None or link.stamp_ns != motor.stamp_ns:
            return
        self._link = self._motor = None
        if self._starting_until_s is not None and not self._started():
            self.states_while_starting += 1
            return
        if link.stamp_ns == self._last_tick_stamp_ns:
            self.duplicate_states += 1
            self._command_pub.publish(self._last_command)
            self.commands_sent += 1
            return
        # a loop whose simulator has not said realtime (lockstep, or not yet known) measures nothing:
        # a lockstep run stays a function of its states alone
        measured = self.loop_mode == "realtime"
        arrived_s = time.monotonic() if measured else 0.0
        self._last_tick_stamp_ns = link.stamp_ns
        stamp_s = link.stamp_s
        now_s = self._ros_clock.now().nanoseconds * 1e-9
        result = self.supervisor.update(
            stamp_s, link.position, link.velocity, motor.position, motor.velocity, max(now_s, stamp_s)
        )
        if result.event:
            self.get_logger().warning(result.event)
        if result.mode is not Mode.TRACKING and self._log.due(result.mode.value, 2.0):
            if result.mode is Mode.HOLD_NO_REFERENCE:  # a first start: the reference comes once ready
                self.get_logger().info("no reference yet: holding with gravity compensation")
            else:
                self.get_logger().warning(f"{result.mode.value}: holding with gravity compensation")
        if not np.isfinite(result.tau).all():
            # never turn bad numbers into motion: hold instead, and say so
            self.rejected["rejected_non_finite_command"] += 1
            self.get_logger().error("law produced a non-finite torque; sending the hold command")
            result = self.supervisor.hold_after_fault(link.position, motor.position, motor.velocity)
        self._last_command = self._commands.encode(result.tau, link.stamp_ns)
        self._command_pub.publish(self._last_command)
        self.commands_sent += 1
        if measured:
            sent_s = time.monotonic()
            self.state_age.ticked(link.stamp_ns, arrived_s, sent_s)
            if sent_s - self._drive_report_s > DRIVE_REPORT_TIMEOUT_S:  # no drive reports: its own
                self.supervisor.latency_measured(math.floor(self.state_age.age.latest_periods) + 1, True)
        if self._publish_internals and result.internals:
            self._internals_pub.publish(self._internals.encode(stamp_s, result.internals))
        if measured:
            self._latency_pub.publish(self._latency.encode(self.state_age.figures()))
        if not self._ready_sent:
            self._ready_pub.publish(Bool(data=True))
            self._ready_sent = True
        self.supervisor.work_ahead()

    def _started(self) -> bool:
        """Whether start-up is over (module docstring); once it is, it stays over."""
        now_s = time.monotonic()
        if self._reference_source_matched_s is None and self._trajectory_sub.get_publisher_count() > 0:
            self._reference_source_matched_s = now_s
        no_reference_to_come = (
            self._reference_source_matched_s is not None
            and now_s - self._reference_source_matched_s >= LATCHED_DELIVERY_S
        )
        outputs_matched = matched_every_known_subscriber(self, self._command_pub)
        ready = outputs_matched and (self.supervisor.has_reference or no_reference_to_come)
        if ready or now_s >= self._starting_until_s:
            self._starting_until_s = None
        return self._starting_until_s is None

    def publish_diagnostics(self) -> None:
        now_s = self.get_clock().now().nanoseconds * 1e-9
        counters = {
            "states_accepted": self.states_accepted,
            "commands_sent": self.commands_sent,
            "duplicate_states": self.duplicate_states,
            "states_while_starting": self.states_while_starting,
            "restarts": self.supervisor.restarts,
            "desired_torque_nodes_pending": self.supervisor.desired_torque_nodes_pending,
            "desired_torque_nodes_on_demand": self.supervisor.desired_torque_nodes_on_demand,
            "sched_fifo_priority": self.fifo_priority,
            **self.rejected,
        }
        if self.loop_mode == "realtime":
            counters.update(self.state_age.counters())
        counters.update(self.supervisor.latency.counters())
        from_drive = time.monotonic() - self._drive_report_s <= DRIVE_REPORT_TIMEOUT_S
        counters["latency_from_drive"] = int(from_drive)
        counters["drive_latency_reports"] = self.drive_reports
        level = WARN if self.rejected else OK
        self._diagnostics_pub.publish(
            diagnostics_msg(max(now_s, 0.0), self.get_name(), counters, level, self.supervisor.mode.value)
        )

    def on_stop(self) -> None:
        """Its last counters, as it stops (``run_node``)."""
        self.publish_diagnostics()


def main() -> int:
    return run_node(ControllerNode, ["lmi.yaml", "controller.yaml"])
