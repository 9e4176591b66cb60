"""Conditions (config/conditions/): found by name or path, refused by name with the available ones
listed, and layered after each node's own files and before the scenario's and the run's, in
fjrc-run and in the ROS-free closed loop alike."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from fjrc_controller.experiment import run as fjrc_run
from fjrc_controller.experiment.closed_loop import controller_parameters, sim_parameters
from fjrc_controller.experiment.scenario import Condition, available_conditions, run_subdir
from fjrc_msgs_bridge.parameters import ParameterError, load_parameter_files

# keys of the nodes' own files: the condition sets each; the scenario (nominal) sets some of them again
CONDITION = {
    "fjrc_sim": {
        "ros__parameters": {
            "plant": {"damping_scale": 0.5, "payload_com_offset_m": [0.0, 0.0, 0.05]},
            "hold": {"bandwidth_hz": 8.0},
            "initial_q_rad": [0.1] * 6,
        }
    },
    "fjrc_controller": {
        "ros__parameters": {"law": "pd_gravity", "watchdog": {"max_tracking_error_rad": 0.06}}
    },
}


@pytest.fixture()
def condition_file(tmp_path) -> Path:
    path = tmp_path / "made_up.yaml"
    path.write_text(yaml.safe_dump(CONDITION))
    return path


def test_the_conditions_are_found_by_name_and_an_unknown_one_is_refused_naming_the_others():
    assert {"ideal", "practical"} <= set(available_conditions())
    assert Condition.load("practical").path.name == "practical.yaml"
    with pytest.raises(ParameterError, match=r"no condition 'wet_floor'.*available: .*ideal.*practical"):
        Condition.load("wet_floor")


def test_a_condition_with_a_block_for_another_node_is_refused(tmp_path):
    path = tmp_path / "trajectory.yaml"
    path.write_text(yaml.safe_dump({"fjrc_trajectory": {"ros__parameters": {"start_delay_s": 1.0}}}))
    with pytest.raises(ParameterError, match=r"unknown node block\(s\) \['fjrc_trajectory'\]"):
        Condition.load(path)


def test_the_ideal_condition_changes_nothing():
    assert Condition.load("ideal").parameters("fjrc_sim") == {}
    assert Condition.load("ideal").parameters("fjrc_controller") == {}
    assert sim_parameters("nominal", condition="ideal") == sim_parameters("nominal")
    assert controller_parameters("nominal", condition="ideal") == controller_parameters("nominal")


def test_in_the_closed_loop_a_condition_wins_over_the_node_files_and_loses_to_scenario_and_overrides(
    condition_file,
):
    sim = sim_parameters("nominal", {"hold.bandwidth_hz": 9.0}, condition=condition_file)
    assert sim["plant.damping_scale"] == 1.0  # the scenario's
    assert sim["plant.payload_com_offset_m"] == [0.0, 0.0, 0.05]  # the condition's
    assert sim["hold.bandwidth_hz"] == 9.0  # the override's
    assert sim_parameters("nominal", condition=condition_file)["hold.bandwidth_hz"] == 8.0
    controller = controller_parameters(
        "nominal", {"watchdog.stale_after_periods": 7}, condition=condition_file
    )
    assert controller["law"] == "ct_hinf"  # the scenario's
    assert controller["watchdog.max_tracking_error_rad"] == 0.06  # the condition's
    assert controller["watchdog.stale_after_periods"] == 7


def test_fjrc_run_layers_the_condition_between_the_node_files_and_the_scenario(tmp_path, condition_file):
    plan = fjrc_run.plan_run("nominal", "ct_rigid", tmp_path / "run", 0.5, condition_name=str(condition_file))
    simulator = next(spec for spec in fjrc_run.NODES if spec.name == "fjrc_sim")
    files = plan.parameter_files(simulator)
    assert files[-3:] == [condition_file, plan.scenario.path, plan.run_parameter_file]
    sim = load_parameter_files(files, "fjrc_sim")
    assert sim["plant.damping_scale"] == 1.0  # the scenario's
    assert sim["plant.payload_com_offset_m"] == [0.0, 0.0, 0.05]  # the condition's
    assert sim["initial_q_rad"] != [0.1] * 6  # the run file's: where the reference starts
    assert sim["duration_s"] == 0.5
    controller = next(spec for spec in fjrc_run.NODES if spec.name == "fjrc_controller")
    params = load_parameter_files(plan.parameter_files(controller), "fjrc_controller")
    assert params["law"] == "ct_rigid"  # the run's, over the condition's and the scenario's
    assert params["watchdog.max_tracking_error_rad"] == 0.06
    # every node gets the file; one it has no block for takes nothing from it
    trajectory = next(spec for spec in fjrc_run.NODES if spec.name == "fjrc_trajectory")
    assert condition_file in plan.parameter_files(trajectory)
    assert load_parameter_files([condition_file], "fjrc_trajectory") == {}


def test_fjrc_run_refuses_an_unknown_condition_by_name_before_starting_anything(tmp_path, capsys):
    code = fjrc_run.main(["--conditions", "wet_floor", "--out", str(tmp_path / "run")])
    assert code == 2
    err = capsys.readouterr().err
    assert "no condition 'wet_floor'" in err and "available: ideal, practical" in err
    assert not (tmp_path / "run").exists()


def test_runs_of_the_ideal_condition_stay_where_they_were_and_others_get_a_directory_of_their_own():
    assert run_subdir("nominal", "ct_hinf") == Path("nominal_ct_hinf")
    assert run_subdir("nominal", "ct_hinf", "ideal") == Path("nominal_ct_hinf")
    assert run_subdir("nominal", "ct_hinf", "practical") == Path("practical/nominal_ct_hinf")


def test_a_condition_key_the_simulator_does_not_know_ends_an_in_process_run_with_code_2(tmp_path, capfd):
    condition = tmp_path / "misspelt.yaml"
    condition.write_text(yaml.safe_dump({"fjrc_sim": {"ros__parameters": {"frction": {"coulomb_nm": 1.0}}}}))
    args = ["--conditions", str(condition), "--law", "pd_gravity", "--in-process", "--no-report"]
    assert fjrc_run.main([*args, "--out", str(tmp_path / "run")]) == 2
    assert "fjrc-run: fjrc_sim: unknown parameter(s) frction.coulomb_nm" in capfd.readouterr().err
