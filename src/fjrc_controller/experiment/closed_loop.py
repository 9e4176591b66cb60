"""One closed loop without ROS: the simulator core, the controller's supervisor and a law.

What ``fjrc-run`` runs over four nodes, here in one thread as fast as the cores go: the
simulator node's core, :class:`fjrc_sim.simulator.Simulator` (torque saturation, the drives'
hold, divergence bounds, its lockstep and realtime command semantics), and the controller
node's, :class:`fjrc_controller.control.supervisor.Supervisor` with a law, fed each state the
way the controller node feeds it: ``update`` on the state's stamp with the controller's clock
at that stamp, the hold after a non-finite torque, ``work_ahead`` once the command is out.
:meth:`ClosedLoop.from_files` builds both from the files the nodes read (``robot.yaml`` and
``simulator.yaml``; ``robot.yaml``, ``lmi.yaml`` and ``controller.yaml``), a condition of
``config/conditions/`` on top of each, then a scenario of ``config/scenarios/``, then overrides,
the way ``fjrc-run`` layers a condition, a scenario and its run file: a condition and a scenario
mean the same plant and law here as in a run.

Timing (:class:`LoopOptions`): the supervisor gets the reference at the first tick at or after
sim time ``arrives_s`` (it holds before, as a controller that has none yet), with the reference's
time 0 at sim time ``start_s`` (``fjrc-run``: the first state answered, then its trajectory node's
``start_delay_s``). Commands, ``delay_periods``:

- 0, lockstep: the command computed from the state at t_k drives the period from t_k
  (``Simulator.advance``), as the lockstep simulator node applies each answer. Nothing is lost
  there (a lost command stalls that loop until the controller sends it again), so
  ``share_lost`` must be 0 and there are no ``bursts``.
- d >= 1, realtime, on a synthetic clock equal to sim time: the command computed from the
  state at t_k arrives at t_{k+d} (``Simulator.submit``) and drives the periods from there on
  (``Simulator.advance_realtime`` at the period's end); d = 1 is a loop across processes that
  answers each state within its period. A seeded share of commands never arrives
  (``share_lost``): the previous command stays in force until it is older than the simulator's
  ``command_timeout_s``, then the drives hold (``command_timeouts``). Before the first command
  arrives the drives hold (no timeout).
- ``delay_jitter_periods`` = (lo, hi), realtime, a loaded machine: each command's delay is drawn
  in [lo, hi] periods; the drives take the newest command they have received, newest by the state
  it answers (its stamp): one arriving after a newer one is never applied.
- ``bursts`` (realtime, with either): the machine stalls, the controller computes nothing during
  a burst (those period rows: ``computed`` False, a NaN command, the supervisor's mode unchanged)
  and nothing arrives at the drives until its end.

The schedule, its rules and the seeded draws' order: :mod:`fjrc_controller.experiment.latency_schedule`.

Each period row records the age of the command in force (``command_age_periods``: the period it
drives minus the state period it answers, 0 in lockstep, -1 where the drives hold) before the
simulator's own ``actuation_delay_periods``, which delays what the drives apply by its periods more.
In a realtime loop the supervisor is fed that age after each period, from the first command on (inf
where the drives hold, fresh where a newer command took effect), as the controller node is fed the
drives' reports on /fjrc_sim/command_latency: its latency-tolerant mode
(:mod:`fjrc_controller.control.latency_mode`) decides on them, and each period row records the mode
(``latency_mode``); in lockstep nothing is fed.

The supervisor is fed what the simulator's drives report (``Simulator.measured_vector``: the
encoders' counts and the drives' velocity estimates, ``fjrc_sim.sensors``), as the controller node is
fed /joint_states and /motor_states; the state rows, and every error computed from them, are the true
plant state (/sim/true_joint_states in a bag). With exact sensors the two are the same numbers.

The record (:class:`LoopRun`) is laid out as a bag of the run: state rows 0..N (the initial state,
then the state after each of the N periods run) and period rows 0..N-1 (the command computed
from state row k, the torque the drives applied over period k, the supervisor's mode, the law's
internals). A period whose step diverges is not committed (the simulator refuses it): the run
stops there, N counts the committed periods. Per-tick work is what the two nodes do plus copies
into preallocated arrays; the reference samples, the tool errors and the summary are computed
once at the end.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fjrc_controller.control.latency_mode import LATENCY_MODES, tolerant_law_from_parameters
from fjrc_controller.control.laws import ControlLaw, law_from_parameters
from fjrc_controller.control.supervisor import Mode, Supervisor, SupervisorConfig
from fjrc_controller.experiment.latency_schedule import (
    checked_bursts,
    checked_jitter,
    checked_seed,
    command_schedule,
)
from fjrc_controller.experiment.scenario import Condition, Scenario
from fjrc_controller.experiment.torque_rate import torque_rate_rms_percent
from fjrc_controller.trajectory.reference import SplineReference
from fjrc_msgs_bridge.parameters import ParameterReader, config_dir, load_parameter_files
from fjrc_sim.robot import N_JOINTS, FlexibleJointRobot, RobotDescription
from fjrc_sim.simulator import NODE_NAME as SIM_NODE
from fjrc_sim.simulator import SimulationDiverged, Simulator, build_plant_robot, read_configuration

CONTROLLER_NODE = "fjrc_controller"
# the nodes' own parameter files, in the order fjrc-run passes them (fjrc_controller.experiment.run)
SIM_FILES = ("robot.yaml", "simulator.yaml")
CONTROLLER_FILES = ("robot.yaml", "lmi.yaml", "controller.yaml")
MODES = tuple(Mode)  # LoopRun.mode holds indices into this
_MODE_CODE = {mode: code for code, mode in enumerate(MODES)}
_TRACKING_LOST = _MODE_CODE[Mode.HOLD_TRACKING_LOST]

ScenarioLike = str | os.PathLike | Scenario | None
ConditionLike = str | os.PathLike | Condition | None


def scenario_files(scenario: ScenarioLike) -> list[Path]:
    """The parameter file of ``scenario`` (a name of ``config/scenarios/``, a path, a loaded
    :class:`Scenario`), or none for None."""
    if scenario is None:
        return []
    if not isinstance(scenario, Scenario):
        scenario = Scenario.load(str(scenario))
    return [scenario.path]


def condition_files(condition: ConditionLike) -> list[Path]:
    """The parameter file of ``condition`` (a name of ``config/conditions/``, a path, a loaded
    :class:`Condition`), or none for None (the ideal condition: the nodes' files alone)."""
    if condition is None:
        return []
    if not isinstance(condition, Condition):
        condition = Condition.load(str(condition))
    return [condition.path]


def sim_parameters(
    scenario: ScenarioLike = None,
    overrides: Mapping[str, Any] | None = None,
    condition: ConditionLike = None,
) -> dict[str, Any]:
    """The simulator node's flat parameters in a run of ``scenario`` under ``condition``: its
    files, the condition's, the scenario's, then ``overrides`` (flat dotted names, e.g.
    ``{"plant.payload_mass_kg": 0.0}``)."""
    files = [config_dir() / name for name in SIM_FILES]
    files += condition_files(condition) + scenario_files(scenario)
    params = load_parameter_files(files, SIM_NODE)
    params.update(overrides or {})
    return params


def controller_parameters(
    scenario: ScenarioLike = None,
    overrides: Mapping[str, Any] | None = None,
    condition: ConditionLike = None,
) -> dict[str, Any]:
    """The controller node's flat parameters in a run of ``scenario``, as :func:`sim_parameters`."""
    files = [config_dir() / name for name in CONTROLLER_FILES]
    files += condition_files(condition) + scenario_files(scenario)
    params = load_parameter_files(files, CONTROLLER_NODE)
    params.update(overrides or {})
    return params


def plant_robot(
    scenario: ScenarioLike = None,
    overrides: Mapping[str, Any] | None = None,
    condition: ConditionLike = None,
) -> FlexibleJointRobot:
    """The robot the simulator simulates in ``scenario`` (the nominal one with the scenario's plant
    scale factors), built as the simulator builds it, without the rest of a simulator."""
    config, description = read_configuration(sim_parameters(scenario, overrides, condition))
    return build_plant_robot(description, config.plant)


@dataclass(frozen=True)
class LoopOptions:
    """How one run goes (module docstring): sim seconds, reference timing, the commands' latency
    (delay, drawn delays, bursts, loss), what is recorded beyond the states and torques."""

    duration_s: float
    arrives_s: float = 0.0  # sim time from which the supervisor has the reference
    start_s: float = 0.0  # sim time of the reference's time 0
    delay_periods: int = 0  # 0: lockstep; d >= 1: realtime, each command arrives d periods after its state
    # realtime: (lo, hi), each command's delay drawn in [lo, hi] periods (delay_periods left at 0)
    delay_jitter_periods: tuple[int, int] | None = None
    bursts: tuple[tuple[float, float], ...] = ()  # realtime: (start_s, duration_s) the machine stalls
    share_lost: float = 0.0  # realtime: share of commands that never arrive
    seed: int = 0  # of the draws that lose commands and of the drawn delays
    internals: tuple[str, ...] | None = None  # the law's signals to record: None = all, () = none
    link_acceleration: bool = False  # record q'' at each tick's state (LoopRun.link_acceleration)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ValueError(f"duration_s must be > 0 s, got {self.duration_s}")
        for name in ("arrives_s", "start_s"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)}")
        delay = self.delay_periods
        if isinstance(delay, bool) or not isinstance(delay, int) or delay < 0:
            raise ValueError(f"delay_periods must be a whole number >= 0, got {self.delay_periods!r}")
        # frozen: the checked forms (tuples, ints) replace what was given
        object.__setattr__(self, "delay_jitter_periods", checked_jitter(self.delay_jitter_periods))
        object.__setattr__(self, "bursts", checked_bursts(self.bursts))
        object.__setattr__(self, "seed", checked_seed(self.seed))
        if self.delay_jitter_periods is not None and delay:
            raise ValueError(
                f"delay_periods must be 0 with delay_jitter_periods (the delays are drawn from "
                f"{self.delay_jitter_periods}), got {delay}"
            )
        if not 0.0 <= self.share_lost <= 1.0:
            raise ValueError(f"share_lost must be in [0, 1], got {self.share_lost}")
        lockstep = "in lockstep a lost command or a stall stalls the loop until the controller answers"
        if self.share_lost and not self.realtime:
            raise ValueError(
                f"share_lost needs delay_periods >= 1 or delay_jitter_periods: {lockstep}, nothing is lost"
            )
        if self.bursts and not self.realtime:
            raise ValueError(f"bursts need delay_periods >= 1 or delay_jitter_periods: {lockstep}")

    @property
    def realtime(self) -> bool:
        """Commands arrive on a schedule (module docstring), not in lockstep."""
        return self.delay_periods >= 1 or self.delay_jitter_periods is not None


@dataclass(frozen=True)
class LoopSummary:
    """What a run's users measure. Errors are over the states the loop reached (state rows
    1..N: row 0 is the given initial state); "moving": those with the reference's time in
    [0, its duration]. NaN where no state qualifies."""

    periods: int  # committed
    tool_rms_m: float  # |FK(q_d) - FK(q)| of the nominal model, as fjrc-run's metrics
    tool_max_m: float
    moving_tool_rms_m: float
    moving_tool_max_m: float
    joint_rms_rad: float  # of q_d - q over every joint and state
    joint_max_rad: float
    joint_rms_per_joint_rad: np.ndarray  # (6,)
    moving_joint_rms_per_joint_rad: np.ndarray  # (6,)
    peak_commanded_torque_nm: np.ndarray  # (6,) max |tau| the supervisor commanded
    peak_applied_torque_nm: np.ndarray  # (6,) max |tau| the drives applied (saturated, or their hold)
    # (6,) RMS change of the commanded torque per period, % of each axis's peak |tau| commanded
    # (fjrc_controller.experiment.torque_rate, as in fjrc-run's metrics)
    torque_rate_rms_percent: np.ndarray
    peak_integral_rad_s: np.ndarray  # (6,) max |Int(e)|; NaN if the law has none or it was not recorded
    saturated_periods: np.ndarray  # (6,) periods each joint's torque was clipped (the simulator's count)
    hold_periods: int  # periods the drives held (realtime: no fresh command)
    hold_share: float  # of the periods run, the share the drives held; NaN if none was run
    max_command_age_periods: int  # the oldest command in force over a period (command_age_periods), -1: none
    periods_not_computed: int  # ticks a burst stalled the controller
    commands_superseded: int  # arrived with or after a newer one: never applied
    command_timeouts: int  # the simulator's count: holds entered after a command had been in force
    commands_lost: int
    non_finite_commands: int  # the law's torque was not finite: the supervisor's hold was sent instead
    latency_switches: int  # changes of the supervisor's latency mode from one tick to the next
    # (len(LATENCY_MODES),) ticks in each latency mode (normal, latency_tolerant, hold_latency)
    latency_mode_periods: np.ndarray
    tracking_lost_at_s: float | None  # first tick in the supervisor's tracking-error stop
    divergence: str | None  # why the simulator refused a step, None if it never did

    @property
    def diverged(self) -> bool:
        return self.divergence is not None

    @property
    def torque_rate_rms_percent_max(self) -> float:
        """The chattering figure of the run: :attr:`torque_rate_rms_percent`'s largest axis."""
        return float(np.max(self.torque_rate_rms_percent))


@dataclass
class LoopRun:
    """The record of one run (module docstring): N + 1 state rows, N period rows."""

    t: np.ndarray  # (N+1,) sim time of each state, s
    q: np.ndarray  # (N+1, 6) link position, rad
    v: np.ndarray
    theta: np.ndarray  # (N+1, 6) motor position, rad
    theta_dot: np.ndarray
    measured: np.ndarray  # (N+1, 24) [q, q', theta, theta'] the drives reported: the supervisor's input
    q_ref: np.ndarray  # (N+1, 6) the reference at each state's time (held before its start, after its end)
    qd_ref: np.ndarray
    qdd_ref: np.ndarray
    tool_error_m: np.ndarray  # (N+1,) |FK(q_ref) - FK(q)|, nominal model
    tau_commanded: np.ndarray  # (N, 6) computed from state row k, Nm
    tau_applied: np.ndarray  # (N, 6) what the drives applied over period k (saturated; their hold), Nm
    mode: np.ndarray  # (N,) int8, index into MODES: the supervisor's mode at tick k
    latency_mode: np.ndarray  # (N,) int8, index into LATENCY_MODES: the supervisor's latency mode at tick k
    drive_hold: np.ndarray  # (N,) bool: the drives held over period k (realtime, no fresh command)
    lost: np.ndarray  # (N,) bool: command k never arrived (one still in flight at the end is not lost)
    computed: np.ndarray  # (N,) bool: the controller answered state k (False: a burst stalled it)
    # (N,) int: periods from state k to the arrival of its command at the drives (0 in lockstep; bursts
    # included; also for a lost one, when it was due), -1 where none was computed
    arrival_delay_periods: np.ndarray
    # (N,) int: period k minus the state period the command in force over period k answers, -1 where
    # the drives held (no command yet, or the last one timed out); 0 in lockstep
    command_age_periods: np.ndarray
    superseded: np.ndarray  # (N,) bool: command k arrived with or after a newer one: never applied
    internals: dict[str, np.ndarray]  # name -> (N, ...), NaN at ticks the law did not compute (holds)
    # (N, 6) q'' at state row k from the plant's own dynamics (FlexibleJointPlant.derivative; the
    # link acceleration depends on the state only), if LoopOptions.link_acceleration, else None
    link_acceleration: np.ndarray | None
    summary: LoopSummary
    events: list[tuple[float, str]] = field(default_factory=list)  # (t, what the supervisor said once)

class ClosedLoop:
    """A fresh simulator and supervisor, run once (:meth:`run`) over a reference."""

    def __init__(self, simulator: Simulator, supervisor: Supervisor, nominal: FlexibleJointRobot) -> None:
        """``nominal``: the controller's model (the supervisor's and the law's), for the tool errors."""
        if simulator.step_count:
            raise ValueError(
                f"the simulator has advanced {simulator.step_count} periods: a loop starts from a new one"
            )
        sim_period, controller_period = simulator.config.control_period_s, supervisor.config.control_period_s
        if sim_period != controller_period:
            raise ValueError(
                f"the simulator's control_period_s ({sim_period}) and the controller's "
                f"({controller_period}) differ"
            )
        self.simulator = simulator
        self.supervisor = supervisor
        self.nominal = nominal
        self._ran = False

    @classmethod
    def from_files(
        cls,
        scenario: ScenarioLike = None,
        *,
        law: str | ControlLaw | None = None,
        initial_q_rad: np.ndarray | None = None,
        sim_overrides: Mapping[str, Any] | None = None,
        controller_overrides: Mapping[str, Any] | None = None,
        condition: ConditionLike = None,
    ) -> ClosedLoop:
        """The loop of a run of ``scenario`` under ``condition`` (None: the nodes' files alone, the
        ideal condition) from the nodes' files (module docstring).

        ``law``: None takes the controller's parameters' (the scenario's, else controller.yaml's), a
        name replaces it as ``fjrc-run --law`` does, both with the law's latency-tolerant instance as
        the node builds it; a law object is used as it is (built on the nominal model of robot.yaml),
        with its gains whatever the latency. ``initial_q_rad``: where the arm starts at rest (fjrc-run: the
        reference's start), else the simulator's ``initial_q_rad``."""
        sim_overrides = dict(sim_overrides or {})
        if initial_q_rad is not None:
            sim_overrides["initial_q_rad"] = np.asarray(initial_q_rad, dtype=float).tolist()
        controller_overrides = dict(controller_overrides or {})
        if isinstance(law, str):
            controller_overrides["law"] = law
        simulator = Simulator.from_files(condition_files(condition) + scenario_files(scenario), sim_overrides)
        params = controller_parameters(scenario, controller_overrides, condition)
        read = ParameterReader(params, CONTROLLER_NODE)
        nominal = FlexibleJointRobot.build(RobotDescription.from_parameters(read))
        tolerant = None
        if law is None or isinstance(law, str):
            _, law = law_from_parameters(read, nominal)
            tolerant = tolerant_law_from_parameters(params, nominal, law)
        supervisor = Supervisor(SupervisorConfig.from_parameters(read), law, nominal, tolerant)
        return cls(simulator, supervisor, nominal)

    def run(self, reference: SplineReference, options: LoopOptions) -> LoopRun:
        """``options.duration_s`` of sim time (rounded to whole periods) over ``reference``."""
        if self._ran:
            raise RuntimeError("a ClosedLoop runs once: build another for the next run")
        self._ran = True
        sim, supervisor, plant = self.simulator, self.supervisor, self.simulator.plant
        n = N_JOINTS
        period_s = sim.config.control_period_s
        ticks = round(options.duration_s / period_s)
        realtime, arrives_s, start_s = options.realtime, options.arrives_s, options.start_s
        states = np.empty((ticks + 1, 4 * n))
        measured = np.empty((ticks + 1, 4 * n))
        times = np.empty(ticks + 1)
        commanded = np.empty((ticks, n))
        applied = np.empty((ticks, n))
        modes = np.empty(ticks, dtype=np.int8)
        latency_modes = np.empty(ticks, dtype=np.int8)
        latency_code = {mode: code for code, mode in enumerate(LATENCY_MODES)}
        drive_hold = np.zeros(ticks, dtype=bool)
        ages = np.zeros(ticks, dtype=np.int64)
        if realtime:
            schedule = command_schedule(
                ticks,
                sim.config.control_period_ns,
                delay_periods=options.delay_periods,
                delay_jitter_periods=options.delay_jitter_periods,
                bursts=options.bursts,
                share_lost=options.share_lost,
                seed=options.seed,
            )
            computed, lost, taken = schedule.computed, schedule.lost, schedule.taken
            arrival_delay, superseded = schedule.delay_periods, schedule.superseded
        else:  # lockstep: each command drives the period of its own state
            computed, lost = np.ones(ticks, dtype=bool), np.zeros(ticks, dtype=bool)
            arrival_delay, superseded = np.zeros(ticks, dtype=np.int64), np.zeros(ticks, dtype=bool)
        acceleration = np.full((ticks, n), np.nan) if options.link_acceleration else None
        wanted = None if options.internals is None else frozenset(options.internals)
        signals: dict[str, np.ndarray] = {}
        skipped: set[str] = set()
        events: list[tuple[float, str]] = []
        non_finite = 0
        divergence = None
        has_reference = False
        received = -1  # realtime: the state period the drives' newest command answers
        code = _MODE_CODE
        t = sim.time_s
        states[0] = plant.state_vector
        times[0] = t
        done = 0
        measured[0] = sim.measured_vector
        for k in range(ticks):
            x = states[k]
            if computed[k]:
                reading = measured[k]  # what the drives report: the law's input (x is the true state)
                q, v, theta, theta_dot = (reading[i * n : (i + 1) * n] for i in range(4))
                if not has_reference and t >= arrives_s:
                    supervisor.set_reference(start_s, reference)
                    has_reference = True
                result = supervisor.update(t, q, v, theta, theta_dot, t)
                if result.event:
                    events.append((t, result.event))
                if not np.isfinite(result.tau).all():  # as the controller node: never send bad numbers
                    non_finite += 1
                    result = supervisor.hold_after_fault(q, theta, theta_dot)
                tau = result.tau
                commanded[k] = tau
                modes[k] = code[result.mode]
                latency_modes[k] = latency_code[supervisor.latency.mode]
                for name, value in result.internals.items():
                    column = signals.get(name)
                    if column is None:
                        if name in skipped or (wanted is not None and name not in wanted):
                            skipped.add(name)
                            continue
                        column = signals[name] = np.full((ticks, *np.shape(value)), np.nan)
                    column[k] = value
                if acceleration is not None:
                    acceleration[k] = plant.derivative(x, tau)[n : 2 * n]
            else:  # a burst: the controller's process does not run, its mode stays
                commanded[k] = np.nan
                modes[k] = code[supervisor.mode]
                latency_modes[k] = latency_code[supervisor.latency.mode]
            holds_before = sim.hold_periods
            try:
                if not realtime:
                    sim.advance(tau)
                else:
                    newest = taken[k]
                    if newest >= 0:
                        sim.submit(commanded[newest], t)
                        received = newest
                    sim.advance_realtime(t + period_s)
            except SimulationDiverged as error:
                divergence = str(error)
                break
            if computed[k]:
                supervisor.work_ahead()
            applied[k] = sim.applied_torque
            drive_hold[k] = sim.hold_periods != holds_before
            if realtime:
                ages[k] = -1 if drive_hold[k] else k - received
                if received >= 0:  # as the drives report it (CommandAge): from the first command on
                    fresh = taken[k] >= 0 and not drive_hold[k]
                    supervisor.latency_measured(math.inf if drive_hold[k] else ages[k], fresh)
            t = sim.time_s
            states[k + 1] = plant.state_vector
            measured[k + 1] = sim.measured_vector
            times[k + 1] = t
            done = k + 1
        rows = slice(0, done + 1)
        record = dict(
            t=times[rows],
            q=states[rows, :n],
            v=states[rows, n : 2 * n],
            theta=states[rows, 2 * n : 3 * n],
            theta_dot=states[rows, 3 * n :],
            measured=measured[rows],
            tau_commanded=commanded[:done],
            tau_applied=applied[:done],
            mode=modes[:done],
            latency_mode=latency_modes[:done],
            drive_hold=drive_hold[:done],
            lost=lost[:done],
            computed=computed[:done],
            arrival_delay_periods=arrival_delay[:done],
            command_age_periods=ages[:done],
            superseded=superseded[:done],
            internals={name: column[:done] for name, column in signals.items()},
            link_acceleration=None if acceleration is None else acceleration[:done],
        )
        samples = [reference.sample(t_ref) for t_ref in (times[rows] - start_s).tolist()]
        record["q_ref"] = np.array([s.q for s in samples])
        record["qd_ref"] = np.array([s.qd for s in samples])
        record["qdd_ref"] = np.array([s.qdd for s in samples])
        # per row, as a 3-vector: np.linalg.norm over an axis rounds differently (last bit)
        tool = self.nominal.tool_position
        record["tool_error_m"] = np.array(
            [float(np.linalg.norm(tool(qd) - tool(qa))) for qd, qa in zip(record["q_ref"], record["q"])]
        )
        summary = self._summary(record, reference.duration_s, start_s, non_finite, divergence)
        return LoopRun(**record, summary=summary, events=events)

    def _summary(
        self, record: dict, duration_s: float, start_s: float, non_finite: int, divergence: str | None
    ) -> LoopSummary:
        sim = self.simulator
        reached = slice(1, None)
        t = record["t"][reached]
        joint = record["q_ref"][reached] - record["q"][reached]
        tool = record["tool_error_m"][reached]
        moving = (t >= start_s) & (t <= start_s + duration_s)
        nan6 = np.full(N_JOINTS, np.nan)

        def rms(values: np.ndarray, axis: int | None = None):
            if not len(values):
                return nan6.copy() if axis == 0 else math.nan
            return np.sqrt(np.mean(values**2, axis=axis))

        def peak(values: np.ndarray) -> np.ndarray:
            finite = values[np.isfinite(values).all(axis=1)] if values.ndim == 2 else values[:0]
            return np.abs(finite).max(axis=0) if len(finite) else nan6.copy()

        mode, ages = record["mode"], record["command_age_periods"]
        lost_ticks = np.flatnonzero(mode == _TRACKING_LOST)
        return LoopSummary(
            periods=len(mode),
            tool_rms_m=float(rms(tool)),
            tool_max_m=float(tool.max()) if len(tool) else math.nan,
            moving_tool_rms_m=float(rms(tool[moving])),
            moving_tool_max_m=float(tool[moving].max()) if moving.any() else math.nan,
            joint_rms_rad=float(rms(joint)),
            joint_max_rad=float(np.abs(joint).max()) if len(joint) else math.nan,
            joint_rms_per_joint_rad=rms(joint, axis=0),
            moving_joint_rms_per_joint_rad=rms(joint[moving], axis=0),
            peak_commanded_torque_nm=peak(record["tau_commanded"]),
            peak_applied_torque_nm=peak(record["tau_applied"]),
            # the commands sent, one after the other (a burst sends none)
            torque_rate_rms_percent=torque_rate_rms_percent(record["tau_commanded"][record["computed"]]),
            peak_integral_rad_s=peak(record["internals"].get("int_e", np.empty(0))),
            saturated_periods=sim.saturations.copy(),
            hold_periods=sim.hold_periods,
            hold_share=float(np.mean(record["drive_hold"])) if len(mode) else math.nan,
            max_command_age_periods=int(ages.max()) if len(ages) else -1,
            periods_not_computed=int(np.count_nonzero(~record["computed"])),
            commands_superseded=int(record["superseded"].sum()),
            command_timeouts=sim.command_timeouts,
            commands_lost=int(record["lost"].sum()),
            non_finite_commands=non_finite,
            latency_switches=int(np.count_nonzero(np.diff(record["latency_mode"]))),
            latency_mode_periods=np.bincount(record["latency_mode"], minlength=len(LATENCY_MODES)),
            tracking_lost_at_s=float(record["t"][lost_ticks[0]]) if lost_ticks.size else None,
            divergence=divergence,
        )

