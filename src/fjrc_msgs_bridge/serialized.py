"""Fixed-layout messages of the 1 kHz loop, written and read as serialized CDR without rclpy's
per-message conversions.

``Publisher.publish`` accepts a serialized message (``bytes``) and hands it to DDS as it is, and
a subscription created with ``raw=True`` delivers the bytes. Converting a JointState between
bytes and a Python message object costs rclpy about 20 us each way here, more than reading the
numbers out of the bytes. In the loop only stamps and numbers change from one message to the
next: the names, frame and array sizes stay, so every message sits at the same byte offsets.

A :class:`_Layout` walks the CDR encoding (XCDR1, little endian: what rclpy and Fast DDS use for
ROS 2) of one template message and records where its stamp and numbers sit and which bytes are
content (everything else is alignment padding, whose value the encoding leaves undefined: rclpy
leaves whatever was in its buffer there). Every layout checks itself once against rclpy's own
serialization of the same template, so a layout it did not understand fails at construction,
never silently on a message. A writer fills the numbers into a copy of the template; a reader
takes a received message on the fast path only if it has the template's length and content
bytes (same names, frame, sizes, label text), and otherwise returns ``None``: the caller then
deserializes it with rclpy and validates it the ordinary way (fjrc_msgs_bridge.joint_state,
fjrc_msgs_bridge.commands), which also names what is wrong with it.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from fjrc_msgs_bridge.errors import MessageRejected

_NS = 1_000_000_000
_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR, little endian, no options
_HEADER = len(_ENCAPSULATION)  # CDR alignment counts from the end of the encapsulation header


def deserialized(data: bytes, message_type: type):
    """rclpy's message object for ``data``: the path of every message that no layout here reads;
    bytes that are no such message raise ``MessageRejected("malformed", ...)``."""
    try:
        return deserialize_message(data, message_type)
    except Exception as error:  # rclpy raises RMWError, from its private binding module
        raise MessageRejected(
            "malformed", f"{len(data)} bytes that are no {message_type.__name__}: {error}"
        ) from None


class _Layout:
    """Builds a message's CDR bytes field by field, recording content spans and value offsets."""

    def __init__(self) -> None:
        self._buffer = bytearray(_ENCAPSULATION)
        self._content: list[tuple[int, int]] = [(0, 2)]  # representation id; the options may vary

    def _align(self, size: int) -> None:
        self._buffer += bytes(-(len(self._buffer) - _HEADER) % size)

    def _append(self, data: bytes, content: bool = True) -> int:
        offset = len(self._buffer)
        self._buffer += data
        if content:
            self._content.append((offset, len(self._buffer)))
        return offset

    def uint32(self, value: int, content: bool = True) -> int:
        self._align(4)
        return self._append(struct.pack("<I", value), content)

    def string(self, text: str) -> int:
        """Offset of the first character."""
        encoded = text.encode()
        self.uint32(len(encoded) + 1)
        return self._append(encoded + b"\x00")

    def stamp(self) -> int:
        """A builtin_interfaces/Time (int32 sec, uint32 nanosec) whose value varies; its offset."""
        self._align(4)
        return self._append(bytes(8), content=False)

    def doubles(self, count: int) -> int:
        """A float64 sequence of fixed length whose values vary; the offset of its first value."""
        self.uint32(count)
        if count:
            self._align(8)
        return self._append(bytes(8 * count), content=False)

    def finish(self, reference: bytes) -> tuple[bytearray, list[slice]]:
        """The template bytes and content slices, after checking them against rclpy's bytes."""
        spans: list[list[int]] = []
        for start, end in sorted(self._content):
            if spans and spans[-1][1] == start:
                spans[-1][1] = end
            else:
                spans.append([start, end])
        content = [slice(start, end) for start, end in spans]
        if len(reference) != len(self._buffer) or any(reference[s] != self._buffer[s] for s in content):
            raise RuntimeError("the serialized layout differs from rclpy's serialization of the same message")
        return bytearray(reference), content


class _FixedMessage:
    """A template and its content slices: writes copies, recognises messages of the same layout."""

    def __init__(self, buffer: bytearray, content: list[slice]) -> None:
        self._buffer = buffer
        self._content = [(part, bytes(buffer[part])) for part in content]
        self.size = len(buffer)

    def matches(self, data: bytes) -> bool:
        return len(data) == self.size and all(data[part] == expected for part, expected in self._content)

    def _stamp_view(self, offset: int) -> np.ndarray:
        return np.frombuffer(self._buffer, dtype="<u4", count=2, offset=offset)


def _read_stamp_ns(data: bytes, offset: int) -> int | None:
    """The stamp at ``offset`` in ns, or None if it is not a valid sim-time stamp."""
    sec, nanosec = struct.unpack_from("<iI", data, offset)
    if sec < 0 or nanosec >= _NS:
        return None
    return sec * _NS + nanosec


class JointStateLayout(_FixedMessage):
    """sensor_msgs/JointState with fixed names and frame and n positions, velocities, efforts."""

    def __init__(self, joint_names: Sequence[str], frame_id: str = "") -> None:
        n = len(joint_names)
        layout = _Layout()
        self._stamp_offset = layout.stamp()
        layout.string(frame_id)
        layout.uint32(n)
        for name in joint_names:
            layout.string(name)
        offsets = [layout.doubles(n) for _ in range(3)]
        template = JointState()
        template.header.frame_id = frame_id
        template.name = list(joint_names)
        template.position = template.velocity = template.effort = [0.0] * n
        super().__init__(*layout.finish(serialize_message(template)))
        self.joint_names = list(joint_names)
        self.frame_id = frame_id
        self._stamp = self._stamp_view(self._stamp_offset)
        self._fields = [np.frombuffer(self._buffer, dtype="<f8", count=n, offset=o) for o in offsets]
        # the three fields are equally spaced (a count word and padding between): one strided read
        self._first_field, self._field_stride = offsets[0], offsets[1] - offsets[0]
        if offsets[2] - offsets[1] != self._field_stride:
            raise RuntimeError("JointState fields are not equally spaced")
        self._n = n

    def fill(self, stamp_ns: int, position: np.ndarray, velocity: np.ndarray, effort: np.ndarray) -> bytes:
        """The serialized message stamped ``stamp_ns`` (sim time, ns) with the given (n,) arrays."""
        self._stamp[0], self._stamp[1] = divmod(stamp_ns, _NS)
        position_view, velocity_view, effort_view = self._fields
        position_view[:] = position
        velocity_view[:] = velocity
        effort_view[:] = effort
        return bytes(self._buffer)

    def read(self, data: bytes) -> tuple[int, np.ndarray] | None:
        """(stamp ns, (3, n) view of position, velocity, effort in the message's joint order) of a
        message of this layout, or None if it is not one or its stamp is invalid."""
        if not self.matches(data):
            return None
        stamp_ns = _read_stamp_ns(data, self._stamp_offset)
        if stamp_ns is None:
            return None
        values = np.ndarray((3, self._n), dtype="<f8", buffer=data, offset=self._first_field, strides=(self._field_stride, 8))
        return stamp_ns, values


class ClockLayout(_FixedMessage):
    """rosgraph_msgs/Clock."""

    def __init__(self) -> None:
        layout = _Layout()
        offset = layout.stamp()
        super().__init__(*layout.finish(serialize_message(Clock())))
        self._stamp = self._stamp_view(offset)

    def fill(self, stamp_ns: int) -> bytes:
        self._stamp[0], self._stamp[1] = divmod(stamp_ns, _NS)
        return bytes(self._buffer)


class Float64MultiArrayLayout(_FixedMessage):
    """std_msgs/Float64MultiArray with fixed dimensions and ``count`` values; the last
    ``varying_label_digits`` characters of the first dimension's label are a decimal number
    that varies (the stamp a command answers, fjrc_msgs_bridge.commands)."""

    def __init__(
        self, dims: Sequence[tuple[str, int, int]], data_offset: int, count: int, varying_label_digits: int = 0
    ) -> None:
        layout = _Layout()
        layout.uint32(len(dims))
        label_offsets = []
        for label, size, stride in dims:
            label_offsets.append(layout.string(label))
            layout.uint32(size)
            layout.uint32(stride)
        layout.uint32(data_offset)
        values_offset = layout.doubles(count)
        template = Float64MultiArray()
        template.layout.dim = [MultiArrayDimension(label=label, size=size, stride=stride) for label, size, stride in dims]
        template.layout.data_offset = data_offset
        template.data = [0.0] * count
        buffer, content = layout.finish(serialize_message(template))
        self._digits = slice(0, 0)
        if varying_label_digits:
            end = label_offsets[0] + len(dims[0][0].encode())
            self._digits = slice(end - varying_label_digits, end)
            content = _without(content, self._digits)
        super().__init__(buffer, content)
        self._values_offset = values_offset
        self._count = count
        self.values = np.frombuffer(self._buffer, dtype="<f8", count=count, offset=values_offset)

    def fill(self, values: np.ndarray, label_number: int = 0) -> bytes:
        """A copy of the template holding ``values`` (count,) and, if the label varies, the number."""
        if self._digits.stop:
            self._buffer[self._digits] = b"%0*d" % (self._digits.stop - self._digits.start, label_number)
        self.values[:] = values
        return bytes(self._buffer)

    def read(self, data: bytes) -> tuple[np.ndarray, int] | None:
        """(values (count,), the label's number or 0) of a message of this layout, else None."""
        if not self.matches(data):
            return None
        number = 0
        if self._digits.stop:
            digits = data[self._digits]
            if not digits.isdigit():
                return None
            number = int(digits)
        return np.frombuffer(data, dtype="<f8", count=self._count, offset=self._values_offset), number


def _without(content: list[slice], hole: slice) -> list[slice]:
    out = []
    for part in content:
        if part.stop <= hole.start or part.start >= hole.stop:
            out.append(part)
            continue
        if part.start < hole.start:
            out.append(slice(part.start, hole.start))
        if hole.stop < part.stop:
            out.append(slice(hole.stop, part.stop))
    return out
