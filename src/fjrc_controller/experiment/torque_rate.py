"""The chattering figure of a run: how much the commanded torque changes from one period to the next.

A module of its own, numpy only, so that the ROS-free closed loop
(:mod:`fjrc_controller.experiment.closed_loop`) and the run metrics read from a bag
(:mod:`fjrc_controller.experiment.metrics`) compute it with one function.
"""

from __future__ import annotations

import numpy as np


def torque_rate_rms_percent(tau_nm: np.ndarray) -> np.ndarray:
    """The chattering figure of a run's commanded torques ``tau_nm`` (M, 6), one row a period: per
    axis, the RMS of the change from one command to the next, tau[k+1] - tau[k], as a percentage
    of that axis's peak |tau| over the run. (6,); 0 for an axis whose torque is 0 throughout, NaN
    for every axis with fewer than two commands. Used by the run metrics (``metrics.json``) and the
    closed loop's summary alike, so both give one figure for one sequence of commands."""
    tau = np.asarray(tau_nm, dtype=float)
    if tau.ndim != 2:
        raise ValueError(f"torques must be (commands, axes), got shape {tau.shape}")
    if tau.shape[0] < 2:
        return np.full(tau.shape[1], np.nan)
    change_rms = np.sqrt(np.mean(np.diff(tau, axis=0) ** 2, axis=0))
    peak = np.abs(tau).max(axis=0)
    return np.divide(100.0 * change_rms, peak, out=np.zeros_like(peak), where=peak > 0.0)
