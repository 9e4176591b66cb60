"""What the controller does around its law: pairing states, reference timing, watchdog, hold.

The node feeds it validated samples; ``update`` is called once per new (link, motor)
state pair with the same stamp, the way ros2_control calls a controller's update().

Hold (documented in the README): with no reference yet, or with state older than
``stale_after_periods`` control periods, the command is gravity compensation at the
position where the hold began, plus a motor-side PD that keeps the motors where they were:

    tau = G^(q_hold) + Kp_hold (theta_hold - theta) - Kd_hold theta',   q_hold, theta_hold measured at entry

The motors stay put, so the spring deflection and with it the link stay put, whatever the
true payload: a hold aimed at the nominal deflection q_hold + K^-1 G^(q_hold) would instead
move the arm (and step the torque by Kp_hold K^-1 (G^ - G), 13 kNm on joint 3 with no payload). A state
stamp that goes backwards (simulator restarted, /clock jumped back) resets the law's
integral and restarts the reference clock: the reference is then re-anchored at its start.
For ``stale_after_periods`` ticks after such a restart the stale check is skipped: the node's
clock may still show the old run's time until the new /clock reaches it, and the first states
of the new run would otherwise look stale and be held.

Start guard: tracking begins (a first or new reference, the end of a hold, a restart) only if
the reference at that instant is within ``watchdog.max_start_error_rad`` of the measured link
position on every joint; otherwise the arm stays in the hold (``hold_far_from_reference``) and
the node says how far it is. A restarted controller, or a reference that starts where the arm is
not, so never turns a large position error into a torque step: the law only ever takes over
from an arm that is where the reference is. For the same reason a new reference that arrives
while tracking and is that far from the arm now is refused, and tracking goes on (a controller
restarted mid-run says ready again, and the trajectory node answers with a new start).

Friction compensation (``friction_compensation.*``, off by default): while tracking, the torque of
the controller's own model of the drives' friction (:class:`fjrc_sim.friction.FrictionModel`, the
simulator's formula with the controller's parameters, which are not the plant's) at the reference's
velocity is added to the law's torque, for every law alike (internals ``tau_friction``). Feedforward
on the reference, not on the measured velocity: the estimate's noise and lag never reach it, and at a
reversal it changes sign when the reference does.

Link velocity filter (``link_velocity_cutoff_hz``, per axis or one number, 0 = none, the default):
the measured link velocity passes a first-order low-pass, y_k = y_{k-1} + a (v_k - y_{k-1}),
a = 1 - exp(-2 pi f_c T), on every state (holds included, so it is settled when tracking starts)
before the law sees it. A link encoder is much coarser than a motor encoder seen through its gear
(2^22 counts per link revolution against 2^20 x 90..220), so the drive's difference quotient of q
is the noisiest signal a law gets: this trades its noise for lag, which
``fjrc_controller.control.margins`` accounts for.

Tracking-error stop: while tracking, a joint more than ``watchdog.max_tracking_error_rad`` from
its reference (|q_ref - q|) means the law has lost the path (a slow run-away inside the
simulator's divergence bounds, say): the supervisor switches to the hold
(``hold_tracking_lost``) at the pose where it tripped, says once which joint, how far and the
bound, and stays there, whatever the state does, until a new reference is set; tracking then
starts again through the start guard.

Latency-tolerant mode (``latency_tolerant.*``, :mod:`fjrc_controller.control.latency_mode`): fed the
loop's measured actuation latency (``latency_measured``, once per period), the supervisor tracks with
the law's normal gains, with a second instance of the law on latency-tolerant gains, or holds
(``hold_latency``) when the latency exceeds what those tolerate too; each switch is said once with
the p99 and the threshold (and, between gains while tracking, the torque step). While tracking with
latency measured, the internals carry ``latency_mode`` (the index in ``LATENCY_MODES``) and
``latency_p99_periods``, the same on each joint, and at a switch of gains ``latency_torque_step_nm``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from fjrc_controller.control.desired_torque import DesiredTorqueModel, DesiredTorqueTable
from fjrc_controller.control.latency_mode import (
    LATENCY_MODES,
    LatencyMode,
    LatencySwitch,
    LatencyTolerantConfig,
)
from fjrc_controller.control.laws import ControlLaw
from fjrc_controller.trajectory.reference import SplineReference
from fjrc_msgs_bridge.parameters import ParameterError, ParameterReader
from fjrc_sim.friction import FrictionModel
from fjrc_sim.robot import FlexibleJointRobot

# The node's default for watchdog.max_start_error_rad: 20x the configured hold's own sag in the
# worst 30 % scenario (1 mrad: payload 0 kg, 2 s of hold). 0.15 rad let a restarted controller
# accept a fresh start 0.1 rad behind the moving arm and pull it back (process test).
DEFAULT_MAX_START_ERROR_RAD = 0.02


# h_d table nodes computed per tick, one read per tick: 16 cost ~0.1 ms here (compiled, reference
# sampling included), and the 9.3 s path's table is full after 0.58 s, ahead of every read
DESIRED_TORQUE_NODES_PER_TICK = 16


class Mode(str, Enum):
    TRACKING = "tracking"
    HOLD_NO_REFERENCE = "hold_no_reference"
    HOLD_STALE_STATE = "hold_stale_state"
    HOLD_FAR_FROM_REFERENCE = "hold_far_from_reference"
    HOLD_TRACKING_LOST = "hold_tracking_lost"
    HOLD_LATENCY = "hold_latency"  # latency beyond the tolerant gains' margin (latency_mode.py)


@dataclass(frozen=True)
class SupervisorConfig:
    control_period_s: float
    stale_after_periods: int
    hold_stiffness_nm_per_rad: np.ndarray
    hold_damping_nm_s_per_rad: np.ndarray
    max_start_error_rad: float = math.inf  # built directly: no guard unless asked for
    max_tracking_error_rad: float = math.inf  # built directly: no tracking-error stop unless asked for
    # the controller's nominal model of the drives' friction, added while tracking (module docstring)
    friction_compensation: FrictionModel = field(default_factory=FrictionModel.none)
    # Hz, 0 = none: first-order low-pass on the measured link velocity before the law (module docstring)
    link_velocity_cutoff_hz: np.ndarray | float = 0.0  # per axis (or one number); 0 = none there
    # the latency-tolerant mode (latency_mode.py); built directly: off
    latency_tolerant: LatencyTolerantConfig = field(default_factory=LatencyTolerantConfig)

    @classmethod
    def from_parameters(cls, read: ParameterReader, n_joints: int = 6) -> "SupervisorConfig":
        config = cls(
            control_period_s=read.number("control_period_s", positive=True),
            stale_after_periods=read.integer("watchdog.stale_after_periods", minimum=1),
            hold_stiffness_nm_per_rad=read.vector("hold.stiffness_nm_per_rad", n_joints, positive=True),
            hold_damping_nm_s_per_rad=read.vector("hold.damping_nm_s_per_rad", n_joints, non_negative=True),
            max_start_error_rad=read.number(
                "watchdog.max_start_error_rad", default=DEFAULT_MAX_START_ERROR_RAD, positive=True
            ),
            max_tracking_error_rad=read.number("watchdog.max_tracking_error_rad", positive=True),
            friction_compensation=FrictionModel.from_parameters(read, n_joints, "friction_compensation."),
            link_velocity_cutoff_hz=read.vector(
                "link_velocity_cutoff_hz", n_joints, default=[0.0] * n_joints, non_negative=True
            ),
            latency_tolerant=LatencyTolerantConfig.from_parameters(read, read.number("control_period_s")),
        )
        if config.max_start_error_rad > config.max_tracking_error_rad:
            # tracking would start from an error that stops it on the next tick
            raise ParameterError(
                f"'watchdog.max_start_error_rad' ({config.max_start_error_rad:g}) must not exceed "
                f"'watchdog.max_tracking_error_rad' ({config.max_tracking_error_rad:g})"
            )
        return config


@dataclass
class TickResult:
    tau: np.ndarray
    mode: Mode
    internals: dict[str, np.ndarray] = field(default_factory=dict)
    event: str | None = None  # something the node should log once


class Supervisor:
    def __init__(
        self,
        config: SupervisorConfig,
        law: ControlLaw,
        nominal: FlexibleJointRobot,
        tolerant_law: ControlLaw | None = None,
    ) -> None:
        """``tolerant_law``: the same law on its latency-tolerant gains
        (:func:`~fjrc_controller.control.latency_mode.tolerant_law_from_parameters`; ``law`` itself
        if they are its own); without it, or with ``latency_tolerant`` off, the law's gains whatever
        the latency."""
        self.config = config
        self.law = law
        self.tolerant_law = tolerant_law if config.latency_tolerant.active else None
        self.latency = LatencySwitch(
            config.latency_tolerant if self.tolerant_law is not None else LatencyTolerantConfig(),
            config.control_period_s,
        )
        self._nominal = nominal
        self._reference: SplineReference | None = None
        # h_d, h_d', h_d'' of the whole reference, computed once per reference on the control-period
        # grid (exact there, where the ticks fall): reading it costs less than the exact per-tick
        # evaluation (ct_hinf 37 against 43 us a tick compiled; in numpy the exact one is 4x the budget).
        # The table fills during the ticks (work_ahead), never in the callback that sets the reference
        uses_desired = getattr(law, "uses_desired_torque", False)
        self._desired_model = DesiredTorqueModel(nominal) if uses_desired else None
        self._desired_table: DesiredTorqueTable | None = None
        self._reference_start_s = 0.0
        self._last_stamp_s: float | None = None
        self._last_q: np.ndarray | None = None
        self._hold_q: np.ndarray | None = None
        self._hold_theta: np.ndarray | None = None
        self._check_start = True  # the next tracking tick must pass the start guard
        self._clock_grace_ticks = 0  # ticks left without the stale check, after a restart
        self._tracking_lost = False  # latched by the tracking-error stop until a new reference
        self.mode = Mode.HOLD_NO_REFERENCE
        self.restarts = 0
        # read every tick: looked up once
        self._period_s = config.control_period_s
        self._stale_after_s = config.stale_after_periods * config.control_period_s
        self._friction = None if config.friction_compensation.is_zero else config.friction_compensation
        cutoff = np.broadcast_to(np.asarray(config.link_velocity_cutoff_hz, dtype=float), (6,))
        self._link_filter_gain = None  # per axis; 1 where unfiltered; None: no axis filtered
        if np.any(cutoff > 0.0):
            gain = 1.0 - np.exp(-2.0 * np.pi * cutoff * self._period_s)
            self._link_filter_gain = np.where(cutoff > 0.0, gain, 1.0)
            self._link_unfiltered = cutoff == 0.0
        self._link_velocity: np.ndarray | None = None  # the filter's output, None until the first state
        self._switched_gains = False  # normal <-> tolerant gains this tick, while tracking

    @property
    def has_reference(self) -> bool:
        return self._reference is not None

    def set_reference(self, start_s: float, reference: SplineReference) -> str | None:
        """A new reference replaces the old one and the law's integral restarts with it; while
        tracking, one that is too far from the arm now is refused: returns why, else None."""
        if self.mode is Mode.TRACKING and self._last_q is not None and self._last_stamp_s is not None:
            error = np.abs(reference.sample(self._last_stamp_s - start_s).q - self._last_q)
            if error.max() > self.config.max_start_error_rad:
                joint = int(np.argmax(error))
                return (
                    f"refused: it is {error[joint]:.3f} rad from the arm on joint {joint + 1} now (at most "
                    f"{self.config.max_start_error_rad:g}); tracking the current reference on"
                )
        self._reference = reference
        self._reference_start_s = start_s
        if self._desired_model is not None:
            self._desired_table = DesiredTorqueTable(
                self._desired_model, reference, self.config.control_period_s
            )
        self._check_start = True
        self._tracking_lost = False
        self._reset_laws()
        return None

    def work_ahead(self) -> None:
        """Prepare what later ticks will need (the next nodes of a new reference's h_d table);
        the node calls it once per tick, after the command is out."""
        table = self._desired_table
        if table is not None and not table.complete:
            table.extend(DESIRED_TORQUE_NODES_PER_TICK)

    @property
    def desired_torque_nodes_pending(self) -> int:
        """h_d table nodes of the current reference not computed yet."""
        return 0 if self._desired_table is None else self._desired_table.nodes_pending

    @property
    def desired_torque_nodes_on_demand(self) -> int:
        """h_d table nodes of the current reference that a tick had to compute itself because
        work_ahead had not reached them yet."""
        return 0 if self._desired_table is None else self._desired_table.nodes_on_demand

    def latency_measured(self, age_periods: float, fresh: bool) -> None:
        """One control period's actuation latency as the drives report it: the age in periods of
        the command in force (inf: they held), and whether a fresh command took effect in it."""
        self.latency.measured(age_periods, fresh)

    def _reset_laws(self) -> None:
        self.law.reset()
        if self.tolerant_law is not None and self.tolerant_law is not self.law:
            self.tolerant_law.reset()

    def reference_time(self, t: float) -> float:
        return t - self._reference_start_s

    def stale(self, state_stamp_s: float, now_s: float) -> bool:
        return now_s - state_stamp_s > self._stale_after_s

    def update(
        self, t: float, q: np.ndarray, v: np.ndarray, theta: np.ndarray, theta_dot: np.ndarray, now_s: float
    ) -> TickResult:
        event = None
        if self._last_stamp_s is not None and t < self._last_stamp_s:
            self.restarts += 1
            self._reset_laws()
            event = f"state time went back from {self._last_stamp_s:.3f} s to {t:.3f} s: law reset"
            if self._reference is not None:
                self._reference_start_s = t + max(0.0, self._reference_start_s - self._last_stamp_s)
            self._check_start = True
            self._clock_grace_ticks = self.config.stale_after_periods
        self._last_stamp_s = t
        self._last_q = q
        if self._link_filter_gain is not None:
            if self._link_velocity is None or event is not None:  # the first state, or a restart
                self._link_velocity = np.array(v, dtype=float)
            else:
                self._link_velocity += self._link_filter_gain * (v - self._link_velocity)
                self._link_velocity[self._link_unfiltered] = v[self._link_unfiltered]  # exactly v there
            v = self._link_velocity.copy()
        switch = self.latency.decide(t)
        if switch is not None:
            event = (event + "; " if event else "") + switch
            self._switched_gains = self.mode is Mode.TRACKING and self.latency.mode is not LatencyMode.HOLD
        if self._reference is None:
            return self._hold(Mode.HOLD_NO_REFERENCE, q, theta, theta_dot, event)
        stale = self.stale(t, now_s) and not self._clock_grace_ticks
        self._clock_grace_ticks = max(0, self._clock_grace_ticks - 1)
        if stale:
            return self._hold(Mode.HOLD_STALE_STATE, q, theta, theta_dot, event)
        if self._tracking_lost:
            return self._hold(Mode.HOLD_TRACKING_LOST, q, theta, theta_dot, event)
        if self.latency.mode is LatencyMode.HOLD:
            return self._hold(Mode.HOLD_LATENCY, q, theta, theta_dot, event)
        t_ref = self.reference_time(t)
        ref = self._reference.sample(t_ref)
        if self._check_start or self.mode is not Mode.TRACKING:
            error = np.abs(ref.q - q)
            if error.max() > self.config.max_start_error_rad:
                joint = int(np.argmax(error))
                if self.mode is not Mode.HOLD_FAR_FROM_REFERENCE:
                    event = (event + "; " if event else "") + (
                        f"the reference is {error[joint]:.3f} rad from the arm on joint {joint + 1} (at most "
                        f"{self.config.max_start_error_rad:g} to start tracking): holding until a reference "
                        "starts where the arm is"
                    )
                return self._hold(Mode.HOLD_FAR_FROM_REFERENCE, q, theta, theta_dot, event)
            self._check_start = False
            if self.mode is not Mode.TRACKING:
                self._reset_laws()
        else:
            error = np.abs(ref.q - q)
            if error.max() > self.config.max_tracking_error_rad:
                joint = int(np.argmax(error))
                self._tracking_lost = True
                event = (event + "; " if event else "") + (
                    f"tracking lost at t = {t:.3f} s: joint {joint + 1} is {error[joint]:.3f} rad from its "
                    f"reference (at most {self.config.max_tracking_error_rad:g}): holding until a new "
                    "reference"
                )
                return self._hold(Mode.HOLD_TRACKING_LOST, q, theta, theta_dot, event)
        self.mode = Mode.TRACKING
        self._hold_q = None
        measuring = self.tolerant_law is not None and self.latency.measuring
        law, standby = self.law, None
        if measuring and self.tolerant_law is not self.law:  # both compute (latency_mode.py)
            standby = self.tolerant_law
            if self.latency.mode is LatencyMode.TOLERANT:
                law, standby = standby, law
        keywords = {} if self._desired_table is None else {"desired": self._desired_table.at(t_ref)}
        tau, internals = law.update(t, q, v, theta, theta_dot, ref, self._period_s, **keywords)
        if measuring:
            code = float(LATENCY_MODES.index(self.latency.mode))
            internals = {
                **internals,
                "latency_mode": np.full(len(tau), code),
                "latency_p99_periods": np.full(len(tau), self.latency.p99_periods),
            }
        if standby is not None:
            other, _ = standby.update(t, q, v, theta, theta_dot, ref, self._period_s, **keywords)
            if self._switched_gains:
                step = tau - other
                joint = int(np.argmax(np.abs(step)))
                internals["latency_torque_step_nm"] = step
                event = (event + "; " if event else "") + (
                    f"torque step at the switch up to {abs(step[joint]):.3g} Nm (joint {joint + 1})"
                )
        self._switched_gains = False
        if self._friction is not None:
            compensation = self._friction.torque(ref.qd)
            tau = tau + compensation
            internals = {**internals, "tau_friction": compensation}
        return TickResult(tau, Mode.TRACKING, internals, event)

    def hold_after_fault(self, q: np.ndarray, theta: np.ndarray, theta_dot: np.ndarray) -> TickResult:
        """The hold command after the law failed this tick (a non-finite torque, say)."""
        self._reset_laws()
        return self._hold(Mode.HOLD_STALE_STATE, q, theta, theta_dot, None)

    def _hold(
        self, mode: Mode, q: np.ndarray, theta: np.ndarray, theta_dot: np.ndarray, event: str | None
    ) -> TickResult:
        self._switched_gains = False
        if self._hold_q is None or self.mode is not mode:
            self._hold_q = q.copy()
            self._hold_theta = theta.copy()
        self.mode = mode
        gravity = self._nominal.gravity(self._hold_q)
        theta_hold = self._hold_theta
        tau = (
            gravity
            + self.config.hold_stiffness_nm_per_rad * (theta_hold - theta)
            - self.config.hold_damping_nm_s_per_rad * theta_dot
        )
        return TickResult(tau, mode, {}, event)
