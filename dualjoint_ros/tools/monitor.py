"""
monitor: watch a running dualjoint_ros system, optionally start a reference profile, summarise.

It subscribes to joint/true_state, joint/reference, actuators/force_command and /diagnostics,
waits until the loop is closed, sets the reference generator's ``profile`` (through the
parameter services, as ``ros2 param set`` does), records for ``--duration`` seconds while it
prints progress, then prints and writes a summary: RMS and max tracking error, saturations,
achieved loop rate, latency and deadline hits.  Beside the summary it writes samples.csv and
per_second.csv (time from the first sample) and demo.png (see demo_plot), and prints the
figure's path.  Used by the main job (scripts/demo).

It takes what has arrived every BATCH_PERIOD (20 ms) rather than waking for each message, so
that watching costs the loop little CPU: the samples queue in its readers meanwhile
(RECORD_QOS keeps 1000, 2 s at 500 Hz, far more than a batch period's 10) and are handled in
arrival order.  A sample can still be missed when the reader loses it in transport and the
plant no longer holds it for resending (it keeps 10); the summary is then over the rest.
"""

import argparse
from pathlib import Path
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from dualjoint_ros.core.metrics import tracking_summary
from dualjoint_ros.core.reference_track import ReferenceTrack
from dualjoint_ros.nodes.qos import RECORD_QOS
from dualjoint_ros.tools.demo_plot import (
    from_first_sample,
    plot_demo,
    write_per_second_csv,
    write_samples_csv,
)
from msg_adapters import (
    force_command_from_msg,
    joint_reading_from_msg,
    MessageError,
    node_statuses,
    reference_from_msg,
    stamp_to_ns,
)

NODES = ('hydraulic_plant', 'sensor_fusion', 'joint_controller', 'force_allocator',
         'reference_generator')
BATCH_PERIOD = 0.02  # s between two takes of what has arrived


class LoopMonitor(Node):
    """Record truth, reference, force commands and the latest diagnostics of every node."""

    def __init__(self, **kwargs):
        """Subscribe to the loop's evaluation topics."""
        super().__init__('loop_monitor', **kwargs)
        self.recording = False
        self.reference = ReferenceTrack(None)  # as sent: no limits, no blend into a resumed stream
        self.rows = []
        self.per_second = []
        self.force = (0.0, 0.0)
        self.diagnostics = {}
        self.taken = 0  # messages handled, of any topic
        self.create_subscription(JointState, 'joint/true_state', self.on_truth, RECORD_QOS)
        self.create_subscription(
            JointTrajectory, 'joint/reference', self.on_reference, RECORD_QOS)
        self.create_subscription(
            JointState, 'actuators/force_command', self.on_force, RECORD_QOS)
        self.create_subscription(DiagnosticArray, '/diagnostics', self.on_diagnostics, 50)

    def on_reference(self, msg):
        """Follow the trajectory as the controller does."""
        self.taken += 1
        try:
            self.reference.accept(reference_from_msg(msg), time.time_ns())
        except MessageError:
            pass

    def on_force(self, msg):
        """Keep the latest force command."""
        self.taken += 1
        try:
            command = force_command_from_msg(msg)
        except MessageError:
            return
        self.force = (command.force_1, command.force_2)

    def on_truth(self, msg):
        """Record one true sample against the reference at its stamp."""
        self.taken += 1
        try:
            stamp = stamp_to_ns(msg.header.stamp)
            truth = joint_reading_from_msg(msg)
        except MessageError:
            return
        reference = self.reference.sample(stamp) if self.recording else None
        if reference is None:
            return
        desired = reference.position
        self.rows.append((stamp * 1e-9, desired, truth.gamma, desired - truth.gamma,
                          self.force[0], self.force[1]))

    def all_nodes_ok(self):
        """Return True once every node of this namespace has reported OK on /diagnostics."""
        namespace = self.get_namespace().rstrip('/')
        return all(self.diagnostics.get(f'{namespace}/{name}', (None,))[0] == DiagnosticStatus.OK
                   for name in NODES)

    def on_diagnostics(self, msg):
        """Keep the latest key/values of every node, and the plant's timing while recording."""
        self.taken += 1
        for status in msg.status:
            self.diagnostics[status.name] = (status.level, status.message,
                                             {kv.key: kv.value for kv in status.values})
        for _, values in node_statuses(msg, 'hydraulic_plant', self.get_namespace()):
            row = _timing_row(msg.header.stamp, values) if self.recording else None
            if row is not None:
                self.per_second.append(row)


def _timing_row(stamp, values):
    """Return (stamp_s, deadline_hit_rate, latency_p50_ms, latency_p99_ms), or None."""
    try:
        return (stamp_to_ns(stamp) * 1e-9, *(float(values[key]) for key in (
            'deadline_hit_rate', 'latency_p50_ms', 'latency_p99_ms')))
    except (KeyError, ValueError, MessageError):
        return None


def _take_arrived(executor, monitor):
    """Handle every message that has arrived, in arrival order, without waiting for more."""
    while True:
        before = monitor.taken
        executor.spin_once(timeout_sec=0.0)
        if monitor.taken == before:
            return


def _spin_for(executor, monitor, seconds, until=None):
    """Take what arrived every BATCH_PERIOD for seconds, or until until() is true."""
    end = time.monotonic() + seconds
    while time.monotonic() < end and rclpy.ok():
        time.sleep(BATCH_PERIOD)
        _take_arrived(executor, monitor)
        if until is not None and until():
            return True
    return until is None


def _set_profile(node, executor, target, profile):
    client = AsyncParameterClient(node, target)
    if not client.wait_for_services(timeout_sec=10.0):
        raise RuntimeError(f'{target} parameter services not found')
    future = client.set_parameters([Parameter('profile', value=profile)])
    executor.spin_until_future_complete(future, timeout_sec=10.0)
    result = future.result()
    if result is None or not result.results[0].successful:
        reason = 'timeout' if result is None else result.results[0].reason
        raise RuntimeError(f'setting {target} profile={profile} failed: {reason}')


def _diagnostic(monitor, suffix, key):
    for name, (_, _, values) in monitor.diagnostics.items():
        if name.endswith(suffix) and key in values:
            return values[key]
    return 'n/a'


def summarize(monitor):
    """Return the summary lines of a finished recording."""
    rows = monitor.rows
    times = [r[0] - rows[0][0] for r in rows]
    summary = tracking_summary(
        times, [r[3] for r in rows], [r[4] for r in rows], [r[5] for r in rows], 510.0)
    lines = [
        '| figure | value |', '|---|---|',
        f'| RMS tracking error | {1e3 * summary["rms_error_rad"]:.2f} mrad |',
        f'| max tracking error | {1e3 * summary["max_error_rad"]:.2f} mrad |',
        f'| peak commanded force | {summary["peak_force_n"]:.1f} N |',
        f'| allocator saturations | '
        f'{_diagnostic(monitor, "force_allocator", "saturation_count")} |',
        f'| controller torque-limit hits | '
        f'{_diagnostic(monitor, "joint_controller", "torque_limit_hits")} |',
        f'| plant loop rate (last 1 s) | '
        f'{_diagnostic(monitor, "hydraulic_plant", "achieved_rate_hz")} Hz |',
        f'| plant deadline hit rate (last 1 s) | '
        f'{_diagnostic(monitor, "hydraulic_plant", "deadline_hit_rate")} |',
        f'| latency p50 / p99 (last 1 s) | '
        f'{_diagnostic(monitor, "hydraulic_plant", "latency_p50_ms")} / '
        f'{_diagnostic(monitor, "hydraulic_plant", "latency_p99_ms")} ms |',
    ]
    return summary, lines


def main(argv=None):
    """Run the monitor (see the module docstring); returns a process exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=11.0, help='recording time (s)')
    parser.add_argument('--profile', default='demo', help="reference profile to start ('' "
                        'leaves the reference as it is)')
    parser.add_argument('--output-dir', default='run_output/demo')
    parser.add_argument('--wait', type=float, default=60.0, help='time to wait for the loop')
    args, ros_args = parser.parse_known_args(argv)
    rclpy.init(args=ros_args)
    monitor = LoopMonitor()
    executor = EventsExecutor()
    executor.add_node(monitor)
    try:
        print('waiting for the loop to close ...', flush=True)
        if not _spin_for(executor, monitor, args.wait, monitor.all_nodes_ok):
            states = {name: level for name, (level, _, _) in monitor.diagnostics.items()}
            print(f'the loop did not close within {args.wait} s; diagnostics levels: {states}',
                  file=sys.stderr)
            return 1
        if args.profile:
            _set_profile(monitor, executor, 'reference_generator', args.profile)
            print(f'reference profile set to {args.profile!r}', flush=True)
        monitor.recording = True
        for second in range(int(round(args.duration))):
            _spin_for(executor, monitor, 1.0)
            if monitor.rows:
                _, desired, gamma, error, f_1, f_2 = monitor.rows[-1]
                print(f'  t={second + 1:3d} s  gamma_des={desired:+.4f}  gamma={gamma:+.4f} '
                      f'rad  error={1e3 * error:+7.2f} mrad  f=({f_1:+6.1f}, {f_2:+6.1f}) N',
                      flush=True)
        monitor.recording = False
        if not monitor.rows:
            print('no samples recorded', file=sys.stderr)
            return 1
        _, lines = summarize(monitor)
        output = Path(args.output_dir)
        output.mkdir(parents=True, exist_ok=True)
        (output / 'summary.md').write_text('\n'.join(lines) + '\n')
        start = monitor.rows[0][0]
        samples = from_first_sample(monitor.rows, start)
        per_second = from_first_sample(monitor.per_second, start)
        write_samples_csv(output / 'samples.csv', samples)
        write_per_second_csv(output / 'per_second.csv', per_second)
        figure = plot_demo(output / 'demo.png', samples, per_second)
        print('\n'.join(lines))
        print(f'summary, samples.csv and per_second.csv written to {output}/')
        print(f'figure: {figure}')
        return 0
    except KeyboardInterrupt:
        return 130
    finally:
        monitor.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
