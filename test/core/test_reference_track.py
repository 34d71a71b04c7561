"""core.reference_track: waypoints interpolated, limited, replaced and held as documented."""

import math

import pytest

from dualjoint_ros.core.reference_track import (
    EXTRAPOLATION,
    ReferenceTimeline,
    ReferenceTrack,
    TrajectoryLimits,
    TrajectoryLimitsError,
    TrajectoryRefusedError,
)
from dualjoint_ros.core.signals import ReferencePoint as Point
from dualjoint_ros.core.signals import ReferencePreview as Preview

NS = 1_000_000_000
LIMITS = TrajectoryLimits(5.0, 120.0, 0.0873, 1.4835)
START = 100 * NS


def track_with(offsets_s, points, start_ns=0, receipt_ns=START, before=Point(0.785, 0.0, 0.0)):
    track = ReferenceTrack(LIMITS)
    track.accept(Preview(start_ns, tuple(int(t * NS) for t in offsets_s), tuple(points)),
                 receipt_ns, before)
    return track


def at(track, t_s):
    return track.sample(START + int(round(t_s * NS)))


def test_positions_only_is_linear_from_the_current_state_and_held_at_the_end():
    track = track_with((1.0, 2.0), (Point(0.6, None, None), Point(0.9, None, None)))
    assert track.current.kind == 'linear'
    assert at(track, 0.0) == Point(0.785, pytest.approx(-0.185), 0.0)
    assert at(track, 0.5).position == pytest.approx(0.785 - 0.0925)
    assert at(track, 1.0) == Point(0.6, pytest.approx(0.3), 0.0)
    assert at(track, 1.5) == Point(pytest.approx(0.75), pytest.approx(0.3), 0.0)
    assert at(track, 2.0) == Point(0.9, 0.0, 0.0)
    assert at(track, 30.0) == Point(0.9, 0.0, 0.0)
    assert track.holding(START + 3 * NS) and not track.holding(START + NS)


def test_cubic_and_quintic_meet_every_waypoint_with_its_derivatives():
    points = (Point(0.7, 0.2, 1.0), Point(0.8, 0.1, -0.5), Point(0.9, 0.0, 0.0))
    for kind, given in (('cubic', [Point(p.position, p.velocity, None) for p in points]),
                        ('quintic', points)):
        track = track_with((0.5, 1.0, 2.0), given)
        assert track.current.kind == kind
        for t, point in zip((0.5, 1.0), points):
            value = at(track, t)
            assert value.position == pytest.approx(point.position, abs=1e-12)
            assert value.velocity == pytest.approx(point.velocity, abs=1e-12)
            if kind == 'quintic':
                assert value.acceleration == pytest.approx(point.acceleration, abs=1e-9)
            # continuity: just before the waypoint the previous segment ends there
            before = at(track, t - 1e-6)
            assert before.position == pytest.approx(point.position, abs=1e-6)
            assert before.velocity == pytest.approx(point.velocity, abs=1e-4)
        assert at(track, 2.0) == Point(0.9, 0.0, 0.0)


def test_the_velocity_is_the_derivative_of_the_position():
    track = track_with((0.5, 1.0), (Point(0.7, 0.2, 1.0), Point(0.8, 0.0, 0.0)))
    h = 1e-6
    for t in (0.1, 0.3, 0.6, 0.9):
        numeric = (at(track, t + h).position - at(track, t - h).position) / (2 * h)
        assert numeric == pytest.approx(at(track, t).velocity, abs=1e-5)
        numeric = (at(track, t + h).velocity - at(track, t - h).velocity) / (2 * h)
        assert numeric == pytest.approx(at(track, t).acceleration, abs=1e-3)


def test_a_one_point_stream_is_extrapolated_briefly_then_held():
    track = track_with((0.0,), (Point(0.8, 0.5, 2.0),), start_ns=START)
    assert at(track, 0.0) == Point(0.8, 0.5, 2.0)
    assert at(track, 0.01).position == pytest.approx(0.8 + 0.005 + 0.0001)
    held = at(track, EXTRAPOLATION + 0.5)
    assert held == Point(pytest.approx(0.8 + 0.5 * EXTRAPOLATION + EXTRAPOLATION ** 2), 0.0, 0.0)


def test_a_new_trajectory_replaces_the_old_one_from_its_start_time():
    track = track_with((0.0, 1.0), (Point(0.8, None, None), Point(0.9, None, None)),
                       start_ns=START)
    track.accept(Preview(START + NS // 2, (0,), (Point(0.6, 0.0, 0.0),)), START + NS)
    assert at(track, 0.25).position == pytest.approx(0.825)  # before its start: the old one
    assert at(track, 0.5) == Point(0.6, 0.0, 0.0)
    assert at(track, 5.0) == Point(0.6, 0.0, 0.0)


def test_a_trajectory_starting_ahead_leads_from_the_reference_in_force():
    track = track_with((0.0,), (Point(0.8, 0.0, 0.0),), start_ns=START)
    track.accept(Preview(0, (NS,), (Point(0.9, 0.0, 0.0),)), START + NS)
    assert track.sample(START + NS) == Point(0.8, 0.0, 0.0)  # no jump at the start
    assert track.sample(START + 2 * NS) == Point(0.9, 0.0, 0.0)


@pytest.mark.parametrize('offsets, points, words', [
    ((0.01,), (Point(1.4, None, None),), r'start state and points\[0\].*max_velocity'),
    ((1.0,), (Point(1.6, None, None),), r'points\[0\]: position 1.6000 rad is outside'),
    ((1.0,), (Point(0.05, None, None),), 'where both actuators carry load'),
    ((1.0, 2.0), (Point(0.8, 6.0, None), Point(0.9, 0.0, None)), r'points\[0\].*velocity'),
    ((1.0,), (Point(0.8, 0.0, 500.0),), 'max_acceleration'),
    ((0.5, 1.0), (Point(0.8, 0.0, None), Point(0.8, None, None)), 'same fields'),
    ((1.0,), (Point(0.8, None, 0.0),), 'accelerations are given without velocities'),
])
def test_a_trajectory_beyond_the_limits_is_refused_and_changes_nothing(offsets, points, words):
    track = track_with((0.0,), (Point(0.8, 0.0, 0.0),), start_ns=START)
    before = track.current
    with pytest.raises(TrajectoryRefusedError, match=words):
        track.accept(Preview(0, tuple(int(t * NS) for t in offsets), points), START + NS)
    assert track.current is before and at(track, 10.0) == Point(0.8, 0.0, 0.0)


def test_a_cubic_that_overshoots_between_waypoints_is_refused():
    """Both waypoints are in range; the cubic between them is not (checked at inner points)."""
    points = (Point(1.40, 2.0, None), Point(1.40, -2.0, None))
    with pytest.raises(TrajectoryRefusedError, match=r'between points\[0\] and points\[1\]'):
        track_with((1.0, 1.5), points, before=Point(1.35, 0.0, 0.0))


def test_limits_refuse_an_empty_angle_range():
    with pytest.raises(TrajectoryLimitsError, match='max_angle'):
        TrajectoryLimits(5.0, 120.0, 0.8, 0.8)


def test_hold_fixes_the_reference_at_a_measured_angle():
    track = ReferenceTrack(LIMITS)
    assert track.sample(START) is None
    track.hold(0.5, START)
    assert track.sample(START + 10 * NS) == Point(0.5, 0.0, 0.0)


def test_the_timeline_of_a_run_knows_only_what_its_messages_cover():
    previews = [Preview(START + k * NS // 100, (0,), (Point(0.8 + k * 1e-3, 0.1, 0.0),))
                for k in range(3)]
    timeline = ReferenceTimeline(reversed(previews))
    assert timeline.at(START - 1) is None
    assert timeline.at(START + NS // 100) == Point(0.801, 0.1, 0.0)
    assert timeline.at(START + NS // 100 + NS // 200).position == pytest.approx(0.8015)
    assert timeline.at(START + 2 * NS // 100 + int(EXTRAPOLATION * NS) + 1) is None
    assert math.isclose(timeline.at(START + 2 * NS // 100).position, 0.802)


def _stream_point(track, time_ns, point):
    """Accept a one-point stream message (as the reference generator sends) stamped time_ns."""
    track.accept(Preview(time_ns, (0,), (point,)), time_ns)


def test_a_stream_resumed_after_a_hold_is_blended_in_at_the_rejoin_acceleration():
    track = ReferenceTrack(LIMITS, rejoin_acceleration=10.0)
    track.hold(0.585, START)
    resumed = START + 2 * NS  # long held (past the extrapolation)
    stream = Point(0.985, 0.0, 0.0)  # a stream standing 0.4 rad away
    _stream_point(track, resumed, stream)
    duration = math.sqrt(10.0 / math.sqrt(3.0) * 0.4 / 10.0)
    assert duration == pytest.approx(0.48, abs=0.005)
    assert track.sample(resumed) == Point(0.585, 0.0, 0.0)  # no jump, at rest
    assert track.rejoin_left(resumed) == pytest.approx(duration, abs=1e-9)
    steps = [track.sample(resumed + int(k * 1e-4 * NS)) for k in range(int(duration / 1e-4) + 20)]
    assert max(abs(p.acceleration) for p in steps) == pytest.approx(10.0, rel=1e-3)
    assert all(b.position >= a.position for a, b in zip(steps, steps[1:]))  # monotone
    end = resumed + int(round(duration * NS))
    assert track.sample(end) == stream and track.rejoin_left(end) == 0.0


def _stream(track, first_ns, count, position, velocity, period=1_000_000):
    """Send count points of a stream at constant velocity, one per period; return the last t."""
    for k in range(count):
        t = first_ns + k * period
        _stream_point(track, t, Point(position + velocity * k * period / NS, velocity, 0.0))
    return t


def _dense(track, start_ns, end_ns, step=100_000):
    return [track.sample(t) for t in range(start_ns, end_ns, step)]


def test_a_moving_stream_is_joined_within_the_acceleration_and_with_its_velocity():
    for gap, velocity in ((0.2, 0.63), (0.0005, 0.94), (0.0, 0.94), (-0.3, 0.63)):
        track = ReferenceTrack(LIMITS, rejoin_acceleration=10.0)
        track.hold(0.45, START)
        resumed = START + NS
        last = _stream(track, resumed, 1000, 0.45 + gap, velocity)
        assert track.sample(resumed) == Point(0.45, 0.0, 0.0)
        assert track.rejoin is not None  # a moving stream is blended in even with no gap
        points = _dense(track, resumed, last)
        assert max(abs(p.acceleration) for p in points) <= 10.0, (gap, velocity)
        assert all(abs(b.position - a.position) < 1e-3 for a, b in zip(points, points[1:]))
        end = track.rejoin.end_ns
        assert end < last and track.sample(end).velocity == velocity


def test_a_stream_that_stops_and_resumes_during_a_blend_is_blended_on_without_a_jump():
    track = ReferenceTrack(LIMITS, rejoin_acceleration=10.0)
    track.hold(0.585, START)
    resumed = START + NS
    _stream_point(track, resumed, Point(0.985, 0.0, 0.0))
    again = resumed + 200_000_000  # no message for 200 ms: the reference is held again
    before = track.sample(again)
    assert track.holding(again) and before.velocity > 0.5
    _stream_point(track, again, Point(0.7, 0.5, 0.0))
    after = track.sample(again)
    assert after.position == pytest.approx(before.position, abs=1e-12)
    assert after.velocity == pytest.approx(before.velocity, abs=1e-12)


def test_no_blend_without_a_hold_with_rejoin_off_or_after_a_lead_in():
    stream_jump = Point(0.9, 0.0, 0.0)
    continuous = ReferenceTrack(LIMITS, rejoin_acceleration=10.0)
    _stream_point(continuous, START, Point(0.6, 0.0, 0.0))
    _stream_point(continuous, START + 10_000_000, stream_jump)  # the stream itself steps
    assert continuous.sample(START + 10_000_000) == stream_jump
    off = ReferenceTrack(LIMITS, rejoin_acceleration=0.0)
    off.hold(0.6, START)
    _stream_point(off, START + NS, stream_jump)
    assert off.sample(START + NS) == stream_jump
    led = ReferenceTrack(LIMITS, rejoin_acceleration=10.0)
    led.hold(0.6, START)
    _stream_point(led, START + NS, stream_jump)
    lead_in = START + NS + 100_000_000
    blended = led.sample(lead_in - 1_000_000)
    led.accept(Preview(lead_in, (NS,), (Point(0.7, None, None),)), 0)
    assert led.rejoin_left(lead_in) == 0.0  # the lead-in starts from the blended reference
    assert led.sample(lead_in - 1_000_000) == blended  # a sample stamped before: still blended
    assert led.sample(lead_in + NS).position == 0.7


def test_simulated_time_going_back_drops_a_blend_that_starts_later_or_has_no_trajectory():
    track = ReferenceTrack(LIMITS, rejoin_acceleration=10.0)
    track.hold(0.6, START)
    _stream_point(track, START + NS, Point(0.9, 0.0, 0.0))
    track.forget_after(START + NS // 2)
    assert track.rejoin is None and track.sample(START + NS) == Point(0.6, 0.0, 0.0)
    emptied = ReferenceTrack(LIMITS, rejoin_acceleration=10.0)
    _stream_point(emptied, START, Point(0.6, 0.0, 0.0))
    _stream_point(emptied, START + NS, Point(0.9, 0.0, 0.0))  # held 1 s: blended
    _stream_point(emptied, START + NS + 10_000_000, Point(0.9, 0.0, 0.0))
    emptied.forget_after(START - 1)
    assert emptied.current is None and emptied.rejoin is None


def test_an_absurd_held_angle_gives_a_bounded_finite_blend():
    """A first measurement of 1e308 rad held, then a stream: no overflow, at most 60 s."""
    track = ReferenceTrack(LIMITS, rejoin_acceleration=10.0)
    track.hold(1e308, START)
    _stream_point(track, START + NS, Point(0.6, 0.5, 0.0))
    assert track.rejoin.duration == 60.0
    for t in (START + NS, START + 2 * NS, START + 61 * NS):
        point = track.sample(t)
        assert all(math.isfinite(v) for v in (point.position, point.velocity, point.acceleration))
