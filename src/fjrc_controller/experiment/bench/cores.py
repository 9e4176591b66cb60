"""The costs without ROS nodes: the simulator's step and the plant's period (against solve_ivp and
the plant's numpy form), each control law's tick (against its numpy form on plain-numpy dynamics),
one solve of LMI (20), and the bag writer."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from scipy.integrate import solve_ivp
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from fjrc_controller.control.desired_torque import DesiredTorqueModel, DesiredTorqueTable
from fjrc_controller.control.gains import LAW_NAMES
from fjrc_controller.control.laws import law_from_parameters
from fjrc_controller.experiment.bench.numpy_dynamics import NumpyDynamics, check_numpy_dynamics, swap_dynamics
from fjrc_controller.experiment.bench.timing import (
    IDLE_BETWEEN_PERIODS_S,
    PERIOD_S,
    SCENARIO,
    Sizes,
    percentile_us,
    time_calls,
)
from fjrc_controller.experiment.idle_poll import IdlePollers
from fjrc_controller.experiment.scenario import Condition
from fjrc_controller.recording.bag_writer import BagWriter, qos_profile_dict
from fjrc_controller.synthesis.inputs import NODE_NAME, default_parameter_files, resolve_inputs
from fjrc_controller.synthesis.solver import time_one_solve
from fjrc_controller.trajectory.planner import plan_from_files
from fjrc_msgs_bridge.parameters import ParameterReader, config_dir, load_parameter_files
from fjrc_sim.plant import INTEGRATOR_IMPLEMENTATIONS, FlexibleJointPlant
from fjrc_sim.robot import FlexibleJointRobot, RobotDescription
from fjrc_sim.simulator import Simulator


def varying_torque(robot: FlexibleJointRobot, q0: np.ndarray) -> Callable[[float], np.ndarray]:
    """Gravity at q0 plus 5-8 % of each torque limit at 1-4 Hz: the arm moves, nothing saturates."""
    limit = robot.description.drives.torque_limit_nm
    gravity = robot.gravity(q0)
    amplitude = limit * np.array([0.05, 0.06, 0.05, 0.08, 0.08, 0.08])
    frequency = np.array([1.0, 1.5, 2.0, 3.0, 2.5, 4.0])
    return lambda t: gravity + amplitude * np.sin(2 * np.pi * frequency * t + np.arange(6))


def bench_simulator(sizes: Sizes) -> dict[str, Any]:
    steps, rtf, ivp_steps, ivp_deviation = [], [], [], 0.0
    substeps = 0
    for _ in range(sizes.repeats):
        sim = Simulator.from_files()
        substeps = sim.integrator.substeps
        torque = varying_torque(sim.robot, sim.config.initial_q_rad)
        commands = [torque(i * PERIOD_S) for i in range(sizes.sim_steps)]
        start = time.perf_counter()
        times = time_calls(lambda i, sim=sim, commands=commands: sim.advance(commands[i]), sizes.sim_steps)
        rtf.append(sizes.sim_steps * PERIOD_S / (time.perf_counter() - start))
        steps += times

        # the baseline: the same periods from the same state by solve_ivp
        fresh = Simulator.from_files()
        plant = fresh.plant
        x = plant.state.as_vector()
        ivp = []
        for i in range(sizes.solve_ivp_steps):
            start = time.perf_counter()
            x = solve_ivp(
                lambda t, y, tau, plant=plant: plant.derivative(y, tau),
                (0.0, PERIOD_S),
                x,
                args=(commands[i],),
                method="DOP853",
                rtol=1e-8,
                atol=1e-10,
            ).y[:, -1]
            ivp.append(time.perf_counter() - start)
            fresh.advance(commands[i])
            ivp_deviation = max(ivp_deviation, float(np.max(np.abs(x[:6] - fresh.state.q))))
        ivp_steps += ivp
    median_us = percentile_us(steps, 50)
    ivp_median_us = percentile_us(ivp_steps, 50)
    # the practical condition's plant: friction (its stiff pole sets the sub-steps), encoders with
    # noise and velocity estimates, one period of delay: the same commands
    practical_steps: list[float] = []
    for _ in range(sizes.repeats):
        practical = Simulator.from_files([Condition.load("practical").path])
        practical_substeps = practical.integrator.substeps
        practical_steps += time_calls(
            lambda i, sim=practical, commands=commands: sim.advance(commands[i]), sizes.sim_steps
        )
    practical_us = percentile_us(practical_steps, 50)
    return plant_periods(sizes) | {
        "sim_step_us_median_practical": practical_us,
        "sim_substeps_practical": practical_substeps,
        "sim_step_cost_practical_vs_ideal": practical_us / median_us,
        "sim_step_us_median": median_us,
        "sim_step_us_p99": percentile_us(steps, 99),
        "sim_rtf": statistics.median(rtf),
        "sim_substeps": substeps,
        "baseline_sim_step_solve_ivp_us_median": ivp_median_us,
        "baseline_sim_step_solve_ivp_max_deviation_rad": ivp_deviation,
        "sim_step_speedup_vs_solve_ivp": ivp_median_us / median_us,
    }


def plant_periods(sizes: Sizes) -> dict[str, Any]:
    """One 1 ms ``FlexibleJointPlant.advance`` of the nominal plant per implementation
    (``integrator_implementation``), back to back and each after a 0.7 ms sleep, as a realtime
    loop leaves its CPU idle between periods: the two kinds alternate, repeat by repeat."""
    sim = Simulator.from_files()
    tau = sim.robot.gravity(sim.config.initial_q_rad)
    substeps = sim.integrator.substeps
    hot: dict[str, list[float]] = {name: [] for name in INTEGRATOR_IMPLEMENTATIONS}
    after_sleep: dict[str, list[float]] = {name: [] for name in INTEGRATOR_IMPLEMENTATIONS}
    for _ in range(sizes.repeats):
        for name in INTEGRATOR_IMPLEMENTATIONS:
            plant = FlexibleJointPlant.at_rest(sim.robot, sim.config.initial_q_rad, name)

            def advance(_: int, plant=plant) -> None:
                plant.advance(tau, PERIOD_S, substeps)

            hot[name] += time_calls(advance, sizes.sim_steps)
            after_sleep[name] += time_calls(advance, sizes.sim_steps // 4, sleep_s=IDLE_BETWEEN_PERIODS_S)
    hot_us = {name: percentile_us(samples, 50) for name, samples in hot.items()}
    after_sleep_us = {name: percentile_us(samples, 50) for name, samples in after_sleep.items()}
    return {
        "plant_period_us_median_by_implementation": hot_us,
        "plant_period_us_median_after_sleep_by_implementation": after_sleep_us,
        "plant_speedup_compiled_vs_numpy": hot_us["numpy"] / hot_us["compiled"],
        "plant_speedup_compiled_vs_numpy_after_sleep": after_sleep_us["numpy"] / after_sleep_us["compiled"],
    }


def controller_parameters(law: str, implementation: str | None = None) -> dict[str, Any]:
    """The controller's parameters with ``law``, and ct_hinf's ``implementation`` if given."""
    files = [config_dir() / name for name in ("robot.yaml", "lmi.yaml", "controller.yaml")]
    files.append(config_dir() / "scenarios" / f"{SCENARIO}.yaml")
    params = load_parameter_files(files, "fjrc_controller")
    params["law"] = law
    if implementation is not None:
        params["ct_hinf.implementation"] = implementation
    return params


def bench_laws(sizes: Sizes, lockstep_law: str) -> dict[str, Any]:
    description = RobotDescription.from_parameters(
        load_parameter_files([config_dir() / "robot.yaml"], "fjrc_controller")
    )
    nominal = FlexibleJointRobot.build(description)
    reference = plan_from_files(nominal).reference
    # ticks spread over the reference; the measured state a few mrad (and mrad/s) off it
    count = max(sizes.ticks, sizes.numpy_ticks)
    times = np.linspace(0.05, reference.duration_s - 0.05, count)
    samples = [reference.sample(t) for t in times]
    rng = np.random.default_rng(0)
    states = []
    for sample in samples:
        q = sample.q + rng.normal(0.0, 2e-3, 6)
        v = sample.qd + rng.normal(0.0, 2e-3, 6)
        theta = q + nominal.gravity(q) / nominal.stiffness_nm_per_rad
        states.append((q, v, theta, v.copy()))
    table = DesiredTorqueTable(DesiredTorqueModel(nominal), reference, PERIOD_S).build()

    numpy_dynamics = NumpyDynamics(nominal)
    result: dict[str, Any] = {
        "baseline_numpy_dynamics_max_relative_deviation": check_numpy_dynamics(numpy_dynamics, nominal)
    }
    medians, p99s, numpy_medians, speedups = {}, {}, {}, {}
    # ct_hinf as the supervisor runs it (h_d, h_d', h_d'' looked up in the reference's table, the
    # lookup timed with the law) and with them evaluated exactly every tick
    variants = [(name, name, name == "ct_hinf") for name in LAW_NAMES] + [("ct_hinf_exact", "ct_hinf", False)]
    def law_and_tick(
        law_name: str, with_table: bool, implementation: str | None = None
    ) -> tuple[Any, Callable[[int], None]]:
        parameters = controller_parameters(law_name, implementation)
        _, law = law_from_parameters(ParameterReader(parameters, "fjrc_controller"), nominal)

        def tick(i: int) -> None:
            q, v, theta, theta_dot = states[i]
            desired = table.at(float(times[i])) if with_table else None
            law.update(float(times[i]), q, v, theta, theta_dot, samples[i], PERIOD_S, desired=desired)

        return law, tick

    for label, law_name, with_table in variants:
        ticks, numpy_ticks = [], []
        for _ in range(sizes.repeats):
            _, tick = law_and_tick(law_name, with_table)
            ticks += time_calls(tick, sizes.ticks)
            # the baseline swaps the dynamics of each law's numpy form (ct_hinf's compiled tick
            # calls no NominalDynamics)
            law, tick = law_and_tick(law_name, with_table, "numpy")
            if swap_dynamics(law, numpy_dynamics):
                law.reset()
                numpy_ticks += time_calls(tick, sizes.numpy_ticks)
        medians[label] = percentile_us(ticks, 50)
        p99s[label] = percentile_us(ticks, 99)
        if numpy_ticks:
            numpy_medians[label] = percentile_us(numpy_ticks, 50)
            speedups[label] = numpy_medians[label] / medians[label]
    # ct_hinf as the supervisor runs it, its tick compiled (fjrc_kernel) and in numpy
    numpy_form = []
    for _ in range(sizes.repeats):
        numpy_form += time_calls(law_and_tick("ct_hinf", True, "numpy")[1], sizes.ticks)
    by_implementation = {"compiled": medians["ct_hinf"], "numpy": percentile_us(numpy_form, 50)}
    compiled_speedup = by_implementation["numpy"] / by_implementation["compiled"]
    # the lockstep law's tick as a realtime loop runs it: after 0.7 ms asleep, without and with
    # fjrc-run --idle-poll's pollers
    _, tick = law_and_tick(lockstep_law, lockstep_law == "ct_hinf")
    after_sleep_us = percentile_us(time_calls(tick, sizes.ticks, sleep_s=IDLE_BETWEEN_PERIODS_S), 50)
    with IdlePollers():
        polled = time_calls(tick, sizes.ticks, sleep_s=IDLE_BETWEEN_PERIODS_S)
    after_sleep_polled_us = percentile_us(polled, 50)
    sample_times = time_calls(lambda i: reference.sample(float(times[i])), sizes.ticks)
    result.update(
        {
            "controller_law": lockstep_law,
            "controller_tick_us_median": medians[lockstep_law],
            "controller_tick_us_p99": p99s[lockstep_law],
            "controller_tick_us_median_after_sleep": after_sleep_us,
            "controller_tick_us_median_after_sleep_idle_poll": after_sleep_polled_us,
            "controller_tick_us_median_by_law": medians,
            "controller_tick_us_p99_by_law": p99s,
            "reference_sample_us_median": percentile_us(sample_times, 50),
            "controller_tick_us_median_by_implementation": by_implementation,
            "controller_tick_speedup_compiled_vs_numpy": compiled_speedup,
            "baseline_controller_tick_numpy_us_median_by_law": numpy_medians,
            "controller_tick_speedup_vs_numpy_by_law": speedups,
        }
    )
    return result


def bench_lmi(sizes: Sizes) -> dict[str, Any]:
    inputs, _ = resolve_inputs(load_parameter_files(default_parameter_files(), NODE_NAME))
    seconds, feasible = {}, {}
    for count in sizes.lmi_vertices:
        results = [time_one_solve(inputs, count) for _ in range(sizes.lmi_repeats)]
        seconds[str(count)] = statistics.median(r.seconds for r in results)
        feasible[str(count)] = all(r.feasible for r in results)
    return {"lmi_solve_s": seconds, "lmi_solve_feasible": feasible}


def bench_bag(sizes: Sizes, work: Path) -> dict[str, Any]:
    state = JointState(name=[f"joint_{i}" for i in range(1, 7)], position=[0.1] * 6, velocity=[0.2] * 6)
    state.effort = [300.0] * 6
    topics = [
        ("/clock", "rosgraph_msgs/msg/Clock", serialize_message(Clock())),
        ("/joint_states", "sensor_msgs/msg/JointState", serialize_message(state)),
        ("/motor_states", "sensor_msgs/msg/JointState", serialize_message(state)),
        (
            "/effort_controller/commands",
            "std_msgs/msg/Float64MultiArray",
            serialize_message(Float64MultiArray(data=[1.0] * 6)),
        ),
        (
            "/effort_controller/internals",
            "std_msgs/msg/Float64MultiArray",
            serialize_message(Float64MultiArray(data=[1.0] * 67)),
        ),
    ]
    rates = []
    for repeat in range(sizes.repeats):
        start = time.perf_counter()
        with BagWriter(work / f"bag_write_{repeat}") as bag:
            for name, type_name, _ in topics:
                bag.add_topic(name, type_name, [qos_profile_dict()])
            for period in range(sizes.bag_periods):
                for name, _, data in topics:
                    bag.write(name, data, 1_000_000 * period)
        rates.append(sizes.bag_periods * len(topics) / (time.perf_counter() - start))
    return {"bag_write_msgs_per_s": statistics.median(rates)}

