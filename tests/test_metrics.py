"""Run metrics and the results table on runs made up here: tracking lost, and stopped for it; the
torque rate (the chattering figure), by hand, in the metrics and in the closed loop's summary."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from fjrc_controller.control.supervisor import Mode
from fjrc_controller.experiment.ablation import planned_run
from fjrc_controller.experiment.closed_loop import ClosedLoop
from fjrc_controller.experiment.metrics import compute_metrics, max_tracking_error_rad, tracking_errors
from fjrc_controller.experiment.results import results_table
from fjrc_controller.experiment.series import RunSeries
from fjrc_controller.experiment.torque_rate import torque_rate_rms_percent
from fjrc_controller.trajectory.reference import SplineReference
from fjrc_msgs_bridge.parameters import ParameterReader, config_dir, load_parameter_files

Q0 = np.array([0.0, 0.3, -0.3, 0.0, -1.2, 0.0])
PERIOD_S = 0.01
TRIP_S = 0.8  # the made-up arm leaves the reference by the bound here


def made_up_run(controller_mode: str, drift_rad_per_s: float) -> RunSeries:
    """2 s of a reference moving joint 2 by 0.4 rad; the arm follows it exactly until 0.5 s, then
    drifts off on joint 3 at ``drift_rad_per_s``; with ``hold_tracking_lost`` at the end it stands
    still from the first state beyond the bound on, as the supervisor's stop would hold it."""
    knots = Q0 + np.outer(np.linspace(0.0, 0.4, 11), np.eye(6)[1])
    reference = SplineReference(np.linspace(0.0, 2.0, 11), knots)
    t = np.arange(0.0, 2.0 + 0.5 * PERIOD_S, PERIOD_S)  # to 2 s included, whatever the steps' rounding
    q = np.array([reference.sample(time).q for time in t])
    q[:, 2] += drift_rad_per_s * np.clip(t - 0.5, 0.0, None)
    if controller_mode == Mode.HOLD_TRACKING_LOST.value:
        followed = np.array([reference.sample(time).q for time in t])
        beyond = np.abs(q - followed).max(axis=1) > max_tracking_error_rad()
        q[np.argmax(beyond) :] = q[np.argmax(beyond)]
    zeros = np.zeros_like(q)
    return RunSeries(
        bag=Path("made-up"),
        t_s=t,
        q=q,
        v=zeros,
        theta=q,
        theta_dot=zeros,
        elastic_torque=zeros,
        command_nm=np.zeros((t.size, 6)),
        reference_start_s=0.0,
        reference=reference,
        internals_t_s=np.empty(0),
        status_messages={"fjrc_controller": controller_mode, "fjrc_sim": ""},
    )


def test_the_metrics_bound_is_the_supervisors_configured_stop():
    params = load_parameter_files([config_dir() / "controller.yaml"], "fjrc_controller")
    configured = ParameterReader(params).number("watchdog.max_tracking_error_rad")
    assert max_tracking_error_rad() == configured == 0.05


# reaches the bound 5 ms before TRIP_S: the first state beyond it is the one at TRIP_S
LOSING_DRIFT_RAD_PER_S = 0.05 / (TRIP_S - 0.5 - 0.005)


@pytest.mark.parametrize(
    "mode, drift, lost, stopped, note",
    [
        (Mode.TRACKING.value, 0.9 * 0.05 / 1.5, False, False, ""),  # 0.9x the bound at the end
        (
            Mode.TRACKING.value, LOSING_DRIFT_RAD_PER_S, True, False,
            "TRACKING LOST (max joint error 0.25 rad)",
        ),
        (
            Mode.HOLD_TRACKING_LOST.value, LOSING_DRIFT_RAD_PER_S, True, True,
            "STOPPED: tracking lost at t = 0.800 s",
        ),
    ],
    ids=["within", "lost", "stopped"],
)
def test_a_run_is_marked_lost_or_stopped_from_the_errors_and_the_controllers_last_mode(
    nominal_robot, mode, drift, lost, stopped, note
):
    metrics = compute_metrics(made_up_run(mode, drift), nominal_robot, scenario="made_up", law="ct_rigid")
    assert metrics["tracking_lost"] is lost and metrics["stopped_tracking_lost"] is stopped
    assert metrics["controller_mode_at_end"] == mode
    assert metrics["tracking_lost_at_s"] == (pytest.approx(TRIP_S) if lost else None)
    table = results_table({("ideal", "made_up", "ct_rigid"): metrics}, ["made_up"], ["ct_rigid"])
    row = table.splitlines()[-1]
    table_note = row.split("|")[-2].strip()
    assert table_note.startswith(note) and bool(table_note) == bool(note), row


def test_a_stopped_run_is_tabled_with_its_errors_up_to_the_stop(nominal_robot):
    """After the stop the reference moves on without the arm: those errors measure the stop, not
    the law. The table gives RMS and max over the states up to the first one beyond the bound."""
    run = made_up_run(Mode.HOLD_TRACKING_LOST.value, LOSING_DRIFT_RAD_PER_S)
    metrics = compute_metrics(run, nominal_robot, scenario="made_up", law="ct_rigid")
    until = run.t_s <= TRIP_S + 0.5 * PERIOD_S  # the states up to the one at TRIP_S, whatever its rounding
    errors = tracking_errors(run, nominal_robot)["tool"]
    norm = np.linalg.norm(errors, axis=1)
    assert metrics["cartesian_error_max_until_stop_m"] == pytest.approx(norm[until].max())
    assert metrics["cartesian_error_rms_until_stop_m"] == pytest.approx(np.sqrt(np.mean(norm[until] ** 2)))
    assert metrics["cartesian_error_max_until_stop_m"] < 0.5 * metrics["cartesian_error_max_m"]
    table = results_table({("ideal", "made_up", "ct_rigid"): metrics}, ["made_up"], ["ct_rigid"])
    row = table.splitlines()[-1]
    cells = [cell.strip() for cell in row.split("|")]
    assert cells[1:4] == ["ideal", "made_up", "ct_rigid"]
    assert float(cells[4]) == pytest.approx(metrics["cartesian_error_rms_until_stop_m"] * 1e3, abs=1e-4)
    assert float(cells[5]) == pytest.approx(metrics["cartesian_error_max_until_stop_m"] * 1e3, abs=1e-4)
    assert cells[-2].endswith("errors up to the stop")


def test_the_torque_rate_is_the_rms_change_per_period_over_each_axis_peak():
    tau = np.array(
        [
            # axis 1: changes 1 then 2 of peak 3; 2: all 0; 3: constant; 4: +-8 of peak 4; 5, 6: one step
            [0.0, 0.0, 5.0, -4.0, 10.0, -1.0],
            [1.0, 0.0, 5.0, 4.0, 10.0, -1.0],
            [3.0, 0.0, 5.0, -4.0, 20.0, -2.0],
        ]
    )
    expected = [
        100.0 * np.sqrt(2.5) / 3.0, 0.0, 0.0, 200.0, 100.0 * np.sqrt(50.0) / 20.0, 100.0 * np.sqrt(0.5) / 2.0
    ]
    # the differences, squares and means of these small numbers are exact: what is left is the
    # rounding of a square root, a product and a quotient, each half an ulp
    np.testing.assert_allclose(torque_rate_rms_percent(tau), expected, rtol=2 * np.finfo(float).eps, atol=0.0)
    assert np.isnan(torque_rate_rms_percent(tau[:1])).all()  # no change to measure


def test_the_metrics_carry_the_torque_rate_of_the_commands_and_its_largest_axis(nominal_robot):
    run = made_up_run(Mode.TRACKING.value, 0.0)
    run.command_nm = np.outer(np.cos(np.arange(run.t_s.size)), np.arange(1.0, 7.0)) * [1, 1, 1, 1, 1, 4]
    metrics = compute_metrics(run, nominal_robot, scenario="made_up", law="ct_rigid", condition="dry")
    assert metrics["condition"] == "dry" and metrics["state_source"] == "/joint_states"
    rates = torque_rate_rms_percent(run.command_nm)
    assert metrics["torque_rate_rms_percent"] == rates.tolist()
    assert metrics["torque_rate_rms_percent_max"] == rates.max() > 0.0


def test_the_closed_loops_summary_gives_the_torque_rate_of_its_commands():
    planned, options = planned_run("nominal")
    loop = ClosedLoop.from_files("nominal", law="pd_gravity", initial_q_rad=planned.start_position_rad)
    run = loop.run(planned.reference, dataclasses.replace(options, duration_s=0.3))
    rates = run.summary.torque_rate_rms_percent
    np.testing.assert_array_equal(rates, torque_rate_rms_percent(run.tau_commanded))
    assert run.summary.torque_rate_rms_percent_max == rates.max() > 0.0
