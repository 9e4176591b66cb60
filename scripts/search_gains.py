#!/usr/bin/env python3
"""Search every built-in law's gains for a loop with delay and estimated velocities, one method for all.

    .venv/bin/python scripts/search_gains.py                          # 1 period, 500 Hz estimate
    .venv/bin/python scripts/search_gains.py --delay-periods 1 --velocity-cutoff-hz 500 --laws ct_hinf

Each law has two kinds of gains: the slow ones that set its link-error bandwidth (lambda1, lambda2
of a_r, v_r and s for ct_hinf, ct_rigid and singular_perturbation; the motor stiffness of pd_gravity)
and the fast ones that damp the elastic and motor modes, one per axis (ct_hinf: elastic_kd_per_s;
singular_perturbation: fast_damping; ct_rigid: s_gain; pd_gravity: the motor damping). The method,
the same for every law, on the loop linearised at rest and sampled at the control period
(:mod:`fjrc_controller.control.margins`) with the given delay and velocity estimate, over the
scenarios of config/scenarios/ at configurations along the planned reference:

1. For the bandwidth factor alpha = 1, 0.7, 0.5, 0.35, 0.25 in turn (lambda1 x alpha, lambda2 and the
   pd stiffness x alpha^2: largest first), search each axis's fast gain over the factors
   FAST_FACTORS of the law's ideal-condition value, axis after axis, two passes. An axis's gain is
   judged by the poles of the modes that move that axis most (the largest link or motor velocity
   in the eigenvector), over every scenario and configuration: first their stability (the largest
   radius, until it is below 1), then their smallest damping ratio (capped at 0.1), then the same
   two figures of all the loop's poles.
2. The first alpha whose best fast gains keep every scenario stable (spectral radius < 1) with the
   smallest damping ratio at least --min-damping is the law's result; the factors and the gains are
   printed as a controller section for config/conditions/.

The laws' ideal-condition gains are the starting point (config/controller.yaml); a law whose
ideal gains already meet the criterion keeps them (alpha 1, every factor 1 is tried first).
"""

from __future__ import annotations

import argparse
import itertools
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml
from tqdm import tqdm

from fjrc_controller.control.gains import ControllerGains
from fjrc_controller.control.margins import closed_loop, law_feedback
from fjrc_controller.experiment.closed_loop import controller_parameters, plant_robot
from fjrc_controller.experiment.scenario import available_scenarios
from fjrc_controller.synthesis.certificate import read_certificate
from fjrc_controller.trajectory.planner import plan_from_files
from fjrc_msgs_bridge.parameters import ParameterReader, config_dir
from fjrc_sim.robot import FlexibleJointRobot, RobotDescription

LAWS = ("ct_hinf", "ct_rigid", "pd_gravity", "singular_perturbation")
ALPHAS = (1.0, 0.7, 0.5, 0.35, 0.25)
FAST_FACTORS = (1.0, 4.0, 2.0, 0.7, 0.5, 0.35, 0.25, 0.15, 0.1, 0.05, 0.02)
DAMPING_CAP = 0.1  # poles damped better than this do not count in the objective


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
                for factor in FAST_FACTORS:
                    if factor == factors[axis]:
                        continue
                    candidate = factors.copy()
                    candidate[axis] = factor
                    score = evaluator.score(with_factors(gains, law, alpha, candidate), axis)
                    progress.update()
                    if score[0] > evaluator.score(with_factors(gains, law, alpha, factors), axis)[0]:
                        factors = candidate
            best = evaluator.score(with_factors(gains, law, alpha, factors))
        tried.append((alpha, factors, best))
        if best[1] < 1.0 and best[2] >= min_damping:
            return {"alpha": alpha, "factors": factors, "radius": best[1], "damping": best[2], "tried": tried}
    return {"alpha": None, "factors": None, "radius": None, "damping": None, "tried": tried}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="search_gains.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--laws", nargs="+", default=list(LAWS), choices=LAWS)
    parser.add_argument("--scenarios", nargs="+", default=available_scenarios())
    parser.add_argument("--delay-periods", type=int, default=1)
    parser.add_argument("--velocity-cutoff-hz", type=float, default=500.0, help="0: exact velocities")
    parser.add_argument(
        "--link-velocity-cutoff-hz",
        type=float,
        default=0.0,
        help="the controller's own low-pass on the link velocity (its link_velocity_cutoff_hz; 0: none)",
    )
    parser.add_argument("--configurations", type=int, default=4, help="points along the reference")
    parser.add_argument("--min-damping", type=float, default=0.005, help="smallest damping ratio accepted")
    parser.add_argument("--out", type=Path, help="write the controller section found as YAML here")
    args = parser.parse_args(argv)

    read = ParameterReader(controller_parameters(), "fjrc_controller")
    nominal = FlexibleJointRobot.build(RobotDescription.from_parameters(read))
    gains = ControllerGains.from_parameters(read)
    period_s = read.number("control_period_s", positive=True)
    certificate = read_certificate(config_dir() / "lmi" / "certificate.npz")
    reference = plan_from_files(nominal).reference
    configurations = [
        reference.sample(t).q for t in np.linspace(0.0, reference.duration_s, args.configurations)
    ]
    plants = [plant_robot(scenario) for scenario in args.scenarios]
    cutoff = args.velocity_cutoff_hz or None
    link_cutoff = args.link_velocity_cutoff_hz or None
    print(
        f"linearised loop: {args.delay_periods} period(s) of delay, velocities "
        + (f"estimated ({cutoff:g} Hz)" if cutoff else "exact")
        + (f", link velocity low-passed at {link_cutoff:g} Hz" if link_cutoff else "")
        + f"; {len(plants)} scenarios x {len(configurations)} configurations",
        file=sys.stderr,
    )
    section: dict = {}
    total = len(args.laws) * len(ALPHAS) * 2 * 6 * (len(FAST_FACTORS) - 1)
    with tqdm(total=total, desc="gain search", unit="loop", file=sys.stderr) as progress:
        for law in args.laws:
            evaluator = Evaluator(
                law,
                nominal,
                plants,
                configurations,
                period_s,
                args.delay_periods,
                cutoff,
                link_cutoff,
                certificate.P,
                certificate.R,
            )
            result = search_law(evaluator, gains, args.min_damping, progress)
            for alpha, factors, (objective, radius, damping) in result["tried"]:
                tqdm.write(
                    f"{law:22s} alpha {alpha:4.2f} fast x {np.round(factors, 3).tolist()}: "
                    f"spectral radius {radius:.4f}, smallest damping ratio {damping:.4f}",
                    file=sys.stderr,
                )
            if result["alpha"] is None:
                tqdm.write(f"{law}: no gains found", file=sys.stderr)
                continue
            section.update(
                controller_section(with_factors(gains, law, result["alpha"], result["factors"]), law)
            )
    text = yaml.safe_dump({"fjrc_controller": {"ros__parameters": section}}, sort_keys=False)
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
