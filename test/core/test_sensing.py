"""Tests of redundant sensing (eqs. 3-5), velocity estimation and sensor fault monitoring."""

import math
import re

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from dualjoint_ros.core import sensing
from dualjoint_ros.core.errors import InputError
from dualjoint_ros.core.geometry import Geometry
from dualjoint_ros.core.sensing import (
    FilteredDifference,
    fused_velocity,
    FusionResult,
    MIN_MOMENT_ARM,
    SensingError,
    SensorFaultMonitor,
    velocity_from_length_rates,
)

GEOMETRY = Geometry()
PSI = GEOMETRY.psi
K, K_MAX = GEOMETRY.length_limits
FS = 500.0
DT = 1.0 / FS
LENGTH_NOISE = 1e-5
QUANTUM = 1e-6
RATE_NOISE = 1e-3


def sine(t):
    """Return the test trajectory gamma(t) = 0.785 + 0.3 sin(2 pi t) and its rate."""
    w = 2.0 * math.pi
    return 0.785 + 0.3 * np.sin(w * t), 0.3 * w * np.cos(w * t)


def noisy_lengths(gammas, rng):
    """Return (n, 2) lengths with the plant's noise (1e-5 m) and quantisation (1e-6 m)."""
    exact = np.array([GEOMETRY.lengths(g) for g in gammas])
    return np.round((exact + rng.normal(0.0, LENGTH_NOISE, exact.shape)) / QUANTUM) * QUANTUM


# ---------------------------------------------------------------- the paper's rule (eqs. 3-4)

def fused(rho_1, rho_2):
    """Return the FusionResult of one sample on a fresh monitor: the paper's rule alone."""
    return SensorFaultMonitor().update(rho_1, rho_2, GEOMETRY)


def _arccos(rho):
    lam, r = GEOMETRY.lam, GEOMETRY.r
    return math.acos(min(max((lam * lam + r * r - rho * rho) / (2 * lam * r), -1.0), 1.0))


def eq_3(rho_1):
    """Eq. (3), computed here independently: gamma from rho_1 on its principal branch."""
    return _arccos(rho_1)


def eq_4(rho_2):
    """Eq. (4), computed here independently: gamma from rho_2 on its principal branch."""
    return PSI - _arccos(rho_2)


@settings(max_examples=300, deadline=None)
@given(st.floats(PSI - math.pi + 0.01, math.pi - 0.01))
def test_round_trip_over_the_range_of_motion(gamma):
    rho_1, rho_2 = GEOMETRY.lengths(gamma)
    result = fused(rho_1, rho_2)
    assert abs(result.gamma - gamma) < 1e-9
    assert result.source == ('rho_1' if rho_1 > rho_2 else 'rho_2')


@settings(max_examples=200, deadline=None)
@given(st.floats(0.01, PSI - 0.01))
def test_both_equations_agree_inside_the_load_sharing_range(gamma):
    result = fused(*GEOMETRY.lengths(gamma))
    assert result.status_level == 'OK' and result.healthy_1 and result.healthy_2
    assert abs(result.gamma - gamma) < 1e-6
    assert result.disagreement < 2e-6


def test_outside_the_range_the_rule_takes_the_equation_that_sees_the_sign():
    gamma = -0.2  # eq. (3) cannot see the sign: it gives |gamma|
    rho_1, rho_2 = GEOMETRY.lengths(gamma)
    assert eq_3(rho_1) == pytest.approx(0.2, abs=1e-12)
    result = fused(rho_1, rho_2)
    assert result.gamma == pytest.approx(gamma, abs=1e-12)
    assert result.source == 'rho_2'
    assert result.disagreement < 1e-9  # the sign resolved, both sensors agree


def test_dead_centres_are_exact():
    assert fused(K, GEOMETRY.lengths(0.0)[1]).gamma == pytest.approx(0.0, abs=1e-7)
    assert fused(GEOMETRY.lengths(PSI)[0], K).gamma == pytest.approx(PSI, abs=1e-7)


def test_selection_rule_beats_each_equation_under_equal_noise():
    rng = np.random.default_rng(20240611)
    gammas = rng.uniform(math.radians(5.0), math.radians(85.0), 20000)
    exact = np.array([GEOMETRY.lengths(g) for g in gammas])
    noisy = exact + rng.normal(0.0, LENGTH_NOISE, exact.shape)
    errors = np.array([(fused(a, b).gamma, eq_3(a), eq_4(b)) for a, b in noisy])
    errors -= gammas[:, None]
    rms_rule, rms_3, rms_4 = np.sqrt(np.mean(errors ** 2, axis=0))
    print(f'\nangle RMS, noise 1e-5 m, gamma in (5, 85) deg: rule {rms_rule:.3e} rad, '
          f'eq. (3) only {rms_3:.3e} rad, eq. (4) only {rms_4:.3e} rad')
    assert rms_rule < rms_3
    assert rms_rule < rms_4
    # Both single equations suffer near their dead centres; the rule avoids both.
    assert rms_rule < 0.5 * min(rms_3, rms_4)


def branch_nearest(sensor, rho, near):
    """Return sensor's angle from rho on the sign branch nearest to near (independently)."""
    a = _arccos(min(max(rho, K), K_MAX))
    candidates = (a, -a) if sensor == 1 else (PSI - a, PSI + a)
    return min(candidates, key=lambda angle: abs(angle - near))


# ---------------------------------------------------------------- single-sensor fallback

def one_sensor_after(previous, sensor, rho):
    """Return the angle from sensor's rho alone, after a healthy sample at previous (rad)."""
    monitor = SensorFaultMonitor()
    monitor.update(*GEOMETRY.lengths(previous), GEOMETRY)
    result = monitor.update(rho if sensor == 1 else math.nan, rho if sensor == 2 else math.nan,
                            GEOMETRY)
    assert result.status_level == 'WARN' and result.source == f'rho_{sensor}', result
    return result.gamma


@pytest.mark.parametrize('gamma, previous', [
    (-0.03, -0.02), (0.03, 0.02), (-0.3, -0.29), (0.5, 0.49), (1.2, 1.21)])
def test_sensor_1_alone_resolves_the_sign_from_the_previous_angle(gamma, previous):
    rho_1 = GEOMETRY.lengths(gamma)[0]
    assert one_sensor_after(previous, 1, rho_1) == pytest.approx(gamma, abs=1e-9)
    # The other branch is returned when the history points to it.
    assert one_sensor_after(-previous, 1, rho_1) == pytest.approx(-gamma, abs=1e-9)


@pytest.mark.parametrize('gamma, previous', [
    (PSI + 0.03, PSI + 0.02), (PSI - 0.03, PSI - 0.02), (0.3, 0.31), (PSI + 0.4, PSI + 0.39)])
def test_sensor_2_alone_resolves_the_sign_from_the_previous_angle(gamma, previous):
    rho_2 = GEOMETRY.lengths(gamma)[1]
    assert one_sensor_after(previous, 2, rho_2) == pytest.approx(gamma, abs=1e-9)
    assert one_sensor_after(2 * PSI - previous, 2, rho_2) == pytest.approx(
        2 * PSI - gamma, abs=1e-9)


# ---------------------------------------------------------------- unusable lengths, named

@pytest.mark.parametrize('rho_1, rho_2, pattern', [
    (math.nan, 0.22, r'rho_1 non-finite \(nan\)'),
    (0.22, math.inf, r'rho_2 non-finite \(inf\)'),
    (0.22, -math.inf, r'rho_2 non-finite \(-inf\)'),
    (0.3002, 0.22, r'rho_1 = 0.3002 m is too long: above the allowed range \[0.2, 0.3\] m'),
    (0.22, 0.1998, r'rho_2 = 0.1998 m is too short: below the allowed range \[0.2, 0.3\] m'),
    ('abc', 0.22, r'rho_1 non-finite \(nan\)'),  # not a number: read as NaN, a dropout
    (0.22, 0.4, r'rho_2 = 0.4 m is too long'),
])
def test_unusable_lengths_are_named_with_the_value_and_range(rho_1, rho_2, pattern):
    result = fused(rho_1, rho_2)
    assert result.status_level == 'WARN', result  # the other sensor carries on alone
    assert re.search(pattern, result.reason), result.reason


def test_lengths_within_the_tolerance_are_clamped():
    inside = 0.9 * sensing.LENGTH_TOLERANCE
    result = fused(K - inside, GEOMETRY.lengths(0.0)[1])
    assert result.status_level == 'OK' and result.gamma == pytest.approx(0.0, abs=1e-7)
    result = fused(K_MAX + inside, GEOMETRY.lengths(math.pi)[1])
    assert result.status_level == 'OK' and result.gamma == pytest.approx(math.pi, abs=1e-12)


# ---------------------------------------------------------------- velocity

def test_length_rates_exact_for_consistent_rates():
    for gamma in (0.1, 0.785, 1.4, -0.3):
        j_1, j_2 = GEOMETRY.jacobian(gamma)
        assert velocity_from_length_rates(j_1, j_2, 1.7 * j_1, 1.7 * j_2) == pytest.approx(
            1.7, rel=1e-12)


def test_length_rates_is_the_least_squares_solution():
    rng = np.random.default_rng(7)
    for _ in range(50):
        j = rng.normal(0.0, 0.05, 2)
        rates = rng.normal(0.0, 0.1, 2)
        expected = np.linalg.lstsq(j.reshape(2, 1), rates, rcond=None)[0][0]
        assert velocity_from_length_rates(j[0], j[1], rates[0], rates[1]) == pytest.approx(
            expected, rel=1e-10, abs=1e-14)


def test_length_rates_errors():
    with pytest.raises(SensingError, match=r'\|J\|\^2'):
        velocity_from_length_rates(0.0, 0.0, 0.1, 0.1)
    with pytest.raises(SensingError, match='finite inputs'):
        velocity_from_length_rates(0.03, -0.04, math.nan, 0.1)


def test_rates_too_large_for_a_finite_velocity_are_bad_input_not_a_defect():
    huge = 1.7976931348623157e308  # finite, as a malformed message may carry
    with pytest.raises(InputError, match='finite inputs'):
        velocity_from_length_rates(0.0, -0.049, 0.0, huge)
    one_healthy = FusionResult(0.8, 0.0, True, False, 'none', 'WARN', '')
    with pytest.raises(InputError, match='no finite joint velocity'):
        fused_velocity(one_healthy, 1e-2, -0.05, huge, 0.0, 0.0)


def test_filtered_difference_matches_the_first_order_closed_form():
    cutoff, rate = 20.0, 0.7
    filt = FilteredDifference(cutoff)
    assert filt.update(0.3, DT) == 0.0  # first sample only initialises
    for n in range(1, 200):
        value = filt.update(0.3 + rate * n * DT, DT)
        assert value == pytest.approx(rate * (1.0 - math.exp(-2 * math.pi * cutoff * n * DT)),
                                      rel=1e-9)


def test_filtered_difference_bad_steps_do_not_corrupt_state():
    filt = FilteredDifference(50.0)
    for n in range(0, 100):
        last = filt.update(0.5 * n * DT, DT)
    for gamma, dt in ((1.0, 0.0), (1.0, -DT), (1.0, math.nan), (math.nan, DT), (math.inf, DT)):
        assert filt.update(gamma, dt) == last
    # The sequence continues as though the bad samples never happened.
    assert filt.update(0.5 * 100 * DT, DT) == pytest.approx(0.5, rel=1e-6)
    filt.reset()
    assert filt.update(2.0, DT) == 0.0  # only initialises again


@pytest.mark.parametrize('cutoff', [0.0, -1.0, math.nan, math.inf, True, '10'])
def test_filtered_difference_validates_cutoff(cutoff):
    with pytest.raises(SensingError, match='cutoff_hz'):
        FilteredDifference(cutoff)


def test_velocity_methods_under_plant_noise():
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 3.0, DT)
    gamma, gamma_dot = sine(t)
    lengths = noisy_lengths(gamma, rng)
    exact_j = np.array([GEOMETRY.jacobian(g) for g in gamma])
    rates = exact_j * gamma_dot[:, None] + rng.normal(0.0, RATE_NOISE, exact_j.shape)
    estimated = np.array([fused(a, b).gamma for a, b in lengths])
    settled = t >= 0.5
    least_squares = np.array([
        velocity_from_length_rates(*GEOMETRY.jacobian(g), a, b)
        for g, (a, b) in zip(estimated, rates, strict=True)])
    rms_ls = math.sqrt(np.mean((least_squares - gamma_dot)[settled] ** 2))
    rms_fd = {}
    for cutoff in (10.0, 20.0, 30.0, 40.0, 60.0):
        filt = FilteredDifference(cutoff)
        velocity = np.array([filt.update(g, DT) for g in estimated])
        rms_fd[cutoff] = math.sqrt(np.mean((velocity - gamma_dot)[settled] ** 2))
    print(f'\nvelocity RMS at 500 Hz: length rates (eq. 5 LS) {rms_ls:.4f} rad/s; filtered '
          'difference ' + ', '.join(f'{c:g} Hz {v:.4f}' for c, v in rms_fd.items()))
    best_cutoff = min(rms_fd, key=rms_fd.get)
    winner = 'length_rates' if rms_ls < rms_fd[best_cutoff] else 'filtered_difference'
    assert winner == 'length_rates'
    assert sensing.DEFAULT_VELOCITY_METHOD == winner
    assert sensing.DEFAULT_VELOCITY_METHOD in sensing.VELOCITY_METHODS
    assert rms_fd[sensing.DEFAULT_VELOCITY_CUTOFF_HZ] <= 1.05 * rms_fd[best_cutoff]


# ---------------------------------------------------------------- SensorFaultMonitor

def run_monitor(lengths, monitor=None):
    monitor = monitor or SensorFaultMonitor()
    return [monitor.update(a, b, GEOMETRY) for a, b in lengths]


def first_run_start(mask, run):
    """Return the first index starting ``run`` consecutive True values in mask."""
    count = 0
    for i, value in enumerate(mask):
        count = count + 1 if value else 0
        if count == run:
            return i - run + 1
    raise AssertionError('no such run')


def trajectory(seconds=2.0, seed=0):
    t = np.arange(0.0, seconds, DT)
    gamma, _ = sine(t)
    return t, gamma, noisy_lengths(gamma, np.random.default_rng(seed))


def detection_index(results, sensor):
    healthy = 'healthy_%d' % sensor
    return next(i for i, r in enumerate(results) if not getattr(r, healthy))


def test_no_false_alarm_on_healthy_noisy_sensors():
    _, gamma, lengths = trajectory(4.0)
    results = run_monitor(lengths)
    assert all(r.status_level == 'OK' and r.healthy_1 and r.healthy_2 for r in results)
    errors = [abs(r.gamma - g) for r, g in zip(results, gamma, strict=True)]
    worst = max(r.disagreement for r in results)
    print(f'\nhealthy: max angle error {max(errors):.2e} rad, max disagreement {worst:.2e} rad')
    assert max(errors) < 2e-3
    assert worst < 0.25 * 0.02


@pytest.mark.parametrize('centre', [0.0, PSI])
def test_no_false_alarm_across_a_dead_centre(centre):
    t = np.arange(0.0, 2.0, DT)
    gamma = centre + 0.4 * np.sin(2 * math.pi * t)  # through the dead centre and beyond
    lengths = noisy_lengths(gamma, np.random.default_rng(3))
    results = run_monitor(lengths)
    assert all(r.status_level == 'OK' for r in results)
    assert max(abs(r.gamma - g) for r, g in zip(results, gamma, strict=True)) < 2e-3
    # Without the sensitivity floor the ill-conditioned sensor's noise trips the check.
    unguarded = run_monitor(lengths, SensorFaultMonitor(min_sensitivity=0.0))
    assert any(r.status_level != 'OK' for r in unguarded)


@pytest.mark.parametrize('sensor', [1, 2])
@pytest.mark.parametrize('t_fault', [0.1, 0.6])  # sensor 1 selected at 0.1 s, sensor 2 at 0.6
def test_bias_is_detected_attributed_and_bounded(sensor, t_fault):
    t, gamma, lengths = trajectory()
    k0 = int(round(t_fault * FS))
    j = GEOMETRY.jacobian(gamma[k0])[sensor - 1]
    lengths[k0:, sensor - 1] += 0.05 * j  # angle from this sensor shifted by +0.05 rad
    results = run_monitor(lengths)
    assert all(r.status_level == 'OK' for r in results[:k0])
    assert all(r.status_level == 'WARN' and r.healthy_1 and r.healthy_2
               for r in results[k0:k0 + 4])
    assert detection_index(results, sensor) == k0 + 4
    other = 3 - sensor
    detected = results[k0 + 4]
    assert getattr(detected, 'healthy_%d' % other)
    assert detected.source == 'rho_%d' % other
    match = re.fullmatch(
        rf'rho_{sensor} disagrees with rho_{other} by (0\.\d{{3}}) rad > 0\.02 for 5 samples; '
        rf'rho_{sensor} off prediction by (0\.\d{{3}}) rad; angle from rho_{other} alone',
        detected.reason)
    assert match, detected.reason
    # 0.05 rad at the onset; the length bias maps to a slightly different angle 4 samples on.
    assert float(match.group(1)) == pytest.approx(0.05, abs=0.005)
    assert float(match.group(2)) == pytest.approx(0.05, abs=0.005)
    after = results[k0 + 4:]
    assert all(r.status_level == 'WARN' and not getattr(r, 'healthy_%d' % sensor)
               for r in after)
    worst = max(abs(r.gamma - g) for r, g in zip(after, gamma[k0 + 4:], strict=True))
    print(f'\nbias on rho_{sensor} at {t_fault} s: angle error while faulty {worst:.2e} rad')
    assert worst < 3e-3


@pytest.mark.parametrize('sensor', [1, 2])
@pytest.mark.parametrize('t_fault', [0.1, 0.6])
def test_stuck_sensor_is_detected_and_attributed(sensor, t_fault):
    t, gamma, lengths = trajectory()
    k0 = int(round(t_fault * FS))
    lengths[k0:, sensor - 1] = lengths[k0, sensor - 1]
    results = run_monitor(lengths)
    # Independent disagreement: each sensor's angle on its branch nearest the true angle.
    truth = [abs(branch_nearest(1, a, g) - branch_nearest(2, b, g)) > 0.02
             for (a, b), g in zip(lengths, gamma, strict=True)]
    onset = first_run_start(truth, 5)
    assert onset > k0
    assert detection_index(results, sensor) == onset + 4
    assert getattr(results[onset + 4], 'healthy_%d' % (3 - sensor))
    assert 'frozen at' in results[onset + 4].reason
    after = results[onset + 4:]
    worst = max(abs(r.gamma - g) for r, g in zip(after, gamma[onset + 4:], strict=True))
    print(f'\nrho_{sensor} stuck at {t_fault} s: detected {onset + 4 - k0} samples after '
          f'sticking, angle error while faulty {worst:.2e} rad')
    assert worst < 3e-3


def rates_of(gamma, rng):
    """Return (n, 2) rate readings j_i gamma_dot with the plant's rate noise (1e-3 m/s)."""
    t = np.arange(len(gamma)) * DT
    _, gamma_dot = sine(t)
    exact = np.array([GEOMETRY.jacobian(g) for g in gamma]) * gamma_dot[:, None]
    return exact + rng.normal(0.0, RATE_NOISE, exact.shape)


def run_monitor_with_rates(lengths, rates, monitor=None):
    monitor = monitor or SensorFaultMonitor()
    return [monitor.update(a, b, GEOMETRY, a_dot, b_dot, DT if k else 0.0)
            for k, ((a, b), (a_dot, b_dot)) in enumerate(zip(lengths, rates, strict=True))]


def selected_and_fast(gamma, sensor, start):
    """Return the first sample from start where sensor is the rule's choice and moving fast."""
    t = np.arange(len(gamma)) * DT
    _, gamma_dot = sine(t)
    for k in range(start, len(gamma)):
        selected = gamma[k] > PSI / 2 + 0.1 if sensor == 1 else gamma[k] < PSI / 2 - 0.1
        if selected and abs(gamma_dot[k]) > 1.0:
            return k
    raise AssertionError('never selected while moving fast')


def test_rate_track_raises_no_false_alarm_on_healthy_sensors():
    _, gamma, lengths = trajectory(4.0)
    results = run_monitor_with_rates(lengths, rates_of(gamma, np.random.default_rng(1)))
    assert all(r.status_level == 'OK' and r.healthy_1 and r.healthy_2 for r in results)


@pytest.mark.parametrize('sensor', [1, 2])
@pytest.mark.parametrize('seed', range(8))
def test_noisy_selected_sensor_is_isolated_by_its_own_rate(sensor, seed):
    """5e-3 m of noise on the selected sensor: blamed on it, never on both or the other."""
    _, gamma, lengths = trajectory(2.0, seed)
    rng = np.random.default_rng(100 + seed)
    k0 = selected_and_fast(gamma, sensor, 100)
    lengths[k0:, sensor - 1] += rng.normal(0.0, 5e-3, len(lengths) - k0)
    results = run_monitor_with_rates(lengths, rates_of(gamma, rng))
    detected = detection_index(results, sensor)
    other = 3 - sensor
    assert k0 <= detected <= k0 + 40
    assert getattr(results[detected], 'healthy_%d' % other), results[detected].reason
    assert f'rho_{sensor} departs from its own rate' in results[detected].reason
    after = results[detected:]
    assert all(r.status_level == 'WARN' and r.source == f'rho_{other}' for r in after)
    worst = max(abs(r.gamma - g) for r, g in zip(after, gamma[detected:], strict=True))
    assert worst < 3e-3


@pytest.mark.parametrize('sensor', [1, 2])
def test_lagging_selected_sensor_is_isolated_by_its_own_rate(sensor):
    """A 0.1 s first-order lag on the selected sensor while the joint moves fast."""
    _, gamma, lengths = trajectory(2.0)
    k0 = selected_and_fast(gamma, sensor, 100)
    blend = 1.0 - math.exp(-DT / 0.1)
    lagged = lengths[k0, sensor - 1]
    for k in range(k0, len(lengths)):
        lagged += blend * (lengths[k, sensor - 1] - lagged)
        lengths[k, sensor - 1] = lagged
    rates = rates_of(gamma, np.random.default_rng(2))
    results = run_monitor_with_rates(lengths, rates)
    detected = detection_index(results, sensor)
    assert getattr(results[detected], 'healthy_%d' % (3 - sensor)), results[detected].reason
    assert f'rho_{sensor} departs from its own rate' in results[detected].reason
    print(f'\nlag on selected rho_{sensor}: isolated {detected - k0} samples after its onset')
    # Without rate readings the fused history follows the selected, lagging sensor and the
    # healthy one is blamed (the limit the rate check removes), at the same sample.
    blind = run_monitor(lengths)
    assert not getattr(blind[detected], 'healthy_%d' % (3 - sensor))
    assert 'off prediction' in blind[detected].reason


@pytest.mark.parametrize('sensor', [1, 2])
def test_dropout_switches_at_once_and_recovers_with_hysteresis(sensor):
    t, gamma, lengths = trajectory()
    k0, k1 = 200, 300
    lengths[k0:k1, sensor - 1] = math.nan
    k_glitch = k1 + 30  # one bad sample inside the recovery window restarts it
    lengths[k_glitch, sensor - 1] += 0.05 * GEOMETRY.jacobian(gamma[k_glitch])[sensor - 1]
    results = run_monitor(lengths)
    healthy = 'healthy_%d' % sensor
    assert all(getattr(r, healthy) for r in results[:k0])
    assert not getattr(results[k0], healthy)
    assert results[k0].reason.startswith(f'rho_{sensor} non-finite (nan)')
    assert results[k0].disagreement == math.inf
    assert results[k0].source == 'rho_%d' % (3 - sensor)
    recovered = next(i for i in range(k0, len(results)) if getattr(results[i], healthy))
    assert recovered == k_glitch + 50  # 50 clean samples after the glitch
    assert results[recovered].status_level == 'OK'
    assert 'recovered' in results[recovered].reason
    assert all(r.status_level == 'OK' for r in results[recovered:])
    worst = max(abs(r.gamma - g) for r, g in zip(results, gamma, strict=True))
    print(f'\nrho_{sensor} dropout: max angle error over the run {worst:.2e} rad')
    assert worst < 3e-3


def test_out_of_range_reading_is_a_fault_at_once():
    _, _, lengths = trajectory(0.5)
    lengths[100, 0] = 0.35
    results = run_monitor(lengths)
    assert not results[100].healthy_1 and results[100].healthy_2
    assert results[100].reason.startswith('rho_1 = 0.35 m is too long')


def test_both_non_finite_is_error_then_recovers():
    _, gamma, lengths = trajectory(1.0)
    lengths[100:110] = math.nan
    results = run_monitor(lengths)
    assert all(r.status_level == 'ERROR' and r.gamma is None for r in results[100:159])
    assert 'rho_1 non-finite (nan); ' in results[100].reason
    assert 'rho_2 non-finite (nan)' in results[100].reason
    assert results[159].status_level == 'OK'
    assert abs(results[159].gamma - gamma[159]) < 2e-3


def test_both_off_prediction_is_error():
    _, gamma, lengths = trajectory(1.0)
    k0 = 150
    j_1, j_2 = GEOMETRY.jacobian(gamma[k0])
    lengths[k0:, 0] += 0.05 * j_1
    lengths[k0:, 1] -= 0.05 * j_2
    results = run_monitor(lengths)
    assert results[k0 + 3].status_level == 'WARN'
    assert results[k0 + 4].status_level == 'ERROR'
    assert results[k0 + 4].gamma is None
    assert 'both off prediction' in results[k0 + 4].reason
    assert all(r.status_level == 'ERROR' for r in results[k0 + 4:])


def test_healthy_sensor_failing_while_other_is_faulty_is_error():
    _, _, lengths = trajectory(1.0)
    lengths[100:, 1] = math.nan
    lengths[200:, 0] = math.inf
    results = run_monitor(lengths)
    assert results[199].status_level == 'WARN' and results[199].gamma is not None
    assert results[200].status_level == 'ERROR' and results[200].gamma is None
    assert results[200].reason.startswith('rho_1 non-finite (inf)')
    assert 'rho_2 non-finite (nan)' in results[200].reason


def test_fault_without_history_is_error():
    _, gamma, lengths = trajectory(0.2)
    lengths[:, 0] += 0.05 * GEOMETRY.jacobian(gamma[0])[0]
    results = run_monitor(lengths)
    assert results[4].status_level == 'ERROR'
    assert 'no history' in results[4].reason


def test_update_never_raises_on_garbage():
    monitor = SensorFaultMonitor()
    for rho_1, rho_2 in ((None, 0.22), ('x', 'y'), (math.nan, math.inf), (1e308, -1e308)):
        result = monitor.update(rho_1, rho_2, GEOMETRY)
        assert result.gamma is None or math.isfinite(result.gamma)
    result = SensorFaultMonitor().update(0.22, 0.22, None)
    assert result.status_level == 'ERROR' and 'geometry' in result.reason


@pytest.mark.parametrize('kwargs, pattern', [
    ({'disagreement_threshold': 0.0}, 'disagreement_threshold'),
    ({'disagreement_threshold': math.nan}, 'disagreement_threshold'),
    ({'disagreement_threshold': True}, 'disagreement_threshold'),
    ({'detect_samples': 0}, 'detect_samples must be an integer >= 1'),
    ({'detect_samples': 2.5}, 'detect_samples'),
    ({'recover_samples': False}, 'recover_samples'),
    ({'recover_samples': -3}, 'recover_samples must be an integer >= 1'),
    ({'min_sensitivity': -1e-3}, 'min_sensitivity must be >= 0 m/rad'),
    ({'min_sensitivity': math.inf}, 'min_sensitivity'),
])
def test_monitor_validates_parameters(kwargs, pattern):
    with pytest.raises(SensingError, match=pattern):
        SensorFaultMonitor(**kwargs)


def test_fused_velocity_follows_the_fusion_rules():
    both = FusionResult(0.8, 0.0, True, True, 'rho_1', 'OK', '')
    only_1 = FusionResult(0.8, math.inf, True, False, 'rho_1', 'WARN', '')
    only_2 = FusionResult(0.8, math.inf, False, True, 'rho_2', 'WARN', '')
    j_1, j_2 = 0.03, -0.02
    gamma_dot = 0.7
    rho_dot = (j_1 * gamma_dot + 1e-4, j_2 * gamma_dot - 2e-4)
    # Least squares of eq. (5): (J^T J)^-1 J^T rho_dot.
    expected = (j_1 * rho_dot[0] + j_2 * rho_dot[1]) / (j_1 ** 2 + j_2 ** 2)
    assert fused_velocity(both, j_1, j_2, *rho_dot, 9.0) == pytest.approx(expected, rel=1e-15)
    assert fused_velocity(only_1, j_1, j_2, *rho_dot, 9.0) == rho_dot[0] / j_1
    assert fused_velocity(only_2, j_1, j_2, *rho_dot, 9.0) == rho_dot[1] / j_2
    assert fused_velocity(only_1, 0.5 * MIN_MOMENT_ARM, j_2, *rho_dot, 9.0) == 9.0
    assert fused_velocity(both, j_1, j_2, *rho_dot, 9.0, 'filtered_difference') == 9.0
