"""sensor_msgs/JointState <-> numpy, matched by joint name.

At the control rate the controller subscribes with ``raw=True`` and hands the bytes to
:meth:`JointStateDecoder.decode_serialized`: a message laid out like the last accepted one (same
names in the same order, same frame, three full fields) is read in place
(fjrc_msgs_bridge.serialized); any other goes through rclpy's deserialization and
:meth:`JointStateDecoder.decode`, with the same checks and the same outcome.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from sensor_msgs.msg import JointState

from fjrc_msgs_bridge.errors import MessageRejected
from fjrc_msgs_bridge.limits import StateBounds
from fjrc_msgs_bridge.serialized import JointStateLayout, deserialized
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
        # the bounds as (position, velocity, effort) x joints rows, for the one-pass check
        self._low = self._high = None
        if bounds is not None:
            self._low = np.array([bounds.position_low_rad, -bounds.speed_rad_per_s, -bounds.effort_nm])
            self._high = np.array([bounds.position_high_rad, bounds.speed_rad_per_s, bounds.effort_nm])
        # finite bounds fail every NaN and inf by themselves (comparisons with NaN are False): the
        # fast path then checks in one pass what the finite check and the bounds check do in two
        self._bounds_reject_non_finite = (
            self._low is not None and bool(np.isfinite(self._low).all() and np.isfinite(self._high).all())
        )
        # the serialized layout of the last accepted message and its joint order
        self._layout: JointStateLayout | None = None
        self._layout_order: np.ndarray | None = None

    def decode_serialized(self, data: bytes) -> JointSample:
        """As :meth:`decode`, from the serialized message (module docstring)."""
        layout = self._layout
        fast = layout.read(data) if layout is not None else None
        if fast is not None:
            stamp_ns, values = fast
            values = values[:, self._layout_order]
            if self._bounds_reject_non_finite:
                good = ((values >= self._low) & (values <= self._high)).all()
            else:
                good = np.isfinite(values).all() and (
                    self._low is None or ((values >= self._low) & (values <= self._high)).all()
                )
            if good:
                return JointSample(stamp_ns=stamp_ns, position=values[0], velocity=values[1], effort=values[2])
        msg = deserialized(data, JointState)
        sample = self.decode(msg)
        if sample.effort.size and (layout is None or not layout.matches(data)):
            try:
                self._layout, self._layout_order = JointStateLayout(list(msg.name), msg.header.frame_id), self._order
            except RuntimeError:  # a layout serialized.py does not know: this publisher stays on the slow path
                self._layout = None
        return sample

    def decode(self, msg: JointState) -> JointSample:
        """The validated sample, or ``MessageRejected`` naming the first failed check.

        The 1 kHz path: a message with the known names and fields of the right length is
        checked in one pass over its (fields, joints) array (finite, within the bounds);
        anything else, or any failure, goes through :meth:`_decode_checked`, which names the
        check and the field exactly as before (and returns the same sample when all pass).
        """
        n = len(self._names)
        position, velocity, effort = msg.position, msg.velocity, msg.effort
        with_effort = self._require_effort or len(effort) > 0
        if (
            msg.name != self._last_names
            or len(position) != n
            or len(velocity) != n
            or (with_effort and len(effort) != n)
        ):
            return self._decode_checked(msg)
        fields = 3 if with_effort else 2
        values = np.array((position, velocity, effort)[:fields])[:, self._order]
        if not np.isfinite(values).all() or (
            self._low is not None
            and not ((values >= self._low[:fields]) & (values <= self._high[:fields])).all()
        ):
            return self._decode_checked(msg)
        return JointSample(
            stamp_ns=nanoseconds_from_time(msg.header.stamp),
            position=values[0],
            velocity=values[1],
            effort=values[2] if with_effort else np.empty(0),
        )

    def _decode_checked(self, msg: JointState) -> JointSample:
        """Field by field, each check with its own rejection (the reference path)."""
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
