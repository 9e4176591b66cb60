"""A loop that cannot be tracked safely: a reference away from the arm is held, not tracked (the
supervisor's start guard); a loop driven unstable stops with a clear error and a bag of
everything before."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from sensor_msgs.msg import JointState
from support.bag_checks import check_complete_lockstep_record, decoded, error_reports
from support.moves import MOVE_RAD, small_move, start_pose

from fjrc_controller.control.supervisor import Mode, Supervisor, SupervisorConfig
from fjrc_controller.experiment.run import main as run_main
from fjrc_controller.recording.bag_reader import read_bag
from fjrc_sim.plant import FlexibleJointPlant


# -- the start guard (core) ---------------------------------------------------------------------
class ConstantLaw:
    """A law that counts its calls and commands 1 Nm on every joint."""

    def __init__(self) -> None:
        self.calls = 0

    def reset(self) -> None:
        pass

    def update(self, t, q, v, theta, theta_dot, ref, dt):
        self.calls += 1
        return np.full(6, 1.0), {"e": ref.q - q}


def test_a_reference_away_from_the_arm_is_held_not_tracked(nominal_robot):
    """A reference that starts farther than ``max_start_error_rad`` from the arm is not tracked:
    the supervisor holds the arm (gravity, at rest) and says so once; one near the arm is tracked;
    while tracking, a far one is refused; time going back re-checks the re-anchored start."""
    q0 = start_pose()
    config = SupervisorConfig(1e-3, 20, np.full(6, 2.0e4), np.full(6, 500.0), max_start_error_rad=0.05)
    law = ConstantLaw()
    supervisor = Supervisor(config, law, nominal_robot)
    at_rest = FlexibleJointPlant.at_rest(nominal_robot, q0).state
    far = small_move(q0 + np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.0]))
    supervisor.set_reference(0.0, far)
    first = supervisor.update(0.0, q0, at_rest.v, at_rest.theta, at_rest.theta_dot, 0.0)
    second = supervisor.update(1e-3, q0, at_rest.v, at_rest.theta, at_rest.theta_dot, 1e-3)
    assert first.mode is second.mode is Mode.HOLD_FAR_FROM_REFERENCE and law.calls == 0
    assert "0.300 rad from the arm on joint 3" in first.event and second.event is None  # said once
    # the hold at rest is exactly gravity: G + K (theta_hold - theta) - D theta' with both zero
    np.testing.assert_array_equal(first.tau, nominal_robot.gravity(q0))
    supervisor.set_reference(0.0, small_move(q0))  # one that starts where the arm is: tracked
    assert (
        supervisor.update(2e-3, q0, at_rest.v, at_rest.theta, at_rest.theta_dot, 2e-3).mode is Mode.TRACKING
    )
    # while tracking, a new reference that is far from the arm now is refused and tracking goes on
    refusal = supervisor.set_reference(0.0, far)
    assert "refused: it is 0.300 rad from the arm on joint 3" in refusal
    assert (
        supervisor.update(3e-3, q0, at_rest.v, at_rest.theta, at_rest.theta_dot, 3e-3).mode is Mode.TRACKING
    )
    assert supervisor.set_reference(0.0, small_move(q0)) is None  # a near one replaces the current one
    # time goes back (simulator restarted) while the arm is elsewhere: the re-anchored start is checked too
    moved = q0 + 2 * MOVE_RAD  # 0.1 rad from the start on joints 1, 2 and 6
    result = supervisor.update(0.0, moved, at_rest.v, at_rest.theta, at_rest.theta_dot, 0.0)
    assert (
        result.mode is Mode.HOLD_FAR_FROM_REFERENCE
        and "went back" in result.event
        and "rad from the arm" in result.event
    )


# -- a loop driven unstable ------------------------------------------------------------------------
@pytest.mark.ros
def test_a_loop_driven_unstable_stops_with_a_clear_error_and_a_bag_of_everything_before(tmp_path, capfd):
    """pd_gravity with a motor stiffness 125x the tuned one: the divergence check stops the run
    before any number turns non-finite, and the bag holds every state and command up to it. The
    drives' gearbox protection is off here (it would hold the arm first: tests/test_drive_protection.py),
    so that the last line of defence is the one tested."""
    scenario = tmp_path / "too_stiff.yaml"
    scenario.write_text(
        yaml.safe_dump(
            {
                "fjrc_sim": {"ros__parameters": {"drive": {"gearbox_torque_limit_nm": 0.0}}},
                "fjrc_controller": {
                    "ros__parameters": {"law": "pd_gravity", "pd_gravity": {"stiffness_nm_per_rad": 1.0e9}}
                }
            }
        )
    )
    out = tmp_path / "run"
    code = run_main(
        ["--in-process", "--scenario", str(scenario), "--out", str(out), "--duration", "5", "--no-report"]
    )
    err = capfd.readouterr().err
    assert code == 1 and "simulation diverged" in err and "outside" in err
    status = json.loads((out / "run_status.json").read_text())
    assert status["diverged"] is True
    bag = read_bag(out / "bag")
    assert bag.damage is None
    stamps, _ = check_complete_lockstep_record(bag)
    diverged_at_ms = float(err.split("t = ")[1].split(" s")[0]) * 1000
    assert stamps[-1] == round(diverged_at_ms - 1) * 1_000_000  # the last good state is the last one recorded
    states = decoded(bag, "/joint_states", JointState) + decoded(bag, "/motor_states", JointState)
    assert all(np.all(np.isfinite([*m.position, *m.velocity, *m.effort])) for m in states)
    reports = error_reports(bag, "fjrc_sim")
    assert reports and "diverged" in reports[-1]
    reason = next(line for line in err.splitlines() if line.startswith("fjrc-run: simulation diverged"))
    print(f"unstable loop: {reason}; {len(stamps)} states in the bag")
