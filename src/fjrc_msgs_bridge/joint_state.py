"""sensor_msgs/JointState <-> numpy, matched by joint name."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from sensor_msgs.msg import JointState

from fjrc_msgs_bridge.errors import MessageRejected
from fjrc_msgs_bridge.limits import StateBounds
from fjrc_msgs_bridge.stamps import nanoseconds_from_time, time_msg


@dataclass(frozen=True)
class JointSample:
    """One validated JointState, reordered to the receiver's joint order."""

    stamp_ns: int
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray  # empty if the message carried none

    @property
    def stamp_s(self) -> float:
        return self.stamp_ns * 1e-9


def joint_state_msg(
    stamp_s: float,
    names: Sequence[str],
    position: np.ndarray,
    velocity: np.ndarray,
    effort: np.ndarray,
    frame_id: str = "",
) -> JointState:
    msg = JointState()
    msg.header.stamp = time_msg(stamp_s)
    msg.header.frame_id = frame_id
    msg.name = list(names)
    msg.position = position.tolist()
    msg.velocity = velocity.tolist()
    msg.effort = effort.tolist()
    return msg


class JointStateDecoder:
    """Validates JointState messages against a fixed joint list.

    Joint names are matched by name, so a publisher may send them in any order; a
    message missing a joint, naming an unknown or duplicate one, with fields of the
    wrong length or non-finite values, a negative stamp, or (given ``bounds``, in the
    receiver's joint order) implausible magnitudes is rejected as a whole.
    """

    def __init__(
        self, joint_names: Sequence[str], require_effort: bool = False, bounds: StateBounds | None = None
    ) -> None:
        self._names = list(joint_names)
        self._require_effort = require_effort
        self._bounds = bounds
        self._last_names: list[str] | None = None
        self._order: np.ndarray | None = None

    def decode(self, msg: JointState) -> JointSample:
        names = list(msg.name)
        n = len(self._names)
        if names != self._last_names:
            if len(names) != n or len(set(names)) != n:
                raise MessageRejected("joint_names", f"expected the {n} joints {self._names}, got {names}")
            try:
                order = np.array([names.index(joint) for joint in self._names])
            except ValueError:
                raise MessageRejected("joint_names", f"expected joints {self._names}, got {names}") from None
            self._last_names, self._order = names, order
        fields = {"position": msg.position, "velocity": msg.velocity}
        if self._require_effort or len(msg.effort):
            fields["effort"] = msg.effort
        arrays = {}
        for field_name, values in fields.items():
            array = np.asarray(values, dtype=float)
            if array.shape != (n,):
                raise MessageRejected("field_size", f"{field_name} has {array.size} values, expected {n}")
            if not np.all(np.isfinite(array)):
                raise MessageRejected("non_finite", f"{field_name} contains {array.tolist()}")
            arrays[field_name] = array[self._order]
            if self._bounds is not None:
                self._bounds.check(field_name, arrays[field_name])
        return JointSample(
            stamp_ns=nanoseconds_from_time(msg.header.stamp),
            position=arrays["position"],
            velocity=arrays["velocity"],
            effort=arrays.get("effort", np.empty(0)),
        )
