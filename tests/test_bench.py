"""The benchmark's supports: the fast plant step against textbook RK4, the plain-numpy dynamics
baseline against Pinocchio, and a smoke run of ``fjrc-bench`` in a tiny configuration."""

import numpy as np
import pytest
from support.plant_rounding import carried, period_rounding
from support.tolerances import (
    DESIRED_TORQUE_ROUNDINGS,
    coriolis_magnitudes,
    gamma,
    mass_matrix_magnitudes,
    rigid_body_magnitudes,
)

from fjrc_controller.control.laws import NominalDynamics
from fjrc_controller.experiment.bench import main
from fjrc_controller.experiment.bench.numpy_dynamics import NumpyDynamics, check_numpy_dynamics
from fjrc_msgs_bridge.parameters import config_dir, load_parameter_files
from fjrc_sim.plant import FlexibleJointPlant
from fjrc_sim.robot import FlexibleJointRobot, RobotDescription
from fjrc_sim.simulator import Simulator

PERIOD_S = 1e-3
# Pinocchio's recursions through the 6 joints: fewer roundings per term than h_d's
# (tests/support/tolerances.py counts those), on terms bounded by rigid_body_magnitudes
RECURSION = gamma(DESIRED_TORQUE_ROUNDINGS)


def textbook_rk4(plant: FlexibleJointPlant, x: np.ndarray, tau: np.ndarray, substeps: int) -> np.ndarray:
    """One period of classic RK4 on plant.derivative (the term-by-term right-hand side)."""
    h = PERIOD_S / substeps
    for _ in range(substeps):
        k1 = plant.derivative(x, tau)
        k2 = plant.derivative(x + 0.5 * h * k1, tau)
        k3 = plant.derivative(x + 0.5 * h * k2, tau)
        k4 = plant.derivative(x + h * k3, tau)
        x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def test_the_matrix_form_of_the_plant_step_is_textbook_rk4():
    """200 periods under a varying torque: the work-vector form and textbook RK4 on the same
    right-hand side stay within the rounding of the two runs (each period's rounding carried by
    the following periods' Jacobians, plant_rounding.carried); the arm moves by 0.14 rad."""
    simulator = Simulator.from_files(overrides={"plant.payload_mass_kg": 0.0})
    robot, substeps = simulator.robot, simulator.integrator.substeps
    q0 = np.array([0.2, 0.3, -0.3, 0.5, -0.6, 0.4])
    plant = FlexibleJointPlant.at_rest(robot, q0)
    x = plant.state.as_vector()
    amplitude = 0.15 * robot.description.drives.torque_limit_nm
    jacobians, errors, differences = [], [], []
    for i in range(200):
        tau = robot.gravity(q0) + amplitude * np.sin(2 * np.pi * np.arange(1, 7) * i * PERIOD_S)
        error, jacobian = period_rounding(robot, x, tau, PERIOD_S, substeps)
        errors.append(error)
        jacobians.append(jacobian)
        plant.advance(tau, PERIOD_S, substeps)
        x = textbook_rk4(plant, x, tau, substeps)
        differences.append(np.abs(plant.state_vector - x))
    assert np.max(np.abs(plant.state.q - q0)) > 0.01
    for period, (difference, bound) in enumerate(zip(differences, carried(jacobians, errors))):
        assert np.all(difference <= 2.0 * bound), period


def test_realtime_loop_stats_count_misses_and_match_answers_to_their_states():
    """Ticks every 1 ms from 10 s; the states answered after 0.305 ms, except state 2 (answered
    after 1.505 ms, past the next tick: one miss) and state 4 (never: a second miss)."""
    from fjrc_sim.node import RealtimeLoopStats

    stats = RealtimeLoopStats(period_ns=1_000_000)
    answers = {0: 0.305e-3, 1: 0.305e-3, 2: 1.505e-3, 3: 0.305e-3, 5: 0.305e-3, 6: 0.305e-3}
    events = []
    for k in range(8):
        events.append((10.0 + k * 1e-3, "tick", k))
        if k in answers:
            events.append((10.0 + k * 1e-3 + answers[k], "command", k))
    for wall, kind, k in sorted(events):
        if kind == "tick":
            stats.tick(wall)
            stats.published(k * 1_000_000, wall)
        else:
            stats.command(k * 1_000_000, wall)
    counters = stats.counters()
    # counting starts at the first command (during period 0): ticks 1..7 close periods 0..6
    assert counters["realtime_periods"] == 7
    assert counters["deadline_misses"] == 2  # periods 2 and 4
    assert counters["commands_received"] == 6
    # the last tick minus the first command, each 10 s + a few ms in 2 roundings at 10 s; the
    # expected difference in 2 more at 7 ms
    window = counters["realtime_window_s"]
    assert abs(window - (7e-3 - 0.305e-3)) <= gamma(4) * 10.01 + gamma(2) * 7e-3
    # 5 answers after 0.305 ms, one after 1.505 ms: 10 us bins, reported by their upper edge
    assert counters["command_latency_us_p50"] == 310.0
    assert counters["command_latency_us_max"] == 1510.0
    assert counters["commands_unmatched_or_over_50ms"] == 0


def test_realtime_loop_stats_take_an_unlabelled_command_as_the_answer_to_the_latest_state():
    from fjrc_sim.node import RealtimeLoopStats

    stats = RealtimeLoopStats(period_ns=1_000_000)
    stats.tick(1.0)
    stats.published(0, 1.0)
    stats.command(None, 1.000205)
    stats.tick(1.001)
    counters = stats.counters()
    assert counters["realtime_periods"] == 1 and counters["deadline_misses"] == 0
    assert counters["command_latency_us_p50"] == 210.0


REPORTED_KEYS = (
    "sim_step_us_median",
    "sim_step_us_median_practical",
    "sim_rtf",
    "controller_tick_us_median",
    "controller_tick_us_median_by_law",
    "lockstep_rtf",
    "realtime_rate_hz",
    "deadline_miss_ratio",
    "latency_us_p50",
    "latency_us_p99",
    "lmi_solve_s",
    "bag_write_msgs_per_s",
    "sim_step_speedup_vs_solve_ivp",
    "controller_tick_speedup_vs_numpy_by_law",
    "offline_loop_rtf",
    "offline_loop_rtf_over_in_process_lockstep",
)


def test_the_numpy_baseline_is_pinocchios_m_c_g(nominal_robot):
    """NumpyDynamics (world frame, composite inertias, plain numpy) against Pinocchio's M^ + J^,
    C^, G^ at random states: each entry within the two recursions' rounding on the terms it sums,
    world frame (mass_matrix_magnitudes, coriolis_magnitudes, rigid_body_magnitudes at rest); a
    wrong term or axis would be 1e-3 of an entry or more."""
    ours, theirs = NumpyDynamics(nominal_robot), NominalDynamics(nominal_robot)
    model, zero = nominal_robot.model, np.zeros(6)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(nominal_robot.lower_limit_rad, nominal_robot.upper_limit_rad)
        v = rng.uniform(-1.0, 1.0, 6)
        for mine, pinocchio, terms in (
            (ours.inertia(q), theirs.inertia(q), mass_matrix_magnitudes(model, q)),
            (ours.coriolis(q, v), theirs.coriolis(q, v), coriolis_magnitudes(model, q, v)),
            (ours.gravity(q), theirs.gravity(q), rigid_body_magnitudes(model, q, zero, zero)),
        ):
            assert np.all(np.abs(mine - pinocchio) <= 2.0 * RECURSION * terms)


def test_the_benchmark_runs_its_cores_in_a_tiny_configuration_and_writes_every_key(tmp_path):
    import json

    assert main(["--quick", "--skip-ros", "--json", str(tmp_path / "bench.json")]) == 0
    results = json.loads((tmp_path / "bench.json").read_text())
    assert set(REPORTED_KEYS) <= set(results)
    assert set(results["controller_tick_us_median_by_law"]) >= {"ct_hinf", "ct_rigid", "pd_gravity"}
    assert results["sim_step_us_median"] > 0 and results["lmi_solve_s"]["8"] > 0
    assert results["lockstep_rtf"] is None  # not measured with --skip-ros
    assert results["offline_loop_rtf"] > 0  # the ROS-free closed loop: no nodes
    assert results["offline_loop_rtf_over_in_process_lockstep"] is None  # no lockstep run to divide by
    # the numpy baseline's check, as the bench runs it (its bound: the test above)
    parameters = load_parameter_files([config_dir() / "robot.yaml"], "fjrc_controller")
    nominal = FlexibleJointRobot.build(RobotDescription.from_parameters(parameters))
    checked = check_numpy_dynamics(NumpyDynamics(nominal), nominal)
    assert results["baseline_numpy_dynamics_max_relative_deviation"] == checked
    assert set(results["plant_period_us_median_by_implementation"]) == {"compiled", "numpy"}
    assert results["plant_speedup_compiled_vs_numpy"] > 0
    assert results["controller_tick_us_median_after_sleep_idle_poll"] > 0


@pytest.mark.slow
def test_the_benchmark_runs_the_loops_in_a_tiny_configuration(tmp_path):
    """Lockstep in-process and over processes, realtime over processes: each gives a number."""
    import json
    import os

    assert main(["--quick", "--json", str(tmp_path / "bench.json"), "--work", str(tmp_path / "work")]) == 0
    results = json.loads((tmp_path / "bench.json").read_text())
    assert results["lockstep_rtf"]["in_process"] > 0 and results["lockstep_rtf"]["processes"] > 0
    assert results["offline_loop_rtf_over_in_process_lockstep"] == pytest.approx(
        results["offline_loop_rtf"] / results["lockstep_rtf"]["in_process"]
    )
    assert results["python_work_ms_alone"] > 0
    # the simulator's realtime counters came back through the bag (values depend on the load)
    assert results["realtime_tick_rate_hz"] is not None and results["deadline_miss_ratio"] is not None
    # the lockstep loop under fjrc-run --loop-cpu, the realtime one under --idle-poll
    assert results["lockstep_rtf_loop_cpu"]["processes"] > 0
    status = json.loads((tmp_path / "work" / "lockstep_loop_cpu_processes_0" / "run_status.json").read_text())
    assert status["loop_cpu"] == max(os.sched_getaffinity(0))
    assert results["realtime_idle_poll"]["tick_rate_hz"] is not None
    status = json.loads((tmp_path / "work" / "realtime_idle_poll" / "run_status.json").read_text())
    assert status["idle_poll"] is True


@pytest.mark.ros
def test_the_fjrc_executor_delivers_to_callbacks_that_take_message_info(ros_context):
    """rclpy 7.1.6's EventsExecutor calls them with the message alone (SystemError unadapted)."""
    from rclpy.node import Node
    from std_msgs.msg import Bool
    from support.ros import spin_until

    from fjrc_msgs_bridge.runtime.executor import make_executor

    node = Node("test_message_info", context=ros_context)
    executor = make_executor(ros_context)
    executor.add_node(node)
    received = []
    publisher = node.create_publisher(Bool, "/test_message_info", 10)
    node.create_subscription(Bool, "/test_message_info", lambda msg, info: received.append((msg, info)), 10)
    node.create_timer(0.01, lambda: publisher.publish(Bool(data=True)))
    try:
        assert spin_until(executor, lambda: len(received) >= 3, timeout_s=10.0)
        assert received[0][0].data is True and received[0][1] == {}
    finally:
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()
