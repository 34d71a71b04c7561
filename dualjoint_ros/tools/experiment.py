"""
experiment: run named scenarios end to end over the real nodes in lockstep, then analyse them.

For every run of a scenario it starts the five node executables (each its own process; the
plant in lockstep, the others on its /clock) with params files generated on top of
config/dualjoint.yaml and config/lockstep.yaml, on a ROS domain of its own with LOCALHOST
discovery; records the loop with the ``recorder`` executable (a subprocess, MCAP bag); lets the
simulation run until the scenario's simulated duration is reached (the plant's simulated time,
from /diagnostics); stops every process it started (also on an error, Ctrl-C or SIGTERM); then
reads the bag with rosbags and writes, per run, a PNG (angle, tracking error, actuator forces)
and a CSV of the samples, and for all runs one Markdown summary (table and the verdicts on the
paper's claims).  A run whose bag misses a sample, or whose plant had to advance without an
answer, is repeated (lockstep runs repeat sample for sample).

    experiment --list
    experiment paper-fig5 allocation [--quick] [--output-dir docs/experiments]
    experiment --all
    experiment --all --reanalyse     (only the analysis, from the bags of the last run)

Scenarios never change to make a claim pass: their parameters are fixed here and documented
in the summary; a claim that does not reproduce is reported as such, with the reason.
"""

import argparse
from dataclasses import dataclass, field
import math
import os
from pathlib import Path
import re
import shutil
import signal
import sys
import time

import yaml

from dualjoint_ros.tools import experiment_analysis as analysis
from dualjoint_ros.tools.processes import ProcessGroup, raise_interrupt, write_params_file

NODES = ('hydraulic_plant', 'sensor_fusion', 'joint_controller', 'force_allocator',
         'reference_generator')
RECORDED_TOPICS = ('joint/true_state', 'joint/reference', 'actuators/force_command',
                   'joint/effort_command', 'actuators/state', '/diagnostics', '/clock')
PLANT = 'hydraulic_plant'
LAST_NODE = 'joint_controller'  # started once the recorder hears the others
NS = 1_000_000_000
STOP_MARGIN = 0.02  # s: run this much simulated time past the duration before stopping
START_TIMEOUT = 90.0  # s (wall) for the processes to appear in the ROS graph
# s (wall) without simulated time advancing: the run has failed.  90 s, not 30: a mixsyn
# joint_controller imports python-control, scipy and slycot and makes its design before it
# answers the first sample, 39 s after it joined the graph on the loaded 2-core machine.
STALL_TIMEOUT = 90.0
RECORD_RETRIES = 3  # repetitions of a run whose bag misses samples or that timed out
_TIMEOUT_LINE = re.compile(r'lockstep: no force command for sample (\d+) ns')
DOMAIN_RANGE = 200  # domains 1..200 (LOCALHOST discovery)
SUMMARY_NAME = 'summary.md'
LAW_NAMES = {'pd': 'PD', 'pid': 'PID', 'hinf': 'H-infinity', 'mixsyn': 'mixsyn'}


class ExperimentError(RuntimeError):
    """A run could not be carried out (a process died, the loop never started, a stall)."""


# -- scenarios ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Reference:
    """The reference_generator settings of a run (profile and its parameters)."""

    profile: str
    offset: float = 0.785
    amplitude: float = 0.3
    frequency_hz: float = 0.5
    duration: float = 1.0

    def params(self):
        """Return the reference_generator parameters."""
        return {'profile': self.profile, 'offset': self.offset, 'amplitude': self.amplitude,
                'frequency_hz': self.frequency_hz, 'duration': self.duration}

    def describe(self):
        """Return a one-line description."""
        if self.profile == 'smooth_move':
            return (f'minimum-jerk step of {self.amplitude:g} rad over {self.duration:g} s '
                    f'from {self.offset:g} rad')
        if self.profile == 'sine':
            return (f'sine of {self.amplitude:g} rad at {self.frequency_hz:g} Hz about '
                    f'{self.offset:g} rad')
        return f'{self.profile} (offset {self.offset:g} rad, amplitude {self.amplitude:g} rad)'

    @property
    def is_step(self):
        """Return True for step-like profiles (a settling time is defined)."""
        return self.profile in ('step', 'smooth_move')

    @property
    def steady_from(self):
        """Return the end of the first period of a sine (s), else None."""
        return 1.0 / self.frequency_hz if self.profile == 'sine' else None


# Paper scenarios **[estimate]**: the paper's trajectories are not published; physics.md suggests
# a 0.3-0.5 rad smooth step or a 0.3 rad sine at 0.5-2 Hz around 45 deg.  The smooth step was
# chosen (a "joint angle response" as Figures 5 and 6 show, and a settling time is defined).
PAPER_REFERENCE = Reference('smooth_move', offset=0.785, amplitude=0.3, duration=0.5)
# Allocation scenario: physics.md's demanding case, 0.3 rad at 2 Hz (about 34 N m of inertial
# torque at I = 0.71, near the attainable 25-41 N m).  The sine starts with a velocity step of
# 3.77 rad/s at 45 deg (where |j_1| = |j_2| and every allocation gives the same forces), so the
# peak force is also reported after the first period.
TORQUE_REFERENCE = Reference('sine', offset=0.785, amplitude=0.3, frequency_hz=2.0)
PAPER_DURATION = 4.0  # s of simulated time
ALLOCATION_DURATION = 3.0  # s (6 periods)
QUICK_DURATION = 1.5  # s, --quick (tests)


@dataclass(frozen=True)
class RunSpec:
    """One run: the plant inertia, the controller, the allocation and the reference."""

    name: str
    law: str
    inertia: float
    inertia_estimate: float
    reference: Reference
    duration: float
    allocation: str = 'two_norm'
    blend_weight: float = 0.5
    preload_force: float = 0.0
    acceleration_feedforward: bool = True

    def node_params(self):
        """Return {node: {parameter: value}}: this run's layer over the configuration files."""
        return {
            'hydraulic_plant': {'inertia': float(self.inertia)},
            'joint_controller': {'controller_type': self.law,
                                 'inertia_estimate': float(self.inertia_estimate),
                                 'acceleration_feedforward': self.acceleration_feedforward},
            'force_allocator': {'mode': self.allocation,
                                'blend_weight': float(self.blend_weight),
                                'preload_force': float(self.preload_force)},
            'reference_generator': self.reference.params(),
        }

    def allocation_label(self):
        """Return the allocation as shown in the summary."""
        if self.allocation == 'blend':
            return f'blend {self.blend_weight:g}'
        if self.allocation == 'preload':
            return f'preload {self.preload_force:g} N'
        return self.allocation

    def describe(self):
        """Return the cells 'law', 'I', 'I_hat', 'allocation' of the summary table."""
        return {'law': LAW_NAMES[self.law], 'I': self.inertia, 'I_hat': self.inertia_estimate,
                'allocation': self.allocation_label()}

    def title(self):
        """Return a one-line title for progress lines and figures."""
        ff = ', accel. feedforward' if self.acceleration_feedforward else ''
        return (f'{LAW_NAMES[self.law]}, I = {self.inertia:g}, I_hat = '
                f'{self.inertia_estimate:g}{ff}, {self.allocation_label()}')


@dataclass(frozen=True)
class Scenario:
    """A named group of runs."""

    name: str
    summary: str
    runs: tuple = field(default_factory=tuple)


def _paper_run(name, law, inertia, inertia_estimate):
    return RunSpec(name, law, inertia, inertia_estimate, PAPER_REFERENCE, PAPER_DURATION)


def _allocation_run(mode, **options):
    return RunSpec(f'allocation-{mode}', 'pid', 0.71, 0.71, TORQUE_REFERENCE,
                   ALLOCATION_DURATION, allocation=mode, **options)


SCENARIOS = {scenario.name: scenario for scenario in (
    Scenario('paper-fig5', 'Figure 5: PID, overestimated inertia (I = 0.36, I_hat = 0.71)',
             (_paper_run('paper-fig5', 'pid', 0.36, 0.71),)),
    Scenario('paper-fig6', 'Figure 6: H-infinity lead, overestimated inertia (I = 0.36, '
             'I_hat = 0.71)', (_paper_run('paper-fig6', 'hinf', 0.36, 0.71),)),
    Scenario('paper-underestimated', 'Section 5: underestimated inertia (I = 0.71, '
             'I_hat = 0.2), PID and H-infinity lead',
             (_paper_run('paper-underestimated-pid', 'pid', 0.71, 0.2),
              _paper_run('paper-underestimated-hinf', 'hinf', 0.71, 0.2))),
    Scenario('nominal', 'Nominal inertia (I = I_hat = 0.71): PD, PID and H-infinity lead',
             tuple(_paper_run(f'nominal-{law}', law, 0.71, 0.71)
                   for law in ('pd', 'pid', 'hinf'))),
    Scenario('mixsyn', 'Beyond the paper: the synthesized mixsyn controller in the '
             "paper's three cases (overestimated, underestimated, nominal inertia)",
             (_paper_run('paper-overestimated-mixsyn', 'mixsyn', 0.36, 0.71),
              _paper_run('paper-underestimated-mixsyn', 'mixsyn', 0.71, 0.2),
              _paper_run('nominal-mixsyn', 'mixsyn', 0.71, 0.71))),
    Scenario('allocation', 'Allocation modes on PID nominal under a large-torque sine: '
             '2-norm, infinity-norm, blend 0.5, 2-norm + 100 N preload',
             (_allocation_run('two_norm'), _allocation_run('inf_norm'),
              _allocation_run('blend', blend_weight=0.5),
              _allocation_run('preload', preload_force=100.0))),
)}


# -- processes ----------------------------------------------------------------------------------
def _command(executable):
    """Return the argv that runs a dualjoint_ros executable as `ros2 run` finds it."""
    if shutil.which('ros2'):
        return ['ros2', 'run', 'dualjoint_ros', executable]
    from ament_index_python.packages import get_package_prefix
    return [os.path.join(get_package_prefix('dualjoint_ros'), 'lib', 'dualjoint_ros',
                         executable)]


def config_files():
    """Return the installed config/dualjoint.yaml and config/lockstep.yaml."""
    from ament_index_python.packages import get_package_share_directory
    share = Path(get_package_share_directory('dualjoint_ros')) / 'config'
    return share / 'dualjoint.yaml', share / 'lockstep.yaml'


def merged_parameters(files, layer):
    """Return {node: {parameter: value}} as the nodes see it: files in order, then layer."""
    merged = {name: {} for name in NODES}
    documents = [yaml.safe_load(Path(path).read_text()) for path in files]
    documents.append({node: {'ros__parameters': values} for node, values in layer.items()})
    for document in documents:
        for key, block in (document or {}).items():
            values = (block or {}).get('ros__parameters', {})
            for node in (NODES if key == '/**' else (key,)):
                if node in merged:
                    merged[node].update(values)
    return merged


# -- watching the run ---------------------------------------------------------------------------
class Watcher:
    """
    A node in a private rclpy Context on the run's domain: the ROS graph and the plant's time.

    Simulated time is read from the plant's diagnostics (``sim_time_s``, 1 Hz on the steady
    clock), which costs nothing next to a 500 Hz /clock subscription on a loaded machine.
    """

    def __init__(self, domain_id):
        """Create the context and node; subscribe to /diagnostics."""
        from diagnostic_msgs.msg import DiagnosticArray
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('experiment_watch', context=self.context,
                                      start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.sim_time = 0.0
        self.plant_values = {}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 50)

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.name.endswith(PLANT):
                self.plant_values = {kv.key: kv.value for kv in status.values}
                try:
                    self.sim_time = max(self.sim_time, float(self.plant_values['sim_time_s']))
                except (KeyError, ValueError):
                    pass

    def spin(self, seconds):
        """Process callbacks for about seconds (wall)."""
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0.0:
                return
            self.executor.spin_once(timeout_sec=min(left, 0.05))

    def node_names(self):
        """Return the names of the other nodes in the graph."""
        return {name for name, _ in self.node.get_node_names_and_namespaces()
                if name != 'experiment_watch'}

    def close(self):
        """Destroy the node and shut the context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def _domain_candidates(first):
    for offset in range(DOMAIN_RANGE):
        yield 1 + (first - 1 + offset) % DOMAIN_RANGE


def open_quiet_domain(first, probe_time=0.7):
    """Return (domain id, Watcher) of the first domain from first on with no other node."""
    for domain in _domain_candidates(first):
        watcher = Watcher(domain)
        watcher.spin(probe_time)
        if not watcher.node_names():
            return domain, watcher
        watcher.close()
    raise ExperimentError('no quiet ROS domain found')


class Progress:
    """Sim-time progress of one run: an updated line on a terminal, a line a second otherwise."""

    def __init__(self, stream=None):
        """Write to stream (stdout by default)."""
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty()
        self.last = 0.0

    def update(self, sim_s, total_s, cycles_per_s):
        """Report simulated time so far."""
        now = time.monotonic()
        if not self.tty and now - self.last < 0.5:
            return
        self.last = now
        text = (f'    sim {sim_s:5.2f} / {total_s:.2f} s ({100.0 * sim_s / total_s:3.0f} %), '
                f'{cycles_per_s:4.0f} cycles/s')
        self.stream.write(f'\r{text}' if self.tty else f'{text}\n')
        self.stream.flush()

    def done(self):
        """End the progress line."""
        if self.tty:
            self.stream.write('\n')
            self.stream.flush()


# -- one run ------------------------------------------------------------------------------------
@dataclass
class RunResult:
    """What one run produced."""

    spec: RunSpec
    duration: float
    metrics: dict
    missing: int
    csv: Path
    png: Path
    bag: Path
    domain: int
    wall_s: float
    lockstep_timeouts: int
    attempts: int
    samples: list


def _wait_for_graph(watcher, group, names, timeout=START_TIMEOUT):
    deadline = time.monotonic() + timeout
    while not set(names) <= watcher.node_names():
        group.check_alive()
        if time.monotonic() > deadline:
            raise ExperimentError(f'nodes {sorted(set(names) - watcher.node_names())} did not '
                                  f'appear within {timeout:.0f} s')
        watcher.spin(0.1)


def _recorder_counts(group):
    """Return {topic: messages} from the recorder's latest progress line (empty before one)."""
    for line in reversed((group.log_dir / 'recorder.log').read_text().splitlines()):
        if line.startswith('[recorder]') and ' messages ' in line:
            items = line.split(' messages ')[1].split()
            return {name: int(count) for name, _, count in
                    (item.partition('=') for item in items if '=' in item)}
    return {}


def _wait_for_recorder(watcher, group, topics, timeout=START_TIMEOUT):
    deadline = time.monotonic() + timeout
    while not all(_recorder_counts(group).get(topic, 0) > 0 for topic in topics):
        group.check_alive()
        if time.monotonic() > deadline:
            raise ExperimentError(f'the recorder received nothing on {", ".join(topics)} '
                                  f'within {timeout:.0f} s; logs in {group.log_dir}')
        watcher.spin(0.1)


def _simulate(spec, duration, period_ns, run_dir, first_domain, progress):
    """Start, watch and stop the processes of one run; return (domain, wall time)."""
    logs = run_dir / 'logs'
    logs.mkdir(parents=True)
    layer = run_dir / 'params.yaml'
    write_params_file(layer, spec.node_params(), "Generated by experiment: this run's layer "
                      'over config/dualjoint.yaml and config/lockstep.yaml.')
    defaults, lockstep = config_files()
    params = ['--params-file', str(defaults), '--params-file', str(lockstep),
              '--params-file', str(layer)]
    domain, watcher = open_quiet_domain(first_domain)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    group = ProcessGroup(env, logs, ExperimentError)
    started = time.monotonic()
    try:
        group.start('recorder', [*_command('recorder'), '-o', str(run_dir / 'bag'),
                                 '--topics', *RECORDED_TOPICS,
                                 '--ros-args', '-p', 'use_sim_time:=true'])
        # The controller last.  Until it runs the plant re-sends its first sample every
        # 0.1 s and the reference generator its first reference (the loop cannot answer):
        # once the recorder has received both, the controller starts the run, and its first
        # torque waits for the next re-sent sample, time enough for the recorder to match it.
        early = tuple(node for node in NODES if node != LAST_NODE)
        for node in early:
            group.start(node, [*_command(node), '--ros-args', *params])
        _wait_for_graph(watcher, group, ('recorder', *early))
        _wait_for_recorder(watcher, group, ('joint/true_state', 'actuators/state', '/clock',
                                            'joint/reference'))
        group.start(LAST_NODE, [*_command(LAST_NODE), '--ros-args', *params])
        last_time, last_advance = 0.0, time.monotonic()
        first_advance = None
        while watcher.sim_time < duration + STOP_MARGIN:
            watcher.spin(0.1)
            group.check_alive()
            now = time.monotonic()
            if watcher.sim_time != last_time:
                if first_advance is None:
                    first_advance = (now, watcher.sim_time)
                else:
                    rate = ((watcher.sim_time - first_advance[1]) * NS / period_ns
                            / (now - first_advance[0]))
                    progress.update(min(watcher.sim_time, duration), duration, rate)
                last_time, last_advance = watcher.sim_time, now
            elif now - last_advance > STALL_TIMEOUT:
                raise ExperimentError(f'simulated time stalled at {last_time:.3f} s for '
                                      f'{STALL_TIMEOUT:.0f} s; logs in {logs}')
        progress.done()
        # Stop the loop first, let the recorder take what it has received, then close the bag.
        group.stop(NODES[0])
        watcher.spin(0.5)
        if group.stop('recorder') != 0:
            raise ExperimentError(f'the recorder failed; its log:\n{group.tail("recorder")}')
    finally:
        group.stop_all()
        watcher.close()
    return domain, time.monotonic() - started


def lockstep_timeouts(log_path, end_ns):
    """Return the plant's lockstep-timeout warnings for samples up to end_ns (from its log)."""
    count = 0
    for line in Path(log_path).read_text(errors='replace').splitlines():
        match = _TIMEOUT_LINE.search(line)
        if match and int(match.group(1)) <= end_ns:
            count += 1
    return count


def run_one(spec, quick, work_dir, output_dir, first_domain, progress, reanalyse=False):
    """
    Simulate one run, then analyse its bag: CSV, PNG and metrics.

    A run is repeated (at most RECORD_RETRIES times) when its bag misses samples or the plant
    had to advance without an answer (a lockstep timeout, from a starved process on a loaded
    machine): lockstep runs repeat sample for sample, so a repetition only completes the record.
    With reanalyse the bag already in the work directory is analysed again, nothing is run.
    """
    duration = QUICK_DURATION if quick else spec.duration
    end_ns = int(round(duration * NS))
    run_dir = Path(work_dir) / spec.name
    merged = merged_parameters(config_files(), spec.node_params())
    plant, controller = merged['hydraulic_plant'], merged['joint_controller']
    geometry = analysis.geometry_of(plant)
    period_ns = int(round(NS / plant['rate_hz']))
    attempt, domain, wall = 1, None, 0.0
    if reanalyse:
        if not (run_dir / 'bag').is_dir():
            raise ExperimentError(f'{spec.name}: no bag in {run_dir} to analyse again')
        messages = analysis.read_bag(run_dir / 'bag')
        samples, missing = analysis.samples_from_messages(messages, geometry, end_ns, period_ns)
        timeouts = lockstep_timeouts(run_dir / 'logs' / f'{PLANT}.log', end_ns)
        attempt += len(list(run_dir.parent.glob(f'{spec.name}.attempt-*')))
    for old in () if reanalyse else run_dir.parent.glob(f'{spec.name}.attempt-*'):
        shutil.rmtree(old)
    for attempt in () if reanalyse else range(1, RECORD_RETRIES + 2):
        if run_dir.exists():
            shutil.rmtree(run_dir)
        domain, wall = _simulate(spec, duration, period_ns, run_dir, first_domain, progress)
        messages = analysis.read_bag(run_dir / 'bag')
        samples, missing = analysis.samples_from_messages(messages, geometry, end_ns, period_ns)
        timeouts = lockstep_timeouts(run_dir / 'logs' / f'{PLANT}.log', end_ns)
        if not missing and not timeouts:
            break
        problem = ', '.join(text for count, text in (
            (missing, f'the bag misses {missing} samples'),
            (timeouts, f'{timeouts} lockstep timeouts')) if count)
        if attempt > RECORD_RETRIES:
            print(f'    {problem}; analysing this run as it is', flush=True)
            break
        print(f'    {problem}; repeating the run (kept in '
              f'{run_dir.name}.attempt-{attempt})', flush=True)
        run_dir.rename(run_dir.with_name(f'{spec.name}.attempt-{attempt}'))
    if not samples:
        raise ExperimentError(f'{spec.name}: the bag holds no complete sample')
    reference = spec.reference
    metrics = analysis.run_metrics(
        samples, plant['force_limit'], controller['torque_limit'],
        step_target=reference.offset + reference.amplitude if reference.is_step else None,
        step_amplitude=reference.amplitude, steady_from=reference.steady_from)
    output_dir = Path(output_dir)
    csv_path = output_dir / f'{spec.name}.csv'
    png_path = output_dir / f'{spec.name}.png'
    analysis.write_csv(csv_path, samples)
    analysis.plot_run(png_path, f'{spec.name}: {spec.title()}\nreference: '
                      f'{reference.describe()}', samples, plant['force_limit'])
    return RunResult(spec, duration, metrics, missing, csv_path, png_path, run_dir / 'bag',
                     domain, wall, timeouts, attempt, samples)


# -- summary ------------------------------------------------------------------------------------
def summary_markdown(results, claims, command, quick):
    """Return the Markdown summary of all runs: setup, one table, the claims, the figures."""
    runs = [r.spec for r in results]
    references = {}
    for spec in runs:
        references.setdefault(spec.reference, []).append(spec.name)
    lines = ['# Experiments', '',
             f'Generated by `{command}`' + (' (quick: short runs, for tests)' if quick else '')
             + '; regenerate everything with `scripts/experiments --all` (several minutes; '
             '`--reanalyse` redoes only the analysis from the bags in the work directory).  '
             'Every run starts the five nodes as separate processes in lockstep (the plant '
             'owns simulated time; `config/dualjoint.yaml` + `config/lockstep.yaml` + the '
             "run's parameters), records the loop with `recorder` and is analysed from the bag.",
             '', "References **[estimate]** (the paper's trajectories are not published):", '']
    for reference, names in references.items():
        lines.append(f'- {reference.describe()}: {", ".join(names)}')
    lines += ['', f'The paper scenarios share the {PAPER_REFERENCE.describe()} (physics.md: a '
              '0.3-0.5 rad smooth step or a 0.3 rad sine at 0.5-2 Hz around 45 deg; a step as '
              'Figures 5 and 6 show a "joint angle response", with a settling time).  The '
              f'allocation scenario uses the {TORQUE_REFERENCE.describe()}: about 34 N m of '
              'inertial torque at I = 0.71, near the attainable 25-41 N m.']
    defaults = merged_parameters(config_files(), {})
    lines += ['', f'All runs: acceleration feedforward on, torque limit '
              f'{defaults["joint_controller"]["torque_limit"]:g} N m, force limit '
              f'{defaults["hydraulic_plant"]["force_limit"]:g} N, '
              f'{defaults["hydraulic_plant"]["rate_hz"]:g} Hz.  Error = gamma_des - gamma '
              '(true angle), gamma_des from the reference preview at each sample stamp.  '
              'Settling: time after which gamma stays within '
              f'{100 * analysis.SETTLE_FRACTION:g} % of the step of its final value.  Peak '
              'force: max abs(f_i) of the commanded forces; after 1st '
              'period: from t = 1/f on (sine runs, whose reference starts with a velocity '
              'step).  Saturation: time with a force within 0.5 % of the limit.  Internal '
              "force: n . f, n of eq. (10) at the sample's gamma.  peak abs(f): max of "
              'sqrt(f_1^2 + f_2^2).', '']
    rows = [analysis.summary_row(r.spec.name, r.spec.describe(), r.metrics,
                                 settles=r.spec.reference.is_step) for r in results]
    lines += [analysis.markdown_table(analysis.SUMMARY_COLUMNS, rows), '']
    durations = sorted({r.duration for r in results})
    incomplete = [f'{r.spec.name} ({r.missing})' for r in results if r.missing]
    timeouts = [f'{r.spec.name} ({r.lockstep_timeouts})' for r in results
                if r.lockstep_timeouts]
    lines += [f'Simulated duration per run: {", ".join(f"{d:g} s" for d in durations)}.  '
              'Samples missing from a bag: ' + (', '.join(incomplete) or 'none') +
              '.  Lockstep timeouts: ' + (', '.join(timeouts) or 'none') + '.  Runs repeated '
              'because the recording was incomplete or the plant timed out (lockstep runs '
              'repeat sample for sample, so a repetition only completes the record): '
              + (', '.join(f'{r.spec.name} ({r.attempts - 1})' for r in results
                           if r.attempts > 1) or 'none') + '.', '',
              "## The paper's claims", '',
              'Criteria: (a), (e) lower RMS error ("holds marginally" if lower by less than '
              f'{100 * analysis.MARGINAL:g} %); (b) RMS error at least '
              f'{analysis.SIGNIFICANT_RATIO:g} times the nominal one; (c) peak force lower by '
              f'more than {100 * analysis.PEAK_MARGIN:g} % (after the first period); (d) '
              'internal force RMS of the 2-norm lower than that of every other mode by more '
              f'than {100 * analysis.PEAK_MARGIN:g} %; (f) the largest RMS error of mixsyn over '
              "the three inertia cases lower than both the PID's and the lead's (marginal "
              'band as (a)).', '',
              analysis.claims_markdown(claims, explanations(results, claims)), '',
              '## Figures', '']
    for r in results:
        lines += [f'### {r.spec.name}', '', f'{r.spec.title()}; {r.spec.reference.describe()}.',
                  '', f'![{r.spec.name}]({r.png.name})', '']
    return '\n'.join(lines)


def closed_loop_poles(law, inertia, inertia_estimate, pid_pole, omega_a):
    """
    Return the closed-loop poles of the linear loop C(s) / (I s^2) (numpy roots).

    PID (eq. 17, triple pole p at I = I_hat): I s^3 + I_hat (3p s^2 + 3p^2 s + p^3); lead
    (eq. 22): (I / omega_a) s^3 + 3 I s^2 + 3 I_hat omega_a s + I_hat omega_a^2.
    """
    import numpy as np
    if law == 'pid':
        p = pid_pole
        coefficients = [inertia, inertia_estimate * 3 * p, inertia_estimate * 3 * p * p,
                        inertia_estimate * p ** 3]
    elif law == 'hinf':
        coefficients = [inertia / omega_a, 3 * inertia, 3 * inertia_estimate * omega_a,
                        inertia_estimate * omega_a ** 2]
    else:
        raise ValueError(f'law must be pid or hinf, got {law!r}')
    return [complex(root) for root in np.roots(coefficients)]


def _poles_text(poles):
    """Return the poles as 'a, b +/- cj (damping z)', slowest last."""
    parts = []
    for pole in sorted((p for p in poles if p.imag >= -1e-9), key=lambda p: p.real):
        if pole.imag > 1e-9:
            parts.append(f'{pole.real:.2f} +/- {pole.imag:.2f}j (damping '
                         f'{-pole.real / abs(pole):.2f})')
        else:
            parts.append(f'{pole.real:.2f}')
    return ', '.join(parts)


def _peak_acceleration(reference, duration, period=0.002):
    from dualjoint_ros.core.trajectory import ReferenceProfile
    profile = ReferenceProfile(reference.profile, reference.offset, reference.amplitude,
                               reference.frequency_hz, 0.0, reference.duration)
    steps = int(round(duration / period))
    return max(abs(profile.sample(k * period)[2]) for k in range(steps + 1))


def _settle_text(metrics):
    settle = metrics['settling_time']
    return 'does not settle' if settle is None else f'settles in {settle:.2f} s'


def explanations(results, claims):
    """
    Return {claim key: explanation} for every evaluated claim, with numbers from the runs.

    The explanations use the runs' metrics and samples and the linear loop of the designs
    (closed-loop poles); they say why a claim holds, holds only marginally or does not hold.
    """
    by_name = {r.spec.name: r for r in results}
    verdicts = {claim.key: claim.verdict for claim in claims}
    params = merged_parameters(config_files(), {})['joint_controller']
    p, omega_a = params['pid.pole'], params['hinf.omega_a']

    def poles(law, spec):
        return _poles_text(closed_loop_poles(law, spec.inertia, spec.inertia_estimate, p,
                                             omega_a))
    text = {}
    if verdicts.get('a') not in (None, 'not evaluated'):
        pid, hinf = by_name['paper-fig5'], by_name['paper-fig6']
        spec = pid.spec
        excess = (spec.inertia_estimate - spec.inertia) * _peak_acceleration(
            spec.reference, pid.duration)
        kp = 3.0 * spec.inertia_estimate * p * p
        lead_dc = spec.inertia_estimate * omega_a * omega_a / 3.0
        text['a'] = (
            f'Why: with acceleration feedforward and I_hat > I the feedforward over-drives the '
            f'joint by (I_hat - I) gamma_ddot_des, up to {excess:.2f} N m here, and the error '
            f'is mostly the response of each loop to that same torque.  Both laws were designed '
            f'for the same crossover (about 15 rad/s) and have the same low-frequency '
            f'stiffness (PID K_p = 3 I_hat p^2 = {kp:.1f} N m/rad, lead DC gain I_hat '
            f'omega_a^2 / 3 = {lead_dc:.1f} N m/rad), so they reject it almost alike.  The '
            f'over-estimate raises the loop gain by I_hat / I = '
            f"{spec.inertia_estimate / spec.inertia:.2f}, which neither law minds (the PID's "
            f'negative gain margin limits gain *decreases*): closed-loop poles PID '
            f'{poles("pid", spec)}; lead {poles("hinf", spec)}.  PID '
            f'{_settle_text(pid.metrics)}, lead {_settle_text(hinf.metrics)}.'
            + ('' if verdicts['a'] == 'holds' else
               "  The paper's clear advantage of the lead is therefore not reproduced here; "
               'it may come from effects of the real rig this simulation does not have.'))
    if verdicts.get('b') not in (None, 'not evaluated'):
        bad = by_name['paper-underestimated-pid']
        spec = bad.spec
        ratio = spec.inertia_estimate / spec.inertia
        text['b'] = (
            f'Why: an under-estimate lowers the loop gain to I_hat / I = {ratio:.2f} '
            f"({20.0 * math.log10(ratio):.1f} dB), still above the PID's stability limit (1/9, "
            f'-19.1 dB) but it moves the closed-loop poles from a triple pole at -{p:g} to '
            f'{poles("pid", spec)}, a slow, lightly damped loop; and the feedforward supplies '
            f'only {100.0 * ratio:.0f} % of the acceleration torque.  The PID '
            f'{_settle_text(bad.metrics)} (nominal: '
            f'{_settle_text(by_name["nominal-pid"].metrics)}).')
    if verdicts.get('e') not in (None, 'not evaluated'):
        pid, hinf = by_name['paper-underestimated-pid'], by_name['paper-underestimated-hinf']
        spec = pid.spec
        worse_peak = hinf.metrics['max_error'] > pid.metrics['max_error']
        text['e'] = (
            f'Why: with the loop gain at I_hat / I = {spec.inertia_estimate / spec.inertia:.2f} '
            f'the closed-loop poles are lead {poles("hinf", spec)}; PID {poles("pid", spec)}: '
            f'the lead {_settle_text(hinf.metrics)}, the PID {_settle_text(pid.metrics)}.'
            + (" But the lead's first error peak, during the move, is the larger one: the "
               "PID's integral, which builds up during the move, likely lowers that peak and "
               "then causes the PID's overshoot; the verdict rests on the RMS error, not on "
               'the max error.' if worse_peak else ''))
    if verdicts.get('c') not in (None, 'not evaluated'):
        text['c'] = _allocation_peak_text(by_name)
    if verdicts.get('d') not in (None, 'not evaluated'):
        two = by_name['allocation-two_norm']
        limit = merged_parameters(config_files(), two.spec.node_params())[
            'hydraulic_plant']['force_limit']
        free = [s.internal for s in two.samples
                if max(abs(s.force_1), abs(s.force_2)) < analysis.SATURATION_FRACTION * limit]
        free_rms = math.sqrt(sum(v * v for v in free) / len(free)) if free else 0.0
        text['d'] = (
            f'Why: the 2-norm solution (eq. 8) lies along J, orthogonal to n, so it carries no '
            f'internal force: over its {len(free)} unsaturated samples the RMS is '
            f'{free_rms:.2f} N (the allocator works from the fused angle, n here from the true '
            f'one).  Its {two.metrics["internal_rms"]:.2f} N RMS over the run comes from the '
            f'{two.metrics["saturation_time"]:.3f} s at the force limit, where the '
            f'saturation-aware allocation moves along n to keep the torque.  The infinity-norm '
            f'(equal magnitudes) and the preload carry a null-space component by construction.')
    if verdicts.get('f') not in (None, 'not evaluated'):
        text['f'] = _mixsyn_text(by_name)
    return text


def _mixsyn_text(by_name):
    """Return the explanation of claim (f): what mixsyn was designed for and what it cost."""
    from dualjoint_ros.core.control_law import MIXSYN_DEFAULTS

    under = {law: by_name[names[1]].metrics for law, names in analysis.MIXSYN_CASES.items()}
    low = MIXSYN_DEFAULTS['mixsyn_inertia_ratio_min']
    high = MIXSYN_DEFAULTS['mixsyn_inertia_ratio_max']
    return (
        f'Why: mixsyn is synthesized for the whole range I / I_hat in [{low:.3g}, {high:.3g}] '
        '(W3 covers it as multiplicative uncertainty) with integral action from its input-'
        'disturbance weight, so the feedforward error (I - I_hat) gamma_ddot_des is rejected by '
        'a loop that keeps its shape over the range, and it crosses over at about 20 rad/s '
        "against the others' 15.  The cost is force: in the underestimated case its peak "
        f"force is {under['mixsyn']['peak_force']:.1f} N against "
        f"{under['PID']['peak_force']:.1f} N (PID) and "
        f"{under['H-infinity']['peak_force']:.1f} N (lead).  These three cases lie inside the "
        'range; outside it mixsyn loses (docs/design/mixsyn.md: its linear loop is unstable '
        'beyond I / I_hat = 7.76, where the lead is not).')


def _allocation_peak_text(by_name):
    from dualjoint_ros.core.geometry import Geometry
    two, inf = by_name['allocation-two_norm'], by_name['allocation-inf_norm']
    reference = two.spec.reference
    plant = merged_parameters(config_files(), two.spec.node_params())['hydraulic_plant']
    geometry = Geometry(plant['geometry.psi'], plant['geometry.r'], plant['geometry.k'])
    ratios = []
    for gamma in (reference.offset - reference.amplitude, reference.offset + reference.amplitude):
        j_1, j_2 = geometry.jacobian(gamma)
        ratios.append(max(abs(j_1), abs(j_2)) * (abs(j_1) + abs(j_2)) / (j_1 ** 2 + j_2 ** 2))
    return (
        f'Why: for the same torque the 2-norm puts more force on the actuator with the longer '
        f"moment arm; at the sine's extremes (gamma = "
        f'{reference.offset - reference.amplitude:.3f} and '
        f'{reference.offset + reference.amplitude:.3f} rad), where the inertial torque peaks, '
        f"its larger force is {ratios[0]:.3f} and {ratios[1]:.3f} times the infinity-norm's "
        f'equal magnitudes.  The 2-norm therefore reaches the {plant["force_limit"]:g} N limit '
        f'({two.metrics["saturation_time"]:.3f} s at it; the saturation-aware allocation then '
        f'keeps the torque by moving along n, which caps its peak at the limit and so '
        f'understates the difference), the infinity-norm stays below it '
        f'({inf.metrics["saturation_time"]:.3f} s).  At 45 deg, where the sine starts with a '
        f'velocity step, |j_1| = |j_2| and the two coincide.')


def write_summary(results, output_dir, command, quick):
    """Evaluate the claims and write summary.md; return (path, claims)."""
    metrics = {r.spec.name: r.metrics for r in results}
    claims = analysis.evaluate_claims(metrics)
    path = Path(output_dir) / SUMMARY_NAME
    path.write_text(summary_markdown(results, claims, command, quick))
    return path, claims


# -- command line -------------------------------------------------------------------------------
def _parser():
    parser = argparse.ArgumentParser(
        prog='experiment', description=__doc__.split('\n\n')[0].strip(),
        epilog='Scenarios: ' + ', '.join(SCENARIOS) + '.')
    parser.add_argument('scenarios', nargs='*', metavar='NAME',
                        help='scenarios to run (or single runs of them, see --list)')
    parser.add_argument('--all', action='store_true', help='run every scenario')
    parser.add_argument('--list', action='store_true', help='list the scenarios and exit')
    parser.add_argument('--quick', action='store_true',
                        help=f'short runs ({QUICK_DURATION:g} s simulated each), for tests')
    parser.add_argument('--output-dir', type=Path, default=Path('docs/experiments'),
                        help='where the PNGs, CSVs and summary.md go (default: %(default)s)')
    parser.add_argument('--work-dir', type=Path, default=Path('run_output/experiments'),
                        help='bags, params files and node logs, one folder per run '
                        '(default: %(default)s)')
    parser.add_argument('--reanalyse', action='store_true',
                        help='run nothing: analyse the bags already in the work directory '
                        'again (figures, samples, summary)')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='first ROS domain to try (each run takes the next quiet one; '
                        'default: derived from the process id)')
    return parser


def list_lines():
    """Return the lines printed by --list."""
    lines = []
    for scenario in SCENARIOS.values():
        lines.append(f'{scenario.name}: {scenario.summary}')
        for spec in scenario.runs:
            lines.append(f'    {spec.name}: {spec.title()}; {spec.reference.describe()}, '
                         f'{spec.duration:g} s (quick {QUICK_DURATION:g} s)')
    return lines


RUNS = {spec.name: spec for scenario in SCENARIOS.values() for spec in scenario.runs}


def selected_runs(names):
    """
    Return the RunSpecs named: scenario names (all their runs) or single run names, in order.

    Raises KeyError naming the unknown names.
    """
    specs = {}
    unknown = [name for name in names if name not in SCENARIOS and name not in RUNS]
    if unknown:
        raise KeyError(f'unknown scenario(s) {", ".join(unknown)}; known: '
                       f'{", ".join(SCENARIOS)} (or a single run: {", ".join(RUNS)})')
    for name in names:
        for spec in SCENARIOS[name].runs if name in SCENARIOS else (RUNS[name],):
            specs.setdefault(spec.name, spec)
    return list(specs.values())


def _selected(parser, args):
    if args.all:
        return list(RUNS.values())
    if not args.scenarios:
        parser.error('name at least one scenario, or --all, or --list')
    try:
        return selected_runs(args.scenarios)
    except KeyError as error:
        parser.error(error.args[0])


def main(argv=None):
    """Run the experiment command line (see the module docstring); return an exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = _parser()
    args = parser.parse_args(argv)
    if args.list:
        print('\n'.join(list_lines()))
        return 0
    specs = _selected(parser, args)
    first_domain = args.domain_id if args.domain_id is not None else 1 + os.getpid() % 200
    args.output_dir.mkdir(parents=True, exist_ok=True)
    args.work_dir.mkdir(parents=True, exist_ok=True)
    previous = signal.signal(signal.SIGTERM, raise_interrupt)
    command = 'experiment ' + ' '.join(argv)
    results = []
    try:
        for index, spec in enumerate(specs, 1):
            duration = QUICK_DURATION if args.quick else spec.duration
            print(f'[{index}/{len(specs)}] {spec.name}: {spec.title()}; '
                  f'{spec.reference.describe()}, {duration:g} s simulated', flush=True)
            result = run_one(spec, args.quick, args.work_dir, args.output_dir,
                             first_domain + index - 1, Progress(), args.reanalyse)
            results.append(result)
            m = result.metrics
            how = ('analysed again' if args.reanalyse else
                   f'done in {result.wall_s:.1f} s (domain {result.domain})')
            print(f'    {how}: {m["samples"]} samples, RMS error '
                  f'{1e3 * m["rms_error"]:.3f} mrad, max {1e3 * m["max_error"]:.3f} mrad, '
                  f'peak force {m["peak_force"]:.1f} N', flush=True)
        path, claims = write_summary(results, args.output_dir, command, args.quick)
    except KeyboardInterrupt:
        print('\nexperiment: interrupted; every process it started has been stopped',
              file=sys.stderr)
        return 130
    except (ExperimentError, analysis.AnalysisError) as error:
        print(f'experiment: {error}', file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
    for claim in claims:
        print(f'claim ({claim.key}): {claim.verdict}: {claim.evidence}')
    print(f'summary, figures and samples written to {args.output_dir}/ ({path.name})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
