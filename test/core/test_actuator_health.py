"""Actuator fault detection from measured against commanded force."""

import math

import pytest

from dualjoint_ros.core.actuator_health import ActuatorHealthMonitor, HealthError

DT = 0.002


def _lagged(command, samples, bandwidth_hz=100.0):
    """Return the forces of a healthy 100 Hz force loop following a constant command."""
    blend = 1.0 - math.exp(-2 * math.pi * bandwidth_hz * DT)
    force, out = 0.0, []
    for _ in range(samples):
        force += blend * (command - force)
        out.append(force)
    return out


def test_healthy_actuators_following_a_step_are_never_declared_failed():
    monitor = ActuatorHealthMonitor()
    for f_1, f_2 in zip(_lagged(400.0, 500), _lagged(-300.0, 500)):
        assert monitor.update((400.0, -300.0), (f_1 + 0.5, f_2 - 0.5), DT) == [False, False]


@pytest.mark.parametrize('fault', ['zero', 'stuck', 'fraction'])
def test_a_failing_actuator_is_detected_in_detect_samples(fault):
    monitor = ActuatorHealthMonitor(detect_samples=25)
    healthy = _lagged(200.0, 1000)
    for sample in range(200):
        monitor.update((200.0, 200.0), (healthy[sample], healthy[sample]), DT)
    measured_2 = {'zero': 0.0, 'stuck': 50.0, 'fraction': 0.4 * 200.0}[fault]
    detected_at = None
    for sample in range(200):
        failed = monitor.update((200.0, 200.0), (200.0, measured_2), DT)
        if failed[1] and detected_at is None:
            detected_at = sample + 1
    assert detected_at == 25
    assert monitor.failed == [False, True]
    assert 'actuator_2' in monitor.reasons[1]


def test_a_failure_stays_latched_until_cleared():
    monitor = ActuatorHealthMonitor(detect_samples=3)
    for force in _lagged(100.0, 200, 50.0):
        monitor.update((100.0, 100.0), (force, force), DT)
    for _ in range(3):
        monitor.update((100.0, 100.0), (100.0, 0.0), DT)
    assert monitor.failed[1]
    for _ in range(100):  # commanded zero and reading zero: looks healthy, stays failed
        monitor.update((100.0, 0.0), (100.0, 0.0), DT)
    assert monitor.failed[1]
    monitor.clear()
    assert monitor.failed == [False, False] and monitor.reasons == ['', '']


def test_bad_samples_change_nothing():
    monitor = ActuatorHealthMonitor(detect_samples=1)
    for dt, command, measured in ((0.0, (1.0, 1.0), (500.0, 500.0)),
                                  (-DT, (1.0, 1.0), (500.0, 500.0)),
                                  (DT, (math.nan, 1.0), (500.0, 500.0)),
                                  (DT, (1.0, 1.0), (math.inf, 500.0))):
        assert monitor.update(command, measured, dt) == [False, False]


@pytest.mark.parametrize('kwargs, match', [({'absolute_n': 0.0}, 'absolute_n'),
                                           ({'relative': math.nan}, 'relative'),
                                           ({'detect_samples': 0}, 'detect_samples'),
                                           ({'bandwidth_hz': -1.0}, 'bandwidth_hz')])
def test_invalid_settings_are_refused(kwargs, match):
    with pytest.raises(HealthError, match=match):
        ActuatorHealthMonitor(**kwargs)


def test_both_missing_at_once_is_a_common_cause_not_two_failures():
    """Lost commands or centred valves: both forces miss together; nothing is declared."""
    monitor = ActuatorHealthMonitor(detect_samples=5)
    for _ in range(100):
        assert monitor.update((200.0, -150.0), (0.0, 0.0), DT) == [False, False]
    for _ in range(5):  # then one alone misses: that one is declared
        monitor.update((200.0, -150.0), (200.0, 0.0), DT)
    assert monitor.failed == [False, True]


def test_misses_while_settling_after_a_restart_are_not_counted():
    """A step from rest the force loop follows slowly: ignored for settle_s, then counted."""
    monitor = ActuatorHealthMonitor(detect_samples=5, settle_s=0.099)
    for _ in range(49):  # 0.098 s of a dead actuator 2, within the settling time
        assert monitor.update((300.0, 300.0), (300.0, 0.0), DT) == [False, False]
    failed_at = next(k for k in range(20)
                     if monitor.update((300.0, 300.0), (300.0, 0.0), DT)[1])
    assert failed_at == 4 + 1  # the sample that ends the settling, then five misses
    monitor.clear()
    assert monitor.failed == [False, False]


def test_restart_and_a_gap_start_the_settling_again():
    monitor = ActuatorHealthMonitor(detect_samples=3, settle_s=0.05)
    for force in _lagged(100.0, 100):
        monitor.update((100.0, 100.0), (force, force), DT)
    monitor.restart()
    for _ in range(20):  # 40 ms < 50 ms
        assert monitor.update((100.0, 100.0), (100.0, 0.0), DT) == [False, False]
    monitor = ActuatorHealthMonitor(detect_samples=3, settle_s=0.05)
    for force in _lagged(100.0, 100):
        monitor.update((100.0, 100.0), (force, force), DT)
    assert monitor.update((100.0, 100.0), (100.0, 0.0), 0.06) == [False, False]  # a gap
    for _ in range(20):
        assert monitor.update((100.0, 100.0), (100.0, 0.0), DT) == [False, False]
    for _ in range(5):  # the last 10 ms of the settling
        assert monitor.update((100.0, 100.0), (100.0, 0.0), DT) == [False, False]
    for _ in range(3):
        monitor.update((100.0, 100.0), (100.0, 0.0), DT)
    assert monitor.failed == [False, True]
