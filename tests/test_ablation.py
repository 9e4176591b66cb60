"""The ablation: each group of the practical condition's simulator keys alone, with its controller
parameters, as a condition file of its own; every key in some group; the runs in the ROS-free
closed loop, in this process or a pool with the same rows; the table of their outcomes.

The practical condition's keys are not simulator parameters yet where the simulator lacks them, so
the runs here use a stand-in condition and groups over existing keys."""

from __future__ import annotations

import io

import pytest
import yaml

from fjrc_controller.experiment import ablation
from fjrc_controller.experiment.ablation import AblationCase, AblationGroup
from fjrc_controller.experiment.scenario import Condition
from fjrc_msgs_bridge.parameters import ParameterError

STAND_IN = {
    "fjrc_sim": {
        "ros__parameters": {
            "plant": {"payload_com_offset_m": [0.0, 0.0, 0.05]},  # no scenario sets it
            "hold": {"bandwidth_hz": 8.0},
        }
    },
    "fjrc_controller": {"ros__parameters": {"watchdog": {"max_tracking_error_rad": 0.06}}},
}
STAND_IN_GROUPS = (
    AblationGroup("payload_com", ("plant.payload_com",), "payload centre of mass"),
    AblationGroup("hold", ("hold.",), "drive hold"),
)


@pytest.fixture()
def stand_in(tmp_path) -> Condition:
    path = tmp_path / "stand_in.yaml"
    path.write_text(yaml.safe_dump(STAND_IN))
    return Condition.load(path)


def test_each_group_of_the_practical_condition_is_a_condition_file_of_its_keys_alone(tmp_path):
    practical = Condition.load("practical")
    rows = ablation.ablation_rows(tmp_path, practical, Condition.load("ideal"))
    names = [row.name for row in rows]
    # the practical condition has controller parameters: the "gains" row runs them on the ideal plant
    groups = ["friction", "encoders", "noise", "velocity_estimate", "delay"]
    # no all_but_encoders: the noise is in counts of the encoders, its row has them
    left_out = [f"all_but_{group}" for group in groups if group != "encoders"]
    assert names == ["ideal", "gains", *groups, *left_out, "practical"]
    plant = practical.parameters("fjrc_sim")
    taken = {}
    for row in rows[1:-1]:
        written = Condition.load(row.condition).parameters("fjrc_sim")
        assert written == {key: value for key, value in plant.items() if key in written}
        taken[row.name] = sorted(written)
    assert taken["gains"] == []
    assert all(key.startswith("friction.") for key in taken["friction"]) and len(taken["friction"]) == 5
    assert taken["encoders"] == sorted(ablation.ENCODER_KEYS)
    # noise is in counts of a quantized encoder: its row has the encoders too
    assert taken["noise"] == sorted([*ablation.ENCODER_KEYS, "sensors.noise_rms_counts"])
    assert taken["velocity_estimate"] == ["sensors.velocity", "sensors.velocity_cutoff_hz"]
    assert taken["delay"] == ["actuation_delay_periods"]
    for group in groups:  # leave one out: every key no other group takes is gone (noise keeps encoders)
        others = set().union(*(taken[other] for other in groups if other != group))
        if group == "encoders":
            assert set(taken[group]) <= others
            continue
        assert taken[f"all_but_{group}"] == sorted(others)
    # the controller's friction model only where the plant has friction
    for row in rows[1:-1]:
        compensates = any(
            key.startswith("friction_compensation.")
            for key in Condition.load(row.condition).parameters("fjrc_controller")
        )
        assert compensates == any(key.startswith("friction.") for key in taken[row.name]), row.name


def test_a_key_no_group_takes_and_a_group_that_takes_no_key_are_refused(tmp_path, stand_in):
    with pytest.raises(ParameterError, match=r"no ablation group takes \['hold.bandwidth_hz'\]"):
        ablation.ablation_rows(tmp_path, stand_in, Condition.load("ideal"), STAND_IN_GROUPS[:1])
    groups = (*STAND_IN_GROUPS, AblationGroup("friction", ("friction.",), "friction"))
    with pytest.raises(ParameterError, match="the ablation group 'friction' takes no key"):
        ablation.ablation_rows(tmp_path, stand_in, Condition.load("ideal"), groups)


def test_a_group_row_has_the_conditions_controller_parameters_and_a_row_has_them_alone(tmp_path, stand_in):
    rows = ablation.ablation_rows(tmp_path, stand_in, Condition.load("ideal"), STAND_IN_GROUPS)
    assert [row.name for row in rows] == [
        "ideal",
        "gains",
        "payload_com",
        "hold",
        "all_but_payload_com",
        "all_but_hold",
        "stand_in",
    ]
    for row in rows[1:-1]:
        assert Condition.load(row.condition).parameters("fjrc_controller") == {
            "watchdog.max_tracking_error_rad": 0.06
        }
    assert Condition.load(rows[1].condition).parameters("fjrc_sim") == {}


@pytest.fixture()
def payload_com_only(tmp_path) -> Condition:
    path = tmp_path / "payload_com_only.yaml"
    plant = {"plant": {"payload_com_offset_m": [0.0, 0.0, 0.05]}}
    path.write_text(yaml.safe_dump({**STAND_IN, "fjrc_sim": {"ros__parameters": plant}}))
    return Condition.load(path)


def test_the_pool_gives_the_rows_the_loop_gives_in_this_process(tmp_path, payload_com_only):
    rows = ablation.ablation_rows(tmp_path, payload_com_only, Condition.load("ideal"), STAND_IN_GROUPS[:1])
    cases = ablation.ablation_cases(rows, ["nominal"], ["pd_gravity"])
    inline = ablation.run_cases(cases, 0, io.StringIO())
    pooled = ablation.run_cases(cases, 2, io.StringIO())
    for row in inline + pooled:
        row.pop("wall_s")
    assert inline == pooled
    names = [row["row"] for row in inline]
    assert names == ["ideal", "gains", "payload_com", "all_but_payload_com", "payload_com_only"]
    assert all(row["outcome"] == "stable" for row in inline), inline
    ideal, gains, group, all_but, whole = (
        {key: value for key, value in row.items() if key not in ("row", "condition")} for row in inline
    )
    # the group's key reaches the plant; the condition's one group alone is the whole condition
    assert group["tool_rms_m"] != ideal["tool_rms_m"] and group == whole
    # the controller's stop bound changes nothing in a run that never comes near it
    assert gains == ideal
    assert all_but == gains  # the one group left out: no plant key is left
    assert ideal["torque_rate_rms_percent_max"] == max(ideal["torque_rate_rms_percent"])


def test_a_case_that_raises_is_an_error_row(tmp_path):
    row = ablation.run_case(AblationCase("broken", str(tmp_path / "missing.yaml"), "nominal", "pd_gravity"))
    assert row["outcome"] == "error" and "no condition" in row["error"]


def test_the_table_says_how_each_case_ended():
    case = {"scenario": "nominal", "law": "ct_rigid"}
    base = {**case, "tool_rms_m": 1.0e-3, "tool_max_m": 3.0e-3}
    results = [
        {**base, "row": "ideal", "outcome": "stable", "torque_rate_rms_percent": [0.1, 0.7, 0, 0, 0, 0]},
        {**base, "row": "delay", "outcome": "stopped", "tracking_lost_at_s": 0.33},
        {**base, "row": "noise", "outcome": "diverged", "torque_rate_rms_percent": [None] * 6},
        {**case, "row": "friction", "outcome": "error", "error": "E: made up"},
    ]
    lines = ablation.ablation_table(results).splitlines()[2:]
    assert lines == [
        "| nominal | ct_rigid | ideal | 1.0000 | 3.0000 | 0.7000 (2) | stable |",
        "| nominal | ct_rigid | delay | 1.0000 | 3.0000 | - "
        "| stopped at t = 0.330 s; errors up to the stop |",
        "| nominal | ct_rigid | noise | 1.0000 | 3.0000 | - | diverged |",
        "| nominal | ct_rigid | friction | - | - | - | error: E: made up |",
    ]
