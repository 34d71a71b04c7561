"""
loop_benchmark: the timing of the closed loop against a bare relay ring, in one run.

For every rate (default 250, 500 and 1000 Hz) and layout (``separate``: one process per node;
``composed``: the ``system`` executable, all nodes in one process on one executor) it runs the
system and the bare baseline (``relay_ring``: four plain rclpy nodes in a ring, no
computation, same QoS, executor and spin loop), each on a fresh ROS_DOMAIN_ID restricted to
localhost, and reads the figures from the plant's (or ring source's) own /diagnostics, so both
are measured identically: deadline hit rate, achieved rate, timer jitter and sensor-to-actuation
latency (1 s windows after a warm-up, combined sample-weighted), the worst 1 s window, the time
from the loop closing to steady timing (a start-up transient), plus CPU (% of one core) and
resident memory of every process (psutil).  It also times, in this process, the subscription
handlers of sensor_fusion, joint_controller and force_allocator called directly with real
messages of an in-process closed loop (and the ring's relays the same way), and the lockstep
closed-loop cycle rate where the plant offers ``lockstep`` (``--lockstep-pairs`` runs of each,
system and ring alternating; the median pair ratio).  Every system figure is also given
as a ratio to the baseline's in the same layout, rate and run.  Writes benchmark.md and
benchmark.json to the output folder (default run_output/benchmark) and prints the tables.

This module is the command line; the jobs are in ``dualjoint_ros.tools.benchmark``
(measurement, compute, figures, report).
"""

import argparse
import json
import os
from pathlib import Path
import signal
import statistics
import sys

from dualjoint_ros.tools.benchmark.compute import measure_compute
from dualjoint_ros.tools.benchmark.figures import (
    BenchmarkError,
    BUSY_OTHER_CPU,
    LAYOUTS,
    LOCKSTEP_NOT_AVAILABLE,
    ratio,
    ratios,
    SUBJECTS,
)
from dualjoint_ros.tools.benchmark.measurement import (
    lockstep_available,
    lockstep_params,
    lockstep_plant_rate,
    machine_info,
    run_configuration,
    say,
    wait_for_quiet_machine,
)
from dualjoint_ros.tools.benchmark.report import render_markdown, summary
from dualjoint_ros.tools.processes import raise_interrupt

__all__ = ['main', 'parse_args']

DEFAULT_RATES = (250.0, 500.0, 1000.0)
MAX_DOMAIN_ID = 232  # the largest ROS_DOMAIN_ID Fast DDS accepts on Linux
SAFE_DOMAIN_ID = 101  # 0-101 (and 215-232) keep clear of Linux's ephemeral ports


def parse_args(argv):
    """Return the options of the command line."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--rates', type=float, nargs='+', default=list(DEFAULT_RATES),
                        help='plant rates to measure (Hz)')
    parser.add_argument('--layouts', nargs='+', choices=LAYOUTS, default=list(LAYOUTS))
    parser.add_argument('--duration', type=float, default=10.0,
                        help='measured time per configuration (s)')
    parser.add_argument('--warmup', type=float, default=2.0,
                        help='time skipped after the loop closed (s)')
    parser.add_argument('--compute-iterations', type=int, default=20000,
                        help='closed-loop samples for the per-sample compute timing')
    parser.add_argument('--startup-timeout', type=float, default=60.0,
                        help='time allowed for a configuration to close its loop (s)')
    parser.add_argument('--no-lockstep', action='store_true',
                        help='skip the lockstep cycle-rate runs')
    parser.add_argument('--lockstep-duration', type=float, default=None,
                        help='measured time of each lockstep run (s; default --duration)')
    parser.add_argument('--lockstep-pairs', type=int, default=3, metavar='N',
                        help='lockstep runs per subject and layout, system and ring '
                        'alternating; the ratio is the median of the pairs')
    parser.add_argument('--domain-id-base', type=int, default=None,
                        help='first ROS_DOMAIN_ID used (default: from the process id)')
    parser.add_argument('--quiet-wait', type=float, default=0.0, metavar='S',
                        help='before each configuration, wait up to S s for other processes '
                        f'to use less than {BUSY_OTHER_CPU:g} %% of a core (shared machines)')
    parser.add_argument('--system-params-file', action='append', default=[], metavar='FILE',
                        help='extra --params-file for the system nodes (repeatable), to measure '
                        'a setting; rate_hz and preview_step are still set per rate')
    parser.add_argument('--output-dir', default='run_output/benchmark')
    args = parser.parse_args(argv)
    for path in args.system_params_file:
        if not Path(path).is_file():
            parser.error(f'--system-params-file {path}: no such file')
    if args.lockstep_duration is None:
        args.lockstep_duration = args.duration
    if min(args.duration, args.lockstep_duration) <= 0 or args.warmup < 0 \
            or args.compute_iterations < 1 or args.lockstep_pairs < 1:
        parser.error('--duration and --lockstep-duration must be > 0, --warmup >= 0, '
                     '--compute-iterations and --lockstep-pairs >= 1')
    if any(not 10.0 <= rate <= 5000.0 for rate in args.rates):
        parser.error('--rates must be in [10, 5000] Hz (the plant accepts no other)')
    return args


class _Domains:
    """Hand out a fresh ROS_DOMAIN_ID per configuration."""

    def __init__(self, base, needed):
        if base is None:  # by default within 1-101, clear of Linux's ephemeral ports
            base = 1 + os.getpid() % max(SAFE_DOMAIN_ID - needed, 1)
        if base < 0 or base + needed - 1 > MAX_DOMAIN_ID:
            raise ValueError(f'--domain-id-base must be in [0, {MAX_DOMAIN_ID + 1 - needed}] '
                             f'for {needed} configurations, got {base}')
        self.next = base

    def take(self):
        domain, self.next = self.next, self.next + 1
        return domain


def _measure(subject, layout, rate, domains, args, log_root, lockstep=False, tag_suffix=''):
    tag = f'{rate:g}hz_{layout}_{subject}' + ('_lockstep' if lockstep else '') + tag_suffix
    if args.quiet_wait > 0:
        wait_for_quiet_machine(args.quiet_wait)
    try:
        return run_configuration(subject, layout, rate, domains.take(), args,
                                 log_root / tag, lockstep)
    except BenchmarkError as error:
        return {'error': str(error)}


def _measure_lockstep(layout, subjects, domains, args, log_root):
    """
    Measure the lockstep cycle rate of a layout in ``lockstep_pairs`` alternating pairs.

    System and ring take turns, the order swapped every pair (system, ring, ring, system, ...),
    so a drift of the machine's speed over the runs weighs on both alike.  Returns each pair's
    cycle rates and ratio in ``runs``, and the medians: of the system's and the ring's rates,
    and of the pair ratios (``ratio``, the figure judged).
    """
    runs = []
    for number in range(args.lockstep_pairs):
        order = subjects if number % 2 == 0 else subjects[::-1]
        run = {}
        for subject in order:
            say(f'[lockstep {number + 1}/{args.lockstep_pairs}] {subject:8s} {layout:8s}: ',
                end='')
            figures = _measure(subject, layout, max(args.rates), domains, args, log_root,
                               lockstep=True, tag_suffix=f'_{number + 1}')
            say(f' error: {figures["error"][:300]}' if 'error' in figures
                else f' {figures["cycles_per_wall_second"]:.0f} cycles/s')
            run[subject] = figures
        run['ratio'] = ratio(*(run.get(subject, {}).get('cycles_per_wall_second')
                               for subject in SUBJECTS))
        runs.append(run)
    entry = {'runs': runs, 'ratio': _median(run['ratio'] for run in runs)}
    for subject in SUBJECTS:
        entry[subject] = _median(run.get(subject, {}).get('cycles_per_wall_second')
                                 for run in runs)
    if 'system' not in subjects:
        entry['system'] = LOCKSTEP_NOT_AVAILABLE
    return entry


def _median(values):
    """Return the median of the numbers among values (None if there is none)."""
    numbers = [value for value in values
               if isinstance(value, (int, float)) and not isinstance(value, bool)]
    return statistics.median(numbers) if numbers else None


def main(argv=None):
    """Run every configuration (see the module docstring); return the process exit code."""
    args = parse_args(sys.argv[1:] if argv is None else argv)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    output = Path(args.output_dir)
    log_root = output / 'logs'
    log_root.mkdir(parents=True, exist_ok=True)
    plan = [(rate, layout, subject) for rate in args.rates for layout in args.layouts
            for subject in SUBJECTS]
    lockstep_runs = [] if args.no_lockstep else [
        (layout, subject) for layout in args.layouts for subject in SUBJECTS
        if subject == 'baseline' or lockstep_available()]
    try:
        domains = _Domains(args.domain_id_base,
                           len(plan) + args.lockstep_pairs * len(lockstep_runs) + 1)
    except ValueError as error:
        print(f'loop_benchmark: {error}', file=sys.stderr)
        return 2
    report = {'machine': machine_info(),
              'settings': {'rates_hz': args.rates, 'layouts': args.layouts,
                           'duration_s': args.duration, 'warmup_s': args.warmup,
                           'lockstep_duration_s': args.lockstep_duration,
                           'lockstep_pairs': args.lockstep_pairs,
                           'compute_iterations': args.compute_iterations,
                           'quiet_wait_s': args.quiet_wait,
                           'system_params_files': [str(Path(p).resolve())
                                                   for p in args.system_params_file],
                           'lockstep_available': lockstep_available()},
              'configurations': [], 'compute': None, 'lockstep': {}}
    previous = signal.signal(signal.SIGTERM, raise_interrupt)
    failed = False
    try:
        say(f'loop_benchmark: {len(plan)} configurations of {args.duration:g} s '
             f'(+{args.warmup:g} s warm-up), {args.lockstep_pairs * len(lockstep_runs)} '
             'lockstep runs; '
             f'machine: {report["machine"]["cpu_model"]}, '
             f'{report["machine"]["logical_cores"]} cores')
        say(f'[compute] timing handlers over {args.compute_iterations} samples ...', end='')
        try:
            report['compute'] = measure_compute(args.compute_iterations, max(args.rates),
                                                domains.take())
            say(f' sum {report["compute"]["sum_us"]["median"]:.1f} us (median)')
        except BenchmarkError as error:
            report['compute'] = {'error': str(error)}
            failed = True
            say(f' error: {error}')
        configs = {}
        for number, (rate, layout, subject) in enumerate(plan, 1):
            say(f'[{number:2d}/{len(plan)}] {subject:8s} {layout:8s} {rate:6g} Hz: ', end='')
            figures = _measure(subject, layout, rate, domains, args, log_root)
            failed |= 'error' in figures
            say(summary(figures))
            config = configs.setdefault((rate, layout), {'rate_hz': rate, 'layout': layout})
            config[subject] = figures
            if subject == SUBJECTS[-1]:
                config['ratio'] = ratios(config.get('system', {}), config.get('baseline', {}))
                report['configurations'].append(config)
        for layout in args.layouts:
            subjects = [subject for subject in SUBJECTS if (layout, subject) in lockstep_runs]
            entry = _measure_lockstep(layout, subjects, domains, args, log_root)
            failed |= any('error' in figures for run in entry['runs']
                          for figures in run.values() if isinstance(figures, dict))
            if lockstep_available():
                config = lockstep_params(log_root)
                entry['system_config'] = str(config)
                entry['system_plant_rate_hz'] = lockstep_plant_rate(config)
            report['lockstep'][layout] = entry
    except KeyboardInterrupt:
        say('\ninterrupted: every started process was stopped; partial results written')
        signal.signal(signal.SIGTERM, previous)
        report['interrupted'] = True
        _write(report, output)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
    markdown = _write(report, output)
    say('')
    say(markdown)
    say(f'written: {output / "benchmark.md"}, {output / "benchmark.json"} (logs in {log_root})')
    return 1 if failed else 0


def _write(report, output):
    output.mkdir(parents=True, exist_ok=True)
    (output / 'benchmark.json').write_text(json.dumps(report, indent=1) + '\n')
    markdown = render_markdown(report)
    (output / 'benchmark.md').write_text(markdown)
    return markdown


if __name__ == '__main__':
    sys.exit(main())
