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
from dataclasses import dataclass
import os
from pathlib import Path
import re
import shutil
import signal
import sys
import time

from dualjoint_ros.tools import experiment_analysis as analysis
from dualjoint_ros.tools.experiment_scenarios import (
    config_files,
    merged_parameters,
    NODES,
    QUICK_DURATION,
    RunSpec,
    SCENARIOS,
)
from dualjoint_ros.tools.experiment_summary import write_summary
from dualjoint_ros.tools.lifecycle import LifecycleClient, LifecycleError, up
from dualjoint_ros.tools.processes import ProcessGroup, raise_interrupt, write_params_file
from msg_adapters import node_statuses

RECORDED_TOPICS = ('joint/true_state', 'joint/reference', 'actuators/force_command',
                   'joint/effort_command', 'actuators/state', '/diagnostics', '/clock')
PLANT = 'hydraulic_plant'
LAST_NODE = 'joint_controller'  # started last, activated once the recorder hears it
NS = 1_000_000_000
STOP_MARGIN = 0.02  # s: run this much simulated time past the duration before stopping
START_TIMEOUT = 90.0  # s (wall) for the processes to appear in the ROS graph
MATCH_MARGIN = 0.5  # s (wall) from the recorder's match with the controller to its activation
# s (wall) without simulated time advancing: the run has failed.  90 s, not 30: a mixsyn
# joint_controller imports python-control, scipy and slycot and makes its design before it
# answers the first sample, 39 s after it joined the graph on the loaded 2-core machine.
STALL_TIMEOUT = 90.0
RECORD_RETRIES = 3  # repetitions of a run whose bag misses samples or that timed out
_TIMEOUT_LINE = re.compile(r'lockstep: no force command for sample (\d+) ns')
DOMAIN_RANGE = 200  # domains 1..200 (LOCALHOST discovery)


class ExperimentError(RuntimeError):
    """A run could not be carried out (a process died, the loop never started, a stall)."""


# -- processes ----------------------------------------------------------------------------------
def _command(executable):
    """Return the argv that runs a dualjoint_ros executable as `ros2 run` finds it."""
    if shutil.which('ros2'):
        return ['ros2', 'run', 'dualjoint_ros', executable]
    from ament_index_python.packages import get_package_prefix
    return [os.path.join(get_package_prefix('dualjoint_ros'), 'lib', 'dualjoint_ros',
                         executable)]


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
        for _, values in node_statuses(msg, PLANT):
            self.plant_values = values
            try:
                self.sim_time = max(self.sim_time, float(values['sim_time_s']))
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


def _recorder_progress(group):
    """
    Return ({topic: messages}, {topic: publishers}) from the recorder's latest progress line.

    Both are empty before its first line.
    """
    for line in reversed((group.log_dir / 'recorder.log').read_text().splitlines()):
        if line.startswith('[recorder]') and ' messages ' in line:
            counts, _, matched = line.split(' messages ')[1].partition(';  publishers ')
            return tuple({name: int(count) for name, _, count in
                          (item.partition('=') for item in text.split() if '=' in item)}
                         for text in (counts, matched))
    return {}, {}


def _wait_for_recorder(watcher, group, topics=(), publishers=(), timeout=START_TIMEOUT):
    """Wait until the recorder has messages on topics and a publisher matched on publishers."""
    deadline = time.monotonic() + timeout

    def ready():
        counts, matched = _recorder_progress(group)
        return (all(counts.get(topic, 0) > 0 for topic in topics)
                and all(matched.get(topic, 0) > 0 for topic in publishers))
    while not ready():
        group.check_alive()
        if time.monotonic() > deadline:
            missing = [f'nothing on {topic}' for topic in topics] + [
                f'no publisher of {topic}' for topic in publishers]
            raise ExperimentError(f'the recorder had {" or ".join(missing)} within '
                                  f'{timeout:.0f} s; logs in {group.log_dir}')
        watcher.spin(0.1)


def _start_last_node(watcher, group, params):
    """
    Start LAST_NODE and activate it once the recorder hears its output (lifecycle).

    It starts unconfigured (autostart false); configured, its publishers exist; activated
    MATCH_MARGIN s after the recorder has matched its joint/effort_command (the recorder sees
    the match from the reader's side; the writer's follows within the same discovery
    exchange), so that the bag holds its first torque (a torque sent before the match is lost
    to the recorder, and the run is repeated).  A process that dies meanwhile ends the run.
    """
    group.start(LAST_NODE, [*_command(LAST_NODE), '--ros-args', *params,
                            '-p', 'autostart:=false'])

    def spin(seconds):
        group.check_alive()
        watcher.spin(seconds)
    lifecycle = LifecycleClient(watcher.node, spin=spin, timeout=STALL_TIMEOUT)

    def recorder_hears_it():
        _wait_for_recorder(watcher, group, publishers=('joint/effort_command',))
        spin(MATCH_MARGIN)
    said = []
    try:
        ready = up(lifecycle, [f'/{LAST_NODE}'], START_TIMEOUT, said.append, recorder_hears_it)
    except LifecycleError as error:
        raise ExperimentError(f'{LAST_NODE}: {error}; logs in {group.log_dir}') from None
    if not ready:
        raise ExperimentError(f'{LAST_NODE} did not come up ({"; ".join(said)}); its log:\n'
                              f'{group.tail(LAST_NODE)}')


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
        # once the recorder has received both and hears the controller, the controller is
        # activated and answers the next re-sent sample.
        early = tuple(node for node in NODES if node != LAST_NODE)
        for node in early:
            group.start(node, [*_command(node), '--ros-args', *params])
        _wait_for_graph(watcher, group, ('recorder', *early))
        _wait_for_recorder(watcher, group, ('joint/true_state', 'actuators/state', '/clock',
                                            'joint/reference'))
        _start_last_node(watcher, group, params)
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
