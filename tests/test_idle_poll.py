"""The idle pollers of ``fjrc-run --idle-poll``: one per CPU, pinned, SCHED_IDLE, never left behind."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from fjrc_controller.experiment.idle_poll import IdlePollers


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().split(") ")[1][0] != "Z"
    except FileNotFoundError:
        return False


def _wait_gone(pids: list[int], timeout_s: float) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and any(_alive(pid) for pid in pids):
        time.sleep(0.05)
    return [pid for pid in pids if _alive(pid)]


def test_one_idle_priority_poller_pinned_to_each_cpu_and_none_left_after():
    cpus = sorted(os.sched_getaffinity(0))
    with IdlePollers() as pollers:
        pids = [poller.pid for poller in pollers.processes]
        assert len(pids) == len(cpus)
        for pid, cpu in zip(pids, cpus):
            assert os.sched_getscheduler(pid) == os.SCHED_IDLE
            assert os.sched_getaffinity(pid) == {cpu}
            assert _alive(pid)
        assert os.sched_getscheduler(0) != os.SCHED_IDLE  # the caller keeps its own policy
    assert _wait_gone(pids, 1.0) == []


def test_pollers_stop_by_themselves_when_the_process_that_started_them_is_killed():
    parent = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import os, signal\n"
            "from fjrc_controller.experiment.idle_poll import IdlePollers\n"
            "pollers = IdlePollers().__enter__()\n"
            "print(' '.join(str(p.pid) for p in pollers.processes), flush=True)\n"
            "os.kill(os.getpid(), signal.SIGKILL)\n",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    pids = [int(pid) for pid in parent.stdout.readline().split()]
    parent.wait(timeout=30)
    assert parent.returncode == -9
    assert pids
    assert _wait_gone(pids, 10.0) == []


def test_a_poller_that_cannot_start_is_an_error_and_leaves_no_poller():
    good = min(os.sched_getaffinity(0))
    pollers = IdlePollers(cpus=[good, 4095])
    with pytest.raises(RuntimeError, match="CPU 4095"):
        pollers.__enter__()
    assert pollers.processes == []
