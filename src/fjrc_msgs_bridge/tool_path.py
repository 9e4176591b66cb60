"""nav_msgs/Path <-> the desired tool path, sampled in time.

Mapping: ``header.stamp`` is the reference's start time in sim time (the same stamp as the
JointTrajectory's), ``header.frame_id`` the base frame; each pose is the desired tool frame at
sim time ``pose.header.stamp`` = start + t (position in m, orientation as a unit quaternion).
Viewers draw it; recordings keep it so metrics can compare the tool's path with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path

from fjrc_msgs_bridge.errors import MessageRejected
from fjrc_msgs_bridge.stamps import nanoseconds_from_seconds, nanoseconds_from_time, time_msg


@dataclass(frozen=True)
class ToolPathSamples:
    """A decoded tool path: times since start (N,) s, positions (N, 3) m, quaternions (N, 4) x y z w."""

    start_time_s: float
    frame_id: str
    times_s: np.ndarray
    positions_m: np.ndarray
    orientations_xyzw: np.ndarray


def tool_path_msg(
    start_time_s: float,
    times_s: np.ndarray,
    positions_m: np.ndarray,
    orientation_xyzw: np.ndarray,
    frame_id: str,
) -> Path:
    """Path of the tool at ``times_s`` (N,) s after ``start_time_s``: positions (N, 3), one orientation (4,)
    as x, y, z, w."""
    positions_m = np.asarray(positions_m, dtype=float)
    times_s = np.asarray(times_s, dtype=float)
    if positions_m.shape != (times_s.size, 3):
        raise ValueError(f"positions must be ({times_s.size}, 3), got {positions_m.shape}")
    x, y, z, w = (float(c) for c in orientation_xyzw)
    start_ns = nanoseconds_from_seconds(start_time_s)
    msg = Path()
    msg.header.stamp = time_msg(start_time_s)
    msg.header.frame_id = frame_id
    for t, position in zip(times_s, positions_m):
        pose = PoseStamped()
        # Integer nanoseconds, so start + t is exact whatever the start.
        pose_ns = start_ns + nanoseconds_from_seconds(float(t))
        pose.header.stamp.sec, pose.header.stamp.nanosec = divmod(pose_ns, 1_000_000_000)
        pose.header.frame_id = frame_id
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (float(c) for c in position)
        pose.pose.orientation.x, pose.pose.orientation.y = x, y
        pose.pose.orientation.z, pose.pose.orientation.w = z, w
        msg.poses.append(pose)
    return msg


def tool_path_from_msg(msg: Path) -> ToolPathSamples:
    """Validate a tool Path: at least one pose, stamps not before the start and rising, finite values."""
    if not msg.poses:
        raise MessageRejected("empty", "the tool path has no poses")
    start_ns = nanoseconds_from_time(msg.header.stamp)
    stamps_ns = np.array([nanoseconds_from_time(p.header.stamp) for p in msg.poses], dtype=np.int64)
    if stamps_ns[0] < start_ns or np.any(np.diff(stamps_ns) <= 0):
        raise MessageRejected("stamps", "pose stamps must start at or after header.stamp and rise strictly")
    positions = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in msg.poses])
    orientations = np.array(
        [
            [p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w]
            for p in msg.poses
        ]
    )
    if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(orientations))):
        raise MessageRejected("non_finite", "the tool path contains non-finite values")
    return ToolPathSamples(
        start_time_s=start_ns * 1e-9,
        frame_id=msg.header.frame_id,
        times_s=(stamps_ns - start_ns) * 1e-9,
        positions_m=positions,
        orientations_xyzw=orientations,
    )
