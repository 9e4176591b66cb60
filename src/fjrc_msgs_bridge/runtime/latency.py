"""Latency of the control loop, measured once per period where it happens (plain Python, no ROS).

- :class:`LatencyMonitor`: a latency recorded once per period (in control periods): the latest
  value, the 99th percentile over a rolling window of the last periods and the periods counted
  as missed in that window; constant work per period (but for the move of the percentile to
  the next occupied bin), its buffers allocated once. What a supervisor reads:
  :attr:`~LatencyMonitor.latest_periods`, :attr:`~LatencyMonitor.p99_periods` (also
  ``latest_s``, ``p99_s``), :attr:`~LatencyMonitor.misses` (in the window) and ``count``.
- :class:`CommandAge`: at the drive (the simulator's realtime loop), the age of the command in
  force in each period it is applied in (``.age``, a LatencyMonitor): the period's index minus
  the index of the state the command answers; a period without a fresh command is missed; and
  the wall latency of each command's arrival (``.arrival``).
- :class:`StateAge`: at the controller, per tick of a realtime loop, the age of the state when
  its command goes out (``.age``) and the computation time (``.compute``). The stamps are sim
  time and the controller's clock wall time: :class:`ArrivalBaseline` gives when a state would
  have arrived on the quickest recent delivery, and the age counts from there.
- :func:`window_periods`: the window parameter (:data:`WINDOW_KEY`, s) as a whole number of
  periods, checked.
"""

from __future__ import annotations

import math

from fjrc_msgs_bridge.parameters import ParameterError

WINDOW_KEY = "latency.window_s"  # the nodes' parameter of the window, s
P99_RANK = (99, 100)  # the 99th percentile: the ceil(0.99 n)-th smallest of n values
MIN_WINDOW_PERIODS = 100  # fewer, and the 99th percentile of the window is its largest value
MAX_WINDOW_S = 60.0


def window_periods(window_s: float, period_s: float, key: str, source: str) -> int:
    """``window_s`` (parameter ``key`` of ``source``) as a whole number of control periods of
    ``period_s``, from :data:`MIN_WINDOW_PERIODS` periods to :data:`MAX_WINDOW_S`."""
    lowest_s = MIN_WINDOW_PERIODS * period_s
    if not (math.isfinite(window_s) and lowest_s - 1e-12 <= window_s <= MAX_WINDOW_S):
        raise ParameterError(
            f"{source}: '{key}' must be {MIN_WINDOW_PERIODS} control periods ({lowest_s:g} s) to "
            f"{MAX_WINDOW_S:g} s, got {window_s}"
        )
    return max(MIN_WINDOW_PERIODS, round(window_s / period_s))


class LatencyMonitor:
    """A latency recorded once per period, in control periods of ``period_s``.

    Values are counted in bins of ``resolution_periods`` (a value goes to the nearest bin
    centre, so a percentile is within half a bin of the exact one, and whole periods are exact
    at a resolution of 1; a negative value counts as 0); a value nearer to ``range_periods``
    than to the last bin below it, or beyond, or not a number, goes to an overflow bin whose
    value is infinite. The window holds the last ``window`` periods: a
    period recorded pushes the oldest one out. The bin of the 99th percentile is kept as values
    come and go (each moves it to the next occupied bin, usually zero or one bin away), so
    reading it costs nothing.
    """

    def __init__(
        self, period_s: float, window: int, resolution_periods: float = 0.0625, range_periods: float = 16.0
    ) -> None:
        if window < 1 or not resolution_periods > 0.0 or not range_periods > resolution_periods:
            raise ValueError(f"window {window}, bins of {resolution_periods} up to {range_periods}")
        self.period_s = period_s
        self.window = window
        self.resolution_periods = resolution_periods
        self._per_bin = 1.0 / resolution_periods
        self._overflow = round(range_periods / resolution_periods)  # the bin centred on the range
        self._bins = [0] * (self._overflow + 1)
        self._ring_bins = [0] * window
        self._ring_missed = [0] * window
        self._head = 0  # the slot the next period goes to
        self._count = 0  # periods in the window
        self._p99_bin = 0
        self._below = 0  # values in the bins below the p99 bin
        self.latest_periods = math.nan
        self.latest_missed = 0
        self.misses = 0  # periods counted as missed in the window
        self.total_misses = 0
        self.total_periods = 0

    def _bin(self, periods: float) -> int:
        if periods <= 0.0:
            return 0
        index = periods * self._per_bin + 0.5
        return int(index) if index < self._overflow else self._overflow  # NaN: the overflow

    def record(self, periods: float, missed: int = 0) -> None:
        """One period's latency (control periods; ``inf``: none usable) and how many periods
        ``missed`` it stands for (0 if on time)."""
        bins = self._bins
        slot = self._head
        if self._count == self.window:
            old = self._ring_bins[slot]
            bins[old] -= 1
            if old < self._p99_bin:
                self._below -= 1
            self.misses -= self._ring_missed[slot]
        else:
            self._count += 1
        new = self._bin(periods)
        bins[new] += 1
        if new < self._p99_bin:
            self._below += 1
        self._ring_bins[slot] = new
        self._ring_missed[slot] = missed
        self._head = slot + 1 if slot + 1 < self.window else 0
        self.misses += missed
        self.total_misses += missed
        self.total_periods += 1
        self.latest_periods = periods
        self.latest_missed = missed
        # the p99 bin again: below < rank <= below + bins[p99 bin]
        rank = (P99_RANK[0] * self._count + P99_RANK[1] - 1) // P99_RANK[1]
        b, below = self._p99_bin, self._below
        while below + bins[b] < rank:
            below += bins[b]
            b += 1
        while below >= rank:
            b -= 1
            below -= bins[b]
        self._p99_bin, self._below = b, below

    def _value(self, index: int) -> float:
        return math.inf if index == self._overflow else index * self.resolution_periods

    @property
    def count(self) -> int:
        """Periods in the window (the window's length once full)."""
        return self._count

    @property
    def p99_periods(self) -> float:
        """The 99th percentile of the window (NaN while it is empty, ``inf`` in the overflow)."""
        return self._value(self._p99_bin) if self._count else math.nan

    @property
    def p99_s(self) -> float:
        return self.p99_periods * self.period_s

    @property
    def latest_s(self) -> float:
        return self.latest_periods * self.period_s

    def percentile_periods(self, percent: float) -> float:
        """Any percentile of the window, the ceil(percent/100 n)-th smallest value (for the
        diagnostics: this one scans the bins)."""
        if not self._count:
            return math.nan
        rank = max(1, math.ceil(percent / 100.0 * self._count - 1e-9))
        seen = 0
        for index, count in enumerate(self._bins):
            seen += count
            if seen >= rank:
                return self._value(index)
        return math.inf

    def reset(self) -> None:
        """Empty the window (the totals stay)."""
        self._bins = [0] * len(self._bins)
        self._head = self._count = self._p99_bin = self._below = self.misses = self.latest_missed = 0
        self.latest_periods = math.nan


# /fjrc_sim/command_latency, one message per realtime period (fjrc_msgs_bridge.scalars)
COMMAND_AGE_FIGURES = (
    "stamp_s",  # sim time of the period's start: the state the command is applied to
    "answers_stamp_s",  # the state the command in force answers (NaN: the drives held)
    "age_periods",  # the difference, in periods (inf: held)
    "arrival_latency_s",  # wall time from that state's publication to the command's arrival
    "fresh",  # 1: a command arrived since the previous period; 0: a missed period
    "age_p99_periods",  # over the window
    "missed_periods",  # in the window
)
# /effort_controller/latency, one message per tick of the controller in a realtime loop
STATE_AGE_FIGURES = (
    "stamp_s",  # the state's
    "state_age_periods",  # when its command went out, from the quickest recent delivery
    "compute_s",  # wall time from the state's arrival to its command's publication
    "skipped_states",  # states since the previous tick that got no command
    "state_age_p99_periods",  # over the window
    "missed_periods",  # in the window: skipped states and late answers
)


class CommandAge:
    """At the drive: the age of the command in force in each period of a realtime loop.

    :meth:`received` takes a command as it arrives (the stamp of the state it answers, the wall
    latency from that state's publication to its arrival); :meth:`applied` is called once per
    period with the period's index (the step count before it: the index of the state it starts
    from) and whether the drives applied the command (False: they held). The age of a command
    applied in period k that answers the state of period j is k - j periods (0: it answers the
    state the period starts from, as in lockstep); a held period has no usable command (age
    ``inf``). A period is missed when no command arrived since the previous one (the one in
    force is older by another period) or the drives held. Nothing is counted before the first
    command.
    """

    def __init__(self, period_ns: int, window: int) -> None:
        self._period_ns = period_ns
        self.age = LatencyMonitor(period_ns * 1e-9, window, resolution_periods=1.0, range_periods=64.0)
        # commands' arrival latency (wall), one sample per command received
        self.arrival = LatencyMonitor(period_ns * 1e-9, window)
        self.answers_ns = -1  # the stamp the command in force answers (-1: none yet)
        self.arrival_latency_s = math.nan  # that command's
        self.fresh = False  # a command arrived since the last period
        self.commanded = False  # the drives applied the command in the last period recorded

    def received(self, answers_ns: int, latency_s: float) -> None:
        self.answers_ns = answers_ns
        self.arrival_latency_s = latency_s
        self.fresh = True
        self.arrival.record(latency_s / self.age.period_s)

    def applied(self, period_index: int, commanded: bool) -> bool:
        """Record one period; False (nothing recorded) before the first command."""
        if self.answers_ns < 0:
            return False
        self.commanded = commanded
        age = (period_index - self.answers_ns // self._period_ns) if commanded else math.inf
        self.age.record(age, 0 if self.fresh and commanded else 1)
        self.fresh = False
        return True

    def figures(self, period_index: int) -> tuple[float, ...]:
        """The period just recorded, as :data:`COMMAND_AGE_FIGURES` name them."""
        age = self.age
        answers_s = self.answers_ns * 1e-9 if self.commanded else math.nan
        return (
            period_index * self._period_ns * 1e-9,
            answers_s,
            age.latest_periods,
            self.arrival_latency_s if self.commanded else math.nan,
            float(age.latest_missed == 0),
            age.p99_periods,
            float(age.misses),
        )

    def counters(self) -> dict[str, float]:
        """The window's figures and the totals, for /diagnostics."""
        age = self.age
        return {
            "command_age_periods": age.latest_periods,
            "command_age_periods_p50": age.percentile_periods(50),
            "command_age_periods_p99": age.p99_periods,
            "command_age_periods_max": age.percentile_periods(100),
            "command_age_window_periods": age.count,
            "periods_without_fresh_command": age.misses,
            "periods_without_fresh_command_total": age.total_misses,
            "command_arrival_us_p99_window": self.arrival.p99_s * 1e6,
        }


class ArrivalBaseline:
    """The smallest ``arrival wall time - stamp`` (s) of the last ``block`` to ``2 block``
    states: when a state would have arrived on the quickest recent delivery is its stamp plus
    :attr:`offset_s`. O(1) per state.

    In a realtime loop the stamps (sim time) keep a fixed distance to wall time, but for the
    ticks the simulator skips when it falls a period or more behind (a ROS timer keeps its grid):
    from then on every state arrives whole periods later in sim time. ``step_run`` states in a
    row at least 3/4 of a period (``period_s``) above the baseline are such a step: the baseline
    starts again from them. A delivery that late without a state skipped after it is rare (a
    controller that far behind takes the next state instead); the first ``step_run - 1`` states
    after a step read late.
    """

    STEP_FRACTION = 0.75

    def __init__(self, block: int, period_s: float, step_run: int = 3) -> None:
        self._block = block
        self._step_s = self.STEP_FRACTION * period_s
        self._step_run = step_run
        self.reset()

    def arrived(self, offset_s: float) -> None:
        if offset_s >= min(self._current, self._previous) + self._step_s:
            self._run += 1
            self._run_min = min(self._run_min, offset_s)
            if self._run == self._step_run:
                self._previous, self._current, self._in_block = math.inf, self._run_min, self._run
                self._run, self._run_min = 0, math.inf
                return
        else:
            self._run, self._run_min = 0, math.inf
        if self._in_block == self._block:
            self._previous, self._current, self._in_block = self._current, math.inf, 0
        self._in_block += 1
        if offset_s < self._current:
            self._current = offset_s

    @property
    def offset_s(self) -> float:
        return min(self._current, self._previous)

    def reset(self) -> None:
        self._in_block, self._current, self._previous = 0, math.inf, math.inf
        self._run, self._run_min = 0, math.inf


class StateAge:
    """At the controller: per tick of a realtime loop, the age of the state when its command
    goes out, from when the state would have arrived on the quickest recent delivery
    (:class:`ArrivalBaseline`: the pairing of its two messages, queueing and computation beyond
    that delivery; a delay every state has is not seen), the computation time (arrival of the
    state to its command's publication), and missed periods: states skipped between two ticks (a
    controller behind takes the newest) and late answers (a command out a period or more after
    the quickest delivery cannot reach the drives for the period the state starts). Sim time
    falling behind wall time (ticks the simulator skipped) reads as late for two states (see
    :class:`ArrivalBaseline`). A stamp earlier than the last one (a restarted simulator) starts
    the baseline again.
    """

    BASELINE_BLOCK = 100  # states: the quickest delivery among the last 100 to 200

    def __init__(self, period_ns: int, window: int) -> None:
        self._period_ns = period_ns
        self._period_s = period_ns * 1e-9
        self.age = LatencyMonitor(self._period_s, window)
        # finer bins: a computation takes a fraction of a period
        self.compute = LatencyMonitor(self._period_s, window, resolution_periods=2.0**-8, range_periods=4.0)
        self.baseline = ArrivalBaseline(self.BASELINE_BLOCK, self._period_s)
        self.skipped_total = 0
        self._last_ns = -1
        self._skipped = 0

    def ticked(self, stamp_ns: int, arrived_s: float, sent_s: float) -> None:
        """A command sent at wall time ``sent_s`` for the state ``stamp_ns`` that arrived at ``arrived_s``."""
        skipped = 0
        if stamp_ns <= self._last_ns:
            self.baseline.reset()
        elif self._last_ns >= 0:
            skipped = max(0, (stamp_ns - self._last_ns) // self._period_ns - 1)
        self._last_ns = stamp_ns
        self._skipped = skipped
        self.skipped_total += skipped
        stamp_s = stamp_ns * 1e-9
        self.baseline.arrived(arrived_s - stamp_s)
        age = (sent_s - stamp_s - self.baseline.offset_s) / self._period_s
        self.compute.record((sent_s - arrived_s) / self._period_s)
        self.age.record(age, skipped + (age >= 1.0))

    def figures(self) -> tuple[float, ...]:
        """The tick just recorded, as :data:`STATE_AGE_FIGURES` name them."""
        return (
            self._last_ns * 1e-9,
            self.age.latest_periods,
            self.compute.latest_s,
            float(self._skipped),
            self.age.p99_periods,
            float(self.age.misses),
        )

    def counters(self) -> dict[str, float]:
        """The window's figures and the totals, for /diagnostics."""
        age, compute = self.age, self.compute
        return {
            "state_age_periods": age.latest_periods,
            "state_age_periods_p50": age.percentile_periods(50),
            "state_age_periods_p99": age.p99_periods,
            "state_age_periods_max": age.percentile_periods(100),
            "compute_us_p99": compute.p99_s * 1e6,
            "compute_us_max": compute.percentile_periods(100) * self._period_s * 1e6,
            "latency_window_ticks": age.count,
            "missed_periods": age.misses,
            "missed_periods_total": age.total_misses,
            "skipped_states_total": self.skipped_total,
        }
