"""The arm's start pose and a small smooth move from it (the reference the fault tests track), and a
push that sets a realtime simulator's arm moving."""

from __future__ import annotations

import numpy as np

from fjrc_controller.trajectory.reference import SplineReference
from fjrc_msgs_bridge.parameters import config_dir, load_parameter_files

MOVE_RAD = np.array([0.05, -0.05, 0.04, 0.0, -0.03, 0.05])


def start_pose() -> np.ndarray:
    """The simulator's configured initial link angles (rad)."""
    return np.asarray(load_parameter_files([config_dir() / "simulator.yaml"], "fjrc_sim")["initial_q_rad"])


def small_move(q0: np.ndarray, dwell_s: float = 0.1, move_s: float = 0.6) -> SplineReference:
    """From rest at ``q0``: a dwell, then a smooth move by MOVE_RAD, at rest at the end; knots on whole ms."""
    times_ms = np.arange(0, round((2 * dwell_s + move_s) * 1000) + 1, 10)
    phase = np.clip((times_ms / 1000.0 - dwell_s) / move_s, 0.0, 1.0)
    smooth = phase**3 * (10 - 15 * phase + 6 * phase**2)
    return SplineReference(times_ms / 1000.0, q0 + smooth[:, None] * MOVE_RAD)


# Nm over gravity per joint: 300 periods of it bring the arm to about 2 rad/s
PUSH_NM = np.array([2000.0, 3000.0, 1500.0, 200.0, 200.0, 100.0])


def push_in_realtime(simulator, periods: int = 300) -> float:
    """``periods`` realtime periods of gravity + :data:`PUSH_NM`, submitted each period from wall
    time 0 in 1 ms steps; returns the wall time after the last."""
    now = 0.0
    for _ in range(periods):
        simulator.submit(simulator.robot.gravity(simulator.state.q) + PUSH_NM, now)
        simulator.advance_realtime(now)
        now += 1e-3
    return now
