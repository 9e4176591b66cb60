"""Latency-tolerant mode: the gains the supervisor tracks with, chosen from the loop's measured latency.

A law's gains tolerate a latency up to their delay margin (:func:`fjrc_controller.control.margins.
delay_margin`: the largest whole delay in periods up to which the sampled loop, linearised, stays
stable). Beyond it the loop is unstable and the plant diverges, fast on the wrist: with joint 6
alone a period late, the configured ct_hinf gains grow by 1.22 per period at 285 Hz on the
payload_0kg plant, and pd_gravity's by 1.32 at 181 Hz on the nominal one. So the supervisor watches
the latency and changes the gains before it exceeds their margin, not after the arm shakes.

What it acts on: the actuation latency in periods, per control period the age of the command in
force at the drives, the period's index minus that of the state the command answers (the
simulator's :class:`~fjrc_msgs_bridge.runtime.latency.CommandAge`; ``inf`` where the drives held).
That is the delay ``margins`` analyses: a command computed from the state at t_k that drives the
period from t_{k+d} is d periods old there. The node feeds the drives' per-period reports
(``/fjrc_sim/command_latency``); without them, its own state age, floor(age) + 1 per tick (a
command sent within k periods of its state's delivery acts from the next period on). The ROS-free
loop (:mod:`fjrc_controller.experiment.closed_loop`) feeds its per-period command ages the same
way, so loop and node decide alike. Two 99th percentiles over the last ``latency.window_s``
(:class:`~fjrc_msgs_bridge.runtime.latency.LatencyMonitor`, one period per value):

- ``p99``: of every period's age. What a sustained latency and a stall alike raise: during a
  stall of the controller (a burst of load: no command computed) the command in force ages by a
  period per period.
- ``fresh p99``: of the periods a fresh command took effect in, its age. What a sustained latency
  raises and a stall does not: the commands that come, come late. A stall is an open loop for its
  length (the drives keep the last torque, and hold after their ``command_timeout_s``), not a delay
  that rotates the loop's phase period after period.

Modes (:class:`LatencyMode`), per ``latency_tolerant.<law>.*`` of the law in use:

- ``normal``: the law with its own gains. To ``latency_tolerant`` when p99 > ``enter_above_periods``
  (the normal gains' delay margin).
- ``latency_tolerant``: a second instance of the law, its gains the law's own keys overlaid by the
  ``latency_tolerant.<law>.*`` keys of the same names (e.g. a lower ``elastic_kd_per_s`` on the
  wrist), chosen for a larger delay margin at some cost in tracking. Back to ``normal`` when p99 <=
  ``leave_below_periods`` (default ``enter_above_periods``) has held for ``leave_after_s``: a p99
  hovering at the threshold keeps the tolerant gains (it only leaves after a calm ``leave_after_s``,
  and the window's p99 takes a window to fall after a late period), so the gains never chatter.
- ``hold_latency``: when fresh p99 > ``hold_above_periods`` (the tolerant gains' delay margin),
  from either: the supervisor's hold (``Mode.HOLD_LATENCY``) at the pose where it began, a stop.
  Back to ``latency_tolerant`` when fresh p99 <= ``hold_above_periods`` has held for
  ``leave_after_s``; tracking then resumes through the supervisor's start guard (a moving reference
  has gone on meanwhile: the arm stays held until a reference starts where it is).

No measurement at all (lockstep: every command answers the state it advances from) counts as
latency 0. A law class of the user's has no known margin: the mode stays ``normal``.

Thresholds: whole periods in ``config/controller.yaml``, checked there against ``margins`` by
tests/test_latency_mode.py. ``enter_above_periods``: the normal gains' margin on both the nominal and
the payload_0kg plant (the lower, at least 0), so the config cannot drift from the gains. With the
configured gains it is 0 for every law: a realtime loop (a period of latency at least) tracks on the
tolerant gains from the drives' first report on; the normal gains are for lockstep.
``hold_above_periods``: the tolerant gains' margin on the nominal plant. Not on payload_0kg: there
no gains of the four laws, tolerant or not, nor the hold's, are stable with one period or more in
the linear model (the joint-6 link mode at 276 Hz has a damping ratio of 2e-5, the joints 4-5 modes
at 71-102 Hz little more: feedback a period late is negative damping there), so that margin is 0
whatever the gains and cannot place the hold. The hold is a stop, not a cure: its motor PD tolerates
4 periods on the nominal plant, fewer than the tolerant gains.

Switching instances mid-motion: from the first latency measured on (realtime: the drives report
from their first command on, before a reference is usually tracked) both instances compute every
tracking tick on the same state, the one not in use as a hot standby whose torque is dropped. So
each has the other's link-error integral Int(e) (the same e, dt and clamp), and a switch carries it;
the torque steps by the difference of the two instances' torques at that state, which the
supervisor says with the switch (internals ``latency_torque_step_nm`` at that tick): the gains'
difference times the tracking errors there. For ct_hinf, whose tolerant gains change the elastic
damping and the robust term: K^-1 J^ (Kd' - Kd) e_r' + (tau_ro' - tau_ro)(s), the robust terms'
difference on the same s (tests/test_latency_mode.py). A reference (re)start or a law reset resets
both. A law whose block changes none of its gains (ct_rigid: its own tolerate 10 periods) keeps
one instance: the mode is then said and counted, the hold applies, nothing else changes. Without
measurements (lockstep) nothing of this runs: such a run is bit-identical to one without this mode.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum
from typing import Any

from fjrc_controller.control.gains import LAW_NAMES, is_law_class
from fjrc_controller.control.laws import ControlLaw, law_from_parameters
from fjrc_msgs_bridge.parameters import ParameterError, ParameterReader
from fjrc_msgs_bridge.runtime.latency import WINDOW_KEY, LatencyMonitor, window_periods
from fjrc_sim.robot import FlexibleJointRobot

PREFIX = "latency_tolerant."
TOP_KEYS = ("enabled", "leave_after_s")
THRESHOLD_KEYS = ("enter_above_periods", "leave_below_periods", "hold_above_periods")
DEFAULT_WINDOW_S = 1.0  # latency.window_s when absent, as controller.yaml has it
# the monitors' bins: whole periods are exact at this resolution; older than the range reads as inf
RESOLUTION_PERIODS = 1.0
RANGE_PERIODS = 64.0


class LatencyMode(str, Enum):
    NORMAL = "normal"
    TOLERANT = "latency_tolerant"
    HOLD = "hold_latency"


LATENCY_MODES = tuple(LatencyMode)  # the index of a mode is its code (/diagnostics, internals)


@dataclass(frozen=True)
class LatencyThresholds:
    """One law's thresholds, whole periods (module docstring)."""

    enter_above_periods: int
    leave_below_periods: int
    hold_above_periods: int

    @classmethod
    def from_parameters(cls, read: ParameterReader, law: str) -> LatencyThresholds:
        prefix = f"{PREFIX}{law}."
        enter = read.integer(prefix + "enter_above_periods", minimum=0)
        leave = read.integer(prefix + "leave_below_periods", default=enter, minimum=0)
        hold = read.integer(prefix + "hold_above_periods", minimum=0)
        if leave > enter:
            raise ParameterError(
                f"'{prefix}leave_below_periods' ({leave}) must not exceed '{prefix}enter_above_periods' "
                f"({enter}): the gains would switch back at a latency that switches them again"
            )
        if hold < enter:
            raise ParameterError(
                f"'{prefix}hold_above_periods' ({hold}) must be at least '{prefix}enter_above_periods' "
                f"({enter}): the tolerant gains tolerate at least what the normal ones do"
            )
        return cls(enter, leave, hold)


@dataclass(frozen=True)
class LatencyTolerantConfig:
    """``latency_tolerant.*`` for the law in use; the default (built directly): off."""

    enabled: bool = False
    window_periods: int = 1000  # of the two p99s, control periods (latency.window_s)
    leave_after_s: float = 0.5
    thresholds: LatencyThresholds | None = None  # the law's; None: a law class of the user's

    @classmethod
    def from_parameters(cls, read: ParameterReader, period_s: float) -> LatencyTolerantConfig:
        """Every built-in law's thresholds are checked whichever law is in use, as its gains are."""
        enabled = read.boolean(PREFIX + "enabled", default=False)
        if not enabled:
            return cls()
        window = window_periods(
            read.number(WINDOW_KEY, default=DEFAULT_WINDOW_S), period_s, WINDOW_KEY, "fjrc_controller"
        )
        thresholds = {law: LatencyThresholds.from_parameters(read, law) for law in LAW_NAMES}
        law = read.string("law")
        return cls(
            enabled=True,
            window_periods=window,
            leave_after_s=read.number(PREFIX + "leave_after_s", positive=True),
            thresholds=None if is_law_class(law) else thresholds[law],
        )

    @property
    def active(self) -> bool:
        return self.enabled and self.thresholds is not None


def tolerant_parameters(params: Mapping[str, Any]) -> dict[str, Any]:
    """``params`` with each ``latency_tolerant.<law>.<key>`` gain in place of ``<law>.<key>``;
    a key under ``latency_tolerant.`` that is none of its own and overlays no law key is an error."""
    out = dict(params)
    for name, value in params.items():
        if not name.startswith(PREFIX):
            continue
        rest = name[len(PREFIX) :]
        law, _, key = rest.partition(".")
        if rest in TOP_KEYS or (law in LAW_NAMES and key in THRESHOLD_KEYS):
            continue
        target = f"{law}.{key}"
        if law not in LAW_NAMES or not key or target not in params:
            raise ParameterError(
                f"unknown parameter '{name}': under '{PREFIX}' are {', '.join(TOP_KEYS)}, and per law "
                f"({', '.join(LAW_NAMES)}) {', '.join(THRESHOLD_KEYS)} and that law's own gains"
            )
        out[target] = value
    return out


def tolerant_law_from_parameters(
    params: Mapping[str, Any], nominal: FlexibleJointRobot, law: ControlLaw, source: str = "fjrc_controller"
) -> ControlLaw | None:
    """The law in use (``law``, built from ``params``) on its tolerant gains, every law's tolerant
    gains checked: a new instance; ``law`` itself when its block changes none of its gains; None
    when the mode is off or the law is a user's class."""
    overlaid = tolerant_parameters(params)  # its keys checked whether the mode is on or not
    read = ParameterReader(params, source)
    name = read.string("law")
    if not read.boolean(PREFIX + "enabled", default=False) or is_law_class(name):
        return None
    tolerant = ParameterReader(overlaid, f"{source} ({PREFIX}<law>.* over <law>.*)")
    built = law_from_parameters(tolerant, nominal)[1]  # checks every law's tolerant gains
    own = f"{name}."
    changed = any(key.startswith(own) and overlaid[key] != params[key] for key in params)
    return built if changed else law


class LatencySwitch:
    """The mode from the measured latency (module docstring): ``measured`` once per period as the
    drives report it, ``decide`` once per tick; counts the switches and the time in each mode."""

    def __init__(self, config: LatencyTolerantConfig, period_s: float) -> None:
        self.config = config
        window = config.window_periods
        self.in_force = LatencyMonitor(period_s, window, RESOLUTION_PERIODS, RANGE_PERIODS)
        self.fresh = LatencyMonitor(period_s, window, RESOLUTION_PERIODS, RANGE_PERIODS)
        self.mode = LatencyMode.NORMAL
        self.entries = dict.fromkeys(LatencyMode, 0)  # switches into each mode
        self.seconds = dict.fromkeys(LatencyMode, 0.0)  # sim time in each mode
        self._last_t: float | None = None
        self._calm_since_s: float | None = None  # since when the way back has been open

    @property
    def active(self) -> bool:
        return self.config.active

    @property
    def measuring(self) -> bool:
        """Whether any latency is in the window (a realtime loop)."""
        return self.in_force.count > 0

    @property
    def p99_periods(self) -> float:
        """The p99 of every period's age; 0 without measurements."""
        value = self.in_force.p99_periods
        return 0.0 if math.isnan(value) else value

    @property
    def fresh_p99_periods(self) -> float:
        """The p99 of the fresh commands' ages; 0 without measurements."""
        value = self.fresh.p99_periods
        return 0.0 if math.isnan(value) else value

    def measured(self, age_periods: float, fresh: bool) -> None:
        """One period at the drives: the age of the command in force (inf: they held) and whether
        a fresh command took effect in it."""
        self.in_force.record(age_periods)
        if fresh:
            self.fresh.record(age_periods)

    def reset_measurements(self) -> None:
        """Forget the window (the loop became lockstep: latency 0 from now on)."""
        self.in_force.reset()
        self.fresh.reset()

    def decide(self, t: float) -> str | None:
        """The mode at sim time ``t`` (a state's stamp); what to say once if it changed."""
        last, self._last_t = self._last_t, t
        if last is not None and t >= last:
            self.seconds[self.mode] += t - last
        elif last is not None:  # time went back (a restart): the calm period starts again
            self._calm_since_s = None
        if not self.active:
            return None
        limits = self.config.thresholds
        p99, fresh = self.p99_periods, self.fresh_p99_periods
        mode = self.mode
        if mode is not LatencyMode.HOLD and fresh > limits.hold_above_periods:
            return self._switch(
                LatencyMode.HOLD,
                f"fresh commands' p99 age {fresh:g} periods > {limits.hold_above_periods} (the tolerant "
                "gains' delay margin): holding the arm",
            )
        if mode is LatencyMode.NORMAL:
            if p99 > limits.enter_above_periods:
                return self._switch(
                    LatencyMode.TOLERANT,
                    f"command age p99 {p99:g} periods > {limits.enter_above_periods} (the gains' delay "
                    "margin): latency-tolerant gains",
                )
            return None
        if mode is LatencyMode.TOLERANT:
            calm = p99 <= limits.leave_below_periods
            text = f"command age p99 {p99:g} periods <= {limits.leave_below_periods}"
            back = LatencyMode.NORMAL
        else:
            calm = fresh <= limits.hold_above_periods
            text = f"fresh commands' p99 age {fresh:g} periods <= {limits.hold_above_periods}"
            back = LatencyMode.TOLERANT
        if not calm:
            self._calm_since_s = None
            return None
        if self._calm_since_s is None:
            self._calm_since_s = t
        if t - self._calm_since_s < self.config.leave_after_s:
            return None
        return self._switch(back, f"{text} for {self.config.leave_after_s:g} s: {back.value} gains")

    def _switch(self, mode: LatencyMode, why: str) -> str:
        self.mode = mode
        self.entries[mode] += 1
        self._calm_since_s = None
        return f"latency: {why}"

    def counters(self) -> dict[str, float]:
        """For /diagnostics: the mode (its index in LATENCY_MODES), the two p99s, the switches
        into each mode and the seconds spent in each."""
        values: dict[str, float] = {
            "latency_mode": LATENCY_MODES.index(self.mode),
            "latency_p99_periods": self.p99_periods,
            "latency_fresh_p99_periods": self.fresh_p99_periods,
        }
        for mode in LatencyMode:
            values[f"switches_to_{mode.value}"] = self.entries[mode]
            values[f"seconds_in_{mode.value}"] = self.seconds[mode]
        return values
