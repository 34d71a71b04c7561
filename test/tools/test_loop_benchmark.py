"""Tests of the loop benchmark: the window arithmetic, the ratios, and one short real run."""

import json
import os
import subprocess

import pytest
from ros_helpers import executable

from dualjoint_ros.tools import loop_benchmark
from dualjoint_ros.tools.loop_benchmark import (
    combine_windows,
    LOCKSTEP_NOT_AVAILABLE,
    LOOP_FIGURES,
    ratio,
    ratios,
)

RATE = 200.0
# The benchmark's block of domains: 215-232, clear of the 1-200 the other tests use and of
# Linux's ephemeral ports; a run needs at most 9 of them.
DOMAIN_BASE = 215 + int(os.environ.get('ROS_DOMAIN_ID', '0')) % 9


def _window(start_s, end_s, rate, hit_rate, misses, p50, p99, peak):
    return {'start_ns': int(start_s * 1e9), 'end_ns': int(end_s * 1e9),
            'achieved_rate_hz': rate, 'deadline_hit_rate': hit_rate, 'deadline_misses': misses,
            'latency_p50_ms': p50, 'latency_p99_ms': p99, 'latency_max_ms': peak,
            'jitter_p50_ms': p50 / 10, 'jitter_p99_ms': p99 / 10, 'jitter_max_ms': peak / 10}


def test_combine_windows_weights_by_samples():
    # 1 s at 1000 Hz with 10 misses, then 0.5 s at 800 Hz (400 samples) with 40 misses.
    windows = [_window(0.0, 1.0, 1000.0, 0.99, 10, 0.2, 0.5, 0.9),
               _window(1.0, 1.5, 800.0, 0.9, 40, 0.4, 3.0, 20.0)]
    figures = combine_windows(windows)
    assert figures['samples'] == 1400
    assert figures['deadline_misses'] == 50
    assert figures['deadline_hit_rate'] == pytest.approx(1.0 - 50 / 1400)
    assert figures['achieved_rate_hz'] == pytest.approx(1400 / 1.5)
    assert figures['latency_p50_ms'] == pytest.approx((1000 * 0.2 + 400 * 0.4) / 1400)
    assert figures['latency_p99_ms'] == pytest.approx((1000 * 0.5 + 400 * 3.0) / 1400)
    assert figures['latency_max_ms'] == 20.0
    assert figures['latency_p99_worst_window_ms'] == 3.0
    assert figures['jitter_max_ms'] == pytest.approx(2.0)


def test_combine_windows_without_latency_reports_none():
    window = _window(0.0, 1.0, 100.0, 0.0, 100, 1.0, 1.0, 1.0)
    for key in ('latency_p50_ms', 'latency_p99_ms', 'latency_max_ms'):
        del window[key]
    figures = combine_windows([window])
    assert figures['latency_p50_ms'] is None and figures['deadline_hit_rate'] == 0.0
    with pytest.raises(ValueError, match='at least one window'):
        combine_windows([])


def test_ratio_refuses_missing_zero_and_text():
    assert ratio(3.0, 2.0) == 1.5
    assert ratio(1.0, 0.0) is None
    assert ratio(None, 1.0) is None
    assert ratio(LOCKSTEP_NOT_AVAILABLE, 10.0) is None
    assert ratio(True, 1.0) is None


def test_ratios_match_processes_to_their_ring_counterpart():
    system = {'latency_p50_ms': 0.6, 'processes': {
        'sensor_fusion': {'cpu_percent': 20.0, 'rss_mib': 80.0},
        'reference_generator': {'cpu_percent': 5.0, 'rss_mib': 70.0}}}
    baseline = {'latency_p50_ms': 0.3, 'processes': {
        'ring_relay_1': {'cpu_percent': 5.0, 'rss_mib': 64.0}}}
    out = ratios(system, baseline)
    assert out['latency_p50_ms'] == pytest.approx(2.0)
    assert out['deadline_hit_rate'] is None
    assert out['processes']['sensor_fusion'] == {'cpu_percent': 4.0, 'rss_mib': 1.25}
    assert out['processes']['reference_generator'] == {'cpu_percent': None, 'rss_mib': None}


def _check_loop_figures(figures, processes):
    assert 'error' not in figures, figures.get('error')
    for key in LOOP_FIGURES:
        assert isinstance(figures[key], float), key
    assert 0.0 <= figures['deadline_hit_rate'] <= 1.0
    assert 0.5 * RATE < figures['achieved_rate_hz'] < 1.1 * RATE
    for name in ('latency', 'jitter'):
        p50, p99, peak = (figures[f'{name}_{k}_ms'] for k in ('p50', 'p99', 'max'))
        assert 0.0 <= p50 <= p99 <= peak
    assert 0.0 < figures['latency_p50_ms'] < 1000.0 / RATE  # answered within the period
    assert set(figures['processes']) == set(processes)
    for usage in figures['processes'].values():
        assert 0.0 < usage['cpu_percent'] < 100.0 * os.cpu_count() + 5.0
        assert 10.0 < usage['rss_mib'] < 2000.0
    assert figures['cpu_total_percent'] == pytest.approx(
        sum(u['cpu_percent'] for u in figures['processes'].values()))
    assert figures['windows'] == 2


@pytest.mark.timeout(150)
def test_short_run_reports_every_figure(tmp_path):
    command = [executable('loop_benchmark'), '--rates', str(RATE), '--duration', '2',
               '--warmup', '1', '--lockstep-duration', '1', '--compute-iterations', '1000',
               '--output-dir', str(tmp_path),
               '--domain-id-base', str(DOMAIN_BASE)]
    env = dict(os.environ)
    env.pop('ROS_PYTHON_CHECK_FIELDS', None)
    result = subprocess.run(command, capture_output=True, text=True, timeout=140, env=env)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    report = json.loads((tmp_path / 'benchmark.json').read_text())

    machine = report['machine']
    assert machine['logical_cores'] >= 1 and machine['python'] and machine['rclpy']
    assert machine['cpu_model']
    assert [(c['rate_hz'], c['layout']) for c in report['configurations']] == [
        (RATE, 'separate'), (RATE, 'composed')]
    for config in report['configurations']:
        separate = config['layout'] == 'separate'
        _check_loop_figures(config['system'], loop_benchmark.SYSTEM_NODES if separate
                            else ('system',))
        _check_loop_figures(config['baseline'], loop_benchmark.RING_NODES if separate
                            else ('relay_ring',))
        for key in LOOP_FIGURES:
            assert config['ratio'][key] == pytest.approx(
                config['system'][key] / config['baseline'][key]), key
        for name, usage in config['ratio']['processes'].items():
            counterpart = loop_benchmark.COUNTERPART.get(name)
            if counterpart is None:
                assert usage['cpu_percent'] is None
                continue
            assert usage['cpu_percent'] == pytest.approx(
                config['system']['processes'][name]['cpu_percent']
                / config['baseline']['processes'][counterpart]['cpu_percent'])

    compute = report['compute']
    parts = ('fusion_us', 'controller_us', 'allocator_us')
    for key in (*parts, 'sum_us', 'relay_1_us', 'relay_2_us', 'relay_3_us', 'plant_tick_us',
                'plant_simulate_us'):
        assert 0.0 < compute[key]['median'] <= compute[key]['p99'], key
    # Each sum is timed around the three handlers: its mean is the sum of their means.
    assert compute['sum_us']['mean'] == pytest.approx(
        sum(compute[key]['mean'] for key in parts), rel=1e-9)
    assert compute['iterations'] == 1000

    for layout in ('separate', 'composed'):
        entry = report['lockstep'][layout]
        assert entry['baseline'] > 0.0
        assert entry['baseline_figures']['windows'] == 1
        if report['settings']['lockstep_available']:
            assert entry['system'] > 0.0
            assert entry['ratio'] == pytest.approx(entry['system'] / entry['baseline'])
        else:
            assert entry['system'] == LOCKSTEP_NOT_AVAILABLE and entry['ratio'] is None

    markdown = (tmp_path / 'benchmark.md').read_text()
    assert '| 200 | composed | **ratio** |' in markdown
    assert machine['cpu_model'] in markdown and '## Per-sample compute' in markdown
    assert 'relay_ring' in result.stdout  # the table is printed too


def test_bad_arguments_are_refused(capsys):
    with pytest.raises(SystemExit):
        loop_benchmark.parse_args(['--rates', '5'])
    assert '--rates must be in [10, 5000] Hz' in capsys.readouterr().err
    assert loop_benchmark.main(['--domain-id-base', '230', '--output-dir', '/nonexistent/x',
                                '--no-lockstep']) == 2
