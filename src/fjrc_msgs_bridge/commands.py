"""std_msgs/Float64MultiArray effort commands (ros2_control forward-command convention).

``data`` holds one torque per joint (Nm). The fjrc controller also says which state a command
answers: ``layout.dim[0].label`` is ``answers_stamp_ns:<stamp of the state, ns>``. ros2_control's
forward command controller ignores the layout; the simulator uses it in lockstep to apply exactly
one command per state it published: a late or re-sent answer to a state it has already advanced
past is dropped. A command without the label is applied as it comes.
"""

from __future__ import annotations

import numpy as np
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from fjrc_msgs_bridge.errors import MessageRejected

ANSWERS_PREFIX = "answers_stamp_ns:"


def command_msg(values: np.ndarray, answers_stamp_ns: int | None = None) -> Float64MultiArray:
    msg = Float64MultiArray()
    msg.data = values.tolist()
    if answers_stamp_ns is not None:
        msg.layout.dim = [
            MultiArrayDimension(
                label=f"{ANSWERS_PREFIX}{answers_stamp_ns}", size=len(values), stride=len(values)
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
