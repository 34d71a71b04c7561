"""
live_view: schemas, the scene and its health colours in-process; the server over the real loop.

The loop runs as five processes beside the live_view process (as test/nodes/test_system.py
starts them); the tests' own Foxglove client (test/foxglove_ws.py) subscribes, decodes the CDR
with rclpy and the scene with the protobuf schema the server advertised.
"""

import base64
from bisect import bisect_left
import math
from pathlib import Path
import re
import socket
import time

import pytest
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.typesys import get_typestore, Stores

from dualjoint_ros.core.geometry import Geometry
from dualjoint_ros.live_view.node import (
    native_to_ros,
    reference_angle,
    SCENE_CHANNEL,
    split_name,
    TOPICS,
)
from dualjoint_ros.live_view.scene import (
    actuator_health,
    ActuatorHealth,
    anchors,
    COLORS,
    joint_scene,
)
from dualjoint_ros.live_view.schemas import ros2msg_schema, schema_name

ROOT = Path(__file__).resolve().parents[2]
CONFIG = str(ROOT / 'config' / 'dualjoint.yaml')
NODES = ('hydraulic_plant', 'sensor_fusion', 'joint_controller', 'force_allocator',
         'reference_generator')
OK = b'\x00'  # DiagnosticStatus.OK (a byte field)
HEALTHY = (ActuatorHealth('healthy', ''), ActuatorHealth('healthy', ''))


# -- schemas ----------------------------------------------------------------------------------
@pytest.mark.parametrize('type_name', sorted(set(TOPICS.values())))
def test_schema_has_the_same_dependencies_as_rosbags_jazzy_definitions(type_name):
    text = ros2msg_schema(type_name)
    expected, _ = get_typestore(Stores.ROS2_JAZZY).generate_msgdef(type_name, ros_version=2)
    assert sorted(re.findall(r'^MSG: (\S+)$', text, re.M)) == \
        sorted(re.findall(r'^MSG: (\S+)$', expected, re.M))

    def fields(definition):
        lines = (line.split('#', 1)[0].strip() for line in definition.splitlines())
        # rosbags qualifies the package's own types (DiagnosticStatus[] status)
        return sorted(re.sub(r'\s+', ' ', re.sub(r'\b\w+/', '', line))
                      for line in lines if line)
    assert fields(text) == fields(expected)
    assert schema_name(type_name) == type_name


# -- the scene --------------------------------------------------------------------------------
def _rotate_z(q):
    """Return the z axis turned by unit quaternion q = (x, y, z, w)."""
    x, y, z, w = q
    return (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))


def _ends(primitive):
    axis = _rotate_z(primitive.orientation)
    half = primitive.size[2] / 2
    return (tuple(p - half * a for p, a in zip(primitive.position, axis)),
            tuple(p + half * a for p, a in zip(primitive.position, axis)))


@pytest.mark.parametrize('gamma', [0.0, 0.3, math.pi / 4, 1.2, math.pi / 2])
@pytest.mark.parametrize('geometry', [Geometry(), Geometry(psi=2.0, r=0.08, k=0.3)])
def test_actuators_span_anchor_to_crank_tip_with_the_lengths_of_eqs_1_2(geometry, gamma):
    entities = {entity.id: entity for entity in joint_scene(geometry, gamma, None, HEALTHY)}
    tip = (geometry.r * math.cos(gamma), geometry.r * math.sin(gamma), 0.0)
    for index, (anchor, rho) in enumerate(zip(anchors(geometry), geometry.lengths(gamma)), 1):
        cylinder, = entities[f'actuator_{index}'].primitives
        assert cylinder.kind == 'cylinder'
        assert cylinder.size[2] == pytest.approx(rho, abs=1e-12)
        assert [pytest.approx(c, abs=1e-12) for c in _ends(cylinder)[0]] == list(anchor)
        assert [pytest.approx(c, abs=1e-12) for c in _ends(cylinder)[1]] == list(tip)
    crank = entities['crank'].primitives[0]
    assert [pytest.approx(c, abs=1e-12) for c in _ends(crank)[1]] == list(tip)
    assert 'reference' not in entities


def test_reference_ghost_is_translucent_and_no_angle_draws_only_the_base():
    entities = {e.id: e for e in joint_scene(Geometry(), 0.5, 0.9, HEALTHY)}
    ghost = entities['reference'].primitives[0]
    assert ghost.color[3] < 0.5
    assert _ends(ghost)[1][1] == pytest.approx(0.05 * math.sin(0.9))
    assert [e.id for e in joint_scene(Geometry(), None, None, HEALTHY)] == ['base']
    assert [e.id for e in joint_scene(Geometry(), math.nan, 0.2, HEALTHY)] == ['base', 'reference']


def _status(level=0, message='ok', **values):
    return (10**9, level, message, {k: str(v) for k, v in values.items()})


@pytest.mark.parametrize('fusion, allocator, expected', [
    (_status(sensor_1_healthy=True, sensor_2_healthy=True), _status(), ('healthy', 'healthy')),
    (_status(1, 'sensor 2 faulty', sensor_1_healthy=True, sensor_2_healthy=False), _status(),
     ('healthy', 'sensor_fault')),
    (_status(sensor_1_healthy=True, sensor_2_healthy=True),
     _status(1, 'failed', failed_actuators='actuator_1', fault_1='force misses'),
     ('actuator_fault', 'healthy')),
    (_status(sensor_1_healthy=False, sensor_2_healthy=True),
     _status(2, 'both', failed_actuators='actuator_1, actuator_2'),
     ('actuator_fault', 'actuator_fault')),
    (None, None, ('unknown', 'unknown')),
    (_status(sensor_1_healthy=True, sensor_2_healthy=True), None, ('unknown', 'unknown')),
])
def test_health_from_the_diagnostics_of_fusion_and_allocator(fusion, allocator, expected):
    statuses = {}
    if fusion:
        statuses['/joint2/sensor_fusion'] = fusion
    if allocator:
        statuses['/joint2/force_allocator'] = allocator
    health = actuator_health(statuses, '/joint2', now_ns=2 * 10**9)
    assert tuple(h.state for h in health) == expected
    assert all(h.color == COLORS[h.state] for h in health)
    assert tuple(h.state for h in actuator_health(statuses, '/', 2 * 10**9)) == (
        'unknown', 'unknown')
    assert tuple(h.state for h in actuator_health(statuses, '/joint2', 10 * 10**9)) == (
        'unknown', 'unknown')


def test_parameter_names_and_types_as_the_ros2_bridge_names_them():
    from rcl_interfaces.msg import ParameterType

    assert split_name('/joint2/joint_controller.pid.pole') == ('/joint2/joint_controller',
                                                               'pid.pole')
    with pytest.raises(ValueError, match='not /<node>.<parameter>'):
        split_name('joint_controller')
    assert native_to_ros('pid.pole', 6, ParameterType.PARAMETER_DOUBLE).value == 6.0
    assert isinstance(native_to_ros('pid.pole', 6, ParameterType.PARAMETER_DOUBLE).value, float)
    # A wrong type is passed on for the node to refuse with its own reason.
    assert native_to_ros('mode', 3, ParameterType.PARAMETER_STRING).value == 3


def test_reference_angle_is_the_waypoint_in_force():
    from builtin_interfaces.msg import Duration, Time
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    msg = JointTrajectory(points=[
        JointTrajectoryPoint(positions=[0.1], time_from_start=Duration(sec=0)),
        JointTrajectoryPoint(positions=[0.5], time_from_start=Duration(sec=1))])
    assert reference_angle(msg, 10**9, 10**9) == 0.1
    assert reference_angle(msg, 10**9, 2 * 10**9 + 1) == 0.5
    msg.header.stamp = Time(sec=5)
    assert reference_angle(msg, 10**9, 2 * 10**9) == 0.1
    assert reference_angle(None, 0, 0) is None


def test_scene_and_schema_modules_never_import_rclpy_or_messages():
    import ast

    forbidden = re.compile(r'^(rclpy|rcl_interfaces|std_msgs|sensor_msgs|trajectory_msgs|'
                           r'diagnostic_msgs|msg_adapters|foxglove)(\.|$)')
    for name in ('scene.py', 'schemas.py'):
        tree = ast.parse((ROOT / 'dualjoint_ros' / 'live_view' / name).read_text())
        imported = [alias.name for node in ast.walk(tree) if isinstance(node, ast.Import)
                    for alias in node.names]
        imported += [node.module for node in ast.walk(tree)
                     if isinstance(node, ast.ImportFrom) and node.module]
        assert not [m for m in imported if forbidden.match(m)], (name, imported)


def _layout_leaves(tree):
    if isinstance(tree, str):
        return [tree]
    return _layout_leaves(tree['first']) + _layout_leaves(tree['second'])


def test_layout_panels_have_configs_and_use_served_topics():
    import json

    layout = json.loads((ROOT / 'config' / 'foxglove_layout.json').read_text())
    leaves = _layout_leaves(layout['layout'])
    assert sorted(leaves) == sorted(layout['configById'])
    kinds = {leaf.split('!')[0] for leaf in leaves}
    assert {'3D', 'Plot', 'DiagnosticSummary', 'Parameters'} <= kinds
    served = {'/' + t.lstrip('/') for t in TOPICS} | {'/' + SCENE_CHANNEL}
    scripts = {re.search(r'output = "([^"]+)"', node['sourceCode']).group(1)
               for node in layout['userNodes'].values()}
    for node in layout['userNodes'].values():
        inputs = re.search(r'inputs = \[([^\]]*)\]', node['sourceCode']).group(1)
        assert set(re.findall(r'"([^"]+)"', inputs)) <= served
    for config in layout['configById'].values():
        for plotted in config.get('paths', []):
            topic = plotted['value'].split('.')[0]
            assert topic in served | scripts, plotted
    assert layout['configById']['3D!joint']['topics'] == {'/' + SCENE_CHANNEL: {'visible': True}}


def test_a_namespace_moves_every_channel_and_the_served_nodes(domain_id):
    from rclpy.parameter import Parameter
    from ros_helpers import private_context

    from dualjoint_ros.live_view.node import LiveViewNode

    with private_context(domain_id) as context:
        node = LiveViewNode(context=context, namespace='/joint2', parameter_overrides=[
            Parameter('port', value=0), Parameter('parameter_nodes',
                                                  value='joint_controller, /other/node')])
        try:
            topics = sorted(channel.topic() for channel in node.channels.values())
            assert topics == sorted(['/diagnostics'] + [f'/joint2/{t}' for t in TOPICS
                                                        if not t.startswith('/')])
            assert node.scene_channel.topic() == '/joint2/dualjoint/scene'
            assert sorted(node.parameter_bridge.clients) == ['/joint2/joint_controller',
                                                             '/other/node']
            assert node.server.port > 0
        finally:
            node.destroy_node()


# -- the server over the running loop ---------------------------------------------------------
RECORD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                        reliability=ReliabilityPolicy.RELIABLE)


def _port(processes, process, timeout=30.0):
    from ros_helpers import wait_until

    def found():
        match = re.search(r'ws://127\.0\.0\.1:(\d+)', processes.log(process))
        return int(match.group(1)) if match else None
    port = wait_until(found, timeout)
    assert port, processes.log(process)
    return port


@pytest.fixture(scope='module')
def loop(tmp_path_factory):
    from diagnostic_msgs.msg import DiagnosticArray
    from ros_helpers import next_domain_id, Probe, Processes, wait_until

    domain = next_domain_id()
    processes = Processes(domain, tmp_path_factory.mktemp('live_view'))
    probe = Probe(domain)
    try:
        nodes = {name: processes.start(name, '--params-file', CONFIG) for name in NODES}
        view = processes.start('live_view', '--params-file', CONFIG, '-p', 'port:=0')
        port = _port(processes, view)
        latest = {}

        def keep(msg):
            for status in msg.status:
                latest[status.name] = (status.level, {kv.key: kv.value for kv in status.values})
        probe.node.create_subscription(DiagnosticArray, '/diagnostics', keep, 50)
        assert wait_until(lambda: all(latest.get(f'/{n}', (9,))[0] == OK for n in NODES), 60), \
            latest
        yield {'processes': processes, 'probe': probe, 'nodes': nodes, 'view': view,
               'port': port, 'diagnostics': latest}
    finally:
        probe.close()
        processes.stop_all()


@pytest.fixture
def client(loop):
    from foxglove_ws import FoxgloveClient

    clients = []

    def connect():
        clients.append(FoxgloveClient(loop['port']))
        return clients[-1]
    yield connect
    for c in clients:
        c.close()


@pytest.mark.ros
def test_every_loop_topic_is_advertised_with_its_ros2_schema_and_cdr(loop, client):
    from foxglove_ws import wait

    c = client()
    assert wait(lambda: len(c.channels) == len(TOPICS) + 1, 10), c.channels
    for topic, type_name in TOPICS.items():
        channel = c.channel(topic if topic.startswith('/') else '/' + topic)
        assert channel['encoding'] == 'cdr' and channel['schemaEncoding'] == 'ros2msg'
        assert channel['schemaName'] == type_name
        assert channel['schema'] == ros2msg_schema(type_name)
    scene = c.channel('/' + SCENE_CHANNEL)
    assert (scene['schemaName'], scene['encoding']) == ('foxglove.SceneUpdate', 'protobuf')
    assert 'parameters' in c.server_info['capabilities']


@pytest.mark.ros
def test_forwarded_bytes_decode_to_what_the_nodes_published(loop, client):
    from foxglove_ws import wait
    from sensor_msgs.msg import JointState

    from msg_adapters import stamp_to_ns

    seen = loop['probe'].collect(JointState, 'actuators/force_command', RECORD_QOS)
    c = client()
    sub, _ = c.subscribe('/actuators/force_command')
    assert wait(lambda: len(c.messages[sub]) > 500, 10), len(c.messages[sub])
    published = {stamp_to_ns(m.header.stamp): m for m in list(seen)}
    forwarded = list(c.messages[sub])
    # Compared within the probe's record only: the probe may discover the allocator later than
    # live_view does (seen: 62 of 567 forwarded before the probe's first, loaded CI), and
    # live_view goes on forwarding after the probe's record was taken (seen: 238 of 739 forwarded
    # after the probe's last, loaded CI).
    first, last = min(published), max(published)
    received = [m for m in (deserialize_message(payload, JointState) for _, payload in forwarded)
                if first <= stamp_to_ns(m.header.stamp) <= last]
    matched = [m for m in received if stamp_to_ns(m.header.stamp) in published]
    # The probe, not live_view, loses samples on a loaded machine (the allocator's writer keeps
    # one: seen 501 of 577 matched in CI): a forwarded sample that falls in a gap of the
    # probe's own record (over two periods between the samples it has around it) is not judged.
    probed = sorted(published)
    period = sorted(b - a for a, b in zip(probed, probed[1:]))[len(probed) // 2]

    def in_probe_gap(stamp_ns):
        index = bisect_left(probed, stamp_ns)
        return 0 < index < len(probed) and probed[index] - probed[index - 1] > 2 * period
    judged = [m for m in received if stamp_to_ns(m.header.stamp) in published
              or not in_probe_gap(stamp_to_ns(m.header.stamp))]
    assert len(matched) > 250 and len(matched) > 0.9 * len(judged), \
        (len(matched), len(judged), len(received))
    for msg in matched:
        assert msg == published[stamp_to_ns(msg.header.stamp)]
    stamps = [log_time for log_time, _ in forwarded]
    assert all(b >= a for a, b in zip(stamps, stamps[1:]))
    assert abs(stamps[-1] - time.time_ns()) < 5 * 10**9


@pytest.mark.ros
def test_ros_side_subscribed_only_while_a_client_subscribes(loop, client):
    from foxglove_ws import wait

    node = loop['probe'].node
    count = lambda: node.count_subscribers('/joint/effort_command')  # noqa: E731
    base = count()  # the allocator's
    c = client()
    sub, _ = c.subscribe('/joint/effort_command')
    assert wait(lambda: count() == base + 1, 5), count()
    assert wait(lambda: len(c.messages[sub]) > 10, 5)
    c.unsubscribe(sub)
    assert wait(lambda: count() == base, 5), count()
    received = len(c.messages[sub])
    time.sleep(0.5)
    assert len(c.messages[sub]) - received < 20  # at most what was in flight


def _scene(c, sub, channel, newer_than=0):
    from foxglove_ws import ProtobufReader

    reader = ProtobufReader(base64.b64decode(channel['schema']))
    stamp, payload = next((m for m in reversed(c.messages[sub]) if m[0] > newer_than),
                          (None, None))
    if payload is None:
        return None
    update = reader.decode('foxglove.SceneUpdate', payload)
    return stamp, {e['id']: e for e in update.get('entities', [])}


def _gamma(entities):
    return float({kv['key']: kv['value'] for kv in entities['crank']['metadata']}['gamma_rad'])


@pytest.mark.ros
def test_scene_follows_the_angle_with_actuator_lengths_of_eqs_1_2(loop, client):
    from foxglove_ws import wait

    c = client()
    sub, channel = c.subscribe('/' + SCENE_CHANNEL)
    # The first updates draw only the base: joint/state is subscribed once a client asks.
    assert wait(lambda: (_scene(c, sub, channel) or (0, {}))[1].get('reference'), 10)
    _, before = _scene(c, sub, channel)
    assert {'base', 'crank', 'actuator_1', 'actuator_2', 'reference'} <= set(before)
    results = loop['probe'].set_parameters(
        'reference_generator', {'profile': 'step', 'offset': 0.785, 'amplitude': 0.2})
    assert all(result.successful for result in results), results
    asked = time.time_ns()

    def moved():
        scene = _scene(c, sub, channel, asked)
        return scene and abs(_gamma(scene[1]) - 0.985) < 0.01 and scene
    scene = wait(moved, 10)
    assert scene, _gamma(_scene(c, sub, channel)[1])
    entities = scene[1]
    assert abs(_gamma(before) - 0.785) < 0.02
    gamma = _gamma(entities)
    for index, rho in enumerate(Geometry().lengths(gamma), 1):
        cylinder, = entities[f'actuator_{index}']['cylinders']
        assert cylinder['size']['z'] == pytest.approx(rho, abs=1e-5)
        assert cylinder['color']['g'] == pytest.approx(COLORS['healthy'][1])
    ghost = entities['reference']['cubes'][0]
    assert ghost['color']['a'] == pytest.approx(COLORS['ghost'][3])


@pytest.mark.ros
def test_actuator_colour_shows_a_declared_actuator_failure(loop, client):
    from foxglove_ws import wait

    probe = loop['probe']
    c = client()
    sub, channel = c.subscribe('/' + SCENE_CHANNEL)
    result, = probe.set_parameters('force_allocator', {'failed_actuator': 'actuator_2'})
    assert result.successful
    try:
        def red():
            scene = _scene(c, sub, channel)
            actuator = scene and scene[1].get('actuator_2')  # only the base before joint/state
            return actuator and actuator['cylinders'][0]['color']['r'] == \
                pytest.approx(COLORS['actuator_fault'][0]) and scene
        scene = wait(red, 10)
        assert scene
        assert scene[1]['actuator_1']['cylinders'][0]['color']['g'] == \
            pytest.approx(COLORS['healthy'][1])
    finally:
        probe.set_parameters('force_allocator', {'failed_actuator': 'none'})


@pytest.mark.ros
def test_actuator_colour_shows_a_length_sensor_fault_found_by_the_fusion(loop, client):
    from foxglove_ws import wait

    probe = loop['probe']
    c = client()
    sub, channel = c.subscribe('/' + SCENE_CHANNEL)
    results = probe.set_parameters('hydraulic_plant', {'fault.sensor_1.mode': 'bias',
                                                       'fault.sensor_1.magnitude': 0.02})
    assert all(result.successful for result in results), results
    try:
        def orange():
            scene = _scene(c, sub, channel)
            if not scene or 'actuator_1' not in scene[1]:
                return None
            meta = {kv['key']: kv['value'] for kv in scene[1]['actuator_1']['metadata']}
            return meta['state'] == 'sensor_fault' and scene
        scene = wait(orange, 15)
        assert scene, loop['diagnostics'].get('/sensor_fusion')
        color = scene[1]['actuator_1']['cylinders'][0]['color']
        assert (color['r'], color['g']) == (pytest.approx(COLORS['sensor_fault'][0]),
                                            pytest.approx(COLORS['sensor_fault'][1]))
    finally:
        probe.set_parameters('hydraulic_plant', {'fault.sensor_1.mode': 'none',
                                                 'fault.sensor_1.magnitude': 0.0})


@pytest.mark.ros
def test_parameters_are_read_and_set_through_the_nodes_with_their_refusals(loop, client):
    from foxglove_ws import wait

    c = client()
    everything = c.request('getParameters', parameterNames=[])
    assert everything['/joint_controller.pid.pole'] == 5.0
    assert everything['/force_allocator.mode'] == 'two_norm'
    assert set(everything) >= {f'/{node}.input_timeout' for node in NODES if
                               node not in ('hydraulic_plant', 'reference_generator')}
    values = c.request('setParameters',
                       parameters=[{'name': '/joint_controller.pid.pole', 'value': 6}])
    assert values == {'/joint_controller.pid.pole': 6.0}
    assert loop['probe'].get_parameters('joint_controller', ['pid.pole']) == {'pid.pole': 6.0}
    values = c.request('setParameters', parameters=[
        {'name': '/joint_controller.inertia_estimate', 'value': -1.0},
        {'name': '/hydraulic_plant.geometry.r', 'value': 0.1}])
    assert values == {'/joint_controller.inertia_estimate': 0.71,
                      '/hydraulic_plant.geometry.r': 0.05}
    messages = [s['message'] for s in wait(lambda: len(c.statuses()) >= 2 and c.statuses(), 5)]
    assert any('inertia_estimate' in m and 'out of range' in m for m in messages), messages
    assert any('geometry.r' in m and 'read-only' in m for m in messages), messages
    c.send_json({'op': 'subscribeParameterUpdates',
                 'parameterNames': ['/joint_controller.pid.pole']})
    time.sleep(0.5)
    loop['probe'].set_parameters('joint_controller', {'pid.pole': 5.0})  # as ros2 param set

    def pushed():
        return [p for m in list(c.json) if m.get('op') == 'parameterValues' and 'id' not in m
                for p in m['parameters'] if p['name'] == '/joint_controller.pid.pole']
    assert wait(pushed, 5) and pushed()[-1]['value'] == 5.0, c.json[-3:]


@pytest.mark.ros
def test_survives_disconnect_second_client_garbage_and_a_node_restart(loop, client):
    from foxglove_ws import FoxgloveClient, wait
    from sensor_msgs.msg import JointState

    processes = loop['processes']
    first = FoxgloveClient(loop['port'])
    sub, _ = first.subscribe('/joint/state')
    assert wait(lambda: len(first.messages[sub]) > 10, 5)
    first.sock.close()  # no closing handshake
    second = client()
    sub2, _ = second.subscribe('/joint/state')
    assert wait(lambda: len(second.messages[sub2]) > 10, 5)
    with socket.create_connection(('127.0.0.1', loop['port']), timeout=5) as raw:
        raw.sendall(b'\x00\xffgarbage that is no HTTP request\r\n\r\n')
    second.send_frame(0x1, b'{"op": "subscribe", "subscriptions": [{"id": "x"}]')  # bad JSON
    second.send_frame(0x2, b'\x07\x00\x00')  # binary frame with an unknown opcode
    third = client()
    sub3, _ = third.subscribe('/joint/state')
    assert wait(lambda: len(third.messages[sub3]) > 10, 5)

    fusion = loop['nodes']['sensor_fusion']
    assert processes.stop(fusion) == 0
    time.sleep(0.5)
    stopped = len(third.messages[sub3])
    time.sleep(0.5)
    assert len(third.messages[sub3]) - stopped < 10
    loop['nodes']['sensor_fusion'] = processes.start(
        'sensor_fusion', '--params-file', CONFIG, label='sensor_fusion_restarted')
    assert wait(lambda: len(third.messages[sub3]) > stopped + 200, 30)
    last = deserialize_message(third.messages[sub3][-1][1], JointState)
    assert abs(last.position[0] - 0.785) < 0.3
    assert loop['view'].poll() is None
    assert wait(lambda: loop['diagnostics'].get('/sensor_fusion', (9,))[0] == OK, 10)


@pytest.mark.ros
def test_a_port_in_use_is_refused_at_start_with_exit_code_1(loop):
    process = loop['processes'].start('live_view', '-p', f'port:={loop["port"]}',
                                      label='live_view_same_port')
    assert process.wait(30) == 1
    log = loop['processes'].log(process)
    assert 'invalid parameter' in log and f'127.0.0.1:{loop["port"]}' in log, log


@pytest.mark.ros
def test_live_view_stops_cleanly_on_sigint(loop):
    assert loop['view'].poll() is None
    assert loop['processes'].stop(loop['view']) == 0
