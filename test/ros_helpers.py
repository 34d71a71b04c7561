"""Test helpers: an isolated DDS domain per test, processes always cleaned up, a probe node."""

import contextlib
import itertools
import os
from pathlib import Path
import signal
import subprocess
import time

from ament_index_python.packages import get_package_prefix
import yaml

from dualjoint_ros.tools.experiment_scenarios import NODES
from dualjoint_ros.tools.processes import wait_until, write_params_file

_DOMAINS = itertools.count()


def next_domain_id():
    """Return a ROS_DOMAIN_ID of this test run's own (scripts/test sets the base)."""
    base = int(os.environ.get('ROS_DOMAIN_ID', '100'))
    return 1 + (base + next(_DOMAINS)) % 200


def executable(name):
    """Return the installed executable of dualjoint_ros, found as ros2 run finds it."""
    return os.path.join(get_package_prefix('dualjoint_ros'), 'lib', 'dualjoint_ros', name)


@contextlib.contextmanager
def private_context(domain_id):
    """Yield an rclpy Context initialised on domain_id; shut it down afterwards."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


class Processes:
    """Start executables on one domain; stop them all (SIGINT, then SIGKILL) at the end."""

    def __init__(self, domain_id, log_dir):
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id),
                        ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
        self.log_dir = log_dir
        self.started = []

    def start(self, name, *ros_args, label=None, command=None):
        """Start an executable with --ros-args ros_args; output goes to a log file."""
        label = label or name
        log = open(self.log_dir / f'{label}.log', 'w')
        argv = command or [executable(name)]
        if ros_args:
            argv = [*argv, '--ros-args', *ros_args]
        process = subprocess.Popen(argv, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                   start_new_session=True)
        process.label, process.log_path = label, self.log_dir / f'{label}.log'
        self.started.append(process)
        return process

    def log(self, process):
        """Return everything the process has logged so far."""
        return process.log_path.read_text()

    def stop(self, process, sig=signal.SIGINT, timeout=10.0):
        """Signal a process group and return its exit code (SIGKILL after timeout)."""
        if process.poll() is None:
            try:
                os.killpg(process.pid, sig)
            except ProcessLookupError:
                pass
        try:
            return process.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            return process.wait(5)

    def stop_all(self):
        for process in reversed(self.started):
            self.stop(process)


class Probe:
    """A test-side rclpy node in a private Context on a given domain, spun in a thread."""

    def __init__(self, domain_id, namespace='/'):
        import threading

        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('test_probe', namespace=namespace, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._running = True
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        while self._running:
            self.executor.spin_once(timeout_sec=0.05)

    def collect(self, msg_type, topic, qos=None, raw=False):
        """Subscribe and return the list the messages (serialized ones if raw) are appended to."""
        from dualjoint_ros.nodes.qos import LOOP_QOS

        received = []
        self.node.create_subscription(msg_type, topic, received.append, qos or LOOP_QOS, raw=raw)
        return received

    def publisher(self, msg_type, topic, qos=None):
        from dualjoint_ros.nodes.qos import LOOP_QOS

        return self.node.create_publisher(msg_type, topic, qos or LOOP_QOS)

    def _call(self, future, timeout):
        end = time.monotonic() + timeout
        while not future.done() and time.monotonic() < end:
            time.sleep(0.01)
        assert future.done(), 'parameter service call timed out'
        return future.result()

    def parameter_client(self, node_name, timeout=15.0):
        from rclpy.parameter_client import AsyncParameterClient

        client = AsyncParameterClient(self.node, node_name)
        assert client.wait_for_services(timeout_sec=timeout), f'{node_name} services not found'
        return client

    def set_parameters(self, node_name, values, timeout=10.0):
        """Set parameters through the parameter services (as ros2 param set does)."""
        from rclpy.parameter import Parameter

        client = self.parameter_client(node_name)
        future = client.set_parameters(
            [Parameter(name, value=value) for name, value in values.items()])
        return self._call(future, timeout).results

    def get_parameters(self, node_name, names, timeout=10.0):
        from rclpy.parameter import parameter_value_to_python

        client = self.parameter_client(node_name)
        values = self._call(client.get_parameters(list(names)), timeout).values
        return {name: parameter_value_to_python(v) for name, v in zip(names, values)}

    def close(self):
        self._running = False
        self._thread.join(5)
        self.executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


ROOT = Path(__file__).resolve().parents[1]
CONFIG = str(ROOT / 'config' / 'dualjoint.yaml')


def keep_all_qos():
    """
    Return the QoS of a probe that must receive every sample of a run: reliable, keep 20000.

    The run goes on while the probe catches up: its reader keeps every sample until taken (with
    2000 kept, a lagging probe lost a lockstep window's oldest: 1116 of 2000 received in CI).
    """
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20000,
                      reliability=ReliabilityPolicy.RELIABLE)


def run_namespace(label):
    """Return a namespace of this test process's own for the run labelled label."""
    return f'/t{os.getpid()}_{label}'


def watch_simulated_time(probe, label):
    """
    Return a function giving the stamp (s) of run label's latest true state received (0 before).

    The probe reads joint/true_state best effort with depth 1: a reader the run's plant never
    resends to.
    """
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from msg_adapters import stamp_to_ns

    latest = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.BEST_EFFORT)
    seen = probe.collect(JointState, f'{run_namespace(label)}/joint/true_state', latest, raw=True)

    def simulated_s():
        return stamp_to_ns(deserialize_message(seen[-1], JointState).header.stamp) * 1e-9 \
            if seen else 0.0
    return simulated_s


def params_of(path):
    """Return {node: {parameter: value}} of a ROS params file."""
    return {node: dict(section['ros__parameters'])
            for node, section in yaml.safe_load(Path(path).read_text()).items()}


def params_in_namespace(namespace, *layers):
    """
    Merge params layers ({node: {parameter: value}}, a later one wins) keyed into namespace.

    A params file's node keys name nodes in the root namespace: a run in a namespace of its own
    needs them re-keyed.  An absolute key ('/**', say) is kept as it is.
    """
    merged = {}
    for layer in layers:
        for node, values in layer.items():
            node = node if node.startswith('/') else f'{namespace}/{node}'
            merged.setdefault(node, {}).update(values)
    return merged


def start_lockstep_sine(processes, probe, label, composed=False, readers=1, plant=None):
    """
    Start a lockstep sine run in the namespace run_namespace(label).

    The defaults, config/lockstep.yaml and a sine reference, every node (the composed runner if
    composed) in the run's namespace, /clock included: another test run that draws the same
    ROS_DOMAIN_ID cannot move its clocks or mix its samples in.  The plant waits
    unconfigured (autostart false) until the run's readers are there: configured, then
    activated once `readers` subscriptions of joint/true_state and its publisher are
    discovered, so they see the run from its first sample.  plant: more plant parameters.
    """
    from dualjoint_ros.tools.lifecycle import LifecycleClient

    namespace = run_namespace(label)
    settings = {'reference_generator': {'profile': 'sine'},
                'hydraulic_plant': {'autostart': False, **(plant or {})}}
    params_file = write_params_file(processes.log_dir / f'{label}_sine.yaml', params_in_namespace(
        namespace, params_of(CONFIG), params_of(ROOT / 'config' / 'lockstep.yaml'), settings))
    args = ('--params-file', str(params_file), '-r', f'__ns:={namespace}',
            '-r', f'/clock:={namespace}/clock')
    for name in ('system',) if composed else NODES:
        processes.start(name, *args, label=f'{label}_{name}')
    plant_node, truth = f'{namespace}/hydraulic_plant', f'{namespace}/joint/true_state'
    client = LifecycleClient(probe.node, spin=time.sleep, timeout=30.0)
    states = client.wait_for_state([plant_node], 'unconfigured', 60)
    assert states == {plant_node: 'unconfigured'}, states
    assert client.change_state(plant_node, 'configure')
    assert wait_until(lambda: probe.node.count_publishers(truth) > 0
                      and probe.node.count_subscribers(truth) >= readers, 30)
    time.sleep(0.5)  # the matches, seen from the plant's side too
    assert client.change_state(plant_node, 'activate')
