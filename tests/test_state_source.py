"""A run is measured on the simulator's true state when its bag has it (/sim/true_joint_states,
/sim/true_motor_states), on what the drives reported (/joint_states) otherwise, and says which."""

from __future__ import annotations

import numpy as np
import pytest
from support.run_bags import write_run_bag

from fjrc_controller.experiment.metrics import compute_metrics
from fjrc_controller.experiment.series import load_run
from fjrc_controller.experiment.torque_rate import torque_rate_rms_percent


@pytest.mark.parametrize("true_state", [True, False], ids=["true_state", "drives_only"])
def test_the_series_and_the_metrics_measure_the_true_state_when_the_bag_has_it(
    tmp_path, nominal_robot, true_state
):
    written = write_run_bag(tmp_path / "bag", true_state=true_state)
    run = load_run(tmp_path / "bag", nominal_robot.description)
    expected = written["true_q"] if true_state else written["measured_q"]
    source = "/sim/true_joint_states" if true_state else "/joint_states"
    assert run.state_source == source
    np.testing.assert_array_equal(run.t_s, written["t_s"])
    np.testing.assert_array_equal(run.q, expected)
    np.testing.assert_array_equal(run.theta, expected)  # the motor twin of the same topic
    # what the controller was given stays at hand either way
    t_s, q, _ = run.controller_view()
    np.testing.assert_array_equal(t_s, written["t_s"])
    np.testing.assert_array_equal(q, written["measured_q"])

    metrics = compute_metrics(run, nominal_robot, scenario="made_up", law="pd_gravity", condition="c")
    assert metrics["state_source"] == source
    joint_error = run.reference_at(run.t_s) - expected
    assert metrics["joint_error_max_rad"] == np.abs(joint_error).max(axis=0).tolist()
    np.testing.assert_array_equal(run.command_nm, written["commands"])
    assert metrics["torque_rate_rms_percent"] == torque_rate_rms_percent(written["commands"]).tolist()


def test_the_true_and_the_reported_state_give_different_errors(tmp_path, nominal_robot):
    """The bags differ only in the true topics: a reader that ignored them would give one figure."""
    write_run_bag(tmp_path / "true", true_state=True, measured_offset_rad=1.0e-3)
    write_run_bag(tmp_path / "drives", true_state=False, measured_offset_rad=1.0e-3)
    true_run, drives_run = (
        load_run(tmp_path / name, nominal_robot.description) for name in ("true", "drives")
    )
    true_metrics, drives_metrics = (
        compute_metrics(run, nominal_robot, scenario="made_up", law="pd_gravity")
        for run in (true_run, drives_run)
    )
    # joint 1 follows its (constant) reference exactly in the true state; the drives report it 1 mrad off
    assert true_metrics["joint_error_max_rad"][0] == 0.0
    assert drives_metrics["joint_error_max_rad"][0] == pytest.approx(1.0e-3, rel=1e-9)
    assert true_metrics["cartesian_error_rms_m"] != drives_metrics["cartesian_error_rms_m"]
