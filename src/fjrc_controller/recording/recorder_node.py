"""Recorder node: every topic of the run, serialized as received, into a rosbag2 MCAP bag.

Subscriptions are raw (the CDR bytes go to the file untouched). Topics are discovered
on a short wall timer, so topics that appear later (``/rosout`` of a late node, say)
are recorded too; each subscription copies the durability and reliability its
publishers offer, so transient-local topics (the trajectory) arrive even when they
were published before the recorder subscribed. Messages are stamped with the wall
time of receipt, as ``ros2 bag record`` does. The bag is finished when the node is
destroyed: on Ctrl-C, SIGTERM, or the end of the run.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from fjrc_controller.recording.bag_writer import BagWriter, qos_profile_dict
from fjrc_controller.recording.schema import message_class
from fjrc_msgs_bridge.node_params import node_parameters, run_node
from fjrc_sim.config import ParameterReader

# Created by every ROS 2 node; nobody needs it in a run recording.
_IGNORED = frozenset({"/parameter_events"})


class RecorderNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("fjrc_recorder", automatically_declare_parameters_from_overrides=True, **kwargs)
        read = ParameterReader(node_parameters(self), "fjrc_recorder")
        bag_path = Path(read.string("bag_path"))
        self._only = set(read.string_list("topics", default=[]))
        discovery_period_s = read.number("discovery_period_s", positive=True)
        read.reject_unknown(["robot."])
        self.bag = BagWriter(bag_path)
        self._subscribed: dict[str, object] = {}
        self._discover()
        self.create_timer(discovery_period_s, self._discover, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"recording to {self.bag.mcap_path}")

    @property
    def recorded_topics(self) -> list[str]:
        return sorted(self._subscribed)

    def _discover(self) -> None:
        for name, types in self.get_topic_names_and_types():
            if name in self._subscribed or name in _IGNORED or (self._only and name not in self._only):
                continue
            publishers = self.get_publishers_info_by_topic(name)
            if not publishers:
                continue
            reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in publishers)
            latched = all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in publishers)
            qos = QoSProfile(
                depth=1000,
                reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
            )
            self.bag.add_topic(name, types[0], [qos_profile_dict(reliable=reliable, transient_local=latched)])
            self._subscribed[name] = self.create_subscription(
                message_class(types[0]), name, self._writer_for(name), qos, raw=True
            )

    def _writer_for(self, topic: str) -> Callable[[bytes], None]:
        write = self.bag.write

        def on_message(data: bytes) -> None:
            write(topic, data, time.time_ns())

        return on_message

    def destroy_node(self) -> None:
        self.bag.finish()
        counts = ", ".join(f"{name} {count}" for name, count in sorted(self.bag.message_counts.items()))
        self.get_logger().info(f"bag finished: {self.bag.directory} ({counts})")
        super().destroy_node()


def main() -> int:
    return run_node(RecorderNode, ["recorder.yaml"])
