"""Run metrics (``metrics.json``), the single-run figures and the run's animation, from the bag alone."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from fjrc_controller.control.supervisor import Mode
from fjrc_controller.experiment.animation import ANIMATION_FILE, animate_run
from fjrc_controller.experiment.certificate_checks import certificate_metrics
from fjrc_controller.experiment.series import RunSeries, load_run, tool_positions
from fjrc_controller.experiment.torque_rate import torque_rate_rms_percent
from fjrc_msgs_bridge.parameters import ParameterReader, config_dir, load_parameter_files
from fjrc_sim.robot import FlexibleJointRobot, RobotDescription

CONTROLLER_NODE = "fjrc_controller"  # its /diagnostics status message is the supervisor's mode


def max_tracking_error_rad() -> float:
    """A joint this far from its reference has lost the path, even if the plant stays inside the
    simulator's divergence bounds (a slow run-away); such runs are marked, never passed as results.

    The bound is the supervisor's tracking-error stop as configured (``config/controller.yaml``,
    ``watchdog.max_tracking_error_rad``), so a run is marked exactly when the controller, with its
    default configuration, stops it. A bag does not hold the controller's parameters: a run made
    with another bound is still judged by the configured one."""
    params = load_parameter_files([config_dir() / "controller.yaml"], CONTROLLER_NODE)
    return ParameterReader(params, CONTROLLER_NODE).number("watchdog.max_tracking_error_rad", positive=True)


def nominal_robot() -> FlexibleJointRobot:
    params = load_parameter_files([config_dir() / "robot.yaml"], "fjrc_report")
    return FlexibleJointRobot.build(RobotDescription.from_parameters(params))


def _finite_or_none(values: np.ndarray) -> list[float | None]:
    return [float(v) if np.isfinite(v) else None for v in values]


def tracking_errors(run: RunSeries, robot: FlexibleJointRobot) -> dict[str, np.ndarray]:
    """Joint errors q_d - q (N, 6) and tool errors FK(q_d) - FK(q) (N, 3) at each state."""
    q_desired = run.reference_at(run.t_s)
    desired_tool = tool_positions(robot, q_desired)
    actual_tool = tool_positions(robot, run.q)
    return {
        "joint": q_desired - run.q,
        "tool": desired_tool - actual_tool,
        "desired_tool": desired_tool,
        "actual_tool": actual_tool,
    }


def compute_metrics(
    run: RunSeries, robot: FlexibleJointRobot, *, scenario: str, law: str, condition: str = "unknown"
) -> dict[str, Any]:
    """The run's metrics; every error is of the state ``run.state_source`` holds (the simulator's
    true state when the bag has it). ``condition``: the name recorded with them."""
    errors = tracking_errors(run, robot)
    tool_norm = np.linalg.norm(errors["tool"], axis=1)
    joint = errors["joint"]
    bound = max_tracking_error_rad()
    beyond = np.abs(joint).max(axis=1) > bound
    controller_mode = run.status_messages.get(CONTROLLER_NODE)
    rejected = {
        f"{node}.{key}": int(value)
        for node, values in run.counters.items()
        for key, value in values.items()
        if key.startswith("rejected")
    }
    rate = torque_rate_rms_percent(run.command_nm)
    metrics: dict[str, Any] = {
        "scenario": scenario,
        "law": law,
        "condition": condition,
        # the topic the errors are measured on: the true state, or (a bag without it) what the
        # controller was given
        "state_source": run.state_source,
        "duration_s": float(run.t_s[-1] - run.t_s[0]),
        "cartesian_error_rms_m": float(np.sqrt(np.mean(tool_norm**2))),
        "cartesian_error_max_m": float(tool_norm.max()),
        "joint_error_rms_rad": np.sqrt(np.mean(joint**2, axis=0)).tolist(),
        "joint_error_max_rad": np.abs(joint).max(axis=0).tolist(),
        "torque_max_nm": (np.abs(run.command_nm).max(axis=0).tolist() if run.command_nm.size else [0.0] * 6),
        # per axis, RMS command change per period, % of that axis's peak |tau| (torque_rate_rms_percent)
        "torque_rate_rms_percent": _finite_or_none(rate),
        "torque_rate_rms_percent_max": float(np.max(rate)) if np.isfinite(rate).all() else None,
        "rejected_messages": int(sum(rejected.values())),
        "rejected_by_kind": rejected,
        # recorded state messages left out of the series (another node's malformed ones), per topic
        "rejected_recorded_states": run.rejected_states,
        "counters": run.counters,
        "bag": str(run.bag),
        "bag_damage": run.damage,
        "samples": int(run.t_s.size),
        "max_tracking_error_rad": bound,
        "tracking_lost": bool(beyond.any()),
        # sim time of the first state beyond the bound: where the supervisor stopped tracking
        "tracking_lost_at_s": float(run.t_s[np.argmax(beyond)]) if beyond.any() else None,
        "controller_mode_at_end": controller_mode,
        # the supervisor's tracking-error stop held the arm from then on (errors after it grow as
        # the reference moves on without the arm: they measure the stop, not the law)
        "stopped_tracking_lost": controller_mode == Mode.HOLD_TRACKING_LOST.value,
    }
    if metrics["stopped_tracking_lost"] and beyond.any():
        # what the law did until the stop: the table's figures for such a run
        until = run.t_s <= metrics["tracking_lost_at_s"]
        metrics["cartesian_error_rms_until_stop_m"] = float(np.sqrt(np.mean(tool_norm[until] ** 2)))
        metrics["cartesian_error_max_until_stop_m"] = float(tool_norm[until].max())
    if law == "ct_hinf":
        metrics.update(certificate_metrics(run, robot))
    return metrics


def plot_run(
    run: RunSeries, robot: FlexibleJointRobot, out_dir: Path, title: str, suffix: str = ""
) -> list[Path]:
    """Fig. 3 (tool error) and fig. 4 (joint errors) of one run, ``fig3_tool_error<suffix>.png`` and
    ``fig4_joint_errors<suffix>.png``."""
    # matplotlib takes 0.7 s to import: only where a figure is drawn, not for the metrics alone
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    errors = tracking_errors(run, robot)
    t = run.t_s - run.reference_start_s
    paths = []
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for i, axis in enumerate("xyz"):
        ax.plot(t, errors["tool"][:, i] * 1e3, label=axis, lw=0.8)
    ax.plot(t, np.linalg.norm(errors["tool"], axis=1) * 1e3, "k", label="|e|", lw=1.0)
    ax.set(
        xlabel="time since reference start [s]", ylabel="tool position error [mm]", title=f"Fig. 3: {title}"
    )
    ax.grid(True, alpha=0.3)
    ax.legend()
    paths.append(out_dir / f"fig3_tool_error{suffix}.png")
    fig.tight_layout()
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)

    fig, axes = plt.subplots(3, 2, figsize=(10, 7), sharex=True)
    for j, ax in enumerate(axes.ravel()):
        ax.plot(t, errors["joint"][:, j] * 1e3, lw=0.8)
        ax.set(ylabel=f"joint {j + 1} [mrad]")
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set(xlabel="time since reference start [s]")
    fig.suptitle(f"Fig. 4: joint angle errors, {title}")
    fig.tight_layout()
    paths.append(out_dir / f"fig4_joint_errors{suffix}.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    return paths


def write_run_results(
    bag_dir: Path,
    out_dir: Path,
    *,
    scenario: str,
    law: str,
    condition: str = "unknown",
    status: dict | None = None,
) -> dict:
    robot = nominal_robot()
    run = load_run(bag_dir, robot.description)
    metrics = compute_metrics(run, robot, scenario=scenario, law=law, condition=condition)
    if status is not None:
        metrics["diverged"] = bool(status.get("diverged", False))
        metrics["exit_codes"] = status.get("exit_codes", {})
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
    plot_run(run, robot, out_dir, f"{scenario}, {law}")
    animate_run(run, robot, out_dir / ANIMATION_FILE, f"{scenario}, {law}")
    return metrics


def stop_note(metrics: dict) -> str:
    """What the table says of a run the supervisor's tracking-error stop ended."""
    at_s = metrics.get("tracking_lost_at_s")
    when = f" at t = {at_s:.3f} s" if at_s is not None else ""  # None: the run had another bound
    return f"STOPPED: tracking lost{when} (sim time), then held; errors up to the stop"
