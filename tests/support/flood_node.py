"""A node that floods /joint_states and /motor_states with malformed messages as fast as it can.

    python tests/support/flood_node.py SECONDS

Alternates messages with too few joints, unknown names and NaN positions (each rejected by the
controller's decoder), publishing from a 0-period timer until SECONDS of wall time have passed,
then ends the node. It prints how many it sent.
"""

from __future__ import annotations

import math
import sys
import time

from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState

from fjrc_msgs_bridge.runtime.node import StopRequest, run_node

NAMES = [f"joint_{i}" for i in range(1, 7)]


def malformed(k: int) -> JointState:
    msg = JointState()
    kind = k % 3
    if kind == 0:  # too few joints
        msg.name, msg.position, msg.velocity = NAMES[:3], [0.0] * 3, [0.0] * 3
    elif kind == 1:  # names nobody knows
        msg.name = [f"wrist_{i}" for i in range(6)]
        msg.position, msg.velocity, msg.effort = [0.0] * 6, [0.0] * 6, [0.0] * 6
    else:  # not a number
        msg.name = NAMES
        msg.position, msg.velocity, msg.effort = [math.nan] * 6, [0.0] * 6, [0.0] * 6
    return msg


def main() -> int:
    seconds = float(sys.argv[1])

    class FloodNode(Node):
        def __init__(self) -> None:
            super().__init__("fjrc_flood")
            qos = QoSProfile(depth=10)
            topics = ("/joint_states", "/motor_states")
            self._publishers = [self.create_publisher(JointState, topic, qos) for topic in topics]
            self.stop_request = StopRequest()
            self.sent = 0
            self._end = time.monotonic() + seconds
            self.create_timer(0.0, self._flood)

        def _flood(self) -> None:
            if time.monotonic() > self._end:
                if self.stop_request.requested is None:
                    self.get_logger().info(f"sent {self.sent}")
                    self.stop_request.request(0, f"sent {self.sent}")
                return
            for _ in range(50):
                for publisher in self._publishers:
                    publisher.publish(malformed(self.sent))
                    self.sent += 1

    # recorder.yaml: run_node needs a node's parameter file; this node reads none of it
    return run_node(FloodNode, ["recorder.yaml"], [sys.argv[0]])


if __name__ == "__main__":
    sys.exit(main())
