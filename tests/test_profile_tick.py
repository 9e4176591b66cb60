"""scripts/profile_tick.py runs, times the parts it names, and compares two recorded runs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "profile_tick.py"


def profile(*args: str) -> str:
    run = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    return run.stdout


@pytest.mark.ros
def test_two_runs_send_the_same_messages_bit_for_bit_and_every_part_is_timed(tmp_path):
    first, second = tmp_path / "first.pickle", tmp_path / "second.pickle"
    out = profile(
        "--mode", "lockstep", "--periods", "60", "--warmup", "10", "--parts", "--record", str(first)
    )
    profile("--mode", "lockstep", "--periods", "60", "--warmup", "10", "--record", str(second))
    for part in (
        "decode a state",
        "supervisor (with the law)",
        "law",
        "publish the command",
        "simulator: step",
    ):
        assert part in out, out
    assert "controller: decode a state" in out and "2.0 calls a period" in out
    compared = profile("--compare", str(first), str(second))
    assert compared.count("the same numbers bit for bit") == 4, compared
