"""Tests of the reference profiles and of the demonstration sequence."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st
import pytest

from dualjoint_ros.core.geometry import Geometry
from dualjoint_ros.core.trajectory import (
    DemoSequence,
    PROFILES,
    ReferenceProfile,
    TrajectoryError,
)

EPS = 1e-5


def _finite_differences(reference, t):
    """Central differences of position and velocity at t."""
    before, after = reference.sample(t - EPS), reference.sample(t + EPS)
    return (after[0] - before[0]) / (2 * EPS), (after[1] - before[1]) / (2 * EPS)


def _assert_derivatives_consistent(reference, t):
    velocity, acceleration = _finite_differences(reference, t)
    _, v, a = reference.sample(t)
    assert v == pytest.approx(velocity, abs=1e-6 + 1e-6 * abs(v))
    # A minimum-jerk blend starts with jerk 60 A / T^3: across such a jump the central
    # difference is off by up to jerk * EPS / 2, below 5e-4 rad/s^2 here.
    assert a == pytest.approx(acceleration, abs=5e-4)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(PROFILES), st.floats(-1.0, 1.0), st.floats(-0.5, 0.5),
       st.floats(0.1, 3.0), st.floats(0.0, 2.0), st.floats(0.2, 3.0), st.floats(0.0, 6.0))
def test_every_profile_has_consistent_derivatives(profile, offset, amplitude, frequency,
                                                  start, duration, t):
    reference = ReferenceProfile(profile, offset, amplitude, frequency, start, duration)
    # Away from the jumps of 'step' and 'sine' and the ends of 'smooth_move'.
    for edge in (start, start + duration):
        if abs(t - edge) < 10 * EPS:
            t += 20 * EPS
    _assert_derivatives_consistent(reference, t)


def test_hold_is_constant():
    reference = ReferenceProfile('hold', offset=0.4)
    assert reference.sample(-3.0) == reference.sample(7.0) == (0.4, 0.0, 0.0)


def test_step_jumps_by_the_amplitude_at_start_time():
    reference = ReferenceProfile('step', offset=0.5, amplitude=0.3, start_time=1.0)
    assert reference.sample(0.999) == (0.5, 0.0, 0.0)
    assert reference.sample(1.0) == (0.8, 0.0, 0.0)
    assert reference.sample(5.0) == (0.8, 0.0, 0.0)


def test_sine_closed_form_and_offset_before_start():
    reference = ReferenceProfile('sine', offset=0.785, amplitude=0.3, frequency_hz=0.5,
                                 start_time=2.0)
    omega = math.pi
    assert reference.sample(1.5) == (0.785, 0.0, 0.0)
    assert reference.sample(2.0) == pytest.approx((0.785, 0.3 * omega, 0.0))
    assert reference.sample(2.5) == pytest.approx((1.085, 0.0, -0.3 * omega ** 2))
    assert reference.sample(3.0) == pytest.approx((0.785, -0.3 * omega, 0.0))


def test_minimum_jerk_boundary_conditions_and_midpoint():
    reference = ReferenceProfile('smooth_move', offset=0.5, amplitude=0.285, start_time=1.0,
                                 duration=2.0)
    assert reference.sample(0.0) == (0.5, 0.0, 0.0)
    assert reference.sample(1.0) == (0.5, 0.0, 0.0)
    assert reference.sample(3.0) == pytest.approx((0.785, 0.0, 0.0), abs=1e-15)
    assert reference.sample(9.0) == pytest.approx((0.785, 0.0, 0.0), abs=1e-15)
    for t in (1.0 + 1e-7, 3.0 - 1e-7):
        position, velocity, acceleration = reference.sample(t)
        assert abs(velocity) < 1e-10 and abs(acceleration) < 1e-5
    position, velocity, acceleration = reference.sample(2.0)
    assert position == pytest.approx(0.5 + 0.285 / 2.0)
    assert velocity == pytest.approx(1.875 * 0.285 / 2.0)
    assert acceleration == pytest.approx(0.0, abs=1e-12)
    # Peak acceleration of the quintic: 10 sqrt(3) / 3 A / T^2 at s = (3 - sqrt(3)) / 6.
    s_peak = (3.0 - math.sqrt(3.0)) / 6.0
    assert reference.sample(1.0 + 2.0 * s_peak)[2] == pytest.approx(
        10.0 * math.sqrt(3.0) / 3.0 * 0.285 / 4.0)


def test_minimum_jerk_is_continuous_at_both_ends():
    reference = ReferenceProfile('smooth_move', amplitude=1.0, duration=1.0)
    for t in (0.0, 1.0):
        left = reference.sample(t - 1e-9)
        right = reference.sample(t + 1e-9)
        assert left == pytest.approx(right, abs=1e-6)


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'profile': 'ramp'}, r"profile must be one of \('hold', 'step', 'sine', 'smooth_move'\)"),
    ({'offset': math.nan}, 'offset must be finite'),
    ({'amplitude': '0.3'}, 'amplitude must be a number'),
    ({'frequency_hz': 0.0}, 'frequency_hz must be > 0'),
    ({'start_time': -1.0}, 'start_time must be >= 0'),
    ({'duration': -2.0}, 'duration must be > 0'),
    ({'duration': True}, 'duration must be a number'),
])
def test_profile_rejects_bad_parameters(kwargs, match):
    with pytest.raises(TrajectoryError, match=match):
        ReferenceProfile(**kwargs)


@pytest.mark.parametrize('t', [math.nan, math.inf, None])
def test_sample_rejects_bad_times(t):
    with pytest.raises(TrajectoryError, match='t must be'):
        ReferenceProfile('sine').sample(t)
    with pytest.raises(TrajectoryError, match='t must be'):
        DemoSequence().sample(t)


# --------------------------------------------------------------------------------------------
# Demonstration sequence


def test_demo_sequence_phases_and_duration():
    demo = DemoSequence()
    assert (demo.sine_start, demo.return_start, demo.total_duration) == (3.0, 9.0, 10.0)
    assert demo.sample(-1.0) == (0.5, 0.0, 0.0)
    assert demo.sample(0.0) == (0.5, 0.0, 0.0)
    assert demo.sample(2.0) == pytest.approx((0.785, 0.0, 0.0), abs=1e-12)
    assert demo.sample(2.5) == pytest.approx((0.785, 0.0, 0.0), abs=1e-12)
    # Full amplitude between the fades: offset + A sin(2 pi f (t - 3)).
    assert demo.sample(4.5) == pytest.approx((0.585, 0.0, 0.2 * math.pi ** 2), abs=1e-12)
    assert demo.sample(5.5) == pytest.approx((0.985, 0.0, -0.2 * math.pi ** 2), abs=1e-12)
    assert demo.sample(6.0) == pytest.approx((0.785, -0.2 * math.pi, 0.0), abs=1e-12)
    assert demo.sample(10.0) == (0.5, 0.0, 0.0)
    assert demo.sample(30.0) == (0.5, 0.0, 0.0)


@pytest.mark.parametrize('boundary', [0.0, 2.0, 3.0, 4.0, 8.0, 9.0, 10.0])
def test_demo_sequence_is_continuous_to_the_acceleration_at_its_boundaries(boundary):
    demo = DemoSequence()
    left, right = demo.sample(boundary - 1e-9), demo.sample(boundary + 1e-9)
    assert left == pytest.approx(right, abs=1e-6)


@settings(max_examples=80, deadline=None)
@given(st.floats(0.0, 10.0))
def test_demo_sequence_has_consistent_derivatives(t):
    _assert_derivatives_consistent(DemoSequence(), t)


def test_demo_sequence_stays_in_the_load_sharing_range():
    demo, geometry = DemoSequence(), Geometry()
    low, high = geometry.load_sharing_range
    positions = [demo.sample(0.01 * i)[0] for i in range(1001)]
    assert low + math.radians(10) < min(positions) and max(positions) < high - math.radians(10)
    assert max(positions) == pytest.approx(0.985, abs=1e-3)


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'fade_duration': 4.0}, r'fade_duration must be <= sine_duration / 2'),
    ({'move_duration': 0.0}, 'move_duration must be > 0'),
    ({'hold_duration': -1.0}, 'hold_duration must be >= 0'),
    ({'target': math.inf}, 'target must be finite'),
    ({'sine_frequency_hz': -0.5}, 'sine_frequency_hz must be > 0'),
])
def test_demo_sequence_rejects_bad_parameters(kwargs, match):
    with pytest.raises(TrajectoryError, match=match):
        DemoSequence(**kwargs)
