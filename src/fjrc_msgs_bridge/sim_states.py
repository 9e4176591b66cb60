"""State and clock messages for a 1 kHz publisher (the simulator), serialized without rclpy.

``Publisher.publish`` accepts a serialized message (``bytes``) and hands it to DDS as it is
(``publish_raw``). For a JointState whose names and frame never change, and for a Clock, only
the stamp and the numbers change from one message to the next, always at the same byte
offsets. Each filler therefore serializes one template message once with rclpy (so the layout,
alignment and encapsulation are rclpy's own), finds where the stamp and the values sit, and per
tick writes the new ones into its buffer through numpy views and returns a copy of it: about
2 us, against about 4 us to refill a message object and 12 us more for rclpy to serialize it
on publish. The bytes are those ``serialize_message`` gives for the same message
(tests/test_bench.py).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

_NS = 1_000_000_000
# stamp fields and doubles that cannot occur in a real template: found by value, unambiguously
_MARK_SEC, _MARK_NANOSEC = 0x5EC0_5EC0, 0x0A5E_C0DE


def _offset_of(buffer: bytes, value: np.ndarray) -> int:
    """Byte offset of the only occurrence of ``value``'s bytes in ``buffer``."""
    pattern = value.tobytes()
    first = buffer.find(pattern)
    if first < 0 or buffer.find(pattern, first + 1) >= 0:
        raise RuntimeError("template layout not found unambiguously in the serialized message")
    return first


class _Template:
    """A serialized message with writable views on its stamp (sec, nanosec)."""

    def __init__(self, template: bytes) -> None:
        self.buffer = bytearray(template)
        stamp = np.array([_MARK_SEC, _MARK_NANOSEC], dtype="<u4")
        self.stamp = np.frombuffer(self.buffer, dtype="<u4", count=2, offset=_offset_of(template, stamp))

    def set_stamp(self, stamp_ns: int) -> None:
        self.stamp[0], self.stamp[1] = divmod(stamp_ns, _NS)


class JointStateFiller:
    """Serialized sensor_msgs/JointState messages for a fixed joint list."""

    def __init__(self, joint_names: Sequence[str], frame_id: str = "") -> None:
        n = len(joint_names)
        marks = [(np.arange(1.0, n + 1.0) + 16.0 * k) * 1.2345e299 for k in range(3)]  # distinct, absurd
        msg = JointState()
        msg.name = list(joint_names)
        msg.header.frame_id = frame_id
        msg.header.stamp.sec, msg.header.stamp.nanosec = _MARK_SEC, _MARK_NANOSEC
        msg.position, msg.velocity, msg.effort = (m.tolist() for m in marks)
        template = serialize_message(msg)
        self._template = _Template(template)
        self._fields = [
            np.frombuffer(self._template.buffer, dtype="<f8", count=n, offset=_offset_of(template, mark))
            for mark in marks
        ]

    def fill(self, stamp_ns: int, position: np.ndarray, velocity: np.ndarray, effort: np.ndarray) -> bytes:
        """The serialized message stamped ``stamp_ns`` (sim time, ns) with the given (n,) arrays."""
        self._template.set_stamp(stamp_ns)
        position_view, velocity_view, effort_view = self._fields
        position_view[:] = position
        velocity_view[:] = velocity
        effort_view[:] = effort
        return bytes(self._template.buffer)


class ClockFiller:
    """Serialized rosgraph_msgs/Clock messages."""

    def __init__(self) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = _MARK_SEC, _MARK_NANOSEC
        self._template = _Template(serialize_message(msg))

    def fill(self, stamp_ns: int) -> bytes:
        self._template.set_stamp(stamp_ns)
        return bytes(self._template.buffer)
