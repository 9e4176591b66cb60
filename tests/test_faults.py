"""Faults during a run: the controller killed and restarted, the simulator restarted, lost
commands, a loop driven unstable.

The helpers at the top are shared with test_fuzz_messages.py and test_bad_config.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import spin_until
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from fjrc_controller.node import LATCHED, STATE_QOS, ControllerNode
from fjrc_controller.reference import SplineReference
from fjrc_controller.supervisor import Mode, Supervisor, SupervisorConfig
from fjrc_msgs_bridge.joint_state import JointSample, JointStateDecoder
from fjrc_msgs_bridge.trajectory import trajectory_msg
from fjrc_sim.config import config_dir, load_parameter_files
from fjrc_sim.node import SimulatorNode
from fjrc_sim.plant import FlexibleJointPlant

CONTROLLER_FILES = ("robot.yaml", "lmi.yaml", "controller.yaml")


def parameter_args(directory: Path, node_name: str, files, **overrides) -> list[str]:
    """``--ros-args`` with the node's config files and, last, an override file in ``directory``
    (rcl applies files in order; a bare ``-p`` would lose against the node's own block)."""
    args = ["--ros-args"]
    for name in files:
        args += ["--params-file", str(config_dir() / name)]
    if overrides:
        path = directory / f"{node_name}_overrides.yaml"
        path.write_text(yaml.safe_dump({node_name: {"ros__parameters": overrides}}))
        args += ["--params-file", str(path)]
    return args


def controller_args(directory: Path, **overrides) -> list[str]:
    return parameter_args(directory, "fjrc_controller", CONTROLLER_FILES, **overrides)


# -- shared pieces ----------------------------------------------------------------------------
NAMES = [f"joint_{i}" for i in range(1, 7)]
SIM_FILES = ("robot.yaml", "simulator.yaml")
MOVE_RAD = np.array([0.05, -0.05, 0.04, 0.0, -0.03, 0.05])


def start_pose() -> np.ndarray:
    return np.asarray(load_parameter_files([config_dir() / "simulator.yaml"], "fjrc_sim")["initial_q_rad"])


def small_move(q0: np.ndarray, dwell_s: float = 0.1, move_s: float = 0.6) -> SplineReference:
    """From rest at ``q0``: a dwell, then a smooth move by MOVE_RAD, at rest at the end; knots on whole ms."""
    times_ms = np.arange(0, round((2 * dwell_s + move_s) * 1000) + 1, 10)
    phase = np.clip((times_ms / 1000.0 - dwell_s) / move_s, 0.0, 1.0)
    smooth = phase**3 * (10 - 15 * phase + 6 * phase**2)
    return SplineReference(times_ms / 1000.0, q0 + smooth[:, None] * MOVE_RAD)


class Harness(Node):
    """Publishes a latched reference; records states, commands and controller internals by arrival."""

    def __init__(self, context, reference: SplineReference | None = None, start_s: float = 0.0) -> None:
        super().__init__("test_harness", context=context)
        self.trajectory = self.create_publisher(
            JointTrajectory, "/effort_controller/joint_trajectory", LATCHED
        )
        if reference is not None:
            self.trajectory.publish(trajectory_msg(reference, NAMES, start_s))
        self.decoder = JointStateDecoder(NAMES)
        self.link: list[JointSample] = []
        self.motor: list[JointSample] = []
        self.commands: list[np.ndarray] = []
        self.internals: list[Float64MultiArray] = []
        self.create_subscription(
            Float64MultiArray, "/effort_controller/internals", self.internals.append, 100
        )
        self.create_subscription(
            JointState, "/joint_states", lambda m: self.link.append(self.decoder.decode(m)), 100
        )
        self.create_subscription(
            JointState, "/motor_states", lambda m: self.motor.append(self.decoder.decode(m)), 100
        )
        self.create_subscription(
            Float64MultiArray,
            "/effort_controller/commands",
            lambda m: self.commands.append(np.array(m.data)),
            100,
        )


class LossyRelay(Node):
    """Forwards the controller's commands (remapped to ``/lossy/commands``) to the simulator,
    dropping every ``drop_every``-th one (deterministic, so runs can be compared)."""

    def __init__(self, context, drop_every: int) -> None:
        super().__init__("test_lossy_relay", context=context)
        self.drop_every = drop_every
        self.seen = self.dropped = 0
        self.out = self.create_publisher(Float64MultiArray, "/effort_controller/commands", STATE_QOS)
        self.create_subscription(Float64MultiArray, "/lossy/commands", self._forward, STATE_QOS)

    def _forward(self, msg: Float64MultiArray) -> None:
        self.seen += 1
        if self.drop_every and self.seen % self.drop_every == 0:
            self.dropped += 1
            return
        self.out.publish(msg)


@pytest.fixture()
def rig(ros_context, tmp_path):
    """add(node) puts a node on one executor; all are destroyed after the test (remove(node) earlier)."""
    executor = SingleThreadedExecutor(context=ros_context)
    live: list[Node] = []

    def add(node: Node) -> Node:
        live.append(node)
        executor.add_node(node)
        return node

    def remove(node: Node) -> None:
        live.remove(node)
        executor.remove_node(node)
        node.destroy_node()

    yield executor, add, remove
    for node in list(live):
        remove(node)
    executor.shutdown()


def simulator(ros_context, tmp_path, **overrides) -> SimulatorNode:
    return SimulatorNode(
        context=ros_context, cli_args=parameter_args(tmp_path, "fjrc_sim", SIM_FILES, **overrides)
    )


def controller(ros_context, tmp_path, remap: str | None = None, **overrides) -> ControllerNode:
    args = controller_args(tmp_path, diagnostics_period_s=100.0, **overrides)
    if remap:
        args += ["-r", f"/effort_controller/commands:={remap}"]
    return ControllerNode(context=ros_context, cli_args=args)


# -- the start guard (core) ---------------------------------------------------------------------
class ConstantLaw:
    def __init__(self) -> None:
        self.calls = 0

    def reset(self) -> None:
        pass

    def update(self, t, q, v, theta, theta_dot, ref, dt):
        self.calls += 1
        return np.full(6, 1.0), {"e": ref.q - q}


def test_a_reference_away_from_the_arm_is_held_not_tracked(nominal_robot):
    q0 = start_pose()
    config = SupervisorConfig(1e-3, 20, np.full(6, 2.0e4), np.full(6, 500.0), max_start_error_rad=0.05)
    law = ConstantLaw()
    supervisor = Supervisor(config, law, nominal_robot)
    at_rest = FlexibleJointPlant.at_rest(nominal_robot, q0).state
    far = small_move(q0 + np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.0]))
    supervisor.set_reference(0.0, far)
    first = supervisor.update(0.0, q0, at_rest.v, at_rest.theta, at_rest.theta_dot, 0.0)
    second = supervisor.update(1e-3, q0, at_rest.v, at_rest.theta, at_rest.theta_dot, 1e-3)
    assert first.mode is second.mode is Mode.HOLD_FAR_FROM_REFERENCE and law.calls == 0
    assert "0.300 rad from the arm on joint 3" in first.event and second.event is None  # said once
    np.testing.assert_allclose(
        first.tau, nominal_robot.gravity(q0), rtol=1e-12, atol=1e-9
    )  # the hold, at rest
    supervisor.set_reference(0.0, small_move(q0))  # one that starts where the arm is: tracked
    assert (
        supervisor.update(2e-3, q0, at_rest.v, at_rest.theta, at_rest.theta_dot, 2e-3).mode is Mode.TRACKING
    )
    # while tracking, a new reference that is far from the arm now is refused and tracking goes on
    refusal = supervisor.set_reference(0.0, far)
    assert "refused: it is 0.300 rad from the arm on joint 3" in refusal
    assert supervisor.update(3e-3, q0, at_rest.v, at_rest.theta, at_rest.theta_dot, 3e-3).mode is Mode.TRACKING
    assert supervisor.set_reference(0.0, small_move(q0)) is None  # a near one replaces the current one
    # time goes back (simulator restarted) while the arm is elsewhere: the re-anchored start is checked too
    moved = q0 + 2 * MOVE_RAD  # 0.1 rad from the start on joints 1, 2 and 6
    result = supervisor.update(0.0, moved, at_rest.v, at_rest.theta, at_rest.theta_dot, 0.0)
    assert (
        result.mode is Mode.HOLD_FAR_FROM_REFERENCE
        and "went back" in result.event
        and "rad from the arm" in result.event
    )


# -- in-process: the loop around a restarted or lossy node -------------------------------------
def unique_by_stamp(samples: list[JointSample]) -> list[JointSample]:
    """One sample per stamp, in stamp order (re-published states carry their stamp again)."""
    return [s for _, s in sorted({s.stamp_ns: s for s in samples}.items())]


def stamped_state_msgs(stamp_ns: int, q: np.ndarray, theta: np.ndarray) -> tuple[JointState, JointState]:
    link, motor = (JointState(name=NAMES, position=x.tolist(), velocity=[0.0] * 6) for x in (q, theta))
    for msg in (link, motor):
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    return link, motor


@pytest.mark.ros
def test_a_state_answered_before_gets_the_same_command_and_no_new_computation(
    ros_context, tmp_path, rig, nominal_robot
):
    executor, add, _ = rig
    q0 = start_pose()
    harness = add(Harness(ros_context, small_move(q0)))
    node = add(controller(ros_context, tmp_path))
    assert spin_until(executor, lambda: node.supervisor.has_reference)
    link_pub = harness.create_publisher(JointState, "/joint_states", STATE_QOS)
    motor_pub = harness.create_publisher(JointState, "/motor_states", STATE_QOS)
    assert spin_until(
        executor, lambda: link_pub.get_subscription_count() >= 2 and motor_pub.get_subscription_count() >= 2
    )
    theta = FlexibleJointPlant.at_rest(nominal_robot, q0).state.theta
    for stamp_ns, expected in ((1_000_000, 1), (1_000_000, 2), (2_000_000, 3)):
        link, motor = stamped_state_msgs(stamp_ns, q0, theta)
        link_pub.publish(link)
        motor_pub.publish(motor)
        assert spin_until(executor, lambda: len(harness.commands) == expected)
    assert node.duplicate_states == 1 and node.commands_sent == 3
    np.testing.assert_array_equal(harness.commands[1], harness.commands[0])  # the same command, sent again
    assert spin_until(executor, lambda: len(harness.internals) == 2)  # computed twice, for two stamps
    assert len(harness.internals) == 2


@pytest.mark.ros
def test_lockstep_loop_resumes_when_the_controller_is_replaced(ros_context, tmp_path, rig):
    executor, add, remove = rig
    q0 = start_pose()
    harness = add(Harness(ros_context, small_move(q0)))
    first = add(controller(ros_context, tmp_path))
    assert spin_until(executor, lambda: first.supervisor.has_reference)
    sim = add(simulator(ros_context, tmp_path, lockstep_republish_period_s=0.02))
    assert spin_until(executor, lambda: sim.sim.step_count >= 300, timeout_s=60.0)  # mid-move
    remove(first)  # the controller dies: the loop stalls, the simulator re-publishes its state
    stalled_at = sim.sim.step_count
    assert spin_until(executor, lambda: sim.republished_states >= 2)
    assert (
        sim.sim.step_count == stalled_at + 1 or sim.sim.step_count == stalled_at
    )  # a command in flight at most
    stalled_at = sim.sim.step_count
    second = add(controller(ros_context, tmp_path))
    assert spin_until(executor, lambda: sim.sim.step_count >= stalled_at + 300, timeout_s=60.0)
    assert second.supervisor.mode is Mode.TRACKING
    # copies of the stalled state queued for the new controller: answered again, dropped by the simulator
    assert sim.stale_commands == second.duplicate_states
    stamps = [s.stamp_ns for s in unique_by_stamp(harness.link)]
    assert np.all(np.diff(stamps) == 1_000_000)  # nothing skipped, nothing repeated by the plant
    # Torque applied by the drives, per period: the step at the hand-over against the largest
    # step while the first controller tracked the same move.
    applied = np.array([s.effort for s in unique_by_stamp(harness.motor)])
    steps = np.abs(np.diff(applied, axis=0))
    handover = steps[stalled_at - 2 : stalled_at + 5].max(axis=0)
    tracking = steps[10 : stalled_at - 2].max(axis=0)
    limit = sim.sim.robot.description.drives.torque_limit_nm
    print(
        f"lockstep hand-over: torque step {np.round(handover, 2).tolist()} Nm (tracking {np.round(tracking, 2).tolist()})"
    )
    assert np.all(handover <= np.maximum(2.0 * tracking, 1e-3 * limit))


@pytest.mark.ros
def test_simulator_restart_resets_the_controller_and_the_run_repeats(ros_context, tmp_path, rig):
    """A restarted simulator starts again at t = 0 at rest: the controller detects the stamp going
    back, resets its integral and restarts the reference, so the second run repeats the first."""
    executor, add, remove = rig
    q0 = start_pose()
    harness = add(Harness(ros_context, small_move(q0)))
    node = add(controller(ros_context, tmp_path))
    assert spin_until(executor, lambda: node.supervisor.has_reference)
    first_sim = add(simulator(ros_context, tmp_path))
    assert spin_until(executor, lambda: first_sim.sim.step_count >= 400, timeout_s=60.0)
    remove(first_sim)
    first_run = unique_by_stamp(harness.link)
    harness.link.clear()
    second_sim = add(simulator(ros_context, tmp_path))
    assert spin_until(executor, lambda: second_sim.sim.step_count >= 400, timeout_s=60.0)
    assert node.supervisor.restarts == 1 and node.supervisor.mode is Mode.TRACKING
    second_run = unique_by_stamp(harness.link)[:400]
    assert [s.stamp_ns for s in second_run] == [s.stamp_ns for s in first_run[:400]]
    moved = np.abs(first_run[399].position - q0).max()
    deviation = max(np.abs(a.position - b.position).max() for a, b in zip(first_run, second_run))
    print(
        f"simulator restart: second run within {deviation:.2e} rad of the first (arm moved {moved:.3f} rad)"
    )
    assert moved > 0.005 and deviation <= 1e-9


def run_lockstep_with_loss(ros_context, tmp_path, rig, drop_every: int, steps: int):
    executor, add, remove = rig
    q0 = start_pose()
    harness = add(Harness(ros_context, small_move(q0)))
    node = add(controller(ros_context, tmp_path, remap="/lossy/commands"))
    relay = add(LossyRelay(ros_context, drop_every))
    assert spin_until(executor, lambda: node.supervisor.has_reference)
    sim = add(simulator(ros_context, tmp_path, lockstep_republish_period_s=0.005))
    assert spin_until(executor, lambda: len({s.stamp_ns for s in harness.link}) > steps, timeout_s=90.0)
    result = (
        unique_by_stamp(harness.link)[: steps + 1],
        relay.dropped,
        sim.republished_states,
        node.duplicate_states,
    )
    for n in (sim, relay, node, harness):
        remove(n)
    return result


@pytest.mark.ros
def test_lost_commands_in_lockstep_cost_wall_time_only(ros_context, tmp_path, rig):
    """Every 5th command lost: the simulator waits, re-publishes, the controller re-sends the same
    command, and the run is the lossless one to the bit."""
    lossless, *_ = run_lockstep_with_loss(ros_context, tmp_path, rig, drop_every=0, steps=400)
    lossy, dropped, republished, resent = run_lockstep_with_loss(
        ros_context, tmp_path, rig, drop_every=5, steps=400
    )
    assert dropped >= 80 and republished >= dropped and resent >= dropped
    assert [s.stamp_ns for s in lossy] == [s.stamp_ns for s in lossless]
    for a, b in zip(lossy, lossless):
        np.testing.assert_array_equal(a.position, b.position)
        np.testing.assert_array_equal(a.velocity, b.velocity)
