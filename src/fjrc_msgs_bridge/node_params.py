"""How every fjrc node starts: default parameter files, parameters read and validated, spin.

A node given no ``--params-file`` behaves like ``ros2 run`` with the package's own
configuration: ``config/robot.yaml`` plus the node's file. ``-p name:=value`` overrides
still apply on top. Parameters are declared from the files
(``automatically_declare_parameters_from_overrides``) and handed as a flat mapping to the
same validating constructors the cores use offline; a bad or unknown key stops the node
before it creates any publisher, with the key named.

Also here: the DDS domain a test session or a tool (``fjrc-run``, ``fjrc-bench``) runs on when
the user set none (:func:`use_isolated_domain`), the Fast DDS profile every fjrc process uses
(:func:`use_dds_profile`), how a node stops without losing what it sent (:func:`deliver_pending`),
and where a node's threads run (:class:`ThreadPlacement`, :func:`use_fifo_scheduling`).
"""

from __future__ import annotations

import fcntl
import math
import os
import signal
import sys
import tempfile
import time
import weakref
from collections.abc import Callable, MutableMapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import rclpy
import yaml
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.exceptions import InvalidHandle
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rclpy.task import Future

from fjrc_sim.config import THREAD_PLACEMENT_KEYS, ParameterError, ParameterReader, config_dir


class NodeStop(Exception):
    """Raised from a callback to end the node: ``exit_code`` 0 for a normal end."""

    def __init__(self, exit_code: int, reason: str) -> None:
        super().__init__(reason)
        self.exit_code = exit_code


class _EventsLoop:
    """rclpy's EventsExecutor, spun in slices so that it idles, fires its timers and stops.

    In rclpy 7.1.6 its own ``spin()`` (and ``spin_until_future_complete`` without a timeout)
    busy-loops at 100 % of a core, never fires a timer and ignores SIGINT and SIGTERM (measured);
    ``spin_until_future_complete`` with a timeout does neither. :meth:`spin` repeats that on a
    future that never completes until the context shuts down; a signal raises at once (Python's
    handler runs in the first callback or when the slice returns), an exception raised in a
    callback (``NodeStop``) ends :meth:`spin` and reaches the caller after the executor has
    logged it. An event still queued for an entity destroyed before the executor saw it go
    raises ``InvalidHandle``; it is dropped, as rclpy's own executors do. Subscription
    callbacks that take message info are adapted (:meth:`_adapt_callbacks`).
    """

    SLICE_S = 0.1  # longest wait for a shutdown that comes without a callback

    def __init__(self, context: Context | None) -> None:
        self.context = context if context is not None else rclpy.get_default_context()
        self._executor = EventsExecutor(context=self.context)
        self._never = Future()

    def add_node(self, node: Node) -> bool:
        added = self._executor.add_node(node)
        # the node wakes this wrapper, not the C++ executor, when it gains an entity, so that
        # a new subscription is adapted (_adapt_callbacks) before its first message
        node._Node__executor_weakref = weakref.ref(self)
        self._adapt_callbacks(node)
        return added

    def wake(self) -> None:
        for node in self._executor.get_nodes():
            self._adapt_callbacks(node)
        self._executor.wake()

    @staticmethod
    def _adapt_callbacks(node: Node) -> None:
        """rclpy 7.1.6's EventsExecutor calls every subscription callback with the message alone
        (a ``(msg, info)`` one then fails with a SystemError): such a callback gets a shim that
        passes an empty info dict, as no message info is to be had from this executor."""
        for subscription in node.subscriptions:
            callback = subscription.callback
            if subscription._callback_type is not Subscription.CallbackType.WithMessageInfo or hasattr(
                callback, "unpacks_message_info"
            ):
                continue

            def with_info(msg: Any, callback: Callable = callback) -> None:
                callback(msg, {})

            with_info.unpacks_message_info = True
            subscription.callback = with_info

    def remove_node(self, node: Node) -> None:
        self._executor.remove_node(node)

    def get_nodes(self) -> list[Node]:
        return self._executor.get_nodes()

    def spin(self) -> None:
        while self.context.ok():
            self._spin_slice(self._never, self.SLICE_S)

    def spin_once(self, timeout_sec: float | None = None) -> None:
        try:
            self._executor.spin_once(timeout_sec=timeout_sec)
        except InvalidHandle:
            pass

    def spin_until_future_complete(self, future: Future, timeout_sec: float | None = None) -> None:
        """Returns when ``future`` is done, or after ``timeout_sec`` (default: a slice at a time, forever)."""
        if timeout_sec is not None:
            self._spin_slice(future, timeout_sec)
            return
        while self.context.ok() and not future.done():
            self._spin_slice(future, self.SLICE_S)

    def _spin_slice(self, future: Future, timeout_sec: float) -> None:
        deadline = time.monotonic() + timeout_sec
        while True:
            try:
                remaining_s = max(0.0, deadline - time.monotonic())
                self._executor.spin_until_future_complete(future, timeout_sec=remaining_s)
                return
            except InvalidHandle:
                if future.done() or time.monotonic() >= deadline:
                    return

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        return self._executor.shutdown(timeout_sec=timeout_sec)


def make_executor(context: Context | None = None) -> Executor:
    """The executor every fjrc process spins its nodes with: rclpy's EventsExecutor (see
    :class:`_EventsLoop`), which dispatches each event from C++ instead of rebuilding a wait
    set in Python on every spin. The in-process lockstep loop ran about 7x faster with it than
    with SingleThreadedExecutor (0.15x -> 1.0x real time before any other change: the wait-set
    bookkeeping was 60 % of the loop). Never MultiThreadedExecutor: it collapses to a few Hz
    here (stack facts). Rules for nodes spun by it: publish only from its callbacks, create
    timers before spinning or from its callbacks, no guard conditions.

    ``FJRC_EXECUTOR=single`` in the environment selects SingleThreadedExecutor instead, for
    comparisons and as a fallback.
    """
    choice = os.environ.get("FJRC_EXECUTOR", "events")
    if choice == "single":
        return SingleThreadedExecutor(context=context)
    if choice != "events":
        raise ValueError(f"FJRC_EXECUTOR must be 'events' or 'single', got {choice!r}")
    return cast(Executor, _EventsLoop(context))


class LogThrottle:
    """Whether a throttled log line is due: ``due(key, period_s)`` is true at most once per
    ``period_s`` (wall) for each key. rclpy's ``throttle_duration_sec`` looks up the caller's frame
    and source file on every call, throttled or not: about 0.8 ms here, more than a whole control
    tick, paid on every tick of a hold or every rejected message of a burst."""

    def __init__(self) -> None:
        self._next_s: dict[str, float] = {}

    def due(self, key: str, period_s: float) -> bool:
        now_s = time.monotonic()
        if now_s < self._next_s.get(key, -math.inf):
            return False
        self._next_s[key] = now_s + period_s
        return True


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


def use_fifo_scheduling(priority: int) -> str | None:
    """Put every thread of this process (the executor's and the DDS threads) under SCHED_FIFO at
    ``priority`` (1-99), as ros2_control's controller manager does for its loop (priority 50); threads
    started later inherit it. Returns None, or why it could not (no CAP_SYS_NICE / rtprio limit):
    the node then runs on, at normal priority, and should say so.

    Only for nodes that sleep between periods: a FIFO thread that computes flat out (a lockstep
    loop) would take a CPU from everything else on the machine.
    """
    try:
        fifo = os.sched_param(priority)
        for_every_thread(lambda thread_id: os.sched_setscheduler(thread_id, os.SCHED_FIFO, fifo))
    except (OSError, AttributeError) as error:
        return f"SCHED_FIFO priority {priority} refused ({error}); running at normal priority"
    return None


def default_parameter_files(node_files: Sequence[str]) -> list[Path]:
    """``config/robot.yaml`` followed by the node's own files, in that order."""
    return [config_dir() / "robot.yaml"] + [config_dir() / name for name in node_files]


def node_name_of(node_files: Sequence[str]) -> str:
    """The node block named in the node's own parameter files (the one that is not ``/**``)."""
    for path in default_parameter_files(node_files)[1:]:
        if not path.is_file():
            continue
        document = yaml.safe_load(path.read_text()) or {}
        names = [str(key).lstrip("/") for key in document if str(key) != "/**"]
        if names:
            return names[0]
    raise ParameterError(f"none of {list(node_files)} has a block for a named node")


def node_specific_overrides(args: Sequence[str], node_name: str) -> list[str]:
    """Rewrite ``-p name:=value`` as ``-p node_name:name:=value``.

    rcl files a bare ``-p`` under ``/**``, and a node's own block in a parameter file
    wins over ``/**`` whatever the order, so without this a user's ``-p`` override of a
    key from the node's YAML would be silently ignored.
    """
    out = list(args)
    for i in range(len(out) - 1):
        if out[i] in ("-p", "--param") and ":=" in out[i + 1]:
            name = out[i + 1].split(":=", 1)[0]
            if ":" not in name:
                out[i + 1] = f"{node_name}:{out[i + 1]}"
    return out


def with_default_parameter_files(args: Sequence[str], node_files: Sequence[str]) -> list[str]:
    """Append ``--ros-args --params-file`` for our config unless the user gave any."""
    args = node_specific_overrides(args, node_name_of(node_files))
    if "--params-file" in args:
        return args
    extra = []
    for path in default_parameter_files(node_files):
        extra += ["--params-file", str(path)]
    if "--ros-args" in args:
        i = args.index("--ros-args") + 1
        return args[:i] + extra + args[i:]
    return args + ["--ros-args"] + extra


def node_parameters(node: Node) -> dict[str, Any]:
    """All parameters of ``node`` as a flat ``{dotted.name: value}`` mapping."""
    return {name: parameter.value for name, parameter in node._parameters.items()}


# Longest a stopping node waits for its subscribers to take what it published (deliver_pending).
DELIVERY_WAIT_S = 5.0


def matched_every_known_subscriber(node: Node, publisher: Publisher) -> bool:
    """Whether ``publisher`` has matched every subscription of its topic that discovery lists
    (a subscriber is listed before the writer has matched it, and is skipped until then)."""
    known = node.get_subscriptions_info_by_topic(publisher.topic_name)
    return publisher.get_subscription_count() >= len(known)


def deliver_pending(node: Node, timeout_s: float = DELIVERY_WAIT_S) -> list[str]:
    """Wait until every subscriber that discovery knows of has matched each of ``node``'s
    publishers and acknowledged all it was sent, for at most ``timeout_s`` (wall) in all; returns
    the topics still owed something then.

    A reliable writer's unacknowledged samples die with its process: a simulator that ended its
    run at once, or a controller stopped right after, lost the last states and commands a busy
    recorder had not yet taken, or all of them when the recorder had found the topic just before
    (0.2 s runs over processes with ``fjrc-run --loop-cpu``: 2 of 6 bags lacked every command or
    the reference). A subscriber that discovery lists but that has not matched the writer yet
    would be skipped by ``wait_for_all_acked``: the match is waited for first. What was published
    last (the final counters) is acknowledged at the writer's next heartbeat: with Fast DDS's
    default period a stop took up to 3 s longer (3.0 s for a node's last /diagnostics), with
    ``config/fastdds.xml``'s 0.1 s (:func:`use_dds_profile`) 0.02-0.1 s.
    """
    deadline = time.monotonic() + timeout_s
    owed = []
    for publisher in list(node.publishers):
        while not matched_every_known_subscriber(node, publisher) and time.monotonic() < deadline:
            time.sleep(0.01)
        remaining_s = max(0.0, deadline - time.monotonic())
        if not publisher.wait_for_all_acked(Duration(nanoseconds=int(remaining_s * 1e9))):
            owed.append(publisher.topic_name)
    return owed


def run_node(make_node: Callable[[], Node], node_files: Sequence[str], argv: Sequence[str] | None = None) -> int:
    """init, build the node, spin until SIGINT, SIGTERM or :class:`NodeStop`, stop.

    Stopping: the node's ``on_stop()``, if it has one (its last counters), then
    :func:`deliver_pending`, then destroy. rclpy's own signal handlers are not installed: they
    shut the context down on the signal, after which a node can neither publish nor wait for its
    subscribers. Returns the process exit code: 2 on bad parameters, the NodeStop's code otherwise.
    """
    args = with_default_parameter_files(sys.argv if argv is None else argv, node_files)
    use_dds_profile()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop: list[int] = []
    previous = {
        sig: signal.signal(sig, lambda signum, _frame: stop.append(signum))
        for sig in (signal.SIGINT, signal.SIGTERM)
    }
    node = executor = None
    exit_code = 0
    try:
        node = make_node()
        executor = make_executor()
        executor.add_node(node)
        never = Future()
        while not stop and rclpy.ok():
            executor.spin_until_future_complete(never, timeout_sec=_EventsLoop.SLICE_S)
    except ParameterError as error:
        print(f"[fatal] invalid configuration: {error}", file=sys.stderr)
        exit_code = 2
    except NodeStop as stop_reason:
        level = "info" if stop_reason.exit_code == 0 else "fatal"
        print(f"[{level}] {stop_reason}", file=sys.stderr)
        exit_code = stop_reason.exit_code
    except ExternalShutdownException:
        pass
    finally:
        if node is not None:
            if rclpy.ok():
                on_stop = getattr(node, "on_stop", None)
                if on_stop is not None:
                    on_stop()
                owed = deliver_pending(node)
                if owed:
                    print(
                        f"[warn] not taken by every subscriber within {DELIVERY_WAIT_S:g} s: {owed}",
                        file=sys.stderr,
                    )
            node.destroy_node()
        if executor is not None:
            executor.shutdown()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return exit_code


# -- DDS domains ---------------------------------------------------------------------------------
# The one place that says which ROS_DOMAIN_ID each kind of fjrc process takes when none is set:
# test sessions (tests/conftest.py, hence scripts/test.sh) and tools that start a whole graph
# (fjrc-run, fjrc-report's runs, fjrc-bench, scripts/demo.sh) draw from disjoint ranges, so a
# test session never hears a user's run. Within a range an id is reserved on this machine (an
# flock on a file in the temp directory, held until the process exits), so two concurrent
# sessions of one kind do not share an id either. 0, ROS's default and so the user's own graph,
# is never taken. Every id is at most 101: Fast DDS puts domain d's ports at 7400 + 250 d + ...,
# and above 101 they fall in Linux's ephemeral port range (32768-60999), where any program's
# outgoing socket can hold them.
DOMAIN_IDS = {"run": range(1, 51), "test": range(51, 102)}
_reservations: list[int] = []  # open file descriptors holding the flocks (released at exit)


def isolated_domain_id(kind: str, lock_dir: Path | None = None) -> int:
    """A domain id of ``kind`` ("run" or "test") that no other process has reserved, reserved for
    this process's lifetime (child processes inherit the id through the environment, not the
    reservation). The search starts at an offset from the pid; with every id of the range taken,
    the id at that offset is shared. ``lock_dir`` defaults to ``<tmp>/fjrc-ros-domains``."""
    ids = DOMAIN_IDS[kind]
    start = os.getpid() % len(ids)
    directory = lock_dir or Path(tempfile.gettempdir()) / "fjrc-ros-domains"
    try:
        directory.mkdir()
        directory.chmod(0o1777)  # shared and sticky like /tmp (mkdir's mode is cut by the umask)
    except FileExistsError:
        pass
    except OSError:
        return ids[start]
    for offset in range(len(ids)):
        domain = ids[(start + offset) % len(ids)]
        try:
            # read-only is enough for flock, and opens another user's lock file too
            descriptor = os.open(directory / f"{domain}.lock", os.O_RDONLY | os.O_CREAT, 0o644)
        except OSError:
            continue
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(descriptor)
            continue
        _reservations.append(descriptor)
        return domain
    return ids[start]


# -- Fast DDS profile -----------------------------------------------------------------------------
# Fast DDS 2.14 (Jazzy's) reads its XML profiles from this variable; FASTDDS_DEFAULT_PROFILES_FILE
# is Fast DDS 3's name and is ignored here (checked: a profile given there changed nothing).
DDS_PROFILES_VARIABLE = "FASTRTPS_DEFAULT_PROFILES_FILE"


def use_dds_profile(env: MutableMapping[str, str] | None = None) -> str | None:
    """Point ``env`` (default ``os.environ``) at ``config/fastdds.xml`` unless the user named a
    profile file; returns the file in use (None: none). Call before the process's first
    ``rclpy.init``: Fast DDS reads the profiles once. Child processes inherit it.

    The profile shortens every writer's heartbeat period from Fast DDS's 3 s to 0.1 s. A reader
    acknowledges, and asks again for what it missed, when a heartbeat comes. With 3 s a stopping
    node waited up to 3 s for its last messages to be acknowledged (``deliver_pending``); a
    lockstep loop waited 24-67 s for a controller restarted after a SIGKILL, 2-4 s with 0.1 s (3
    runs each); and a sample a reader lost (a full shared-memory queue) holds back the later ones
    of its topic until the next heartbeat."""
    env = os.environ if env is None else env
    if DDS_PROFILES_VARIABLE not in env:
        profile = config_dir() / "fastdds.xml"
        if not profile.is_file():
            return None
        env[DDS_PROFILES_VARIABLE] = str(profile)
    return env[DDS_PROFILES_VARIABLE]


def use_isolated_domain(kind: str, env: MutableMapping[str, str] | None = None) -> str:
    """``ROS_DOMAIN_ID`` of ``env`` (default ``os.environ``): the user's if set, else a fresh
    :func:`isolated_domain_id` of ``kind``, written into ``env``."""
    env = os.environ if env is None else env
    if "ROS_DOMAIN_ID" not in env:
        env["ROS_DOMAIN_ID"] = str(isolated_domain_id(kind))
    return env["ROS_DOMAIN_ID"]
