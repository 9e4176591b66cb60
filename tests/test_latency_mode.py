"""The supervisor's latency-tolerant mode (fjrc_controller.control.latency_mode): its thresholds are the
gains' delay margins, it switches on a loaded machine's latency and the loop tracks where the law's
own gains diverge, it does not chatter, it holds on a sustained latency and not on a stall, a switch
steps the torque by what the two gain sets' difference says, and the node shows the mode."""

from __future__ import annotations

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from support.lockstep import TEST_QOS, controller_node, stamped_state_msgs
from support.moves import small_move, start_pose

from fjrc_controller.control import margins
from fjrc_controller.control.gains import LAW_NAMES, ControllerGains
from fjrc_controller.control.latency_mode import (
    LATENCY_MODES,
    LatencyMode,
    LatencySwitch,
    LatencyThresholds,
    LatencyTolerantConfig,
    tolerant_law_from_parameters,
    tolerant_parameters,
)
from fjrc_controller.control.supervisor import Mode
from fjrc_controller.experiment.closed_loop import (
    MODES,
    ClosedLoop,
    LoopOptions,
    controller_parameters,
    plant_robot,
)
from fjrc_controller.synthesis.inputs import load_configured_certificate
from fjrc_controller.trajectory.planner import plan_from_files
from fjrc_msgs_bridge.diagnostics import counters_from_msg
from fjrc_msgs_bridge.parameters import ParameterError, ParameterReader
from fjrc_msgs_bridge.runtime.latency import COMMAND_AGE_FIGURES
from fjrc_msgs_bridge.scalars import ScalarsEncoder
from fjrc_sim.node import COMMAND_LATENCY_TOPIC
from fjrc_sim.plant import FlexibleJointPlant
from fjrc_sim.robot import FlexibleJointRobot, RobotDescription

PERIOD_S = 1e-3
CONFIGURATIONS = 8  # along the default path, as controller.yaml says its thresholds are computed
# a loaded 2-core machine: each command 1 to 5 periods late, drawn per command, and a 20 ms stall
LOADED = dict(delay_jitter_periods=(1, 5), bursts=((0.4, 0.02),), seed=7)
DURATION_S = 2.0  # the small move ends at 0.8 s: 1.2 s at rest after it
ARRIVES_S = 0.01  # the reference comes after the drives' first reports (both instances start together)


@pytest.fixture(scope="module")
def reference():
    return small_move(start_pose())


@pytest.fixture(scope="module")
def setup():
    params = controller_parameters()
    read = ParameterReader(params, "fjrc_controller")
    nominal = FlexibleJointRobot.build(RobotDescription.from_parameters(read))
    return params, nominal


def loaded_run(reference, law: str, enabled: bool = True, overrides=None, sim_overrides=None, **latency):
    controller = {"latency_tolerant.enabled": enabled, **(overrides or {})}
    loop = ClosedLoop.from_files(law=law, controller_overrides=controller, sim_overrides=sim_overrides)
    options = LoopOptions(DURATION_S, arrives_s=ARRIVES_S, internals=None, **(latency or LOADED))
    return loop.run(reference, options)


# -- the thresholds are the gains' delay margins ---------------------------------------------------
def test_the_thresholds_are_the_delay_margins_of_the_configured_gains(setup):
    """enter_above_periods: the normal gains' margin on the nominal and payload_0kg plants, the
    smaller (at least 0); hold_above_periods: the tolerant gains' margin on the nominal plant, a
    few periods more than the entry (a loaded machine's 1 to 5 periods)."""
    params, nominal = setup
    certificate = load_configured_certificate(params)
    normal = ControllerGains.from_parameters(ParameterReader(params))
    tolerant = ControllerGains.from_parameters(ParameterReader(tolerant_parameters(params)))
    path = plan_from_files(nominal).reference
    configurations = [path.sample(t).q for t in np.linspace(0.0, path.duration_s, CONFIGURATIONS)]
    plants = {name: plant_robot(name) for name in ("nominal", "payload_0kg")}
    read = ParameterReader(params)

    def margin(law: str, gains: ControllerGains, plant: str) -> int:
        name = "ct_hinf_scheduled" if law == "ct_hinf" and gains.ct_hinf.robust_term == "scheduled" else law

        def feedback(q):
            return margins.law_feedback(name, gains, nominal, q, certificate.P, certificate.R)

        return margins.delay_margin(plants[plant], feedback, configurations, PERIOD_S)

    for law in LAW_NAMES:
        thresholds = LatencyThresholds.from_parameters(read, law)
        entry = max(0, min(margin(law, normal, "nominal"), margin(law, normal, "payload_0kg")))
        assert thresholds.enter_above_periods == entry, law
        assert thresholds.hold_above_periods == margin(law, tolerant, "nominal"), law
        assert thresholds.hold_above_periods >= thresholds.enter_above_periods + 5, law


def test_the_tolerant_gains_overlay_the_laws_own_keys_and_bad_ones_are_named(setup):
    params, nominal = setup
    overlaid = tolerant_parameters(params)
    assert overlaid["ct_hinf.robust_term"] == "scheduled" and params["ct_hinf.robust_term"] == "certificate"
    assert overlaid["ct_hinf.lambda1_per_s"] == params["ct_hinf.lambda1_per_s"]  # not overlaid: its own
    with pytest.raises(ParameterError, match="latency_tolerant.ct_hinf.lamda1_per_s"):
        tolerant_parameters({**params, "latency_tolerant.ct_hinf.lamda1_per_s": 10.0})
    with pytest.raises(ParameterError, match=r"over <law>\.\*\): 'ct_hinf\.elastic_kd_per_s' must be > 0"):
        bad = {**params, "latency_tolerant.ct_hinf.elastic_kd_per_s": [-1.0] * 6}
        tolerant_law_from_parameters(bad, nominal, law=None)
    with pytest.raises(ParameterError, match="leave_below_periods"):
        LatencyThresholds.from_parameters(
            ParameterReader({**params, "latency_tolerant.ct_hinf.leave_below_periods": 3}), "ct_hinf"
        )


# -- a loaded machine --------------------------------------------------------------------------------
@pytest.mark.parametrize("law", LAW_NAMES)
def test_on_a_loaded_machine_the_loop_switches_and_keeps_tracking(reference, law):
    """From the drives' first reports (p99 above 0 periods) the tolerant gains, through the stall
    and to the end: no hold, no divergence, no tracking stop, and at rest again at the end."""
    run = loaded_run(reference, law)
    summary = run.summary
    assert not summary.diverged and summary.tracking_lost_at_s is None
    assert {MODES[m] for m in run.mode} == {Mode.HOLD_NO_REFERENCE, Mode.TRACKING}
    modes = [LATENCY_MODES[m] for m in run.latency_mode]
    assert summary.latency_switches == 1 and modes[-1] is LatencyMode.TOLERANT
    assert modes.index(LatencyMode.TOLERANT) <= 5  # within periods of the first command
    switched = [text for _, text in run.events if text.startswith("latency:")]
    assert len(switched) == 1 and "> 0 (the gains' delay margin)" in switched[0]
    # the arm has settled where the reference ends: a loop diverging or ringing is not
    assert np.abs(run.q_ref[-300:] - run.q[-300:]).max() < 5e-3


def test_without_the_mode_the_same_schedule_diverges_or_tracks_far_worse(reference, setup):
    """The same draws with latency_tolerant off: pd_gravity's own gains diverge (the drives' gearbox
    protection off, which would hold the arm first: tests/test_drive_protection.py), ct_hinf's and
    singular_perturbation's stay stable but track more than 100 times worse (within a factor 2
    of the tracking-error stop)."""
    params, _ = setup
    no_protection = {"drive.gearbox_torque_limit_nm": 0.0}
    without = loaded_run(reference, "pd_gravity", enabled=False, sim_overrides=no_protection)
    assert without.summary.diverged
    for law in ("ct_hinf", "singular_perturbation"):
        on, off = loaded_run(reference, law), loaded_run(reference, law, enabled=False)
        assert not off.summary.diverged and off.summary.latency_switches == 0
        assert off.summary.joint_max_rad > 100.0 * on.summary.joint_max_rad
        assert off.summary.joint_max_rad > 0.5 * params["watchdog.max_tracking_error_rad"]


def test_a_stall_switches_to_the_tolerant_gains_and_back_and_the_torque_steps_as_the_gains_say(
    reference, setup
):
    """One period of delay, which ct_hinf's own gains tolerate on the nominal plant (their margin
    there: 1), and a 20 ms stall: the command in force ages to 20 periods, p99 jumps, the tolerant
    gains take over at the first tick after it, and the normal ones again once the stall has left
    the window (1 s) and p99 has stayed at 1 for leave_after_s. At each switch the torque steps by
    the two instances' difference at that state, K^-1 J^ (Kd' - Kd) e_r' plus the difference of the
    robust terms on the same s: exactly so, to rounding."""
    params, nominal = setup
    loop = ClosedLoop.from_files(
        law="ct_hinf", controller_overrides={"latency_tolerant.ct_hinf.enter_above_periods": 1}
    )
    options = LoopOptions(2.5, arrives_s=ARRIVES_S, internals=None, delay_periods=1, bursts=((0.4, 0.02),))
    run = loop.run(reference, options)
    summary = run.summary
    assert not summary.diverged and summary.tracking_lost_at_s is None
    codes = run.latency_mode
    changes = np.flatnonzero(codes[1:] != codes[:-1]) + 1
    assert [LATENCY_MODES[codes[k]] for k in changes] == [LatencyMode.TOLERANT, LatencyMode.NORMAL]
    on, off = run.t[changes]
    assert on == pytest.approx(0.42, abs=1.5e-3)  # the first tick after the stall
    leave_after_s = params["latency_tolerant.leave_after_s"]
    window_s = params["latency.window_s"]
    assert on + window_s - 0.02 < off - leave_after_s <= on + window_s + 2e-3
    assert np.abs(run.q_ref[-300:] - run.q[-300:]).max() < 1e-5  # tracking as before, at rest

    certificate = load_configured_certificate(params)
    normal = ControllerGains.from_parameters(ParameterReader(params)).ct_hinf
    tolerant = ControllerGains.from_parameters(ParameterReader(tolerant_parameters(params))).ct_hinf
    assert (normal.robust_term, tolerant.robust_term) == ("certificate", "scheduled")
    j, k = nominal.reflected_inertia_kg_m2, nominal.stiffness_nm_per_rad
    rtr_inv = np.linalg.inv(certificate.R.T @ certificate.R)
    steps = run.internals["latency_torque_step_nm"]
    assert np.flatnonzero(np.isfinite(steps).all(axis=1)).tolist() == changes.tolist()
    eps = np.finfo(float).eps
    for tick, to_tolerant in zip(changes, (True, False)):
        q = run.measured[tick, :6]
        s, e_r_dot = run.internals["s"][tick], run.internals["e_r_dot"][tick]
        n_hat = nominal.mass_matrix(q) + np.diag(j)
        scheduled = -tolerant.scheduled_bandwidth_rad_per_s * (n_hat @ s)
        constant_p = -rtr_inv @ np.linalg.solve(n_hat, certificate.P @ s)
        damping = j / k * (tolerant.elastic_kd_per_s - normal.elastic_kd_per_s) * e_r_dot
        expected = damping + scheduled - constant_p
        if not to_tolerant:
            expected = -expected
        # the terms common to both instances are the same numbers and cancel; what differs is each
        # instance's last additions (a few roundings of its torque) and these terms' own products
        tau = run.tau_commanded[tick]
        terms = np.abs(damping) + np.abs(tolerant.scheduled_bandwidth_rad_per_s) * (np.abs(n_hat) @ np.abs(s))
        terms += np.abs(rtr_inv) @ np.abs(np.linalg.solve(n_hat, certificate.P @ s)) + np.abs(constant_p)
        bound = 16 * eps * (2 * np.abs(tau) + np.abs(steps[tick])) + 16 * 6 * eps * terms
        assert np.all(np.abs(steps[tick] - expected) <= bound), (tick, steps[tick] - expected, bound)
    # the step after the stall (errors it left) is a small share of the drives' limits
    limit = nominal.description.drives.torque_limit_nm
    assert np.abs(steps[changes[0]]).max() > 1.0 and np.all(np.abs(steps[changes]) < 0.02 * limit)


# -- the switch alone --------------------------------------------------------------------------------
def switch(enter: int = 2, hold: int = 6, window: int = 100, leave_after_s: float = 0.5) -> LatencySwitch:
    config = LatencyTolerantConfig(True, window, leave_after_s, LatencyThresholds(enter, enter, hold))
    return LatencySwitch(config, PERIOD_S)


def test_a_latency_hovering_at_the_threshold_does_not_chatter():
    """Command ages of 2 periods with a 3 now and then (1.5 % of the periods, seeded), the p99 over
    100 periods hovering at the threshold of 2: it crosses it a hundred times and more, the gains
    switch a few times, each time back to normal only after 0.5 s with the p99 at or below 2."""
    rng = np.random.default_rng(3)
    latency = switch()
    p99, modes = [], []
    for k in range(10_000):
        latency.measured(3.0 if rng.random() < 0.015 else 2.0, True)
        latency.decide(k * PERIOD_S)
        p99.append(latency.p99_periods)
        modes.append(latency.mode)
    above = np.array(p99) > 2
    crossings = np.count_nonzero(above[1:] != above[:-1])
    changes = [k for k in range(1, len(modes)) if modes[k] is not modes[k - 1]]
    assert crossings >= 100 and 1 <= len(changes) <= crossings / 20
    calm = round(0.5 / PERIOD_S)
    for k in changes:
        if modes[k] is LatencyMode.NORMAL:
            assert not above[k - calm : k + 1].any()
        else:
            assert above[k] and modes[k] is LatencyMode.TOLERANT
    seconds = latency.seconds
    assert seconds[LatencyMode.NORMAL] + seconds[LatencyMode.TOLERANT] == pytest.approx(9.999, abs=1e-9)
    assert latency.entries[LatencyMode.TOLERANT] == sum(modes[k] is LatencyMode.TOLERANT for k in changes)


def test_it_goes_back_only_after_a_calm_leave_after_s():
    latency = switch(window=100)
    t = 0.0
    for _ in range(100):
        latency.measured(4.0, True)
        t += PERIOD_S
        latency.decide(t)
    assert latency.mode is LatencyMode.TOLERANT
    calm_from = None
    while latency.mode is LatencyMode.TOLERANT and t < 5.0:
        latency.measured(1.0, True)
        t += PERIOD_S
        latency.decide(t)
        if calm_from is None and latency.p99_periods <= 2:
            calm_from = t
    assert latency.mode is LatencyMode.NORMAL
    assert t - calm_from == pytest.approx(0.5, abs=1.5 * PERIOD_S)


def test_a_stall_does_not_hold_the_arm_a_sustained_latency_does():
    """A stall: the command in force ages by a period a period, no fresh command comes. It raises
    the p99 of every period's age (the tolerant gains), not that of the fresh commands (the hold).
    Fresh commands 8 periods old (the tolerant gains tolerate 6) hold the arm, and a calm
    leave_after_s of them back at 1 period gives the tolerant gains again."""
    latency = switch(enter=0, hold=6, window=1000)
    t = 0.0

    def period(age: float, fresh: bool) -> None:
        nonlocal t
        latency.measured(age, fresh)
        t += PERIOD_S
        latency.decide(t)

    for _ in range(100):
        period(1.0, True)
    for age in range(2, 40):  # a 38 ms stall
        period(float(age), False)
    period(math.inf, False)  # and the drives held once
    for _ in range(500):
        period(1.0, True)
    assert latency.p99_periods > 6 and latency.mode is LatencyMode.TOLERANT
    for _ in range(20):
        period(8.0, True)
    assert latency.mode is LatencyMode.HOLD and latency.fresh_p99_periods == 8.0
    while latency.mode is LatencyMode.HOLD and t < 10.0:
        period(1.0, True)
    assert latency.mode is LatencyMode.TOLERANT
    assert latency.entries[LatencyMode.HOLD] == 1 and latency.entries[LatencyMode.TOLERANT] == 2


def test_the_supervisor_holds_on_a_latency_beyond_the_tolerant_margin(reference):
    """Every command 8 periods late: the supervisor's hold from the first report on, said once."""
    loop = ClosedLoop.from_files(law="ct_hinf")
    run = loop.run(reference, LoopOptions(0.3, arrives_s=0.0, internals=(), delay_periods=8))
    modes = [MODES[m] for m in run.mode]
    first = modes.index(Mode.HOLD_LATENCY)
    assert first <= 10 and set(modes[first:]) == {Mode.HOLD_LATENCY}
    said = [text for _, text in run.events if "holding the arm" in text]
    assert len(said) == 1 and "> 6 (the tolerant gains' delay margin)" in said[0]


def test_lockstep_feeds_no_latency_and_computes_one_instance(reference):
    run = ClosedLoop.from_files(law="ct_hinf").run(reference, LoopOptions(0.2, internals=None))
    assert run.summary.latency_switches == 0
    assert set(LATENCY_MODES[m] for m in run.latency_mode) == {LatencyMode.NORMAL}
    assert "latency_mode" not in run.internals


# -- the node ----------------------------------------------------------------------------------------
class DriveReports(Node):
    """Publishes what the realtime simulator reports per period, and states; keeps /diagnostics."""

    def __init__(self, context) -> None:
        super().__init__("test_drive_reports", context=context)
        self.reports = self.create_publisher(Float64MultiArray, COMMAND_LATENCY_TOPIC, TEST_QOS)
        self.link_pub = self.create_publisher(JointState, "/joint_states", TEST_QOS)
        self.motor_pub = self.create_publisher(JointState, "/motor_states", TEST_QOS)
        self.diagnostics: list[DiagnosticArray] = []
        self.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, 10)


@pytest.mark.ros
def test_the_node_takes_the_drives_reports_and_shows_the_mode_on_diagnostics(
    ros_context, tmp_path, rig, nominal_robot
):
    drives = rig.add(DriveReports(ros_context))
    controller = rig.add(controller_node(ros_context, tmp_path, startup_wait_s=0.0))
    assert rig.wait_for_subscribers([drives.reports, drives.link_pub, drives.motor_pub], 1)
    encoder = ScalarsEncoder(COMMAND_AGE_FIGURES)
    for k in range(20):  # each command 3 periods old, fresh
        drives.reports.publish(encoder.encode((k * 1e-3, (k - 3) * 1e-3, 3.0, 2e-3, 1.0, 3.0, 0.0)))
    drives.reports.publish(ScalarsEncoder(("age_periods",)).encode((3.0,)))  # not the figures
    drives.reports.publish(encoder.encode((0.02, 0.017, math.nan, 2e-3, 1.0, 3.0, 0.0)))  # no age
    assert rig.spin_until(lambda: controller.drive_reports == 20 and sum(controller.rejected.values()) == 2)
    q0 = start_pose()
    theta = FlexibleJointPlant.at_rest(nominal_robot, q0).state.theta
    link, motor = stamped_state_msgs(21_000_000, q0, theta)
    drives.link_pub.publish(link)
    drives.motor_pub.publish(motor)
    assert rig.spin_until(lambda: controller.commands_sent == 1)
    assert controller.supervisor.latency.mode is LatencyMode.TOLERANT
    controller.publish_diagnostics()
    assert rig.spin_until(lambda: any("fjrc_controller" in counters_from_msg(m) for m in drives.diagnostics))
    counters = counters_from_msg(drives.diagnostics[-1])["fjrc_controller"]
    assert counters["latency_mode"] == LATENCY_MODES.index(LatencyMode.TOLERANT)
    assert counters["latency_p99_periods"] == 3.0 and counters["latency_fresh_p99_periods"] == 3.0
    assert counters["switches_to_latency_tolerant"] == 1 and counters["latency_from_drive"] == 1
    assert counters["rejected_command_latency_layout"] == 1
    assert counters["rejected_command_latency_value"] == 1
