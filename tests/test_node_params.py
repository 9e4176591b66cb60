import pytest

from fjrc_msgs_bridge.node_params import node_name_of, node_specific_overrides, with_default_parameter_files
from fjrc_sim.config import ParameterError, config_dir


def test_defaults_are_added_only_when_the_user_gives_no_parameter_file():
    args = with_default_parameter_files(["fjrc-trajectory"], ["trajectory.yaml"])
    assert args[1:] == [
        "--ros-args",
        "--params-file",
        str(config_dir() / "robot.yaml"),
        "--params-file",
        str(config_dir() / "trajectory.yaml"),
    ]
    own = ["fjrc-trajectory", "--ros-args", "--params-file", "/tmp/mine.yaml"]
    assert with_default_parameter_files(own, ["trajectory.yaml"]) == own


def test_bare_overrides_become_node_specific_so_they_beat_the_node_block():
    args = ["x", "--ros-args", "-p", "start_mode:=at_time", "--param", "other:k:=1", "-p", "a.b:=2"]
    assert node_specific_overrides(args, "fjrc_trajectory") == [
        "x",
        "--ros-args",
        "-p",
        "fjrc_trajectory:start_mode:=at_time",
        "--param",
        "other:k:=1",
        "-p",
        "fjrc_trajectory:a.b:=2",
    ]


def test_node_name_comes_from_the_node_file():
    assert node_name_of(["trajectory.yaml"]) == "fjrc_trajectory"
    assert node_name_of(["recorder.yaml"]) == "fjrc_recorder"


def test_a_file_without_a_node_block_is_an_error():
    with pytest.raises(ParameterError, match="block for a named node"):
        node_name_of(["robot.yaml"])


@pytest.mark.ros
def test_override_reaches_the_node(ros_context):
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    del ros_context
    context = Context()
    args = with_default_parameter_files(["x", "--ros-args", "-p", "start_mode:=at_time"], ["trajectory.yaml"])
    rclpy.init(args=args, context=context)
    node = Node("fjrc_trajectory", context=context, automatically_declare_parameters_from_overrides=True)
    try:
        assert node.get_parameter("start_mode").value == "at_time"
    finally:
        node.destroy_node()
        context.try_shutdown()
