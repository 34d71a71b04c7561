"""
recorder: record the loop's topics to a rosbag2 bag (MCAP storage) that survives kill -9.

Messages are taken as serialized CDR (``raw=True`` subscriptions) and written unchanged, each
stamped with its receive time on the node clock (sim time under ``use_sim_time``; kept
non-decreasing, as readers of an unindexed MCAP file need), through the ``rosbags`` writer:
rosbag2 metadata version 8 and MCAP storage as Jazzy's ``ros2 bag`` writes them, with the Jazzy
message definitions and type hashes, for ``ros2 bag info``/``play`` and Foxglove.  The types
come from the fixed table TOPICS (no graph introspection).  Topic names are relative to the
node namespace: ``--ros-args -r __ns:=/joint2`` records the second joint.  The subscriptions
keep the publishers' reliability with a queue of RECORD_DEPTH samples, so a pause of the
recorder drops nothing; the bag's offered QoS is the publishers' (LOOP_QOS, depth 1;
SAMPLE_QOS, depth 10, for the plant's actuators/state and joint/true_state; a lockstep
plant's keep 5000).  Once a second it prints its progress: messages per topic, then the
publishers it is matched with per topic.

Crash safety.  Every ``--flush-period`` s (and whenever a 1 MiB chunk fills) the recorder
closes the current MCAP chunk and writes it to the file, followed by an MCAP end (Data End
record, a Footer without summary, the closing magic), in one ``pwrite`` at the offset where
the previous end began; then it replaces ``metadata.yaml`` atomically with the counts so far.
Between two flushes the file on disk is therefore always a complete MCAP file without summary,
which the mcap readers (linear scan) and rosbags (``meta_scan``) read in full.  A kill loses
at most the messages received since the last flush.  Only a kill that lands inside the flush's
own ``pwrite`` (about a millisecond per flush at most) can leave a torn end; ``recorder
--repair BAG`` then cuts the file back to its last complete record, ends it and recounts
``metadata.yaml``.  The bag is readable from the line 'recording ...' on.
A clean stop (SIGINT, SIGTERM, ``--duration``) writes the full MCAP summary and index.  Data
reach the kernel at each flush, not the disk: a power cut can lose more (no fsync).

Standing still.  A process that does not run for more than STOOD_STILL s (stopped with Ctrl+Z
or SIGSTOP, or starved) can find its Fast DDS shared-memory ports marked as not OK by its peers
and hear nothing more.  The recorder says when it stood still; if then no message comes in
DEAF_AFTER s while publishers are matched, it joins the graph again as a new participant
(``Session.rejoin``) and records on into the same bag; what was sent meanwhile is lost, and
the log says so.
"""

import argparse
from datetime import datetime
from pathlib import Path
import sys
import time
from typing import NamedTuple

from diagnostic_msgs.msg import DiagnosticArray
import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import ReaderError
from rosbags.typesys import get_typestore, Stores
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from dualjoint_ros.nodes.process import StopRequest
from dualjoint_ros.nodes.qos import DIAGNOSTICS_QOS, LOOP_QOS, SAMPLE_QOS
from dualjoint_ros.tools.bag_storage import BagWriter, RecorderError, repair

FLUSH_PERIOD = 0.5  # s, default time between two flushes to the file
PROGRESS_PERIOD = 1.0  # s
DRAIN_TIME = 0.2  # s, longest time spent taking already received messages after a signal
DRAIN_QUIET = 0.05  # s without a message that ends the drain
RECORD_DEPTH = 5000  # samples queued per subscription (10 s at 500 Hz, as a lockstep plant keeps)
# s between two turns of the loop that mean the process stood still: Fast DDS's shared-memory
# health check (healthy_check_timeout_ms, 1000 ms) may have marked its ports as not OK.
STOOD_STILL = 1.0
DEAF_AFTER = 2.0  # s with no message after standing still, publishers matched: rejoin


class TopicSpec(NamedTuple):
    """What the recorder knows of a topic: its message type and the QoS of its publishers."""

    type_name: str
    msg_class: type
    qos: QoSProfile

    def subscription_qos(self):
        """
        Return the recorder's QoS: the publishers' reliability and durability, a deep queue.

        The loop's own subscribers keep depth 1 (a late sample is replaced); the recorder
        queues up to RECORD_DEPTH samples, so that a flush or a pause of its process loses
        none.  The depth does not take part in QoS matching.
        """
        return QoSProfile(history=HistoryPolicy.KEEP_LAST,
                          depth=max(self.qos.depth, RECORD_DEPTH),
                          reliability=self.qos.reliability, durability=self.qos.durability)


_DIAGNOSTICS = QoSProfile(depth=DIAGNOSTICS_QOS)
# /clock: best effort matches any publisher (rclcpp's ClockQoS is best effort, depth 1).
_CLOCK = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                    reliability=ReliabilityPolicy.BEST_EFFORT,
                    durability=DurabilityPolicy.VOLATILE)
# The project's topics (names relative to the node namespace unless absolute).
TOPICS = {
    'actuators/state': TopicSpec('sensor_msgs/msg/JointState', JointState, SAMPLE_QOS),
    'joint/state': TopicSpec('sensor_msgs/msg/JointState', JointState, LOOP_QOS),
    'joint/effort_command': TopicSpec('sensor_msgs/msg/JointState', JointState, LOOP_QOS),
    'actuators/force_command': TopicSpec('sensor_msgs/msg/JointState', JointState, LOOP_QOS),
    'joint/true_state': TopicSpec('sensor_msgs/msg/JointState', JointState, SAMPLE_QOS),
    'joint/reference': TopicSpec('trajectory_msgs/msg/JointTrajectory', JointTrajectory,
                                 LOOP_QOS),
    '/diagnostics': TopicSpec('diagnostic_msgs/msg/DiagnosticArray', DiagnosticArray,
                              _DIAGNOSTICS),
    '/clock': TopicSpec('rosgraph_msgs/msg/Clock', Clock, _CLOCK),
}
DEFAULT_TOPICS = tuple(name for name in TOPICS if name != '/clock')


def bag_qos(profile):
    """Return the rosbags Qos that describes an rclpy QoSProfile in the bag's metadata."""
    def duration(value):
        sec, nsec = divmod(value.nanoseconds, 10**9)
        return QosTime(sec, nsec)

    return Qos(QosHistory(profile.history.value), profile.depth,
               QosReliability(profile.reliability.value),
               QosDurability(profile.durability.value), duration(profile.deadline),
               duration(profile.lifespan), QosLiveliness(profile.liveliness.value),
               duration(profile.liveliness_lease_duration),
               profile.avoid_ros_namespace_conventions)


def check_topics(topics):
    """Return the topic names as a tuple, RecorderError if one is unknown or repeated."""
    topics = tuple(topics)
    if not topics:
        raise RecorderError('topics: at least one topic is needed')
    for name in topics:
        if name not in TOPICS:
            raise RecorderError(
                f'topics: unknown topic {name!r}; known topics: {", ".join(TOPICS)}')
    repeated = sorted({name for name in topics if topics.count(name) > 1})
    if repeated:
        raise RecorderError(f'topics: {", ".join(repeated)} given more than once')
    return topics


# -- node ---------------------------------------------------------------------------------------
class Recorder(Node):
    """Subscribe (raw CDR) to the chosen topics and write every message to a BagWriter."""

    def __init__(self, bag, topics, replacing=None, **kwargs):
        """
        Subscribe to topics and add one bag connection per topic (resolved name).

        replacing: the Recorder this one takes over from (a rejoin): its bag connections and
        its last receive stamp, so the bag goes on as one recording.
        """
        super().__init__('recorder', **kwargs)
        self.bag = bag
        self.last_stamp = 0 if replacing is None else replacing.last_stamp
        self.connections = {} if replacing is None else dict(replacing.connections)
        self.subscriptions_by_name = {}
        typestore = get_typestore(Stores.ROS2_JAZZY)
        clock = self.get_clock()
        for name in topics:
            spec = TOPICS[name]
            if name not in self.connections:
                self.connections[name] = bag.add_connection(
                    self.resolve_topic_name(name), spec.type_name, typestore=typestore,
                    offered_qos_profiles=[bag_qos(spec.qos)])
            connection = self.connections[name]
            self.subscriptions_by_name[name] = self.create_subscription(
                spec.msg_class, name, self._writer(connection, clock), spec.subscription_qos(),
                raw=True)

    def _writer(self, connection, clock):
        write = self.bag.write

        def on_message(data):
            # Receive time on the node clock, kept non-decreasing for unindexed readers.
            stamp = max(clock.now().nanoseconds, self.last_stamp)
            self.last_stamp = stamp
            write(connection, stamp, data)
        return on_message

    def counts(self):
        """Return {topic as given: messages written}."""
        return {name: self.bag.counts[c.id] for name, c in self.connections.items()}

    def publishers(self):
        """Return {topic as given: publishers matched}: whom the recorder hears."""
        return {name: subscription.get_publisher_count()
                for name, subscription in self.subscriptions_by_name.items()}


class Session:
    """The recorder's participant on the graph: its context, its Recorder node, its executor."""

    def __init__(self, ros_argv, bag, topics):
        """Join the graph with ros_argv (remappings, parameters) and subscribe to topics."""
        self.ros_argv, self.bag, self.topics = ros_argv, bag, topics
        self.rejoins = 0
        self.context, self.recorder, self.executor = self._join(None)

    def _join(self, replacing):
        """Return a new (context, Recorder, executor); replacing: the Recorder it takes over."""
        context = Context()
        rclpy.init(args=self.ros_argv, context=context,
                   signal_handler_options=SignalHandlerOptions.NO)
        try:
            recorder = Recorder(self.bag, self.topics, replacing, context=context)
            executor = EventsExecutor(context=context)
            executor.add_node(recorder)
        except BaseException:
            context.try_shutdown()
            raise
        return context, recorder, executor

    def rejoin(self):
        """
        Join again as a new participant, then leave with the old one.

        The new one is created first so that it draws another participant id: other ports
        than the ones that were marked as not OK.
        """
        joined = self._join(self.recorder)
        self.leave()
        self.context, self.recorder, self.executor = joined
        self.rejoins += 1

    def leave(self):
        """Destroy the node and shut the context down (what was received is written)."""
        self.executor.remove_node(self.recorder)
        self.recorder.destroy_node()
        self.context.try_shutdown()


# -- command line -------------------------------------------------------------------------------
def _positive(text):
    try:
        value = float(text)
    except ValueError:
        value = float('nan')
    if not 0.0 < value < float('inf'):
        raise argparse.ArgumentTypeError(f'must be a finite number > 0, got {text!r}')
    return value


def _parser():
    parser = argparse.ArgumentParser(
        prog='recorder', description=__doc__.split('\n\n')[0].strip(),
        epilog='Known topics: ' + ', '.join(TOPICS) + '.  ROS arguments follow --ros-args.')
    parser.add_argument('--topics', nargs='+', default=list(DEFAULT_TOPICS), metavar='TOPIC',
                        help='topics to record, relative to the node namespace '
                        '(default: every loop topic and /diagnostics)')
    parser.add_argument('-o', '--output', type=Path, default=None,
                        help='bag directory to create (default: rosbag2_<date>-<time>)')
    parser.add_argument('--duration', type=_positive, default=None,
                        help='stop after this many seconds (wall clock; default: until '
                        'SIGINT/SIGTERM)')
    parser.add_argument('--flush-period', type=_positive, default=FLUSH_PERIOD,
                        help='seconds between flushes to the file; bounds what kill -9 can '
                        'lose (default: %(default)s)')
    parser.add_argument('--repair', type=Path, metavar='BAG', default=None,
                        help='make the bag of a recorder that died readable, then exit')
    return parser


def _check_arguments(parser, args):
    try:
        args.topics = check_topics(args.topics)
    except RecorderError as error:
        parser.error(str(error))
    if args.output is None:
        args.output = Path(datetime.now().strftime('rosbag2_%Y_%m_%d-%H_%M_%S'))
    if args.output.exists():
        parser.error(f'output: {args.output} exists already, not overwriting')
    if not args.output.parent.is_dir():
        parser.error(f'output: parent directory {args.output.parent} does not exist')


def _progress_line(elapsed, counts, publishers):
    """Return the progress line: messages per topic; after 'publishers', those matched."""
    total = sum(counts.values())
    per_topic = '  '.join(f'{name}={count}' for name, count in counts.items())
    matched = '  '.join(f'{name}={count}' for name, count in publishers.items())
    return f'[recorder] {elapsed:6.1f} s  {total} messages  {per_topic};  publishers  {matched}'


def summary_lines(bag, session, elapsed):
    """Return the end-of-recording summary: messages and rate per topic, flushes, rejoins."""
    recorder = session.recorder
    counts = recorder.counts()
    lines = [f'[recorder] recorded {sum(counts.values())} messages in {elapsed:.1f} s to '
             f'{bag.path}', '| topic | type | messages | rate (Hz) |', '|---|---|---|---|']
    for name, connection in recorder.connections.items():
        rate = counts[name] / elapsed if elapsed > 0 else 0.0
        lines.append(f'| {connection.topic} | {connection.msgtype} | {counts[name]} | '
                     f'{rate:.1f} |')
    size = bag.mcap_path.stat().st_size
    lines.append(f'{bag.file.commits} writes to {bag.mcap_path.name} '
                 f'({size / 2**20:.2f} MiB), longest {1e3 * bag.file.longest_commit:.2f} ms')
    if session.rejoins:
        lines.append(f'joined the graph again {session.rejoins} times after standing still: '
                     'messages sent meanwhile are missing')
    return lines


def _drain(session):
    """Take the messages already received: spin until none came for QUIET s (at most DRAIN)."""
    now = time.monotonic()
    end, quiet_since = now + DRAIN_TIME, now
    last = sum(session.recorder.counts().values())
    while now < end and now - quiet_since < DRAIN_QUIET:
        session.executor.spin_once(timeout_sec=0.01)
        total, now = sum(session.recorder.counts().values()), time.monotonic()
        if total != last:
            last, quiet_since = total, now


class StandStillWatch:
    """Tell a stand-still of this process; after one, tell whether messages came again."""

    def __init__(self, now):
        self.last_turn = now
        self.since = None  # when the last stand-still ended, while no message has come since
        self.total = 0  # messages written when it ended

    def turn(self, now, recorder):
        """
        Record a turn of the loop at now; return what to do: None, 'rejoin', or a line to log.

        A line when a stand-still of more than STOOD_STILL s ends; 'rejoin' when DEAF_AFTER s
        later the recorder has written no message though publishers are matched.
        """
        stood, self.last_turn = now - self.last_turn, now
        if stood > STOOD_STILL:
            self.since, self.total = now, sum(recorder.counts().values())
            return (f'[recorder] WARN stood still for {stood:.1f} s (stopped or starved): '
                    'watching that messages come again')
        if self.since is None:
            return None
        if sum(recorder.counts().values()) != self.total:
            self.since = None
            return None
        if now - self.since > DEAF_AFTER and any(recorder.publishers().values()):
            self.since = None
            return 'rejoin'
        return None


def _spin(session, bag, args, stop):
    """Spin until stopped or the duration ends, flushing and reporting progress on time."""
    started = time.monotonic()
    deadline = started + args.duration if args.duration else float('inf')
    next_flush = started + args.flush_period
    next_report = started + PROGRESS_PERIOD
    watch = StandStillWatch(started)
    while not stop.requested and session.context.ok():
        now = time.monotonic()
        if now >= deadline:
            break
        wait = min(next_flush, next_report, deadline) - now
        session.executor.spin_once(timeout_sec=min(max(wait, 0.0), 0.1))
        now = time.monotonic()
        action = watch.turn(now, session.recorder)
        if action == 'rejoin':
            print(f'[recorder] WARN no message in {DEAF_AFTER:.0f} s after standing still, '
                  'publishers matched: joining the graph again as a new participant (what '
                  'was sent meanwhile is lost)', flush=True)
            session.rejoin()
        elif action is not None:
            print(action, flush=True)
        if now >= next_flush:
            bag.checkpoint()
            next_flush = max(next_flush + args.flush_period, now)
        if now >= next_report:
            recorder = session.recorder
            print(_progress_line(now - started, recorder.counts(), recorder.publishers()),
                  flush=True)
            next_report += PROGRESS_PERIOD
    if stop.requested:
        _drain(session)
    return time.monotonic() - started


def _record(args, ros_argv):
    """Record until SIGINT/SIGTERM or the duration; always close the bag."""
    stop = StopRequest()  # the loop stops between callbacks and closes the bag
    bag = BagWriter(args.output)
    bag.set_custom_data('dualjoint_ros.recorder.topics', ','.join(args.topics))
    session = None
    try:
        bag.open()
        session = Session(ros_argv, bag, args.topics)
        bag.checkpoint()
        print(f'[recorder] recording {len(args.topics)} topics to {args.output} '
              f'(flush every {args.flush_period} s)', flush=True)
        elapsed = 0.0
        try:
            elapsed = _spin(session, bag, args, stop)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        bag.close()
        print('\n'.join(summary_lines(bag, session, elapsed)), flush=True)
    except BaseException:
        if bag.storage is not None:
            bag.checkpoint()  # keep what was received; the bag stays readable
        raise
    finally:
        if session is not None:
            session.leave()
    return 0


def main(argv=None):
    """Run the recorder (see the module docstring); returns a process exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = _parser()
    args = parser.parse_args(remove_ros_args(['recorder', *argv])[1:])
    if args.repair is not None:
        try:
            cut, count = repair(args.repair)
        except (RecorderError, ReaderError, OSError) as error:
            print(f'recorder: {error}', file=sys.stderr)
            return 1
        print(f'[recorder] {args.repair}: cut {cut} bytes of a torn end; {count} messages '
              'readable', flush=True)
        return 0
    _check_arguments(parser, args)
    return _record(args, ['recorder', *argv])


if __name__ == '__main__':
    sys.exit(main())
