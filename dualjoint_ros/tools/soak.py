"""
soak: run the system for a long time and report how it ages (not part of CI).

Starts the five nodes (separate processes by default, or the composed runner) at ``--rate``
and every ``--interval`` s prints one row: per-process resident memory and its growth since the
first row, the plant's achieved rate and deadline hit rate over the interval (from its
/diagnostics windows), and the dropped messages each node has counted so far.  At the end it
prints and writes (soak.md, soak.json) the memory growth per process in MiB per hour (least
squares over the rows), the rate drift (last interval against the first) and the totals.
"""

import argparse
import json
from pathlib import Path
import random
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

from dualjoint_ros.tools.benchmark.figures import LAYOUTS, SYSTEM_NODES
from dualjoint_ros.tools.benchmark.measurement import (
    child_environment,
    commands,
    MeasuredProcessGroup,
)
from msg_adapters import node_statuses


class DiagnosticsLog:
    """Every node's latest key/values and the plant's 1 s windows, from a private context."""

    def __init__(self, domain_id):
        """Join the domain and subscribe to /diagnostics."""
        self.latest = {}
        self.plant_windows = []
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('soak', context=self.context,
                                      start_parameter_services=False)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self.on_diagnostics, 50)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def on_diagnostics(self, msg):
        """Keep each node's values; collect the plant's windows."""
        for name in SYSTEM_NODES:
            for _, values in node_statuses(msg, name):
                self.latest[name] = values
                if name == 'hydraulic_plant':
                    self.plant_windows.append(values)

    def spin(self, seconds):
        """Process callbacks for about seconds."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)

    def close(self):
        """Leave the domain."""
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _float(values, key):
    try:
        return float(values[key])
    except (KeyError, ValueError):
        return None


def slope_per_hour(times, values):
    """Return the least-squares slope of values over times (s), per hour (None if < 2 rows)."""
    if len(times) < 2:
        return None
    mean_t, mean_v = sum(times) / len(times), sum(values) / len(values)
    spread = sum((t - mean_t) ** 2 for t in times)
    if spread == 0.0:
        return None
    return 3600.0 * sum((t - mean_t) * (v - mean_v) for t, v in zip(times, values)) / spread


def _interval_row(elapsed, usage, diagnostics, windows, first_rss):
    rates = [r for r in (_float(w, 'achieved_rate_hz') for w in windows) if r is not None]
    hits = [h for h in (_float(w, 'deadline_hit_rate') for w in windows) if h is not None]
    return {
        'elapsed_s': elapsed,
        'rss_mib': {label: u['rss_mib'] for label, u in usage.items()},
        'rss_growth_mib': {label: (u['rss_mib'] - first_rss[label])
                           if first_rss.get(label) is not None and u['rss_mib'] is not None
                           else 0.0 for label, u in usage.items()},
        'cpu_percent': {label: u['cpu_percent'] for label, u in usage.items()},
        'achieved_rate_hz': sum(rates) / len(rates) if rates else None,
        'deadline_hit_rate': sum(hits) / len(hits) if hits else None,
        'dropped': {name: int(_float(diagnostics.latest.get(name, {}), 'dropped_messages')
                              or 0) for name in SYSTEM_NODES},
    }


def _print_row(row):
    memory = ' '.join(f'{label[:10]}={rss:.1f}({row["rss_growth_mib"][label]:+.1f})'
                      for label, rss in row['rss_mib'].items() if rss is not None)
    rate, hits = row['achieved_rate_hz'], row['deadline_hit_rate']
    print(f't={row["elapsed_s"]:7.0f} s  rate={rate or 0:7.1f} Hz  hits={100 * (hits or 0):6.2f} %'
          f'  dropped={sum(row["dropped"].values())}  RSS MiB: {memory}', flush=True)


def summarize(rows):
    """Return the summary dict of a finished soak: growth per hour, drift, totals."""
    times = [row['elapsed_s'] for row in rows]
    labels = rows[0]['rss_mib'].keys() if rows else ()
    growth = {label: slope_per_hour(times, [row['rss_mib'][label] for row in rows])
              for label in labels if all(row['rss_mib'].get(label) is not None for row in rows)}
    first, last = (rows[0], rows[-1]) if rows else ({}, {})
    return {
        'rows': len(rows),
        'memory_growth_mib_per_hour': growth,
        'rate_first_hz': first.get('achieved_rate_hz'),
        'rate_last_hz': last.get('achieved_rate_hz'),
        'deadline_hit_rate_mean': (sum(r['deadline_hit_rate'] for r in rows
                                       if r['deadline_hit_rate'] is not None) / len(rows))
        if rows else None,
        'dropped_total': last.get('dropped', {}),
    }


def main(argv=None):
    """Run the soak (see the module docstring); return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=1800.0, help='s (default 30 min)')
    parser.add_argument('--interval', type=float, default=60.0, help='s between rows')
    parser.add_argument('--rate', type=float, default=500.0, help='plant rate (Hz)')
    parser.add_argument('--layout', choices=LAYOUTS, default='separate')
    parser.add_argument('--output', default='run_output/soak')
    parser.add_argument('--domain-id', type=int, default=random.randint(1, 100))
    args = parser.parse_args(argv)
    if not (args.duration > 0 and args.interval > 0 and args.rate > 0):
        parser.error('--duration, --interval and --rate must be > 0')
    output = Path(args.output)
    (output / 'logs').mkdir(parents=True, exist_ok=True)
    group = MeasuredProcessGroup(child_environment(args.domain_id), output / 'logs')
    diagnostics = DiagnosticsLog(args.domain_id)
    rows = []
    try:
        for label, argv_ in commands('system', args.layout, args.rate, output / 'logs'):
            group.start(label, argv_)
        print(f'soak: {args.layout} at {args.rate:g} Hz for {args.duration:g} s, a row every '
              f'{args.interval:g} s (domain {args.domain_id})', flush=True)
        diagnostics.spin(5.0)  # start-up
        start = time.monotonic()
        previous = group.snapshot()
        first_rss = {}
        while time.monotonic() - start < args.duration:
            seen = len(diagnostics.plant_windows)
            diagnostics.spin(min(args.interval, args.duration - (time.monotonic() - start)))
            group.check_alive()
            now = group.snapshot()
            usage, _ = group.usage(previous, now)
            previous = now
            first_rss = first_rss or {label: u['rss_mib'] for label, u in usage.items()}
            row = _interval_row(time.monotonic() - start, usage, diagnostics,
                                diagnostics.plant_windows[seen:], first_rss)
            rows.append(row)
            _print_row(row)
    except KeyboardInterrupt:
        print('interrupted: summarising what ran', file=sys.stderr)
    finally:
        diagnostics.close()
        group.stop_all()
    summary = summarize(rows)
    (output / 'soak.json').write_text(json.dumps({'rows': rows, 'summary': summary}, indent=1))
    lines = ['| process | memory growth (MiB/h) |', '|---|---|'] + [
        f'| {label} | {"n/a" if slope is None else f"{slope:+.2f}"} |'
        for label, slope in summary['memory_growth_mib_per_hour'].items()]
    lines += ['', f'rate first/last interval: {summary["rate_first_hz"]} / '
              f'{summary["rate_last_hz"]} Hz; mean deadline hit rate '
              f'{summary["deadline_hit_rate_mean"]}; dropped messages {summary["dropped_total"]}']
    (output / 'soak.md').write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))
    return 0 if rows else 1


if __name__ == '__main__':
    sys.exit(main())
