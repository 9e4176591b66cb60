"""The realtime loop's latency schedule (fjrc_controller.experiment.closed_loop with
fjrc_controller.experiment.latency_schedule): a fixed delay, delays drawn per command, bursts
that stall the machine, commands arriving out of order.

Each expectation is rebuilt here from the documented rules and draw order, by a straightforward
tick-by-tick account (arrivals per tick, the newest by stamp wins, the simulator's timeout), not
from the schedule module: a loop that applies the last command to arrive rather than the newest,
draws in another order or lets a burst's commands through fails them.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from support.moves import small_move, start_pose

from fjrc_controller.experiment.ablation import planned_run
from fjrc_controller.experiment.closed_loop import MODES, ClosedLoop, LoopOptions, LoopRun
from fjrc_controller.trajectory.reference import SplineReference

PERIOD_S = 1e-3
DURATION_S = 0.5  # of the small move: 0.1 s dwell, then moving
TICKS = round(DURATION_S / PERIOD_S)
# 4.5 periods: a command in force is fresh while at most 4 periods old at its period's end (off the
# grid, so no rounding of the simulator's time decides it)
TIMEOUT_S = 0.0045
TIMEOUT_PERIODS = 4
# a law that stays stable with 1-5 periods of delay on the default plant (pd_gravity's configured
# gains do not, past one period)
LAW = "ct_rigid"


@pytest.fixture(scope="module")
def reference() -> SplineReference:
    return small_move(start_pose())


def loop(timeout_s: float | None = TIMEOUT_S) -> ClosedLoop:
    overrides = {} if timeout_s is None else {"command_timeout_s": timeout_s}
    return ClosedLoop.from_files(law=LAW, sim_overrides=overrides)


def run(reference: SplineReference, timeout_s: float | None = TIMEOUT_S, **latency) -> LoopRun:
    return loop(timeout_s).run(reference, LoopOptions(DURATION_S, internals=None, **latency))


# -- the documented rules, by hand -------------------------------------------------------------------
def documented_draws(
    seed: int, ticks: int, jitter: tuple[int, int] | None
) -> tuple[np.ndarray, np.ndarray | None]:
    """The draws of latency_schedule's docstring: N uniforms (losses), then N delays with jitter."""
    rng = np.random.default_rng(seed)
    uniforms = rng.random(ticks)
    delays = None if jitter is None else rng.integers(jitter[0], jitter[1], size=ticks, endpoint=True)
    return uniforms, delays


@dataclasses.dataclass
class Expected:
    computed: np.ndarray  # (N,) bool
    delay: np.ndarray  # (N,) arrival tick - k, -1 where not computed
    lost: np.ndarray
    in_force: np.ndarray  # (N,) the command in force over period k, -1 where the drives hold
    hold: np.ndarray
    timeouts: int
    superseded: set[int]


def expected(
    delays: np.ndarray, uniforms: np.ndarray, share_lost: float, stalled: set[int], timeout_periods: int
) -> Expected:
    """Tick by tick: command k (if its tick is not stalled) is due at k + d_k, a due tick in a
    stall moves to the first tick after it; it arrives unless lost; at each tick the drives take
    the newest arrival if it is newer than theirs; a command is fresh over period m while
    m + 1 - (its arrival tick) <= timeout_periods, else the drives hold."""
    ticks = len(delays)
    computed = np.array([k not in stalled for k in range(ticks)])
    arrivals: dict[int, list[int]] = {}
    delay = np.full(ticks, -1)
    lost = np.zeros(ticks, dtype=bool)
    for k in range(ticks):
        if not computed[k]:
            continue
        due = k + int(delays[k])
        while due in stalled:
            due += 1
        delay[k] = due - k
        if due < ticks:
            if uniforms[k] < share_lost:
                lost[k] = True
            else:
                arrivals.setdefault(due, []).append(k)
    received, received_at, timeouts = -1, -1, 0
    in_force, hold = np.full(ticks, -1), np.zeros(ticks, dtype=bool)
    taken: set[int] = set()
    for m in range(ticks):
        for j in arrivals.get(m, []):
            if j > received:
                received, received_at = j, m
        if received >= 0 and received_at == m:
            taken.add(received)
        if received >= 0 and m + 1 - received_at <= timeout_periods:
            in_force[m] = received
            continue
        hold[m] = True
        if received >= 0 and (m == 0 or not hold[m - 1]):
            timeouts += 1
    superseded = {j for js in arrivals.values() for j in js} - taken
    return Expected(computed, delay, lost, in_force, hold, timeouts, superseded)


def assert_drives_follow(run_: LoopRun, want: Expected, torque_limit: np.ndarray) -> None:
    np.testing.assert_array_equal(run_.computed, want.computed)
    np.testing.assert_array_equal(run_.arrival_delay_periods, want.delay)
    np.testing.assert_array_equal(run_.lost, want.lost)
    np.testing.assert_array_equal(run_.drive_hold, want.hold)
    ages = np.where(want.in_force >= 0, np.arange(len(want.in_force)) - want.in_force, -1)
    np.testing.assert_array_equal(run_.command_age_periods, ages)
    np.testing.assert_array_equal(np.flatnonzero(run_.superseded), sorted(want.superseded))
    assert run_.summary.command_timeouts == want.timeouts
    assert run_.summary.hold_periods == want.hold.sum()
    assert run_.summary.hold_share == want.hold.mean()
    assert run_.summary.commands_superseded == len(want.superseded)
    assert run_.summary.max_command_age_periods == ages.max()
    for k in np.flatnonzero(want.in_force >= 0):  # the drives apply the command in force, saturated
        command = run_.tau_commanded[want.in_force[k]]
        np.testing.assert_array_equal(run_.tau_applied[k], np.clip(command, -torque_limit, torque_limit))


# -- fixed delay -----------------------------------------------------------------------------------
def by_hand_fixed(
    reference: SplineReference, delay: int, share_lost: float, seed: int
) -> dict[str, np.ndarray]:
    """The simulator and supervisor driven by hand: command k submitted at tick k + d unless the
    seed's k-th draw loses it, then one realtime period."""
    hand = loop()
    sim, supervisor = hand.simulator, hand.supervisor
    lost = np.zeros(TICKS, dtype=bool)
    lost[: TICKS - delay] = np.random.default_rng(seed).random(TICKS - delay) < share_lost
    supervisor.set_reference(0.0, reference)
    tau, applied, q, hold = [], [], [sim.plant.state_vector[:6].copy()], []
    for k in range(TICKS):
        t, x = sim.time_s, sim.measured_vector.copy()
        result = supervisor.update(t, x[:6], x[6:12], x[12:18], x[18:], t)
        assert np.isfinite(result.tau).all()
        tau.append(result.tau)
        if k >= delay and not lost[k - delay]:
            sim.submit(tau[k - delay], t)
        holds = sim.hold_periods
        sim.advance_realtime(t + PERIOD_S)
        supervisor.work_ahead()
        applied.append(sim.applied_torque.copy())
        hold.append(sim.hold_periods != holds)
        q.append(sim.plant.state_vector[:6].copy())
    return {"tau": np.array(tau), "applied": np.array(applied), "q": np.array(q), "hold": np.array(hold)}


@pytest.mark.parametrize("delay, share_lost", [(1, 0.0), (3, 0.2)])
def test_a_fixed_delay_is_the_hand_driven_realtime_loop_to_the_bit(reference, delay, share_lost):
    hand = by_hand_fixed(reference, delay, share_lost, seed=5)
    got = run(reference, delay_periods=delay, share_lost=share_lost, seed=5)
    assert got.summary.periods == TICKS and not got.summary.diverged
    np.testing.assert_array_equal(got.tau_commanded, hand["tau"])
    np.testing.assert_array_equal(got.tau_applied, hand["applied"])
    np.testing.assert_array_equal(got.q, hand["q"])
    np.testing.assert_array_equal(got.drive_hold, hand["hold"])
    # the first d periods hold (nothing has arrived); every command that drives is d periods old or older
    assert (got.command_age_periods[:delay] == -1).all()
    in_force = got.command_age_periods[~got.drive_hold]
    assert in_force.min() == delay and (share_lost or in_force.max() == delay)
    assert (got.arrival_delay_periods == delay).all() and got.computed.all()


def test_drawn_delays_between_equal_bounds_are_the_fixed_delay_to_the_bit(reference):
    """The same losses (drawn first), the same delay: the same run."""
    fixed = run(reference, delay_periods=2, share_lost=0.2, seed=9)
    drawn = run(reference, delay_jitter_periods=(2, 2), share_lost=0.2, seed=9)
    for name in ("q", "tau_commanded", "tau_applied", "drive_hold", "lost", "command_age_periods"):
        np.testing.assert_array_equal(getattr(drawn, name), getattr(fixed, name), err_msg=name)


def test_the_lockstep_loop_records_fresh_commands(reference):
    got = loop().run(reference, LoopOptions(0.1))
    assert (got.command_age_periods == 0).all() and (got.arrival_delay_periods == 0).all()
    assert got.computed.all() and not got.superseded.any() and got.summary.hold_share == 0.0


# -- drawn delays ------------------------------------------------------------------------------------
def test_drawn_delays_are_the_seeds_within_their_bounds(reference):
    first = run(reference, delay_jitter_periods=(1, 5), seed=3)
    again = run(reference, delay_jitter_periods=(1, 5), seed=3)
    other = run(reference, delay_jitter_periods=(1, 5), seed=4)
    _, delays = documented_draws(3, TICKS, (1, 5))
    np.testing.assert_array_equal(first.arrival_delay_periods, delays)
    # 500 draws of 5 values: every one is drawn (a value is missed with probability < 1e-47)
    assert set(first.arrival_delay_periods.tolist()) == {1, 2, 3, 4, 5}
    for name in ("q", "tau_commanded", "tau_applied", "drive_hold", "command_age_periods", "superseded"):
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name), err_msg=name)
    assert not np.array_equal(first.arrival_delay_periods, other.arrival_delay_periods)
    assert not np.array_equal(first.tau_commanded, other.tau_commanded)


@pytest.mark.parametrize("seed", [3, 11])
def test_a_command_arriving_after_a_newer_one_is_never_applied(reference, robot_description, seed):
    got = run(reference, delay_jitter_periods=(1, 5), share_lost=0.1, seed=seed)
    uniforms, delays = documented_draws(seed, TICKS, (1, 5))
    want = expected(delays, uniforms, 0.1, set(), TIMEOUT_PERIODS)
    assert len(want.superseded) > 20  # delays of 1-5 periods overtake one another often
    assert_drives_follow(got, want, robot_description.drives.torque_limit_nm)
    in_force = want.in_force[want.in_force >= 0]
    assert (np.diff(in_force) >= 0).all()  # never back to an older command
    assert not set(in_force.tolist()) & want.superseded


# -- bursts ----------------------------------------------------------------------------------------
def test_a_burst_stalls_the_controller_and_the_drives_hold_after_their_timeout(reference, robot_description):
    """20 ms from 0.2 s (ticks 200..219), one period of delay, a 4.5-period timeout: command 198,
    the last to arrive before the stall, stays in force over periods 199..202, the drives hold from
    203 to the burst's end (one timeout), command 199 (due in the burst) arrives at its end, 21
    periods old, then each state's answer one period later again."""
    start, end = 200, 220
    got = run(reference, delay_periods=1, bursts=((0.2, 0.02),))
    stalled = set(range(start, end))
    want = expected(np.ones(TICKS, dtype=int), np.ones(TICKS), 0.0, stalled, TIMEOUT_PERIODS)
    assert_drives_follow(got, want, robot_description.drives.torque_limit_nm)
    assert not got.computed[start:end].any() and got.computed[:start].all() and got.computed[end:].all()
    assert got.summary.periods_not_computed == end - start
    assert np.isnan(got.tau_commanded[start:end]).all() and np.isfinite(got.tau_commanded[end:]).all()
    assert np.isnan(got.internals["e"][start:end]).all()
    # the supervisor computed nothing: its mode stays what it was, tracking
    assert {MODES[m].value for m in got.mode[start - 5 :]} == {"tracking"}
    ages = got.command_age_periods
    np.testing.assert_array_equal(ages[start - 1 : start + 3], [1, 2, 3, 4])
    assert (ages[start + 3 : end] == -1).all() and got.drive_hold[start + 3 : end].all()
    assert got.summary.command_timeouts == 1
    assert got.arrival_delay_periods[start - 1] == end - start + 1 and ages[end] == end - (start - 1)
    assert (ages[end + 1 :] == 1).all()


def test_without_a_short_timeout_the_drives_keep_the_last_command_through_a_burst(reference):
    """The configured timeout (50 ms) outlasts a 20 ms burst: no hold after the first period."""
    got = run(reference, timeout_s=None, delay_periods=1, bursts=((0.2, 0.02),))
    assert got.summary.command_timeouts == 0 and got.summary.hold_periods == 1
    assert got.summary.max_command_age_periods == 21


def test_the_recorded_age_is_the_schedule_of_drawn_delays_losses_and_bursts(reference, robot_description):
    bursts = ((0.15, 0.02), (0.3, 0.0105))  # the second: ticks 300..310 (310.5 ms ends it)
    got = run(reference, delay_jitter_periods=(1, 5), share_lost=0.1, bursts=bursts, seed=21)
    uniforms, delays = documented_draws(21, TICKS, (1, 5))
    stalled = set(range(150, 170)) | set(range(300, 311))
    want = expected(delays, uniforms, 0.1, stalled, TIMEOUT_PERIODS)
    assert want.timeouts >= 2 and want.lost.sum() > 20
    assert_drives_follow(got, want, robot_description.drives.torque_limit_nm)
    assert not got.summary.diverged


# -- validation ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "fields, name",
    [
        ({"delay_jitter_periods": (0, 3)}, "delay_jitter_periods"),
        ({"delay_jitter_periods": (3, 2)}, "delay_jitter_periods"),
        ({"delay_jitter_periods": (1.0, 2)}, "delay_jitter_periods"),
        ({"delay_jitter_periods": (True, 2)}, "delay_jitter_periods"),
        ({"delay_jitter_periods": 3}, "delay_jitter_periods"),
        ({"delay_jitter_periods": (1, 2, 3)}, "delay_jitter_periods"),
        ({"delay_jitter_periods": (1, 3), "delay_periods": 1}, "delay_periods must be 0"),
        ({"delay_periods": 1, "bursts": ((-0.1, 0.02),)}, "bursts"),
        ({"delay_periods": 1, "bursts": ((0.1, 0.0),)}, "bursts"),
        ({"delay_periods": 1, "bursts": ((0.1, float("nan")),)}, "bursts"),
        ({"delay_periods": 1, "bursts": ((0.1,),)}, "bursts"),
        ({"delay_periods": 1, "bursts": (0.1, 0.02)}, "bursts"),
        ({"delay_periods": 1, "bursts": ((0.1, 0.02), (0.11, 0.02))}, "bursts"),
        ({"delay_periods": 1, "bursts": ((0.2, 0.02), (0.1, 0.02))}, "bursts"),
        ({"bursts": ((0.1, 0.02),)}, "bursts need"),
        ({"share_lost": 0.1}, "share_lost needs"),
        ({"delay_periods": 1, "seed": -1}, "seed"),
        ({"delay_periods": 1, "seed": 1.5}, "seed"),
    ],
)
def test_bad_latency_options_are_refused_naming_the_field(fields, name):
    with pytest.raises(ValueError, match=name):
        LoopOptions(1.0, **fields)


def test_latency_options_take_lists_and_keep_tuples():
    options = LoopOptions(1.0, delay_jitter_periods=[1, 5], bursts=[[0.1, 0.02]], seed=np.int64(2))
    assert options.delay_jitter_periods == (1, 5) and options.bursts == ((0.1, 0.02),)
    assert options.seed == 2 and options.realtime and hash(options)


# -- report: the laws' ideal gains under a loaded machine ----------------------------------------------
REPORT_S = 2.0
REPORT_CASES = {
    "lockstep": {},
    "delay 1": {"delay_periods": 1},
    "jitter 1-2": {"delay_jitter_periods": (1, 2)},
    "jitter 1-3": {"delay_jitter_periods": (1, 3)},
    "jitter 1-5": {"delay_jitter_periods": (1, 5)},
    "burst 20 ms": {"delay_periods": 1, "bursts": ((1.5, 0.02),)},  # moving (it starts at 1.01 s)
}


@pytest.mark.parametrize("law", ["ct_hinf", "ct_rigid", "singular_perturbation", "pd_gravity"])
def test_report_the_ideal_gains_under_latency(law):
    """Printed for the notes, not asserted: the true tool error of each law on the nominal plant over
    the first 2 s of the planned run (0.5 s start delay, 0.5 s dwell, then moving; errors over the
    states reached), each latency case (seed 1), and how it ended. Asserted: each run's commands are
    as old as its schedule says."""
    planned, options = planned_run("nominal")
    lines = []
    for case, latency in REPORT_CASES.items():
        loop_ = ClosedLoop.from_files("nominal", law=law, initial_q_rad=planned.start_position_rad)
        case_options = dataclasses.replace(options, duration_s=REPORT_S, seed=1, **latency)
        got = loop_.run(planned.reference, case_options)
        s = got.summary
        ended = (
            f"diverged after {s.periods * 1e-3:.3f} s"
            if s.diverged
            else f"stopped at {s.tracking_lost_at_s:.3f} s"
            if s.tracking_lost_at_s is not None
            else "stable"
        )
        lines.append(
            f"{law:22s} {case:12s} tool RMS {s.tool_rms_m * 1e6:9.2f} um, max {s.tool_max_m * 1e6:9.2f} um; "
            f"{ended}; holds {s.hold_periods}, timeouts {s.command_timeouts}, "
            f"superseded {s.commands_superseded}, oldest {s.max_command_age_periods} periods"
        )
        lo, hi = latency.get("delay_jitter_periods", (latency.get("delay_periods", 0),) * 2)
        reached = got.command_age_periods[~got.drive_hold]
        if "bursts" not in latency:
            assert reached.size and reached.min() >= lo and reached.max() <= hi
            assert ((got.arrival_delay_periods >= lo) & (got.arrival_delay_periods <= hi)).all()
        elif s.periods >= 1520:  # past the burst
            assert s.periods_not_computed == 20 and s.max_command_age_periods == 21
    print("\n" + "\n".join(lines))
