"""The controller's supervisor: hold without reference or with stale state, reset on restart,
the tracking-error stop."""

from __future__ import annotations

import numpy as np
import pytest
from support.plant_rounding import rest_drift_bound
from support.tolerances import DESIRED_TORQUE_ROUNDINGS, gamma, rigid_body_magnitudes

from fjrc_controller.control.supervisor import Mode, Supervisor, SupervisorConfig
from fjrc_controller.trajectory.reference import SplineReference
from fjrc_msgs_bridge.parameters import ParameterError, ParameterReader
from fjrc_sim.friction import FrictionModel
from fjrc_sim.plant import FlexibleJointPlant

Q0 = np.array([0.0, 0.3, -0.3, 0.0, -1.2, 0.0])


class RecordingLaw:
    """Stands in for a law: returns a marker torque and counts resets."""

    def __init__(self) -> None:
        self.resets = 0
        self.samples = []

    def reset(self) -> None:
        self.resets += 1

    def update(self, t, q, v, theta, theta_dot, ref, dt, desired=None):
        self.samples.append((t, ref))
        return np.full(6, 7.0), {"e": ref.q - q}


def config(**changes) -> SupervisorConfig:
    return SupervisorConfig(
        control_period_s=1e-3,
        stale_after_periods=5,
        hold_stiffness_nm_per_rad=np.full(6, 2.0e4),
        hold_damping_nm_s_per_rad=np.full(6, 500.0),
        **changes,
    )


def reference() -> SplineReference:
    t = np.linspace(0.0, 1.0, 11)
    return SplineReference(t, Q0 + 0.1 * np.sin(np.pi * t)[:, None] ** 2)


def test_without_reference_it_holds_the_arm_against_gravity(nominal_robot):
    law = RecordingLaw()
    supervisor = Supervisor(config(), law, nominal_robot)
    plant = FlexibleJointPlant.at_rest(nominal_robot, Q0)
    s = plant.state
    result = supervisor.update(0.0, s.q, s.v, s.theta, s.theta_dot, now_s=0.0)
    assert result.mode is Mode.HOLD_NO_REFERENCE and not law.samples
    # exactly the gravity torque: at rest with the springs wound the hold's terms are
    # K_hold (theta_hold - theta) = K_hold 0 and D_hold 0
    np.testing.assert_array_equal(result.tau, nominal_robot.gravity(Q0))
    for k in range(500):  # 0.5 s of hold on the true plant: the arm stays put
        now = plant.state
        result = supervisor.update(k * 1e-3, now.q, now.v, now.theta, now.theta_dot, k * 1e-3)
        plant.step(result.tau, 1e-3, 10)
    # but for the rounding of 0.5 s of steps carried by the held dynamics (rest_drift_bound)
    hold = config()
    stiffness, damping = hold.hold_stiffness_nm_per_rad, hold.hold_damping_nm_s_per_rad
    gravity = nominal_robot.gravity(Q0)

    def hold_torque(x: np.ndarray) -> np.ndarray:
        return gravity + stiffness * (s.theta - x[12:18]) - damping * x[18:]

    error = gamma(DESIRED_TORQUE_ROUNDINGS) * rigid_body_magnitudes(nominal_robot.model, Q0, 0 * Q0, 0 * Q0)
    error += gamma(4) * (np.abs(gravity) + 2.0 * stiffness * np.abs(s.theta))
    bound = rest_drift_bound(nominal_robot, s, hold_torque, 500, 1e-3, 10, error)
    assert np.all(np.abs(plant.state.q - Q0) <= bound[:6])


def test_hold_pulls_a_displaced_motor_back(nominal_robot):
    supervisor = Supervisor(config(), RecordingLaw(), nominal_robot)
    plant = FlexibleJointPlant.at_rest(nominal_robot, Q0)
    s = plant.state
    first = supervisor.update(0.0, s.q, s.v, s.theta, s.theta_dot, 0.0)
    displaced = s.theta + 0.01
    second = supervisor.update(1e-3, s.q, s.v, displaced, s.theta_dot, 1e-3)
    np.testing.assert_allclose(second.tau - first.tau, -config().hold_stiffness_nm_per_rad * 0.01)


def test_tracks_once_the_reference_is_there_and_samples_it_at_reference_time(nominal_robot):
    law = RecordingLaw()
    supervisor = Supervisor(config(), law, nominal_robot)
    supervisor.set_reference(2.0, reference())
    zeros = np.zeros(6)
    result = supervisor.update(2.5, Q0, zeros, Q0, zeros, now_s=2.5)
    assert result.mode is Mode.TRACKING
    np.testing.assert_allclose(result.tau, 7.0)
    np.testing.assert_allclose(law.samples[-1][1].q, reference().sample(0.5).q)


def test_stale_state_holds_then_tracking_resumes_with_a_reset(nominal_robot):
    law = RecordingLaw()
    supervisor = Supervisor(config(), law, nominal_robot)
    supervisor.set_reference(0.0, reference())
    zeros = np.zeros(6)
    resets = law.resets
    stale = supervisor.update(0.100, Q0, zeros, Q0, zeros, now_s=0.100 + 6e-3)  # 6 periods old
    assert stale.mode is Mode.HOLD_STALE_STATE
    fresh = supervisor.update(0.200, Q0, zeros, Q0, zeros, now_s=0.2001)
    assert fresh.mode is Mode.TRACKING and law.resets == resets + 1


def test_time_going_back_resets_the_law_and_reanchors_the_reference(nominal_robot):
    law = RecordingLaw()
    supervisor = Supervisor(config(), law, nominal_robot)
    supervisor.set_reference(1.0, reference())
    zeros = np.zeros(6)
    supervisor.update(1.5, Q0, zeros, Q0, zeros, 1.5)
    resets = law.resets
    result = supervisor.update(0.0, Q0, zeros, Q0, zeros, 0.0)  # simulator restarted at t = 0
    assert law.resets == resets + 1 and supervisor.restarts == 1 and "went back" in result.event
    # the reference starts again from its start: re-anchored at 0 + max(0, 1 - 1.5), exactly 0
    assert supervisor.reference_time(0.0) == 0.0


def test_new_reference_resets_the_integral(nominal_robot):
    law = RecordingLaw()
    supervisor = Supervisor(config(), law, nominal_robot)
    supervisor.set_reference(0.0, reference())
    before = law.resets
    supervisor.set_reference(3.0, reference())
    assert law.resets == before + 1


@pytest.mark.parametrize(
    "key, value, match",
    [
        ("watchdog.stale_after_periods", 0, "stale_after_periods.*>= 1"),
        ("hold.stiffness_nm_per_rad", [1.0] * 5, "6 entries"),
        ("control_period_s", -1e-3, "> 0"),
        ("watchdog.max_tracking_error_rad", 0.0, "'watchdog.max_tracking_error_rad' must be > 0"),
        # a start guard wider than the stop would start tracking from an error that stops it
        ("watchdog.max_start_error_rad", 0.06, "'watchdog.max_start_error_rad' .* must not exceed"),
    ],
)
def test_bad_supervisor_parameters_name_the_key(key, value, match):
    params = {
        "control_period_s": 1e-3,
        "watchdog.stale_after_periods": 5,
        "watchdog.max_tracking_error_rad": 0.05,
        "hold.stiffness_nm_per_rad": [2.0e4] * 6,
        "hold.damping_nm_s_per_rad": [500.0] * 6,
    }
    params[key] = value
    with pytest.raises(ParameterError, match=match):
        SupervisorConfig.from_parameters(ParameterReader(params))


class DesiredTorqueLaw(RecordingLaw):
    uses_desired_torque = True

    def update(self, t, q, v, theta, theta_dot, ref, dt, desired=None):
        self.desired = desired
        return super().update(t, q, v, theta, theta_dot, ref, dt)


def test_a_law_that_uses_h_d_gets_the_exact_values_from_the_table(nominal_robot):
    """The law is handed the table's reading at the reference time, t - start: the very numbers of
    a table of the same reference on the same grid (a node's numbers do not depend on how the nodes
    were grouped, a reading on what was read before). Those are h_d's to the table's rounding
    (tests/test_desired_torque.py)."""
    from fjrc_controller.control.desired_torque import DesiredTorqueModel, DesiredTorqueTable

    law = DesiredTorqueLaw()
    supervisor = Supervisor(config(), law, nominal_robot)
    supervisor.set_reference(0.25, reference())
    table = DesiredTorqueTable(DesiredTorqueModel(nominal_robot), reference(), config().control_period_s)
    for t in (0.25 + 0.137, 0.25 + 0.5, 0.25 + 0.999):
        ref = reference().sample(t - 0.25)
        supervisor.update(t, ref.q, ref.qd, ref.q, ref.qd, now_s=t)
        read = table.at(t - 0.25)
        for field in ("h", "h_dot", "h_ddot"):
            np.testing.assert_array_equal(getattr(law.desired, field), getattr(read, field))


def test_the_h_d_table_fills_during_the_ticks_ahead_of_every_read(nominal_robot):
    """set_reference computes no node (a callback that built the whole table held the 1 kHz loop
    for 0.44-0.6 s); work_ahead after each tick stays ahead of the ticks from the start."""
    from fjrc_controller.control.desired_torque import DesiredTorqueModel
    from fjrc_controller.control.supervisor import DESIRED_TORQUE_NODES_PER_TICK

    law = DesiredTorqueLaw()
    supervisor = Supervisor(config(), law, nominal_robot)
    supervisor.set_reference(0.0, reference())
    nodes = supervisor.desired_torque_nodes_pending
    assert nodes == 1001
    ticks = 0
    while supervisor.desired_torque_nodes_pending:
        t = ticks * 1e-3
        ref = reference().sample(t)
        supervisor.update(t, ref.q, ref.qd, ref.q, ref.qd, now_s=t)
        supervisor.work_ahead()
        ticks += 1
    assert ticks == -(-nodes // DESIRED_TORQUE_NODES_PER_TICK)
    assert supervisor.desired_torque_nodes_on_demand == 0
    # the last read was at node ticks - 1 (t = k * 1 ms, as the table computes its node times): its h
    # is the model's at the reference sampled there as the table samples it, to the last bit
    t = (ticks - 1) * 1e-3
    node = reference().sample_inside(np.array([t]))
    exact = DesiredTorqueModel(nominal_robot).evaluate_batch(node.q, node.qd, node.qdd, node.q3, node.q4)
    np.testing.assert_array_equal(law.desired.h, exact.h[0])


def test_hold_keeps_the_arm_still_when_the_true_payload_differs(robot_description, nominal_robot):
    """The model assumes 165 kg, the plant carries none: the hold must not move the arm."""
    from fjrc_msgs_bridge.parameters import config_dir, load_parameter_files
    from fjrc_sim.robot import FlexibleJointRobot

    empty = FlexibleJointRobot.build(robot_description, payload_mass_kg=0.0)
    params = load_parameter_files([config_dir() / "controller.yaml"], "fjrc_controller")
    configured = SupervisorConfig.from_parameters(ParameterReader(params))  # the hold gains in use
    supervisor = Supervisor(configured, RecordingLaw(), nominal_robot)
    plant = FlexibleJointPlant.at_rest(empty, Q0)
    first = None
    for k in range(1000):
        s = plant.state
        result = supervisor.update(k * 1e-3, s.q, s.v, s.theta, s.theta_dot, k * 1e-3)
        first = result.tau if first is None else first
        plant.step(result.tau, 1e-3, 10)
    # the latency-tolerant 10 Hz hold sags 3.9 mrad under the whole payload's model error
    assert np.abs(plant.state.q - Q0).max() < 5e-3
    # no step at entry beyond the model's own gravity error
    gravity_error = np.abs(nominal_robot.gravity(Q0) - empty.gravity(Q0))
    assert np.all(np.abs(first - empty.gravity(Q0)) <= gravity_error + 1e-6)


@pytest.mark.parametrize("delay_periods", [1, 3])
def test_the_configured_hold_brings_a_kicked_arm_back_to_rest_despite_command_latency(delay_periods):
    """Realtime runs answer a state one or more periods late. The simulator core with the
    controller's configured hold, each command applied ``delay_periods`` late, 200 Nm on every
    motor for 20 ms: after 2 s the arm is back where it was and at rest (a hold with the stiff
    pd_gravity gains diverges at 2 periods)."""
    from fjrc_msgs_bridge.parameters import config_dir, load_parameter_files
    from fjrc_sim.robot import FlexibleJointRobot
    from fjrc_sim.simulator import Simulator, read_configuration

    simulator_config, description = read_configuration(
        load_parameter_files([config_dir() / "robot.yaml", config_dir() / "simulator.yaml"], "fjrc_sim")
    )
    params = load_parameter_files([config_dir() / "controller.yaml"], "fjrc_controller")
    nominal = FlexibleJointRobot.build(description)
    law = RecordingLaw()  # never asked: there is no reference, the supervisor holds
    supervisor = Supervisor(SupervisorConfig.from_parameters(ParameterReader(params)), law, nominal)
    simulator = Simulator(simulator_config, description)
    start = simulator.plant.state.q.copy()
    in_flight = [simulator.applied_torque.copy()] * delay_periods
    for k in range(2000):
        s = simulator.plant.state
        tau = supervisor.update(k * 1e-3, s.q, s.v, s.theta, s.theta_dot, k * 1e-3).tau
        in_flight.append(tau + (200.0 if 100 <= k < 120 else 0.0))
        simulator.advance(in_flight.pop(0))
    assert supervisor.mode is Mode.HOLD_NO_REFERENCE and not law.samples
    assert np.abs(simulator.plant.state.q - start).max() < 1e-4
    assert np.abs(simulator.plant.state.v).max() < 1e-3


# -- the tracking-error stop ------------------------------------------------------------------------
MAX_TRACKING_ERROR_RAD = 0.05


def tracking_supervisor(nominal_robot, law) -> Supervisor:
    """Tracking reference() from t = 0, with the stop at MAX_TRACKING_ERROR_RAD and a start guard."""
    supervisor = Supervisor(
        config(max_tracking_error_rad=MAX_TRACKING_ERROR_RAD, max_start_error_rad=0.02), law, nominal_robot
    )
    supervisor.set_reference(0.0, reference())
    return supervisor


def tick_off_reference(supervisor: Supervisor, t: float, offset: np.ndarray):
    """One tick with the arm at rest, ``offset`` (6,) rad from the reference at ``t``."""
    q = reference().sample(t).q + offset
    zeros = np.zeros(6)
    return supervisor.update(t, q, zeros, q, zeros, now_s=t)


def joint_offset(joint: int, value: float) -> np.ndarray:
    offset = np.zeros(6)
    offset[joint] = value
    return offset


def test_a_joint_beyond_the_tracking_bound_stops_tracking_and_holds_where_it_is(nominal_robot):
    law = RecordingLaw()
    supervisor = tracking_supervisor(nominal_robot, law)
    assert tick_off_reference(supervisor, 0.100, np.zeros(6)).mode is Mode.TRACKING
    calls = len(law.samples)
    result = tick_off_reference(supervisor, 0.101, joint_offset(2, -0.051))
    assert result.mode is Mode.HOLD_TRACKING_LOST and supervisor.mode is Mode.HOLD_TRACKING_LOST
    assert len(law.samples) == calls  # the law no longer drives the arm
    assert "joint 3" in result.event and "0.051 rad" in result.event and "at most 0.05" in result.event
    # the hold of the measured pose: at rest with theta = q, gravity compensation at q alone
    q = reference().sample(0.101).q + joint_offset(2, -0.051)
    np.testing.assert_array_equal(result.tau, nominal_robot.gravity(q))  # G(q) + K 0 - D 0


def test_the_stop_is_latched_and_said_once_until_a_new_reference(nominal_robot):
    law = RecordingLaw()
    supervisor = tracking_supervisor(nominal_robot, law)
    tick_off_reference(supervisor, 0.100, np.zeros(6))
    assert tick_off_reference(supervisor, 0.101, joint_offset(4, 0.06)).event is not None
    calls = len(law.samples)
    # back on the reference, stale for a while, then fresh again, then the clock going back:
    # still held, and nothing more said about the stop
    later = [tick_off_reference(supervisor, 0.102 + 1e-3 * k, np.zeros(6)) for k in range(20)]
    zeros, q = np.zeros(6), reference().sample(0.2).q
    stale = supervisor.update(0.2, q, zeros, q, zeros, now_s=0.2 + 6e-3)
    fresh = supervisor.update(0.201, q, zeros, q, zeros, now_s=0.201)
    start = reference().sample(0.0).q
    restarted = supervisor.update(0.0, start, zeros, start, zeros, 0.0)
    assert stale.mode is Mode.HOLD_STALE_STATE
    assert all(r.mode is Mode.HOLD_TRACKING_LOST for r in [*later, fresh, restarted])
    assert all(r.event is None for r in [*later, stale, fresh])
    assert "tracking lost" not in restarted.event  # only the restart is reported
    assert len(law.samples) == calls


def test_a_new_reference_releases_the_stop_through_the_start_guard(nominal_robot):
    law = RecordingLaw()
    supervisor = tracking_supervisor(nominal_robot, law)
    tick_off_reference(supervisor, 0.100, np.zeros(6))
    tick_off_reference(supervisor, 0.101, joint_offset(0, 0.2))
    held = reference().sample(0.101).q + joint_offset(0, 0.2)
    zeros = np.zeros(6)
    # a new reference that starts 0.2 rad from the arm: the start guard keeps holding
    supervisor.set_reference(0.102, reference())
    far = supervisor.update(0.102, held, zeros, held, zeros, 0.102)
    assert far.mode is Mode.HOLD_FAR_FROM_REFERENCE
    # one that starts where the arm is: tracking again, with a fresh law
    resets = law.resets
    starts_at_arm = SplineReference(np.linspace(0.0, 1.0, 11), np.tile(held, (11, 1)))
    supervisor.set_reference(0.103, starts_at_arm)
    tracking = supervisor.update(0.103, held, zeros, held, zeros, 0.103)
    assert tracking.mode is Mode.TRACKING and law.resets > resets
    np.testing.assert_allclose(law.samples[-1][1].q, held)


def test_no_stop_within_the_bound(nominal_robot):
    law = RecordingLaw()
    supervisor = tracking_supervisor(nominal_robot, law)
    tick_off_reference(supervisor, 0.100, np.zeros(6))
    # 0.9 x the bound on every joint in turn, for 100 ticks each
    results = [
        tick_off_reference(
            supervisor, 0.101 + 1e-3 * (100 * joint + k), joint_offset(joint, 0.9 * MAX_TRACKING_ERROR_RAD)
        )
        for joint in range(6)
        for k in range(100)
    ]
    assert all(r.mode is Mode.TRACKING and r.event is None for r in results)


def test_a_law_that_runs_away_is_stopped_and_the_arm_held():
    """ct_rigid on the +30 % inertia plant (the simulator core, 165 kg) drifts off a reference that
    holds the start pose (1.2 rad on joint 2 within 3 s without the stop, measured): with the
    configured supervisor it ends in the tracking-error hold and the arm stays close to where it
    tripped."""
    from fjrc_controller.control.gains import ControllerGains
    from fjrc_controller.control.laws import make_law
    from fjrc_msgs_bridge.parameters import config_dir, load_parameter_files
    from fjrc_sim.robot import FlexibleJointRobot, RobotDescription
    from fjrc_sim.simulator import Simulator

    files = [config_dir() / "robot.yaml", config_dir() / "controller.yaml"]
    params = load_parameter_files(files, "fjrc_controller")
    params["law"] = "ct_rigid"
    read = ParameterReader(params)
    nominal = FlexibleJointRobot.build(RobotDescription.from_parameters(read))
    configured = SupervisorConfig.from_parameters(read)
    supervisor = Supervisor(configured, make_law(ControllerGains.from_parameters(read), nominal), nominal)
    simulator = Simulator.from_files([config_dir() / "scenarios" / "inertia_plus_30.yaml"])
    q0 = simulator.state.q.copy()
    supervisor.set_reference(0.0, SplineReference(np.linspace(0.0, 3.0, 7), np.tile(q0, (7, 1))))
    events, held = [], []  # held: the link positions (6,) from the tick that tripped on
    for _ in range(2000):  # 2 s
        s = simulator.state
        result = supervisor.update(simulator.time_s, s.q, s.v, s.theta, s.theta_dot, simulator.time_s)
        if result.event:
            events.append(result.event)
        if result.mode is Mode.HOLD_TRACKING_LOST:
            held.append(s.q.copy())
        simulator.advance(result.tau)
    assert supervisor.mode is Mode.HOLD_TRACKING_LOST
    assert len(events) == 1 and "tracking lost" in events[0], events
    print(events[0])
    held = np.array(held)
    # measured: tripped at 0.332 s on joint 5 (0.050 rad); then at most 5.1 mrad of motion, and at
    # the end at rest (2.7e-5 rad/s)
    assert np.abs(held[0] - q0).max() <= configured.max_tracking_error_rad + 0.005
    assert np.abs(held - held[0]).max() < 0.02
    assert np.abs(simulator.state.v).max() < 1e-3


def test_friction_compensation_adds_the_model_at_the_reference_velocity_while_tracking(nominal_robot):
    """The controller's friction model at q_d' is added to the law's torque while tracking (and shown
    as tau_friction), not in the hold; none configured adds nothing (the same torque, bit for bit)."""
    model = FrictionModel(
        coulomb_nm=np.array([30.0, 150.0, 75.0, 3.0, 3.0, 0.5]),
        static_nm=np.array([45.0, 225.0, 112.5, 4.5, 4.5, 0.75]),
        stribeck_velocity_rad_s=np.full(6, 0.05),
        viscous_nm_s_per_rad=np.full(6, 2.0),
        sign_velocity_rad_s=1e-3,
    )
    zeros = np.zeros(6)
    with_model = Supervisor(config(friction_compensation=model), RecordingLaw(), nominal_robot)
    without = Supervisor(config(), RecordingLaw(), nominal_robot)
    held = with_model.update(0.0, Q0, zeros, Q0, zeros, 0.0)
    assert held.mode is Mode.HOLD_NO_REFERENCE
    np.testing.assert_array_equal(held.tau, without.update(0.0, Q0, zeros, Q0, zeros, 0.0).tau)
    for supervisor in (with_model, without):
        supervisor.set_reference(2.0, reference())
    t = 2.3  # the reference moves: q_d' != 0 on every joint
    ref = reference().sample(0.3)
    assert np.all(np.abs(ref.qd) > 0.01)
    compensated = with_model.update(t, ref.q, zeros, ref.q, zeros, t)
    plain = without.update(t, ref.q, zeros, ref.q, zeros, t)
    np.testing.assert_array_equal(plain.tau, np.full(6, 7.0))
    assert "tau_friction" not in plain.internals
    qd = with_model.law.samples[-1][1].qd  # the reference as the supervisor sampled it
    np.testing.assert_array_equal(compensated.internals["tau_friction"], model.torque(qd))
    np.testing.assert_array_equal(compensated.tau, 7.0 + model.torque(qd))
    assert np.all(np.sign(compensated.tau - 7.0) == np.sign(ref.qd))


def test_a_bad_friction_compensation_is_named():
    params = {
        "control_period_s": 1e-3,
        "watchdog.stale_after_periods": 5,
        "watchdog.max_tracking_error_rad": 0.05,
        "hold.stiffness_nm_per_rad": 1.0,
        "hold.damping_nm_s_per_rad": 1.0,
        "friction_compensation.coulomb_nm": 10.0,
        "friction_compensation.static_nm": 5.0,
    }
    with pytest.raises(ParameterError, match="friction_compensation.static_nm"):
        SupervisorConfig.from_parameters(ParameterReader(params, "fjrc_controller"))


class VelocityLaw(RecordingLaw):
    def update(self, t, q, v, theta, theta_dot, ref, dt, desired=None):
        self.samples.append((t, np.array(v)))
        return np.zeros(6), {}


def test_the_link_velocity_filter_is_a_first_order_low_pass_started_on_the_first_state(nominal_robot):
    """With link_velocity_cutoff_hz the law gets y_k = y_{k-1} + a (v_k - y_{k-1}), y_0 = v_0; the
    motor velocity and positions pass unchanged. A unit step in v reaches 1 - (1 - a)^k after k ticks."""
    law = VelocityLaw()
    supervisor = Supervisor(config(link_velocity_cutoff_hz=100.0), law, nominal_robot)
    supervisor.set_reference(0.0, reference())
    a = 1.0 - np.exp(-2.0 * np.pi * 100.0 * 1e-3)
    zeros, ones = np.zeros(6), np.ones(6)
    ref = reference().sample(0.0)
    supervisor.update(0.0, ref.q, zeros, ref.q, zeros, 0.0)
    for k in range(1, 6):
        supervisor.update(k * 1e-3, reference().sample(k * 1e-3).q, ones, ref.q, zeros, k * 1e-3)
        expected = 1.0 - (1.0 - a) ** k
        np.testing.assert_allclose(law.samples[-1][1], expected, rtol=8 * k * np.finfo(float).eps)
    unfiltered = VelocityLaw()
    plain = Supervisor(config(), unfiltered, nominal_robot)
    plain.set_reference(0.0, reference())
    plain.update(0.0, ref.q, ones, ref.q, zeros, 0.0)
    np.testing.assert_array_equal(unfiltered.samples[-1][1], ones)
