"""The drives' protection of the gearboxes: a torque-rate limit and an elastic-torque trip.

Each axis's drive is the last stage between the commands and its motor: after the actuation
delay's FIFO and the torque saturation of :class:`fjrc_sim.simulator.Simulator`, it enforces two
limits per axis that no command can bypass (``drive.*`` of ``fjrc_sim``, :class:`DriveLimits`), so
that a loop driven unstable meets them before the simulator's divergence stop. The gearbox trip
watches the elastic torque only: a light link (the empty gripper's wrist) can still exceed the
divergence speed bound with its gearbox below the trip.

Torque-rate limit R_i (``drive.torque_rate_limit_nm_per_s``, 0 = none), as a drive limits the
slew of its current: the torque applied over period k differs from the one applied over period
k - 1 by at most R_i T (T the control period),

    tau_k = clip(sat(u_k), tau_{k-1} - R T, tau_{k-1} + R T),

u_k what the drive would apply otherwise (the command out of the FIFO, or a hold torque), sat
the torque limit's clip, tau_{-1} the torque the drives apply at start, G(q0). A period where the
clip changes tau_k,i counts in :attr:`Drive.rate_limited` [i]. sat(u_k) and tau_{k-1} are both
within the torque limit, so tau_k is too. Unlike the torque saturation, this clip has a memory:
a clipped step goes on over the next periods until tau reaches sat(u).

Gearbox trip H_i (``drive.gearbox_torque_limit_nm``, 0 = none), below the divergence bound (the
robot's ``plausibility.torque_limit_factor`` x the torque limit, where the simulator stops): after
each committed period the elastic torque of the true plant, h_i = K_i (theta_i - q_i), the torque
the gearbox carries, is compared with H_i. |h_i| > H_i trips axis i (:attr:`Drive.gearbox_trips`
[i] + 1, a :class:`DriveEvent`): from the next period on its drive is in its protective hold
(:attr:`DriveMode.GEARBOX_HOLD`) and applies the motor-side position hold of the simulator
(``tau_hold`` of :mod:`fjrc_sim.simulator`: the plant's gravity through the springs plus a PD on
the motor), toward theta_hold,i = the motor position at the trip (or, in a period of the
simulator's realtime hold, where that hold holds it), saturated and rate-limited like anything
it applies, whatever the commands say. The other axes go on with their commands. Each period an
axis holds counts in :attr:`Drive.gearbox_hold_periods` [i].

Recovery: a holding axis i counts a period as calm when, at its end,

  (a) |h_i| < f H_i (f = ``drive.gearbox_recovery_fraction``, in (0, 1): the hysteresis), and
  (b) a command u was given for the period (not a period of the simulator's realtime hold) and
      it was within limits: |u_i| <= the torque limit (not saturated) and |u_i - tau_i| <= C_i,
      tau_i the hold torque applied over the period, C_i = ``drive.recovery_command_tolerance_nm``:
      the controller commands about what the drive applies, so handing back is no step.

After ``drive.recovery_periods`` calm periods in a row the axis hands back
(:attr:`DriveMode.FOLLOWING`, a :class:`DriveEvent`): it applies its commands from the next period
on, the first of them rate-limited from the last hold torque as always. A period that is not calm
starts the count again. (b) has its own tolerance rather than the rate limit's R_i T: a rate
limit that lets a drive's current loop slew full scale in a period would let a command anywhere
in the torque range count as close to the hold, and a tight one would keep a controller whose own
hold settles a little elsewhere (its model's gravity, its motor targets) from ever taking over.

The trip watches the true elastic torque (the gearbox's, whatever the encoders report). The
protective hold acts on the plant's own state too: a drive closes its position and velocity loop
on its motor encoder many times per control period, without the lag of the velocity estimate it
reports once a period (``sensors.velocity: drive_estimate``). At a mode of frequency f the
backward difference of that estimate lags by pi f T (50 degrees at the 281 Hz wrist mode of the
empty gripper) and the torque's zero-order hold as much again: past 90 degrees the hold's damping
feeds that mode instead of damping it. On the plant's own velocity the zero-order hold's lag is
all that remains.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fjrc_msgs_bridge.parameters import ParameterError, ParameterReader

PARAMETER_PREFIX = "drive."
DEFAULT_RECOVERY_FRACTION = 0.5
DEFAULT_RECOVERY_PERIODS = 50
# the per-axis drive.* parameters, in DriveLimits' field order
PER_AXIS = ("torque_rate_limit_nm_per_s", "gearbox_torque_limit_nm", "recovery_command_tolerance_nm")


class DriveMode(enum.Enum):
    """What an axis's drive applies (module docstring)."""

    FOLLOWING = "following"  # the commands (rate-limited)
    GEARBOX_HOLD = "gearbox_hold"  # its protective hold, after a gearbox trip


@dataclass(frozen=True)
class DriveLimits:
    """The ``drive.*`` parameters (module docstring): (n,) arrays, 0 = that limit off on that axis."""

    torque_rate_limit_nm_per_s: np.ndarray  # R_i >= 0
    gearbox_torque_limit_nm: np.ndarray  # H_i >= 0
    recovery_command_tolerance_nm: np.ndarray  # C_i, > 0 where H_i > 0
    gearbox_recovery_fraction: float  # f in (0, 1)
    recovery_periods: int  # >= 1

    def __post_init__(self) -> None:
        for name in PER_AXIS:
            value = np.array(getattr(self, name), dtype=float)
            if value.ndim != 1 or not np.all(np.isfinite(value)) or np.any(value < 0.0):
                raise ValueError(f"DriveLimits: '{name}' must be a finite (n,) array >= 0, got {value!r}")
            value.flags.writeable = False
            object.__setattr__(self, name, value)
        if len({getattr(self, name).size for name in PER_AXIS}) != 1:
            raise ValueError("DriveLimits: the per-axis arrays differ in size")
        if np.any((self.gearbox_torque_limit_nm > 0.0) & (self.recovery_command_tolerance_nm <= 0.0)):
            raise ValueError(
                "DriveLimits: 'recovery_command_tolerance_nm' must be > 0 where a gearbox limit is on"
            )
        fraction = self.gearbox_recovery_fraction
        if not 0.0 < fraction < 1.0:
            raise ValueError(f"DriveLimits: 'gearbox_recovery_fraction' must be in (0, 1), got {fraction}")
        if isinstance(self.recovery_periods, bool) or int(self.recovery_periods) < 1:
            raise ValueError(f"DriveLimits: 'recovery_periods' must be >= 1, got {self.recovery_periods}")

    @classmethod
    def none(cls, n: int = 6) -> DriveLimits:
        """No rate limit and no gearbox trip on any of ``n`` axes."""
        zeros = np.zeros(n)
        return cls(zeros, zeros, zeros, DEFAULT_RECOVERY_FRACTION, DEFAULT_RECOVERY_PERIODS)

    @classmethod
    def from_parameters(cls, read: ParameterReader, n: int, prefix: str = PARAMETER_PREFIX) -> DriveLimits:
        """The ``drive.*`` parameters (the per-axis ones one number or a list of ``n``); a missing
        limit is off. A value out of range is a ParameterError naming its key; the gearbox limits
        against the robot's torque limits are :meth:`check`'s."""
        rate, gearbox, tolerance = (
            read.vector(prefix + name, n, default=[0.0] * n, non_negative=True) for name in PER_AXIS
        )
        key = prefix + "gearbox_recovery_fraction"
        fraction = read.number(key, DEFAULT_RECOVERY_FRACTION, positive=True)
        if fraction >= 1.0:
            raise ParameterError(f"'{key}' must be < 1 (|h| must fall below the trip level), got {fraction}")
        periods = read.integer(prefix + "recovery_periods", DEFAULT_RECOVERY_PERIODS, minimum=1)
        missing = np.flatnonzero((gearbox > 0.0) & (tolerance <= 0.0))
        if missing.size:
            raise ParameterError(
                f"'{prefix}recovery_command_tolerance_nm' must be > 0 on every axis with a "
                f"'{prefix}gearbox_torque_limit_nm' (a held axis recovers only with commands within it "
                f"of the hold torque): axes {(missing + 1).tolist()} have {tolerance[missing].tolist()}"
            )
        return cls(rate, gearbox, tolerance, fraction, periods)

    def check(
        self,
        torque_limit_nm: np.ndarray,
        divergence_factor: float,
        joint_names: Sequence[str],
        prefix: str = PARAMETER_PREFIX,
    ) -> None:
        """ParameterError unless every gearbox limit that is on is below the divergence bound,
        ``divergence_factor`` x the axis's torque limit (a trip must come before the stop)."""
        bound = divergence_factor * np.asarray(torque_limit_nm, dtype=float)
        gearbox = self.gearbox_torque_limit_nm
        high = np.flatnonzero(gearbox >= bound)
        if high.size:
            names = [joint_names[i] for i in high]
            raise ParameterError(
                f"'{prefix}gearbox_torque_limit_nm' must be below the divergence bound "
                f"(robot.plausibility.torque_limit_factor {divergence_factor:g} x the torque limit): "
                f"{names} have {gearbox[high].tolist()} >= {bound[high].tolist()} Nm"
            )


@dataclass(frozen=True)
class DriveEvent:
    """A trip or a recovery of one axis, at the end of the period it was decided on."""

    time_s: float  # sim time
    axis: int  # 0-based
    mode: DriveMode  # the axis's mode from the next period on
    elastic_torque_nm: float  # h of the true plant then
    limit_nm: float  # the level crossed: H_i at a trip, f H_i at a recovery
    held_periods: int = 0  # recovery: the periods this hold lasted

    def describe(self, joint_names: Sequence[str]) -> str:
        name = joint_names[self.axis]
        if self.mode is DriveMode.GEARBOX_HOLD:
            return (
                f"drive of {name}: gearbox trip at t = {self.time_s:.3f} s, elastic torque "
                f"{self.elastic_torque_nm:.1f} Nm beyond {self.limit_nm:g} Nm: protective hold"
            )
        return (
            f"drive of {name}: recovered at t = {self.time_s:.3f} s after {self.held_periods} periods "
            f"of protective hold, elastic torque {self.elastic_torque_nm:.1f} Nm (below "
            f"{self.limit_nm:g} Nm) and commands within limits: following the commands again"
        )


class Drive:
    """The state and counters of the ``n`` axes' drives (module docstring).

    The simulator clips each period's torque to :meth:`torque_window` of the torque applied before
    (when :attr:`rate_limits`) and counts with :meth:`count_rate_limited`; after a committed period
    it calls :meth:`after_period` when an axis holds or an elastic torque is past its limit (no
    trip, no recovery otherwise); the axes in :attr:`holding` apply their hold torque instead of
    the command."""

    def __init__(self, limits: DriveLimits, torque_limit_nm: np.ndarray, period_s: float) -> None:
        self.limits = limits
        n = limits.gearbox_torque_limit_nm.size
        self._step = limits.torque_rate_limit_nm_per_s * period_s  # R T, Nm per period
        self._rate_on = self._step > 0.0
        self._step_or_inf = np.where(self._rate_on, self._step, np.inf)
        self.rate_limits = bool(self._rate_on.any())
        self._trip = np.where(limits.gearbox_torque_limit_nm > 0.0, limits.gearbox_torque_limit_nm, np.inf)
        self._recover = limits.gearbox_recovery_fraction * limits.gearbox_torque_limit_nm
        self._tolerance = limits.recovery_command_tolerance_nm
        self.gearbox_trips_on = bool(np.isfinite(self._trip).any())
        self._torque_limit = np.asarray(torque_limit_nm, dtype=float)
        self.holding = np.zeros(n, dtype=bool)
        self.any_holding = False
        self.hold_theta = np.zeros(n)  # the held axes' motor targets, rad
        self._calm = np.zeros(n, dtype=np.int64)  # calm periods in a row of each held axis
        self._held = np.zeros(n, dtype=np.int64)  # periods of the current hold of each axis
        self.rate_limited = np.zeros(n, dtype=np.int64)  # periods each axis's torque was rate-limited
        self.gearbox_trips = np.zeros(n, dtype=np.int64)
        self.gearbox_hold_periods = np.zeros(n, dtype=np.int64)

    @property
    def modes(self) -> tuple[DriveMode, ...]:
        return tuple(DriveMode.GEARBOX_HOLD if held else DriveMode.FOLLOWING for held in self.holding)

    def torque_window(
        self, previous: np.ndarray, low: np.ndarray, high: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The interval the next period's torque is clipped to: the torque limits [``low``,
        ``high``] narrowed to within R T of ``previous``, the torque just applied (unchanged on an
        axis without a rate limit). Clipping to it is the saturation, then the rate limit."""
        step = self._step_or_inf
        return np.maximum(previous - step, low), np.minimum(previous + step, high)

    def count_rate_limited(self, applied: np.ndarray, saturated: np.ndarray) -> None:
        """Count the axes where ``applied`` (clipped to the window) differs from ``saturated``
        (clipped to the torque limits alone)."""
        clipped = applied != saturated
        if clipped.any():
            self.rate_limited += clipped

    def after_period(
        self,
        time_s: float,
        elastic_torque: np.ndarray,
        theta: np.ndarray,
        command: np.ndarray | None,
        applied: np.ndarray,
    ) -> tuple[DriveEvent, ...]:
        """Trips and recoveries decided at the end of a committed period (module docstring):
        ``elastic_torque`` h of the true plant now, ``theta`` the hold's targets of the axes that
        trip (motor positions), ``command`` what was given for the period (None in a realtime hold period),
        ``applied`` what the drives applied over it. The modes change from the next period on."""
        magnitude = np.abs(elastic_torque)
        events: list[DriveEvent] = []
        if self.any_holding:
            held = self.holding
            self.gearbox_hold_periods += held
            self._held += held
            calm = held & (magnitude < self._recover)
            if command is not None and calm.any():
                within = np.abs(command - applied) <= self._tolerance
                calm &= within & (np.abs(command) <= self._torque_limit)
            else:
                calm[:] = False
            self._calm = np.where(calm, self._calm + 1, 0)
            for axis in np.flatnonzero(self._calm >= self.limits.recovery_periods):
                event = DriveEvent(
                    time_s,
                    int(axis),
                    DriveMode.FOLLOWING,
                    float(elastic_torque[axis]),
                    float(self._recover[axis]),
                    int(self._held[axis]),
                )
                events.append(event)
                self.holding[axis] = False
                self._calm[axis] = self._held[axis] = 0
        tripped = (magnitude > self._trip) & ~self.holding
        if tripped.any():
            for axis in np.flatnonzero(tripped):
                limit = float(self._trip[axis])
                events.append(
                    DriveEvent(time_s, int(axis), DriveMode.GEARBOX_HOLD, float(elastic_torque[axis]), limit)
                )
            self.holding |= tripped
            self.hold_theta[tripped] = theta[tripped]
            self.gearbox_trips += tripped
        self.any_holding = bool(self.holding.any())
        return tuple(events)
