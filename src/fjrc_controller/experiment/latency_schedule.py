"""When the commands of the ROS-free loop reach the drives: a realtime loop's latency, seeded.

The realtime loop of :mod:`fjrc_controller.experiment.closed_loop` runs on a synthetic clock equal
to sim time, one tick per control period: at tick k (sim time t_k) the controller answers the state
at t_k with command k, and the drives take the commands that arrive at t_k. This module says, as a
function of the run's length, its period and the latency fields of ``LoopOptions`` alone (numpy
only, nothing of a run's state), which commands are computed, when each arrives, which never
arrive and which one the drives take at each tick:

- Delay: command k arrives at t_{k + d_k}, d_k whole periods >= 1: the fixed ``delay_periods``
  (every d_k the same), or drawn uniformly in [lo, hi] = ``delay_jitter_periods``.
- Loss: a ``share_lost`` of the commands never arrives.
- Bursts, ``(start_s, duration_s)``: the machine stalls over [start_s, start_s + duration_s). The
  controller computes nothing for the states of the ticks in a burst (its process does not run; a
  state it has not answered when the next one comes is never answered, as a subscription that keeps
  the newest sample only): the first tick at or after the burst's end is answered normally, the
  newest state. Nothing arrives at the drives during a burst either: a command due in it (computed
  before, in flight) arrives at the first tick at or after its end, with what is due there.
- Order: the drives take the newest command they have received, newest by the state it answers
  (its stamp): at a tick they take the newest of what arrives, if it is newer than the command they
  have; a command that arrives with or after a newer one is superseded, never applied, and does not
  count as a command received for the drives' ``command_timeout_s``.

Draw order, of ``numpy.random.default_rng(seed)``: first N draws ``rng.random(N)``, one per tick's
command in order k = 0..N-1, whether the command is computed or not and whenever it would arrive
(command k is lost if its draw is below ``share_lost``); then, with ``delay_jitter_periods`` only,
N delays ``rng.integers(lo, hi, size=N, endpoint=True)``, d_k the k-th. So a seed loses the same
commands with a fixed delay as with a drawn one, and a burst shifts no draw. A command counts as lost
only if it would arrive within the run (the last ones are in flight at the end, not lost).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np


def _whole(value: object) -> bool:
    return isinstance(value, Integral) and not isinstance(value, bool)


def checked_jitter(value: object) -> tuple[int, int] | None:
    """``delay_jitter_periods`` as (lo, hi), whole periods with 1 <= lo <= hi, or None."""
    if value is None:
        return None
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) != 2:
        raise ValueError(f"delay_jitter_periods must be a pair (lo, hi) of periods, got {value!r}")
    lo, hi = value
    if not (_whole(lo) and _whole(hi) and 1 <= lo <= hi):
        raise ValueError(f"delay_jitter_periods must be whole periods with 1 <= lo <= hi, got {value!r}")
    return int(lo), int(hi)


def checked_bursts(value: object) -> tuple[tuple[float, float], ...]:
    """``bursts`` as a tuple of (start_s, duration_s): start >= 0, duration > 0, both finite, in
    order of start and not overlapping."""
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise ValueError(f"bursts must be a sequence of (start_s, duration_s) pairs, got {value!r}")
    bursts: list[tuple[float, float]] = []
    for burst in value:
        if isinstance(burst, (str, bytes)) or not isinstance(burst, Sequence) or len(burst) != 2:
            raise ValueError(f"bursts: each must be a pair (start_s, duration_s), got {burst!r}")
        start, duration = burst
        numbers = all(isinstance(x, Real) and not isinstance(x, bool) for x in burst)
        if not (numbers and math.isfinite(start) and math.isfinite(duration)):
            raise ValueError(f"bursts: start_s and duration_s must be finite numbers, got {burst!r}")
        if start < 0.0 or duration <= 0.0:
            raise ValueError(f"bursts: start_s must be >= 0 and duration_s > 0, got {burst!r}")
        if bursts and start < bursts[-1][0] + bursts[-1][1]:
            raise ValueError(
                f"bursts must be in order of start and not overlap: {burst!r} starts before "
                f"{bursts[-1]!r} ends"
            )
        bursts.append((float(start), float(duration)))
    return tuple(bursts)


def checked_seed(value: object) -> int:
    """``seed``: a whole number >= 0 (what ``numpy.random.default_rng`` takes)."""
    if not _whole(value) or value < 0:
        raise ValueError(f"seed must be a whole number >= 0, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class CommandSchedule:
    """The commands of a realtime run of N ticks (module docstring); indices are ticks (a
    command's index is its state's)."""

    computed: np.ndarray  # (N,) bool: the controller answers the state of tick k (False in a burst)
    delay_periods: np.ndarray  # (N,) int: from state k to its command's arrival (bursts included); -1: none
    lost: np.ndarray  # (N,) bool: command k would arrive within the run and never does
    taken: np.ndarray  # (N,) int: per tick, the command the drives take there, -1: none (they keep theirs)
    in_force: np.ndarray  # (N,) int: per tick, the newest command the drives have received by then, -1: none
    superseded: np.ndarray  # (N,) bool: command k arrives within the run with or after a newer one


def burst_ticks(bursts: Sequence[tuple[float, float]], period_ns: int) -> list[tuple[int, int]]:
    """Each burst as the ticks [first, end) whose sim time k x period is in [start_s, start_s +
    duration_s), on the simulator's whole-nanosecond grid."""
    ticks = []
    for start_s, duration_s in bursts:
        start_ns = round(start_s * 1e9)
        end_ns = start_ns + round(duration_s * 1e9)
        ticks.append((-(-start_ns // period_ns), -(-end_ns // period_ns)))
    return ticks


def command_schedule(
    ticks: int,
    period_ns: int,
    *,
    delay_periods: int,
    delay_jitter_periods: tuple[int, int] | None,
    bursts: Sequence[tuple[float, float]],
    share_lost: float,
    seed: int,
) -> CommandSchedule:
    """The schedule of a realtime run of ``ticks`` periods of ``period_ns`` (module docstring):
    ``delay_periods`` >= 1, or ``delay_jitter_periods`` (then ``delay_periods`` is not read)."""
    if delay_jitter_periods is None and delay_periods < 1:
        raise ValueError(f"a realtime schedule needs delay_periods >= 1, got {delay_periods}")
    k = np.arange(ticks)
    rng = np.random.default_rng(seed)
    draws = rng.random(ticks)
    if delay_jitter_periods is None:
        delay = np.full(ticks, delay_periods, dtype=np.int64)
    else:
        lo, hi = delay_jitter_periods
        delay = rng.integers(lo, hi, size=ticks, endpoint=True).astype(np.int64)
    arrival = k + delay
    computed = np.ones(ticks, dtype=bool)
    for first, end in burst_ticks(bursts, period_ns):  # in order: a touching next burst moves it again
        computed[first:end] = False
        arrival[(arrival >= first) & (arrival < end)] = end
    within = computed & (arrival < ticks)
    lost = within & (draws < share_lost)
    arrives = within & ~lost
    newest = np.full(ticks, -1, dtype=np.int64)  # per tick, the newest command arriving there
    np.maximum.at(newest, arrival[arrives], k[arrives])
    in_force = np.maximum.accumulate(newest) if ticks else newest
    before = np.concatenate(([-1], in_force[:-1])) if ticks else newest
    taken = np.where(newest > before, newest, -1)
    superseded = arrives.copy()
    superseded[arrives] = taken[arrival[arrives]] != k[arrives]
    return CommandSchedule(
        computed=computed,
        delay_periods=np.where(computed, arrival - k, -1),
        lost=lost,
        taken=taken,
        in_force=in_force,
        superseded=superseded,
    )
