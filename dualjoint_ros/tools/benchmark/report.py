"""
The loop benchmark's report as Markdown.

Machine, loop table, start-up and worst 1 s window, processes, per-sample compute, lockstep
cycle rates, and the performance targets.
"""

from dualjoint_ros.tools.benchmark.compute import COMPUTE_RELAY, COMPUTE_ROWS
from dualjoint_ros.tools.benchmark.figures import (
    BUSY_OTHER_CPU,
    PERCENTILE_KEYS,
    ratio,
    SETTLE_HIT_TOLERANCE,
    SETTLE_P99_FACTOR,
    SETTLE_WINDOWS,
    SUBJECTS,
)

__all__ = ['evaluate_targets', 'render_markdown', 'summary']

# The loop's targets, each against the bare ring measured in the same run (issue 11).
COMPOSED_HIT_MARGIN = 0.001  # composed 1 kHz: deadline hits >= the ring's - 0.1 point
SEPARATE_CPU_RATIO = 1.25  # separate 500 Hz and 1 kHz: total CPU <= 1.25x the ring's
SEPARATE_MISS_FACTOR, SEPARATE_MISS_MARGIN = 2.0, 0.005  # misses <= 2x the ring's + 0.5 point
LOCKSTEP_RATIOS = {'composed': 1.0, 'separate': 0.8}  # cycles/s >= this x the ring's
COMPUTE_RELAY_FACTOR = 2.0  # fusion + controller + allocator <= 2x the three relays


def _f(value, spec='.3f', suffix=''):
    if value is None:
        return 'n/a'
    if isinstance(value, str):
        return value
    return f'{value:{spec}}{suffix}'


def _percent(value):
    return _f(None if value is None else 100.0 * value, '.3f', ' %')


def _triple(figures, name, spec='.3f', suffix=''):
    return ' / '.join(_f(figures.get(f'{name}_{key}_ms'), spec) for key in PERCENTILE_KEYS) \
        + suffix


def _loop_rows(config):
    rows = []
    for subject in SUBJECTS:
        figures = config.get(subject) or {}
        if 'error' in figures:
            rows.append([_f(config['rate_hz'], '.0f'), config['layout'], subject,
                         f'error: {figures["error"]}', '', '', '', '', '', ''])
            continue
        rows.append([
            _f(config['rate_hz'], '.0f'), config['layout'], subject,
            _percent(figures.get('deadline_hit_rate')), _f(figures.get('achieved_rate_hz'), '.1f'),
            _triple(figures, 'latency'), _triple(figures, 'jitter'),
            f'{_f(figures.get("cpu_total_percent"), ".1f")} '
            f'({_f(figures.get("cpu_max_percent"), ".1f")})',
            _f(figures.get('rss_total_mib'), '.1f'), _f(figures.get('other_cpu_percent'), '.0f')])
    r = config.get('ratio') or {}
    rows.append([
        _f(config['rate_hz'], '.0f'), config['layout'], '**ratio**',
        _f(r.get('deadline_hit_rate'), '.4f', 'x'), _f(r.get('achieved_rate_hz'), '.3f', 'x'),
        ' / '.join(_f(r.get(f'latency_{k}_ms'), '.2f') for k in PERCENTILE_KEYS) + ' x',
        ' / '.join(_f(r.get(f'jitter_{k}_ms'), '.2f') for k in PERCENTILE_KEYS) + ' x',
        f'{_f(r.get("cpu_total_percent"), ".2f")} ({_f(r.get("cpu_max_percent"), ".2f")}) x',
        _f(r.get('rss_total_mib'), '.2f', 'x'), ''])
    return rows


def _settled(figures):
    """Return the time from the loop closing to steady timing as text."""
    settle = figures.get('settle_s')
    if settle is None:
        return 'not within the run' if 'transient' in figures else 'n/a'
    return f'{settle:.0f} s'


def _transient(figures):
    """Return the hit rates of the windows before the timing settled, as text."""
    windows = figures.get('transient') or []
    return ', '.join(f'{100.0 * hits:.1f} %' for _, hits, _ in windows) or 'none'


def _startup_rows(config):
    rows = []
    for subject in SUBJECTS:
        figures = config.get(subject) or {}
        if 'error' in figures or not figures:
            continue
        rows.append([
            _f(config['rate_hz'], '.0f'), config['layout'], subject,
            _f(figures.get('startup_s'), '.1f'), _settled(figures), _transient(figures),
            _percent(figures.get('deadline_hit_rate_worst_window')),
            _f(figures.get('latency_p99_worst_window_ms')),
            _f(figures.get('achieved_rate_worst_window_hz'), '.1f')])
    r = config.get('ratio') or {}
    rows.append([_f(config['rate_hz'], '.0f'), config['layout'], '**ratio**', '', '', '',
                 _f(r.get('deadline_hit_rate_worst_window'), '.4f', 'x'),
                 _f(r.get('latency_p99_worst_window_ms'), '.2f', 'x'),
                 _f(r.get('achieved_rate_worst_window_hz'), '.3f', 'x')])
    return rows


def _table(header, rows):
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    lines += ['| ' + ' | '.join(str(cell) for cell in row) + ' |' for row in rows]
    return lines


def _met(value, bound, sense):
    if value is None or bound is None:
        return 'n/a'
    return 'met' if (value >= bound if sense == '>=' else value <= bound) else 'missed'


def evaluate_targets(report):
    """
    Return rows (figure, system, ring, target, 'met'/'missed'/'n/a') of the loop's targets.

    Every target is relative to the bare ring of the same run: composed 1 kHz deadline hits
    and p99 latency, separate 500 Hz and 1 kHz total CPU and deadline misses, lockstep cycle
    rates, and the handlers' compute against the relays'.
    """
    rows = []
    configs = {(c['layout'], c['rate_hz']): c for c in report['configurations']}

    def figures(layout, rate):
        config = configs.get((layout, rate)) or {}
        return config.get('system') or {}, config.get('baseline') or {}

    system, ring = figures('composed', 1000.0)
    hits, ring_hits = system.get('deadline_hit_rate'), ring.get('deadline_hit_rate')
    rows.append(('composed 1000 Hz deadline hits', _percent(hits), _percent(ring_hits),
                 '>= ring - 0.1 point', _met(hits, None if ring_hits is None
                                              else ring_hits - COMPOSED_HIT_MARGIN, '>=')))
    p99, ring_p99 = system.get('latency_p99_ms'), ring.get('latency_p99_ms')
    rows.append(('composed 1000 Hz latency p99', _f(p99, '.3f', ' ms'),
                 _f(ring_p99, '.3f', ' ms'), '<= ring', _met(p99, ring_p99, '<=')))
    for rate in (500.0, 1000.0):
        system, ring = figures('separate', rate)
        cpu, ring_cpu = system.get('cpu_total_percent'), ring.get('cpu_total_percent')
        rows.append((f'separate {rate:g} Hz CPU', _f(cpu, '.1f', ' %'),
                     _f(ring_cpu, '.1f', ' %'), f'<= {SEPARATE_CPU_RATIO:g}x ring',
                     _met(cpu, None if ring_cpu is None else SEPARATE_CPU_RATIO * ring_cpu,
                          '<=')))
        hits, ring_hits = system.get('deadline_hit_rate'), ring.get('deadline_hit_rate')
        misses = None if hits is None else 1.0 - hits
        bound = None if ring_hits is None else \
            SEPARATE_MISS_FACTOR * (1.0 - ring_hits) + SEPARATE_MISS_MARGIN
        rows.append((f'separate {rate:g} Hz deadline misses', _percent(misses),
                     _percent(None if ring_hits is None else 1.0 - ring_hits),
                     '<= 2x ring + 0.5 point', _met(misses, bound, '<=')))
    for layout, factor in LOCKSTEP_RATIOS.items():
        entry = (report.get('lockstep') or {}).get(layout) or {}
        rows.append((f'lockstep {layout} cycles/s', _f(entry.get('system'), '.0f'),
                     _f(entry.get('baseline'), '.0f'), f'>= {factor:g}x ring',
                     _met(entry.get('ratio'), factor, '>=')))
    compute = report.get('compute') or {}
    value = (compute.get('sum_us') or {}).get('median')
    relays = (compute.get('relay_sum_us') or {}).get('median')
    rows.append(('compute fusion + controller + allocator (median)', _f(value, '.1f', ' us'),
                 f'relays {_f(relays, ".1f", " us")}', f'<= {COMPUTE_RELAY_FACTOR:g}x relays',
                 _met(value, None if relays is None else COMPUTE_RELAY_FACTOR * relays, '<=')))
    return rows


def render_markdown(report):
    """Return the report as Markdown: machine, loop table, processes, compute, lockstep."""
    machine, settings = report['machine'], report['settings']
    lines = ['# Loop benchmark', '']
    if report.get('interrupted'):
        lines += ['**Interrupted: partial results.**', '']
    lines += [
             f'Machine: {machine["cpu_model"]}, {machine["logical_cores"]} logical cores, '
             f'{machine["memory_gib"]} GiB; {machine["os"]}; Python {machine["python"]}; '
             f'rclpy {machine["rclpy"]} ({machine["rmw"]}); load average at start '
             f'{machine["load_average_at_start"]}; {machine["date"]}.', '',
             f'Each configuration: {settings["warmup_s"]:g} s warm-up after the loop closed, '
             f'then {settings["duration_s"]:g} s of 1 s diagnostic windows; a fresh '
             "ROS_DOMAIN_ID each, discovery localhost.  Latency (the plant's own figure) = "
             "arrival at the plant of the force command carrying a sample's stamp - the "
             'moment that sample was sent; p50/p99 are sample-weighted means '
             'of the 1 s windows, max the largest.  CPU in % of one core: total (largest '
             'process); other CPU = what the machine did besides the measured processes and '
             'this benchmark.  Ratio = system / baseline (bare relay ring) in the same layout, '
             'rate and run.', '']
    if settings.get('system_params_files'):
        lines += ['System measured with the extra parameter files '
                  + ', '.join(f'`{p}`' for p in settings['system_params_files']) + '.', '']
    lines += ['## Loop', '']
    header = ['rate Hz', 'layout', 'subject', 'deadline hits', 'achieved Hz',
              'latency p50 / p99 / max ms', 'jitter p50 / p99 / max ms', 'CPU % (max)',
              'RSS MiB', 'other CPU %']
    rows = [row for config in report['configurations'] for row in _loop_rows(config)]
    lines += _table(header, rows)
    busy = [f'{config["rate_hz"]:g} Hz {config["layout"]} {subject}'
            for config in report['configurations'] for subject in SUBJECTS
            if ((config.get(subject) or {}).get('other_cpu_percent') or 0.0) > BUSY_OTHER_CPU]
    if busy:
        lines += ['', f'**Warning**: other processes used more than {BUSY_OTHER_CPU:g} % of a '
                  f'core during {", ".join(busy)}: those figures are disturbed.']
    lines += ['', '## Start-up and worst 1 s window', '',
              'Loop closed: wall time from starting the processes to the first diagnostic '
              'window with answers.  Settled: time from the end of that window to the first '
              f'of {SETTLE_WINDOWS} steady windows in a row (1 s resolution; steady = hit rate '
              f'at most {100 * SETTLE_HIT_TOLERANCE:g} point below the median measured '
              f"window's and p99 latency at most {SETTLE_P99_FACTOR:g}x the median measured "
              "window's); the warm-up skipped before measuring is "
              f'{settings["warmup_s"]:g} s, so a longer transient is in the means.  '
              'Before steady: the hit rates of the windows in between.  Worst window: the '
              'lowest hit rate, the highest p99 latency and the lowest achieved rate of any '
              'measured 1 s window.', '']
    lines += _table(['rate Hz', 'layout', 'subject', 'loop closed after s', 'settled after',
                     'before steady', 'worst window hits', 'worst window p99 ms',
                     'worst window Hz'],
                    [row for config in report['configurations']
                     for row in _startup_rows(config)])
    lines += ['', '## Processes', '']
    rows = []
    for config in report['configurations']:
        for subject in SUBJECTS:
            figures = config.get(subject) or {}
            for name, usage in figures.get('processes', {}).items():
                r = (config.get('ratio') or {}).get('processes', {}).get(name, {}) \
                    if subject == 'system' else {}
                rows.append([_f(config['rate_hz'], '.0f'), config['layout'], subject, name,
                             _f(usage.get('cpu_percent'), '.1f'), _f(usage.get('rss_mib'), '.1f'),
                             _f(r.get('cpu_percent'), '.2f', 'x') if r else '',
                             _f(r.get('rss_mib'), '.2f', 'x') if r else ''])
    lines += _table(['rate Hz', 'layout', 'subject', 'process', 'CPU %', 'RSS MiB',
                     'CPU ratio', 'RSS ratio'], rows)
    compute = report.get('compute') or {}
    lines += ['', '## Per-sample compute (handlers called directly, in-process)', '']
    if 'error' in compute:
        lines.append(f'error: {compute["error"]}')
    elif compute:
        lines.append(f'{compute["iterations"]} closed-loop samples at {compute["rate_hz"]:g} Hz '
                     f'stamps, reference profile {compute["profile"]!r}; message field checks '
                     f'{"on" if compute["field_checks"] else "off"}.  Microseconds per sample; '
                     'each handler includes building and publishing its message (no '
                     'subscriber).  Ratio = median / median of the relay in its place.')
        lines.append('')
        rows = []
        for key, label in COMPUTE_ROWS:
            stats = compute[key]
            relay = compute.get(COMPUTE_RELAY.get(key, ''), {})
            rows.append([label, _f(stats['median'], '.2f'), _f(stats['p99'], '.2f'),
                         _f(stats['mean'], '.2f'),
                         _f(relay.get('median'), '.2f') if relay else '',
                         _f(ratio(stats['median'], relay.get('median')), '.2f', 'x')
                         if relay else ''])
        lines += _table(['handler', 'median us', 'p99 us', 'mean us', 'relay median us',
                         'ratio'], rows)
    lines += ['', '## Lockstep closed-loop cycles per second', '']
    entries = list((report.get('lockstep') or {}).values())
    if entries and entries[0].get('system_config'):
        lines += [f'System: the project\'s lockstep set-up `{entries[0]["system_config"]}` as it '
                  f'is (plant at {entries[0]["system_plant_rate_hz"]:g} Hz of simulated time); '
                  'ring: each sample sent as soon as the previous one is answered.  '
                  f'{settings["lockstep_pairs"]} pairs of '
                  f'{settings["lockstep_duration_s"]:g} s runs per layout, system and ring '
                  'alternating (the order swapped every pair).', '']
    rows = []
    for layout, entry in (report.get('lockstep') or {}).items():
        pairs = ', '.join(_f(run.get('ratio'), '.2f', 'x') for run in entry.get('runs', []))
        rows.append([layout, _f(entry.get('system'), '.0f'), _f(entry.get('baseline'), '.0f'),
                     _f(entry.get('ratio'), '.3f', 'x'), pairs])
    lines += _table(['layout', 'system (median)', 'baseline (median)', 'ratio (median pair)',
                     'pair ratios, in run order'], rows)
    lines += ['', '## Targets (each against the ring of this run)', '']
    lines += _table(['figure', 'system', 'ring', 'target', ''], evaluate_targets(report))
    return '\n'.join(lines) + '\n'


def summary(figures):
    """Return the one-line progress summary of a measured configuration."""
    if 'error' in figures:
        return f' error: {figures["error"][:200]}'
    other = figures.get('other_cpu_percent')
    busy = f' (machine busy: other load {other:.0f} %)' if other and other > BUSY_OTHER_CPU \
        else ''
    return (f' hits {_percent(figures["deadline_hit_rate"])}, '
            f'{figures["achieved_rate_hz"]:.1f} Hz, latency p50/p99 '
            f'{_f(figures["latency_p50_ms"])}/{_f(figures["latency_p99_ms"])} ms, '
            f'CPU {_f(figures["cpu_total_percent"], ".0f")} %, worst window hits '
            f'{_percent(figures["deadline_hit_rate_worst_window"])}, settled after '
            f'{_settled(figures)}{busy}')
