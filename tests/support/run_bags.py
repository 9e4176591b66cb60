"""A small bag laid out as a run's: states, the reference, commands; with or without the true state.

The link states follow a reference that moves joint 2; what the drives report (/joint_states,
/motor_states) is the true state plus ``measured_offset_rad`` on every joint, so a reader that
measures on the wrong topic is off by exactly that much.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rclpy.serialization import serialize_message

from fjrc_controller.recording.bag_writer import BagWriter, qos_profile_dict
from fjrc_controller.trajectory.reference import SplineReference
from fjrc_msgs_bridge.commands import command_msg
from fjrc_msgs_bridge.joint_state import joint_state_msg
from fjrc_msgs_bridge.knots import TrajectoryKnots
from fjrc_msgs_bridge.trajectory import trajectory_msg

NAMES = [f"joint_{i}" for i in range(1, 7)]
Q0 = np.array([0.0, 0.3, -0.3, 0.0, -1.2, 0.0])
PERIOD_NS = 10_000_000
STATES = 101  # 1 s
DURATION_S = 1.0
JOINT_TOPIC_TYPE = "sensor_msgs/msg/JointState"


def made_up_reference() -> tuple[SplineReference, TrajectoryKnots]:
    times = np.linspace(0.0, DURATION_S, 11)
    knots = Q0 + np.outer(np.linspace(0.0, 0.2, 11), np.eye(6)[1])
    zeros = np.zeros_like(knots)
    return SplineReference(times, knots), TrajectoryKnots(0.0, times, knots, zeros, zeros)


def write_run_bag(
    directory: Path, *, true_state: bool, measured_offset_rad: float = 1.0e-3, lag_rad: float = 2.0e-3
) -> dict[str, np.ndarray]:
    """The bag; returns what it holds: ``t_s``, ``true_q`` (the true link positions: the
    reference less ``lag_rad`` on joint 2), ``measured_q`` (those plus ``measured_offset_rad``)
    and ``commands``."""
    reference, knots = made_up_reference()
    stamps_ns = np.arange(STATES) * PERIOD_NS
    t = stamps_ns * 1e-9  # as a reader has them: JointSample.stamp_s
    true_q = np.array([reference.sample(time).q for time in t]) - lag_rad * np.eye(6)[1]
    measured_q = true_q + measured_offset_rad
    commands = np.outer(np.sin(np.arange(t.size)), np.arange(1.0, 7.0))
    zeros = np.zeros(6)
    states = [("/joint_states", measured_q), ("/motor_states", measured_q)]
    if true_state:
        states += [("/sim/true_joint_states", true_q), ("/sim/true_motor_states", true_q)]
    with BagWriter(directory) as bag:
        for topic, _ in states:
            bag.add_topic(topic, JOINT_TOPIC_TYPE, [qos_profile_dict()])
        bag.add_topic(
            "/effort_controller/joint_trajectory",
            "trajectory_msgs/msg/JointTrajectory",
            [qos_profile_dict(transient_local=True, depth=1)],
        )
        bag.add_topic("/effort_controller/commands", "std_msgs/msg/Float64MultiArray", [qos_profile_dict()])
        bag.write("/effort_controller/joint_trajectory", serialize_message(trajectory_msg(knots, NAMES)), 1)
        for k, time in enumerate(t):
            log_ns = 1_000 + int(stamps_ns[k])
            for topic, q in states:
                msg = joint_state_msg(float(time), NAMES, q[k], zeros, zeros)
                bag.write(topic, serialize_message(msg), log_ns)
            bag.write("/effort_controller/commands", serialize_message(command_msg(commands[k])), log_ns + 1)
    return {"t_s": t, "true_q": true_q, "measured_q": measured_q, "commands": commands}
