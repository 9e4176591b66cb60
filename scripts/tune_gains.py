#!/usr/bin/env python3
"""Check the gains of config/controller.yaml: linear margins, closed-loop errors, tick cost.

    .venv/bin/python scripts/tune_gains.py                       # everything, all laws
    .venv/bin/python scripts/tune_gains.py --laws ct_hinf --skip-sims
    .venv/bin/python scripts/tune_gains.py --laws ct_hinf --latency-periods 1 --skip-sims --skip-cost
    .venv/bin/python scripts/tune_gains.py --interim --robust-bandwidth 5 20 5 20 20 40

Scenarios are those of config/scenarios/ (the simulator's plant scale factors there), and
combinations of them joined by "+" (e.g. inertia_plus_30+stiffness_minus_30: each plant factor from
the scenario that changes it from nominal): by default every scenario and the combinations of
inertia and of payload 0 kg with stiffness x0.7 / x1.3.

margins  The closed loop linearised at rest at configurations sampled along the planned
         reference (config/trajectory.yaml, the tool rectangle), discretised exactly at the
         control period with a zero-order hold (plant: link, motor, spring; law: its gains; the
         link-error integral as the law computes it). For every scenario it prints the smallest
         damping ratio of the oscillatory closed-loop poles and the spectral radius (< 1: stable),
         and, on the nominal plant, the gain margin: the largest factor on the whole feedback that
         keeps every pole inside the unit circle. --latency-periods 1: each command acts one control
         period after the state it was computed from (a realtime loop; the lockstep simulator
         has none).
sims     The run fjrc-run makes, without ROS (fjrc_controller.experiment.closed_loop): the simulator
         core as fjrc-sim builds it for the scenario (its sub-steps, torque saturation, divergence
         bounds) from rest at the reference's start, and the controller's Supervisor with the law:
         hold until the reference arrives (--reference-arrives-s), the reference's start point held
         until it starts (--reference-start-s), then 1 s after its end (or --sim-seconds in all);
         lockstep, or --latency-periods 1 as a realtime loop across processes. Tool error
         |FK(q) - FK(q_d)| RMS / max over the whole run (what fjrc-run's metrics.json reports) and
         over the moving reference, joint RMS per joint over the moving reference, peak |tau|
         against the drive limit, peak |Int(e)| against its clamp, saturated periods, and the
         supervisor's tracking-error stop or the simulator's divergence if they happen.
cost     Median wall time of one law update over many calls (this machine, now), for ct_hinf
         also with h_d from a DesiredTorqueTable of the reference.

ct_hinf needs P and R: from --certificate (default: the committed config/lmi/certificate.npz, the P
the controller uses), or with --interim the P = N_c W N_c (R = I) with N_c = N^ at the reference's
mid-range configuration and W = --robust-bandwidth (rad/s per joint), for which the robust gain
(R^T R)^-1 N^^-1 P is W N_c at the centre (no certificate: for exploring gains only).
``ct_hinf_scheduled`` is ct_hinf with ``robust_term: scheduled``.
"""

from __future__ import annotations

import argparse
import statistics
import time
import timeit
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import pinocchio as pin

from fjrc_controller.control.desired_torque import DesiredTorqueModel, DesiredTorqueTable
from fjrc_controller.control.gains import ControllerGains
from fjrc_controller.control.laws import CtHinfLaw, make_law
from fjrc_controller.control.margins import closed_loop, gain_margin, law_feedback, pole_summary
from fjrc_controller.experiment.closed_loop import (
    ClosedLoop,
    LoopOptions,
    LoopSummary,
    controller_parameters,
    plant_robot,
    scenario_files,
)
from fjrc_controller.experiment.scenario import available_scenarios
from fjrc_controller.synthesis.certificate import read_certificate
from fjrc_controller.trajectory.planner import plan_from_files
from fjrc_controller.trajectory.reference import SplineReference
from fjrc_msgs_bridge.parameters import ParameterError, ParameterReader, config_dir, load_parameter_files
from fjrc_sim.robot import FlexibleJointRobot, RobotDescription
from fjrc_sim.simulator import NODE_NAME as SIM_NODE

LAWS = ("ct_hinf", "ct_hinf_scheduled", "ct_rigid", "pd_gravity", "singular_perturbation")
NOMINAL = "nominal"  # the scenario whose plant is the controller's model
COMBINATIONS = (
    "inertia_plus_30+stiffness_minus_30",
    "inertia_minus_30+stiffness_minus_30",
    "inertia_plus_30+stiffness_plus_30",
    "inertia_minus_30+stiffness_plus_30",
    "payload_0kg+stiffness_minus_30",
    "payload_0kg+stiffness_plus_30",
)
SETTLE_S = 1.0  # sims: run on after the reference's end, as fjrc-run does


def say(text: str) -> None:
    print(text, flush=True)


# ----------------------------------------------------------------------------- linear analysis


# ----------------------------------------------------------------------------- helpers


def plant_parameters(scenario: str) -> dict[str, Any]:
    """The plant.* parameters a scenario file of config/scenarios/ gives the simulator."""
    params = load_parameter_files(scenario_files(scenario), SIM_NODE)
    return {key: value for key, value in params.items() if key.startswith("plant.")}


def scenario_layers(name: str) -> tuple[str, dict[str, Any]]:
    """``name`` as (a scenario of config/scenarios/, simulator overrides): a scenario is itself; in a
    combination "a+b+..." the first one's file, then each plant factor another changes from nominal."""
    first, *others = name.split("+")
    nominal = plant_parameters(NOMINAL)
    changed_by = {key: first for key, value in plant_parameters(first).items() if value != nominal.get(key)}
    overrides: dict[str, Any] = {}
    for other in others:
        for key, value in plant_parameters(other).items():
            if value == nominal.get(key):
                continue
            if key in changed_by:
                raise ParameterError(f"scenario {name!r}: {changed_by[key]} and {other} both change {key!r}")
            overrides[key], changed_by[key] = value, other
    return first, overrides


def scenario_name(name: str) -> str:
    """argparse type of a scenario or a combination (see the module docstring)."""
    try:
        scenario_layers(name)
    except ParameterError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return name


def build_plant(scenario: str) -> FlexibleJointRobot:
    """The robot the simulator simulates in ``scenario``."""
    return plant_robot(*scenario_layers(scenario))


def build_law(name: str, gains: ControllerGains, nominal: FlexibleJointRobot, p, r):
    if name == "ct_hinf":
        return CtHinfLaw(
            nominal, replace(gains.ct_hinf, robust_term="certificate"), gains.integral_limit_rad_s, p, r
        )
    if name == "ct_hinf_scheduled":
        return CtHinfLaw(nominal, replace(gains.ct_hinf, robust_term="scheduled"), gains.integral_limit_rad_s)
    return make_law(replace(gains, law=name), nominal)


def sim_line(scenario: str, law: str, summary: LoopSummary, limit: np.ndarray, clamp: np.ndarray) -> str:
    """One run's errors, peaks and events, as printed under "closed loop"."""
    integral = summary.peak_integral_rad_s
    line = (
        f"  {scenario:36s} {law:22s} tool RMS {1e3 * summary.tool_rms_m:.4f} mm (max "
        f"{1e3 * summary.tool_max_m:.4f}), moving {1e3 * summary.moving_tool_rms_m:.4f} "
        f"({1e3 * summary.moving_tool_max_m:.4f}); joint RMS moving "
        f"{np.linalg.norm(summary.moving_joint_rms_per_joint_rad):.2e} rad, peak |tau|/limit "
        f"{np.max(summary.peak_commanded_torque_nm / limit):.2f}, peak |Int e|/clamp "
        + ("none" if np.isnan(integral).all() else f"{np.nanmax(integral / clamp):.3f}")
    )
    if summary.saturated_periods.any():
        line += f"; saturated periods {summary.saturated_periods.tolist()}"
    if summary.tracking_lost_at_s is not None:
        line += f"; TRACKING LOST at {summary.tracking_lost_at_s:.3f} s"
    if summary.diverged:
        line += f"; DIVERGED ({summary.divergence})"
    per_joint = np.array2string(summary.moving_joint_rms_per_joint_rad, precision=2)
    return line + f"\n  {'':36s} {'':22s} per joint {per_joint}"


def tick_cost_us(
    law, reference: SplineReference, period_s: float, nominal: FlexibleJointRobot, calls: int, table=None
) -> float:
    """Median time of one update; with ``table``, h_d comes from ``table.at`` (its time included)."""
    rng = np.random.default_rng(0)
    times = np.linspace(0.0, reference.duration_s, calls)
    samples = [reference.sample(t) for t in times]
    k = nominal.stiffness_nm_per_rad
    timings = []
    for t, ref in zip(times, samples):
        q = ref.q + 1e-4 * rng.normal(size=6)
        v = ref.qd + 1e-3 * rng.normal(size=6)
        theta = q + nominal.gravity(q) / k
        start = time.perf_counter()
        law.update(0.0, q, v, theta, v, ref, period_s, None if table is None else table.at(t))
        timings.append(time.perf_counter() - start)
    return 1e6 * statistics.median(timings)


# ----------------------------------------------------------------------------- main


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="tune_gains.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--laws", nargs="+", default=list(LAWS), choices=LAWS)
    scenarios = available_scenarios()
    parser.add_argument(
        "--scenarios",
        nargs="+",
        type=scenario_name,
        default=scenarios + list(COMBINATIONS),
        help="margins: scenarios of config/scenarios/ or combinations (default: all, and the combinations)",
    )
    parser.add_argument(
        "--sim-scenarios",
        nargs="+",
        type=scenario_name,
        default=scenarios,
        help="sims: scenarios or combinations (default: every scenario of config/scenarios/)",
    )
    parser.add_argument(
        "--certificate",
        default=str(config_dir() / "lmi" / "certificate.npz"),
        help="LMI certificate (.npz) of ct_hinf's P, R (default: the committed one)",
    )
    parser.add_argument("--interim", action="store_true", help="ct_hinf with P = N_c W N_c, not certified")
    parser.add_argument(
        "--robust-bandwidth",
        nargs=6,
        type=float,
        default=[5.0, 20.0, 5.0, 20.0, 20.0, 40.0],
        help="W of --interim, rad/s",
    )
    parser.add_argument(
        "--latency-periods",
        type=int,
        default=0,
        help="command latency, periods (margins; sims: d >= 1 = realtime, each command d periods late)",
    )
    parser.add_argument(
        "--velocity-cutoff-hz",
        type=float,
        default=0.0,
        help="margins: the law sees velocities as a drive estimates them, low-passed at this cut-off "
        "(0: exact)",
    )
    parser.add_argument(
        "--reference-arrives-s",
        type=float,
        default=0.012,
        help="sims: sim time of the first tick with the reference (fjrc-run: 0.012 s)",
    )
    parser.add_argument(
        "--reference-start-s", type=float, default=0.51, help="sims: its start (fjrc-run: 0.51 s)"
    )
    parser.add_argument(
        "--sim-seconds",
        type=float,
        help=f"sims: sim time of each run (default: until {SETTLE_S:g} s after the reference's end)",
    )
    parser.add_argument(
        "--configurations", type=int, default=8, help="points along the reference for the margins"
    )
    parser.add_argument("--tick-calls", type=int, default=2000)
    parser.add_argument("--skip-margins", action="store_true")
    parser.add_argument("--skip-sims", action="store_true")
    parser.add_argument("--skip-cost", action="store_true")
    args = parser.parse_args(argv)

    read = ParameterReader(controller_parameters(), "fjrc_controller")
    description = RobotDescription.from_parameters(read)
    gains = ControllerGains.from_parameters(read)
    period_s = read.number("control_period_s", positive=True)
    nominal = FlexibleJointRobot.build(description)
    say("planning the reference (config/trajectory.yaml) ...")
    planned = plan_from_files(nominal)
    reference = planned.reference
    centre = 0.5 * (planned.joint_min_rad + planned.joint_max_rad)
    if not args.interim:
        certificate = read_certificate(args.certificate)
        p, r = certificate.P, certificate.R
        say(f"ct_hinf: P, R from {args.certificate} (gamma {certificate.gamma:.4g})")
    else:
        n_c = nominal.mass_matrix(centre) + np.diag(nominal.reflected_inertia_kg_m2)
        p, r = n_c @ np.diag(args.robust_bandwidth) @ n_c, np.eye(6)
        say(
            f"ct_hinf: interim P = N_c W N_c, R = I, W = {args.robust_bandwidth} rad/s, "
            f"N_c at {np.round(centre, 3)}"
        )
    say(
        f"reference: {reference.duration_s:.2f} s, peak joint speed "
        f"{np.round(planned.peak_joint_speed_rad_per_s, 3)} rad/s"
    )

    cutoff = args.velocity_cutoff_hz or None
    if not args.skip_margins:
        configurations = [
            reference.sample(t).q for t in np.linspace(0.0, reference.duration_s, args.configurations)
        ]
        say(
            f"\nmargins: smallest damping ratio / spectral radius over {len(configurations)} configurations, "
            f"{args.latency_periods} period(s) of latency, velocities "
            + (f"estimated by the drive ({cutoff:g} Hz)" if cutoff else "exact")
        )
        plants = {scenario: build_plant(scenario) for scenario in dict.fromkeys([NOMINAL, *args.scenarios])}
        for name in args.laws:

            def feedback(q, name=name):
                return law_feedback(name, gains, nominal, q, p, r)

            line = []
            for scenario in args.scenarios:
                plant = plants[scenario]
                worst = [
                    pole_summary(
                        closed_loop(plant, feedback(q), q, period_s, 1.0, args.latency_periods, cutoff),
                        period_s,
                    )
                    for q in configurations
                ]
                line.append(f"{scenario} {min(w[1] for w in worst):.3f}/{max(w[0] for w in worst):.4f}")
            margin = gain_margin(
                plants[NOMINAL],
                feedback,
                configurations[:: max(1, len(configurations) // 4)],
                period_s,
                args.latency_periods,
                cutoff,
            )
            say(f"  {name:22s} gain margin (nominal) {margin:.2f}; " + "; ".join(line))

    if not args.skip_sims:
        duration_s = args.sim_seconds or args.reference_start_s + reference.duration_s + SETTLE_S
        timing = "lockstep"
        if args.latency_periods:
            timing = f"realtime, commands {args.latency_periods} period(s) late"
        say(
            f"\nclosed loop as fjrc-run ({timing}): reference from {args.reference_arrives_s} s, "
            f"moving {args.reference_start_s}-{args.reference_start_s + reference.duration_s:.2f} s; "
            f"{duration_s:.2f} s per run"
        )
        options = LoopOptions(
            duration_s,
            arrives_s=args.reference_arrives_s,
            start_s=args.reference_start_s,
            delay_periods=args.latency_periods,
            internals=("int_e",),
        )
        limit = description.drives.torque_limit_nm
        for scenario in args.sim_scenarios:
            file, overrides = scenario_layers(scenario)
            for name in args.laws:
                loop = ClosedLoop.from_files(
                    file,
                    law=build_law(name, gains, nominal, p, r),
                    initial_q_rad=planned.start_position_rad,
                    sim_overrides=overrides,
                )
                summary = loop.run(reference, options).summary
                say(sim_line(scenario, name, summary, limit, gains.integral_limit_rad_s))

    if not args.skip_cost:
        say(f"\ntick cost: median of {args.tick_calls} calls (reference sampling not included)")
        start = time.perf_counter()
        table = DesiredTorqueTable(DesiredTorqueModel(nominal), reference, period_s).build()
        say(f"  h_d table of the reference: {time.perf_counter() - start:.2f} s to build")
        calibration = min(
            timeit.repeat(
                lambda: pin.rnea(nominal.model, nominal.data, centre, centre, centre), number=1000, repeat=5
            )
        )
        say(f"  (machine speed now: pin.rnea {1e3 * calibration:.2f} us)")
        for name in args.laws:
            law = build_law(name, gains, nominal, p, r)
            cost = tick_cost_us(law, reference, period_s, nominal, args.tick_calls)
            line = f"  {name:22s} {cost:7.1f} us"
            if name.startswith("ct_hinf"):
                with_table = tick_cost_us(law, reference, period_s, nominal, args.tick_calls, table)
                line += f", with the h_d table {with_table:7.1f} us"
            say(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
