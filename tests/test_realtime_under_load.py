"""The realtime loop over processes beside the load that breaks an unprotected loop on this kind of
machine: a numpy process doing multi-threaded matrix products and a CPU-bound process (both started
here and ending by themselves), and a node flooding /joint_states and /motor_states with malformed
messages. Whatever the machine's load does to the loop's latency, the plant never diverges and the
drives never reach the gearbox limit; the loop either tracks the rectangle or reports its
latency-tolerant mode (or hold) with the arm under control."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from support.processes import interrupt_or_kill, start_console_script

pytestmark = pytest.mark.slow

RUN_S = 15.0
FLOOD = Path(__file__).with_name("support") / "flood_node.py"
NUMPY_LOAD = (  # stopped early by SIGINT when the run is over
    "import signal, sys, time, numpy as np\n"
    "signal.signal(signal.SIGINT, lambda *_: sys.exit(0))\n"
    "a = np.random.default_rng(0).random((600, 600))\n"
    "end = time.monotonic() + {seconds}\n"
    "while time.monotonic() < end:\n"
    "    a = a @ a; a /= abs(a).max()\n"
)
CPU_LOAD = (
    "import signal, sys, time\n"
    "signal.signal(signal.SIGINT, lambda *_: sys.exit(0))\n"
    "end = time.monotonic() + {seconds}\n"
    "while time.monotonic() < end:\n"
    "    pass\n"
)


def realtime_scenario(tmp_path: Path) -> Path:
    path = tmp_path / "nominal_realtime.yaml"
    nominal = yaml.safe_load(
        (Path(__file__).parents[1] / "config" / "scenarios" / "nominal.yaml").read_text()
    )
    nominal["fjrc_sim"]["ros__parameters"]["mode"] = "realtime"
    path.write_text(yaml.safe_dump(nominal))
    return path


def run_beside(tmp_path: Path, load: list[list[str]]) -> dict:
    """fjrc-run of the nominal scenario in realtime over processes, ``load`` beside it."""
    seconds = RUN_S + 25.0  # the run's start-up and end included
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "2", "OMP_NUM_THREADS": "2"}
    loads = [
        subprocess.Popen([part.format(seconds=seconds) for part in command], env=env, start_new_session=True)
        for command in load
    ]
    out = tmp_path / "run"
    try:
        run = start_console_script(
            "fjrc-run",
            ["--scenario", str(realtime_scenario(tmp_path)), "--out", str(out), "--duration", str(RUN_S)],
            tmp_path / "fjrc-run.log",
        )
        run.wait(timeout=300)
    finally:
        for process in loads:
            interrupt_or_kill(process, timeout_s=5)
    log = (tmp_path / "fjrc-run.log").read_text()
    print(log[-3000:])
    metrics = json.loads((out / "metrics.json").read_text())
    metrics["exit_code"] = run.returncode
    return metrics


def check_under_control(metrics: dict) -> str:
    sim, controller = metrics["counters"]["fjrc_sim"], metrics["counters"]["fjrc_controller"]
    assert not metrics["diverged"], metrics["exit_codes"]
    assert metrics["exit_code"] == 0, metrics["exit_codes"]
    assert sim.get("gearbox_trips", 0.0) == 0.0, sim
    tolerant = {key: value for key, value in controller.items() if key.startswith("switches_to_")}
    rms_mm = 1e3 * metrics["cartesian_error_rms_m"]
    outcome = (
        f"RMS tool error {rms_mm:.3f} mm, tracking lost: {metrics['tracking_lost']}, "
        f"mode at end {metrics['controller_mode_at_end']}, switches {tolerant}, "
        f"command age p99 {sim.get('command_age_periods_p99')}, "
        f"misses {sim.get('periods_without_fresh_command')}"
    )
    print(outcome)
    tracks = not metrics["tracking_lost"] and rms_mm < 1.0
    reported = any(value > 0 for value in tolerant.values())
    assert tracks or reported, outcome
    return outcome


def test_beside_numpy_and_a_busy_process_the_plant_stays_under_control(tmp_path):
    metrics = run_beside(
        tmp_path,
        [[sys.executable, "-c", NUMPY_LOAD], [sys.executable, "-c", CPU_LOAD]],
    )
    check_under_control(metrics)


def test_beside_a_node_flooding_the_state_topics_the_plant_stays_under_control(tmp_path):
    metrics = run_beside(tmp_path, [[sys.executable, str(FLOOD), "{seconds}"]])
    check_under_control(metrics)
    assert metrics["rejected_messages"] > 0  # the flood reached the controller and was refused
