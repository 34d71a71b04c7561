"""
Shared tools of the fault-injection suite: a running system and its recordings.

A :class:`System` is the five executables started as separate processes (each its own Python
process, as a user runs them) with a probe that records the loop topics and /diagnostics.
Every stamp on the loop topics is a plant sample time; in real-time mode it is the system clock
(``time.time_ns()`` in the test is the same clock), so the moment a fault is set in the test
can be compared with the samples around it.  What the recordings show (tracking, stalls,
holds) and the suite's summary table: fault_analysis.
"""

from contextlib import contextmanager
import itertools
import os
from pathlib import Path
import struct
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from ros_helpers import (
    next_domain_id,
    params_in_namespace,
    params_of,
    Probe,
    Processes,
    wait_until,
)
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from dualjoint_ros.core.geometry import Geometry
from dualjoint_ros.tools.processes import write_params_file
from msg_adapters import stamp_to_ns

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'config' / 'dualjoint.yaml'
# The discovery profile the main job and scripts/start_system.sh load (docs/performance.md):
# the fault table's restart times are those of the system as users run it.
DISCOVERY_PROFILE = ROOT / 'config' / 'fastdds_fast_discovery.xml'
LOCKSTEP = ROOT / 'config' / 'lockstep.yaml'
NODES = ('hydraulic_plant', 'sensor_fusion', 'joint_controller', 'force_allocator',
         'reference_generator')
RECORD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20000,
                        reliability=ReliabilityPolicy.RELIABLE)
INPUT_TIMEOUT_NS = 50_000_000  # the default input_timeout of every node (config/dualjoint.yaml)
SAMPLE_PERIOD_NS = 2_000_000  # the plant samples at 500 Hz
WATCHDOG_PERIOD_NS = 10_000_000  # controller and allocator check their inputs every 10 ms
DIAGNOSTICS_PERIOD_S = 1.0
GEOMETRY = Geometry()  # the default geometry of config/dualjoint.yaml
# The task of every live test: a sine of 0.2 rad at 0.5 Hz about 0.785 rad.
SINE = {'profile': 'sine', 'offset': 0.785, 'amplitude': 0.2, 'frequency_hz': 0.5}
LEVELS = {DiagnosticStatus.OK: 'OK', DiagnosticStatus.WARN: 'WARN',
          DiagnosticStatus.ERROR: 'ERROR', DiagnosticStatus.STALE: 'STALE'}


def now_ns():
    """Return the system clock in ns: the clock of the plant's stamps in real-time mode."""
    return time.time_ns()


class Diagnostics:
    """
    Every DiagnosticStatus of one namespace received on /diagnostics, with its arrival (ns).

    /diagnostics is absolute: statuses of other systems on the domain (another test run that
    drew the same ROS_DOMAIN_ID) are ignored; names are kept without the namespace, so
    '/sensor_fusion' is this system's fusion.
    """

    def __init__(self, node, namespace=''):
        self.history = []
        self.latest = {}
        self.prefix = namespace.rstrip('/')
        node.create_subscription(DiagnosticArray, '/diagnostics', self._keep, 100)

    def _keep(self, msg):
        arrived = now_ns()
        for status in msg.status:
            if not status.name.startswith(self.prefix + '/'):
                continue
            name = status.name[len(self.prefix):]
            entry = (arrived, name, status.level, status.message,
                     {kv.key: kv.value for kv in status.values})
            self.history.append(entry)
            self.latest[name] = entry

    def level(self, name):
        """Return the latest level byte of node name (a full name, '/sensor_fusion')."""
        entry = self.latest.get(name)
        return None if entry is None else entry[2]

    def all_ok(self, names=NODES, namespace=''):
        return all(self.level(f'{namespace}/{name}') == DiagnosticStatus.OK for name in names)

    def first(self, name, after_ns, predicate=lambda entry: True):
        """Return the first report of name arrived after after_ns that satisfies predicate."""
        for entry in list(self.history):
            if entry[0] > after_ns and entry[1] == name and predicate(entry):
                return entry
        return None

    def wait(self, name, after_ns, predicate, timeout):
        """Wait for a report of name after after_ns satisfying predicate; return it or None."""
        return wait_until(lambda: self.first(name, after_ns, predicate), timeout)

    def dropped(self, name):
        """Return the latest dropped_messages count of node name (0 before any report)."""
        entry = self.latest.get(name)
        return 0 if entry is None else int(entry[4].get('dropped_messages', '0'))

    def dropped_total(self, names=NODES):
        return sum(self.dropped(f'/{name}') for name in names)


def last_reports(system, names=NODES):
    """Return 'node LEVEL: message' of every node's latest report, for a failure's message."""
    return '; '.join(f'{name} {LEVELS.get(entry[2], entry[2])}: {entry[3]}' for name, entry in (
        (name, system.diagnostics.latest.get(f'/{name}')) for name in names) if entry) or 'none'


def is_level(level):
    """Return a predicate on a diagnostics entry: the level is level."""
    return lambda entry: entry[2] == level


_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')


class Sample:
    """The fields of one JointState the analysis reads: stamp (ns), frame_id and the arrays."""

    __slots__ = ('stamp', 'frame_id', 'name', 'position', 'velocity', 'effort')


def parse_joint_state(data):
    """
    Return the Sample of one serialized sensor_msgs/JointState (little-endian CDR).

    About 3 us against 30-150 us for rclpy's deserialize_message: the probe records four
    500 Hz topics raw and parses them only for the analysis.
    """
    buf = memoryview(data)[4:]  # after the encapsulation header; alignment counts from here
    sec, nanosec = _STAMP.unpack_from(buf, 0)
    size, = _U32.unpack_from(buf, 8)
    sample = Sample()
    sample.stamp = sec * 1_000_000_000 + nanosec
    sample.frame_id = bytes(buf[12:11 + size]).decode() if size else ''
    offset = (12 + size + 3) & ~3
    count, = _U32.unpack_from(buf, offset)
    offset += 4
    names = []
    for _ in range(count):
        offset = (offset + 3) & ~3
        size, = _U32.unpack_from(buf, offset)
        names.append(bytes(buf[offset + 4:offset + 3 + size]).decode())
        offset += 4 + size
    arrays = []
    for _ in range(3):
        offset = (offset + 3) & ~3
        count, = _U32.unpack_from(buf, offset)
        offset += 4
        if count:
            offset = (offset + 7) & ~7
        arrays.append(struct.unpack_from(f'<{count}d', buf, offset))
        offset += 8 * count
    sample.name = names
    sample.position, sample.velocity, sample.effort = arrays
    return sample


class JointStateLog:
    """Serialized JointStates as received (cheap callback), parsed when first read."""

    def __init__(self):
        self.raw = []
        self._parsed = []
        self._lock = threading.Lock()

    def _parse(self):
        with self._lock:
            for data in self.raw[len(self._parsed):len(self.raw)]:
                self._parsed.append(parse_joint_state(data))
            return self._parsed

    def __len__(self):
        return len(self.raw)

    def __bool__(self):
        return bool(self.raw)

    def __getitem__(self, index):
        return self._parse()[index]

    def __iter__(self):
        return iter(list(self._parse()))


class FastProbe(Probe):
    """
    The test probe of ros_helpers, spun by rclpy's EventsExecutor.

    Four loop topics at 500 Hz are more than the SingleThreadedExecutor keeps up with on a
    small machine (it fell 0.5 s behind on the 2-core test VM, loading the system under test);
    the EventsExecutor takes them with a fraction of the CPU.
    """

    def __init__(self, domain_id, namespace='/'):
        import threading

        import rclpy
        from rclpy.context import Context
        from rclpy.experimental import EventsExecutor

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('test_probe', namespace=namespace, context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._running = True
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()
        self._clients = {}

    def parameter_client(self, node_name, timeout=15.0):
        """Return the parameter client of node_name, made once (a new one needs discovery)."""
        if node_name not in self._clients:
            self._clients[node_name] = super().parameter_client(node_name, timeout)
        return self._clients[node_name]


_NAMESPACES = itertools.count()


class System:
    """
    The five nodes as processes on a private domain, and a probe recording the loop.

    The nodes run in a namespace of their own (/f<pid>_<n>), /clock included in lockstep: on
    a machine where other test runs may draw the same ROS_DOMAIN_ID, no topic, service or
    diagnostics name of theirs can be taken for this system's.
    """

    def __init__(self, tmp_dir, domain_id, params=None, topics=('truth',), label='',
                 lockstep=False, nodes=NODES):
        self.tmp_dir = Path(tmp_dir)
        self.domain_id = domain_id
        self.params = dict(params or {})
        self.label = label
        self.namespace = f'/f{os.getpid()}_{next(_NAMESPACES)}'
        self.lockstep = lockstep
        self.processes = Processes(domain_id, self.tmp_dir)
        self.processes.env.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE', str(DISCOVERY_PROFILE))
        self.nodes = {}
        self.probe = None
        self._restarts = 0
        # This system's params file names its nodes in its namespace (lockstep.yaml's too).
        self.params_file = str(write_params_file(
            self.tmp_dir / f'{label}params.yaml', params_in_namespace(
                self.namespace, params_of(LOCKSTEP) if lockstep else {}, self.params)))
        try:
            self.probe = FastProbe(domain_id, self.namespace)
            self.diagnostics = Diagnostics(self.probe.node, self.namespace)
            self.recorded = {name: self._record(name) for name in topics}
            for name in nodes:
                self.start(name)
        except BaseException:
            self.close()
            raise

    _TOPICS = {'truth': (JointState, 'joint/true_state'),
               'actuators': (JointState, 'actuators/state'),
               'joint': (JointState, 'joint/state'),
               'effort': (JointState, 'joint/effort_command'),
               'force': (JointState, 'actuators/force_command'),
               'reference': (JointTrajectory, 'joint/reference')}

    def _record(self, name):
        msg_type, topic = self._TOPICS[name]
        if msg_type is not JointState:
            return self.probe.collect(msg_type, topic, RECORD_QOS)
        log = JointStateLog()
        self.probe.node.create_subscription(msg_type, topic, log.raw.append, RECORD_QOS,
                                            raw=True)
        return log

    def __getitem__(self, name):
        return self.recorded[name]

    def argv(self, name):
        """
        Return the --ros-args of node name: the default file, this system's, its namespace.

        In lockstep, /clock (an absolute name, the one the namespace leaves shared) is
        remapped into the namespace too, so that no other lockstep plant on the domain moves
        this system's clocks.
        """
        clock = ('-r', f'/clock:={self.namespace}/clock') if self.lockstep else ()
        return ('--params-file', str(CONFIG), '--params-file', self.params_file,
                '-r', f'__ns:={self.namespace}', *clock)

    def start(self, name):
        """Start (or restart) node name as its own process."""
        label = f'{self.label}{name}' + (f'.{self._restarts}' if name in self.nodes else '')
        self._restarts += name in self.nodes
        self.nodes[name] = self.processes.start(name, *self.argv(name), label=label)
        return self.nodes[name]

    def wait_all_ok(self, timeout=60.0):
        assert wait_until(lambda: self.diagnostics.all_ok(), timeout), {
            name: (LEVELS.get(entry[2]), entry[3])
            for name, entry in self.diagnostics.latest.items()}

    def caught_up(self, until_ns, timeout=5.0):
        """Wait until the probe has received the plant's samples up to until_ns."""
        truth = self['truth']
        assert wait_until(lambda: truth and stamp(truth[-1]) >= until_ns, timeout, 0.01), \
            'the probe fell behind the plant (or the plant stopped)'

    def set(self, node, values):
        """Set parameters live; assert they were taken; return (request_ns, reply_ns)."""
        request = now_ns()
        results = self.probe.set_parameters(node, values)
        reply = now_ns()
        assert all(result.successful for result in results), [r.reason for r in results]
        return request, reply

    def trigger(self, service, timeout=10.0):
        """Call a std_srvs/Trigger service (absolute names in this namespace)."""
        from std_srvs.srv import Trigger

        if service.startswith('/'):
            service = self.namespace + service
        client = self.probe.node.create_client(Trigger, service)
        try:
            assert client.wait_for_service(timeout_sec=timeout), f'{service} not found'
            request = now_ns()
            future = client.call_async(Trigger.Request())
            assert wait_until(future.done, timeout, 0.005), f'{service} did not answer'
            return request, future.result()
        finally:
            self.probe.node.destroy_client(client)

    def alive(self, names=NODES):
        return {name: self.nodes[name].poll() is None for name in names}

    def close(self):
        if self.probe is not None:
            self.probe.close()
        self.processes.stop_all()


@contextmanager
def sine_system(tmp_dir, topics):
    """
    Run the System of a live fault module: tracking SINE, recording topics; close it after.

    Yields it once every node reports OK and the sine's start transient (1.5 s) is over.
    """
    running = System(tmp_dir, next_domain_id(), {'reference_generator': SINE}, topics=topics)
    try:
        running.wait_all_ok()
        time.sleep(1.5)  # the sine's start transient
        yield running
    finally:
        running.close()


def fault_values(part, index, mode, magnitude=0.0):
    """
    Return the plant parameters injecting (or, with 'none', clearing) a fault of part index.

    part is 'sensor' or 'actuator' (fault.sensor_N.*, fault.actuator_N.*).  The magnitude goes
    first when injecting and last when clearing: rclpy's SetParameters service applies a
    request's parameters one at a time, and the plant crashes on a 'lag' mode with the
    default magnitude 0 (see the report: the plant does not validate its fault parameters
    before applying them).
    """
    mode_value = {f'fault.{part}_{index}.mode': mode}
    magnitude_value = {f'fault.{part}_{index}.magnitude': magnitude}
    if mode == 'none':
        return {**mode_value, **magnitude_value}
    return {**magnitude_value, **mode_value}


def stamp(msg):
    """Return the stamp (ns) of a Sample or a message."""
    return msg.stamp if isinstance(msg, Sample) else stamp_to_ns(msg.header.stamp)
