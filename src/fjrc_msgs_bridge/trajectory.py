"""trajectory_msgs/JointTrajectory <-> SplineReference.

Mapping (documented in the README): ``header.stamp`` is the reference's start time in
sim time (0 = "start on receipt", as joint_trajectory_controller reads it); each point
is a knot of the C4 quintic spline of ``fjrc_controller.reference`` with its position,
velocity and acceleration and ``time_from_start``. The receiver rebuilds the spline
from the positions and times plus the first and last points' velocities and
accelerations, which determines it uniquely, so q_d''' and q_d'''' are exact derivatives
of the reference that was sent.

The rebuilt spline is bit-identical to the sent one when its knot times are whole
nanoseconds of a decimal grid (e.g. whole milliseconds, as the trajectory node plans them):
points carry the knot positions and the end conditions exactly as given to the spline (not
re-evaluated), and times are decoded as ``nanoseconds / 1e9``, the correctly rounded double of
the same rational number the sender's ``ms / 1000`` is.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from fjrc_controller.reference import SplineReference
from fjrc_msgs_bridge.errors import MessageRejected
from fjrc_msgs_bridge.limits import JointLimits, check_reference_limits
from fjrc_msgs_bridge.stamps import duration_msg, nanoseconds_from_time, time_msg


def trajectory_msg(
    reference: SplineReference, joint_names: Sequence[str], start_time_s: float
) -> JointTrajectory:
    msg = JointTrajectory()
    msg.header.stamp = time_msg(start_time_s)
    msg.joint_names = list(joint_names)
    velocities = reference.evaluate(reference.times_s, 1)
    accelerations = reference.evaluate(reference.times_s, 2)
    velocities[0], velocities[-1] = reference.start_velocity, reference.end_velocity
    accelerations[0], accelerations[-1] = reference.start_acceleration, reference.end_acceleration
    for t, position, velocity, acceleration in zip(
        reference.times_s, reference.positions_rad, velocities, accelerations
    ):
        point = JointTrajectoryPoint()
        point.positions = position.tolist()
        point.velocities = velocity.tolist()
        point.accelerations = acceleration.tolist()
        point.time_from_start = duration_msg(float(t))
        msg.points.append(point)
    return msg


def reference_from_msg(
    msg: JointTrajectory, joint_names: Sequence[str], limits: JointLimits | None = None
) -> tuple[float, SplineReference]:
    """Validate a JointTrajectory and return (start time in s, reference in our joint order).

    Every point's positions (and velocities and accelerations, when given) must have one
    finite value per joint; given ``limits``, the rebuilt spline must stay inside the joint
    range and speed limits (``fjrc_msgs_bridge.limits``). Any failure raises
    :class:`MessageRejected`, never another exception.
    """
    names = list(msg.joint_names)
    expected = list(joint_names)
    if sorted(names) != sorted(expected) or len(set(names)) != len(names):
        raise MessageRejected("joint_names", f"expected joints {expected}, got {names}")
    order = [names.index(joint) for joint in expected]
    if len(msg.points) < 6:
        raise MessageRejected("too_few_points", f"{len(msg.points)} points, a quintic spline needs 6")
    n = len(expected)
    times = np.empty(len(msg.points))
    positions = np.empty((len(msg.points), n))
    for i, point in enumerate(msg.points):
        if len(point.positions) != n:
            raise MessageRejected(
                "field_size", f"point {i} has {len(point.positions)} positions, expected {n}"
            )
        for field_name in ("velocities", "accelerations"):
            size = len(getattr(point, field_name))
            if size not in (0, n):
                raise MessageRejected(
                    "field_size", f"point {i} has {size} {field_name}, expected {n} or none"
                )
        times[i] = nanoseconds_from_time(point.time_from_start) / 1e9
        positions[i] = np.asarray(point.positions, dtype=float)[order]
    ends = []
    for i in (0, -1):
        point = msg.points[i]
        for field_name in ("velocities", "accelerations"):
            values = np.asarray(getattr(point, field_name), dtype=float)
            ends.append(values[order] if values.size else np.zeros(n))
    # intermediate velocities and accelerations do not shape the spline, but a message
    # carrying non-finite numbers anywhere is corrupt as a whole
    given = [
        np.asarray(getattr(p, field_name), dtype=float)
        for p in msg.points
        for field_name in ("velocities", "accelerations")
    ]
    if not (np.all(np.isfinite(positions)) and all(np.all(np.isfinite(v)) for v in given)):
        raise MessageRejected("non_finite", "trajectory contains non-finite values")
    if not np.all(np.diff(times) > 0.0):
        raise MessageRejected("time_from_start", "time_from_start must be strictly increasing")
    start_s = nanoseconds_from_time(msg.header.stamp) / 1e9
    # absurd (finite) knots overflow inside the spline: the limit check then rejects the result
    with np.errstate(over="ignore", invalid="ignore"):
        try:
            reference = SplineReference(
                times,
                positions,
                start_velocity=ends[0],
                start_acceleration=ends[1],
                end_velocity=ends[2],
                end_acceleration=ends[3],
            )
        except (ValueError, np.linalg.LinAlgError) as error:
            raise MessageRejected("spline", f"no quintic spline through the points: {error}") from None
        if limits is not None:
            check_reference_limits(reference, limits)
    return start_s, reference
