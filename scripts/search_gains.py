#!/usr/bin/env python3
"""Tune every built-in law for a loop with delay and estimated velocities: one method for all laws.

    .venv/bin/python scripts/search_gains.py --out runs/gain_search/practical_gains.yaml

Each law has two kinds of gains: the slow ones that set its link-error bandwidth (lambda1, lambda2
of a_r, v_r and s for ct_hinf, ct_rigid and singular_perturbation; the motor stiffness of pd_gravity)
and the fast ones that damp the elastic and motor modes, one per axis (ct_hinf: elastic_kd_per_s;
singular_perturbation: fast_damping; ct_rigid: s_gain; pd_gravity: the motor damping). The
controller may also low-pass the measured link velocity (``link_velocity_cutoff_hz``, per axis, one
setting for every law: it is part of the measurement chain, not of a law).

1. Linear search, per law and link filter cut-off, on the loop linearised at rest and sampled at the
   control period (:mod:`fjrc_controller.control.margins`) with the given delay and drive velocity
   estimate, over the scenarios of config/scenarios/ at configurations along the planned reference.
   For the bandwidth factor alpha = 1, 0.7, 0.5, 0.35, 0.25 in turn (lambda1 x alpha, lambda2 and the
   pd stiffness x alpha^2: largest first), each axis's fast gain is searched over FAST_FACTORS of the
   law's ideal-condition value, axis after axis, two passes. An axis's gain is judged by the poles
   of the modes that move that axis most (the largest link or motor velocity in the eigenvector),
   over every scenario and configuration: first their stability (the largest radius, until it is
   below 1), then their smallest damping ratio (capped at 0.1), then the same two figures of all
   the loop's poles. The first alpha whose gains keep every case stable with a smallest damping
   ratio of at least --min-damping is the law's candidate; if none is, the least unstable one tried
   (smallest spectral radius) is, and the runs decide.
2. Runs: every law's candidate and its ideal-condition gains (config/controller.yaml), with each
   link filter, run on every scenario under --condition (the ROS-free closed loop, the plant's
   friction, quantization, noise and delay included) as fjrc-report runs them. A law's candidate is
   judged by: stable on every scenario, then the number of scenarios whose torque rate (RMS change
   per period, % of the axis's peak, largest axis) is within --rate-limit-percent, then the mean
   log RMS true tool error. Per cut-off each law takes its better candidate; the cut-off with the
   best sum over the laws (the same three figures) is chosen, and the controller section of the
   chosen gains is printed (and written to --out) for config/conditions/.

A law whose ideal-condition gains win keeps them (its section is then empty).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml
from tqdm import tqdm

from fjrc_controller.control.gains import ControllerGains
from fjrc_controller.control.margins import closed_loop, law_feedback
from fjrc_controller.experiment.ablation import AblationCase, run_cases
from fjrc_controller.experiment.closed_loop import controller_parameters, plant_robot
from fjrc_controller.experiment.scenario import Condition, available_scenarios
from fjrc_controller.synthesis.certificate import read_certificate
from fjrc_controller.trajectory.planner import plan_from_files
from fjrc_msgs_bridge.parameters import ParameterReader, config_dir, flatten, nest
from fjrc_sim.robot import FlexibleJointRobot, RobotDescription

LAWS = ("ct_hinf", "ct_rigid", "pd_gravity", "singular_perturbation")
ALPHAS = (1.0, 0.7, 0.5, 0.35, 0.25)
FAST_FACTORS = (1.0, 4.0, 2.0, 0.7, 0.5, 0.35, 0.25, 0.15, 0.1, 0.05, 0.02)
DAMPING_CAP = 0.1
# laws that never read the link velocity: the controller's link filter changes nothing for them, so
# they are searched and run once, without it, and stand for every cut-off
LINK_VELOCITY_BLIND = ("pd_gravity",)  # poles damped better than this do not count in the objective


def fast_gain(gains: ControllerGains, law: str) -> np.ndarray:
    return {
        "ct_hinf": gains.ct_hinf.elastic_kd_per_s,
        "singular_perturbation": gains.singular_perturbation.fast_damping_nm_s_per_rad,
        "ct_rigid": gains.ct_rigid.s_gain_nm_s_per_rad,
        "pd_gravity": gains.pd_gravity.damping_nm_s_per_rad,
    }[law]


def with_factors(gains: ControllerGains, law: str, alpha: float, factors: np.ndarray) -> ControllerGains:
    """``gains`` with ``law``'s bandwidth scaled by alpha and its fast gains by ``factors``."""

    def link(g):
        return replace(g, lambda1_per_s=g.lambda1_per_s * alpha, lambda2_per_s2=g.lambda2_per_s2 * alpha**2)

    if law == "ct_hinf":
        g = gains.ct_hinf
        return replace(
            gains, ct_hinf=replace(g, link=link(g.link), elastic_kd_per_s=g.elastic_kd_per_s * factors)
        )
    if law == "singular_perturbation":
        g = gains.singular_perturbation
        return replace(
            gains,
            singular_perturbation=replace(
                g,
                rigid=replace(g.rigid, link=link(g.rigid.link)),
                fast_damping_nm_s_per_rad=g.fast_damping_nm_s_per_rad * factors,
            ),
        )
    if law == "ct_rigid":
        g = gains.ct_rigid
        return replace(
            gains, ct_rigid=replace(g, link=link(g.link), s_gain_nm_s_per_rad=g.s_gain_nm_s_per_rad * factors)
        )
    g = gains.pd_gravity
    return replace(
        gains,
        pd_gravity=replace(
            g,
            stiffness_nm_per_rad=g.stiffness_nm_per_rad * alpha**2,
            damping_nm_s_per_rad=g.damping_nm_s_per_rad * factors,
        ),
    )


def controller_section(gains: ControllerGains, law: str) -> dict:
    """The parameters (nested, as in controller.yaml) that :func:`with_factors` changes."""

    def values(array: np.ndarray) -> list[float]:
        return [float(f"{value:.4g}") for value in array]

    if law == "pd_gravity":
        g = gains.pd_gravity
        return {
            "pd_gravity": {
                "stiffness_nm_per_rad": values(g.stiffness_nm_per_rad),
                "damping_nm_s_per_rad": values(g.damping_nm_s_per_rad),
            }
        }
    if law == "ct_hinf":
        link, fast = gains.ct_hinf.link, {"elastic_kd_per_s": values(gains.ct_hinf.elastic_kd_per_s)}
    elif law == "ct_rigid":
        link, fast = gains.ct_rigid.link, {"s_gain_nm_s_per_rad": values(gains.ct_rigid.s_gain_nm_s_per_rad)}
    else:
        g = gains.singular_perturbation
        link, fast = g.rigid.link, {"fast_damping_nm_s_per_rad": values(g.fast_damping_nm_s_per_rad)}
    return {
        law: {
            "lambda1_per_s": values(link.lambda1_per_s),
            "lambda2_per_s2": values(link.lambda2_per_s2),
            **fast,
        }
    }


class Evaluator:
    """Worst-case pole figures of one law's linearised loop over plants and configurations."""

    def __init__(
        self, law, nominal, plants, configurations, period_s, delay, cutoff, link_cutoff, p, r
    ) -> None:
        self.law, self.nominal, self.plants, self.configurations = law, nominal, plants, configurations
        self.period_s, self.delay, self.cutoff, self.p, self.r = period_s, delay, cutoff, p, r
        self.link_cutoff = link_cutoff

    def poles(self, gains: ControllerGains) -> tuple[np.ndarray, np.ndarray]:
        """Per axis, over every plant and configuration: the largest pole radius and the smallest
        damping ratio of the oscillatory poles whose mode moves that axis most (the axis with the
        largest link or motor velocity in the pole's eigenvector)."""
        n = 6
        radius, damping = np.zeros(n), np.full(n, DAMPING_CAP)
        for plant, q in itertools.product(self.plants, self.configurations):
            feedback = law_feedback(self.law, gains, self.nominal, q, self.p, self.r)
            matrix = closed_loop(
                plant, feedback, q, self.period_s, 1.0, self.delay, self.cutoff, self.link_cutoff
            )
            z, vectors = np.linalg.eig(matrix)
            keep = np.abs(z) > 1e-9  # the delay and filter states' poles at 0
            z, vectors = z[keep], vectors[:, keep]
            speeds = np.abs(vectors[n : 2 * n]) + np.abs(vectors[3 * n : 4 * n])
            axis = np.argmax(speeds, axis=0)
            s = np.log(z.astype(complex)) / self.period_s
            zeta = np.where(np.abs(s.imag) > 1.0, -s.real / np.abs(s), DAMPING_CAP)
            np.maximum.at(radius, axis, np.abs(z))
            np.minimum.at(damping, axis, np.minimum(zeta, DAMPING_CAP))
        return radius, damping

    def score(self, gains: ControllerGains, axis: int | None = None) -> tuple[tuple, float, float]:
        """(objective for ``axis`` (all axes if None): how far inside the unit circle its poles stay
        (0 once stable), then their smallest damping ratio (capped at DAMPING_CAP), then the others';
        the spectral radius; the smallest damping ratio over all axes)."""
        radius, damping = self.poles(gains)
        mine = slice(None) if axis is None else slice(axis, axis + 1)
        objective = (
            min(1.0 - float(radius[mine].max()), 0.0),
            float(damping[mine].min()),
            min(1.0 - float(radius.max()), 0.0),
            float(damping.min()),
        )
        return objective, float(radius.max()), float(damping.min())


def search_law(evaluator: Evaluator, gains: ControllerGains, min_damping: float, progress) -> dict:
    law = evaluator.law
    tried = []
    for alpha in ALPHAS:
        factors = np.ones(6)
        for _ in range(2):
            for axis in range(6):
                current = evaluator.score(with_factors(gains, law, alpha, factors), axis)[0]
                for factor in FAST_FACTORS:
                    if factor == factors[axis]:
                        continue
                    candidate = factors.copy()
                    candidate[axis] = factor
                    score = evaluator.score(with_factors(gains, law, alpha, candidate), axis)[0]
                    progress.update()
                    if score > current:
                        factors, current = candidate, score
            best = evaluator.score(with_factors(gains, law, alpha, factors))
        tried.append((alpha, factors, best))
        met = best[1] < 1.0 and best[2] >= min_damping
        if met:
            break
    else:  # none meets the criterion: the least unstable one tried (friction may still damp it in runs)
        alpha, factors, best = min(tried, key=lambda entry: (entry[2][1], -entry[2][2]))
    return dict(alpha=alpha, factors=factors, radius=best[1], damping=best[2], tried=tried, met=met)


Cutoff = tuple[float, ...]  # the link filter's cut-offs, Hz: one for every axis, or one per axis; 0 = none


def cutoff_spec(text: str) -> Cutoff:
    """argparse type: "100" (every axis) or "100,100,100,25,25,25" (per axis), Hz, >= 0."""
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: one number or 6, comma-separated") from None
    if len(values) not in (1, 6) or any(not math.isfinite(v) or v < 0.0 for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: one number or 6, comma-separated, each >= 0")
    return values


def label(cutoff: Cutoff) -> str:
    return "-".join(f"{value:g}" for value in cutoff)


def cutoff_value(cutoff: Cutoff) -> float | list[float]:
    """As ``link_velocity_cutoff_hz`` is written."""
    return float(cutoff[0]) if len(cutoff) == 1 else [float(value) for value in cutoff]


def linear_stage(args, law: str, link_cutoff: Cutoff, setup: dict, progress) -> dict | None:
    """The linear search of ``law`` with the controller's link filter at ``link_cutoff`` Hz (0: none):
    its controller section (flat keys). Cached in ``--work-dir`` as <law>_<cutoff>.yaml."""
    cache = args.work_dir / f"{law}_{label(link_cutoff)}.yaml"
    if cache.exists():
        return flatten(yaml.safe_load(cache.read_text()))
    evaluator = Evaluator(
        law,
        setup["nominal"],
        setup["plants"],
        setup["configurations"],
        setup["period_s"],
        args.delay_periods,
        args.velocity_cutoff_hz or None,
        cutoff_value(link_cutoff) if any(link_cutoff) else None,
        setup["p"],
        setup["r"],
    )
    result = search_law(evaluator, setup["gains"], args.min_damping, progress)
    for alpha, factors, (_, radius, damping) in result["tried"]:
        tqdm.write(
            f"{law:22s} link filter {label(link_cutoff)} Hz, alpha {alpha:4.2f} fast x "
            f"{np.round(factors, 3).tolist()}: spectral radius {radius:.4f}, smallest damping ratio "
            f"{damping:.4f}",
            file=sys.stderr,
        )
    if not result["met"]:
        tqdm.write(
            f"{law}, link filter {label(link_cutoff)} Hz: no gains meet the criterion; the least unstable "
            f"(alpha {result['alpha']:g}, spectral radius {result['radius']:.4f}) goes to the runs",
            file=sys.stderr,
        )
    section = controller_section(with_factors(setup["gains"], law, result["alpha"], result["factors"]), law)
    cache.write_text(yaml.safe_dump(section, sort_keys=False))
    return flatten(section)


def write_condition(path: Path, plant: dict, controller: dict) -> Path:
    """A condition file of the simulator's ``plant`` keys and the controller's ``controller`` keys."""
    document = {
        "fjrc_sim": {"ros__parameters": nest(plant)},
        "fjrc_controller": {"ros__parameters": nest(controller)},
    }
    path.write_text(
        "# A candidate of scripts/search_gains.py: the condition's plant, these controller gains.\n"
        + yaml.safe_dump(document, sort_keys=False)
    )
    return path


def law_score(rows: list[dict], rate_limit: float) -> tuple:
    """A law's candidate over the scenarios: (stable on every scenario, scenarios within the torque-rate
    limit, minus the mean log RMS tool error): larger is better."""
    stable = all(row["outcome"] == "stable" for row in rows)
    within = sum(1 for row in rows if (row.get("torque_rate_rms_percent_max") or math.inf) <= rate_limit)
    errors = [row.get("tool_rms_m") or 1.0 for row in rows]
    return (stable, within, -float(np.mean(np.log(errors))))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="search_gains.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--laws", nargs="+", default=list(LAWS), choices=LAWS)
    parser.add_argument("--scenarios", nargs="+", default=available_scenarios())
    parser.add_argument("--delay-periods", type=int, default=1)
    parser.add_argument("--velocity-cutoff-hz", type=float, default=500.0, help="0: exact velocities")
    parser.add_argument(
        "--link-velocity-cutoffs",
        type=cutoff_spec,
        nargs="+",
        default=[(0.0,), (100.0,), (50.0,)],
        help="the controller's own low-pass on the link velocity to try (its link_velocity_cutoff_hz, Hz; "
        "0: none); one for every law",
    )
    parser.add_argument("--configurations", type=int, default=4, help="points along the reference")
    parser.add_argument("--min-damping", type=float, default=0.001, help="smallest damping ratio accepted")
    parser.add_argument(
        "--condition", default="practical", help="runs: the condition whose plant the candidates run on"
    )
    parser.add_argument("--rate-limit-percent", type=float, default=5.0, help="runs: torque-rate target")
    parser.add_argument("--processes", type=int, default=2, help="runs: worker processes")
    parser.add_argument(
        "--work-dir", type=Path, default=Path("runs/gain_search"), help="cache and candidates"
    )
    parser.add_argument("--out", type=Path, help="write the chosen controller section as YAML here")
    args = parser.parse_args(argv)
    args.work_dir.mkdir(parents=True, exist_ok=True)

    read = ParameterReader(controller_parameters(), "fjrc_controller")
    nominal = FlexibleJointRobot.build(RobotDescription.from_parameters(read))
    certificate = read_certificate(config_dir() / "lmi" / "certificate.npz")
    reference = plan_from_files(nominal).reference
    setup = dict(
        nominal=nominal,
        gains=ControllerGains.from_parameters(read),
        period_s=read.number("control_period_s", positive=True),
        configurations=[
            reference.sample(t).q for t in np.linspace(0.0, reference.duration_s, args.configurations)
        ],
        plants=[plant_robot(scenario) for scenario in args.scenarios],
        p=certificate.P,
        r=certificate.R,
    )
    print(
        f"1. linearised loop: {args.delay_periods} period(s) of delay, velocities "
        + (f"estimated ({args.velocity_cutoff_hz:g} Hz)" if args.velocity_cutoff_hz else "exact")
        + f"; {len(setup['plants'])} scenarios x {len(setup['configurations'])} configurations",
        file=sys.stderr,
    )
    found: dict[tuple[str, float], dict | None] = {}
    total = len(args.laws) * len(args.link_velocity_cutoffs) * len(ALPHAS) * 2 * 6 * (len(FAST_FACTORS) - 1)
    with tqdm(total=total, desc="linear search", unit="loop", file=sys.stderr) as progress:
        for law in args.laws:
            for cutoff in args.link_velocity_cutoffs:
                if law in LINK_VELOCITY_BLIND and any(cutoff):
                    continue
                found[law, cutoff] = linear_stage(args, law, cutoff, setup, progress)

    condition = Condition.load(args.condition)
    plant = condition.parameters("fjrc_sim")
    base = {  # the condition's controller parameters other than the searched ones (its friction model)
        key: value
        for key, value in condition.parameters("fjrc_controller").items()
        if key.split(".")[0] not in LAWS and key != "link_velocity_cutoff_hz"
    }
    cases, candidates = [], {}
    for cutoff in args.link_velocity_cutoffs:
        for law in args.laws:
            if law in LINK_VELOCITY_BLIND and any(cutoff):
                continue
            for kind, section in (("ideal_gains", {}), ("searched", found[law, cutoff])):
                if section is None:
                    continue
                name = f"{law}_{kind}_link_{label(cutoff)}hz"
                controller = {**base, **section, "link_velocity_cutoff_hz": cutoff_value(cutoff)}
                path = write_condition(args.work_dir / f"{name}.yaml", plant, controller)
                candidates[name] = (law, cutoff, controller)
                cases += [AblationCase(name, str(path), scenario, law) for scenario in args.scenarios]
    print(f"2. runs under {condition.name}: {len(cases)} ({len(candidates)} candidates)", file=sys.stderr)
    cached = args.work_dir / "runs.json"  # the runs of every candidate run before, reused
    previous = {
        (r["row"], r["scenario"], r["law"]): r
        for r in (json.loads(cached.read_text()) if cached.exists() else [])
    }
    missing = [case for case in cases if (case.row, case.scenario, case.law) not in previous]
    print(f"   {len(cases) - len(missing)} of them ran before ({cached})", file=sys.stderr)
    for row in run_cases(missing, args.processes, sys.stderr):
        previous[row["row"], row["scenario"], row["law"]] = row
    cached.write_text(json.dumps(list(previous.values()), indent=2))
    results = [previous[case.row, case.scenario, case.law] for case in cases]
    by_candidate: dict[str, list[dict]] = {}
    for row in results:
        by_candidate.setdefault(row["row"], []).append(row)
    print(f"\n{'candidate':48s} {'stable':>6s} {'rate<=':>6s} {'RMS tool error per scenario [mm]':s}")
    scores = {}
    for name, rows in by_candidate.items():
        scores[name] = law_score(rows, args.rate_limit_percent)
        errors = " ".join(
            f"{1e3 * row['tool_rms_m']:.4f}" if row.get("tool_rms_m") else row["outcome"] for row in rows
        )
        rates = max((row.get("torque_rate_rms_percent_max") or math.inf) for row in rows)
        print(
            f"{name:48s} {str(scores[name][0]):>6s} {scores[name][1]:6d} {errors}  (rate max {rates:.2f} %)"
        )
    best_per_cutoff = {}
    for cutoff in args.link_velocity_cutoffs:
        chosen = {}
        for law in args.laws:
            runs_at = (0.0,) if law in LINK_VELOCITY_BLIND else cutoff
            mine = [name for name, (l, c, _) in candidates.items() if l == law and c == runs_at]
            chosen[law] = max(mine, key=lambda name: scores[name])
        total_score = (
            sum(scores[name][0] for name in chosen.values()),
            sum(scores[name][1] for name in chosen.values()),
            sum(scores[name][2] for name in chosen.values()),
        )
        best_per_cutoff[cutoff] = (total_score, chosen)
    cutoff = max(best_per_cutoff, key=lambda c: best_per_cutoff[c][0])
    chosen = best_per_cutoff[cutoff][1]
    print(f"\nchosen: the link filter at {label(cutoff)} Hz; " + ", ".join(chosen.values()))
    section = {"link_velocity_cutoff_hz": cutoff_value(cutoff)}
    for name in chosen.values():
        section.update({k: v for k, v in candidates[name][2].items() if k != "link_velocity_cutoff_hz"})
    text = yaml.safe_dump({"fjrc_controller": {"ros__parameters": nest(section)}}, sort_keys=False)
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
