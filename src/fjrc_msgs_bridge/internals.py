"""Controller internals on ``/effort_controller/internals`` as std_msgs/Float64MultiArray.

Self-describing layout, so a bag can be read without this code:
``layout.dim[0]``: label = the signal names joined by commas (e.g. ``e,s,tau_ct,...``),
size = number of signals; ``layout.dim[1]``: label ``joint``, size = number of joints;
``layout.data_offset`` = 1 and ``data[0]`` = the sim time (s) of the state the signals
were computed from; then the signals row by row.

At the control rate the controller writes them with :class:`InternalsEncoder` (serialized
bytes, the same as :func:`internals_msg` gives).
"""

from __future__ import annotations

import array
from collections.abc import Mapping

import numpy as np
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from fjrc_msgs_bridge.errors import MessageRejected
from fjrc_msgs_bridge.serialized import Float64MultiArrayLayout


def internals_msg(stamp_s: float, signals: Mapping[str, np.ndarray]) -> Float64MultiArray:
    names = list(signals)
    values = [np.asarray(signals[name], dtype=float) for name in names]
    n_joints = values[0].size if values else 0
    if values and all(v.shape == (n_joints,) for v in values):
        rows = np.concatenate(values)  # a third of np.vstack's cost for these 1-D rows
    else:
        rows = np.vstack(values)  # as always: stacks, or says why the signals do not stack
        n_joints = rows.shape[1]
    msg = Float64MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(label=",".join(names), size=len(names), stride=len(names) * n_joints),
        MultiArrayDimension(label="joint", size=n_joints, stride=n_joints),
    ]
    msg.layout.data_offset = 1
    # an array.array('d') is taken as it is; a list is checked element by element (67 here)
    data = array.array("d", [float(stamp_s)])
    data.frombytes(rows.tobytes())
    msg.data = data
    return msg


def internals_from_msg(msg: Float64MultiArray) -> tuple[float, dict[str, np.ndarray]]:
    dims = msg.layout.dim
    if len(dims) != 2 or msg.layout.data_offset != 1:
        raise MessageRejected("internals_layout", "expected 2 dimensions and data_offset 1")
    names = dims[0].label.split(",")
    n_signals, n_joints = dims[0].size, dims[1].size
    data = np.asarray(msg.data, dtype=float)
    if len(names) != n_signals or data.size != 1 + n_signals * n_joints:
        raise MessageRejected("internals_layout", f"{data.size} values for {n_signals}x{n_joints} signals")
    rows = data[1:].reshape(n_signals, n_joints)
    return float(data[0]), {name: rows[i].copy() for i, name in enumerate(names)}


class InternalsEncoder:
    """Serialized :func:`internals_msg` messages; one layout per set of signal names and joint
    count (a law keeps its signals, so after the first tick every message takes the fast path).
    Signals that are not one row of joints each take the message path, as they come."""

    def __init__(self) -> None:
        self._layouts: dict[tuple[tuple[str, ...], int], Float64MultiArrayLayout] = {}

    def encode(self, stamp_s: float, signals: Mapping[str, np.ndarray]) -> bytes:
        values = [np.asarray(value, dtype=float) for value in signals.values()]
        n_joints = values[0].size if values else 0
        if not values or any(value.shape != (n_joints,) for value in values):
            return serialize_message(internals_msg(stamp_s, signals))
        key = (tuple(signals), n_joints)
        layout = self._layouts.get(key)
        if layout is None:
            template = internals_msg(stamp_s, signals)
            dims = [(dim.label, dim.size, dim.stride) for dim in template.layout.dim]
            layout = self._layouts[key] = Float64MultiArrayLayout(dims, template.layout.data_offset, len(template.data))
        return layout.fill(np.concatenate([(float(stamp_s),), *values]))
