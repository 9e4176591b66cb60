"""trajectory_msgs/JointTrajectory <-> SplineReference.

Mapping (documented in the README): ``header.stamp`` is the reference's start time in
sim time (0 = "start on receipt", as joint_trajectory_controller reads it); each point
is a knot of the C4 quintic spline of ``fjrc_controller.reference`` with its position,
velocity and acceleration and ``time_from_start``. The receiver rebuilds the spline
from the positions and times plus the first and last points' velocities and
accelerations, which determines it uniquely, so q_d''' and q_d'''' are exact derivatives
of the reference that was sent.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from fjrc_controller.reference import SplineReference
from fjrc_msgs_bridge.errors import MessageRejected
from fjrc_msgs_bridge.stamps import duration_msg, nanoseconds_from_time, seconds_from_time, time_msg


def trajectory_msg(reference: SplineReference, joint_names: Sequence[str], start_time_s: float) -> JointTrajectory:
    msg = JointTrajectory()
    msg.header.stamp = time_msg(start_time_s)
    msg.joint_names = list(joint_names)
    for t in reference.times_s:
        sample = reference.sample_inside(float(t))
        point = JointTrajectoryPoint()
        point.positions = sample.q.tolist()
        point.velocities = sample.qd.tolist()
        point.accelerations = sample.qdd.tolist()
        point.time_from_start = duration_msg(float(t))
        msg.points.append(point)
    return msg


def reference_from_msg(msg: JointTrajectory, joint_names: Sequence[str]) -> tuple[float, SplineReference]:
    """Validate a JointTrajectory and return (start time in s, reference in our joint order)."""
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
            raise MessageRejected("field_size", f"point {i} has {len(point.positions)} positions, expected {n}")
        times[i] = seconds_from_time(point.time_from_start)
        positions[i] = np.asarray(point.positions, dtype=float)[order]
    ends = []
    for i in (0, -1):
        point = msg.points[i]
        for field_name in ("velocities", "accelerations"):
            values = np.asarray(getattr(point, field_name), dtype=float)
            if values.size == 0:
                values = np.zeros(n)
            elif values.shape != (n,):
                raise MessageRejected("field_size", f"point {i} has {values.size} {field_name}, expected {n}")
            ends.append(values[order])
    if not (np.all(np.isfinite(positions)) and all(np.all(np.isfinite(v)) for v in ends)):
        raise MessageRejected("non_finite", "trajectory contains non-finite values")
    if not np.all(np.diff(times) > 0.0):
        raise MessageRejected("time_from_start", "time_from_start must be strictly increasing")
    reference = SplineReference(
        times,
        positions,
        start_velocity=ends[0],
        start_acceleration=ends[1],
        end_velocity=ends[2],
        end_acceleration=ends[3],
    )
    return nanoseconds_from_time(msg.header.stamp) * 1e-9, reference
