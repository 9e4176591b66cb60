"""The report's figures over several runs of one condition: the paper's figures 3 and 5-8 and the
tool error of each uncertain scenario by law (``fjrc-report``), from the runs' bags."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fjrc_controller.experiment.metrics import plot_run, tracking_errors
from fjrc_controller.experiment.results import LAWS
from fjrc_controller.experiment.scenario import IDEAL
from fjrc_controller.experiment.series import RunSeries

MASS_SCENARIOS = ("nominal", "inertia_plus_30", "inertia_minus_30")
STIFFNESS_SCENARIOS = ("nominal", "stiffness_minus_30", "stiffness_plus_30")


def figure_suffix(condition: str) -> str:
    """What the file names of a condition's figures end in: nothing for the ideal condition."""
    return "" if condition == IDEAL else f"_{condition}"


def plot_overlays(
    runs: dict[tuple[str, str], RunSeries], robot, figures: Path, condition: str = IDEAL
) -> list[Path]:
    """The report's figures of one condition's runs (keyed (scenario, law)) into ``figures``;
    under a condition other than the ideal one, each file name ends in ``_<condition>`` and each
    title names the condition."""
    # matplotlib takes 0.7 s to import: only where a figure is drawn
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    errors = {key: tracking_errors(run, robot) for key, run in runs.items()}
    suffix = figure_suffix(condition)
    under = "" if condition == IDEAL else f", {condition} condition"

    def error_plot(keys, label_of, title, name, log=True):
        keys = [k for k in keys if k in runs]
        if not keys:
            return
        fig, ax = plt.subplots(figsize=(9, 4.5))
        for key in keys:
            run = runs[key]
            norm = np.linalg.norm(errors[key]["tool"], axis=1)
            ax.plot(run.t_s - run.reference_start_s, norm * 1e3, lw=0.8, label=label_of(key))
        if log:
            ax.set_yscale("log")
        ax.set(
            xlabel="time since reference start [s]", ylabel="|tool position error| [mm]", title=title + under
        )
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        fig.tight_layout()
        path = figures / name.replace(".png", f"{suffix}.png")
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)

    def path_plot(keys, title, name):
        keys = [k for k in keys if k in runs]
        if not keys:
            return
        fig = plt.figure(figsize=(8, 7))
        ax = fig.add_subplot(projection="3d")
        desired = errors[keys[0]]["desired_tool"]
        ax.plot(*desired.T, "k--", lw=1.2, label="DT (desired)")
        worst = max(np.abs(errors[k]["tool"]).max() for k in keys)
        # millimetre deviations vanish on a metre-sized plot: magnify them, and say by how much
        gain = 10 ** np.floor(np.log10(0.05 / worst)) if worst > 0 else 1.0
        for key in keys:
            e = errors[key]
            shown = e["desired_tool"] - gain * e["tool"]
            ax.plot(*shown.T, lw=0.9, label=f"{key[0]} (deviation x{gain:g})")
        ax.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title=title + under)
        ax.legend(loc="upper left", fontsize=8)
        fig.tight_layout()
        path = figures / name.replace(".png", f"{suffix}.png")
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)

    error_plot(
        [("nominal", law) for law in LAWS],
        lambda k: k[1],
        "Fig. 3: tool error, nominal plant, by law",
        "fig3_tool_error_by_law.png",
    )
    if ("nominal", "ct_hinf") in runs:
        written += plot_run(runs[("nominal", "ct_hinf")], robot, figures, f"nominal, ct_hinf{under}", suffix)
    mass = [(s, "ct_hinf") for s in MASS_SCENARIOS]
    stiffness = [(s, "ct_hinf") for s in STIFFNESS_SCENARIOS]
    path_plot(mass, "Fig. 5: tool path under mass uncertainty (ct_hinf)", "fig5_path_mass.png")
    path_plot(stiffness, "Fig. 6: tool path under stiffness uncertainty (ct_hinf)", "fig6_path_stiffness.png")
    error_plot(
        mass, lambda k: k[0], "Fig. 7: tool error under mass uncertainty (ct_hinf)", "fig7_error_mass.png"
    )
    error_plot(
        stiffness,
        lambda k: k[0],
        "Fig. 8: tool error under stiffness uncertainty (ct_hinf)",
        "fig8_error_stiffness.png",
    )
    for scenario in MASS_SCENARIOS[1:] + STIFFNESS_SCENARIOS[1:] + ("payload_0kg",):
        error_plot(
            [(scenario, law) for law in LAWS],
            lambda k: k[1],
            f"tool error, {scenario}, by law",
            f"error_{scenario}_by_law.png",
        )
    return written
