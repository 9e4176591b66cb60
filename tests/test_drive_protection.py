"""The drives protect the gearboxes (fjrc_sim.drive): the torque-rate limit clips each period's
step exactly; a wrist driven at its elastic resonance trips its drive into the protective hold
before the divergence bound (and diverges without the trip); the drive hands back once the
commands are within limits again; the parameters are checked; the defaults never bind on the
default path."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest
import yaml
from support.moves import push_in_realtime

from fjrc_controller.experiment.ablation import planned_run
from fjrc_controller.experiment.closed_loop import ClosedLoop
from fjrc_msgs_bridge.parameters import ParameterError, config_dir
from fjrc_sim.drive import Drive, DriveLimits, DriveMode
from fjrc_sim.node import NODE_NAME, SimulatorNode
from fjrc_sim.simulator import SimulationDiverged, Simulator

WRIST = 5  # joint_6
OFF = {"drive.torque_rate_limit_nm_per_s": 0.0, "drive.gearbox_torque_limit_nm": 0.0}
HELD = DriveMode.GEARBOX_HOLD


def period_s(simulator: Simulator) -> float:
    return simulator.config.control_period_ns * 1e-9  # as the simulator computes its period


def elastic_torque(simulator: Simulator) -> np.ndarray:
    x = simulator.plant.state_vector
    return simulator.robot.stiffness_nm_per_rad * (x[12:18] - x[:6])


class ResonatingWrist:
    """Commands from the loop's own state: every axis but the wrist roll held at its start by a
    motor PD with gravity (10 Hz, critically damped); the wrist roll bang-bang at its full torque
    in phase with its spring's deflection rate theta' - q', which pumps its elastic mode."""

    def __init__(self, simulator: Simulator) -> None:
        self.simulator = simulator
        inertia = simulator.robot.reflected_inertia_kg_m2
        w = 2 * math.pi * 10.0
        self.kp, self.kd = inertia * w * w, inertia * 2 * w
        self.theta0 = simulator.measured_vector[12:18].copy()
        self.amplitude = simulator.robot.description.drives.torque_limit_nm[WRIST]

    def __call__(self) -> np.ndarray:
        x = self.simulator.measured_vector
        q, v, theta, theta_dot = x[:6], x[6:12], x[12:18], x[18:]
        gravity = self.simulator.robot.gravity(q)
        tau = gravity + self.kp * (self.theta0 - theta) - self.kd * theta_dot
        sign = 1.0 if theta_dot[WRIST] - v[WRIST] >= 0.0 else -1.0
        tau[WRIST] = gravity[WRIST] + sign * self.amplitude
        return tau


# -- the torque-rate limit ------------------------------------------------------------------------
def test_the_rate_limit_clips_each_step_to_limit_times_period_and_leaves_smaller_ones_alone():
    """100 Nm per period on every axis: steps of 250 and 260 Nm take three periods (two clipped by
    exactly 100 Nm each, counted), steps of 30, 99 and 100 Nm and none go through at once."""
    rate = 1.0e5
    simulator = Simulator.from_files(overrides={"drive.torque_rate_limit_nm_per_s": rate})
    step = rate * period_s(simulator)
    start = simulator.applied_torque.copy()
    delta = np.array([30.0, -250.0, 100.0, 0.0, 260.0, -99.0])
    command = start + delta
    previous = start
    for k in range(4):
        simulator.advance(command)
        applied = simulator.applied_torque
        for axis in (1, 4):  # clipped in the first two periods, then the command itself
            if k < 2:
                assert applied[axis] == previous[axis] + math.copysign(step, delta[axis])
            else:
                assert applied[axis] == command[axis]
        for axis in (0, 2, 3, 5):
            assert applied[axis] == command[axis]
        previous = applied.copy()
    np.testing.assert_array_equal(simulator.rate_limited, [0, 2, 0, 0, 2, 0])
    np.testing.assert_array_equal(simulator.saturations, np.zeros(6))
    # without a rate limit the step is applied at once
    unlimited = Simulator.from_files(overrides=OFF)
    unlimited.advance(command)
    np.testing.assert_array_equal(unlimited.applied_torque, command)
    np.testing.assert_array_equal(unlimited.rate_limited, np.zeros(6))


def test_the_rate_limit_acts_after_the_actuation_delay_and_the_saturation():
    """One period of delay, the wrist roll commanded at 3 x its torque limit: period 0 applies the
    start torque (the FIFO), then the saturated command is approached by one step a period from
    there, each period counted as saturated (the command) and as rate-limited (until reached)."""
    rate = 2.5e5
    simulator = Simulator.from_files(
        overrides={"actuation_delay_periods": 1, "drive.torque_rate_limit_nm_per_s": rate}
    )
    step = rate * period_s(simulator)
    limit = simulator.robot.description.drives.torque_limit_nm[WRIST]
    start = simulator.applied_torque.copy()
    command = start.copy()
    command[WRIST] = 3.0 * limit
    expected, applied = [start[WRIST]], []
    for _ in range(8):
        simulator.advance(command)
        applied.append(simulator.applied_torque[WRIST])
    while len(expected) < 8:
        expected.append(min(expected[-1] + step, limit))
    assert applied == expected and applied[-1] == limit
    reached = expected.index(limit)  # the first period at the limit: not clipped by the rate
    assert simulator.saturations[WRIST] == 7  # every period the command came out of the FIFO
    assert simulator.rate_limited[WRIST] == reached - 1
    np.testing.assert_array_equal(np.delete(simulator.applied_torque, WRIST), np.delete(start, WRIST))


# -- the gearbox trip, the hold, the recovery --------------------------------------------------------
def test_a_resonating_wrist_diverges_without_the_gearbox_trip():
    simulator = Simulator.from_files(overrides={"drive.gearbox_torque_limit_nm": 0.0})
    command = ResonatingWrist(simulator)
    with pytest.raises(SimulationDiverged, match="elastic torque.*joint_6"):
        for _ in range(500):
            simulator.advance(command())
    assert simulator.step_count < 100


def test_the_gearbox_trip_holds_a_resonating_wrist_until_its_commands_are_within_limits():
    """Defaults. The bang-bang wrist passes the gearbox limit: the drive trips at the first period
    past it and holds; the elastic torque stays inside the divergence bound and decays. The drive
    stays in its hold while the bang-bang goes on (the commands are not within limits), and hands
    back exactly ``recovery_periods`` periods after the commands are close to what it applies."""
    simulator = Simulator.from_files()
    limits = simulator.config.drive
    trip, tolerance = limits.gearbox_torque_limit_nm[WRIST], limits.recovery_command_tolerance_nm[WRIST]
    recover = limits.gearbox_recovery_fraction * trip
    bound = simulator.divergence_bounds["elastic torque [Nm]"][1][WRIST]
    torque_limit = simulator.robot.description.drives.torque_limit_nm[WRIST]
    resonating = ResonatingWrist(simulator)
    h, modes, commands, applied, states, events = [], [], [], [], [], []
    bang_bang, following = 1500, 200  # periods of each command

    def period(command: np.ndarray) -> None:
        modes.append(simulator.drive_state[WRIST])  # what this period runs in
        simulator.advance(command)
        commands.append(command[WRIST])
        applied.append(simulator.applied_torque[WRIST])
        h.append(elastic_torque(simulator)[WRIST])
        states.append(simulator.plant.state_vector.copy())
        events.extend(simulator.drive_events)

    for _ in range(bang_bang):
        period(resonating())
    h_bang = np.array(h)
    first = int(np.argmax(np.abs(h_bang) > trip))
    assert first > 0 and np.all(np.abs(h_bang[:first]) <= trip)
    assert len(events) == 1 and events[0].mode is HELD and events[0].axis == WRIST
    assert events[0].time_s == pytest.approx((first + 1) * period_s(simulator), abs=1e-12)
    # the simulator's check computes h as a matrix product: a few roundings of K (|theta| + |q|)
    x = states[first]
    scale = simulator.robot.stiffness_nm_per_rad[WRIST] * (abs(x[12 + WRIST]) + abs(x[WRIST]))
    rounding = 4 * np.finfo(float).eps * scale
    assert events[0].elastic_torque_nm == pytest.approx(h_bang[first], rel=0, abs=rounding)
    assert all(mode is HELD for mode in modes[first + 1 :])
    assert np.max(np.abs(h_bang)) < bound  # the trip came before the divergence stop
    # the hold calmed the wrist, (a) held for longer than the recovery needs, yet the bang-bang
    # commands kept it held
    calm_h = np.abs(h_bang[first + 1 :]) < recover
    longest = max(len(run) for run in "".join("1" if c else "0" for c in calm_h).split("0"))
    assert longest > 2 * limits.recovery_periods
    assert np.max(np.abs(h_bang[-100:])) < 0.01 * trip
    # a controller that commands what the drive applies: within limits from its first period
    for _ in range(following):
        command = resonating()
        command[WRIST] = simulator.applied_torque[WRIST]
        period(command)
    commands_, applied_, h_ = (np.array(values[bang_bang:]) for values in (commands, applied, h))
    calm = (np.abs(h_) < recover) & (np.abs(commands_) <= torque_limit)
    calm &= np.abs(commands_ - applied_) <= tolerance
    n = limits.recovery_periods
    in_a_row = np.convolve(calm, np.ones(n), mode="valid")  # calm periods among each n in a row
    recovered_at = bang_bang + int(np.argmax(in_a_row == n)) + n - 1
    assert recovered_at == bang_bang + n - 1  # calm from the first
    assert len(events) == 2 and events[1].mode is DriveMode.FOLLOWING and events[1].axis == WRIST
    assert events[1].time_s == pytest.approx((recovered_at + 1) * period_s(simulator), abs=1e-12)
    held = sum(mode is HELD for mode in modes)
    assert events[1].held_periods == held == recovered_at - first
    assert all(mode is DriveMode.FOLLOWING for mode in modes[recovered_at + 1 :])
    assert np.array_equal(applied[recovered_at + 1 :], commands[recovered_at + 1 :])  # commands again
    np.testing.assert_array_equal(simulator.gearbox_trips, [0, 0, 0, 0, 0, 1])
    np.testing.assert_array_equal(simulator.gearbox_hold_periods, [0, 0, 0, 0, 0, held])
    assert "gearbox trip" in events[0].describe(simulator.robot.description.joint_names)
    assert "joint_6: recovered" in events[1].describe(simulator.robot.description.joint_names)


def test_the_protective_hold_acts_on_the_plants_own_state():
    """With the practical condition's encoders and velocity estimate, each period of a tripped
    wrist applies tau_hold = G(q) + J w^2 (theta_hold - theta) - 2 zeta w J theta' at the plant's
    own state (saturated, rate-limited), not at the drives' readings, which differ."""
    simulator = Simulator.from_files(
        overrides={
            "sensors.motor_encoder_counts_per_rev": 1048576,
            "sensors.link_encoder_counts_per_rev": 4194304,
            "sensors.noise_rms_counts": 0.5,
            "sensors.velocity": "drive_estimate",
            "sensors.velocity_cutoff_hz": 500.0,
        }
    )
    inertia = simulator.robot.reflected_inertia_kg_m2[WRIST]
    w, zeta = 2 * math.pi * simulator.config.hold.bandwidth_hz, simulator.config.hold.damping_ratio
    torque_limit = simulator.robot.description.drives.torque_limit_nm[WRIST]
    step = simulator.config.drive.torque_rate_limit_nm_per_s[WRIST] * period_s(simulator)
    resonating = ResonatingWrist(simulator)
    true_hold, measured_hold, applied, target = [], [], [], None

    def hold_at(x: np.ndarray, before: float) -> tuple[float, float]:
        """tau_hold at the state x, saturated and rate-limited from the torque applied before, and
        the magnitude of its terms."""
        gravity = simulator.robot.gravity(x[:6])[WRIST]  # the simulator's own call on the same q
        spring = inertia * w * w * (target - x[12 + WRIST])
        damping = 2 * zeta * w * inertia * x[18 + WRIST]
        saturated = np.clip(gravity + spring - damping, -torque_limit, torque_limit)
        tau = float(np.clip(saturated, before - step, before + step))
        return tau, abs(gravity) + abs(spring) + abs(damping)

    magnitudes = []
    for _ in range(400):
        holding = simulator.drive_state[WRIST] is HELD
        if holding:
            before = simulator.applied_torque[WRIST]
            tau, magnitude = hold_at(simulator.plant.state_vector, before)
            true_hold.append(tau)
            magnitudes.append(magnitude)
            measured_hold.append(hold_at(simulator.measured_vector, before)[0])
        simulator.advance(resonating())
        if holding:
            applied.append(simulator.applied_torque[WRIST])
        elif simulator.drive_state[WRIST] is HELD:  # tripped: it holds its motor where it is now
            target = simulator.plant.state_vector[12 + WRIST]
    assert simulator.gearbox_trips[WRIST] == 1 and len(applied) > 300
    # the gains multiply in another order there: a few roundings of each term, then two sums
    bound = 8 * np.finfo(float).eps * np.array(magnitudes)
    assert np.all(np.abs(np.array(applied) - true_hold) <= bound)
    assert np.max(np.abs(np.array(applied) - measured_hold)) > 1.0


def test_a_trip_in_the_realtime_hold_keeps_its_target_and_recovers_only_on_commands():
    """Stopping an arm from about 2 rad/s, the realtime hold loads the wrist gearboxes (J4, J5) to
    1.65 and 1.8 x their torque limit, past gearbox limits of 1.5 x: they trip, and hold where
    the realtime hold holds (the motors end there). Periods without commands are never calm: the
    hand-back comes ``recovery_periods`` after the commands resume."""
    gearbox = [22800.0, 38000.0, 19000.0, 3000.0, 3000.0, 1900.0]
    simulator = Simulator.from_files(
        overrides={"mode": "realtime", "command_timeout_s": 0.05, "drive.gearbox_torque_limit_nm": gearbox}
    )
    now = push_in_realtime(simulator)
    assert not simulator.gearbox_trips.any()
    now += 0.05
    for _ in range(3000):  # no commands: the realtime hold
        simulator.advance_realtime(now)
        now += 1e-3
    held = simulator.hold_theta
    np.testing.assert_array_equal(simulator.gearbox_trips, [0, 0, 0, 1, 1, 0])
    assert [mode is HELD for mode in simulator.drive_state] == [False] * 3 + [True] * 2 + [False]
    np.testing.assert_allclose(simulator.state.theta, held, rtol=0, atol=1e-8)
    limits = simulator.config.drive
    recover = limits.gearbox_recovery_fraction * limits.gearbox_torque_limit_nm
    assert np.all(np.abs(elastic_torque(simulator)[3:5]) < recover[3:5])  # at rest: only (b) is missing
    periods = simulator.config.drive.recovery_periods
    recovered_after = None
    for k in range(2 * periods):
        simulator.submit(simulator.applied_torque, now)
        simulator.advance_realtime(now)
        now += 1e-3
        if simulator.drive_events:
            assert {event.axis for event in simulator.drive_events} == {3, 4}
            assert all(event.mode is DriveMode.FOLLOWING for event in simulator.drive_events)
            recovered_after = k + 1
    assert recovered_after == periods
    assert all(mode is DriveMode.FOLLOWING for mode in simulator.drive_state)


def test_an_unstable_loop_stops_safely_instead_of_diverging():
    """pd_gravity with a motor stiffness 125x the tuned one, in the ROS-free loop: without the drives'
    protection the simulator's divergence stop ends it; with it every axis trips, the supervisor
    stops tracking, the drives hand back to its hold and the run ends with the arm at rest."""
    planned, options = planned_run("nominal")
    options = dataclasses.replace(options, duration_s=4.0, internals=())
    controller = {"law": "pd_gravity", "pd_gravity.stiffness_nm_per_rad": 1.0e9}

    def run(sim_overrides):
        loop = ClosedLoop.from_files(
            "nominal",
            initial_q_rad=planned.start_position_rad,
            controller_overrides=controller,
            sim_overrides=sim_overrides,
        )
        return loop, loop.run(planned.reference, options)

    _, unprotected = run(OFF)
    assert unprotected.summary.diverged and "elastic torque" in unprotected.summary.divergence
    loop, protected = run({})
    sim = loop.simulator
    assert not protected.summary.diverged and protected.summary.tracking_lost_at_s is not None
    assert sim.gearbox_trips.sum() >= 1
    bound = sim.divergence_bounds["elastic torque [Nm]"][1]
    h = sim.robot.stiffness_nm_per_rad * (protected.theta - protected.q)
    assert np.all(np.abs(h) < bound)
    assert all(mode is DriveMode.FOLLOWING for mode in sim.drive_state)  # handed back to the supervisor
    assert np.max(np.abs(protected.v[-1])) < 1e-3


def test_the_recovery_rule_period_by_period():
    """The Drive core alone, on given elastic torques and commands: a trip past H; no hand-back
    while |h| is between f H and H (the hysteresis), nor for a period without a command, a
    saturated one or one off the hold torque by more than the tolerance, each of which starts the
    count again; the hand-back after ``recovery_periods`` calm periods in a row."""
    n = 4
    limits = DriveLimits(
        torque_rate_limit_nm_per_s=np.zeros(2),
        gearbox_torque_limit_nm=np.array([100.0, 0.0]),
        recovery_command_tolerance_nm=np.array([5.0, 0.0]),
        gearbox_recovery_fraction=0.5,
        recovery_periods=n,
    )
    drive = Drive(limits, np.array([80.0, 80.0]), 1e-3)
    theta, hold_torque = np.array([0.3, 0.4]), np.array([77.0, 0.0])
    close, far = np.array([79.5, 0.0]), np.array([71.5, 0.0])
    saturated = np.array([81.0, 0.0])  # within the tolerance of the hold torque, beyond the limit

    def period(h0, command, t=0.0):
        return drive.after_period(t, np.array([h0, 1.0e9]), theta, command, hold_torque)

    assert period(100.0, close) == ()  # at the limit: not past it (and the other axis has none)
    (event,) = period(-100.5, close, 0.25)
    assert (event.axis, event.mode, event.elastic_torque_nm, event.limit_nm) == (0, HELD, -100.5, 100.0)
    np.testing.assert_array_equal(drive.hold_theta[:1], theta[:1])
    for h0 in (99.0, -60.0, 50.0):  # above f H: never calm
        assert all(period(h0, close) == () for _ in range(2 * n))
    for interruption in (None, far, saturated):
        assert all(period(49.0, close) == () for _ in range(n - 1))
        assert period(49.0, interruption) == ()  # starts the count again
    assert all(period(-49.0, close) == () for _ in range(n - 1))
    (event,) = period(20.0, close, 1.5)
    following = (0, DriveMode.FOLLOWING, 20.0, 50.0)
    assert (event.axis, event.mode, event.elastic_torque_nm, event.limit_nm) == following
    held = 6 * n + 3 * n + n  # the periods after the trip's
    assert event.held_periods == held and event.time_s == 1.5
    assert drive.modes == (DriveMode.FOLLOWING,) * 2 and not drive.any_holding
    np.testing.assert_array_equal(drive.gearbox_trips, [1, 0])
    np.testing.assert_array_equal(drive.gearbox_hold_periods, [held, 0])
    (again,) = period(101.0, close)  # and it trips again
    assert again.mode is HELD


@pytest.mark.ros
def test_the_node_counts_on_diagnostics_and_logs_each_trip_and_recovery_once(ros_context, tmp_path, capfd):
    overrides = tmp_path / "overrides.yaml"
    overrides.write_text(yaml.safe_dump({NODE_NAME: {"ros__parameters": {"diagnostics_period_s": 10.0}}}))
    args = ["--ros-args"]
    for path in (config_dir() / "robot.yaml", config_dir() / "simulator.yaml", overrides):
        args += ["--params-file", str(path)]
    node = SimulatorNode(context=ros_context, cli_args=args)
    try:
        counters = node.counters()
        assert counters["gearbox_trips"] == 0 and counters["axes_in_gearbox_hold"] == 0
        resonating = ResonatingWrist(node.sim)
        for _ in range(300):  # through the node's own step: it logs what the drives did
            node._advance(resonating())
        counters = node.counters()
        assert counters["gearbox_trips"] == counters["gearbox_trips_joint_6"] == 1
        assert counters["axes_in_gearbox_hold"] == 1
        assert counters["gearbox_hold_periods_joint_6"] == node.sim.gearbox_hold_periods[WRIST] > 0
        assert counters["rate_limited_periods_joint_6"] == node.sim.rate_limited[WRIST]
        for _ in range(100):
            command = resonating()
            command[WRIST] = node.sim.applied_torque[WRIST]
            node._advance(command)
        assert node.counters()["axes_in_gearbox_hold"] == 0
    finally:
        node.destroy_node()
    err = capfd.readouterr().err
    trip = r"drive of joint_6: gearbox trip at t = [0-9.]+ s, elastic torque -?[0-9.]+ Nm beyond 1900 Nm"
    assert len(re.findall(trip, err)) == 1
    assert len(re.findall(r"drive of joint_6: recovered at t = ", err)) == 1


# -- parameters and defaults -----------------------------------------------------------------------
@pytest.mark.parametrize(
    "overrides, match",
    [
        (
            {"drive.gearbox_torque_limit_nm": [18000.0, 30000.0, 15000.0, 3000.0, 6000.0, 1500.0]},
            r"'drive.gearbox_torque_limit_nm' must be below the divergence bound.*\['joint_5'\]",
        ),
        (
            {"drive.gearbox_torque_limit_nm": 1.0e6},
            r"'drive.gearbox_torque_limit_nm' must be below the divergence bound.*'joint_1'",
        ),
        ({"drive.gearbox_torque_limit_nm": [1.0, 2.0]}, "'drive.gearbox_torque_limit_nm' must have 6"),
        ({"drive.torque_rate_limit_nm_per_s": -1.0}, "'drive.torque_rate_limit_nm_per_s' must be >= 0"),
        ({"drive.gearbox_recovery_fraction": 1.0}, "'drive.gearbox_recovery_fraction' must be < 1"),
        ({"drive.gearbox_recovery_fraction": 0.0}, "'drive.gearbox_recovery_fraction' must be > 0"),
        ({"drive.recovery_periods": 0}, "'drive.recovery_periods' must be >= 1"),
        ({"drive.recovery_periods": 2.5}, "'drive.recovery_periods' must be an integer"),
        (
            {"drive.recovery_command_tolerance_nm": [600.0, 1000.0, 500.0, 100.0, 0.0, 50.0]},
            r"'drive.recovery_command_tolerance_nm' must be > 0 .*axes \[5\]",
        ),
        ({"drive.torque_rate_limit": 1.0e5}, "unknown parameter.*drive.torque_rate_limit"),
    ],
)
def test_bad_drive_parameters_are_rejected_naming_the_key(overrides, match):
    with pytest.raises(ParameterError, match=match):
        Simulator.from_files(overrides=overrides)


def test_limits_off_need_no_tolerance_and_leave_the_drive_inert():
    simulator = Simulator.from_files(overrides={**OFF, "drive.recovery_command_tolerance_nm": 0.0})
    assert not simulator.drive.rate_limits and not simulator.drive.gearbox_trips_on
    assert all(mode is DriveMode.FOLLOWING for mode in simulator.drive_state)


def test_the_default_limits_never_bind_on_the_default_path():
    """The scenario with the largest torque steps of the ideal runs (the empty gripper: the
    controller's model holds the rated payload, so its first command steps J2 by 2.6 kNm), every
    law, its first second (the supervisor's switches from hold to tracking and, for ct_rigid, to
    its tracking-lost hold): the same applied torques to the bit with the drives' protection as
    without, nothing counted."""
    planned, options = planned_run("payload_0kg")
    options = dataclasses.replace(options, duration_s=1.0, internals=())
    for law in ("ct_hinf", "ct_rigid", "pd_gravity", "singular_perturbation"):
        runs = {}
        for name, overrides in (("default", {}), ("off", OFF)):
            loop = ClosedLoop.from_files(
                "payload_0kg", law=law, initial_q_rad=planned.start_position_rad, sim_overrides=overrides
            )
            runs[name] = loop.run(planned.reference, options)
            sim = loop.simulator
            assert not (sim.rate_limited.any() or sim.gearbox_trips.any() or sim.gearbox_hold_periods.any())
        np.testing.assert_array_equal(runs["default"].tau_applied, runs["off"].tau_applied)
        assert runs["default"].summary.periods == runs["off"].summary.periods == 1000
