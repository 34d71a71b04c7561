"""
The figures of the loop benchmark and the arithmetic on them, no ROS.

A configuration (rate, layout) is measured twice, the system and the bare relay ring
(``baseline``); each reports 1 s windows of the plant's (or ring source's) /diagnostics.
``combine_windows`` turns the measured windows into the run's figures (means and worst
window), ``settling`` reads the windows from the loop closing on to tell how long the start-up
transient lasted, ``ratios`` divides the system's figures by the baseline's.
"""

from dualjoint_ros.core.metrics import percentile

__all__ = ['BenchmarkError', 'combine_windows', 'ratio', 'ratios', 'settling']

LAYOUTS = ('separate', 'composed')
SUBJECTS = ('system', 'baseline')
SYSTEM_NODES = ('hydraulic_plant', 'sensor_fusion', 'joint_controller', 'force_allocator',
                'reference_generator')
RING_NODES = ('ring_source', 'ring_relay_1', 'ring_relay_2', 'ring_relay_3')
SOURCE_NODE = {'system': 'hydraulic_plant', 'baseline': 'ring_source'}
# Process of the system -> the process of the ring in its place (per-process ratios).
COUNTERPART = {'hydraulic_plant': 'ring_source', 'sensor_fusion': 'ring_relay_1',
               'joint_controller': 'ring_relay_2', 'force_allocator': 'ring_relay_3',
               'system': 'relay_ring'}
LOOP_FIGURES = ('deadline_hit_rate', 'achieved_rate_hz', 'latency_p50_ms', 'latency_p99_ms',
                'latency_max_ms', 'jitter_p50_ms', 'jitter_p99_ms', 'jitter_max_ms',
                'cpu_total_percent', 'cpu_max_percent', 'rss_total_mib')
# The worst 1 s window's figures, also given as ratios to the baseline's.
WORST_WINDOW_FIGURES = ('deadline_hit_rate_worst_window', 'latency_p99_worst_window_ms',
                        'achieved_rate_worst_window_hz')
PERCENTILE_KEYS = ('p50', 'p99', 'max')
LOCKSTEP_NOT_AVAILABLE = 'n/a (lockstep not available)'
BUSY_OTHER_CPU = 25.0  # % of one core used by other processes: the figures are disturbed
# Steady timing after the loop closed: SETTLE_WINDOWS windows in a row, each with a deadline hit
# rate at most SETTLE_HIT_TOLERANCE below the median measured window's and a p99 latency at
# most SETTLE_P99_FACTOR times the median measured window's.
SETTLE_WINDOWS = 3
SETTLE_HIT_TOLERANCE = 0.01
SETTLE_P99_FACTOR = 2.0


class BenchmarkError(RuntimeError):
    """A configuration could not be measured (a process died, the loop never closed, ...)."""


def combine_windows(windows):
    """
    Combine 1 s diagnostic windows of a plant-like node into the figures of the whole run.

    Each window is a dict with ``start_ns`` and ``end_ns`` (node clock) and the plant's keys.
    Samples per window = achieved_rate_hz * window length (the node's own cycle count); the
    hit rate and achieved rate are exact over all windows; p50 and p99 are the sample-weighted
    means of the windows' percentiles (the pooled samples are not published; the median and
    the worst window's p99 are given as well); max is the largest window maximum.  The worst
    1 s window: the lowest hit rate and achieved rate of any window, and the highest p99.
    """
    if not windows:
        raise ValueError('combine_windows needs at least one window')
    counts = [max(w['achieved_rate_hz'], 0.0) * (w['end_ns'] - w['start_ns']) * 1e-9
              for w in windows]
    samples = sum(counts)
    elapsed = sum((w['end_ns'] - w['start_ns']) * 1e-9 for w in windows)
    figures = {
        'windows': len(windows),
        'samples': int(round(samples)),
        'deadline_misses': int(sum(w.get('deadline_misses', 0.0) for w in windows)),
        'deadline_hit_rate': (min(max(sum(c * w['deadline_hit_rate'] for c, w in zip(
            counts, windows)) / samples, 0.0), 1.0) if samples > 0 else 0.0),
        'achieved_rate_hz': samples / elapsed if elapsed > 0 else 0.0,
        'deadline_hit_rate_worst_window': min(w['deadline_hit_rate'] for w in windows),
        'achieved_rate_worst_window_hz': min(w['achieved_rate_hz'] for w in windows),
    }
    for name in ('latency', 'jitter'):
        rows = [(c, w) for c, w in zip(counts, windows) if f'{name}_p50_ms' in w]
        weight = sum(c for c, _ in rows)
        if not rows or weight <= 0:
            for key in PERCENTILE_KEYS:
                figures[f'{name}_{key}_ms'] = None
            continue
        for key in ('p50', 'p99'):
            figures[f'{name}_{key}_ms'] = sum(c * w[f'{name}_{key}_ms'] for c, w in rows) / weight
        figures[f'{name}_max_ms'] = max(w[f'{name}_max_ms'] for _, w in rows)
        p99s = [w[f'{name}_p99_ms'] for _, w in rows]
        figures[f'{name}_p99_median_window_ms'] = percentile(p99s, 50)
        figures[f'{name}_p99_worst_window_ms'] = max(p99s)
    return figures


def _steady(window, hit_floor, p99_ceiling):
    """Return True if a window's timing is steady: hit rate and p99 within their bounds."""
    if window.get('deadline_hit_rate', 0.0) < hit_floor:
        return False
    p99 = window.get('latency_p99_ms')
    return p99_ceiling is None or (p99 is not None and p99 <= p99_ceiling)


def settling(observed, measured):
    """
    Return how long the timing took to settle after the loop closed, from 1 s windows.

    ``observed``: every window from the one in which the loop closed (its first answers,
    index 0) to the last one taken, each with ``end_ns``, ``deadline_hit_rate`` and
    ``latency_p99_ms`` where answers came; ``measured``: the windows the figures are made
    of (the steady state the start is compared with).  A window is steady when its hit rate
    is at most SETTLE_HIT_TOLERANCE below the median measured window's and its p99 at most
    SETTLE_P99_FACTOR times the median measured window's; the timing has settled at the
    first of SETTLE_WINDOWS steady windows in a row (or of the steady windows up to the last
    one, if fewer remain).  Returns ``settle_s``: the time from the end of the closing window
    to the start of that window (0.0 when the first full window is already steady; 1 s
    resolution), or None when the timing never settled within ``observed``; and
    ``transient``: the windows before it, each as (s after the loop closed, hit rate,
    p99 ms or None).
    """
    if not observed or not measured:
        raise ValueError('settling needs the observed and the measured windows')
    hit_floor = percentile([w['deadline_hit_rate'] for w in measured], 50) \
        - SETTLE_HIT_TOLERANCE
    p99s = [w['latency_p99_ms'] for w in measured if w.get('latency_p99_ms') is not None]
    p99_ceiling = SETTLE_P99_FACTOR * percentile(p99s, 50) if p99s else None
    closed_ns = observed[0]['end_ns']
    steady = [_steady(w, hit_floor, p99_ceiling) for w in observed]
    settle_s, first = None, len(observed)
    for index in range(1, len(observed)):
        if all(steady[index:index + SETTLE_WINDOWS]):
            settle_s, first = (observed[index - 1]['end_ns'] - closed_ns) * 1e-9, index
            break
    transient = [((w['end_ns'] - closed_ns) * 1e-9, w.get('deadline_hit_rate'),
                  w.get('latency_p99_ms')) for w in observed[1:first]]
    return {'settle_s': settle_s, 'transient': transient,
            'steady_hit_rate_floor': hit_floor, 'steady_p99_ceiling_ms': p99_ceiling}


def ratio(value, reference):
    """Return value / reference, or None where either is missing or reference is zero."""
    if isinstance(value, bool) or isinstance(reference, bool):
        return None
    if not isinstance(value, (int, float)) or not isinstance(reference, (int, float)):
        return None
    return None if reference == 0 else value / reference


def ratios(system, baseline):
    """Return every loop and worst-window figure as system / baseline (None if n/a)."""
    out = {key: ratio(system.get(key), baseline.get(key))
           for key in (*LOOP_FIGURES, *WORST_WINDOW_FIGURES)}
    processes = {}
    for name, usage in system.get('processes', {}).items():
        other = baseline.get('processes', {}).get(COUNTERPART.get(name, ''), {})
        processes[name] = {key: ratio(usage.get(key), other.get(key))
                           for key in ('cpu_percent', 'rss_mib')}
    out['processes'] = processes
    return out


