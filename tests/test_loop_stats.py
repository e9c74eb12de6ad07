"""Unit and property tests of the driver loop's parts: timing statistics, the command slot and
its selection rule, the watchdog, and the periodic loop itself (evrr_drivers.loop_stats,
command_slot, watchdog, rt_loop). No ROS."""

from __future__ import annotations

import gc
import itertools
import math
import os
import sys
import threading
import time

import numpy as np
import pytest
from evrr_drivers.command_slot import (
    MAX_AGE_LIMIT,
    CommandSelector,
    CommandSlot,
    Outcome,
)
from evrr_drivers.loop_stats import CommandStats, LoopStats
from evrr_drivers.rt_loop import (
    AbsoluteSleeper,
    PeriodicLoop,
    RtSettings,
    RtSetupError,
    parse_affinity,
)
from evrr_drivers.watchdog import Watchdog, WatchdogState
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.support.ros_processes import thread_policy

PERIOD = 1_000_000  # ns


# ----------------------------------------------------------------------------- LoopStats
def _feed(stats: LoopStats, lateness: list[int], work: list[int], t0: int = 10**12) -> list[int]:
    """Record cycles with the given lateness/work (ns) on a 1 ms grid; return wake times."""
    wakes = []
    for i, (late, w) in enumerate(zip(lateness, work, strict=True)):
        deadline = t0 + i * PERIOD
        wake = deadline + late
        stats.record(deadline, wake, wake + w)
        wakes.append(wake)
    return wakes


@given(
    st.lists(st.integers(0, 3 * PERIOD), min_size=2, max_size=300),
    st.integers(2, 64),
    st.data(),
)
@settings(max_examples=60, deadline=None)
def test_stats_window_percentiles_and_counts(lateness, capacity, data):
    work = data.draw(st.lists(st.integers(0, 2 * PERIOD), min_size=len(lateness),
                              max_size=len(lateness)))
    stats = LoopStats(PERIOD, capacity)
    wakes = _feed(stats, lateness, work)
    held = lateness[-capacity:]
    s = stats.summary()
    assert s.cycles_total == len(lateness)
    assert s.window_cycles == len(held)
    # Independent oracle: numpy on the samples the ring must hold (the newest `capacity`).
    assert s.lateness_p50_us == pytest.approx(np.percentile(held, 50) / 1e3)
    assert s.lateness_p99_us == pytest.approx(np.percentile(held, 99) / 1e3)
    assert s.lateness_p999_us == pytest.approx(np.percentile(held, 99.9) / 1e3)
    assert s.lateness_max_us == pytest.approx(max(held) / 1e3)
    assert s.lateness_max_total_us == pytest.approx(max(lateness) / 1e3)
    # Overrun: the cycle's work ended after the next deadline.
    expected_overruns = sum(1 for late, w in zip(lateness, work, strict=True)
                            if late + w > PERIOD)
    assert s.overruns == expected_overruns
    periods = np.diff(wakes)
    held_periods = np.concatenate([[PERIOD], periods])[-capacity:]
    assert s.period_mean_us == pytest.approx(held_periods.mean() / 1e3)
    assert s.period_max_us == pytest.approx(held_periods.max() / 1e3)
    assert s.period_min_us == pytest.approx(held_periods.min() / 1e3)
    assert s.period_std_us == pytest.approx(held_periods.std() / 1e3, abs=1e-6)
    # Long periods (stamp gaps the loop leaves in its stream) are counted over all cycles.
    assert s.long_periods == int((periods > 2 * PERIOD).sum())


def test_stats_last_n_window_is_the_newest_cycles():
    stats = LoopStats(PERIOD, 16)
    _feed(stats, [1000] * 10 + [50_000] * 5, [0] * 15)
    s = stats.summary(last=5)
    assert s.window_cycles == 5
    assert s.lateness_p50_us == pytest.approx(50.0)
    assert stats.summary(last=0).window_cycles == 0
    assert stats.summary(last=100).window_cycles == 15


def test_stats_empty_and_invalid():
    stats = LoopStats(PERIOD)
    assert stats.summary().window_cycles == 0
    with pytest.raises(ValueError, match="period_ns"):
        LoopStats(0)
    with pytest.raises(ValueError, match="capacity"):
        LoopStats(PERIOD, 1)


def test_stats_gc_and_skips_are_counted():
    stats = LoopStats(PERIOD)
    stats.record_gc(10_000)
    stats.record_gc(3_000)
    stats.record_skipped(4)
    s = stats.summary()
    assert (s.gc_collections, s.gc_pause_max_us, s.skipped_cycles) == (2, 10.0, 4)


# ----------------------------------------------------------------------------- CommandSlot
def test_slot_keeps_only_the_newest_and_numbers_writes():
    slot = CommandSlot()
    assert slot.latest() is None
    slot.put(10, 1.0)
    slot.put(11, 2.0)
    assert slot.latest() == (2, 11, 2.0)
    assert slot.written == 2


def test_slot_concurrent_writer_reader_never_tears():
    """A reader sees whole (seq, stamp, value) triples, sequence numbers never go back."""
    slot = CommandSlot()
    n = 20_000
    stop = threading.Event()

    def writer() -> None:
        for i in range(1, n + 1):
            slot.put(i * 7, float(i))
        stop.set()

    seen = []
    t = threading.Thread(target=writer)
    t.start()
    while not stop.is_set() or len(seen) == 0:
        latest = slot.latest()
        if latest is not None:
            seen.append(latest)
    t.join()
    seqs = [s for s, _, _ in seen]
    assert all(b >= a for a, b in itertools.pairwise(seqs))
    assert all(stamp == seq * 7 and value == float(seq) for seq, stamp, value in seen)
    assert slot.latest()[0] == n


# ----------------------------------------------------------------------------- selector
def _selector(limit=10.0, max_age=1):
    slot = CommandSlot()
    stats = CommandStats()
    return slot, CommandSelector(slot, limit, max_age, stats), stats


def test_selector_applies_a_command_answering_the_newest_state():
    slot, sel, stats = _selector()
    sel.note_state(100)
    assert sel.take() is Outcome.NONE
    slot.put(100, 3.0)
    assert sel.take() is Outcome.ON_TIME
    assert sel.iq_in_force == 3.0
    # The same command is not taken twice.
    assert sel.take() is Outcome.NONE
    assert stats.on_time == 1


def test_selector_strict_drops_a_command_for_an_older_state():
    slot, sel, stats = _selector(max_age=1)
    sel.note_state(100)
    slot.put(100, 3.0)
    sel.take()
    sel.note_state(200)
    sel.note_state(300)
    slot.put(200, 5.0)  # answers the state before the newest: late
    assert sel.take() is Outcome.LATE_DROPPED
    assert sel.iq_in_force == 3.0  # the previous command stays in force
    assert (stats.late_dropped, stats.late) == (1, 1)


def test_selector_late_within_max_age_is_applied_and_counted():
    slot, sel, stats = _selector(max_age=3)
    for stamp in (100, 200, 300):
        sel.note_state(stamp)
    slot.put(100, 4.0)
    assert sel.take() is Outcome.LATE_APPLIED
    assert sel.last_age == 3
    assert sel.iq_in_force == 4.0
    sel.note_state(400)
    slot.put(100, 6.0)  # now 4 states old
    assert sel.take() is Outcome.LATE_DROPPED
    assert sel.iq_in_force == 4.0
    assert (stats.late_applied, stats.late_dropped) == (1, 1)


def test_selector_unknown_stamp_is_dropped():
    slot, sel, _ = _selector()
    sel.note_state(100)
    slot.put(12345, 1.0)
    assert sel.take() is Outcome.LATE_DROPPED
    assert sel.iq_in_force == 0.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_selector_reports_non_finite_without_applying(bad):
    slot, sel, stats = _selector()
    sel.note_state(1)
    slot.put(1, 2.0)
    sel.take()
    sel.note_state(2)
    slot.put(2, bad)
    assert sel.take() is Outcome.NON_FINITE
    assert sel.iq_in_force == 2.0
    assert stats.non_finite == 1


def test_selector_rejects_bad_settings():
    slot = CommandSlot()
    with pytest.raises(ValueError, match="iq_limit_a"):
        CommandSelector(slot, 0.0, 1, CommandStats())
    with pytest.raises(ValueError, match="max_age_cycles"):
        CommandSelector(slot, 1.0, MAX_AGE_LIMIT + 1, CommandStats())


events = st.lists(
    st.one_of(
        st.tuples(st.just("state")),
        st.tuples(st.just("put"), st.integers(0, 12),
                  st.one_of(st.floats(-500, 500), st.sampled_from([math.nan, math.inf]))),
        st.tuples(st.just("take")),
    ),
    max_size=120,
)


@given(events, st.floats(0.5, 100.0), st.integers(1, 8))
@settings(max_examples=150, deadline=None)
def test_selector_invariants(evts, limit, max_age):
    """Every command is accounted for exactly once; the command in force is always a finite
    value within the limit that answered one of the last max_age states."""
    slot = CommandSlot()
    stats = CommandStats()
    sel = CommandSelector(slot, limit, max_age, stats)
    stamps: list[int] = []
    puts = 0
    for ev in evts:
        if ev[0] == "state":
            stamps.append(1000 + len(stamps))
            sel.note_state(stamps[-1])
        elif ev[0] == "put":
            back = ev[1]
            stamp = stamps[-1 - back] if back < len(stamps) else 7  # 7: never a state stamp
            slot.put(stamp, ev[2])
            puts += 1
        else:
            before = sel.iq_in_force
            latest = slot.latest()
            outcome = sel.take()
            if outcome in (Outcome.ON_TIME, Outcome.LATE_APPLIED):
                _, stamp, value = latest
                age = len(stamps) - stamps.index(stamp)
                assert 1 <= age <= max_age
                assert (outcome is Outcome.ON_TIME) == (age == 1)
                assert sel.iq_in_force == max(-limit, min(limit, value))
            else:
                assert sel.iq_in_force == before
        assert math.isfinite(sel.iq_in_force) and abs(sel.iq_in_force) <= limit
    sel.take()  # look at whatever is still in the slot
    accounted = (stats.on_time + stats.late_applied + stats.late_dropped + stats.non_finite
                 + stats.superseded)
    assert accounted == puts


# ----------------------------------------------------------------------------- watchdog
def test_watchdog_trips_once_at_timeout_and_holds_until_reset():
    wd = Watchdog(5 * PERIOD)
    assert not wd.check(10**9)  # idle: nothing to watch yet
    wd.feed(0)
    assert wd.state is WatchdogState.RUNNING
    assert not wd.check(4 * PERIOD)
    assert wd.check(5 * PERIOD)
    assert not wd.check(6 * PERIOD)  # exactly once
    assert wd.state is WatchdogState.TRIPPED and wd.trips == 1
    wd.feed(7 * PERIOD)  # a late command does not revive it
    assert wd.state is WatchdogState.TRIPPED
    wd.reset()
    assert wd.state is WatchdogState.IDLE
    wd.feed(8 * PERIOD)
    assert wd.running


def test_watchdog_stand_down_and_bad_timeout():
    wd = Watchdog(PERIOD)
    wd.feed(0)
    wd.stand_down()
    assert wd.state is WatchdogState.IDLE
    assert not wd.check(10 * PERIOD)
    with pytest.raises(ValueError):
        Watchdog(0)


@given(st.integers(1, 50), st.lists(st.integers(0, 60), min_size=1, max_size=80))
@settings(max_examples=150, deadline=None)
def test_watchdog_trips_iff_a_gap_reaches_the_timeout(timeout_cycles, gaps):
    """Fed with `gap` silent cycles between feeds, checked every cycle: the first trip comes in
    the first gap of at least `timeout` cycles, exactly timeout cycles after the last feed."""
    wd = Watchdog(timeout_cycles * PERIOD)
    cycle = 0
    wd.feed(0)
    expected_trip = None
    for gap in gaps:
        if gap >= timeout_cycles and expected_trip is None:
            expected_trip = cycle + timeout_cycles
        for _ in range(gap):
            cycle += 1
            if wd.check(cycle * PERIOD):
                assert cycle == expected_trip
        cycle += 1
        wd.feed(cycle * PERIOD)  # the driver feeds, then checks, in the same cycle
        assert not wd.check(cycle * PERIOD)
    assert (wd.trips == 1) == (expected_trip is not None)


# ----------------------------------------------------------------------------- rt_loop
def test_rt_settings_validation_names_the_field():
    with pytest.raises(RtSetupError, match="sched_priority"):
        RtSettings(PERIOD, sched_priority=120)
    with pytest.raises(RtSetupError, match="spin_ns"):
        RtSettings(PERIOD, spin_ns=PERIOD)
    with pytest.raises(RtSetupError, match="period_ns"):
        RtSettings(0)
    with pytest.raises(RtSetupError, match="cpu_affinity"):
        RtSettings(PERIOD, cpu_affinity=(-2,))
    with pytest.raises(RtSetupError, match=r"executor_sched_priority \(50\) must be below "
                                           r"sched_priority \(50\)"):
        RtSettings(PERIOD, sched_priority=50, executor_sched_priority=50)
    with pytest.raises(RtSetupError, match="executor_sched_priority must be in"):
        RtSettings(PERIOD, sched_priority=99, executor_sched_priority=99)
    # Without a FIFO loop there is nothing to serve: accepted, and not applied (below).
    assert RtSettings(PERIOD, sched_priority=0, executor_sched_priority=40)


def test_parse_affinity():
    assert parse_affinity([-1]) == ()
    assert parse_affinity([]) == ()
    assert parse_affinity([1, 0, 1]) == (0, 1)
    with pytest.raises(RtSetupError, match="cpu_affinity"):
        parse_affinity([-5])


@pytest.mark.parametrize("spin_ns", [0, 30_000])
def test_sleeper_never_wakes_early(spin_ns):
    sleeper = AbsoluteSleeper(spin_ns)
    assert sleeper.uses_clock_nanosleep  # Linux: the absolute-deadline path is the one tested
    for _ in range(50):
        deadline = time.monotonic_ns() + 300_000
        sleeper.sleep_until(deadline)
        assert time.monotonic_ns() >= deadline
    # A deadline in the past returns at once.
    t0 = time.monotonic_ns()
    sleeper.sleep_until(t0 - 10 * PERIOD)
    assert time.monotonic_ns() - t0 < 50 * PERIOD


def test_loop_runs_on_absolute_deadlines_and_restores_process_state():
    gc_was, switch_was = gc.isenabled(), sys.getswitchinterval()
    seen: list[tuple[int, int]] = []
    loop = PeriodicLoop(lambda d, w: seen.append((d, w)), RtSettings(PERIOD), max_cycles=200)
    report = loop.start()
    assert report.clock_nanosleep
    loop.join(10.0)
    assert not loop.running and loop.error is None
    assert len(seen) == 200 == loop.stats.cycles
    deadlines = [d for d, _ in seen]
    steps = np.diff(deadlines)
    # Deadlines advance by whole periods (more than one only after a skip).
    assert np.all(steps % PERIOD == 0) and np.all(steps >= PERIOD)
    assert (steps > PERIOD).sum() <= loop.stats.skipped_cycles
    assert all(w >= d for d, w in seen)
    assert loop.thread_cpu_ns > 0 and loop.wall_ns >= 199 * PERIOD
    assert gc.isenabled() == gc_was
    assert sys.getswitchinterval() == switch_was


def test_loop_counts_overruns_and_skips_instead_of_bursting():
    calls = {"n": 0}

    def step(deadline: int, wake: int) -> None:
        calls["n"] += 1
        if calls["n"] == 5:
            time.sleep(0.0045)  # 4.5 periods of work in one cycle

    loop = PeriodicLoop(step, RtSettings(PERIOD), max_cycles=30)
    loop.start()
    loop.join(10.0)
    assert loop.stats.overruns >= 1
    assert loop.stats.skipped_cycles >= 2  # at least the wholly missed deadlines were dropped


def test_loop_error_ends_the_loop_and_is_reported():
    errors: list[BaseException] = []

    def step(deadline: int, wake: int) -> None:
        raise RuntimeError("bus gone")

    loop = PeriodicLoop(step, RtSettings(PERIOD), on_error=errors.append)
    loop.start()
    loop.join(5.0)
    assert not loop.running
    assert isinstance(loop.error, RuntimeError) and errors == [loop.error]


def test_loop_stop_from_another_thread():
    loop = PeriodicLoop(lambda d, w: None, RtSettings(PERIOD))
    loop.start()
    time.sleep(0.05)
    loop.stop()
    assert not loop.running
    assert loop.stats.cycles > 0
    with pytest.raises(RuntimeError):
        loop.start()


def test_unpermitted_realtime_settings_warn_instead_of_failing():
    """A CPU that does not exist cannot be pinned: the loop warns and runs anyway."""
    loop = PeriodicLoop(lambda d, w: None, RtSettings(PERIOD, cpu_affinity=(4095,)),
                        max_cycles=5)
    report = loop.start()
    loop.join(5.0)
    assert loop.error is None and loop.stats.cycles == 5
    assert any("cpu_affinity" in w for w in report.warnings)


def test_loop_raises_the_other_threads_while_it_runs_and_sets_them_back():
    """executor_sched_priority: every SCHED_OTHER thread of the process (here the test's own
    and a waiting helper, in the node the executor and the middleware's) runs SCHED_FIFO at
    that priority while the FIFO loop runs, and is back to SCHED_OTHER after stop()."""
    release = threading.Event()
    helper = threading.Thread(target=release.wait, daemon=True)
    helper.start()
    me, other = threading.get_native_id(), helper.native_id
    assert thread_policy(me)[0] == thread_policy(other)[0] == os.SCHED_OTHER
    loop = PeriodicLoop(lambda d, w: None,
                        RtSettings(PERIOD, sched_priority=50, executor_sched_priority=40))
    try:
        report = loop.start()
        if not report.sched_fifo:
            pytest.skip(f"SCHED_FIFO not permitted here: {report.warnings}")
        assert report.others_fifo >= 2, report
        assert thread_policy(me) == thread_policy(other) == (os.SCHED_FIFO, 40)
    finally:
        loop.stop()
        release.set()
    assert thread_policy(me) == (os.SCHED_OTHER, 0)
    helper.join(5.0)


def test_other_threads_are_left_alone_without_a_fifo_loop():
    loop = PeriodicLoop(lambda d, w: None,
                        RtSettings(PERIOD, sched_priority=0, executor_sched_priority=40),
                        max_cycles=5)
    report = loop.start()
    loop.join(5.0)
    assert report.others_fifo == 0 and thread_policy(threading.get_native_id())[0] == os.SCHED_OTHER
