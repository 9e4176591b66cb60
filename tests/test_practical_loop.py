"""The practical condition (config/conditions/practical.yaml) in the ROS-free closed loop: the
supervisor gets the drives' readings (whole encoder counts, estimated velocities), the plant has
friction and applies each command one period late, and every error is of the true state."""

from __future__ import annotations

import numpy as np
import pytest

from fjrc_controller.experiment.closed_loop import ClosedLoop, LoopOptions
from fjrc_controller.experiment.scenario import Condition
from fjrc_controller.trajectory.planner import plan_from_files

N = 6


@pytest.fixture(scope="module")
def practical_run():
    probe = ClosedLoop.from_files("nominal", condition="practical")
    planned = plan_from_files(probe.nominal)
    loop = ClosedLoop.from_files(
        "nominal", law="ct_hinf", initial_q_rad=planned.start_position_rad, condition="practical"
    )
    run = loop.run(planned.reference, LoopOptions(0.4, arrives_s=0.01, start_s=0.05))
    return loop, run


def test_the_practical_condition_turns_every_non_ideality_on():
    params = Condition.load("practical").parameters("fjrc_sim")
    simulator = ClosedLoop.from_files("nominal", condition="practical").simulator
    assert simulator.config.actuation_delay_periods == params["actuation_delay_periods"] == 1
    assert not simulator.config.friction.is_zero
    assert simulator.config.sensors.velocity == "drive_estimate"
    assert not simulator.sensors.is_exact
    # friction's stiff pole, not the elastic modes, sets the sub-steps
    assert simulator.integrator.friction_decides


def test_the_supervisor_reads_whole_counts_and_the_record_is_the_true_state(practical_run):
    loop, run = practical_run
    sensors = loop.simulator.sensors
    link, motor = sensors.link_resolution_rad, sensors.motor_resolution_rad
    q_m, theta_m = run.measured[:, :N], run.measured[:, 2 * N : 3 * N]
    # counts * resolution, read back: a whole number within the rounding of that product and quotient
    for positions, resolution in ((q_m, link), (theta_m, motor)):
        counts = positions / resolution
        assert np.all(np.abs(counts - np.round(counts)) <= 4 * np.finfo(float).eps * np.abs(counts))
    # the readings are not the true state, but within the quantization and the noise of it
    noise = loop.simulator.config.sensors.noise_rms_counts
    assert np.any(q_m != run.q) and np.any(theta_m != run.theta)
    assert np.all(np.abs(q_m - run.q) <= link * (0.5 + 8 * noise))
    assert np.all(np.abs(theta_m - run.theta) <= motor * (0.5 + 8 * noise))
    # the tool error is of the true link positions, computed as the loop's docstring says
    tool = loop.nominal.tool_position
    k = len(run.t) // 2
    assert run.tool_error_m[k] == float(np.linalg.norm(tool(run.q_ref[k]) - tool(run.q[k])))


def test_each_command_drives_the_period_after_the_one_it_answers(practical_run):
    _, run = practical_run
    limit = np.array([12000.0, 20000.0, 10000.0, 2000.0, 2000.0, 1000.0])
    later = run.tau_commanded[:-1]
    assert np.all(np.abs(later) < limit)  # nothing saturates: the drives apply exactly what came
    np.testing.assert_array_equal(run.tau_applied[1:], later)
    assert not run.summary.diverged and run.summary.tracking_lost_at_s is None
