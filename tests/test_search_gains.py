"""scripts/search_gains.py: its gain scalings write the keys the controller reads, its per-axis search
fixes the axis whose modes are unstable, and its choice rule orders candidates as its docstring says.
The whole search (minutes) is not run here; the practical condition's gains come from it."""

from __future__ import annotations

import runpy
from pathlib import Path

import numpy as np
import pytest

from fjrc_controller.control.gains import ControllerGains
from fjrc_controller.experiment.closed_loop import controller_parameters, plant_robot
from fjrc_controller.synthesis.certificate import read_certificate
from fjrc_msgs_bridge.parameters import ParameterReader, config_dir, flatten
from fjrc_sim.robot import FlexibleJointRobot, RobotDescription

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "search_gains.py"
Q = np.array([-0.262635, 0.361993, -0.133238, 0.0, -1.075565, 0.262635])


@pytest.fixture(scope="module")
def script() -> dict:
    return runpy.run_path(str(SCRIPT), run_name="search_gains")


@pytest.fixture(scope="module")
def setup():
    read = ParameterReader(controller_parameters(), "fjrc_controller")
    return FlexibleJointRobot.build(RobotDescription.from_parameters(read)), ControllerGains.from_parameters(
        read
    )


@pytest.mark.parametrize("law", ["ct_hinf", "ct_rigid", "pd_gravity", "singular_perturbation"])
def test_a_scaled_law_written_as_its_section_reads_back_as_the_same_gains(script, setup, law):
    _, gains = setup
    factors = np.array([1.0, 2.0, 0.5, 0.25, 0.1, 4.0])
    scaled = script["with_factors"](gains, law, 0.7, factors)
    section = flatten(script["controller_section"](scaled, law))
    read = ParameterReader({**controller_parameters(), **section}, "fjrc_controller")
    again = ControllerGains.from_parameters(read)
    for read_back, written in zip(flatten_gains(again, law), flatten_gains(scaled, law)):
        np.testing.assert_allclose(read_back, written, rtol=5e-4)  # the section keeps 4 significant digits
    assert not np.allclose(flatten_gains(scaled, law)[-1], flatten_gains(gains, law)[-1])


def flatten_gains(gains: ControllerGains, law: str) -> list[np.ndarray]:
    if law == "pd_gravity":
        return [gains.pd_gravity.stiffness_nm_per_rad, gains.pd_gravity.damping_nm_s_per_rad]
    if law == "ct_hinf":
        g = gains.ct_hinf
        return [g.link.lambda1_per_s, g.link.lambda2_per_s2, g.elastic_kd_per_s]
    if law == "ct_rigid":
        g = gains.ct_rigid
        return [g.link.lambda1_per_s, g.link.lambda2_per_s2, g.s_gain_nm_s_per_rad]
    g = gains.singular_perturbation
    return [g.rigid.link.lambda1_per_s, g.rigid.link.lambda2_per_s2, g.fast_damping_nm_s_per_rad]


def test_the_per_axis_search_stabilises_the_delayed_wrist(script, setup):
    """With one period of delay and the drive's 500 Hz estimate, the ideal ct_hinf gains leave the
    empty-gripper wrist unstable; the search, judging each axis by its own modes, finds gains that
    are stable on that plant."""
    nominal, gains = setup
    certificate = read_certificate(config_dir() / "lmi" / "certificate.npz")
    evaluator = script["Evaluator"](
        "ct_hinf",
        nominal,
        [plant_robot("payload_0kg")],
        [Q],
        1e-3,
        1,
        500.0,
        None,
        certificate.P,
        certificate.R,
    )
    radius_before = evaluator.score(gains)[1]
    assert radius_before > 1.0

    class Quiet:
        def update(self, *_):
            pass

    result = script["search_law"](evaluator, gains, 0.001, Quiet())
    assert result["met"] and result["radius"] < 1.0 <= radius_before


def test_the_choice_rule_puts_stability_before_torque_rate_before_error(script):
    def rows(outcome, rate, rms):
        return [{"outcome": outcome, "torque_rate_rms_percent_max": rate, "tool_rms_m": rms}] * 3

    score = script["law_score"]
    assert score(rows("stable", 9.0, 1e-3), 5.0) > score(rows("stopped", 1.0, 1e-5), 5.0)
    assert score(rows("stable", 4.0, 1e-3), 5.0) > score(rows("stable", 6.0, 1e-5), 5.0)
    assert score(rows("stable", 4.0, 1e-5), 5.0) > score(rows("stable", 4.0, 1e-3), 5.0)
