"""Tests of the tracking metrics and small statistics (against numpy and closed forms)."""

import math

from hypothesis import given
from hypothesis import strategies as st
import numpy as np
import pytest

from dualjoint_ros.core.metrics import (
    LoopTiming,
    MetricsError,
    percentile,
    rms,
    settling_time,
    tracking_summary,
)

finite = st.floats(-1e6, 1e6, allow_nan=False)


@given(st.lists(finite, min_size=1, max_size=50), st.floats(0.0, 100.0))
def test_percentile_equals_numpy_linear(values, q):
    assert percentile(values, q) == pytest.approx(float(np.percentile(values, q)), rel=1e-9,
                                                  abs=1e-6)


def test_percentile_ends_and_middle():
    values = [3.0, 1.0, 2.0, 10.0]
    assert percentile(values, 0) == 1.0
    assert percentile(values, 100) == 10.0
    assert percentile(values, 50) == 2.5
    assert percentile([7.0], 99) == 7.0


@pytest.mark.parametrize('values, q, match', [
    ([], 50, 'empty'),
    ([1.0], -1, r'q must be a number in \[0, 100\]'),
    ([1.0], 100.5, r'q must be a number in \[0, 100\]'),
    ([1.0], math.nan, r'q must be a number in \[0, 100\]'),
])
def test_percentile_refuses_bad_input(values, q, match):
    with pytest.raises(MetricsError, match=match):
        percentile(values, q)


@given(st.lists(finite, max_size=50))
def test_rms_equals_numpy(values):
    expected = float(np.sqrt(np.mean(np.square(values)))) if values else 0.0
    assert rms(values) == pytest.approx(expected, rel=1e-12)


def test_rms_of_a_sine_is_amplitude_over_root_two():
    samples = [0.3 * math.sin(2.0 * math.pi * k / 1000) for k in range(1000)]
    assert rms(samples) == pytest.approx(0.3 / math.sqrt(2.0), rel=1e-12)


def test_settling_time_is_the_last_entry_into_the_band():
    times = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]
    assert settling_time(times, [0.5, 0.005, 0.02, 0.009, 0.001, 0.0], 0.01) == 0.3
    assert settling_time(times, [0.0] * 6, 0.01) == 0.0
    assert settling_time(times, [0.5, 0.0, 0.0, 0.0, 0.0, 0.02], 0.01) is None


def test_tracking_summary_figures():
    times = [0.002 * k for k in range(6)]
    errors = [0.02, -0.01, 0.003, -0.002, 0.001, 0.0]
    forces_1 = [100.0, 508.0, -510.0, 0.0, 10.0, 0.0]
    forces_2 = [-50.0, 0.0, 0.0, -507.5, 20.0, 0.0]
    summary = tracking_summary(times, errors, forces_1, forces_2, 510.0)
    assert summary['rms_error_rad'] == pytest.approx(
        math.sqrt(sum(e * e for e in errors) / 6), rel=1e-15)
    assert summary['max_error_rad'] == 0.02
    assert summary['p99_error_rad'] == pytest.approx(0.02 - 0.05 * (0.02 - 0.01))
    assert summary['settling_time_s'] == 0.002  # |-0.01| is inside the 0.01 band
    assert summary['peak_force_n'] == 510.0
    # 508 and 507.5 N are within 0.5 % of 510 N (>= 507.45 N): three saturated samples.
    assert summary['saturation_time_s'] == pytest.approx(3 * 0.002)
    assert summary['samples'] == 6


def test_tracking_summary_without_forces_or_with_one_sample():
    summary = tracking_summary([1.0], [-0.004])
    assert summary['peak_force_n'] == 0.0 and summary['saturation_time_s'] == 0.0
    assert summary['rms_error_rad'] == 0.004 and summary['settling_time_s'] == 1.0


@pytest.mark.parametrize('arguments, match', [
    (([], []), 'at least one sample'),
    (([0.0, 1.0], [0.0]), 'times and errors must have equal lengths'),
    (([0.0], [0.0], [1.0, 2.0], [1.0]), 'forces_1 and forces_2 must have equal lengths'),
])
def test_tracking_summary_refuses_inconsistent_data(arguments, match):
    with pytest.raises(MetricsError, match=match):
        tracking_summary(*arguments)


def test_metrics_error_is_a_value_error():
    assert issubclass(MetricsError, ValueError)


# --------------------------------------------------------------------------------------------
# Loop timing (the plant's and the relay ring's deadline, latency and jitter windows)


def test_loop_timing_window_counts_hits_misses_and_percentiles():
    timing = LoopTiming()
    for latency in (1e-3, 2e-3, 3e-3):
        timing.hit(latency)
    timing.miss()
    timing.tick(1e-4)
    timing.tick(3e-4)
    window = timing.window()
    assert set(window) == {'samples', 'deadline_hit_rate', 'deadline_misses', 'latency_p50_ms',
                           'latency_p99_ms', 'latency_max_ms', 'jitter_p50_ms',
                           'jitter_p99_ms', 'jitter_max_ms'}
    assert window['deadline_hit_rate'] == 0.75
    assert window['deadline_misses'] == 1
    assert window['latency_p50_ms'] == pytest.approx(2.0)
    assert window['latency_p99_ms'] == pytest.approx(2.0 + 0.98 * 1.0)
    assert window['latency_max_ms'] == pytest.approx(3.0)
    assert window['jitter_p50_ms'] == pytest.approx(0.2)
    assert window['jitter_p99_ms'] == pytest.approx(0.1 + 0.99 * 0.2)
    assert window['jitter_max_ms'] == pytest.approx(0.3)


def test_loop_timing_late_answer_is_a_miss_with_its_latency():
    timing = LoopTiming()
    timing.hit(1e-3)
    timing.miss()  # the next sample went out unanswered ...
    timing.late(4e-3)  # ... and its answer came 4 ms after it was sent
    window = timing.window()
    assert window['deadline_hit_rate'] == 0.5 and window['deadline_misses'] == 1
    assert window['latency_p50_ms'] == pytest.approx(2.5)
    assert window['latency_max_ms'] == pytest.approx(4.0)
    assert 'jitter_p50_ms' not in window  # no timer tick recorded


def test_loop_timing_window_starts_a_new_window():
    timing = LoopTiming()
    timing.hit(5e-3)
    timing.tick(2e-4)
    timing.window()
    assert timing.window() == {'samples': 0, 'deadline_hit_rate': 0.0, 'deadline_misses': 0}
    timing.miss()
    timing.miss()
    timing.hit(1e-3)
    window = timing.window()
    assert window['deadline_hit_rate'] == pytest.approx(1.0 / 3.0)
    assert window['deadline_misses'] == 2
    assert window['latency_max_ms'] == pytest.approx(1.0)  # the 5 ms of the last window gone
    assert (timing.hits, timing.misses, timing.latencies, timing.jitters) == (0, 0, [], [])


def test_loop_timing_matches_answers_to_samples_by_stamp():
    """A hit, a repeated answer, an unknown stamp, and an answer arriving a sample late."""
    timing = LoopTiming()
    timing.sample(1000)
    timing.sent_ns = 10_000_000
    assert timing.answer(1000, 10_600_000)  # 0.6 ms: a hit
    assert not timing.answer(1000, 10_700_000)  # a repeat: ignored
    timing.sample(2000)
    timing.sent_ns = 12_000_000
    assert not timing.answer(999, 12_100_000)  # no such sample: ignored
    timing.miss()  # the node sends the next sample with 2000 unanswered
    timing.sample(3000)
    timing.sent_ns = 14_000_000
    assert not timing.answer(2000, 14_500_000)  # 2.5 ms after it was sent: late
    assert not timing.answer(2000, 14_600_000)  # recorded once
    assert timing.answer(3000, 14_800_000)
    window = timing.window()
    assert window['deadline_hit_rate'] == pytest.approx(2.0 / 3.0)
    assert window['deadline_misses'] == 1
    assert window['latency_max_ms'] == pytest.approx(2.5)
    assert window['latency_p50_ms'] == pytest.approx(0.8)
