"""Actuation delay (``actuation_delay_periods``, the Simulator's FIFO): a command reaches the plant
exactly d periods after it is given, the drives apply G(q0) until then, saturation counts on
what is applied, and in realtime mode a hold restarts the FIFO from what the drives applied."""

from __future__ import annotations

import numpy as np
import pytest

from fjrc_msgs_bridge.parameters import ParameterError
from fjrc_sim.simulator import Simulator

PERIOD_S = 1e-3
STEP = np.array([300.0, -400.0, 200.0, 30.0, -30.0, 10.0])  # Nm, well inside the torque limits


def delayed(periods: int, **overrides) -> Simulator:
    return Simulator.from_files(overrides={"actuation_delay_periods": periods, **overrides})


def commands(simulator: Simulator, count: int, seed: int = 0) -> np.ndarray:
    """Distinct commands around the holding torque, small enough to stay far from divergence."""
    rng = np.random.default_rng(seed)
    return simulator.robot.gravity(simulator.config.initial_q_rad) + rng.uniform(-50.0, 50.0, (count, 6))


@pytest.mark.parametrize(
    "value, match", [(-1, "must be >= 0"), (1.5, "must be an integer"), ("1", "must be an integer")]
)
def test_a_bad_delay_is_refused_naming_the_key(value, match):
    with pytest.raises(ParameterError, match=f"'actuation_delay_periods' {match}"):
        delayed(value)


def test_the_delay_defaults_to_none():
    simulator = Simulator.from_files()
    assert simulator.config.actuation_delay_periods == 0 and simulator.pending_commands == ()


@pytest.mark.parametrize("d", [0, 1, 3])
def test_each_command_is_applied_d_periods_after_it_is_given(d):
    """Period k applies command k - d; the first d periods the torque the drives held the arm
    with at start, G(q0); the FIFO holds the d given and not yet applied."""
    simulator = delayed(d)
    start = simulator.applied_torque.copy()
    np.testing.assert_array_equal(start, simulator.robot.gravity(simulator.config.initial_q_rad))
    given = commands(simulator, 12)
    for k, command in enumerate(given):
        simulator.advance(command)
        expected = start if k < d else given[k - d]
        np.testing.assert_array_equal(simulator.applied_torque, expected)
        waiting = [start] * max(0, d - k - 1) + list(given[max(0, k + 1 - d) : k + 1])
        assert len(simulator.pending_commands) == d
        for pending, command_waiting in zip(simulator.pending_commands, waiting):
            np.testing.assert_array_equal(pending, command_waiting)


@pytest.mark.parametrize("d", [0, 1, 3])
def test_a_step_in_the_command_moves_the_plant_exactly_d_periods_later(d):
    """G(q0) for 5 periods, then G(q0) + STEP: up to state 5 + d the plant is where the undelayed
    plant is without the step (to the bit), from state 6 + d on it is where the undelayed plant is
    with the step given d periods later (to the bit: the same torques in the same order)."""
    simulator, reference, still = delayed(d), delayed(0), delayed(0)
    hold = simulator.robot.gravity(simulator.config.initial_q_rad)
    states, reference_states, still_states = [], [], []
    for k in range(15):
        simulator.advance(hold + STEP if k >= 5 else hold)
        reference.advance(hold + STEP if k >= 5 + d else hold)
        still.advance(hold)
        states.append(simulator.plant.state_vector.copy())
        reference_states.append(reference.plant.state_vector.copy())
        still_states.append(still.plant.state_vector.copy())
    np.testing.assert_array_equal(np.array(states), np.array(reference_states))
    # states[j] is the state after period j (state j + 1): period 5 + d is the first with the step
    for j in range(5 + d):
        np.testing.assert_array_equal(states[j], still_states[j])
    assert np.all(states[5 + d][18:] != still_states[5 + d][18:])  # the motors' speed


def test_saturation_is_counted_when_the_torque_is_applied():
    simulator = delayed(3)
    hold = simulator.robot.gravity(simulator.config.initial_q_rad)
    too_much = hold.copy()
    too_much[1] = 2 * simulator.robot.description.drives.torque_limit_nm[1]
    sequence = [hold, hold, too_much] + [hold] * 5
    counts = []
    for command in sequence:
        simulator.advance(command)
        counts.append(int(simulator.saturations[1]))
    assert counts == [0, 0, 0, 0, 0, 1, 1, 1]  # given in period 2, applied in period 5
    assert simulator.saturations.sum() == 1


def submit_each(simulator, commands, t: float) -> tuple[list[np.ndarray], float]:
    """Realtime: each command submitted at wall time t and a period run, t one period later each;
    the torques the drives applied, and the time after the last."""
    applied = []
    for command in commands:
        simulator.submit(command, t)
        simulator.advance_realtime(t)
        applied.append(simulator.applied_torque.copy())
        t += PERIOD_S
    return applied, t


def test_realtime_commands_pass_through_the_fifo_and_a_hold_restarts_it():
    """Realtime, d = 2: before any command the drives hold (no FIFO); the first command given
    drives the plant two periods later, the periods between apply the last hold torque; a
    command timeout holds again, and the stream that resumes again starts two periods behind."""
    simulator = delayed(2, mode="realtime")
    timeout = simulator.config.command_timeout_s
    limit = simulator.robot.description.drives.torque_limit_nm
    t = 0.0
    for _ in range(3):  # no command yet: hold
        simulator.advance_realtime(t)
        t += PERIOD_S
    assert simulator.hold_periods == 3
    last_hold = simulator.applied_torque.copy()
    given = commands(simulator, 4, seed=1)
    applied, t = submit_each(simulator, given, t)
    assert simulator.hold_periods == 3
    np.testing.assert_array_equal(np.array(applied), np.array([last_hold, last_hold, given[0], given[1]]))
    # the stream stops: after the timeout the drives hold, their own torque at once (not the
    # commands still in the FIFO)
    stopped_s = t - PERIOD_S
    while simulator.hold_periods == 3:
        assert t - stopped_s <= timeout + 2 * PERIOD_S
        hold_torque = np.clip(simulator.hold_torque(), -limit, limit)
        simulator.advance_realtime(t)
        t += PERIOD_S
    assert simulator.command_timeouts == 1 and simulator.hold_theta is not None
    np.testing.assert_array_equal(simulator.applied_torque, hold_torque)
    last_hold = simulator.applied_torque.copy()
    resumed = commands(simulator, 3, seed=2)
    applied, t = submit_each(simulator, resumed, t)
    np.testing.assert_array_equal(np.array(applied), np.array([last_hold, last_hold, resumed[0]]))
    np.testing.assert_array_equal(np.array(simulator.pending_commands), resumed[1:])


def test_a_new_simulator_starts_with_a_fresh_fifo():
    """A restart is a new Simulator: its FIFO is G(q0) again, whatever the old one held."""
    first = delayed(2)
    for command in commands(first, 5):
        first.advance(command)
    second = delayed(2)
    hold = second.robot.gravity(second.config.initial_q_rad)
    assert all(np.array_equal(p, hold) for p in second.pending_commands)
    assert not all(np.array_equal(p, hold) for p in first.pending_commands)
