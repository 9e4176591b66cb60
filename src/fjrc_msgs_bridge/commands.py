"""std_msgs/Float64MultiArray effort commands (ros2_control forward-command convention).

``data`` holds one torque per joint (Nm). The fjrc controller also says which state a command
answers: ``layout.dim[0].label`` is ``answers_stamp_ns:<stamp of the state, ns>``, the stamp
written with 19 digits (leading zeros: every command has the same length). ros2_control's
forward command controller ignores the layout; the simulator uses it in lockstep to apply exactly
one command per state it published: a late or re-sent answer to a state it has already advanced
past is dropped. A command without the label is applied as it comes.

At the control rate the controller writes its commands with :class:`CommandEncoder` and the
simulator reads them with :class:`CommandDecoder` (serialized bytes, fjrc_msgs_bridge.serialized);
both give and take exactly what :func:`command_msg` and :func:`command_from_msg` do.
"""

from __future__ import annotations

import numpy as np
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from fjrc_msgs_bridge.errors import MessageRejected
from fjrc_msgs_bridge.serialized import Float64MultiArrayLayout, deserialized

ANSWERS_PREFIX = "answers_stamp_ns:"
STAMP_DIGITS = 19  # int64 nanoseconds


def command_msg(values: np.ndarray, answers_stamp_ns: int | None = None) -> Float64MultiArray:
    msg = Float64MultiArray()
    msg.data = values.tolist()
    if answers_stamp_ns is not None:
        msg.layout.dim = [
            MultiArrayDimension(
                label=f"{ANSWERS_PREFIX}{answers_stamp_ns:0{STAMP_DIGITS}d}", size=len(values), stride=len(values)
            )
        ]
    return msg


def command_from_msg(msg: Float64MultiArray, size: int) -> np.ndarray:
    values = np.asarray(msg.data, dtype=float)
    if values.shape != (size,):
        raise MessageRejected("command_size", f"{values.size} values, expected {size}")
    if not np.isfinite(values).all():
        raise MessageRejected("non_finite", f"command contains {values.tolist()}")
    return values


def answered_stamp_ns(msg: Float64MultiArray) -> int | None:
    """The stamp (ns) of the state the command answers, or None if it does not say."""
    if not msg.layout.dim or not msg.layout.dim[0].label.startswith(ANSWERS_PREFIX):
        return None
    text = msg.layout.dim[0].label[len(ANSWERS_PREFIX) :]
    if not text.isdigit():
        raise MessageRejected("command_stamp", f"layout label {msg.layout.dim[0].label!r} is not a stamp")
    return int(text)


def _command_layout(size: int) -> Float64MultiArrayLayout:
    return Float64MultiArrayLayout([(ANSWERS_PREFIX + "0" * STAMP_DIGITS, size, size)], 0, size, STAMP_DIGITS)


class CommandEncoder:
    """Serialized :func:`command_msg` messages of ``size`` torques."""

    def __init__(self, size: int) -> None:
        self._layout = _command_layout(size)

    def encode(self, values: np.ndarray, answers_stamp_ns: int) -> bytes:
        return self._layout.fill(values, answers_stamp_ns)


class CommandDecoder:
    """Serialized commands -> (torques (size,), stamp answered in ns or None), validated as
    :func:`command_from_msg` and :func:`answered_stamp_ns` do; a command of another layout
    (no label, a label of other digits, another publisher's) takes rclpy's deserialization."""

    def __init__(self, size: int) -> None:
        self._size = size
        self._layout = _command_layout(size)

    def decode(self, data: bytes) -> tuple[np.ndarray, int | None]:
        fast = self._layout.read(data)
        if fast is not None and np.isfinite(fast[0]).all():
            return fast[0].copy(), fast[1]
        msg = deserialized(data, Float64MultiArray)
        return command_from_msg(msg, self._size), answered_stamp_ns(msg)
