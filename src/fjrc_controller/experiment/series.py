"""A recorded run as numpy arrays: what metrics and figures are computed from.

Everything comes from the bag (states, commands, the reference as sent, controller
internals, node counters) plus the nominal robot model of ``config/robot.yaml`` for
forward kinematics, so a replayed or shared bag gives the same numbers and plots.

The states measured are the simulator's true ones, ``/sim/true_joint_states`` and
``/sim/true_motor_states``, when the bag has them; a bag without them (another simulator's, a
real robot's) has only what the drives reported, ``/joint_states`` and ``/motor_states``, and is
measured on those. ``RunSeries.state_source`` names the topic used; the link states the
controller was given (``/joint_states``) stay in the series as ``measured_*``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rclpy.serialization import deserialize_message

from fjrc_controller.recording.bag_reader import read_bag
from fjrc_controller.recording.schema import message_class
from fjrc_controller.trajectory.reference import SplineReference, reference_from_knots
from fjrc_msgs_bridge.diagnostics import counters_from_msg, status_messages_from_msg
from fjrc_msgs_bridge.errors import MessageRejected
from fjrc_msgs_bridge.internals import internals_from_msg
from fjrc_msgs_bridge.joint_state import JointStateDecoder
from fjrc_msgs_bridge.parameters import config_dir, load_parameter_files
from fjrc_msgs_bridge.trajectory import knots_from_msg
from fjrc_sim.node import TRUE_JOINT_STATES_TOPIC, TRUE_MOTOR_STATES_TOPIC
from fjrc_sim.robot import FlexibleJointRobot, RobotDescription

MEASURED_JOINT_TOPIC = "/joint_states"  # what the controller reads
MEASURED_MOTOR_TOPIC = "/motor_states"
TRUE_JOINT_TOPIC = TRUE_JOINT_STATES_TOPIC  # the simulator's true state, for measurement only
TRUE_MOTOR_TOPIC = TRUE_MOTOR_STATES_TOPIC


@dataclass
class RunSeries:
    bag: Path
    t_s: np.ndarray  # (N,) sim time of each link-side state
    q: np.ndarray  # (N, 6)
    v: np.ndarray
    theta: np.ndarray  # (N, 6) motor side at the same stamps (NaN where missing)
    theta_dot: np.ndarray
    elastic_torque: np.ndarray  # (N, 6) h as the simulator reports it
    command_nm: np.ndarray  # (M, 6) every command sent
    reference_start_s: float
    reference: SplineReference
    internals_t_s: np.ndarray  # (K,)
    internals: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (K, 6)
    counters: dict[str, dict[str, float]] = field(default_factory=dict)
    status_messages: dict[str, str] = field(default_factory=dict)  # node -> its last /diagnostics message
    damage: str | None = None
    state_source: str = MEASURED_JOINT_TOPIC  # the topic of t_s, q, v (and its motor twin: theta, ...)
    # the link states the controller was given (/joint_states), at their own stamps; None: the
    # same as t_s, q, v (state_source is /joint_states)
    measured_t_s: np.ndarray | None = None
    measured_q: np.ndarray | None = None
    measured_v: np.ndarray | None = None
    # recorded state messages the decoder refused (another node's malformed ones), per topic
    rejected_states: dict[str, int] = field(default_factory=dict)

    def controller_view(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t_s, q, v) of the link states the controller was given (/joint_states)."""
        if self.measured_t_s is None:
            return self.t_s, self.q, self.v
        return self.measured_t_s, self.measured_q, self.measured_v

    def reference_at(self, t_s: np.ndarray) -> np.ndarray:
        """q_d at sim times ``t_s``, (N, 6)."""
        return np.array([self.reference.sample(t - self.reference_start_s).q for t in t_s])


def _decode(messages, type_name: str):
    cls = message_class(type_name)
    return [deserialize_message(m.data, cls) for m in messages]


def _states(bag, topic: str, decoder: JointStateDecoder, rejected: dict[str, int]) -> list:
    """The JointStates of ``topic``, one per stamp (the last), in stamp order: the simulator
    re-publishes its initial state until the first command. A message the decoder refuses (another
    node's malformed one, as the controller refused it during the run) is left out and counted in
    ``rejected[topic]``."""
    unique = {}
    for message in _decode(bag.of_topic(topic), "sensor_msgs/msg/JointState"):
        try:
            sample = decoder.decode(message)
        except MessageRejected:
            rejected[topic] = rejected.get(topic, 0) + 1
            continue
        unique[sample.stamp_ns] = sample
    return [unique[k] for k in sorted(unique)]


def load_run(bag_path: str | Path, robot_description: RobotDescription | None = None) -> RunSeries:
    description = robot_description or RobotDescription.from_parameters(
        load_parameter_files([config_dir() / "robot.yaml"], "fjrc_report")
    )
    names = description.joint_names
    bag = read_bag(bag_path)
    decoder = JointStateDecoder(names)
    true_state = bool(bag.of_topic(TRUE_JOINT_TOPIC))
    joint_topic, motor_topic = (
        (TRUE_JOINT_TOPIC, TRUE_MOTOR_TOPIC) if true_state else (MEASURED_JOINT_TOPIC, MEASURED_MOTOR_TOPIC)
    )
    rejected: dict[str, int] = {}
    links = _states(bag, joint_topic, decoder, rejected)
    motors = {s.stamp_ns: s for s in _states(bag, motor_topic, decoder, rejected)}
    if not links:
        raise ValueError(f"{bag_path}: no {joint_topic} recorded")
    # the controller's view: decoded again only where it differs from the measured state
    measured = _states(bag, MEASURED_JOINT_TOPIC, decoder, rejected) if true_state else None
    shape = (-1, len(names))
    nan = np.full(len(names), np.nan)
    trajectories = _decode(
        bag.of_topic("/effort_controller/joint_trajectory"), "trajectory_msgs/msg/JointTrajectory"
    )
    if not trajectories:
        raise ValueError(f"{bag_path}: no reference on /effort_controller/joint_trajectory")
    knots = knots_from_msg(trajectories[-1], names)
    start_s, reference = knots.start_s, reference_from_knots(knots)
    commands = _decode(bag.of_topic("/effort_controller/commands"), "std_msgs/msg/Float64MultiArray")
    internals = [
        internals_from_msg(m)
        for m in _decode(bag.of_topic("/effort_controller/internals"), "std_msgs/msg/Float64MultiArray")
    ]
    signal_names = list(internals[0][1]) if internals else []
    counters: dict[str, dict[str, float]] = {}
    status_messages: dict[str, str] = {}
    for msg in _decode(bag.of_topic("/diagnostics"), "diagnostic_msgs/msg/DiagnosticArray"):
        counters.update(counters_from_msg(msg))
        status_messages.update(status_messages_from_msg(msg))
    return RunSeries(
        bag=Path(bag_path),
        t_s=np.array([s.stamp_s for s in links]),
        q=np.array([s.position for s in links]),
        v=np.array([s.velocity for s in links]),
        theta=np.array([motors[s.stamp_ns].position if s.stamp_ns in motors else nan for s in links]),
        theta_dot=np.array([motors[s.stamp_ns].velocity if s.stamp_ns in motors else nan for s in links]),
        elastic_torque=np.array([s.effort if s.effort.size else nan for s in links]),
        command_nm=np.array([np.asarray(m.data) for m in commands]).reshape(-1, len(names)),
        reference_start_s=start_s,
        reference=reference,
        internals_t_s=np.array([t for t, _ in internals]),
        internals={name: np.array([sig[name] for _, sig in internals]) for name in signal_names},
        counters=counters,
        status_messages=status_messages,
        damage=bag.damage,
        state_source=joint_topic,
        measured_t_s=None if measured is None else np.array([s.stamp_s for s in measured]),
        measured_q=None if measured is None else np.array([s.position for s in measured]).reshape(shape),
        measured_v=None if measured is None else np.array([s.velocity for s in measured]).reshape(shape),
        rejected_states=rejected,
    )


def tool_positions(robot: FlexibleJointRobot, q: np.ndarray) -> np.ndarray:
    """FK of the tool frame for each row of ``q``, (N, 3) m."""
    return np.array([robot.tool_position(row) for row in q])
