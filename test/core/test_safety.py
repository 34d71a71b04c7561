"""The input watchdog and the lateness of the watchdog's own periodic call."""

from dualjoint_ros.core.safety import (
    AHEAD_NS,
    BEHIND_NS,
    CallLateness,
    InputWatchdog,
    SourceLock,
)

MS = 1_000_000


def test_input_is_stale_before_the_first_arrival_and_after_the_timeout():
    watchdog = InputWatchdog(0.05)
    assert watchdog.is_stale(0)
    watchdog.arrived(10 * MS)  # ends the stale period
    assert not watchdog.is_stale(10 * MS)
    assert not watchdog.is_stale(60 * MS)
    assert watchdog.is_stale(61 * MS)
    assert watchdog.is_stale(62 * MS)  # latched until the next arrival
    watchdog.arrived(63 * MS)
    assert not watchdog.is_stale(63 * MS)


def test_was_stale_at_judges_an_earlier_time_by_the_arrival_whatever_a_later_call_latched():
    # A lockstep plant paced, or a real-time plant catching up, judges its command as of an
    # earlier time than its clock: a report that ran in between (and latched) must not count.
    watchdog = InputWatchdog(0.05)
    assert watchdog.was_stale_at(0)  # nothing yet
    watchdog.arrived(10 * MS)
    assert watchdog.is_stale(300 * MS)  # a report after the machine stood the process still
    assert not watchdog.was_stale_at(10 * MS) and not watchdog.was_stale_at(60 * MS)
    assert watchdog.was_stale_at(61 * MS)
    assert watchdog.is_stale(10 * MS)  # the latch itself stays until the next arrival


def test_an_arrival_ahead_of_the_clock_is_fresh_until_the_clock_passes_it_by_the_timeout():
    # Under simulated time a sample's stamp can be ahead of the node's clock (its /clock
    # still on the way): the age is then 0, not negative, and counts from the stamp.
    watchdog = InputWatchdog(0.05)
    watchdog.arrived(200 * MS)
    assert watchdog.age(0) == 0.0 and not watchdog.is_stale(0)
    assert not watchdog.is_stale(250 * MS)
    assert watchdog.is_stale(251 * MS)


def test_a_clock_gone_back_behind_the_last_arrival_restarts_the_age():
    # A lockstep plant restarted (simulated time from 10 s back to 2 ms), a stepped system
    # clock: without the restart the watchdog would stay blind until the clock got back to
    # 10 s.  Within AHEAD_NS of the last arrival the clock is only behind the samples.
    watchdog = InputWatchdog(0.05)
    watchdog.arrived(10_000 * MS)
    assert not watchdog.is_stale(2 * MS)  # gone back: the age counts from 2 ms
    assert watchdog.age(30 * MS) == 0.028
    assert not watchdog.is_stale(52 * MS)
    assert watchdog.is_stale(53 * MS)  # the input really is silent since
    watchdog.arrived(2_000 * MS)
    assert not watchdog.is_stale(2_000 * MS - AHEAD_NS)  # behind, not gone back
    assert watchdog.age(2_000 * MS - AHEAD_NS) == 0.0


def test_call_lateness_is_the_largest_delay_beyond_the_period_since_the_last_take():
    lateness = CallLateness(0.01)
    for now in (0, 10 * MS, 20 * MS, 30 * MS):
        lateness.called(now)
    assert lateness.take() == 0.0
    lateness.called(1_030 * MS)  # a process stalled for a second
    lateness.called(1_040 * MS)
    assert abs(lateness.take() - 0.99) < 1e-12
    lateness.called(1_052 * MS)
    assert abs(lateness.take() - 0.002) < 1e-12


def test_a_clock_going_back_is_no_lateness():
    lateness = CallLateness(0.01)
    lateness.called(5_000 * MS)
    lateness.called(2 * MS)  # a lockstep plant restarted: simulated time jumps back
    lateness.called(12 * MS)
    assert lateness.take() == 0.0


def test_source_lock_keeps_to_later_stamps_until_its_source_falls_silent():
    lock, timeout = SourceLock(), 50_000_000
    assert lock.admits(1_000, 0, timeout)  # no source yet: the first sample is taken
    lock.take(1_000, 0)
    assert lock.admits(1_000, 1_000_000, timeout)  # the same sample again (a re-send)
    assert lock.admits(3_000, 2_000_000, timeout)
    lock.take(3_000, 2_000_000)
    assert not lock.admits(2_999, 3_000_000, timeout)  # older than the source's latest
    lock.ignore()
    assert lock.ignored == 1
    assert not lock.admits(0, 2_000_000 + timeout, timeout)  # silent for exactly the timeout
    assert lock.admits(0, 2_000_001 + timeout, timeout)  # silent for longer: a new source
    assert lock.admits(0, 1_999_999, timeout)  # the clock went back
    ahead = 2_000_001 + timeout + AHEAD_NS
    assert not lock.admits(ahead + 1, 2_000_001 + timeout, timeout)  # stamped too far ahead
    assert lock.admits(ahead, 2_000_001 + timeout, timeout)


def test_source_lock_takes_no_old_run_in_a_silence_of_its_source():
    # The plant stood still for longer than the timeout (a loaded machine); an old run's
    # sample, stamped seconds before, arrives first: it is not the new source.
    lock, timeout, now = SourceLock(), 50_000_000, 10_000_000_000
    lock.take(now, now)
    later = now + 2 * timeout
    assert not lock.admits(later - BEHIND_NS - 1, later, timeout)  # an old run's
    assert lock.admits(later - BEHIND_NS, later, timeout)  # a source whose clock is behind
    assert lock.admits(now - 1, later, timeout)  # the plant's, sent before its stall
    assert lock.admits(later - 5 * BEHIND_NS, now - 1, timeout)  # after the clock went back
