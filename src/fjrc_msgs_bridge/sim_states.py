"""Preallocated state and clock messages for a 1 kHz publisher (the simulator).

rclpy serialises a message during ``publish()``, so one message object per topic can be
refilled and published again: names and frame are set once, each tick only writes the
stamp and the three arrays.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

_NS = 1_000_000_000


class JointStateFiller:
    """One reusable sensor_msgs/JointState for a fixed joint list."""

    def __init__(self, joint_names: Sequence[str], frame_id: str = "") -> None:
        self.msg = JointState()
        self.msg.name = list(joint_names)
        self.msg.header.frame_id = frame_id

    def fill(
        self, stamp_ns: int, position: np.ndarray, velocity: np.ndarray, effort: np.ndarray
    ) -> JointState:
        """The message stamped ``stamp_ns`` (sim time, ns) with the given (n,) arrays."""
        stamp = self.msg.header.stamp
        stamp.sec, stamp.nanosec = divmod(stamp_ns, _NS)
        self.msg.position = position.tolist()
        self.msg.velocity = velocity.tolist()
        self.msg.effort = effort.tolist()
        return self.msg


class ClockFiller:
    """One reusable rosgraph_msgs/Clock."""

    def __init__(self) -> None:
        self.msg = Clock()

    def fill(self, stamp_ns: int) -> Clock:
        self.msg.clock.sec, self.msg.clock.nanosec = divmod(stamp_ns, _NS)
        return self.msg
