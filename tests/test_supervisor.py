"""The controller's supervisor: hold without reference or with stale state, reset on restart."""

from __future__ import annotations

import numpy as np
import pytest

from fjrc_controller.reference import SplineReference
from fjrc_controller.supervisor import Mode, Supervisor, SupervisorConfig
from fjrc_sim.config import ParameterError, ParameterReader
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


def config() -> SupervisorConfig:
    return SupervisorConfig(
        control_period_s=1e-3,
        stale_after_periods=5,
        hold_stiffness_nm_per_rad=np.full(6, 2.0e4),
        hold_damping_nm_s_per_rad=np.full(6, 500.0),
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
    # at rest with the springs wound, the hold torque is exactly the gravity torque
    np.testing.assert_allclose(result.tau, nominal_robot.gravity(Q0), rtol=1e-12, atol=1e-9)
    for k in range(500):  # 0.5 s of hold on the true plant: the arm stays put
        result = supervisor.update(k * 1e-3, plant.state.q, plant.state.v, plant.state.theta, plant.state.theta_dot, k * 1e-3)
        plant.step(result.tau, 1e-3, 10)
    assert np.abs(plant.state.q - Q0).max() < 1e-9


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
    assert supervisor.reference_time(0.0) == pytest.approx(0.0)  # the reference starts again from its start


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
    ],
)
def test_bad_supervisor_parameters_name_the_key(key, value, match):
    params = {
        "control_period_s": 1e-3,
        "watchdog.stale_after_periods": 5,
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
    from fjrc_controller.desired_torque import DesiredTorqueModel

    law = DesiredTorqueLaw()
    supervisor = Supervisor(config(), law, nominal_robot)
    supervisor.set_reference(0.25, reference())
    for t in (0.25 + 0.137, 0.25 + 0.5, 0.25 + 0.999):
        ref = reference().sample(t - 0.25)
        supervisor.update(t, ref.q, ref.qd, ref.q, ref.qd, now_s=t)
        exact = DesiredTorqueModel(nominal_robot).evaluate(ref)
        for got, want in ((law.desired.h, exact.h), (law.desired.h_dot, exact.h_dot), (law.desired.h_ddot, exact.h_ddot)):
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())


def test_hold_keeps_the_arm_still_when_the_true_payload_differs(robot_description, nominal_robot):
    """The model assumes 165 kg, the plant carries none: the hold must not move the arm."""
    from fjrc_sim.robot import FlexibleJointRobot

    from fjrc_sim.config import config_dir, load_parameter_files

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
    assert np.abs(plant.state.q - Q0).max() < 2e-3
    # no step at entry beyond the model's own gravity error
    gravity_error = np.abs(nominal_robot.gravity(Q0) - empty.gravity(Q0))
    assert np.all(np.abs(first - empty.gravity(Q0)) <= gravity_error + 1e-6)
