r"""
rejoin: how soon the loop closes again after one of its nodes is killed (kill -9) and restarted.

Starts the five nodes as separate processes on a fresh ROS_DOMAIN_ID restricted to localhost,
tracking a sine (0.2 rad at 0.5 Hz about 0.785 rad), and records the plant's joint/true_state
in this process.  Then, ``--repeats`` times: kill -9 the node, wait until the plant holds
(its valves centred: the truth sample's frame_id is ``valves_centred``; the watchdogs
downstream went safe), leave it dead for ``--dead`` s, restart it with the same arguments and
take the time from the restart (just before the process is started) to the first plant sample
that obeys force commands again (the loop answers the plant again).  The held joint's torque
is not the signal: the centred valves trap the oil, and its force with them.  That time is
Python start-up and the node's set-up (until it logs "running"), then discovery and one loop
pass.  With ``--profile FILE`` every process (and
this one) loads the Fast DDS XML profile FILE through FASTRTPS_DEFAULT_PROFILES_FILE, as a
stock Jazzy user would.

    python3 -m dualjoint_ros.tools.rejoin --node joint_controller --repeats 5
    python3 -m dualjoint_ros.tools.rejoin --node joint_controller --profile \
        config/fastdds_fast_discovery.xml

For a restarted plant the time is read from its first truth sample that the recorder here
sees obeying commands; the recorder discovers the new plant like the other nodes do, and the
plant builds its truth only while a subscriber is matched, so a late match shows as a later
time.
"""

import argparse
import json
import os
from pathlib import Path
import signal
import sys
import tempfile
import threading
import time

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState

from dualjoint_ros.core.metrics import percentile
from dualjoint_ros.nodes.qos import RECORD_QOS
from dualjoint_ros.tools.benchmark.figures import SYSTEM_NODES
from dualjoint_ros.tools.benchmark.measurement import child_environment, executable
from dualjoint_ros.tools.processes import ProcessGroup, wait_until, write_params_file
from msg_adapters import stamp_to_ns, VALVES_CENTRED

__all__ = ['main', 'measure_rejoin', 'RejoinError']

PROFILE_VARIABLE = 'FASTRTPS_DEFAULT_PROFILES_FILE'
# Nodes whose loss makes the plant hold (the reference generator's does not: the controller
# holds), so the restart is seen on the plant's hold mark.
LOOP_NODES = ('hydraulic_plant', 'sensor_fusion', 'joint_controller', 'force_allocator')
SINE = {'profile': 'sine', 'offset': 0.785, 'amplitude': 0.2, 'frequency_hz': 0.5}
DEFAULT_DOMAIN_ID = 88


class RejoinError(RuntimeError):
    """The system did not start, or a restarted node never closed the loop again."""


class TruthLog:
    """The plant's (stamp ns, obeying commands) of every truth sample, recorded in a thread."""

    def __init__(self, domain_id):
        """Join the domain, subscribe to joint/true_state and spin in a thread."""
        self.samples = []
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('rejoin_probe', context=self.context,
                                      start_parameter_services=False)
        self.node.create_subscription(JointState, 'joint/true_state', self._keep, RECORD_QOS)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._running = True
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _keep(self, msg):
        self.samples.append((stamp_to_ns(msg.header.stamp), msg.header.frame_id != VALVES_CENTRED))

    def _spin(self):
        while self._running:
            self.executor.spin_once(timeout_sec=0.05)

    def first_obeying(self, after_ns):
        """Return the stamp of the first sample after after_ns obeying commands, or None."""
        samples = self.samples
        start = len(samples)
        while start > 0 and samples[start - 1][0] > after_ns:
            start -= 1
        return next((stamp for stamp, obeying in samples[start:] if obeying), None)

    def holding_since(self, after_ns):
        """Return True if the last sample after after_ns holds, or no sample came for 0.3 s."""
        recent = [obeying for stamp, obeying in self.samples[-50:] if stamp > after_ns]
        if recent and not recent[-1]:
            return True
        return not recent and time.time_ns() - after_ns > 300_000_000

    def close(self):
        """Stop spinning and leave the domain."""
        self._running = False
        self._thread.join(5)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def running_at_ns(log_path):
    """Return the time stamp (ns) of the log line in which a node says it is running, or None."""
    try:
        lines = Path(log_path).read_text(errors='replace').splitlines()
    except OSError:
        return None
    for line in lines:
        if ' running' in line and line.startswith('[INFO] ['):
            try:
                seconds, _, fraction = line.split('[', 2)[2].split(']', 1)[0].partition('.')
                return int(seconds) * 1_000_000_000 + int(fraction.ljust(9, '0')[:9])
            except (IndexError, ValueError):
                return None
    return None


def measure_rejoin(node, repeats, domain_id, log_dir, profile=None, dead_s=1.0,
                   settle_s=3.0, timeout=30.0):
    """
    Kill -9 and restart ``node`` ``repeats`` times; return the times of each restart.

    Each entry is {'closed_s': time from the restart to the first plant sample obeying
    commands, 'running_s': time from the restart to the node's "running" log line (Python
    start-up and set-up; None if not found)} (see the module docstring).  ``profile``: a
    Fast DDS XML profile every process loads, or None for the Fast DDS defaults.  Raises
    RejoinError if the system never closes its loop or a restart does not close it within
    ``timeout`` s.
    """
    if node not in LOOP_NODES:
        raise ValueError(f'node must be one of {LOOP_NODES}, got {node!r}')
    log_dir = Path(log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    env = child_environment(domain_id)
    env.pop(PROFILE_VARIABLE, None)
    if profile is not None:
        env[PROFILE_VARIABLE] = str(Path(profile).resolve())
    previous = os.environ.get(PROFILE_VARIABLE)
    os.environ.pop(PROFILE_VARIABLE, None)
    if profile is not None:  # the recorder's participant loads it too
        os.environ[PROFILE_VARIABLE] = env[PROFILE_VARIABLE]
    params = write_params_file(Path(log_dir) / 'rejoin_params.yaml',
                               {'reference_generator': SINE})
    argv = {name: [executable(name), '--ros-args', '--params-file', str(params)]
            for name in SYSTEM_NODES}
    group = ProcessGroup(env, log_dir, RejoinError)
    truth = TruthLog(domain_id)
    times = []
    try:
        for name in SYSTEM_NODES:
            group.start(name, argv[name])
        began = time.time_ns()
        if not wait_until(lambda: truth.first_obeying(began), 60.0):
            raise RejoinError(f'the loop did not close within 60 s; logs in {log_dir}')
        time.sleep(settle_s)
        label = node
        for repeat in range(repeats):
            group.check_alive()
            process = group.started.pop(label)
            killed = time.time_ns()
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(5.0)
            if not wait_until(lambda: truth.holding_since(killed), 5.0, 0.005):
                raise RejoinError(f'the plant did not hold within 5 s of kill -9 {node}')
            time.sleep(dead_s)
            label = f'{node}.{repeat + 1}'
            restarted = time.time_ns()
            group.start(label, argv[node])
            back = wait_until(lambda: truth.first_obeying(restarted), timeout, 0.005)
            if not back:
                raise RejoinError(f'{node} restarted but the loop did not close within '
                                  f'{timeout} s; its log: {log_dir / (label + ".log")}')
            running = running_at_ns(log_dir / f'{label}.log')
            times.append({'closed_s': (back - restarted) * 1e-9,
                          'running_s': None if running is None
                          else (running - restarted) * 1e-9})
            time.sleep(settle_s)
    finally:
        truth.close()
        group.stop_all()
        os.environ.pop(PROFILE_VARIABLE, None)
        if previous is not None:
            os.environ[PROFILE_VARIABLE] = previous
    return times


def summarize(times):
    """Return median, min and max of the restart-to-closed times (s), and the median start-up."""
    closed = [entry['closed_s'] for entry in times]
    running = [entry['running_s'] for entry in times if entry['running_s'] is not None]
    return {'median_s': percentile(closed, 50), 'min_s': min(closed), 'max_s': max(closed),
            'running_median_s': percentile(running, 50) if running else None,
            'restarts': len(times)}


def parse_args(argv):
    """Return the options of the command line."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--node', choices=LOOP_NODES, default='joint_controller')
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--profile', default=None, metavar='XML',
                        help='Fast DDS XML profile loaded by every process')
    parser.add_argument('--dead', type=float, default=1.0, help='time left dead (s)')
    parser.add_argument('--domain-id', type=int, default=DEFAULT_DOMAIN_ID)
    parser.add_argument('--log-dir', default=None)
    parser.add_argument('--json', default=None, metavar='FILE', help='also write the times')
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.dead < 0:
        parser.error('--repeats must be >= 1 and --dead >= 0')
    if args.profile is not None and not Path(args.profile).is_file():
        parser.error(f'--profile {args.profile}: no such file')
    return args


def main(argv=None):
    """Measure, print one line per restart and the summary; return the exit code."""
    args = parse_args(sys.argv[1:] if argv is None else argv)
    log_dir = args.log_dir or tempfile.mkdtemp(prefix='rejoin_')
    try:
        times = measure_rejoin(args.node, args.repeats, args.domain_id, log_dir, args.profile,
                               args.dead)
    except RejoinError as error:
        print(f'rejoin: {error}', file=sys.stderr)
        return 1
    figures = dict(summarize(times), node=args.node, profile=args.profile, times_s=times,
                   load_average=os.getloadavg())
    for number, entry in enumerate(times, 1):
        running = entry['running_s']
        print(f'restart {number}: loop closed {entry["closed_s"]:.3f} s after the restart '
              f'(node running after {"?" if running is None else f"{running:.3f}"} s)')
    print(f'{args.node}, profile {args.profile or "Fast DDS defaults"}: median '
          f'{figures["median_s"]:.3f} s, min {figures["min_s"]:.3f} s, max '
          f'{figures["max_s"]:.3f} s over {len(times)} restarts (node running after a median '
          f'{figures["running_median_s"] or float("nan"):.3f} s); load average '
          f'{figures["load_average"][0]:.2f}')
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
