"""Simulator core by direct calls: configuration, time, saturation, hold, divergence."""

import math

import numpy as np
import pytest
from support.moves import push_in_realtime
from support.plant_rounding import gravity_command, rest_drift_bound, simulator_rest_bound

from fjrc_msgs_bridge.parameters import ParameterError, config_dir
from fjrc_sim.modes import rk4_added_damping_ratio
from fjrc_sim.plant import FlexibleJointPlant
from fjrc_sim.simulator import SimulationDiverged, Simulator

PERIOD_NS = 1_000_000
PERIOD_S = PERIOD_NS * 1e-9  # as the simulator computes its period


@pytest.fixture()
def simulator() -> Simulator:
    return Simulator.from_files()


@pytest.mark.parametrize("scenario", sorted(p.stem for p in (config_dir() / "scenarios").glob("*.yaml")))
def test_every_scenario_builds_a_plant_with_its_scale_factors(scenario):
    simulator = Simulator.from_files([config_dir() / "scenarios" / f"{scenario}.yaml"])
    plant = simulator.config.plant
    assert simulator.robot.description.payload.mass_kg == plant.payload_mass_kg
    np.testing.assert_allclose(
        simulator.robot.stiffness_nm_per_rad,
        simulator.robot.description.drives.stiffness_nm_per_rad * plant.stiffness_scale,
    )


def test_stiffness_scale_takes_one_number_or_six():
    one = Simulator.from_files(overrides={"plant.stiffness_scale": 0.7})
    six = Simulator.from_files(overrides={"plant.stiffness_scale": [0.7] * 6})
    np.testing.assert_array_equal(one.robot.stiffness_nm_per_rad, six.robot.stiffness_nm_per_rad)


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"mode": "fast"}, "'mode' must be one of"),
        ({"control_period_s": 0.0}, "'control_period_s' must be > 0"),
        ({"control_period_s": 1.0e-3 + 1e-13}, "whole number of nanoseconds"),
        ({"substeps": -1}, "'substeps' must be >= 0"),
        # one step of 1 ms on the empty gripper's 281 Hz wrist mode: w h = 1.8
        ({"substeps": 1, "plant.payload_mass_kg": 0.0}, "'substeps': 1 sub-steps give w_max h = 1.77"),
        ({"plant.stiffness_scale": [1.0, 1.0, -0.5, 1.0, 1.0, 1.0]}, "'plant.stiffness_scale' must be > 0"),
        ({"plant.stiffness_scale": [1.0, 1.0]}, "'plant.stiffness_scale' must have 6 entries"),
        ({"plant.payload_mass_kg": -1.0}, "'plant.payload_mass_kg' must be >= 0"),
        ({"plant.damping_scale": "none"}, "'plant.damping_scale' must be a list of numbers"),
        ({"initial_q_rad": [0.0, 2.0, 0.0, 0.0, 0.0, 0.0]}, "'initial_q_rad'.*outside the joint limits"),
        ({"hold.bandwidth_hz": 0.0}, "'hold.bandwidth_hz' must be > 0"),
        ({"clock_period_s": 0.0015}, "'clock_period_s' must be a whole number"),
        ({"clock_period_s": 0.0}, "'clock_period_s' must be > 0"),
        ({"plant.stifness_scale": 1.0}, "unknown parameter.*plant.stifness_scale"),
        # the divergence bounds are the robot's plausibility bounds (config/robot.yaml)
        (
            {"robot.plausibility.joint_limit_margin_rad": -0.1},
            "'robot.plausibility.joint_limit_margin_rad' must be >= 0",
        ),
        (
            {"robot.plausibility.speed_limit_factor": 0.0},
            "'robot.plausibility.speed_limit_factor' must be > 0",
        ),
        (
            {"robot.plausibility.torque_limit_factor": "3"},
            "'robot.plausibility.torque_limit_factor' must be a number",
        ),
        ({"divergence.speed_limit_factor": 3.0}, "unknown parameter.*divergence.speed_limit_factor"),
    ],
)
def test_bad_parameters_are_rejected_naming_the_key(overrides, match):
    with pytest.raises(ParameterError, match=match):
        Simulator.from_files(overrides=overrides)


def test_substeps_come_from_the_stiffest_mode_and_the_damping_bound():
    """Fewest sub-steps whose RK4 damping on the stiffest mode is within the bound: more for the
    empty gripper (281 Hz wrist mode) than for the rated payload (99 Hz)."""
    loaded = Simulator.from_files()
    empty = Simulator.from_files(overrides={"plant.payload_mass_kg": 0.0})
    bound = loaded.config.auto_substeps_max_damping_ratio
    for simulator in (loaded, empty):
        choice = simulator.integrator
        assert choice.added_damping_ratio <= bound
        assert choice.omega_h <= 1.0
        assert (
            rk4_added_damping_ratio(choice.max_angular_frequency_rad_s * 1e-3 / (choice.substeps - 1)) > bound
        )
    assert empty.integrator.substeps > loaded.integrator.substeps
    assert Simulator.from_files(overrides={"substeps": 5}).integrator.substeps == 5


def test_time_advances_by_exactly_one_period_per_command(simulator):
    tau = simulator.robot.gravity(simulator.state.q)
    for _ in range(1000):
        simulator.advance(tau)
    assert simulator.step_count == 1000
    assert simulator.time_ns == 1000 * PERIOD_NS
    assert simulator.time_s == 1.0


def test_gravity_torque_keeps_the_initial_pose(simulator):
    q0 = simulator.config.initial_q_rad
    start = simulator.state
    gravity = simulator.robot.gravity(q0)
    for _ in range(500):
        simulator.advance(simulator.robot.gravity(q0))
    # still but for the rounding of 0.5 s of steps carried by the dynamics (rest_drift_bound)
    _, error = gravity_command(simulator.robot, q0)
    substeps = simulator.integrator.substeps
    bound = rest_drift_bound(simulator.robot, start, lambda x: gravity, 500, PERIOD_S, substeps, error)
    assert np.all(np.abs(simulator.state.q - q0) <= bound[:6])
    np.testing.assert_array_equal(simulator.applied_torque, gravity)  # within the limits: not clipped


def test_torques_beyond_the_limits_saturate_and_are_counted(simulator):
    limit = simulator.robot.description.drives.torque_limit_nm
    command = simulator.robot.gravity(simulator.state.q)
    command[1] = 2.0 * limit[1]
    command[4] = -3.0 * limit[4]
    for _ in range(3):
        simulator.advance(command)
    assert simulator.applied_torque[1] == limit[1] and simulator.applied_torque[4] == -limit[4]
    np.testing.assert_array_equal(simulator.applied_torque[[0, 2, 3, 5]], command[[0, 2, 3, 5]])
    np.testing.assert_array_equal(simulator.saturations, [0, 3, 0, 0, 3, 0])


def realtime_simulator() -> Simulator:
    return Simulator.from_files(overrides={"mode": "realtime", "command_timeout_s": 0.05})


def test_realtime_holds_until_the_first_command_and_the_arm_stays_still():
    simulator = realtime_simulator()
    q0, now = simulator.config.initial_q_rad, 100.0
    for i in range(300):
        simulator.advance_realtime(now + i * 1e-3)
    assert simulator.hold_periods == 300 and simulator.command_timeouts == 0
    rest = FlexibleJointPlant.at_rest(simulator.robot, q0).state
    np.testing.assert_array_equal(simulator.hold_theta, rest.theta)
    # still but for the rounding of 0.3 s of held steps (rest_drift_bound with the hold's torque)
    assert np.all(np.abs(simulator.state.q - q0) <= simulator_rest_bound(simulator, "hold")[:6])


def test_realtime_holds_the_last_command_until_it_is_stale():
    simulator = realtime_simulator()
    command = simulator.robot.gravity(simulator.state.q) + 50.0
    simulator.submit(command, 10.0)
    simulator.advance_realtime(10.001)
    simulator.advance_realtime(10.049)  # 49 ms old: still applied (zero-order hold)
    assert simulator.hold_theta is None and simulator.hold_periods == 0
    np.testing.assert_array_equal(simulator.applied_torque, command)
    simulator.advance_realtime(10.051)  # 51 ms old: the drives hold
    assert simulator.hold_theta is not None
    assert simulator.hold_periods == 1 and simulator.command_timeouts == 1
    simulator.submit(command, 10.052)  # a fresh command ends the hold at once
    simulator.advance_realtime(10.052)
    assert simulator.hold_theta is None
    np.testing.assert_array_equal(simulator.applied_torque, command)


def test_hold_stops_a_moving_arm_and_keeps_the_motors_where_it_began():
    """From about 2 rad/s: after 3 s of hold everything is still (1e-6 rad/s), the motors are back
    at the held angles (1e-8 rad) and the links within 5 mrad of where the hold began."""
    simulator = realtime_simulator()
    now = push_in_realtime(simulator)
    simulator.advance_realtime(now + 0.05)
    held, q_at_hold = simulator.hold_theta, simulator.state.q
    assert held is not None and np.max(np.abs(simulator.state.v)) > 1.0
    for i in range(3000):
        simulator.advance_realtime(now + 0.05 + (i + 1) * 1e-3)
    s = simulator.state
    assert np.max(np.abs(s.v)) < 1e-6 and np.max(np.abs(s.theta_dot)) < 1e-6
    np.testing.assert_allclose(s.theta, held, rtol=0, atol=1e-8)
    np.testing.assert_allclose(s.q, q_at_hold, rtol=0, atol=5e-3)
    assert simulator.command_timeouts == 1


def test_divergence_is_caught_before_the_state_turns_non_finite(simulator):
    """Full torque on the wrist roll: its speed passes 3 x its limit; the step is refused, the last
    good (finite, in-bounds) state kept, the reason names the joint, and nothing advances after."""
    command = simulator.robot.gravity(simulator.state.q)
    command[5] = simulator.robot.description.drives.torque_limit_nm[5]
    with pytest.raises(SimulationDiverged, match="speed.*joint_6") as raised:
        for _ in range(10_000):
            simulator.advance(command)
    steps = simulator.step_count
    assert 0 < steps < 10_000
    s = simulator.state
    assert s.is_finite() and abs(s.v[5]) <= 3.0 * simulator.robot.velocity_limit_rad_per_s[5]
    assert f"t = {(steps + 1) * 1e-3:.3f} s" in str(raised.value)
    with pytest.raises(SimulationDiverged, match="diverged earlier"):
        simulator.advance(command)
    assert simulator.step_count == steps


def test_a_non_finite_state_is_reported_as_such(simulator):
    s = simulator.state
    s.v[2] = math.nan
    simulator.plant.state = s
    with pytest.raises(SimulationDiverged, match="not finite"):
        simulator.advance(np.zeros(6))
