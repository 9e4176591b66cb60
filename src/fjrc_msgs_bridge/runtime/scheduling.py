"""Where and how a node's threads are scheduled: CPU affinity, SCHED_BATCH, SCHED_FIFO."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass

from fjrc_msgs_bridge.parameters import THREAD_PLACEMENT_KEYS, ParameterReader


def for_every_thread(set_one: Callable[[int], None]) -> None:
    """``set_one(thread_id)`` for every thread of this process; a thread that ended since the
    listing is skipped (any other error is the caller's)."""
    for task in os.listdir("/proc/self/task"):
        try:
            set_one(int(task))
        except ProcessLookupError:
            continue


@dataclass(frozen=True)
class ThreadPlacement:
    """Where and how the threads of a node's process are scheduled: every thread there now (the
    executor's and the DDS threads); threads started later inherit it. Neither needs a privilege.

    ``cpu_affinity`` (absent: any CPU), as ros2_control's controller manager parameter of that
    name: the CPUs the threads may run on. ``batch_scheduling``: SCHED_BATCH, under which a thread
    woken by a message does not preempt the one running on its CPU. A lockstep loop is serial:
    with the simulator and the controller on one CPU under it (``fjrc-run --loop-cpu``) each runs
    until it waits for the other, on caches the other just filled, with no wake-up sent between
    CPUs, and the recorder's work stays on the other CPUs. A SCHED_FIFO priority set after it
    (realtime runs) replaces the batch policy.
    """

    cpus: tuple[int, ...] | None
    batch: bool

    @classmethod
    def from_parameters(cls, read: ParameterReader) -> ThreadPlacement:
        affinity, batch = THREAD_PLACEMENT_KEYS
        cpus = None
        if read.has(affinity):
            cpus = tuple(read.integer_list(affinity, choices=os.sched_getaffinity(0)))
        return cls(cpus, read.boolean(batch, default=False))

    def apply(self) -> str | None:
        """Place every thread of the process; what was done, for the node's log (None: nothing)."""
        if self.cpus is None and not self.batch:
            return None

        def place(thread_id: int) -> None:
            if self.cpus is not None:
                os.sched_setaffinity(thread_id, self.cpus)
            if self.batch:
                os.sched_setscheduler(thread_id, os.SCHED_BATCH, os.sched_param(0))

        for_every_thread(place)
        return self.summary()

    def summary(self) -> str:
        where = "any CPU" if self.cpus is None else "CPU " + ", ".join(map(str, self.cpus))
        return f"threads on {where}" + (", SCHED_BATCH" if self.batch else "")


# The simulator says its loop's mode here (std_msgs/String, latched: ``lockstep`` or ``realtime``),
# and a controller's scheduling follows it (fifo_priority_for).
LOOP_MODE_TOPIC = "/fjrc_sim/mode"

# What a user configures so that a node may take SCHED_FIFO (said with every refusal).
FIFO_PERMISSION_HINT = (
    "to allow it, give the user an rtprio limit at least that high (a line '<user> - rtprio 99' in "
    "/etc/security/limits.conf, then log in again; 'ulimit -r' shows the limit) or the process "
    "CAP_SYS_NICE (in a container: --cap-add=SYS_NICE)"
)


def use_fifo_scheduling(priority: int) -> str | None:
    """Put every thread of this process (the executor's and the DDS threads) under SCHED_FIFO at
    ``priority`` (1-99), as ros2_control's controller manager does for its loop (priority 50); threads
    started later inherit it. Returns None, or why it could not (no CAP_SYS_NICE / rtprio limit)
    and what to configure: the node then runs on, at normal priority, and should say so.

    Only for nodes that sleep between periods: a FIFO thread that computes flat out (a lockstep
    loop) would take a CPU from everything else on the machine.
    """
    try:
        fifo = os.sched_param(priority)
        for_every_thread(lambda thread_id: os.sched_setscheduler(thread_id, os.SCHED_FIFO, fifo))
    except (OSError, AttributeError) as error:
        refused = f"SCHED_FIFO priority {priority} refused ({error}); running at normal priority"
        return f"{refused}: {FIFO_PERMISSION_HINT}"
    return None


def use_normal_scheduling(batch: bool) -> str | None:
    """Every thread of this process back to SCHED_OTHER (SCHED_BATCH with ``batch``), which needs
    no privilege. Returns None, or why it could not."""
    policy = os.SCHED_BATCH if batch else os.SCHED_OTHER
    try:
        for_every_thread(lambda thread_id: os.sched_setscheduler(thread_id, policy, os.sched_param(0)))
    except OSError as error:
        return f"normal scheduling refused ({error})"
    return None


def fifo_priority_for(loop_mode: str | None, start_priority: int, realtime_priority: int) -> int:
    """The SCHED_FIFO priority (0: normal scheduling) of a node that runs in a loop announced as
    ``loop_mode`` (``realtime``, ``lockstep``, None while unknown): ``realtime_priority`` in a
    realtime loop, if set, else ``start_priority`` (the one the node takes whatever the loop)."""
    if loop_mode == "realtime" and realtime_priority:
        return realtime_priority
    return start_priority
