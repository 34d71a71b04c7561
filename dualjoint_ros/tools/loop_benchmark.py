"""
loop_benchmark: the timing of the closed loop against a bare relay ring, in one run.

For every rate (default 250, 500 and 1000 Hz) and layout (``separate``: one process per node;
``composed``: the ``system`` executable, all nodes in one process on one executor) it runs the
system and the bare baseline (``relay_ring``: four plain rclpy nodes in a ring, no
computation, same QoS, executor and spin loop), each on a fresh ROS_DOMAIN_ID restricted to
localhost, and reads the figures from the plant's (or ring source's) own /diagnostics, so both
are measured identically: deadline hit rate, achieved rate, timer jitter and sensor-to-actuation
latency (1 s windows after a warm-up, combined sample-weighted), plus CPU (% of one core) and
resident memory of every process (psutil).  It also times, in this process, the subscription
handlers of sensor_fusion, joint_controller and force_allocator called directly with real
messages of an in-process closed loop (and the ring's relays the same way), and the lockstep
closed-loop cycle rate where the plant offers ``lockstep``.  Every system figure is also given
as a ratio to the baseline's in the same layout, rate and run.  Writes benchmark.md and
benchmark.json to the output folder (default run_output/benchmark) and prints the tables.
"""

import argparse
from importlib import metadata
import json
import math
import os
from pathlib import Path
import platform
import signal
import sys
import time

from ament_index_python.packages import get_package_prefix, get_package_share_directory
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import psutil
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.utilities import get_rmw_implementation_identifier
import yaml

from dualjoint_ros.core.metrics import percentile
from dualjoint_ros.nodes.force_allocator import ForceAllocatorNode
from dualjoint_ros.nodes.hydraulic_plant import HydraulicPlantNode
from dualjoint_ros.nodes.joint_controller import JointControllerNode
from dualjoint_ros.nodes.node_diagnostics import DIAGNOSTICS_PERIOD
from dualjoint_ros.nodes.reference_generator import ReferenceGeneratorNode
from dualjoint_ros.nodes.sensor_fusion import SensorFusionNode
from dualjoint_ros.tools.processes import ProcessGroup
from dualjoint_ros.tools.relay_ring import RingRelay1, RingRelay2, RingRelay3
from msg_adapters import (
    force_command_from_msg,
    reference_to_msg,
)

__all__ = ['combine_windows', 'main', 'measure_compute', 'ratio', 'ratios', 'render_markdown']

DEFAULT_RATES = (250.0, 500.0, 1000.0)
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
PERCENTILE_KEYS = ('p50', 'p99', 'max')
# Hook for the lockstep mode being added to the plant: a bool plant parameter of this name.
LOCKSTEP_PARAM = 'lockstep'
LOCKSTEP_NOT_AVAILABLE = 'n/a (lockstep not available)'
# The system's lockstep set-up: the project's config/lockstep.yaml (installed in share/), or,
# where it is missing, the same parameters (node -> {name: value}).
LOCKSTEP_CONFIG = 'lockstep.yaml'
LOCKSTEP_SYSTEM_PARAMS = {'/**': {'use_sim_time': True},
                          'hydraulic_plant': {'use_sim_time': False, LOCKSTEP_PARAM: True},
                          'reference_generator': {'rate_hz': 500.0}}
MACHINE, OBSERVER = '<machine>', '<observer>'  # snapshot entries besides the processes
MAX_DOMAIN_ID = 232  # the largest ROS_DOMAIN_ID Fast DDS accepts on Linux
SAFE_DOMAIN_ID = 101  # 0-101 (and 215-232) keep clear of Linux's ephemeral ports
# Issue 5 targets, for reference: (layout, rate Hz, figure, '>=' or '<=', bound).
TARGETS = (
    ('separate', 1000.0, 'deadline_hit_rate', '>=', 0.995),
    ('separate', 1000.0, 'latency_p99_ms', '<=', 1.0),
    ('separate', 500.0, 'deadline_hit_rate', '>=', 0.999),
    ('composed', 1000.0, 'deadline_hit_rate', '>=', 0.999),
    ('composed', 1000.0, 'latency_p99_ms', '<=', 0.5),
)
P50_RATIO_TARGET = 1.3
BUSY_OTHER_CPU = 25.0  # % of one core used by other processes: the figures are disturbed
COMPUTE_TARGET_US = 30.0


class BenchmarkError(RuntimeError):
    """A configuration could not be measured (a process died, the loop never closed, ...)."""


# -- pure helpers ----------------------------------------------------------------------------
def _number(text):
    """Return a diagnostic value as float where it is one, else the text."""
    try:
        value = float(text)
    except ValueError:
        return text
    return value if math.isfinite(value) else text


def combine_windows(windows):
    """
    Combine 1 s diagnostic windows of a plant-like node into the figures of the whole run.

    Each window is a dict with ``start_ns`` and ``end_ns`` (node clock) and the plant's keys.
    Samples per window = achieved_rate_hz * window length (the node's own cycle count); the
    hit rate and achieved rate are exact over all windows; p50 and p99 are the sample-weighted
    means of the windows' percentiles (the pooled samples are not published; the median and
    the worst window's p99 are given as well); max is the largest window maximum.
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


def ratio(value, reference):
    """Return value / reference, or None where either is missing or reference is zero."""
    if isinstance(value, bool) or isinstance(reference, bool):
        return None
    if not isinstance(value, (int, float)) or not isinstance(reference, (int, float)):
        return None
    return None if reference == 0 else value / reference


def ratios(system, baseline):
    """Return every loop figure of the system as a ratio to the baseline's (None if n/a)."""
    out = {key: ratio(system.get(key), baseline.get(key)) for key in LOOP_FIGURES}
    processes = {}
    for name, usage in system.get('processes', {}).items():
        other = baseline.get('processes', {}).get(COUNTERPART.get(name, ''), {})
        processes[name] = {key: ratio(usage.get(key), other.get(key))
                           for key in ('cpu_percent', 'rss_mib')}
    out['processes'] = processes
    return out


def _rclpy_version():
    try:
        return metadata.version('ros-jazzy-rclpy')
    except metadata.PackageNotFoundError:
        pass
    try:
        text = (Path(get_package_share_directory('rclpy')) / 'package.xml').read_text()
        return text.split('<version>', 1)[1].split('</version>', 1)[0].strip()
    except (LookupError, OSError, IndexError):
        return 'unknown'


def _cpu_model():
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info():
    """Return the machine the run was made on: CPU, cores, memory, OS, Python, rclpy, RMW."""
    return {
        'cpu_model': _cpu_model(),
        'logical_cores': psutil.cpu_count(logical=True),
        'physical_cores': psutil.cpu_count(logical=False),
        'memory_gib': round(psutil.virtual_memory().total / 2**30, 2),
        'os': f'{platform.system()} {platform.release()}',
        'python': platform.python_version(),
        'rclpy': _rclpy_version(),
        'rmw': get_rmw_implementation_identifier(),
        'load_average_at_start': [round(v, 2) for v in os.getloadavg()],
        'date': time.strftime('%Y-%m-%d %H:%M:%S %z'),
    }


def lockstep_available():
    """Return True if the plant has the ``lockstep`` parameter (the lockstep mode hook)."""
    return any(param.name == LOCKSTEP_PARAM for param in HydraulicPlantNode.PARAMS)


# -- formatting ------------------------------------------------------------------------------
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


def _table(header, rows):
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    lines += ['| ' + ' | '.join(str(cell) for cell in row) + ' |' for row in rows]
    return lines


def evaluate_targets(report):
    """Return rows (what, value, target, 'met'/'missed'/'n/a') of the issue 5 targets."""
    rows = []
    configs = {(c['layout'], c['rate_hz']): c for c in report['configurations']}
    for layout, rate, figure, sense, bound in TARGETS:
        config = configs.get((layout, rate))
        value = None if config is None else (config.get('system') or {}).get(figure)
        met = 'n/a' if value is None else (
            'met' if (value >= bound if sense == '>=' else value <= bound) else 'missed')
        shown = _percent(value) if figure == 'deadline_hit_rate' else _f(value, '.3f', ' ms')
        bound_text = f'{100 * bound:g} %' if figure == 'deadline_hit_rate' else f'{bound:g} ms'
        rows.append((f'{layout} {rate:g} Hz {figure}', shown, f'{sense} {bound_text}', met))
    for config in report['configurations']:
        value = (config.get('ratio') or {}).get('latency_p50_ms')
        met = 'n/a' if value is None else ('met' if value <= P50_RATIO_TARGET else 'missed')
        rows.append((f'{config["layout"]} {config["rate_hz"]:g} Hz latency p50 system/ring',
                     _f(value, '.2f', 'x'), f'<= {P50_RATIO_TARGET:g}x', met))
    compute = report.get('compute') or {}
    value = (compute.get('sum_us') or {}).get('median')
    met = 'n/a' if value is None else ('met' if value <= COMPUTE_TARGET_US else 'missed')
    rows.append(('compute fusion + controller + allocator (median)', _f(value, '.1f', ' us'),
                 f'<= {COMPUTE_TARGET_US:g} us', met))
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
                  'ring: each sample sent as soon as the previous one is answered.', '']
    rows = []
    for layout, entry in (report.get('lockstep') or {}).items():
        rows.append([layout, _f(entry.get('system'), '.0f'), _f(entry.get('baseline'), '.0f'),
                     _f(entry.get('ratio'), '.3f', 'x')])
    lines += _table(['layout', 'system', 'baseline', 'ratio'], rows)
    lines += ['', '## Targets (issue 5, for reference)', '']
    lines += _table(['figure', 'value', 'target', ''], evaluate_targets(report))
    return '\n'.join(lines) + '\n'


# -- processes and observation ---------------------------------------------------------------
def executable(name):
    """Return the installed executable of dualjoint_ros, found as ros2 run finds it."""
    return os.path.join(get_package_prefix('dualjoint_ros'), 'lib', 'dualjoint_ros', name)


def child_environment(domain_id):
    """Return the environment of the measured processes: own domain, localhost discovery."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    env.pop('ROS_PYTHON_CHECK_FIELDS', None)  # production setting: no field checks
    return env


class MeasuredProcessGroup(ProcessGroup):
    """The processes of one configuration, with their CPU and memory (psutil)."""

    def __init__(self, env, log_dir):
        """Keep the environment and log folder; a process that exits is a BenchmarkError."""
        super().__init__(env, log_dir, BenchmarkError)

    def start(self, label, argv):
        """Start argv, output to <log_dir>/<label>.log, and watch its resources."""
        process = super().start(label, argv)
        process.ps = psutil.Process(process.pid)
        return process

    def snapshot(self):
        """Return (monotonic time, {label: CPU seconds}) of the running processes."""
        cpu = {}
        for process in self.started.values():
            try:
                times = process.ps.cpu_times()
            except psutil.Error:
                continue
            cpu[process.label] = times.user + times.system
        machine = psutil.cpu_times()
        cpu[MACHINE] = sum(machine) - machine.idle - getattr(machine, 'iowait', 0.0)
        own = psutil.Process().cpu_times()
        cpu[OBSERVER] = own.user + own.system
        return time.monotonic(), cpu

    def usage(self, start, end):
        """
        Return the CPU use between two snapshots and the memory now.

        ({label: {cpu_percent, rss_mib}}, {machine_cpu_percent, other_cpu_percent,
        observer_cpu_percent}): CPU in % of one core; "other" is what the machine did besides
        these processes and this benchmark (other load on a shared machine).
        """
        (begin, cpu_begin), (finish, cpu_end) = start, end
        wall = finish - begin
        usage = {}
        for process in self.started.values():
            label = process.label
            try:
                rss = process.ps.memory_info().rss / 2**20
            except psutil.Error:
                rss = None
            cpu = None
            if label in cpu_begin and label in cpu_end and wall > 0:
                cpu = 100.0 * (cpu_end[label] - cpu_begin[label]) / wall
            usage[label] = {'cpu_percent': cpu, 'rss_mib': rss}
        load = {'machine_cpu_percent': None, 'other_cpu_percent': None,
                'observer_cpu_percent': None}
        if wall > 0:
            machine = 100.0 * (cpu_end[MACHINE] - cpu_begin[MACHINE]) / wall
            observer = 100.0 * (cpu_end[OBSERVER] - cpu_begin[OBSERVER]) / wall
            ours = sum(u['cpu_percent'] for u in usage.values() if u['cpu_percent'] is not None)
            load = {'machine_cpu_percent': machine, 'observer_cpu_percent': observer,
                    'other_cpu_percent': max(machine - ours - observer, 0.0)}
        return usage, load


class DiagnosticsWatch:
    """Collect the /diagnostics windows of one node, from a private context on a domain."""

    def __init__(self, domain_id, node_name):
        """Join the domain and subscribe to /diagnostics."""
        self.node_name = node_name
        self.windows = []
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('loop_benchmark', context=self.context,
                                      start_parameter_services=False)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self.on_diagnostics, 50)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def on_diagnostics(self, msg):
        """Keep the watched node's window: node-clock end time, arrival time, key/values."""
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        for status in msg.status:
            if status.name.rsplit('/', 1)[-1] != self.node_name:
                continue
            window = {key_value.key: _number(key_value.value) for key_value in status.values}
            window.update(end_ns=stamp, arrival_s=time.monotonic(),
                          ok=status.level == DiagnosticStatus.OK, message=status.message)
            self.windows.append(window)

    def spin(self, seconds):
        """Process callbacks for about seconds."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(end - time.monotonic(), 0.0)))

    def close(self):
        """Leave the domain."""
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _params_file(path, params):
    """Write a --params-file YAML of {node: {name: value}} (scalars only)."""
    lines = []
    for node, values in params.items():
        lines += [f'{node}:', '  ros__parameters:']
        for name, value in values.items():
            text = ('true' if value else 'false') if isinstance(value, bool) else repr(value)
            lines.append(f'    {name}: {text}')
    path.write_text('\n'.join(lines) + '\n')
    return path


def _lockstep_params(log_dir):
    """Return the params file that puts the system in lockstep (see LOCKSTEP_CONFIG)."""
    try:
        path = Path(get_package_share_directory('dualjoint_ros')) / 'config' / LOCKSTEP_CONFIG
    except LookupError:
        path = None
    if path is not None and path.is_file():
        return path
    return _params_file(log_dir / LOCKSTEP_CONFIG, LOCKSTEP_SYSTEM_PARAMS)


def lockstep_plant_rate(path):
    """Return the plant's rate_hz (simulated time) in a lockstep params file, or its default."""
    try:
        with open(path) as stream:
            values = yaml.safe_load(stream) or {}
        return float(values['hydraulic_plant']['ros__parameters']['rate_hz'])
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError):
        return next(float(p.default) for p in HydraulicPlantNode.PARAMS if p.name == 'rate_hz')


def commands(subject, layout, rate_hz, log_dir, lockstep=False, params_files=()):
    """
    Return [(label, argv)] of the processes of one configuration.

    The system gets the lockstep set-up (if asked), then ``params_files`` (extra settings to
    measure), then (not in lockstep) the rate and the reference preview step 1 / rate.  The
    ring runs at rate_hz, or in lockstep as fast as its answers come.
    """
    if subject == 'system':
        ros_args = ['--ros-args']
        if lockstep:  # the project's lockstep set-up as it is (its own plant and reference rate)
            ros_args += ['--params-file', str(_lockstep_params(log_dir))]
        for path in params_files:
            ros_args += ['--params-file', str(Path(path).resolve())]
        if not lockstep:
            params = {'hydraulic_plant': {'rate_hz': float(rate_hz)},
                      # the reference preview on the plant's sample grid, as config/ advises
                      'reference_generator': {'preview_step': 1.0 / rate_hz}}
            ros_args += ['--params-file', str(_params_file(log_dir / 'params.yaml', params))]
        if layout == 'composed':
            return [('system', [executable('system'), *ros_args])]
        return [(name, [executable(name), *ros_args]) for name in SYSTEM_NODES]
    ring = [executable('relay_ring'), '--rate', repr(float(rate_hz))] + (
        ['--lockstep'] if lockstep else [])
    if layout == 'composed':
        return [('relay_ring', [*ring, '--layout', 'composed'])]
    return [(name, [*ring, '--layout', 'separate', '--role', name.replace('ring_', '')])
            for name in RING_NODES]


def _say(text, end='\n'):
    print(text, end=end, flush=True)


def run_configuration(subject, layout, rate_hz, domain_id, options, log_dir, lockstep=False):
    """
    Start one configuration, wait for the loop to close, skip the warm-up, measure, stop.

    Returns the combined figures plus per-process CPU and memory, and the raw windows; the
    processes are stopped whatever happens (error, Ctrl-C).
    """
    log_dir.mkdir(parents=True, exist_ok=True)
    duration = options.lockstep_duration if lockstep else options.duration
    count = max(1, int(round(duration / DIAGNOSTICS_PERIOD)))
    watch = DiagnosticsWatch(domain_id, SOURCE_NODE[subject])
    group = MeasuredProcessGroup(child_environment(domain_id), log_dir)
    began = time.monotonic()
    try:
        for label, argv in commands(subject, layout, rate_hz, log_dir, lockstep,
                                    options.system_params_file):
            group.start(label, argv)
        _say('starting', end='')
        closed = _wait_for(watch, group, options.startup_timeout, lambda w: w['ok'] and (
            'latency_p50_ms' in w))
        if closed is None:
            raise BenchmarkError(f'the loop did not close within {options.startup_timeout} s'
                                 f' (last windows: {watch.windows[-2:]})')
        startup = time.monotonic() - began
        _say(f', closed after {startup:.1f} s, warm-up', end='')
        warm_until = watch.windows[closed]['end_ns'] + int((options.warmup - 0.1) * 1e9)
        marker = _wait_for(watch, group, options.warmup + 10.0,
                           lambda w: w['end_ns'] >= warm_until, after=closed)
        if marker is None:
            raise BenchmarkError('no diagnostics after the warm-up')
        start_usage = group.snapshot()
        _say(', measuring ', end='')
        measured = []
        while len(measured) < count:
            index = _wait_for(watch, group, 10.0 * DIAGNOSTICS_PERIOD, lambda w: True,
                              after=marker + len(measured))
            if index is None:
                raise BenchmarkError('diagnostics stopped arriving')
            previous, window = watch.windows[index - 1], watch.windows[index]
            measured.append(dict(window, start_ns=previous['end_ns'],
                                 wall_s=window['arrival_s'] - previous['arrival_s']))
            _say('.', end='')
        usage, load = group.usage(start_usage, group.snapshot())
    finally:
        group.stop_all()
        watch.close()
    figures = combine_windows(measured)
    wall = sum(w['wall_s'] for w in measured)
    figures['cycles_per_wall_second'] = figures['samples'] / wall if wall > 0 else None
    cpu = [u['cpu_percent'] for u in usage.values() if u['cpu_percent'] is not None]
    rss = [u['rss_mib'] for u in usage.values() if u['rss_mib'] is not None]
    figures.update(
        cpu_total_percent=sum(cpu) if cpu else None, cpu_max_percent=max(cpu) if cpu else None,
        rss_total_mib=sum(rss) if rss else None, processes=usage, **load,
        domain_id=domain_id, startup_s=startup,
        windows_raw=[{k: v for k, v in w.items() if k != 'arrival_s'} for w in measured])
    return figures


def _wait_for(watch, group, timeout, predicate, after=-1):
    """Spin until a window after index `after` satisfies predicate; return its index."""
    end = time.monotonic() + timeout
    while True:
        for index in range(after + 1, len(watch.windows)):
            if predicate(watch.windows[index]):
                return index
        if time.monotonic() >= end:
            return None
        group.check_alive()
        watch.spin(0.1)


# -- per-sample compute ----------------------------------------------------------------------
COMPUTE_ROWS = (
    ('fusion_us', 'sensor_fusion on_actuators'),
    ('controller_us', 'joint_controller on_state'),
    ('allocator_us', 'force_allocator on_actuators + on_effort'),
    ('sum_us', 'sum (fusion + controller + allocator)'),
    ('controller_on_reference_us', 'joint_controller on_reference (once per reference msg)'),
    ('plant_simulate_us', "hydraulic_plant: simulate one period (on the answer's arrival)"),
    ('plant_tick_us', 'hydraulic_plant tick: build + publish the sample (truth unsubscribed)'),
)
COMPUTE_INPUT_TIMEOUT = 10.0  # s
COMPUTE_RELAY = {'fusion_us': 'relay_1_us', 'controller_us': 'relay_2_us',
                 'allocator_us': 'relay_3_us', 'sum_us': 'relay_sum_us'}


def _stats(samples_ns):
    """Return median, p99 and mean of durations in ns, in microseconds."""
    return {'median': percentile(samples_ns, 50) * 1e-3, 'p99': percentile(samples_ns, 99) * 1e-3,
            'mean': sum(samples_ns) / len(samples_ns) * 1e-3}


def _capture(publisher):
    """Make publisher keep what it publishes (in box[0]), still publishing it."""
    box = [None]
    real = publisher.publish

    def publish(msg):
        real(msg)
        box[0] = msg
    publisher.publish = publish
    return box


def measure_compute(iterations, rate_hz, domain_id, warmup=500, profile='sine'):
    """
    Time the per-sample handlers of fusion, controller and allocator, called directly.

    The five node objects are built in a private context (nothing else on its domain) and
    driven in an in-process closed loop: the plant core advances one period with the last force
    command, its sample goes to SensorFusionNode.on_actuators, the joint/state published goes to
    JointControllerNode.on_state, the sample and the effort command to ForceAllocatorNode
    (on_actuators: its actuator health check; on_effort), whose force command closes the loop;
    the reference comes from ReferenceGeneratorNode at its own rate.  The ring's relays are
    timed on the same messages.  Returns median/p99/mean in microseconds of each handler and of
    their sum.
    """
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    period = 1.0 / rate_hz
    nodes = []
    try:
        def build(node_class, **params):
            node = node_class(context=context, parameter_overrides=[
                Parameter(name, value=value) for name, value in params.items()])
            nodes.append(node)
            return node

        plant = build(HydraulicPlantNode, rate_hz=float(rate_hz))
        # A long input timeout: a stall of the machine must not send a node to its safe
        # output mid-timing (the timeout is a comparison; it costs the same either way).
        fusion = build(SensorFusionNode, input_timeout=COMPUTE_INPUT_TIMEOUT)
        controller = build(JointControllerNode, input_timeout=COMPUTE_INPUT_TIMEOUT)
        allocator = build(ForceAllocatorNode, input_timeout=COMPUTE_INPUT_TIMEOUT)
        reference = build(ReferenceGeneratorNode, profile=profile, preview_step=period)
        relays = [build(cls) for cls in (RingRelay1, RingRelay2, RingRelay3)]
        joint_state, effort, force = (_capture(node.publisher)
                                      for node in (fusion, controller, allocator))
        actuators = _capture(plant.state_publisher)
        reference_every = max(1, int(round(rate_hz / reference.params['rate_hz'])))
        keys = ('fusion_us', 'controller_us', 'allocator_us', 'sum_us',
                'controller_on_reference_us', 'plant_simulate_us', 'plant_tick_us',
                'relay_1_us', 'relay_2_us',
                'relay_3_us', 'relay_sum_us')
        times = {key: [] for key in keys}
        clock = time.perf_counter_ns
        stamp = plant.now_ns()
        period_ns = int(round(period * 1e9))
        command = (0.0, 0.0)
        core = plant.plant
        for index in range(warmup + iterations):
            keep = index >= warmup
            stamp += period_ns
            if index % reference_every == 0:
                msg = reference_to_msg(reference.preview(stamp))
                t_0 = clock()
                controller.on_reference(msg)
                if keep:
                    times['controller_on_reference_us'].append(clock() - t_0)
            t_s = clock()
            core.advance(command[0], command[1], period)
            t_0 = clock()
            plant.publish_sample(stamp)
            t_1 = clock()
            sample = actuators[0]
            fusion.on_actuators(sample)
            t_2 = clock()
            controller.on_state(joint_state[0])
            t_3 = clock()
            allocator.on_actuators(sample)
            allocator.on_effort(effort[0])
            t_5 = clock()
            relays[0].on_message(sample)
            t_6 = clock()
            relays[1].on_message(joint_state[0])
            t_7 = clock()
            relays[2].on_message(effort[0])
            t_8 = clock()
            received = force_command_from_msg(force[0])
            command = (received.force_1, received.force_2)
            if keep:
                for key, value in (
                        ('plant_simulate_us', t_0 - t_s), ('plant_tick_us', t_1 - t_0),
                        ('fusion_us', t_2 - t_1),
                        ('controller_us', t_3 - t_2),
                        ('allocator_us', t_5 - t_3), ('sum_us', t_5 - t_1),
                        ('relay_1_us', t_6 - t_5), ('relay_2_us', t_7 - t_6),
                        ('relay_3_us', t_8 - t_7), ('relay_sum_us', t_8 - t_5)):
                    times[key].append(value)
        total = warmup + iterations
        for node in (fusion, controller, allocator):
            if node.cycles != total:
                raise BenchmarkError(
                    f'{node.get_name()} left its normal path ({node.cycles} of {total} samples '
                    'computed): the compute figures would time a safe-output path')
        result = {key: _stats(values) for key, values in times.items()}
        result.update(iterations=iterations, rate_hz=rate_hz, profile=profile,
                      field_checks=bool(getattr(joint_state[0], '_check_fields', False)),
                      final_angle_rad=core.gamma)
        return result
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown(context=context)


# -- main ------------------------------------------------------------------------------------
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
            or args.compute_iterations < 1:
        parser.error('--duration and --lockstep-duration must be > 0, --warmup >= 0, '
                     '--compute-iterations >= 1')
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


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _summary(figures):
    if 'error' in figures:
        return f' error: {figures["error"][:200]}'
    other = figures.get('other_cpu_percent')
    busy = f' (machine busy: other load {other:.0f} %)' if other and other > BUSY_OTHER_CPU \
        else ''
    return (f' hits {_percent(figures["deadline_hit_rate"])}, '
            f'{figures["achieved_rate_hz"]:.1f} Hz, latency p50/p99 '
            f'{_f(figures["latency_p50_ms"])}/{_f(figures["latency_p99_ms"])} ms, '
            f'CPU {_f(figures["cpu_total_percent"], ".0f")} %{busy}')


def wait_for_quiet_machine(timeout):
    """
    Wait up to timeout s until other processes use less than BUSY_OTHER_CPU % of a core.

    Samples the whole machine's CPU over 1 s at a time; returns the last load seen (% of one
    core).  For shared machines: a configuration measured during another job's burst is
    disturbed.
    """
    began = time.monotonic()
    own = psutil.Process()
    while True:
        before = own.cpu_times()
        busy = psutil.cpu_percent(interval=1.0) * (psutil.cpu_count() or 1)
        after = own.cpu_times()
        load = max(busy - 100.0 * (after.user + after.system - before.user - before.system),
                   0.0)
        waited = time.monotonic() - began
        if load < BUSY_OTHER_CPU or waited >= timeout:
            if waited > 1.5:
                _say(f'(waited {waited:.0f} s for a quiet machine: other load {load:.0f} %) ',
                     end='')
            return load


def _measure(subject, layout, rate, domains, args, log_root, lockstep=False):
    tag = f'{rate:g}hz_{layout}_{subject}' + ('_lockstep' if lockstep else '')
    if args.quiet_wait > 0:
        wait_for_quiet_machine(args.quiet_wait)
    try:
        return run_configuration(subject, layout, rate, domains.take(), args,
                                 log_root / tag, lockstep)
    except BenchmarkError as error:
        return {'error': str(error)}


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
        domains = _Domains(args.domain_id_base, len(plan) + len(lockstep_runs) + 1)
    except ValueError as error:
        print(f'loop_benchmark: {error}', file=sys.stderr)
        return 2
    report = {'machine': machine_info(),
              'settings': {'rates_hz': args.rates, 'layouts': args.layouts,
                           'duration_s': args.duration, 'warmup_s': args.warmup,
                           'lockstep_duration_s': args.lockstep_duration,
                           'compute_iterations': args.compute_iterations,
                           'quiet_wait_s': args.quiet_wait,
                           'system_params_files': [str(Path(p).resolve())
                                                   for p in args.system_params_file],
                           'lockstep_available': lockstep_available()},
              'configurations': [], 'compute': None, 'lockstep': {}}
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    failed = False
    try:
        _say(f'loop_benchmark: {len(plan)} configurations of {args.duration:g} s '
             f'(+{args.warmup:g} s warm-up), {len(lockstep_runs)} lockstep runs; '
             f'machine: {report["machine"]["cpu_model"]}, '
             f'{report["machine"]["logical_cores"]} cores')
        _say(f'[compute] timing handlers over {args.compute_iterations} samples ...', end='')
        try:
            report['compute'] = measure_compute(args.compute_iterations, max(args.rates),
                                                domains.take())
            _say(f' sum {report["compute"]["sum_us"]["median"]:.1f} us (median)')
        except BenchmarkError as error:
            report['compute'] = {'error': str(error)}
            failed = True
            _say(f' error: {error}')
        configs = {}
        for number, (rate, layout, subject) in enumerate(plan, 1):
            _say(f'[{number:2d}/{len(plan)}] {subject:8s} {layout:8s} {rate:6g} Hz: ', end='')
            figures = _measure(subject, layout, rate, domains, args, log_root)
            failed |= 'error' in figures
            _say(_summary(figures))
            config = configs.setdefault((rate, layout), {'rate_hz': rate, 'layout': layout})
            config[subject] = figures
            if subject == SUBJECTS[-1]:
                config['ratio'] = ratios(config.get('system', {}), config.get('baseline', {}))
                report['configurations'].append(config)
        for layout in args.layouts:
            entry = {'system': None if lockstep_available() else LOCKSTEP_NOT_AVAILABLE,
                     'baseline': None, 'ratio': None}
            for subject in SUBJECTS:
                if (layout, subject) not in lockstep_runs:
                    continue
                _say(f'[lockstep] {subject:8s} {layout:8s}: ', end='')
                figures = _measure(subject, layout, max(args.rates), domains, args, log_root,
                                   lockstep=True)
                failed |= 'error' in figures
                _say(f' error: {figures["error"][:300]}' if 'error' in figures
                     else f' {figures["cycles_per_wall_second"]:.0f} cycles/s')
                entry[subject] = figures.get('cycles_per_wall_second')
                entry[f'{subject}_figures'] = figures
            entry['ratio'] = ratio(entry['system'], entry['baseline'])
            if lockstep_available():
                config = _lockstep_params(log_root)
                entry['system_config'] = str(config)
                entry['system_plant_rate_hz'] = lockstep_plant_rate(config)
            report['lockstep'][layout] = entry
    except KeyboardInterrupt:
        _say('\ninterrupted: every started process was stopped; partial results written')
        signal.signal(signal.SIGTERM, previous)
        report['interrupted'] = True
        _write(report, output)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
    markdown = _write(report, output)
    _say('')
    _say(markdown)
    _say(f'written: {output / "benchmark.md"}, {output / "benchmark.json"} (logs in {log_root})')
    return 1 if failed else 0


def _write(report, output):
    output.mkdir(parents=True, exist_ok=True)
    (output / 'benchmark.json').write_text(json.dumps(report, indent=1) + '\n')
    markdown = render_markdown(report)
    (output / 'benchmark.md').write_text(markdown)
    return markdown


if __name__ == '__main__':
    sys.exit(main())
