"""
live_view node: a Foxglove WebSocket server (foxglove-sdk) serving the running loop.

Every loop topic and /diagnostics is a channel with its ROS 2 schema (ros2msg) and CDR
encoding; the serialized bytes of each message are forwarded as received (``raw=True``
subscriptions, never decoded and re-encoded).  A loop topic is subscribed on the ROS side only
while a Foxglove client subscribes to its channel (or to the scene, which needs joint/state and
joint/reference); /diagnostics always, for the scene's health colours.  The ROS subscriptions
are best effort, so the loop's reliable publishers never wait for the viewer.  The scene
(``dualjoint/scene``, foxglove.SceneUpdate, protobuf) is drawn at ``scene_rate_hz`` from the
geometry parameters, the latest joint/state and joint/reference, and the nodes' diagnostics.
With ``parameters`` = read or read_write, the protocol's parameter capability forwards get and
set requests to the nodes' parameter services (names ``/<node>.<parameter>``, as Foxglove's
ROS 2 bridge names them); a refused set is reported to the client with the node's reason, and
changes announced on /parameter_events are pushed to the clients subscribed to those names.

The SDK calls the listener from its own threads; everything that touches rclpy runs on the
node's executor (a task queue drained by a timer), the SDK thread only waits for the answer.
"""

import math
import queue
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
import foxglove
from foxglove import Channel, Context, Schema
from foxglove.channels import SceneUpdateChannel
from foxglove.websocket import Capability, ServerListener, StatusLevel
from rcl_interfaces.msg import ParameterEvent, ParameterType
from rclpy.parameter import Parameter as RosParameter
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from dualjoint_ros.core.errors import ConfigurationError
from dualjoint_ros.core.parameters import Param, ParameterError
from dualjoint_ros.live_view.scene import actuator_health, joint_scene
from dualjoint_ros.live_view.scene_messages import scene_update
from dualjoint_ros.live_view.schemas import ros2msg_schema, schema_name
from dualjoint_ros.nodes.base import DualJointNode
from dualjoint_ros.nodes.node_parameters import geometry_from, GEOMETRY_PARAMS
from dualjoint_ros.nodes.process import run

# Forwarded topics (relative names, resolved in the node's namespace) and their types.
TOPICS = {
    'joint/state': 'sensor_msgs/msg/JointState',
    'joint/true_state': 'sensor_msgs/msg/JointState',
    'joint/reference': 'trajectory_msgs/msg/JointTrajectory',
    'joint/effort_command': 'sensor_msgs/msg/JointState',
    'actuators/state': 'sensor_msgs/msg/JointState',
    'actuators/force_command': 'sensor_msgs/msg/JointState',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}
SCENE_TOPICS = ('joint/state', 'joint/reference')
SCENE_CHANNEL = 'dualjoint/scene'
LOOP_NODES = 'hydraulic_plant,sensor_fusion,joint_controller,force_allocator,reference_generator'
# Best effort: a reliable writer never waits for (or resends to) the viewer.
VIEW_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
SERVICE_PERIOD = 0.02  # s, period of the task queue and subscription check
RESYNC_PERIOD_NS = 1_000_000_000  # subscriptions are re-checked at least this often
STATE_MAX_AGE_NS = 500_000_000  # an older joint/state draws no crank
PARAMETER_TIMEOUT = 2.0  # s, per round of parameter service calls


def _types():
    return {'sensor_msgs/msg/JointState': JointState,
            'trajectory_msgs/msg/JointTrajectory': JointTrajectory,
            'diagnostic_msgs/msg/DiagnosticArray': DiagnosticArray}


# -- parameter values between ROS and the foxglove protocol -----------------------------------
def ros_to_native(value):
    """Return a rcl_interfaces ParameterValue as the native value of a foxglove Parameter."""
    if value.type == ParameterType.PARAMETER_NOT_SET:
        return None
    native = parameter_value_to_python(value)
    if value.type == ParameterType.PARAMETER_BYTE_ARRAY:
        return b''.join(native) if native and isinstance(native[0], bytes) else bytes(native)
    if value.type in (ParameterType.PARAMETER_BOOL_ARRAY, ParameterType.PARAMETER_INTEGER_ARRAY,
                      ParameterType.PARAMETER_DOUBLE_ARRAY,
                      ParameterType.PARAMETER_STRING_ARRAY):
        return list(native)
    return native


def native_to_ros(name, value, current_type):
    """
    Return the rclpy Parameter setting name to value, typed as the node declared it.

    A number for a double parameter becomes a float (the protocol may send 1 for 1.0); any
    other mismatch is passed on as it is, so the node refuses it with its own reason.
    """
    if current_type == ParameterType.PARAMETER_DOUBLE and isinstance(value, int) \
            and not isinstance(value, bool):
        value = float(value)
    elif current_type == ParameterType.PARAMETER_DOUBLE_ARRAY and isinstance(value, list):
        value = [float(v) if isinstance(v, int) and not isinstance(v, bool) else v
                 for v in value]
    if value is None:
        raise ParameterError(f'{name}: a parameter cannot be unset')
    try:
        return RosParameter(name, value=value)
    except TypeError as error:
        raise ParameterError(f'{name}: {error}') from None


def foxglove_parameter(name, ros_value):
    """Return a foxglove Parameter of name holding a rcl_interfaces ParameterValue."""
    native = ros_to_native(ros_value)
    if ros_value.type == ParameterType.PARAMETER_DOUBLE:
        return foxglove.Parameter(name, value=float(native),
                                  type=foxglove.ParameterType.Float64)
    if ros_value.type == ParameterType.PARAMETER_DOUBLE_ARRAY:
        return foxglove.Parameter(name, value=[float(v) for v in native],
                                  type=foxglove.ParameterType.Float64Array)
    return foxglove.Parameter(name, value=native)


def split_name(name):
    """Return (node full name, parameter) of '/ns/node.param.sub'; ValueError if malformed."""
    node, dot, param = name.partition('.')
    if not node.startswith('/') or not dot or not param:
        raise ValueError(f'{name!r} is not /<node>.<parameter>')
    return node, param


class _ParameterBridge:
    """Get and set the nodes' parameters for the SDK's threads, through the node's executor."""

    def __init__(self, view, node_names, writable):
        from rclpy.parameter_client import AsyncParameterClient

        self.view = view
        self.writable = writable
        self.clients = {name: AsyncParameterClient(view, name) for name in node_names}
        self.server = None
        self.requests = 0
        self.refusals = 0

    def _gather(self, calls):
        """Run calls (name -> function returning an rclpy Future) on the node; wait for all."""
        done = {name: threading.Event() for name in calls}
        futures = {}

        def start():
            for name, call in calls.items():
                client = self.clients.get(name)
                if client is None or not client.services_are_ready():
                    done[name].set()
                    continue
                future = futures[name] = call(client)
                future.add_done_callback(lambda _, event=done[name]: event.set())
        self.view.run_on_node(start)
        deadline = time.monotonic() + PARAMETER_TIMEOUT
        results = {}
        for name, event in done.items():
            if event.wait(max(0.0, deadline - time.monotonic())) and name in futures:
                future = futures[name]
                if future.done() and future.exception() is None:
                    results[name] = future.result()
        return results

    def _values(self, wanted):
        """Return foxglove Parameters for wanted (node -> names, None for all of them)."""
        listing = {node: names for node, names in wanted.items() if names is None}
        if listing:
            found = self._gather({node: (lambda c: c.list_parameters(depth=0))
                                  for node in listing})
            for node in listing:
                wanted[node] = list(found[node].result.names) if node in found else []
        answers = self._gather({node: (lambda c, n=tuple(names): c.get_parameters(list(n)))
                                for node, names in wanted.items() if names})
        params = []
        for node, names in wanted.items():
            if node in answers:
                params += [foxglove_parameter(f'{node}.{name}', value)
                           for name, value in zip(names, answers[node].values)]
        return params

    def get(self, names):
        """Answer a getParameters request: every parameter of every node for an empty list."""
        self.requests += 1
        if not names:
            return self._values(dict.fromkeys(self.clients))
        wanted = {}
        for name in names:
            try:
                node, param = split_name(name)
            except ValueError:
                continue
            wanted.setdefault(node, []).append(param)
        return self._values(wanted)

    def _refuse(self, name, reason):
        self.refusals += 1
        if self.server is not None:
            self.server.publish_status(f'{name}: setting parameter failed: {reason}',
                                       StatusLevel.Warning)

    def set(self, parameters):
        """Answer a setParameters request: set through the node, return the values now held."""
        self.requests += 1
        if not self.writable:
            for parameter in parameters:
                self._refuse(parameter.name, 'live_view serves parameters read-only '
                             '(parameters:=read)')
            return self.get([parameter.name for parameter in parameters])
        wanted = {}
        for parameter in parameters:
            try:
                node, param = split_name(parameter.name)
            except ValueError as error:
                self._refuse(parameter.name, str(error))
                continue
            wanted.setdefault(node, []).append((param, parameter.get_value()))
        types = self._gather({node: (lambda c, n=tuple(p for p, _ in items):
                                     c.get_parameters(list(n)))
                              for node, items in wanted.items()})
        requests = {}
        for node, items in wanted.items():
            if node not in types:
                for param, _ in items:
                    self._refuse(f'{node}.{param}', f'node {node} does not answer')
                continue
            for (param, value), current in zip(items, types[node].values):
                try:
                    requests.setdefault(node, []).append(
                        native_to_ros(param, value, current.type))
                except ParameterError as error:
                    self._refuse(f'{node}.{param}', str(error))
        answers = self._gather({node: (lambda c, p=tuple(ps): c.set_parameters(list(p)))
                                for node, ps in requests.items()})
        for node, ps in requests.items():
            if node not in answers:
                for p in ps:
                    self._refuse(f'{node}.{p.name}', f'node {node} did not answer in time')
                continue
            for p, result in zip(ps, answers[node].results):
                if not result.successful:
                    self._refuse(f'{node}.{p.name}', result.reason)
        return self._values({node: [param for param, _ in items]
                             for node, items in wanted.items()})


class _Listener(ServerListener):
    """The SDK's callbacks (its threads): note subscription changes, answer parameters."""

    def __init__(self, view):
        self.view = view

    def on_subscribe(self, client, channel):
        self.view.resync = True

    def on_unsubscribe(self, client, channel):
        self.view.resync = True

    def on_get_parameters(self, client, param_names, request_id=None):
        bridge = self.view.parameter_bridge
        return bridge.get(list(param_names)) if bridge else []

    def on_set_parameters(self, client, parameters, request_id=None):
        bridge = self.view.parameter_bridge
        return bridge.set(list(parameters)) if bridge else []


class LiveViewError(ConfigurationError):
    """A live_view setting is refused, or its server cannot start where it is told to."""


class LiveViewNode(DualJointNode):
    """Serve the loop's topics, a 3D scene and the nodes' parameters to the Foxglove app."""

    NODE_NAME = 'live_view'
    PARAMS = GEOMETRY_PARAMS + (
        Param('host', '127.0.0.1', 'Address the Foxglove WebSocket server binds to (keep the '
              'loopback address; reach it from another host through an SSH tunnel)',
              read_only=True),
        Param('port', 8765, 'TCP port of the Foxglove WebSocket server (0: any free port, '
              'printed at start)', low=0, high=65535, read_only=True),
        Param('scene_rate_hz', 30.0, 'Rate of the 3D scene updates while a client shows it',
              'Hz', low=1.0, high=100.0, read_only=True),
        Param('parameters', 'read_write', "The nodes' parameters through the protocol: off, "
              'read (get only) or read_write (set forwarded to the nodes, refusals reported)',
              choices=('off', 'read', 'read_write'), read_only=True),
        Param('parameter_nodes', LOOP_NODES, 'Comma-separated nodes (in the namespace) whose '
              'parameters are served', read_only=True),
    )

    def build(self, params):
        """Return the geometry; refuse an invalid geometry or an empty node list."""
        if params['parameters'] != 'off' and not [
                name for name in params['parameter_nodes'].split(',') if name.strip()]:
            raise LiveViewError('parameter_nodes: at least one node name is needed')
        return geometry_from(params)

    def configure_node(self, built):
        """Create the channels, start the server and the timers."""
        self.geometry = built
        self.resync = True
        self.forwarded = 0
        self.scene_updates = 0
        self._tasks = queue.SimpleQueue()
        self._latest = {}  # topic -> (receipt ns, serialized bytes)
        self._statuses = {}  # node full name -> (receipt ns, level, message, values)
        self._view_subscriptions = {}
        self._drawn = ()
        self._last_sync_ns = 0
        self._foxglove_context = Context()
        self.channels = {}
        for topic, type_name in TOPICS.items():
            schema = Schema(name=schema_name(type_name), encoding='ros2msg',
                            data=ros2msg_schema(type_name).encode())
            self.channels[topic] = Channel(self.resolve_topic_name(topic), schema=schema,
                                           message_encoding='cdr', context=self._foxglove_context)
        self.scene_channel = SceneUpdateChannel(self.resolve_topic_name(SCENE_CHANNEL),
                                                context=self._foxglove_context)
        self.parameter_bridge = None
        if self.params['parameters'] != 'off':
            self.parameter_bridge = _ParameterBridge(
                self, self._node_names(), self.params['parameters'] == 'read_write')
        self.server = self._start_server()
        if self.parameter_bridge is not None:
            self.parameter_bridge.server = self.server
            # Changes made anywhere (ros2 param set, another client) reach the clients that
            # subscribed to parameter updates (the SDK sends each client only its names).
            self.create_subscription(ParameterEvent, '/parameter_events',
                                     self._parameter_event, 50)
        self.create_timer(SERVICE_PERIOD, self._service)
        self.create_timer(1.0 / self.params['scene_rate_hz'], self._publish_scene)
        self._sync_subscriptions()
        self.get_logger().info(
            f'Foxglove WebSocket server on ws://{self.params["host"]}:{self.server.port} '
            '(open it in the Foxglove app: Open connection > Foxglove WebSocket)')

    def _node_names(self):
        ns = self.get_namespace().rstrip('/')
        names = [name.strip() for name in self.params['parameter_nodes'].split(',')]
        return [name if name.startswith('/') else f'{ns}/{name}' for name in names if name]

    def _start_server(self):
        capabilities = [Capability.Parameters] if self.parameter_bridge is not None else []
        try:
            return foxglove.start_server(
                name=f'dualjoint_ros live_view {self.get_namespace()}',
                host=self.params['host'], port=self.params['port'],
                capabilities=capabilities, server_listener=_Listener(self),
                context=self._foxglove_context)
        except RuntimeError as error:
            self.refusal = (f'host, port: cannot serve on {self.params["host"]}:'
                            f'{self.params["port"]}: {error}')
            raise LiveViewError(self.refusal) from None

    # -- work for the SDK's threads ------------------------------------------------------------
    def run_on_node(self, task):
        """Queue task (no arguments) to run on the node's executor within SERVICE_PERIOD."""
        self._tasks.put(task)

    def _service(self):
        while True:
            try:
                task = self._tasks.get_nowait()
            except queue.Empty:
                break
            task()
        now = time.monotonic_ns()
        if self.resync or now - self._last_sync_ns > RESYNC_PERIOD_NS:
            self._sync_subscriptions()

    # -- forwarding ----------------------------------------------------------------------------
    def _sync_subscriptions(self):
        """Subscribe to the topics some client wants (directly or through the scene), only."""
        self.resync = False
        self._last_sync_ns = time.monotonic_ns()
        scene = self.scene_channel.has_sinks()
        for topic, channel in self.channels.items():
            wanted = (topic == '/diagnostics' or channel.has_sinks()
                      or (scene and topic in SCENE_TOPICS))
            if wanted and topic not in self._view_subscriptions:
                qos = DIAGNOSTICS_QOS if topic == '/diagnostics' else VIEW_QOS
                self._view_subscriptions[topic] = self.create_subscription(
                    _types()[TOPICS[topic]], topic, self._forwarder(topic, channel), qos,
                    raw=True)
            elif not wanted and topic in self._view_subscriptions:
                self.destroy_subscription(self._view_subscriptions.pop(topic))
                self._latest.pop(topic, None)

    def _forwarder(self, topic, channel):
        latest = self._latest
        diagnostics = topic == '/diagnostics'

        def forward(data):
            now = time.time_ns()
            latest[topic] = (now, data)
            if channel.has_sinks():
                channel.log(data, log_time=now)
                self.forwarded += 1
            if diagnostics:
                self._keep_statuses(now, data)
        return forward

    def _keep_statuses(self, now, data):
        try:
            msg = deserialize_message(data, DiagnosticArray)
        except Exception as error:  # noqa: BLE001 - any decoding failure is a bad message
            self.drop('/diagnostics', error)
            return
        for status in msg.status:
            self._statuses[status.name] = (
                now, status.level, status.message, {kv.key: kv.value for kv in status.values})

    # -- scene ---------------------------------------------------------------------------------
    def _decoded(self, topic, msg_type, now):
        entry = self._latest.get(topic)
        if entry is None or now - entry[0] > STATE_MAX_AGE_NS:
            return None, None
        try:
            return entry[0], deserialize_message(entry[1], msg_type)
        except Exception as error:  # noqa: BLE001 - any decoding failure is a bad message
            self.drop(topic, error)
            return None, None

    def current_angles(self, now):
        """Return (gamma, reference) from the latest joint/state and joint/reference, or None."""
        _, state = self._decoded('joint/state', JointState, now)
        gamma = state.position[0] if state is not None and len(state.position) else None
        receipt, trajectory = self._decoded('joint/reference', JointTrajectory, now)
        return gamma, reference_angle(trajectory, receipt, now)

    def _publish_scene(self):
        if not self.scene_channel.has_sinks():
            return
        now = time.time_ns()
        gamma, reference = self.current_angles(now)
        health = actuator_health(self._statuses, self.get_namespace(), now)
        entities = joint_scene(self.geometry, gamma, reference, health)
        self.scene_channel.log(scene_update(entities, now, names=self._drawn), log_time=now)
        self._drawn = tuple(entity.id for entity in entities)
        self.scene_updates += 1

    def _parameter_event(self, event):
        if event.node not in self.parameter_bridge.clients or self.server is None:
            return
        changed = [foxglove_parameter(f'{event.node}.{p.name}', p.value)
                   for p in (*event.new_parameters, *event.changed_parameters)]
        if changed:
            self.server.publish_parameter_values(changed)

    # -- diagnostics and shutdown --------------------------------------------------------------
    def diagnostic_report(self, now_ns):
        """Report the server address, the subscribed topics and what was forwarded."""
        values = {'url': f'ws://{self.params["host"]}:{self.server.port}',
                  'subscribed_topics': ', '.join(sorted(self._view_subscriptions)),
                  'forwarded_messages': self.forwarded, 'scene_updates': self.scene_updates}
        if self.parameter_bridge is not None:
            values.update(parameter_requests=self.parameter_bridge.requests,
                          parameter_refusals=self.parameter_bridge.refusals)
        return 'OK', 'serving', values

    def _stop_serving(self):
        """Stop the server (closing every client) and drop the view's own subscriptions."""
        server = getattr(self, 'server', None)
        if server is not None:
            server.stop()
            self.server = None
        for subscription in getattr(self, '_view_subscriptions', {}).values():
            self.destroy_subscription(subscription)
        self._view_subscriptions = {}

    def on_cleanup(self, state):
        """Stop serving, then destroy what configure created."""
        self._stop_serving()
        return super().on_cleanup(state)

    def on_shutdown(self, state):
        """Stop serving, then shut down."""
        self._stop_serving()
        return super().on_shutdown(state)

    def on_error(self, state):
        """Stop serving, then handle the error as every node does."""
        self._stop_serving()
        return super().on_error(state)

    def destroy_node(self):
        """Stop the server (closing every client), then destroy the node."""
        self._stop_serving()
        return super().destroy_node()


def reference_angle(trajectory, receipt_ns, now_ns):
    """
    Return the reference angle at now_ns of a JointTrajectory, None if it has no position.

    The waypoint in force: the last one due at or before now (stamp + time_from_start, stamp 0
    meaning the receipt), else the first; not interpolated (the generator sends one point).
    """
    if trajectory is None or not trajectory.points:
        return None
    stamp = trajectory.header.stamp
    start = stamp.sec * 10**9 + stamp.nanosec or receipt_ns
    chosen = trajectory.points[0]
    for point in trajectory.points:
        due = start + point.time_from_start.sec * 10**9 + point.time_from_start.nanosec
        if due <= now_ns:
            chosen = point
    if not len(chosen.positions) or not math.isfinite(chosen.positions[0]):
        return None
    return chosen.positions[0]


def main(args=None):
    """Run the live_view node (ros2 run dualjoint_ros live_view)."""
    run([LiveViewNode], args)


if __name__ == '__main__':
    main()
