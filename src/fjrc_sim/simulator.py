"""The simulator core (no rclpy): configuration, torque saturation, hold, divergence, time.

One :class:`Simulator` owns the "true" plant (the nominal robot with the scenario's scale
factors) and advances it by one control period per call, with the motor torque held over
the period (zero-order hold, as a drive applies a 1 kHz command).

Hold (realtime mode, no command yet or none for ``command_timeout_s``): the drives switch
to a motor-side position hold, as an industrial drive does when its command stream stops,
and keep the motors where they were when the hold began:

    tau_hold = G(q) + J (w_h^2 (theta_hold - theta) - 2 zeta_h w_h theta')

``G(q)`` is the plant's own gravity, carried through the springs, so that in the steady
state K (theta_hold - q) = G(q) and the arm hangs still on the motors near where it was.
The PD acts on the motor side only (a drive's own encoder); link vibration is damped
through the springs by the motor-side damping ``2 zeta_h w_h J``. Hold torques saturate
like any other torque. A fresh command ends the hold at once (the controller is then in
charge of any transient).

Divergence: after each period the state is checked for non-finite values and against
bounds (joint range plus a margin, a multiple of the speed limits for link and motor, a
multiple of the torque limits for the elastic torque): the robot's plausibility bounds
(``config/robot.yaml``, ``robot.plausibility.*``, :mod:`fjrc_msgs_bridge.plausibility`), the same
numbers every node's state decoder uses. A failing step is not committed:
:class:`SimulationDiverged` is raised with the reason, and the simulator keeps the last
good state and refuses to advance further.

Sensors (``sensors.*``, :mod:`fjrc_sim.sensors`): :attr:`Simulator.measured_vector` is the
state as the drives report it (encoder counts, velocity estimates), read once at construction
and once after each committed period; with exact sensors (the default) it equals the plant's
state. The motor hold acts on it (a drive's own encoders); divergence is checked on the true
state.

Actuation delay (``actuation_delay_periods`` = d, default 0): the command given to
:meth:`Simulator.advance` for period k is applied during period k + d, through a FIFO of d
commands. It starts full of the torque the drives apply at start (G(q0)), so the first d
periods apply that. In realtime mode a hold period bypasses the FIFO (the drive's own loop);
the first command after a hold refills it with the torque the drives last applied, so a
resumed command stream again reaches the plant d periods after its first command.
:attr:`Simulator.applied_torque` is what the drives applied over the last period (the command
that came out of the FIFO, saturated, rate-limited); saturation is counted on it.

Drive protection (``drive.*``, :mod:`fjrc_sim.drive`, the last stage of every period): a
torque-rate limit per axis on what the drives apply (the FIFO's output or a hold torque, after
saturation), and a gearbox trip per axis when the true elastic torque |K (theta - q)| passes a
limit below the divergence bound. A tripped axis's drive applies the motor hold above, at the
plant's own state (fjrc_sim.drive says why), toward where its motor was at the trip, whatever the
commands say, until the elastic torque is back below a fraction of the limit and the commands
have been within limits for ``drive.recovery_periods``; then it follows them again.
:attr:`Simulator.drive_state` says which axes hold, :attr:`Simulator.drive_events` what the last
period tripped or recovered; :attr:`Simulator.rate_limited`, :attr:`Simulator.gearbox_trips` and
:attr:`Simulator.gearbox_hold_periods` count. So a loop driven unstable meets the drives' limits
before the divergence stop.
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from fjrc_msgs_bridge.parameters import (
    THREAD_PLACEMENT_KEYS,
    ParameterError,
    ParameterReader,
    config_dir,
    load_parameter_files,
)
from fjrc_msgs_bridge.runtime.latency import WINDOW_KEY
from fjrc_sim.drive import Drive, DriveEvent, DriveLimits, DriveMode
from fjrc_sim.friction import FrictionModel
from fjrc_sim.modes import (
    RK4_ACCURATE_OMEGA_H,
    RK4_FRICTION_MAX_RATE_H,
    friction_rate_per_s,
    friction_substeps,
    highest_angular_frequency,
    rk4_added_damping_ratio,
    rk4_substeps,
    sample_poses,
)
from fjrc_sim.plant import INTEGRATOR_IMPLEMENTATIONS, FlexibleJointPlant, PlantState
from fjrc_sim.robot import N_JOINTS, FlexibleJointRobot, RobotDescription
from fjrc_sim.sensors import Sensors, SensorSettings

NODE_NAME = "fjrc_sim"
MODES = ("lockstep", "realtime")
# Poses sampled inside the joint limits, besides the initial one, when looking for the
# stiffest mode: the wrist frequencies vary by 2x over the workspace (see fjrc_sim.modes).
POSES_FOR_STIFFEST_MODE = 64
# What the divergence check bounds, in the order of its rows (each one row per joint)
CHECKED_QUANTITIES = (
    "link position [rad]",
    "link speed [rad/s]",
    "motor speed [rad/s]",
    "elastic torque [Nm]",
)


class SimulationDiverged(RuntimeError):
    """The plant state became non-finite or left its bounds; the step was not committed."""


@dataclass(frozen=True)
class PlantScaling:
    """The plant parameters (``plant.*``) that make the simulated ("true") plant from the nominal
    model (``FlexibleJointRobot.build`` says what each does)."""

    link_inertia_scale: np.ndarray  # (6,) per URDF link, on its mass and inertia
    payload_mass_kg: float
    payload_com_offset_m: np.ndarray  # (3,) flange frame, added to robot.payload.com_from_flange_m
    stiffness_scale: np.ndarray  # (6,)
    damping_scale: np.ndarray  # (6,)


@dataclass(frozen=True)
class HoldGains:
    """Motor-side position hold when commands stop (see the module docstring)."""

    bandwidth_hz: float
    damping_ratio: float


@dataclass(frozen=True)
class SimulatorConfig:
    """What ``config/simulator.yaml`` says (node ``fjrc_sim``), validated."""

    mode: str
    control_period_s: float
    substeps: int  # RK4 sub-steps per period; 0 = choose from the stiffest mode
    integrator_implementation: str  # "compiled" (fjrc_kernel) or "numpy" (the reference), fjrc_sim.plant
    auto_substeps_max_damping_ratio: float  # bound on the damping RK4 may add (auto only)
    initial_q_rad: np.ndarray  # (6,)
    plant: PlantScaling
    friction: FrictionModel  # motor-side friction of the true plant (friction.*), fjrc_sim.friction
    command_timeout_s: float  # realtime: hold after this long without a command (wall time)
    hold: HoldGains
    duration_s: float  # stop at this sim time; 0 = run forever
    lockstep_republish_period_s: float  # lockstep: wall period of re-publishing until the first command
    diagnostics_period_s: float  # sim time between /diagnostics messages
    clock_period_s: float  # sim time between /clock messages, a whole number of control periods
    realtime_thread_priority: int  # realtime mode: SCHED_FIFO priority of the node's threads, 0 = none
    sensors: SensorSettings  # what the drives report (fjrc_sim.sensors); exact by default
    actuation_delay_periods: int  # a command is applied this many periods after it is given
    drive: DriveLimits = DriveLimits.none()  # the drives' rate limit and gearbox trip (fjrc_sim.drive)

    @property
    def control_period_ns(self) -> int:
        return round(self.control_period_s * 1e9)

    @property
    def clock_period_ns(self) -> int:
        return round(self.clock_period_s * 1e9)

    @classmethod
    def from_parameters(cls, read: ParameterReader) -> SimulatorConfig:
        period = read.number("control_period_s", positive=True)
        if abs(period * 1e9 - round(period * 1e9)) > 1e-6:
            raise ParameterError(f"'control_period_s' must be a whole number of nanoseconds, got {period}")
        clock_period = read.number("clock_period_s", positive=True)
        periods = clock_period / period
        if abs(periods - round(periods)) > 1e-9 or round(periods) < 1:
            raise ParameterError(
                f"'clock_period_s' must be a whole number (>= 1) of control periods ({period} s), "
                f"got {clock_period}"
            )
        return cls(
            mode=read.string("mode", choices=MODES),
            control_period_s=period,
            substeps=read.integer("substeps", minimum=0),
            integrator_implementation=read.string(
                "integrator_implementation", choices=INTEGRATOR_IMPLEMENTATIONS
            ),
            auto_substeps_max_damping_ratio=read.number("auto_substeps_max_damping_ratio", positive=True),
            initial_q_rad=read.vector("initial_q_rad", N_JOINTS),
            plant=PlantScaling(
                link_inertia_scale=read.vector("plant.link_inertia_scale", N_JOINTS, positive=True),
                payload_mass_kg=read.number("plant.payload_mass_kg", non_negative=True),
                payload_com_offset_m=read.vector("plant.payload_com_offset_m", 3, default=(0.0, 0.0, 0.0)),
                stiffness_scale=read.vector("plant.stiffness_scale", N_JOINTS, positive=True),
                damping_scale=read.vector("plant.damping_scale", N_JOINTS, non_negative=True),
            ),
            friction=FrictionModel.from_parameters(read, N_JOINTS),
            command_timeout_s=read.number("command_timeout_s", positive=True),
            hold=HoldGains(
                bandwidth_hz=read.number("hold.bandwidth_hz", positive=True),
                damping_ratio=read.number("hold.damping_ratio", positive=True),
            ),
            duration_s=read.number("duration_s", non_negative=True),
            lockstep_republish_period_s=read.number("lockstep_republish_period_s", positive=True),
            diagnostics_period_s=read.number("diagnostics_period_s", positive=True),
            clock_period_s=clock_period,
            realtime_thread_priority=read.integer("realtime_thread_priority", minimum=0, maximum=99),
            sensors=SensorSettings.from_parameters(read),
            actuation_delay_periods=read.integer("actuation_delay_periods", 0, minimum=0),
            drive=DriveLimits.from_parameters(read, N_JOINTS),
        )


def read_configuration(params: Mapping[str, Any]) -> tuple[SimulatorConfig, RobotDescription]:
    """Simulator configuration and robot description from the node's flat parameters;
    any parameter neither reads is rejected by name, but the node's own (thread placement, the
    latency window), which the node reads."""
    read = ParameterReader(params, NODE_NAME)
    description = RobotDescription.from_parameters(read)
    config = SimulatorConfig.from_parameters(read)
    read.reject_unknown((*THREAD_PLACEMENT_KEYS, WINDOW_KEY))
    return config, description


def build_plant_robot(description: RobotDescription, scaling: PlantScaling) -> FlexibleJointRobot:
    """The simulated robot: nominal description with the scenario's plant parameters."""
    return FlexibleJointRobot.build(
        description,
        link_inertia_scale=scaling.link_inertia_scale,
        payload_mass_kg=scaling.payload_mass_kg,
        payload_com_offset_m=scaling.payload_com_offset_m,
        stiffness_scale=scaling.stiffness_scale,
        damping_scale=scaling.damping_scale,
    )


@dataclass(frozen=True)
class IntegratorChoice:
    """Sub-steps per control period and what they mean for the stiffest mode (and friction's pole)."""

    substeps: int
    max_angular_frequency_rad_s: float  # over the initial pose and the sampled poses
    omega_h: float  # w_max * sub-step, rad
    added_damping_ratio: float  # RK4's on the stiffest mode
    friction_rate_per_s: float = 0.0  # max_i(slope_i / J_i) of the friction, 0 without (fjrc_sim.modes)
    friction_decides: bool = False  # the friction rule asked for more sub-steps than the elastic one

    def summary(self, period_s: float) -> str:
        text = (
            f"RK4, {self.substeps} sub-steps of {period_s / self.substeps * 1e6:.1f} us per "
            f"{period_s * 1e3:g} ms period; stiffest mode {self.max_angular_frequency_rad_s:.0f} rad/s "
            f"({self.max_angular_frequency_rad_s / (2 * math.pi):.0f} Hz): w h = {self.omega_h:.3f}, "
            f"RK4 adds a damping ratio of {self.added_damping_ratio:.1e}"
        )
        if self.friction_decides:
            rate_h = self.friction_rate_per_s * period_s / self.substeps
            text += (
                f"; friction decides: its stiffest pole {self.friction_rate_per_s:.0f} /s "
                f"(Fs / (w_eps J)) gives h x rate = {rate_h:.3f} <= {RK4_FRICTION_MAX_RATE_H}"
            )
        return text


def choose_substeps(robot: FlexibleJointRobot, config: SimulatorConfig) -> IntegratorChoice:
    """Sub-steps from the stiffest free elastic mode of the plant actually simulated and, with
    friction, from its stiffest friction pole.

    ``substeps: 0`` takes the fewest with w_max h <= 1 and an added damping ratio at most
    ``auto_substeps_max_damping_ratio``, or more if friction needs h max_i(slope_i / J_i) <=
    RK4_FRICTION_MAX_RATE_H (:func:`fjrc_sim.modes.friction_substeps`); an explicit count is
    accepted if it meets w_max h <= 1 and the friction rule.
    """
    poses = [config.initial_q_rad] + sample_poses(robot, POSES_FOR_STIFFEST_MODE)
    w_max = highest_angular_frequency(robot, poses)
    period = config.control_period_s
    rate, friction_needed = 0.0, 1
    if not config.friction.is_zero:
        rate = friction_rate_per_s(config.friction.max_slope_nm_s_per_rad, robot.reflected_inertia_kg_m2)
        friction_needed = friction_substeps(rate, period)
    if config.substeps == 0:
        elastic = rk4_substeps(w_max, period, config.auto_substeps_max_damping_ratio)
        substeps = max(elastic, friction_needed)
    else:
        elastic = substeps = config.substeps
        omega_h = w_max * period / substeps
        if omega_h > RK4_ACCURATE_OMEGA_H:
            needed = max(math.ceil(w_max * period / RK4_ACCURATE_OMEGA_H), friction_needed)
            raise ParameterError(
                f"'substeps': {substeps} sub-steps give w_max h = {omega_h:.2f} on this plant's stiffest "
                f"mode ({w_max:.0f} rad/s), above {RK4_ACCURATE_OMEGA_H}: use at least {needed}, "
                "or 0 to choose"
            )
        if substeps < friction_needed:
            raise ParameterError(
                f"'substeps': {substeps} sub-steps give h x rate = {rate * period / substeps:.2f} on this "
                f"plant's stiffest friction pole ({rate:.0f} /s, Fs / (w_eps J)), above "
                f"{RK4_FRICTION_MAX_RATE_H}: use at least {friction_needed}, or 0 to choose"
            )
    omega_h = w_max * period / substeps
    return IntegratorChoice(
        substeps, w_max, omega_h, float(rk4_added_damping_ratio(omega_h)), rate, friction_needed > elastic
    )


class Simulator:
    """Advances the true plant one control period at a time (see the module docstring)."""

    def __init__(self, config: SimulatorConfig, description: RobotDescription) -> None:
        self.config = config
        self.robot = build_plant_robot(description, config.plant)
        q0 = config.initial_q_rad
        low, high = self.robot.lower_limit_rad, self.robot.upper_limit_rad
        if np.any(q0 < low) or np.any(q0 > high):
            raise ParameterError(f"'initial_q_rad' {q0.tolist()} is outside the joint limits {low} .. {high}")
        self.integrator = choose_substeps(self.robot, config)
        self.plant = FlexibleJointPlant.at_rest(
            self.robot, q0, config.integrator_implementation, config.friction
        )
        self._period_ns = config.control_period_ns  # a property that rounds: read once
        self._period_s = self._period_ns * 1e-9
        self._torque_limit = description.drives.torque_limit_nm.copy()
        self._negative_torque_limit = -self._torque_limit
        self._hold_stiffness = (
            self.robot.reflected_inertia_kg_m2 * (2 * math.pi * config.hold.bandwidth_hz) ** 2
        )
        self._hold_damping = (
            self.robot.reflected_inertia_kg_m2
            * 2
            * config.hold.damping_ratio
            * 2
            * math.pi
            * config.hold.bandwidth_hz
        )
        self._bounds = self._divergence_bounds()
        plausibility = description.plausibility
        config.drive.check(self._torque_limit, plausibility.torque_limit_factor, description.joint_names)
        self.drive = Drive(config.drive, self._torque_limit, self._period_s)
        self.drive_events: tuple[DriveEvent, ...] = ()  # what the last committed period tripped or recovered
        # the divergence bounds with the elastic torque's narrowed to the gearbox limits (those
        # that are on): a state inside them neither diverges nor trips (the limits are below)
        self._trip_width = self._bounds[2].copy()
        h_rows = slice(3 * N_JOINTS, 4 * N_JOINTS)
        gearbox = config.drive.gearbox_torque_limit_nm
        self._trip_width[h_rows] = np.where(gearbox > 0.0, gearbox, self._trip_width[h_rows])
        self.step_count = 0
        self.applied_torque = self.robot.gravity(q0)  # what the drives apply: holds the arm at rest
        # what the next period's torque is clipped to: the torque limits, within the rate limit
        self._low, self._high = self._negative_torque_limit, self._torque_limit
        if self.drive.rate_limits:
            self._low, self._high = self.drive.torque_window(self.applied_torque, self._low, self._high)
        self.saturations = np.zeros(N_JOINTS, dtype=np.int64)  # periods each joint's torque was clipped
        self.hold_periods = 0
        self.command_timeouts = 0
        self._command: np.ndarray | None = None
        self._command_time_s = -math.inf
        self._hold_theta: np.ndarray | None = None
        self._diverged: str | None = None
        # the drives' readings (module docstring); exact sensors read the plant's state itself
        gear_ratio = description.drives.gear_ratio
        self.sensors = Sensors(config.sensors, gear_ratio, self._period_s, self.plant.state_vector)
        self._exact_sensors = self.sensors.is_exact
        # actuation delay: the commands given but not yet applied, oldest first
        self._delay = config.actuation_delay_periods
        self._pending: deque[np.ndarray] = deque(self.applied_torque.copy() for _ in range(self._delay))

    @classmethod
    def from_files(
        cls, extra_files: Iterable[str | os.PathLike] = (), overrides: Mapping[str, Any] | None = None
    ) -> Simulator:
        """The simulator the node would build, without ROS: ``config/robot.yaml``,
        ``config/simulator.yaml``, then ``extra_files`` (e.g. a scenario), then ``overrides``
        (flat dotted names, e.g. ``{"plant.payload_mass_kg": 0.0}``); unknown keys are rejected."""
        files = [config_dir() / "robot.yaml", config_dir() / "simulator.yaml", *extra_files]
        params = load_parameter_files(files, NODE_NAME)
        params.update(overrides or {})
        return cls(*read_configuration(params))

    # -- time -------------------------------------------------------------------------
    @property
    def time_ns(self) -> int:
        return self.step_count * self._period_ns

    @property
    def time_s(self) -> float:
        return self.time_ns * 1e-9

    @property
    def hold_theta(self) -> np.ndarray | None:
        """Motor positions being held (6,), rad, or None when commands are in charge."""
        return None if self._hold_theta is None else self._hold_theta.copy()

    @property
    def state(self) -> PlantState:
        return self.plant.state

    @property
    def measured_vector(self) -> np.ndarray:
        """Read-only (24,) [q, q', theta, theta'] as the drives report the current state (module
        docstring): with exact sensors the plant's ``state_vector`` itself."""
        return self.plant.state_vector if self._exact_sensors else self.sensors.reading

    @property
    def pending_commands(self) -> tuple[np.ndarray, ...]:
        """The commands given but not yet applied (actuation delay), oldest first: copies."""
        return tuple(command.copy() for command in self._pending)

    @property
    def divergence_bounds(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """``{quantity: (low, high)}``, each (6,), over :data:`CHECKED_QUANTITIES`: a step that
        leaves them is refused (module docstring)."""
        _, centre, half_width = self._bounds
        low, high = centre - half_width, centre + half_width
        rows = [slice(i * N_JOINTS, (i + 1) * N_JOINTS) for i in range(len(CHECKED_QUANTITIES))]
        return {quantity: (low[r], high[r]) for quantity, r in zip(CHECKED_QUANTITIES, rows)}

    # -- stepping ---------------------------------------------------------------------
    def advance(self, command: np.ndarray) -> None:
        """One control period: ``command`` (6,), Nm, goes into the actuation delay's FIFO and the
        one that comes out (``command`` itself without delay) is applied, saturated per joint and
        rate-limited, on the axes whose drive follows the commands (module docstring)."""
        resumed = self._hold_theta is not None
        self._hold_theta = None
        if not self._delay:
            self._integrate(command, command)
            return
        if resumed:  # the drives held: the resumed stream starts behind what they applied last
            self._pending = deque(self.applied_torque.copy() for _ in range(self._delay))
        self._integrate(self._pending[0], self._pending[0])
        self._pending.popleft()
        self._pending.append(np.array(command, dtype=float))

    def submit(self, command: np.ndarray, now_s: float) -> None:
        """Realtime mode: a new command (6,), Nm, received at wall time ``now_s``."""
        self._command = np.array(command, dtype=float)
        self._command_time_s = now_s

    def advance_realtime(self, now_s: float) -> None:
        """Realtime mode: one period with the last command, or the hold if it is missing or stale."""
        fresh = self._command is not None and now_s - self._command_time_s <= self.config.command_timeout_s
        if fresh:
            self.advance(self._command)
            return
        if self._hold_theta is None:
            if self._command is not None:
                self.command_timeouts += 1
            self._hold_theta = self.measured_vector[2 * N_JOINTS : 3 * N_JOINTS].copy()
        self.hold_periods += 1
        self._integrate(self.hold_torque(), None)

    def hold_torque(self) -> np.ndarray:
        """tau_hold of the module docstring at the measured state (before saturation), Nm, toward
        the realtime hold's motor positions (the motors' own where none is held)."""
        return self._hold_torque_toward(self._hold_theta)

    def _hold_torque_toward(self, target: np.ndarray | None, x: np.ndarray | None = None) -> np.ndarray:
        """tau_hold toward ``target`` (None: the motors' own positions) at the state ``x``, by
        default the measured one."""
        x, n = self.measured_vector if x is None else x, N_JOINTS
        q, theta, theta_dot = x[:n], x[2 * n : 3 * n], x[3 * n :]
        if target is None:
            target = theta
        return (
            self.robot.gravity(q)
            + self._hold_stiffness * (target - theta)
            - self._hold_damping * theta_dot
        )

    def _protective_hold_torque(self, target: np.ndarray) -> np.ndarray:
        """tau_hold of a tripped drive (fjrc_sim.drive) at the plant's own state: a drive's position
        and velocity loop runs on its motor encoder many times per control period, with none of the
        lag of the 1 kHz velocity estimate it reports (sensors.*); that lag at the wrist's elastic
        modes would make the hold's damping feed them."""
        return self._hold_torque_toward(target, self.plant.state_vector)

    @property
    def drive_state(self) -> tuple[DriveMode, ...]:
        """Each axis's drive mode (fjrc_sim.drive): following the commands or in its protective hold."""
        return self.drive.modes

    @property
    def rate_limited(self) -> np.ndarray:
        """(6,) periods each axis's applied torque was clipped by its torque-rate limit."""
        return self.drive.rate_limited

    @property
    def gearbox_trips(self) -> np.ndarray:
        """(6,) gearbox trips of each axis."""
        return self.drive.gearbox_trips

    @property
    def gearbox_hold_periods(self) -> np.ndarray:
        """(6,) periods each axis's drive was in its protective hold."""
        return self.drive.gearbox_hold_periods

    def _integrate(self, torque: np.ndarray, command: np.ndarray | None) -> None:
        """One period applying ``torque`` (the FIFO's output, or the realtime hold's torque with
        ``command`` None) through the drives: their protective hold, saturation, rate limit."""
        if self._diverged is not None:
            raise SimulationDiverged(f"the simulation diverged earlier ({self._diverged}); it cannot advance")
        drive = self.drive
        if drive.any_holding:  # the tripped axes apply their own hold toward where they tripped
            torque = np.where(drive.holding, self._protective_hold_torque(drive.hold_theta), torque)
        # saturation and the rate limit at once (the drive's window); told apart only if they clip
        clipped = np.minimum(np.maximum(torque, self._low), self._high)
        if (clipped != torque).any():
            saturated = np.minimum(np.maximum(torque, self._negative_torque_limit), self._torque_limit)
            clipped_by_limits = saturated != torque
            if clipped_by_limits.any():
                self.saturations += clipped_by_limits
            if drive.rate_limits:
                drive.count_rate_limited(clipped, saturated)
        # the state vector alone: a PlantState (four arrays and an object) only if it is needed
        before = self.plant.state_vector.copy()
        self.plant.advance(clipped, self._period_s, self.integrator.substeps)
        checked = self._bounds[0] @ self.plant.state_vector
        deviation = np.abs(checked - self._bounds[1])
        calm = (deviation <= self._trip_width).all()  # False for NaN
        if not calm:
            reason = self._check_state(checked, deviation)
            if reason is not None:
                self._diverged = f"t = {(self.step_count + 1) * self._period_s:.3f} s: {reason}"
                self.plant.state = PlantState.from_vector(before)
                raise SimulationDiverged(self._diverged)
        self.applied_torque = clipped
        self.step_count += 1
        if not self._exact_sensors:
            self.sensors.measure(self.plant.state_vector)
        if drive.rate_limits:
            limits = self._negative_torque_limit, self._torque_limit
            self._low, self._high = drive.torque_window(clipped, *limits)
        if drive.any_holding or not calm:  # a trip or a recovery to decide
            n = N_JOINTS
            # an axis that trips holds its motor where it is, or where the realtime hold holds it
            targets = self.plant.state_vector[2 * n : 3 * n] if self._hold_theta is None else self._hold_theta
            self.drive_events = drive.after_period(self.time_s, checked[3 * n :], targets, command, clipped)
        elif self.drive_events:
            self.drive_events = ()

    # -- divergence ---------------------------------------------------------------------
    def _divergence_bounds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(check matrix, centre, half-width): the state is sane iff |C x - centre| <= half-width."""
        n = N_JOINTS
        d = self.robot.description.plausibility
        eye, zero = np.eye(n), np.zeros((n, n))
        k = np.diag(self.robot.stiffness_nm_per_rad)
        # rows: q, q', theta', h = K (theta - q)
        matrix = np.block(
            [
                [eye, zero, zero, zero],
                [zero, eye, zero, zero],
                [zero, zero, zero, eye],
                [-k, zero, k, zero],
            ]
        )
        low, high = self.robot.lower_limit_rad, self.robot.upper_limit_rad
        speed = d.speed_limit_factor * self.robot.velocity_limit_rad_per_s
        centre = np.concatenate([(low + high) / 2, np.zeros(3 * n)])
        half_width = np.concatenate(
            [
                (high - low) / 2 + d.joint_limit_margin_rad,
                speed,
                speed,
                d.torque_limit_factor * self._torque_limit,
            ]
        )
        return matrix, centre, half_width

    def _check_state(self, value: np.ndarray, deviation: np.ndarray) -> str | None:
        """None if the state is finite and inside its bounds, otherwise why not; ``value`` is the
        check matrix times the plant's state vector, ``deviation`` its distance from the centre."""
        _, centre, half_width = self._bounds
        x = self.plant.state_vector
        if (deviation <= half_width).all():  # False for NaN
            return None
        if not np.all(np.isfinite(x)):
            return "the plant state is not finite"
        names = self.robot.description.joint_names
        index = int(np.argmax(deviation - half_width))
        quantity, joint = CHECKED_QUANTITIES[index // N_JOINTS], names[index % N_JOINTS]
        return (
            f"{quantity} of {joint} is {value[index]:.4g}, outside "
            f"[{centre[index] - half_width[index]:.4g}, {centre[index] + half_width[index]:.4g}]"
        )
