"""The loop's latency statistics (fjrc_msgs_bridge.runtime.latency) and the scheduling decision
(fjrc_msgs_bridge.runtime.scheduling), without ROS: the rolling 99th percentile against numpy's,
missed periods, the window's roll-over, the drive's command age, the controller's state age."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from fjrc_msgs_bridge.parameters import ParameterError
from fjrc_msgs_bridge.runtime.latency import (
    ArrivalBaseline,
    CommandAge,
    LatencyMonitor,
    StateAge,
    window_periods,
)
from fjrc_msgs_bridge.runtime.scheduling import fifo_priority_for, use_fifo_scheduling, use_normal_scheduling

PERIOD_NS = 1_000_000
PERIOD_S = 1e-3


def numpy_percentile(values, percent: float) -> float:
    """The ceil(percent/100 n)-th smallest value: the monitor's definition."""
    return float(np.percentile(values, percent, method="inverted_cdf"))


@pytest.mark.parametrize(
    "draw",
    [
        lambda rng, n: rng.gamma(2.0, 0.5, n),  # a latency-like tail
        lambda rng, n: rng.uniform(0.0, 12.0, n),
        # mostly on time, a few periods late now and then
        lambda rng, n: np.where(rng.random(n) < 0.03, rng.uniform(1.0, 6.0, n), rng.uniform(0.1, 0.4, n)),
    ],
)
def test_p99_is_numpys_within_half_a_bin_as_the_window_fills_and_rolls(draw):
    rng = np.random.default_rng(7)
    window, resolution = 300, 1.0 / 16.0
    monitor = LatencyMonitor(PERIOD_S, window, resolution_periods=resolution, range_periods=16.0)
    values = draw(rng, 3000)
    # the nearest bin centre is within half a bin of a value, and the binning keeps the order
    bound = resolution / 2 + 1e-12
    for i, value in enumerate(values):
        monitor.record(float(value))
        recent = values[max(0, i + 1 - window) : i + 1]
        assert monitor.count == len(recent)
        assert abs(monitor.p99_periods - numpy_percentile(recent, 99)) <= bound, i
        assert monitor.latest_periods == value
    for percent in (50, 90, 100):
        assert abs(monitor.percentile_periods(percent) - numpy_percentile(values[-window:], percent)) <= bound
    assert monitor.p99_s == pytest.approx(monitor.p99_periods * PERIOD_S, rel=1e-15)


def test_whole_periods_at_a_resolution_of_one_are_exact():
    rng = np.random.default_rng(3)
    monitor = LatencyMonitor(PERIOD_S, 200, resolution_periods=1.0, range_periods=64.0)
    values = rng.integers(0, 9, 1000)
    for i, value in enumerate(values):
        monitor.record(float(value))
        assert monitor.p99_periods == numpy_percentile(values[max(0, i - 199) : i + 1], 99)


def test_the_window_forgets_a_value_once_window_periods_have_come_after_it():
    monitor = LatencyMonitor(PERIOD_S, 100, resolution_periods=1.0)
    for _ in range(150):
        monitor.record(10.0)
    for _ in range(98):
        monitor.record(1.0)
    # 2 of 100 at 10: the 99th smallest is one of them
    assert monitor.p99_periods == 10.0 and monitor.percentile_periods(100) == 10.0
    monitor.record(1.0)  # 1 of 100 at 10: the 99th smallest is a 1
    assert monitor.p99_periods == 1.0 and monitor.percentile_periods(100) == 10.0
    monitor.record(1.0)
    assert monitor.percentile_periods(100) == 1.0 and monitor.count == 100
    assert monitor.total_periods == 250


def test_missed_periods_count_in_the_window_and_leave_with_their_periods():
    monitor = LatencyMonitor(PERIOD_S, 10)
    for missed in (0, 1, 0, 3, 0):
        monitor.record(0.5, missed)
    assert monitor.misses == 4 and monitor.total_misses == 4 and monitor.latest_missed == 0
    for _ in range(6):
        monitor.record(0.5)
    # 11 periods in: the first left (0 missed), the one with 1 is the oldest
    assert monitor.misses == 4
    monitor.record(0.5)
    assert monitor.misses == 3
    monitor.record(0.5)
    monitor.record(0.5, 2)
    assert monitor.misses == 2 and monitor.total_misses == 6 and monitor.latest_missed == 2
    monitor.reset()
    assert monitor.misses == 0 and monitor.count == 0 and math.isnan(monitor.p99_periods)
    assert monitor.total_misses == 6


def test_out_of_range_values_overflow_to_infinity_and_negative_ones_count_as_zero():
    monitor = LatencyMonitor(PERIOD_S, 100, resolution_periods=0.25, range_periods=4.0)
    assert math.isnan(monitor.p99_periods)  # nothing yet
    for _ in range(99):
        monitor.record(-0.3)
    monitor.record(math.inf)
    assert monitor.p99_periods == 0.0 and monitor.percentile_periods(100) == math.inf
    monitor.record(math.nan)
    monitor.record(4.0)  # the range itself overflows
    assert monitor.p99_periods == math.inf
    monitor.record(3.8)  # nearer to the last bin (3.75) than to the range: in that bin
    # 96 zeros, 3.75, 3 overflows
    assert monitor.percentile_periods(96) == 0.0 and monitor.percentile_periods(97) == 3.75
    assert monitor.percentile_periods(98) == math.inf


def test_the_window_parameter_is_checked_naming_the_key():
    assert window_periods(1.0, 1e-3, "latency.window_s", "fjrc_sim") == 1000
    assert window_periods(0.1, 1e-3, "latency.window_s", "fjrc_sim") == 100
    for bad in (0.05, 61.0, math.nan):
        with pytest.raises(ParameterError, match=r"fjrc_sim: 'latency.window_s' must be 100 control periods"):
            window_periods(bad, 1e-3, "latency.window_s", "fjrc_sim")


def test_the_drives_command_age_counts_periods_since_the_state_answered():
    age = CommandAge(PERIOD_NS, window=100)
    assert not age.applied(0, commanded=False)  # nothing counted before the first command
    assert age.age.total_periods == 0
    age.received(answers_ns=1 * PERIOD_NS, latency_s=0.4e-3)
    assert age.applied(1, commanded=True)  # answers the state its period starts from
    assert (age.age.latest_periods, age.age.latest_missed) == (0, 0)
    assert age.figures(1) == pytest.approx((1e-3, 1e-3, 0.0, 0.4e-3, 1.0, 0.0, 0.0), rel=1e-12)
    age.applied(2, commanded=True)  # no fresh command: the same one, a period older
    assert (age.age.latest_periods, age.age.latest_missed) == (1, 1)
    age.received(answers_ns=2 * PERIOD_NS, latency_s=1.3e-3)
    age.applied(3, commanded=True)  # a fresh command a period late
    assert (age.age.latest_periods, age.age.latest_missed) == (1, 0)
    age.applied(4, commanded=False)  # the drives held
    assert age.age.latest_periods == math.inf and age.age.latest_missed == 1
    figures = age.figures(4)
    assert math.isnan(figures[1]) and figures[2] == math.inf and math.isnan(figures[3]) and figures[4] == 0.0
    assert figures[6] == 2.0  # two missed periods in the window
    counters = age.counters()
    assert counters["periods_without_fresh_command"] == 2 and counters["command_age_window_periods"] == 4
    assert counters["command_age_periods_p50"] == 1.0 and counters["command_age_periods_max"] == math.inf
    # the arrival latency, one sample per command: 0.4 and 1.3 periods
    assert age.arrival.count == 2 and abs(age.arrival.p99_periods - 1.3) <= 1.0 / 32.0


def test_the_arrival_baseline_is_the_quickest_of_the_last_one_to_two_blocks():
    baseline = ArrivalBaseline(block=3, period_s=1.0)
    for offset in (5.0, 4.0, 6.0):
        baseline.arrived(offset)
    assert baseline.offset_s == 4.0
    for offset in (4.5, 4.6, 4.7):
        baseline.arrived(offset)
    assert baseline.offset_s == 4.0  # the previous block still counts
    baseline.arrived(4.6)  # a new block starts: the 4.0 block is forgotten
    assert baseline.offset_s == 4.5
    baseline.reset()
    assert baseline.offset_s == math.inf


def test_the_arrival_baseline_starts_again_after_a_step_of_whole_periods():
    baseline = ArrivalBaseline(block=100, period_s=1.0, step_run=3)
    for offset in (0.2, 0.1, 0.3, 0.1):
        baseline.arrived(offset)
    baseline.arrived(1.0)  # 0.9 periods late: one late state is no step
    baseline.arrived(0.2)
    assert baseline.offset_s == 0.1
    for offset in (1.3, 1.15):  # sim time fell a period behind
        baseline.arrived(offset)
        assert baseline.offset_s == 0.1
    baseline.arrived(1.2)  # the third in a row: the step
    assert baseline.offset_s == 1.15
    baseline.arrived(1.1)
    assert baseline.offset_s == 1.1


def test_the_controllers_state_age_counts_from_the_quickest_recent_delivery():
    """Synthetic arrivals: a state sampled at k ms arrives 0.1 ms later on the quickest path, some
    later still, sim time falls a period behind once; its command goes out 0.2 ms after arrival."""
    state_age = StateAge(PERIOD_NS, window=1000)
    wall0 = 5000.0  # s: wall time of stamp 0
    extra = {30: 0.5e-3, 31: 1.4e-3, 60: 2.2e-3}  # s beyond the quickest delivery
    skips = {45: 3}  # stamps jump: states 42 to 44 got no command
    stamp, lag = 0, 0.0
    for tick in range(1, 400):
        stamp += 1 + skips.get(tick, 0)
        if tick == 200:
            lag = 1e-3  # a late tick: from here every state comes a period later in sim time
        arrived = wall0 + stamp * 1e-3 + lag + 0.1e-3 + extra.get(tick, 0.0)
        state_age.ticked(stamp * PERIOD_NS, arrived, arrived + 0.2e-3)
        expected = (extra.get(tick, 0.0) + 0.2e-3) / PERIOD_S
        if tick in (200, 201):  # until the third state a period late: read as late
            expected += 1.0
        # arithmetic on wall times of 5,000 s: a few ulps of 5e3 s, in periods
        assert abs(state_age.age.latest_periods - expected) <= 1e-8, tick
        assert state_age.compute.latest_s == pytest.approx(0.2e-3, abs=1e-11)
        if tick == 31:
            assert state_age.age.latest_missed == 1  # 1.6 periods: late
        if tick == 45:
            assert state_age.figures()[3] == 3.0 and state_age.age.latest_missed == 3
    assert state_age.skipped_total == 3
    assert state_age.age.total_misses == 3 + 1 + 1 + 2  # the skips, ticks 31 and 60, the step's two
    assert state_age.figures()[0] == pytest.approx(stamp * 1e-3, rel=1e-15)
    # a restarted simulator (stamps from 0 again) starts the baseline again
    state_age.ticked(PERIOD_NS, 1.0, 1.0 + 0.2e-3)
    assert state_age.age.latest_periods == pytest.approx(0.2, abs=1e-9)
    assert state_age.figures()[3] == 0.0


@pytest.mark.parametrize(
    "mode, start, realtime, expected",
    [
        ("realtime", 0, 50, 50),
        ("lockstep", 0, 50, 0),
        (None, 0, 50, 0),  # not known yet: as at start
        ("realtime", 0, 0, 0),  # realtime_thread_priority 0: never
        ("realtime", 30, 50, 50),
        ("lockstep", 30, 50, 30),  # thread_priority holds whatever the loop
        ("something_else", 0, 50, 0),
    ],
)
def test_the_priority_follows_the_loop_mode(mode, start, realtime, expected):
    assert fifo_priority_for(mode, start, realtime) == expected


def test_a_refused_fifo_request_says_what_to_configure(monkeypatch):
    def refuse(*_args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    refused = use_fifo_scheduling(50)
    assert refused is not None and "SCHED_FIFO priority 50 refused" in refused
    assert "rtprio" in refused and "/etc/security/limits.conf" in refused and "CAP_SYS_NICE" in refused


def test_normal_scheduling_needs_no_privilege():
    """The test process is under SCHED_OTHER already: asking for it changes nothing."""
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    assert use_normal_scheduling(batch=False) is None
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
