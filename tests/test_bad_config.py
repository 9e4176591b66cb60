"""Invalid configuration: every node refuses to start, names the key or the file, and has not
published anything (no publisher even exists) when it stops. Through the console scripts, the
process exits with code 2 and says why.
"""

from __future__ import annotations

import copy
import re
import subprocess
from pathlib import Path

import pytest
import yaml
from rclpy.node import Node
from support.params import BIN

from fjrc_controller.control.node import ControllerNode
from fjrc_controller.recording.recorder_node import RecorderNode
from fjrc_controller.trajectory.node import TrajectoryNode
from fjrc_msgs_bridge.parameters import ParameterError, config_dir
from fjrc_sim.node import SimulatorNode

NODES = {
    "fjrc_sim": (SimulatorNode, "fjrc-sim", ("robot.yaml", "simulator.yaml")),
    "fjrc_controller": (ControllerNode, "fjrc-controller", ("robot.yaml", "lmi.yaml", "controller.yaml")),
    "fjrc_trajectory": (TrajectoryNode, "fjrc-trajectory", ("robot.yaml", "trajectory.yaml")),
    "fjrc_recorder": (RecorderNode, "fjrc-record", ("robot.yaml", "recorder.yaml")),
}
DELETE = object()


def edited_files(directory: Path, node: str, file_name: str, key: str, value) -> list[Path]:
    """The node's parameter files, ``file_name`` replaced by a copy in ``directory`` whose
    ``key`` (dotted, in its one block) is set to ``value`` or deleted."""
    files = []
    for name in NODES[node][2]:
        path = config_dir() / name
        if name == file_name:
            document = copy.deepcopy(yaml.safe_load(path.read_text()))
            (block,) = document.values()
            tree = block["ros__parameters"]
            *parents, leaf = key.split(".")
            chain = [tree]
            for part in parents:
                chain.append(chain[-1][part])
            if value is DELETE:
                del chain[-1][leaf]
                if parents and not chain[-1]:  # rcl cannot read an empty block: drop it too
                    del chain[-2][parents[-1]]
            else:
                chain[-1][leaf] = value
            if name == "robot.yaml":  # the URDF path is relative to the config directory
                urdf = Path(block["ros__parameters"]["robot"]["urdf_path"])
                if not urdf.is_absolute():
                    block["ros__parameters"]["robot"]["urdf_path"] = str(config_dir() / urdf)
            path = directory / name
            path.write_text(yaml.safe_dump(document, sort_keys=False, default_flow_style=None, width=1000))
        files.append(path)
    if node == "fjrc_recorder":  # never a bag in the working directory
        extra = directory / "recorder_bag.yaml"
        extra.write_text(yaml.safe_dump({node: {"ros__parameters": {"bag_path": str(directory / "bag")}}}))
        files.append(extra)
    return files


def ros_args(files: list[Path]) -> list[str]:
    args = ["--ros-args"]
    for path in files:
        args += ["--params-file", str(path)]
    return args


@pytest.fixture()
def garbage_urdf(tmp_path) -> Path:
    path = tmp_path / "broken.urdf"
    path.write_text("<robot name='broken'><link name='base_link'/><joint name='joint_1' type='revolute'>")
    return path


@pytest.fixture()
def garbage_certificate(tmp_path) -> Path:
    path = tmp_path / "certificate.npz"
    path.write_bytes(b"not a numpy archive")
    return path


# (node, file, key, value, what the error must say); "{tmp}" is the test's directory
CASES = [
    ("fjrc_sim", "simulator.yaml", "control_period_s", DELETE, "missing parameter 'control_period_s'"),
    ("fjrc_sim", "simulator.yaml", "hold.bandwidth_hz", "fast", "'hold.bandwidth_hz' must be a number"),
    ("fjrc_sim", "simulator.yaml", "plant.stifness_scale", 1.0, "unknown parameter.*plant.stifness_scale"),
    (
        "fjrc_sim",
        "simulator.yaml",
        "integrator_implementation",
        "fortran",
        "'integrator_implementation' must be one of",
    ),
    (
        "fjrc_sim",
        "robot.yaml",
        "robot.drives.stiffness_nm_per_rad",
        [4.0e6, -5.0e6, 2.5e6, 4.0e5, 4.0e5, 2.0e5],
        "'robot.drives.stiffness_nm_per_rad' must be > 0",
    ),
    (
        "fjrc_sim",
        "robot.yaml",
        "robot.payload.inertia_about_com_kg_m2",
        [5.6, 7.2, 8.4, 9.0, 0.0, 0.0],
        "'robot.payload.inertia_about_com_kg_m2'.*not positive definite",
    ),
    (
        "fjrc_sim",
        "robot.yaml",
        "robot.urdf_path",
        "{tmp}/missing.urdf",
        "URDF file .*missing.urdf does not exist",
    ),
    ("fjrc_sim", "robot.yaml", "robot.urdf_path", "{urdf}", "URDF .*broken.urdf does not load"),
    (
        "fjrc_sim",
        "robot.yaml",
        "robot.plausibility.joint_limit_margin_rad",
        -0.1,
        "'robot.plausibility.joint_limit_margin_rad' must be >= 0",
    ),
    (
        "fjrc_controller",
        "controller.yaml",
        "watchdog.stale_after_periods",
        DELETE,
        "missing parameter 'watchdog.stale_after_periods'",
    ),
    (
        "fjrc_controller",
        "controller.yaml",
        "control_period_s",
        "0.001",
        "'control_period_s' must be a number",
    ),
    (
        "fjrc_controller",
        "controller.yaml",
        "ct_hinf.lambda1_per_s",
        [60.0, 60.0, 0.0, 60.0, 60.0, 60.0],
        "'ct_hinf.lambda1_per_s' must be > 0",
    ),
    (
        "fjrc_controller",
        "controller.yaml",
        "pd_gravity.damping_nm_s_per_rad",
        -1.0,
        "'pd_gravity.damping_nm_s_per_rad' must be > 0",
    ),
    ("fjrc_controller", "controller.yaml", "law", "ct_hinfinity", "'law' must be one of"),
    ("fjrc_controller", "controller.yaml", "latency.window_s", 0.01, "'latency.window_s' must be 100"),
    (
        "fjrc_controller",
        "controller.yaml",
        "realtime_thread_priority",
        100,
        "'realtime_thread_priority' must be <= 99",
    ),
    ("fjrc_sim", "simulator.yaml", "latency.window_s", 120.0, "'latency.window_s' must be 100 control"),
    ("fjrc_sim", "simulator.yaml", "latency.window_s", DELETE, "missing parameter 'latency.window_s'"),
    # a P made for other parameters: the region the certificate covers no longer matches
    (
        "fjrc_controller",
        "lmi.yaml",
        "lmi.region.qd_max_rad_per_s",
        [1.5, 1.06, 0.73, 0.1, 0.5, 1.03],
        "certificate .*certificate.npz is stale.*rerun fjrc-synthesize",
    ),
    (
        "fjrc_controller",
        "lmi.yaml",
        "lmi.certificate_path",
        "{certificate}",
        "certificate .*certificate.npz is unreadable",
    ),
    ("fjrc_trajectory", "trajectory.yaml", "start_delay_s", -0.5, "'start_delay_s' must be > 0"),
    (
        "fjrc_trajectory",
        "trajectory.yaml",
        "trajectory.timing.peak_speed_m_per_s",
        DELETE,
        "missing parameter 'trajectory.timing.peak_speed_m_per_s'",
    ),
    ("fjrc_recorder", "recorder.yaml", "discovery_period_s", [0.1], "'discovery_period_s' must be a number"),
    ("fjrc_sim", "simulator.yaml", "cpu_affinity", [4096], "'cpu_affinity' must list distinct values of"),
    (
        "fjrc_controller",
        "controller.yaml",
        "batch_scheduling",
        "yes",
        "'batch_scheduling' must be true or false",
    ),
    ("fjrc_recorder", "recorder.yaml", "cpu_affinity", [0, 0], "'cpu_affinity' must list distinct values of"),
]


def case_id(case) -> str:
    node, _, key, value, _ = case
    return f"{node}-{key}-{'deleted' if value is DELETE else 'bad'}"


def substitute(value, tmp_path: Path, urdf: Path, certificate: Path):
    if isinstance(value, str):
        return value.format(tmp=tmp_path, urdf=urdf, certificate=certificate)
    return value


@pytest.mark.ros
@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_a_bad_parameter_stops_the_node_before_it_publishes(
    case, ros_context, tmp_path, garbage_urdf, garbage_certificate, monkeypatch
):
    node, file_name, key, value, match = case
    value = substitute(value, tmp_path, garbage_urdf, garbage_certificate)
    topics: list[str] = []
    create_publisher = Node.create_publisher

    def recording_create_publisher(self, msg_type, topic, *args, **kwargs):
        topics.append(topic)
        return create_publisher(self, msg_type, topic, *args, **kwargs)

    monkeypatch.setattr(Node, "create_publisher", recording_create_publisher)
    node_class = NODES[node][0]
    with pytest.raises(ParameterError, match=match):
        node_class(
            context=ros_context, cli_args=ros_args(edited_files(tmp_path, node, file_name, key, value))
        )
    assert [t for t in topics if t != "/parameter_events"] == []  # rclpy's own publisher only
    assert not (tmp_path / "bag").exists()


@pytest.mark.ros
@pytest.mark.parametrize(
    "case",
    [
        next(c for c in CASES if c[0] == node and c[2] == key and (value is None or c[3] == value))
        for node, key, value in (
            ("fjrc_sim", "robot.drives.stiffness_nm_per_rad", None),
            ("fjrc_sim", "robot.urdf_path", "{urdf}"),
            ("fjrc_controller", "lmi.region.qd_max_rad_per_s", None),
            ("fjrc_trajectory", "start_delay_s", None),
        )
    ],
    ids=["sim-negative-stiffness", "sim-broken-urdf", "controller-stale-certificate", "trajectory-bad-delay"],
)
def test_the_console_script_exits_with_code_2_naming_the_problem(
    case, tmp_path, garbage_urdf, garbage_certificate
):
    node, file_name, key, value, match = case
    value = substitute(value, tmp_path, garbage_urdf, garbage_certificate)
    files = edited_files(tmp_path, node, file_name, key, value)
    result = subprocess.run(
        [str(BIN / NODES[node][1]), *ros_args(files)], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 2, result.stderr[-2000:]
    # through the node's logger, as rclpy prints it: [FATAL] [<time>] [<node>]: invalid configuration: ...
    fatal = re.compile(rf"\[FATAL\] \[[0-9.]+\] \[{node}\]: invalid configuration: ")
    message = [line for line in result.stderr.splitlines() if fatal.match(line)]
    assert message and re.search(match, message[0]), result.stderr[-2000:]
    assert "Traceback" not in result.stderr
    print(f"{NODES[node][1]}: {message[0]}")
