"""Tests of the loop benchmark: the window arithmetic, the ratios, and one short real run."""

import json
import os
import statistics
import subprocess

import pytest
from ros_helpers import executable

from dualjoint_ros.tools import loop_benchmark
from dualjoint_ros.tools.benchmark import figures as benchmark_figures
from dualjoint_ros.tools.benchmark import report
from dualjoint_ros.tools.benchmark.figures import (
    combine_windows,
    LOCKSTEP_NOT_AVAILABLE,
    LOOP_FIGURES,
    ratio,
    ratios,
    settling,
)

RATE = 200.0
# The benchmark's block of domains: 215-232, clear of the 1-200 the other tests use and of
# Linux's ephemeral ports. The short run below needs 13 of them (2 rate runs per layout, 2
# lockstep pairs per layout, compute), so its base is one of 215-220.
DOMAIN_BASE = 215 + int(os.environ.get('ROS_DOMAIN_ID', '0')) % 6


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


def test_combine_windows_reports_the_worst_window():
    windows = [_window(0.0, 1.0, 1000.0, 0.999, 1, 0.2, 0.5, 0.9),
               _window(1.0, 2.0, 940.0, 0.85, 150, 0.3, 4.0, 9.0),
               _window(2.0, 3.0, 1000.0, 0.998, 2, 0.2, 0.6, 1.0)]
    figures = combine_windows(windows)
    assert figures['deadline_hit_rate_worst_window'] == 0.85
    assert figures['achieved_rate_worst_window_hz'] == 940.0
    assert figures['latency_p99_worst_window_ms'] == 4.0


def _run(hit_rates, p99=0.5, start_s=0.0):
    """Consecutive 1 s windows with these hit rates; the first is the one the loop closed in."""
    return [_window(start_s + i, start_s + i + 1, 1000.0, hits, 0, 0.2, p99, 1.0)
            for i, hits in enumerate(hit_rates)]


def test_settling_finds_the_start_up_transient():
    # The run: 28 %, 85 %, 97 % before settling at 99.8 %.
    observed = _run([0.1, 0.28, 0.85, 0.97, 0.998, 0.997, 0.999, 0.998, 0.996, 0.998])
    out = settling(observed, measured=observed[-5:])
    assert out['settle_s'] == pytest.approx(3.0)
    assert [round(hits, 3) for _, hits, _ in out['transient']] == [0.28, 0.85, 0.97]
    assert [t for t, _, _ in out['transient']] == pytest.approx([1.0, 2.0, 3.0])
    assert out['steady_hit_rate_floor'] == pytest.approx(
        0.998 - benchmark_figures.SETTLE_HIT_TOLERANCE)


def test_settling_is_zero_when_the_first_full_window_is_steady():
    observed = _run([0.4, 0.999, 0.998, 0.999, 0.999])
    out = settling(observed, measured=observed[1:])
    assert out['settle_s'] == 0.0 and out['transient'] == []


def test_settling_ignores_one_stall_after_the_start():
    # One disturbed window later on does not move the settling point: steady = 3 in a row.
    observed = _run([0.5, 0.99, 0.9, 0.999, 0.999, 0.999, 0.92, 0.999, 0.999, 0.999])
    assert settling(observed, measured=observed[3:])['settle_s'] == pytest.approx(2.0)


def test_settling_watches_latency_too():
    observed = _run([0.5] + [1.0] * 6)
    for window in observed[1:3]:
        window['latency_p99_ms'] = 5.0  # every sample in time, but slow: not yet steady
    out = settling(observed, measured=observed[3:])
    assert out['settle_s'] == pytest.approx(2.0) and len(out['transient']) == 2
    assert out['steady_p99_ceiling_ms'] == pytest.approx(benchmark_figures.SETTLE_P99_FACTOR * 0.5)


def test_settling_reports_none_when_never_steady():
    observed = _run([0.5, 0.6, 0.999, 0.7])
    observed[3]['latency_p99_ms'] = 10.0
    out = settling(observed, measured=observed[2:3])
    assert out['settle_s'] is None and len(out['transient']) == 3
    with pytest.raises(ValueError, match='observed and the measured'):
        settling([], observed)


def test_report_shows_settling_and_worst_window():
    figures = dict(combine_windows(_run([0.999, 0.85, 0.999])), startup_s=1.5,
                   **settling(_run([0.3, 0.9, 0.999, 0.999, 0.999]), _run([0.999] * 3)))
    config = {'rate_hz': 500.0, 'layout': 'composed', 'system': figures, 'baseline': figures,
              'ratio': ratios(figures, figures)}
    rows = report._startup_rows(config)
    assert rows[0][3:7] == ['1.5', '1 s', '90.0 %', '85.000 %']
    assert rows[-1][2] == '**ratio**' and rows[-1][6] == '1.0000x'
    line = report.summary(dict(figures, cpu_total_percent=50.0))
    assert 'worst window hits 85.000 %' in line and 'settled after 1 s' in line


def test_targets_are_judged_against_the_ring_of_the_same_run():
    def config(layout, rate, system, ring):
        return {'layout': layout, 'rate_hz': rate, 'system': system, 'baseline': ring}
    loaded = {'configurations': [
        # composed 1 kHz: 0.05 point below the ring (within 0.1), p99 above the ring's
        config('composed', 1000.0, {'deadline_hit_rate': 0.9945, 'latency_p99_ms': 0.6},
               {'deadline_hit_rate': 0.995, 'latency_p99_ms': 0.5}),
        # separate 500 Hz: CPU 1.2x, misses 1.4 % against 2 x 0.4 + 0.5 = 1.3 %
        config('separate', 500.0, {'cpu_total_percent': 120.0, 'deadline_hit_rate': 0.986},
               {'cpu_total_percent': 100.0, 'deadline_hit_rate': 0.996})],
        'lockstep': {'composed': {'system': 900.0, 'baseline': 1000.0, 'ratio': 0.9},
                     'separate': {'system': 800.0, 'baseline': 1000.0, 'ratio': 0.8}},
        'compute': {'sum_us': {'median': 70.0}, 'relay_sum_us': {'median': 36.0}}}
    verdicts = {row[0]: row[-1] for row in report.evaluate_targets(loaded)}
    assert verdicts == {
        'composed 1000 Hz deadline hits': 'met',
        'composed 1000 Hz latency p99': 'missed',
        'separate 500 Hz CPU': 'met',
        'separate 500 Hz deadline misses': 'missed',
        'separate 1000 Hz CPU': 'n/a',  # not measured in this run
        'separate 1000 Hz deadline misses': 'n/a',
        'lockstep composed cycles/s': 'missed',
        'lockstep separate cycles/s': 'met',
        'compute fusion + controller + allocator (median)': 'met'}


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
    assert out['deadline_hit_rate_worst_window'] is None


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


@pytest.mark.timeout(200)
def test_short_run_reports_every_figure(tmp_path):
    command = [executable('loop_benchmark'), '--rates', str(RATE), '--duration', '2',
               '--warmup', '1', '--lockstep-duration', '1', '--lockstep-pairs', '2',
               '--compute-iterations', '1000',
               '--output-dir', str(tmp_path),
               '--domain-id-base', str(DOMAIN_BASE)]
    env = dict(os.environ)
    env.pop('ROS_PYTHON_CHECK_FIELDS', None)
    result = subprocess.run(command, capture_output=True, text=True, timeout=190, env=env)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    report = json.loads((tmp_path / 'benchmark.json').read_text())

    machine = report['machine']
    assert machine['logical_cores'] >= 1 and machine['python'] and machine['rclpy']
    assert machine['cpu_model']
    assert [(c['rate_hz'], c['layout']) for c in report['configurations']] == [
        (RATE, 'separate'), (RATE, 'composed')]
    for config in report['configurations']:
        separate = config['layout'] == 'separate'
        _check_loop_figures(config['system'], benchmark_figures.SYSTEM_NODES if separate
                            else ('system',))
        _check_loop_figures(config['baseline'], benchmark_figures.RING_NODES if separate
                            else ('relay_ring',))
        for key in LOOP_FIGURES:
            assert config['ratio'][key] == pytest.approx(
                config['system'][key] / config['baseline'][key]), key
        for name, usage in config['ratio']['processes'].items():
            counterpart = benchmark_figures.COUNTERPART.get(name)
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

    available = report['settings']['lockstep_available']
    for layout in ('separate', 'composed'):
        entry = report['lockstep'][layout]
        assert len(entry['runs']) == 2
        for run in entry['runs']:
            assert run['baseline']['windows'] == 1
            assert run['baseline']['cycles_per_wall_second'] > 0.0
            if available:
                assert run['ratio'] == pytest.approx(
                    run['system']['cycles_per_wall_second']
                    / run['baseline']['cycles_per_wall_second'])
        assert entry['baseline'] == pytest.approx(statistics.median(
            run['baseline']['cycles_per_wall_second'] for run in entry['runs']))
        if available:
            assert entry['system'] == pytest.approx(statistics.median(
                run['system']['cycles_per_wall_second'] for run in entry['runs']))
            assert entry['ratio'] == pytest.approx(statistics.median(
                run['ratio'] for run in entry['runs']))
        else:
            assert entry['system'] == LOCKSTEP_NOT_AVAILABLE and entry['ratio'] is None
    # The pairs alternate: system first, then the ring first (the logs are kept per run).
    runs = [line.split(']')[1].split()[:2] for line in result.stdout.splitlines()
            if line.startswith('[lockstep ')]
    order = [subject for subject, layout in runs if layout == 'composed:']
    if available:
        assert order == ['system', 'baseline', 'baseline', 'system'], order

    markdown = (tmp_path / 'benchmark.md').read_text()
    assert '| 200 | composed | **ratio** |' in markdown
    assert machine['cpu_model'] in markdown and '## Per-sample compute' in markdown
    assert '## Start-up and worst 1 s window' in markdown
    for config in report['configurations']:
        for subject in ('system', 'baseline'):
            figures = config[subject]
            assert 0.0 <= figures['deadline_hit_rate_worst_window'] <= figures['deadline_hit_rate']
            assert figures['latency_p99_worst_window_ms'] >= figures['latency_p99_ms']
            assert figures['settle_s'] is None or figures['settle_s'] >= 0.0
            assert len(figures['startup_windows_raw']) >= 1
    assert 'relay_ring' in result.stdout  # the table is printed too


def test_bad_arguments_are_refused(capsys):
    with pytest.raises(SystemExit):
        loop_benchmark.parse_args(['--rates', '5'])
    assert '--rates must be in [10, 5000] Hz' in capsys.readouterr().err
    assert loop_benchmark.main(['--domain-id-base', '230', '--output-dir', '/nonexistent/x',
                                '--no-lockstep']) == 2
