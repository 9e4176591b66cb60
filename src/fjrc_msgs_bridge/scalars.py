"""Named figures, one message per period, as std_msgs/Float64MultiArray (the loop's latency:
``/fjrc_sim/command_latency``, ``/effort_controller/latency``).

Self-describing, as the internals (``fjrc_msgs_bridge.internals``), so a bag can be read without
this code: ``layout.dim[0]``: label = the figures' names joined by commas, size = stride = their
number; ``layout.data_offset`` = 0; ``data`` = the values in that order. A std_msgs type because
ros2_control's controllers exchange Float64MultiArray and the project builds no message package;
/diagnostics (key-value strings) carries the rolling figures once per diagnostics period, not
the per-period ones.

At the control rate the nodes write them with :class:`ScalarsEncoder` (serialized bytes, the
same as :func:`scalars_msg` gives).
"""

from __future__ import annotations

from collections.abc import Sequence

from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from fjrc_msgs_bridge.errors import MessageRejected
from fjrc_msgs_bridge.serialized import Float64MultiArrayLayout


def scalars_msg(names: Sequence[str], values: Sequence[float]) -> Float64MultiArray:
    if len(names) != len(values):
        raise ValueError(f"{len(values)} values for {len(names)} names")
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=",".join(names), size=len(names), stride=len(names))]
    msg.data = [float(v) for v in values]
    return msg


def scalars_from_msg(msg: Float64MultiArray) -> dict[str, float]:
    dims = msg.layout.dim
    if len(dims) != 1 or msg.layout.data_offset != 0:
        raise MessageRejected("scalars_layout", "expected 1 dimension and data_offset 0")
    names = dims[0].label.split(",")
    if len(names) != dims[0].size or len(msg.data) != dims[0].size:
        raise MessageRejected("scalars_layout", f"{len(msg.data)} values for {dims[0].size} names {names}")
    return {name: float(value) for name, value in zip(names, msg.data)}


class ScalarsEncoder:
    """Serialized :func:`scalars_msg` messages of the figures ``names``."""

    def __init__(self, names: Sequence[str]) -> None:
        if not names or any("," in name for name in names):
            raise ValueError(f"figure names must be given and hold no comma: {list(names)}")
        self.names = tuple(names)
        self._layout = Float64MultiArrayLayout([(",".join(names), len(names), len(names))], 0, len(names))

    def encode(self, values: Sequence[float]) -> bytes:
        """The message of ``values``, one per name, in the names' order."""
        return self._layout.fill(values)
