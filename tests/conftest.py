"""Shared fixtures. DDS traffic of the tests stays on this machine and on a domain of its own."""

from __future__ import annotations

import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

from fjrc_sim.config import config_dir, load_parameter_files  # noqa: E402
from fjrc_sim.robot import FlexibleJointRobot, RobotDescription  # noqa: E402


@pytest.fixture(scope="session")
def robot_description() -> RobotDescription:
    return RobotDescription.from_parameters(load_parameter_files([config_dir() / "robot.yaml"], "test"))


@pytest.fixture()
def nominal_robot(robot_description: RobotDescription) -> FlexibleJointRobot:
    return FlexibleJointRobot.build(robot_description)


@pytest.fixture()
def ros_context():
    """A fresh rclpy context per test, shut down afterwards."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    yield context
    context.try_shutdown()


def spin_until(executor, condition, timeout_s: float = 10.0) -> bool:
    """Spin ``executor`` until ``condition()`` holds or ``timeout_s`` of wall time passes."""
    import time

    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=0.01)
    return True


REPO_ROOT = Path(__file__).resolve().parents[1]
