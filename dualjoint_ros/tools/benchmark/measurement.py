"""
The measurement of one loop benchmark configuration: its processes, their /diagnostics, CPU.

``run_configuration`` starts the system's or the relay ring's processes on a fresh
ROS_DOMAIN_ID restricted to localhost, waits for the loop to close, keeps every 1 s window of
the plant's (or ring source's) /diagnostics from then on, skips the warm-up, measures, and
stops every process whatever happens.  ``machine_info`` and ``wait_for_quiet_machine`` say
what the run was made on and under which load.
"""

from importlib import metadata
import math
import os
from pathlib import Path
import platform
import time

from ament_index_python.packages import get_package_prefix, get_package_share_directory
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import psutil
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.utilities import get_rmw_implementation_identifier
import yaml

from dualjoint_ros.nodes.hydraulic_plant import HydraulicPlantNode
from dualjoint_ros.nodes.node_diagnostics import DIAGNOSTICS_PERIOD
from dualjoint_ros.tools.benchmark.figures import (
    BenchmarkError,
    BUSY_OTHER_CPU,
    combine_windows,
    RING_NODES,
    settling,
    SOURCE_NODE,
    SYSTEM_NODES,
)
from dualjoint_ros.tools.processes import ProcessGroup, write_params_file
from msg_adapters import node_statuses

__all__ = ['child_environment', 'commands', 'DiagnosticsWatch', 'lockstep_available',
           'lockstep_params', 'lockstep_plant_rate', 'machine_info', 'MeasuredProcessGroup',
           'run_configuration', 'say', 'wait_for_quiet_machine']

# Hook for the lockstep mode being added to the plant: a bool plant parameter of this name.
LOCKSTEP_PARAM = 'lockstep'
# The system's lockstep set-up: the project's config/lockstep.yaml (installed in share/), or,
# where it is missing, the same parameters (node -> {name: value}).
LOCKSTEP_CONFIG = 'lockstep.yaml'
LOCKSTEP_SYSTEM_PARAMS = {'/**': {'use_sim_time': True},
                          'hydraulic_plant': {'use_sim_time': False, LOCKSTEP_PARAM: True},
                          'reference_generator': {'rate_hz': 500.0}}
MACHINE, OBSERVER = '<machine>', '<observer>'  # snapshot entries besides the processes


def _number(text):
    """Return a diagnostic value as float where it is one, else the text."""
    try:
        value = float(text)
    except ValueError:
        return text
    return value if math.isfinite(value) else text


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
                say(f'(waited {waited:.0f} s for a quiet machine: other load {load:.0f} %) ',
                     end='')
            return load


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
        for status, values in node_statuses(msg, self.node_name):
            window = {key: _number(value) for key, value in values.items()}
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


def lockstep_params(log_dir):
    """Return the params file that puts the system in lockstep (see LOCKSTEP_CONFIG)."""
    try:
        path = Path(get_package_share_directory('dualjoint_ros')) / 'config' / LOCKSTEP_CONFIG
    except LookupError:
        path = None
    if path is not None and path.is_file():
        return path
    return write_params_file(log_dir / LOCKSTEP_CONFIG, LOCKSTEP_SYSTEM_PARAMS)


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
            ros_args += ['--params-file', str(lockstep_params(log_dir))]
        for path in params_files:
            ros_args += ['--params-file', str(Path(path).resolve())]
        if not lockstep:
            params = {'hydraulic_plant': {'rate_hz': float(rate_hz)},
                      # the reference preview on the plant's sample grid, as config/ advises
                      'reference_generator': {'preview_step': 1.0 / rate_hz}}
            ros_args += ['--params-file', str(write_params_file(log_dir / 'params.yaml', params))]
        if layout == 'composed':
            return [('system', [executable('system'), *ros_args])]
        return [(name, [executable(name), *ros_args]) for name in SYSTEM_NODES]
    ring = [executable('relay_ring'), '--rate', repr(float(rate_hz))] + (
        ['--lockstep'] if lockstep else [])
    if layout == 'composed':
        return [('relay_ring', [*ring, '--layout', 'composed'])]
    return [(name, [*ring, '--layout', 'separate', '--role', name.replace('ring_', '')])
            for name in RING_NODES]


def say(text, end='\n'):
    """Print progress at once (the benchmark runs for minutes)."""
    print(text, end=end, flush=True)


def run_configuration(subject, layout, rate_hz, domain_id, options, log_dir, lockstep=False):
    """
    Start one configuration, wait for the loop to close, skip the warm-up, measure, stop.

    Returns the combined figures plus per-process CPU and memory, the settling of the timing
    after the loop closed (``settle_s``, ``transient``: figures.settling over every window
    from the closing one to the last measured), and the raw windows (``startup_windows_raw``:
    the closing one and the warm-up; ``windows_raw``: the measured ones); the processes are
    stopped whatever happens (error, Ctrl-C).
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
        say('starting', end='')
        closed = _wait_for(watch, group, options.startup_timeout, lambda w: w['ok'] and (
            'latency_p50_ms' in w))
        if closed is None:
            raise BenchmarkError(f'the loop did not close within {options.startup_timeout} s'
                                 f' (last windows: {watch.windows[-2:]})')
        startup = time.monotonic() - began
        say(f', closed after {startup:.1f} s, warm-up', end='')
        warm_until = watch.windows[closed]['end_ns'] + int((options.warmup - 0.1) * 1e9)
        marker = _wait_for(watch, group, options.warmup + 10.0,
                           lambda w: w['end_ns'] >= warm_until, after=closed)
        if marker is None:
            raise BenchmarkError('no diagnostics after the warm-up')
        start_usage = group.snapshot()
        say(', measuring ', end='')
        measured = []
        while len(measured) < count:
            index = _wait_for(watch, group, 10.0 * DIAGNOSTICS_PERIOD, lambda w: True,
                              after=marker + len(measured))
            if index is None:
                raise BenchmarkError('diagnostics stopped arriving')
            previous, window = watch.windows[index - 1], watch.windows[index]
            measured.append(dict(window, start_ns=previous['end_ns'],
                                 wall_s=window['arrival_s'] - previous['arrival_s']))
            say('.', end='')
        usage, load = group.usage(start_usage, group.snapshot())
    finally:
        group.stop_all()
        watch.close()
    figures = combine_windows(measured)
    observed = watch.windows[closed:marker + 1] + measured
    figures.update(settling(observed, measured))
    wall = sum(w['wall_s'] for w in measured)
    figures['cycles_per_wall_second'] = figures['samples'] / wall if wall > 0 else None
    cpu = [u['cpu_percent'] for u in usage.values() if u['cpu_percent'] is not None]
    rss = [u['rss_mib'] for u in usage.values() if u['rss_mib'] is not None]
    figures.update(
        cpu_total_percent=sum(cpu) if cpu else None, cpu_max_percent=max(cpu) if cpu else None,
        rss_total_mib=sum(rss) if rss else None, processes=usage, **load,
        domain_id=domain_id, startup_s=startup,
        startup_windows_raw=[_raw(w) for w in watch.windows[closed:marker + 1]],
        windows_raw=[_raw(w) for w in measured])
    return figures


def _raw(window):
    """Return a window as kept in the report (without its arrival on this machine's clock)."""
    return {key: value for key, value in window.items() if key != 'arrival_s'}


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


