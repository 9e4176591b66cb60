"""The simulator node publishes what the drives measure on /joint_states and /motor_states and the
true state on /sim/true_joint_states and /sim/true_motor_states (same stamps, same layout); with
exact sensors the two agree to the bit; the controller subscribes the measured ones only."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from support.lockstep import NAMES, TEST_QOS, controller_node, simulator_node
from support.tolerances import gamma

from fjrc_controller.experiment import run
from fjrc_msgs_bridge.commands import command_msg
from fjrc_msgs_bridge.joint_state import JointSample, JointStateDecoder
from fjrc_msgs_bridge.parameters import flatten
from fjrc_sim import node as sim_node
from fjrc_sim.node import (
    COMMAND_TOPIC,
    JOINT_STATES_TOPIC,
    MOTOR_STATES_TOPIC,
    TRUE_JOINT_STATES_TOPIC,
    TRUE_MOTOR_STATES_TOPIC,
)
from fjrc_sim.simulator import Simulator

pytestmark = pytest.mark.ros
TOPICS = (JOINT_STATES_TOPIC, MOTOR_STATES_TOPIC, TRUE_JOINT_STATES_TOPIC, TRUE_MOTOR_STATES_TOPIC)
EXTRA = np.array([300.0, -400.0, 200.0, 30.0, -30.0, 10.0])  # Nm on top of G(q): the arm moves
PRACTICAL = {
    "sensors": {
        "motor_encoder_counts_per_rev": 2**20,
        "link_encoder_counts_per_rev": 2**22,
        "noise_rms_counts": 0.5,
        "noise_seed": 3,
        "velocity": "drive_estimate",
        "velocity_cutoff_hz": 250.0,
    },
    "actuation_delay_periods": 1,
}


class Answerer(Node):
    """Answers each /joint_states with G(q) + EXTRA for that stamp (q as measured); records the
    four state topics, one sample per stamp."""

    def __init__(self, context, robot) -> None:
        super().__init__("test_true_state_answerer", context=context)
        self.robot = robot
        self.decoder = JointStateDecoder(NAMES)
        self.samples: dict[str, dict[int, JointSample]] = {topic: {} for topic in TOPICS}
        self.publisher = self.create_publisher(Float64MultiArray, COMMAND_TOPIC, TEST_QOS)
        for topic in TOPICS:
            self.create_subscription(JointState, topic, lambda m, t=topic: self._on_state(t, m), TEST_QOS)

    def _on_state(self, topic: str, msg: JointState) -> None:
        sample = self.decoder.decode(msg)
        self.samples[topic][sample.stamp_ns] = sample
        if topic == JOINT_STATES_TOPIC:
            tau = self.robot.gravity(sample.position) + EXTRA
            self.publisher.publish(command_msg(tau, sample.stamp_ns))

    def stamps(self, topic: str) -> list[int]:
        return sorted(self.samples[topic])

    def complete(self, count: int) -> bool:
        """Each topic has ``count`` stamps or more."""
        return all(len(self.samples[t]) >= count for t in TOPICS)


def run_loop(rig, ros_context, tmp_path, states: int, **overrides):
    sim = rig.add(simulator_node(ros_context, tmp_path, **overrides))
    answerer = rig.add(Answerer(ros_context, sim.sim.robot))
    assert rig.spin_until(lambda: answerer.complete(states), timeout_s=60.0)
    return sim, answerer


def test_with_exact_sensors_the_measured_and_the_true_topics_agree_to_the_bit(ros_context, tmp_path, rig):
    sim, answerer = run_loop(rig, ros_context, tmp_path, 40)
    stamps = answerer.stamps(JOINT_STATES_TOPIC)[:40]
    assert stamps == [k * sim.config.control_period_ns for k in range(40)]
    pairs = ((JOINT_STATES_TOPIC, TRUE_JOINT_STATES_TOPIC), (MOTOR_STATES_TOPIC, TRUE_MOTOR_STATES_TOPIC))
    for measured_topic, true_topic in pairs:
        for stamp in stamps:
            measured, true = answerer.samples[measured_topic][stamp], answerer.samples[true_topic][stamp]
            for field in ("position", "velocity", "effort"):
                np.testing.assert_array_equal(getattr(measured, field), getattr(true, field))
    moved = answerer.samples[JOINT_STATES_TOPIC][stamps[-1]].velocity
    assert np.abs(moved).max() > 1e-3


def test_with_sensors_on_the_node_publishes_the_core_measured_and_true_states(ros_context, tmp_path, rig):
    """Encoders, noise, velocity estimate and one period of delay: per stamp, /joint_states and
    /motor_states are Simulator.measured_vector (positions whole counts, h = K (theta - q) of the
    measured positions) and the /sim/ topics the plant's state, both those of a core simulator
    given the same answers, to the bit; the two differ."""
    states = 60
    sim, answerer = run_loop(rig, ros_context, tmp_path, states, **PRACTICAL)
    core = Simulator.from_files(overrides=flatten(PRACTICAL))
    k = core.robot.stiffness_nm_per_rad
    r_link, r_motor = core.sensors.link_resolution_rad, core.sensors.motor_resolution_rad
    stamps = [j * core.config.control_period_ns for j in range(states)]
    for topic in TOPICS:
        assert answerer.stamps(topic)[:states] == stamps
    differs = False
    for stamp in stamps:
        assert core.time_ns == stamp
        link, motor = (answerer.samples[t][stamp] for t in (JOINT_STATES_TOPIC, MOTOR_STATES_TOPIC))
        true_link, true_motor = (
            answerer.samples[t][stamp] for t in (TRUE_JOINT_STATES_TOPIC, TRUE_MOTOR_STATES_TOPIC)
        )
        measured, true = core.measured_vector, core.plant.state_vector
        np.testing.assert_array_equal(np.concatenate([link.position, link.velocity]), measured[:12])
        np.testing.assert_array_equal(np.concatenate([motor.position, motor.velocity]), measured[12:])
        np.testing.assert_array_equal(np.concatenate([true_link.position, true_link.velocity]), true[:12])
        np.testing.assert_array_equal(np.concatenate([true_motor.position, true_motor.velocity]), true[12:])
        np.testing.assert_array_equal(link.effort, k * (motor.position - link.position))
        np.testing.assert_array_equal(true_link.effort, k * (true_motor.position - true_link.position))
        np.testing.assert_array_equal(motor.effort, core.applied_torque)
        np.testing.assert_array_equal(true_motor.effort, core.applied_torque)
        for positions, resolution in ((link.position, r_link), (motor.position, r_motor)):
            counts = positions / resolution
            assert np.all(np.abs(counts - np.rint(counts)) <= gamma(2) * np.abs(np.rint(counts)))
        differs |= bool(np.any(link.position != true_link.position))
        core.advance(core.robot.gravity(link.position) + EXTRA)
    assert differs and np.abs(true_link.velocity).max() > 1e-3


def test_the_controller_subscribes_the_measured_state_and_never_the_true_one(ros_context, tmp_path, rig):
    controller = rig.add(controller_node(ros_context, tmp_path))
    sim = rig.add(simulator_node(ros_context, tmp_path))
    subscribed = {subscription.topic_name for subscription in controller.subscriptions}
    assert {JOINT_STATES_TOPIC, MOTOR_STATES_TOPIC} <= subscribed
    assert not any(topic.startswith("/sim/") for topic in subscribed)
    # over the graph, with the loop running: the measured topics have the controller's
    # subscriptions, the true ones none
    assert rig.wait_for_steps(sim, 20, timeout_s=30.0)
    assert sim.count_subscribers(JOINT_STATES_TOPIC) >= 1 and sim.count_subscribers(MOTOR_STATES_TOPIC) >= 1
    assert sim.count_subscribers(TRUE_JOINT_STATES_TOPIC) == 0
    assert sim.count_subscribers(TRUE_MOTOR_STATES_TOPIC) == 0
    assert sim.count_publishers(TRUE_JOINT_STATES_TOPIC) == 1


def test_fjrc_run_waits_for_the_recorder_to_record_every_state_topic():
    """fjrc-run names the simulator's topics as strings (module import cost): they are the node's."""
    names = (
        sim_node.JOINT_STATES_TOPIC,
        sim_node.MOTOR_STATES_TOPIC,
        sim_node.TRUE_JOINT_STATES_TOPIC,
        sim_node.TRUE_MOTOR_STATES_TOPIC,
    )
    assert set(run.STATE_TOPICS) == set(names)
