"""What ``fjrc-report`` writes of its runs: the results table (one row a condition x scenario x law),
the corner statistics and the paper's claims checked in numbers, per condition.

A run is keyed ``(condition, scenario, law)`` (:data:`RunKey`). Its figures come from its
``metrics.json`` (:mod:`fjrc_controller.experiment.metrics`): the errors of the simulator's true
state (``state_source``), the torques it commanded and their change per period.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from fjrc_controller.experiment.metrics import stop_note
from fjrc_controller.experiment.scenario import IDEAL, available_scenarios
from fjrc_controller.experiment.series import MEASURED_JOINT_TOPIC, RunSeries

LAWS = ("ct_hinf", "ct_rigid", "pd_gravity", "singular_perturbation")
# tool slower than this share of its peak speed: "at a corner, or starting or stopping"
SLOW_SHARE = 0.05

RunKey = tuple[str, str, str]  # (condition, scenario, law)


def slow_mask(run: RunSeries, errors: dict[str, np.ndarray]) -> np.ndarray:
    """States where the desired tool moves slower than SLOW_SHARE of its peak (corners, start, stop)."""
    desired = errors["desired_tool"]
    speed = np.linalg.norm(np.gradient(desired, run.t_s, axis=0), axis=1)
    return speed < SLOW_SHARE * speed.max()


def corner_statistics(run: RunSeries, errors: dict[str, np.ndarray]) -> dict[str, float]:
    norm = np.linalg.norm(errors["tool"], axis=1)
    t_ref = run.t_s - run.reference_start_s
    moving_window = (t_ref >= 0.0) & (t_ref <= run.reference.duration_s)
    slow = slow_mask(run, errors) & moving_window
    cruise = ~slow & moving_window
    return {
        "rms_slow_m": float(np.sqrt(np.mean(norm[slow] ** 2))) if slow.any() else 0.0,
        "rms_cruise_m": float(np.sqrt(np.mean(norm[cruise] ** 2))) if cruise.any() else 0.0,
        "max_slow_m": float(norm[slow].max()) if slow.any() else 0.0,
        "max_cruise_m": float(norm[cruise].max()) if cruise.any() else 0.0,
    }


def run_note(metrics: dict, condition: str) -> str:
    """The table's note on a run: diverged, stopped, tracking lost; under a condition other than the
    ideal one, also errors measured on what the drives reported (a bag without the true state)."""
    note = "DIVERGED (stopped)" if metrics.get("diverged") else ""
    if not note and metrics.get("stopped_tracking_lost"):
        note = stop_note(metrics)
    elif not note and metrics.get("tracking_lost"):
        note = f"TRACKING LOST (max joint error {max(metrics['joint_error_max_rad']):.2f} rad)"
    if condition != IDEAL and metrics.get("state_source", MEASURED_JOINT_TOPIC) == MEASURED_JOINT_TOPIC:
        measured = f"errors of {MEASURED_JOINT_TOPIC}: no true state in the bag"
        note = f"{note}; {measured}" if note else measured
    return note


def _torque_rate_cell(metrics: dict) -> str:
    rates = metrics.get("torque_rate_rms_percent")
    if not rates or any(rate is None for rate in rates):
        return "-"
    axis = int(np.argmax(rates))
    return f"{rates[axis]:.4f} ({axis + 1})"


def results_table(
    metrics: Mapping[RunKey, dict | None],
    scenarios: Sequence[str],
    laws: Sequence[str],
    conditions: Sequence[str] = (IDEAL,),
) -> str:
    """One row a condition x scenario x law, by condition (in the given order), then scenario and
    law. The errors of a run the supervisor's tracking-error stop ended are those up to the stop;
    the torque rate is the largest axis's RMS change per period, % of that axis's peak |tau|."""
    lines = [
        "| condition | scenario | law | RMS tool error [mm] | max tool error [mm] | max torque [Nm] (joint) "
        "| RMS torque rate [%] (joint) | L2 ratio | certified | note |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for condition in conditions:
        for scenario in scenarios:
            for law in laws:
                m = metrics.get((condition, scenario, law))
                if m is None:
                    lines.append(f"| {condition} | {scenario} | {law} | - | - | - | - | - | - | no result |")
                    continue
                torques = np.asarray(m["torque_max_nm"])
                joint = int(np.argmax(torques))
                rms, worst = m["cartesian_error_rms_m"], m["cartesian_error_max_m"]
                if m.get("stopped_tracking_lost") and "cartesian_error_rms_until_stop_m" in m:
                    rms, worst = m["cartesian_error_rms_until_stop_m"], m["cartesian_error_max_until_stop_m"]
                l2 = f"{m['l2_gain_ratio']:.3f}" if m.get("l2_gain_ratio") is not None else "-"
                cert = f"{m['certified_fraction']:.3f}" if m.get("certified_fraction") is not None else "-"
                lines.append(
                    f"| {condition} | {scenario} | {law} | {rms * 1e3:.4f} | {worst * 1e3:.4f} "
                    f"| {torques[joint]:.0f} ({joint + 1}) | {_torque_rate_cell(m)} | {l2} | {cert} "
                    f"| {run_note(m, condition)} |"
                )
    return "\n".join(lines) + "\n"


def claims(
    metrics: Mapping[tuple[str, str], dict | None], corner_stats: Mapping[tuple[str, str], dict]
) -> str:
    """The paper's claims, checked in numbers, over the runs of one condition (keyed (scenario, law))."""

    def rms(key: tuple[str, str]) -> float:
        return metrics[key]["cartesian_error_rms_m"]

    lines = []
    nominal = metrics.get(("nominal", "ct_hinf"))
    if ("nominal", "ct_hinf") in corner_stats:
        c = corner_stats[("nominal", "ct_hinf")]
        ratio = c["rms_slow_m"] / c["rms_cruise_m"] if c["rms_cruise_m"] > 0 else float("inf")
        lines.append(
            "- Errors concentrate at the corners and at start/stop (ct_hinf, nominal): "
            f"RMS {c['rms_slow_m'] * 1e3:.4f} mm where the tool is slower than {SLOW_SHARE:.0%} of its "
            f"peak speed, {c['rms_cruise_m'] * 1e3:.4f} mm elsewhere "
            f"(ratio {ratio:.1f}): {'holds' if ratio > 1 else 'does not hold'}."
        )
    soft = metrics.get(("stiffness_minus_30", "ct_hinf"))
    if nominal and soft:
        ratio = soft["cartesian_error_rms_m"] / nominal["cartesian_error_rms_m"]
        lines.append(
            "- Little change under stiffness uncertainty: RMS at -30 % stiffness / nominal = "
            f"{ratio:.2f} for ct_hinf"
            + "".join(
                f"; {law} {rms(('stiffness_minus_30', law)) / rms(('nominal', law)):.2f}"
                for law in LAWS[1:]
                if metrics.get(("stiffness_minus_30", law)) and metrics.get(("nominal", law))
            )
            + "."
        )
    for scenario in available_scenarios():
        ours = metrics.get((scenario, "ct_hinf"))
        if not ours:
            continue
        better = [
            law
            for law in LAWS[1:]
            if metrics.get((scenario, law)) and ours["cartesian_error_rms_m"] < rms((scenario, law))
        ]
        others = [law for law in LAWS[1:] if metrics.get((scenario, law))]
        lines.append(
            f"- {scenario}: ct_hinf has a lower RMS tool error than {len(better)} of {len(others)} "
            f"baselines ({', '.join(better) or 'none'})."
        )
    return "\n".join(lines) + "\n"


def of_condition(values: Mapping[RunKey, object], condition: str) -> dict[tuple[str, str], object]:
    """The entries of one condition, keyed (scenario, law)."""
    return {(s, law): value for (c, s, law), value in values.items() if c == condition}


def claims_section(
    metrics: Mapping[RunKey, dict | None], corner_stats: Mapping[RunKey, dict], conditions: Sequence[str]
) -> str:
    """The claims of each condition: as they are for one condition, under a heading each for several."""
    if len(conditions) == 1:
        (condition,) = conditions
        return claims(of_condition(metrics, condition), of_condition(corner_stats, condition))
    parts = []
    for condition in conditions:
        checked = claims(of_condition(metrics, condition), of_condition(corner_stats, condition))
        checked = checked if checked.strip() else "- No run of this condition checks one.\n"
        parts.append(f"#### Condition {condition}\n\n" + checked)
    return "\n".join(parts)
