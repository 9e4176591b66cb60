"""std_msgs/Float64MultiArray effort commands (ros2_control forward-command convention)."""

from __future__ import annotations

import numpy as np
from std_msgs.msg import Float64MultiArray

from fjrc_msgs_bridge.errors import MessageRejected


def command_msg(values: np.ndarray) -> Float64MultiArray:
    msg = Float64MultiArray()
    msg.data = values.tolist()
    return msg


def command_from_msg(msg: Float64MultiArray, size: int) -> np.ndarray:
    values = np.asarray(msg.data, dtype=float)
    if values.shape != (size,):
        raise MessageRejected("command_size", f"{values.size} values, expected {size}")
    if not np.all(np.isfinite(values)):
        raise MessageRejected("non_finite", f"command contains {values.tolist()}")
    return values
