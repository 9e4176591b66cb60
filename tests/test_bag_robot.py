"""The robot in every bag: /robot_description, /tf_static and /tf in a fjrc-run bag, read with rosbags
and with Foxglove's own reading stack (Node.js), equal to the URDF and to forward kinematics of the
recorded joint states; add_robot_to_bag on a bag recorded without them; damaged bags refused."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml
from mcap.reader import make_reader
from support.bags import read_with_rosbags

from fjrc_controller.experiment.report import main as report_main
from fjrc_controller.experiment.run import main as run_main
from fjrc_controller.recording.bag_writer import BagWriter
from fjrc_controller.recording.replay import message_type_installed
from fjrc_controller.recording.robot_in_bag import (
    DESCRIPTION_TOPIC,
    ROBOT_TOPICS,
    TF_STATIC_TOPIC,
    TF_TOPIC,
    TYPESTORE,
    RobotInBagError,
    add_robot_to_bag,
    read_tf_message,
)
from fjrc_controller.recording.schema import type_hash

READER = Path(__file__).with_name("foxglove_reader")
TF_PERIOD_NS = 20_000_000  # 50 Hz of sim time
# Composing at most 7 rigid transforms of at most 1.3 m each in float64 (each product a few ulp of
# error in the rotation, which the lever arms carry into the translation) stays below 1e-14 m and
# 1e-14 in a rotation matrix entry; 1e-12 leaves a factor 100.
FK_TOLERANCE = 1e-12
# types that rosbags' Jazzy store and the installed message packages both define
BOTH_KNOW = ("std_msgs/msg/String", "geometry_msgs/msg/TransformStamped", "sensor_msgs/msg/JointState")


@pytest.fixture(scope="module")
def run_bag(tmp_path_factory) -> Path:
    """A 0.3 s nominal run, every node in this process, without metrics."""
    out = tmp_path_factory.mktemp("robot_run") / "out"
    assert run_main(["--duration", "0.3", "--out", str(out), "--in-process", "--no-report"]) == 0
    return out / "bag"


def file_records(bag_dir: Path) -> list[tuple[str, int, int, int, bytes]]:
    """(topic, log time, publish time, sequence, data) of every message in file order."""
    (mcap,) = bag_dir.glob("*.mcap")
    with mcap.open("rb") as stream:
        return [
            (channel.topic, m.log_time, m.publish_time, m.sequence, m.data)
            for _, channel, m in make_reader(stream).iter_messages(log_time_order=False)
        ]


def channel_qos(bag_dir: Path) -> dict[str, str]:
    (mcap,) = bag_dir.glob("*.mcap")
    with mcap.open("rb") as stream:
        summary = make_reader(stream).get_summary()
    return {c.topic: c.metadata["offered_qos_profiles"] for c in summary.channels.values()}


def metadata_topics(bag_dir: Path) -> dict[str, dict]:
    info = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}


def without_robot(source: Path, target: Path) -> Path:
    """A copy of bag ``source`` without the robot's topics, as a bag recorded without them."""
    listed = metadata_topics(source)
    hashes = {name: t["topic_metadata"]["type_description_hash"] for name, t in listed.items()}
    (mcap,) = source.glob("*.mcap")
    with mcap.open("rb") as stream, BagWriter(target) as writer:
        reader = make_reader(stream)
        summary = reader.get_summary()
        for channel_id in sorted(summary.channels):
            channel = summary.channels[channel_id]
            if channel.topic not in ROBOT_TOPICS:
                schema = summary.schemas[channel.schema_id]
                writer.add_topic(
                    channel.topic,
                    schema.name,
                    yaml.safe_load(channel.metadata["offered_qos_profiles"]),
                    schema_text=schema.data.decode(),
                    type_description_hash=hashes[channel.topic],
                )
        for _, channel, m in reader.iter_messages(log_time_order=True):
            if channel.topic not in ROBOT_TOPICS:
                writer.write(channel.topic, m.data, m.log_time, m.publish_time)
    return target


def stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def joint_states_by_stamp(decoded: dict[str, list]) -> dict[int, np.ndarray]:
    states = {}
    for state in decoded["/joint_states"]:
        stamp = stamp_ns(state.header)
        order = [list(state.name).index(f"joint_{i}") for i in range(1, 7)]
        states.setdefault(stamp, np.asarray(state.position)[order])
    return states


def urdf_joints(urdf_text: str) -> dict[str, tuple[str, str, str]]:
    """name -> (type, parent link, child link)"""
    root = ET.fromstring(urdf_text)
    return {
        j.get("name"): (j.get("type"), j.find("parent").get("link"), j.find("child").get("link"))
        for j in root.findall("joint")
    }


def se3(transform) -> pin.SE3:
    """A rosbags-decoded geometry_msgs/Transform as a pin.SE3."""
    r, t = transform.rotation, transform.translation
    return pin.SE3(pin.Quaternion(r.w, r.x, r.y, r.z).toRotationMatrix(), np.array([t.x, t.y, t.z]))


@pytest.mark.ros
def test_robot_description_is_the_urdf_once_at_the_start_transient_local(run_bag, robot_description):
    urdf_text = robot_description.urdf_path.read_text()
    decoded = read_with_rosbags(run_bag)
    (description,) = decoded[DESCRIPTION_TOPIC]
    assert description.data == urdf_text
    recorded, original = ET.fromstring(description.data), ET.fromstring(urdf_text)
    assert [link.get("name") for link in recorded.findall("link")] == [
        link.get("name") for link in original.findall("link")
    ]
    assert urdf_joints(description.data) == urdf_joints(urdf_text)
    records = file_records(run_bag)
    assert records[0][0] == DESCRIPTION_TOPIC and records[1][0] == TF_STATIC_TOPIC
    assert records[0][1] == records[1][1] == min(r[1] for r in records)
    for topic in (DESCRIPTION_TOPIC, TF_STATIC_TOPIC):
        (qos,) = yaml.safe_load(channel_qos(run_bag)[topic])
        assert (qos["durability"], qos["reliability"], qos["depth"]) == ("transient_local", "reliable", 1)
        (listed,) = metadata_topics(run_bag)[topic]["topic_metadata"]["offered_qos_profiles"]
        assert listed == qos


@pytest.mark.ros
def test_tf_static_holds_the_fixed_joints_as_the_urdf_places_them(run_bag, robot_description):
    urdf_text = robot_description.urdf_path.read_text()
    (static,) = read_with_rosbags(run_bag)[TF_STATIC_TOPIC]
    joints = ET.fromstring(urdf_text).findall("joint")
    fixed = {
        (j.find("parent").get("link"), j.find("child").get("link")): j.find("origin")
        for j in joints
        if j.get("type") == "fixed"
    }
    assert {(t.header.frame_id, t.child_frame_id) for t in static.transforms} == set(fixed)
    assert ("flange", "payload") in fixed and ("link_6", robot_description.tool_frame) in fixed
    for t in static.transforms:
        origin = fixed[(t.header.frame_id, t.child_frame_id)]
        rpy = np.array([float(v) for v in origin.get("rpy").split()])
        xyz = np.array([float(v) for v in origin.get("xyz").split()])
        placement = se3(t.transform)
        np.testing.assert_allclose(placement.rotation, pin.rpy.rpyToMatrix(rpy), atol=FK_TOLERANCE)
        np.testing.assert_allclose(placement.translation, xyz, atol=FK_TOLERANCE)


@pytest.mark.ros
def test_tf_is_forward_kinematics_of_the_joint_states_at_50_hz(run_bag, nominal_robot, robot_description):
    decoded = read_with_rosbags(run_bag)
    states = joint_states_by_stamp(decoded)
    tf = decoded[TF_TOPIC]
    stamps = [stamp_ns(m.transforms[0].header) for m in tf]
    assert stamps[0] == min(states) == 0
    assert np.all(np.diff(stamps) == TF_PERIOD_NS)
    assert stamps[-1] == max(states) // TF_PERIOD_NS * TF_PERIOD_NS  # every 20 ms of the run
    joints = urdf_joints(robot_description.urdf_path.read_text()).values()
    moving = {(parent, child) for kind, parent, child in joints if kind == "revolute"}
    model, data = nominal_robot.model, nominal_robot.model.createData()
    for stamp, message in zip(stamps, tf):
        assert {stamp_ns(t.header) for t in message.transforms} == {stamp}
        assert {(t.header.frame_id, t.child_frame_id) for t in message.transforms} == moving
        pin.framesForwardKinematics(model, data, states[stamp])
        world = {"base_link": pin.SE3.Identity()}
        for t in message.transforms:  # parents come first: the joints in chain order
            world[t.child_frame_id] = world[t.header.frame_id] * se3(t.transform)
        for link, pose in world.items():
            expected = data.oMf[model.getFrameId(link, pin.BODY)]
            np.testing.assert_allclose(
                pose.homogeneous, expected.homogeneous, atol=FK_TOLERANCE, err_msg=link
            )


@pytest.mark.ros
def test_each_tf_is_logged_right_after_its_joint_state_in_log_time_order(run_bag):
    records = file_records(run_bag)
    log_times = [r[1] for r in records]
    assert log_times == sorted(log_times)
    for i, record in enumerate(records):
        if record[0] == TF_TOPIC:
            previous = records[i - 1]
            assert previous[0] == "/joint_states" and previous[1] == record[1]
            (state_stamp,) = {s for s, _ in read_tf_message(record[4])}
            joint_state = TYPESTORE.deserialize_cdr(previous[4], "sensor_msgs/msg/JointState")
            assert stamp_ns(joint_state.header) == state_stamp


@pytest.mark.ros
def test_metadata_lists_the_robot_topics_with_their_types_and_hashes(run_bag):
    listed = metadata_topics(run_bag)
    counts = {name: 0 for name in listed}  # a topic may be listed with no message (a quiet publisher)
    for topic, *_ in file_records(run_bag):
        counts[topic] = counts.get(topic, 0) + 1
    assert {name: t["message_count"] for name, t in listed.items()} == counts
    assert listed[TF_TOPIC]["topic_metadata"]["type"] == "tf2_msgs/msg/TFMessage"
    assert listed[TF_TOPIC]["topic_metadata"]["type_description_hash"] == TYPESTORE.hash_rihs01(
        "tf2_msgs/msg/TFMessage"
    )
    # rosbags' RIHS01 is the installed packages' own for the types both know
    for type_name in BOTH_KNOW:
        assert TYPESTORE.hash_rihs01(type_name) == type_hash(type_name)
    description_hash = listed[DESCRIPTION_TOPIC]["topic_metadata"]["type_description_hash"]
    assert description_hash == type_hash("std_msgs/msg/String")


@pytest.mark.ros
def test_adding_the_robot_to_a_bag_without_it_gives_what_fjrc_run_records(run_bag, nominal_robot, tmp_path):
    urdf_text = nominal_robot.description.urdf_path.read_text()
    bare = without_robot(run_bag, tmp_path / "bare")
    before = file_records(bare)
    assert not {r[0] for r in before} & set(ROBOT_TOPICS)
    added = add_robot_to_bag(bare, urdf_text, nominal_robot)
    after = file_records(bare)
    tf_count = len(read_with_rosbags(run_bag)[TF_TOPIC])
    assert added == {DESCRIPTION_TOPIC: 1, TF_STATIC_TOPIC: 1, TF_TOPIC: tf_count}
    assert [r for r in after if r[0] not in ROBOT_TOPICS] == before  # every other message untouched
    assert after == file_records(run_bag)
    assert channel_qos(bare) == channel_qos(run_bag)
    assert metadata_topics(bare) == metadata_topics(run_bag)
    assert not [p for p in bare.iterdir() if p.name.startswith(".")]  # no work directory left
    # a bag that has the robot already is left as it is
    content = next(bare.glob("*.mcap")).read_bytes()
    assert add_robot_to_bag(bare, urdf_text, nominal_robot) == {}
    assert next(bare.glob("*.mcap")).read_bytes() == content


@pytest.mark.ros
def test_a_damaged_bag_is_refused_and_left_as_it_is(run_bag, nominal_robot, tmp_path):
    bag = without_robot(run_bag, tmp_path / "damaged")
    (mcap,) = bag.glob("*.mcap")
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size * 3 // 5])  # a recorder killed mid-write
    cut = mcap.read_bytes()
    with pytest.raises(RobotInBagError, match=r"damaged.*finished bag only.*truncated"):
        add_robot_to_bag(bag, nominal_robot.description.urdf_path.read_text(), nominal_robot)
    assert mcap.read_bytes() == cut
    assert sorted(p.name for p in bag.iterdir()) == sorted([mcap.name, "metadata.yaml"])


@pytest.mark.ros
def test_a_bag_with_part_of_the_robot_or_no_joint_states_is_refused(run_bag, nominal_robot, tmp_path):
    urdf_text = nominal_robot.description.urdf_path.read_text()
    partial = tmp_path / "partial"
    with BagWriter(partial) as writer:
        writer.add_topic(TF_TOPIC, "tf2_msgs/msg/TFMessage", [], schema_text="", type_description_hash="x")
        writer.write(TF_TOPIC, b"", 1)
    with pytest.raises(RobotInBagError, match="already holds /tf but not all"):
        add_robot_to_bag(partial, urdf_text, nominal_robot)
    empty = tmp_path / "no_states"
    with BagWriter(empty) as writer:
        writer.add_topic("/clock", "rosgraph_msgs/msg/Clock", [])
    with pytest.raises(RobotInBagError, match="no /joint_states"):
        add_robot_to_bag(empty, urdf_text, nominal_robot)
    with pytest.raises(RobotInBagError, match="does not fit the model"):
        add_robot_to_bag(run_bag, urdf_text.replace('name="joint_6"', 'name="joint_9"'), nominal_robot)


@pytest.mark.ros
def test_fjrc_report_bag_adds_the_robot_when_missing(run_bag, tmp_path, capsys):
    bare = without_robot(run_bag, tmp_path / "bare")
    assert report_main(["--bag", str(bare), "--out", str(tmp_path / "report")]) == 0
    assert f"added {', '.join(ROBOT_TOPICS)}" in capsys.readouterr().out
    assert file_records(bare) == file_records(run_bag)


@pytest.mark.ros
def test_fjrc_replay_plays_the_rest_of_a_bag_with_the_robot(run_bag):
    """tf2_msgs has no Python package here: a publisher of /tf cannot be made, the rest plays."""
    assert not message_type_installed("tf2_msgs/msg/TFMessage")
    assert message_type_installed("std_msgs/msg/String")
    replay = Path(sys.executable).with_name("fjrc-replay")
    result = subprocess.run(
        [str(replay), str(run_bag), "--rate", "50", "--delay", "0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    assert "not replaying /tf, /tf_static: their message types are not installed here" in result.stderr


def foxglove_reader() -> list[str]:
    """The command that runs tests/foxglove_reader/read_bag.mjs, its packages installed first."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if node is None or npm is None:
        pytest.fail(
            "Node.js (node and npm, v20 or newer) is needed to read bags with Foxglove's reading stack "
            "(tests/foxglove_reader): install it, e.g. apt-get install nodejs npm"
        )
    installed = READER / "node_modules" / ".package-lock.json"
    if not installed.is_file() or installed.stat().st_mtime < (READER / "package-lock.json").stat().st_mtime:
        # the exact versions of package-lock.json, from the npm registry
        subprocess.run([npm, "ci", "--no-audit", "--no-fund"], cwd=READER, check=True, timeout=600)
    return [node, str(READER / "read_bag.mjs")]


@pytest.mark.ros
def test_foxglove_reading_stack_decodes_the_robot_as_python_wrote_it(run_bag, robot_description):
    command = foxglove_reader()
    (mcap,) = run_bag.glob("*.mcap")
    result = subprocess.run([*command, str(mcap)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    decoded = json.loads(result.stdout)
    qos = channel_qos(run_bag)
    for topic, type_name in (
        (DESCRIPTION_TOPIC, "std_msgs/msg/String"),
        (TF_STATIC_TOPIC, "tf2_msgs/msg/TFMessage"),
        (TF_TOPIC, "tf2_msgs/msg/TFMessage"),
    ):
        channel = decoded["channels"][topic]
        assert (channel["schema"], channel["schema_encoding"], channel["message_encoding"]) == (
            type_name, "ros2msg", "cdr"
        )
        assert channel["metadata"]["offered_qos_profiles"] == qos[topic]
    (description,) = decoded["messages"][DESCRIPTION_TOPIC]
    assert description["message"]["data"] == robot_description.urdf_path.read_text()
    records = file_records(run_bag)
    written = {topic: [(r[1], r[4]) for r in records if r[0] == topic] for topic in ROBOT_TOPICS}
    for topic in (TF_STATIC_TOPIC, TF_TOPIC):
        assert len(decoded["messages"][topic]) == len(written[topic])
        for read, (log_time, data) in zip(decoded["messages"][topic], written[topic]):
            assert int(read["log_time_ns"]) == log_time and not read["trailing_bytes"]
            # JSON carries each double exactly (shortest round-trip text): equal, not close
            got = [
                (
                    t["header"]["stamp"]["sec"] * 1_000_000_000 + t["header"]["stamp"]["nanosec"],
                    t["header"]["frame_id"],
                    t["child_frame_id"],
                    [t["transform"]["translation"][k] for k in "xyz"],
                    [t["transform"]["rotation"][k] for k in "xyzw"],
                )
                for t in read["message"]["transforms"]
            ]
            expected = [
                (stamp, t.parent, t.child, t.translation_m.tolist(), t.rotation_xyzw.tolist())
                for stamp, t in read_tf_message(data)
            ]
            assert got == expected
