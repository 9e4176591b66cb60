"""The loop's latency where it happens, in-process: the realtime simulator's age of the command in
force (its periods run by the test, so deterministic), the controller's state age, nothing of
either in lockstep; the mode the simulator says and the controller's SCHED_FIFO request that
follows it (recorded, never applied: the test process keeps its scheduling)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from support.lockstep import TEST_QOS, controller_node, simulator_node, stamped_state_msgs

import fjrc_controller.control.node as controller_module
import fjrc_sim.node as sim_module
from fjrc_controller.control.node import LATCHED
from fjrc_msgs_bridge.commands import CommandEncoder, command_msg
from fjrc_msgs_bridge.diagnostics import counters_from_msg
from fjrc_msgs_bridge.parameters import config_dir, load_parameter_files
from fjrc_msgs_bridge.runtime.latency import COMMAND_AGE_FIGURES, STATE_AGE_FIGURES
from fjrc_msgs_bridge.runtime.scheduling import LOOP_MODE_TOPIC
from fjrc_msgs_bridge.scalars import ScalarsEncoder, scalars_from_msg, scalars_msg
from fjrc_sim.node import COMMAND_LATENCY_TOPIC
from fjrc_sim.plant import FlexibleJointPlant

pytestmark = pytest.mark.ros
PERIOD_NS = 1_000_000
CONTROLLER_LATENCY_TOPIC = "/effort_controller/latency"
REFUSED = "SCHED_FIFO priority refused here"


class Listener(Node):
    """The loop mode (it can say one too), both latency topics, /diagnostics; publishes states."""

    def __init__(self, context) -> None:
        super().__init__("test_latency_listener", context=context)
        self.modes: list[str] = []
        self.sim_figures: list[dict[str, float]] = []
        self.controller_figures: list[dict[str, float]] = []
        self.diagnostics: list[DiagnosticArray] = []
        self.mode_pub = self.create_publisher(String, LOOP_MODE_TOPIC, LATCHED)
        self.link_pub = self.create_publisher(JointState, "/joint_states", TEST_QOS)
        self.motor_pub = self.create_publisher(JointState, "/motor_states", TEST_QOS)
        self.create_subscription(String, LOOP_MODE_TOPIC, lambda m: self.modes.append(m.data), LATCHED)
        for topic, into in (
            (COMMAND_LATENCY_TOPIC, self.sim_figures),
            (CONTROLLER_LATENCY_TOPIC, self.controller_figures),
        ):
            self.create_subscription(
                Float64MultiArray, topic, lambda m, into=into: into.append(scalars_from_msg(m)), 1000
            )
        self.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, 10)

    def publish_state(self, stamp_ns: int, q: np.ndarray, theta: np.ndarray) -> None:
        link, motor = stamped_state_msgs(stamp_ns, q, theta)
        self.link_pub.publish(link)
        self.motor_pub.publish(motor)


class Said:
    """A node's logger that keeps what it is told."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def __getattr__(self, level: str):
        return lambda text: self.lines.append((level, text))

    def of(self, level: str) -> list[str]:
        return [text for said, text in self.lines if said == level]


@pytest.fixture()
def fifo_requests(monkeypatch) -> dict[str, list]:
    """The controller's and simulator's SCHED_FIFO requests (each refused) and returns to normal."""
    asked: dict[str, list] = {"fifo": [], "normal": []}

    def refuse(priority: int) -> str:
        asked["fifo"].append(priority)
        return f"{REFUSED}: {priority}"

    for module in (controller_module, sim_module):
        monkeypatch.setattr(module, "use_fifo_scheduling", refuse)
    monkeypatch.setattr(controller_module, "use_normal_scheduling", asked["normal"].append)  # None: done
    return asked


def controller_counters(listener: Listener) -> list[dict[str, float]]:
    """The controller's counters of each /diagnostics message the listener has (the simulator's too)."""
    found = [counters_from_msg(msg) for msg in listener.diagnostics]
    return [counters["fjrc_controller"] for counters in found if "fjrc_controller" in counters]


def rest_state(nominal_robot) -> tuple[np.ndarray, np.ndarray]:
    q0 = np.asarray(load_parameter_files([config_dir() / "simulator.yaml"], "fjrc_sim")["initial_q_rad"])
    return q0, FlexibleJointPlant.at_rest(nominal_robot, q0).state.theta


def test_scalars_messages_are_the_same_serialized_and_say_their_names():
    names = ("stamp_s", "age_periods", "fresh")
    data = ScalarsEncoder(names).encode((1.5, 2.0, 0.0))
    assert data == serialize_message(scalars_msg(names, (1.5, 2.0, 0.0)))
    assert scalars_from_msg(deserialize_message(data, Float64MultiArray)) == {
        "stamp_s": 1.5,
        "age_periods": 2.0,
        "fresh": 0.0,
    }


def test_the_realtime_simulator_publishes_the_age_of_the_command_in_force(ros_context, tmp_path, rig):
    """The node is on no executor: its timer never fires, the test runs each period."""
    sim = simulator_node(
        ros_context, tmp_path, mode="realtime", realtime_thread_priority=0, command_timeout_s=60.0
    )
    try:
        listener = rig.add(Listener(ros_context))
        assert rig.spin_until(lambda: listener.modes == ["realtime"])
        assert rig.spin_until(lambda: sim._latency_pub.get_subscription_count() > 0)
        encoder = CommandEncoder(6)
        hold = sim.sim.robot.gravity(sim.config.initial_q_rad)
        sim._on_realtime_tick()
        sim._on_realtime_tick()  # no command yet: the drives hold, nothing is counted
        assert sim.command_age.age.total_periods == 0 and sim.sim.step_count == 2
        script = [  # (the state the command answers, or None: unlabelled; None: no command)
            (1, True),  # period 2 applies the answer to state 1: a period old
            (None, False),  # period 3: the same command, 2 periods old, none fresh
            (4, True),  # period 4 applies the answer to its own state
            ("unlabelled", True),  # taken as the answer to the latest state: 5
        ]
        for answers, _ in script:
            if answers == "unlabelled":
                sim._on_command(serialize_message(command_msg(hold)))
            elif answers is not None:
                sim._on_command(encoder.encode(hold, answers * PERIOD_NS))
            sim._on_realtime_tick()
        assert rig.spin_until(lambda: len(listener.sim_figures) == 4)
        figures = listener.sim_figures
        assert set(figures[0]) == set(COMMAND_AGE_FIGURES)
        assert [f["stamp_s"] for f in figures] == pytest.approx([2e-3, 3e-3, 4e-3, 5e-3], abs=1e-15)
        assert [f["answers_stamp_s"] for f in figures] == pytest.approx([1e-3, 1e-3, 4e-3, 5e-3], abs=1e-15)
        assert [f["age_periods"] for f in figures] == [1.0, 2.0, 0.0, 0.0]
        assert [f["fresh"] for f in figures] == [1.0, 0.0, 1.0, 1.0]
        assert [f["missed_periods"] for f in figures] == [0.0, 1.0, 1.0, 1.0]
        assert [f["age_p99_periods"] for f in figures] == [1.0, 2.0, 2.0, 2.0]
        # each command's state was published (its wall time remembered) before the command came
        assert all(0.0 < f["arrival_latency_s"] < 60.0 for f in figures)
        counters = sim.counters()
        assert counters["command_age_periods_p99"] == 2.0 and counters["command_age_periods"] == 0.0
        assert counters["periods_without_fresh_command"] == 1 and counters["command_age_window_periods"] == 4
    finally:
        sim.destroy_node()


def test_a_lockstep_loop_measures_no_latency_and_asks_for_no_priority(
    ros_context, tmp_path, rig, fifo_requests
):
    listener = rig.add(Listener(ros_context))
    sim = rig.add(simulator_node(ros_context, tmp_path))
    controller = rig.add(controller_node(ros_context, tmp_path, startup_wait_s=0.0))
    assert rig.wait_for_steps(sim, 200, timeout_s=60.0)
    assert listener.modes == ["lockstep"] and controller.loop_mode == "lockstep"
    assert sim.command_age is None and listener.count_publishers(COMMAND_LATENCY_TOPIC) == 0
    assert controller.state_age.age.total_periods == 0 and listener.controller_figures == []
    assert fifo_requests == {"fifo": [], "normal": []}
    controller.publish_diagnostics()
    assert rig.spin_until(lambda: controller_counters(listener))
    (counters,) = controller_counters(listener)
    assert "state_age_periods_p99" not in counters and counters["sched_fifo_priority"] == 0


def test_the_controller_publishes_the_age_of_each_state_it_answers(
    ros_context, tmp_path, rig, nominal_robot, fifo_requests
):
    listener = rig.add(Listener(ros_context))
    controller = rig.add(controller_node(ros_context, tmp_path, startup_wait_s=0.0))
    listener.mode_pub.publish(String(data="realtime"))
    assert rig.spin_until(lambda: controller.loop_mode == "realtime")
    assert rig.wait_for_subscribers([listener.link_pub, listener.motor_pub], 1)
    q0, theta = rest_state(nominal_robot)
    start = time.monotonic()
    for k in range(1, 21):  # about at wall pace
        time.sleep(max(0.0, start + k * 1e-3 - time.monotonic()))
        listener.publish_state(k * PERIOD_NS, q0, theta)
        assert rig.spin_until(lambda k=k: len(listener.controller_figures) == k)
    time.sleep(0.03)  # state 21 comes 30 ms after state 20: 29 periods late
    listener.publish_state(21 * PERIOD_NS, q0, theta)
    assert rig.spin_until(lambda: len(listener.controller_figures) == 21)
    listener.publish_state(25 * PERIOD_NS, q0, theta)  # states 22 to 24 never came
    assert rig.spin_until(lambda: len(listener.controller_figures) == 22)

    figures = listener.controller_figures
    assert set(figures[0]) == set(STATE_AGE_FIGURES)
    assert [round(f["stamp_s"] * 1e3) for f in figures] == [*range(1, 22), 25]
    for f in figures:  # the age counts the computation (the state's own arrival bounds the baseline)
        assert 0.0 < f["compute_s"] <= f["state_age_periods"] * 1e-3 + 1e-9
    # the baseline is at most state 19's offset (arrival - stamp): 21 is at least 30 - 2 ms later
    assert figures[20]["state_age_periods"] >= 28.0 and figures[20]["skipped_states"] == 0.0
    assert figures[20]["missed_periods"] >= 1.0 and figures[20]["state_age_p99_periods"] == float("inf")
    assert figures[21]["skipped_states"] == 3.0 and figures[21]["missed_periods"] >= 4.0
    assert controller.state_age.skipped_total == 3 and controller.state_age.age.p99_periods == float("inf")
    controller.publish_diagnostics()
    assert rig.spin_until(lambda: controller_counters(listener))
    (counters,) = controller_counters(listener)
    assert counters["skipped_states_total"] == 3 and counters["latency_window_ticks"] == 22
    assert counters["missed_periods"] >= 4 and counters["compute_us_p99"] > 0.0
    assert fifo_requests["fifo"] == [50]


def test_the_controller_follows_the_loop_mode_and_says_a_refusal_once(
    ros_context, tmp_path, rig, monkeypatch, fifo_requests
):
    controller = rig.add(controller_node(ros_context, tmp_path))
    said = Said()
    monkeypatch.setattr(controller, "get_logger", lambda: said)
    listener = rig.add(Listener(ros_context))
    # the controller's subscription and the listener's own
    assert rig.spin_until(lambda: listener.mode_pub.get_subscription_count() >= 2)
    listener.mode_pub.publish(String(data="realtime"))
    assert rig.spin_until(lambda: fifo_requests["fifo"] == [50])
    listener.mode_pub.publish(String(data="realtime"))  # said again (a restarted simulator): asked once
    time.sleep(0.3)
    listener.mode_pub.publish(String(data="lockstep"))
    assert rig.spin_until(lambda: fifo_requests["normal"] == [False])  # both were taken, in order
    assert fifo_requests["fifo"] == [50] and controller.thread_priority == 0
    listener.mode_pub.publish(String(data="realtime"))
    assert rig.spin_until(lambda: fifo_requests["fifo"] == [50, 50])
    assert said.of("warning") == [f"{REFUSED}: 50"]  # once
    assert controller.fifo_priority == 0  # refused: normal scheduling goes on
    assert any("back to normal scheduling" in text for text in said.of("info"))


def test_a_start_priority_is_asked_at_once_and_the_realtime_one_replaces_it(
    ros_context, tmp_path, rig, fifo_requests
):
    controller = rig.add(controller_node(ros_context, tmp_path, thread_priority=20))
    assert fifo_requests["fifo"] == [20]  # at start, before any state or mode
    listener = rig.add(Listener(ros_context))
    listener.mode_pub.publish(String(data="realtime"))
    assert rig.spin_until(lambda: fifo_requests["fifo"] == [20, 50])
    listener.mode_pub.publish(String(data="lockstep"))
    assert rig.spin_until(lambda: fifo_requests["fifo"] == [20, 50, 20])
    assert fifo_requests["normal"] == [] and controller.thread_priority == 20


def test_the_realtime_drives_keep_the_newest_command_and_drop_one_overtaken(ros_context, tmp_path, rig):
    """A command answering an older state than the one in force (overtaken on its way) is dropped and
    counted; the command in force stays, as the ROS-free loop's drives do."""
    sim = simulator_node(
        ros_context, tmp_path, mode="realtime", realtime_thread_priority=0, command_timeout_s=60.0
    )
    try:
        encoder = CommandEncoder(6)
        hold = sim.sim.robot.gravity(sim.config.initial_q_rad)
        for _ in range(5):
            sim._on_realtime_tick()
        newer, older = hold + 1.0, hold - 1.0
        sim._on_command(encoder.encode(newer, 4 * PERIOD_NS))
        sim._on_command(encoder.encode(older, 2 * PERIOD_NS))  # late: answers state 2
        sim._on_realtime_tick()
        assert sim.counters()["superseded_commands"] == 1
        np.testing.assert_array_equal(sim.sim.applied_torque, newer)
        sim._on_command(encoder.encode(older, 5 * PERIOD_NS))  # newer state: taken
        sim._on_realtime_tick()
        np.testing.assert_array_equal(sim.sim.applied_torque, older)
        assert sim.counters()["superseded_commands"] == 1
    finally:
        sim.destroy_node()
