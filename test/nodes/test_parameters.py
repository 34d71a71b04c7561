"""Node parameters in-process: declared fully, loaded from YAML, refused with a reason."""

import contextlib
import math
from pathlib import Path
import threading

import pytest
from rclpy.exceptions import ParameterException
from rclpy.parameter import Parameter
from ros_helpers import private_context
import yaml

from dualjoint_ros.core.errors import ConfigurationError
from dualjoint_ros.core.parameters import ParameterError
from dualjoint_ros.nodes.system import NODE_CLASSES
from dualjoint_ros.tools.parameter_table import BEGIN, DOCUMENT, END, markdown, tables_in, write

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'config' / 'dualjoint.yaml'


@pytest.fixture
def context(domain_id):
    """Return a context per test on the test's domain, where the probe reaches its services."""
    with private_context(domain_id) as context:
        yield context


@pytest.mark.parametrize('node_class', NODE_CLASSES, ids=lambda c: c.NODE_NAME)
def test_every_parameter_is_declared_with_description_type_and_range(make_node, node_class):
    node = make_node(node_class)
    for param in node_class.PARAMS:
        descriptor = node.describe_parameter(param.name)
        assert descriptor.description, param.name
        assert descriptor.read_only == param.read_only, param.name
        assert node.get_parameter(param.name).value == param.default
        if param.kind is float and param.low is not None:
            assert descriptor.floating_point_range[0].from_value == param.low


@pytest.mark.parametrize('node_class', NODE_CLASSES, ids=lambda c: c.NODE_NAME)
def test_defaults_file_matches_the_declarations(make_node, node_class):
    node = make_node(node_class, cli_args=['--ros-args', '--params-file', str(CONFIG)])
    document = yaml.safe_load(CONFIG.read_text())
    values = {**document['/**']['ros__parameters'],
              **document[node_class.NODE_NAME]['ros__parameters']}
    declared = {param.name: param for param in node_class.PARAMS}
    for name, value in values.items():
        if name in declared:
            assert value == pytest.approx(declared[name].default), name
            assert node.get_parameter(name).value == pytest.approx(value), name
    missing = [name for name in declared if name not in values and not name.startswith('fault.')]
    assert missing == []


def _range_edges():
    """Yield (node class, parameter name, edge value) for every bounded numeric parameter."""
    for node_class in NODE_CLASSES:
        for param in node_class.PARAMS:
            if param.kind in (int, float):
                for edge in (param.low, param.high):
                    if edge is not None:
                        yield node_class, param.name, param.kind(edge)


@pytest.mark.parametrize('node_class, name, edge', list(_range_edges()),
                         ids=lambda v: getattr(v, 'NODE_NAME', str(v)))
def test_every_declared_range_edge_is_accepted_by_the_core(make_node, node_class, name, edge):
    """
    A value the descriptor allows builds (the other parameters at their defaults).

    The one accepted refusal is a coupled constraint, which names the other parameter it
    involves (the initial angle within the end stops that geometry.psi sets, say); a refusal
    that names no other declared parameter is a range the core does not honour.
    """
    node = make_node(node_class)
    candidate = {**node.params, name: edge}
    try:
        node.build(candidate)
    except ConfigurationError as error:
        others = [other.name for other in node_class.PARAMS
                  if other.name != name and other.name in str(error)]
        assert others, f'{name} = {edge!r} is declared but refused: {error}'


@contextlib.contextmanager
def spinning(node):
    """Spin node on an executor of its own in a thread (as a process would), then stop it."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    running = threading.Event()
    running.set()

    def spin():
        while running.is_set():
            executor.spin_once(timeout_sec=0.05)
    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        yield node
    finally:
        running.clear()
        thread.join(5)
        executor.shutdown()


def _set(node, name, value):
    return node.set_parameters([Parameter(name, value=value)])[0]


@pytest.mark.parametrize('name, value, words', [
    ('controller_type', 'lqr', ['controller_type', 'pd, pid, hinf']),
    ('inertia_estimate', -1.0, ['inertia_estimate', 'out of range']),
    ('inertia_estimate', math.nan, ['inertia_estimate']),
    ('torque_limit', math.inf, ['torque_limit']),
    ('trajectory.rejoin_acceleration', 0.01, ['trajectory.rejoin_acceleration', 'minutes']),
])
def test_controller_refuses_invalid_values_with_a_reason(make_node, name, value, words):
    from dualjoint_ros.nodes.joint_controller import JointControllerNode
    node = make_node(JointControllerNode)
    before = node.get_parameter(name).value
    result = _set(node, name, value)
    assert not result.successful
    for word in words:
        assert word in result.reason, result.reason
    assert node.get_parameter(name).value == before
    assert node.controller.settings['inertia_estimate'] == 0.71


@pytest.mark.parametrize('name, value, expected', [('inertia_estimate', 'heavy', 'DOUBLE'),
                                                   ('acceleration_feedforward', 1, 'BOOL'),
                                                   ('controller_type', 2.0, 'STRING')])
def test_wrong_type_is_refused_through_the_parameter_service(make_node, probe, name, value,
                                                             expected):
    """
    The path `ros2 param set` takes: the set_parameters service of a spinning node.

    Type errors are refused by rclpy's own descriptor check, whose reason names the expected
    type (the parameter is the one the user just named).
    """
    from dualjoint_ros.nodes.joint_controller import JointControllerNode
    with spinning(make_node(JointControllerNode)):
        result, = probe.set_parameters('joint_controller', {name: value})
        assert not result.successful
        assert 'Wrong parameter type' in result.reason and expected in result.reason
        kept = probe.get_parameters('joint_controller', [name])[name]
        assert type(kept) is not type(value)


def test_read_only_parameter_cannot_change_live(make_node):
    from dualjoint_ros.nodes.hydraulic_plant import HydraulicPlantNode
    node = make_node(HydraulicPlantNode)
    result = _set(node, 'rate_hz', 1000.0)
    assert not result.successful and 'read-only' in result.reason


def test_live_change_reaches_the_core_at_once(make_node):
    from dualjoint_ros.nodes.joint_controller import JointControllerNode
    node = make_node(JointControllerNode)
    assert _set(node, 'controller_type', 'hinf').successful
    assert _set(node, 'hinf.omega_a', 20.0).successful
    assert node.controller.controller_type == 'hinf'
    assert node.controller.settings['omega_a'] == 20.0


def test_mixsyn_is_selected_live_and_a_refused_design_changes_nothing(make_node):
    from dualjoint_ros.nodes.joint_controller import JointControllerNode
    node = make_node(JointControllerNode)
    result = _set(node, 'controller_type', 'mixsyn')
    assert result.successful, result.reason
    assert node.controller.controller_type == 'mixsyn'
    design = node.controller.mixsyn.design
    result = _set(node, 'mixsyn.inertia_ratio_min', 0.01)  # the synthesis' loop is unstable
    assert not result.successful
    assert 'mixsyn' in result.reason and 'unstable' in result.reason, result.reason
    assert node.get_parameter('mixsyn.inertia_ratio_min').value == pytest.approx(0.36 / 0.71)
    assert node.controller.mixsyn.design is design
    assert _set(node, 'mixsyn.bandwidth', 12.0).successful
    assert node.controller.mixsyn.design is not design
    assert node.controller.settings['mixsyn_bandwidth'] == 12.0


def test_mixsyn_through_the_parameter_service(make_node, probe):
    """`ros2 param set /joint_controller controller_type mixsyn`: the service path, spinning."""
    from dualjoint_ros.nodes.joint_controller import JointControllerNode
    node = make_node(JointControllerNode)
    with spinning(node):
        result, = probe.set_parameters('joint_controller', {'controller_type': 'mixsyn'})
        assert result.successful, result.reason
        assert probe.get_parameters('joint_controller', ['controller_type']) == {
            'controller_type': 'mixsyn'}
        result, = probe.set_parameters('joint_controller', {'mixsyn.inertia_ratio_min': 0.01})
        assert not result.successful and 'unstable' in result.reason
        assert node.controller.controller_type == 'mixsyn'


def test_allocator_checks_the_mode_with_the_core(make_node):
    from dualjoint_ros.nodes.force_allocator import ForceAllocatorNode
    node = make_node(ForceAllocatorNode)
    result = _set(node, 'mode', 'three_norm')
    assert not result.successful and 'two_norm' in result.reason
    assert _set(node, 'mode', 'inf_norm').successful
    assert node.params['mode'] == 'inf_norm'


def test_bad_params_file_fails_at_start_naming_the_parameter(context, tmp_path):
    from dualjoint_ros.nodes.joint_controller import JointControllerNode
    bad = tmp_path / 'bad.yaml'
    bad.write_text('joint_controller:\n  ros__parameters:\n    controller_type: lqr\n')
    with pytest.raises((ParameterError, ParameterException), match='controller_type'):
        JointControllerNode(context=context, cli_args=['--ros-args', '--params-file', str(bad)])


def test_out_of_range_params_file_fails_at_start(context, tmp_path):
    from dualjoint_ros.nodes.hydraulic_plant import HydraulicPlantNode
    bad = tmp_path / 'bad.yaml'
    bad.write_text('hydraulic_plant:\n  ros__parameters:\n    inertia: -0.5\n')
    with pytest.raises((ParameterError, ParameterException), match='inertia'):
        HydraulicPlantNode(context=context, cli_args=['--ros-args', '--params-file', str(bad)])


def test_docs_parameter_tables_are_current():
    assert tables_in(ROOT / DOCUMENT) == markdown().strip(), (
        f'{DOCUMENT} parameter tables are stale: regenerate with '
        f'python -m dualjoint_ros.tools.parameter_table --write {DOCUMENT}')


def test_parameter_table_write_replaces_only_the_marked_part(tmp_path):
    document = tmp_path / 'nodes.md'
    document.write_text(f'# Title\n\n{BEGIN}stale\n{END}\n\nAfter.\n')
    assert write(document)
    text = document.read_text()
    assert text.startswith(f'# Title\n\n{BEGIN}#### hydraulic_plant\n')
    assert text.endswith(f'|\n{END}\n\nAfter.\n')
    assert tables_in(document) == markdown().strip()
    assert not write(document)
    (tmp_path / 'bare.md').write_text('no markers\n')
    with pytest.raises(ValueError, match='markers'):
        write(tmp_path / 'bare.md')


def test_a_lockstep_plant_refuses_use_sim_time_live_as_at_start(make_node):
    from dualjoint_ros.nodes.hydraulic_plant import HydraulicPlantNode
    with pytest.raises(ParameterError, match='lockstep: the plant publishes /clock itself'):
        make_node(HydraulicPlantNode, lockstep=True, use_sim_time=True)
    node = make_node(HydraulicPlantNode, lockstep=True)
    result = _set(node, 'use_sim_time', True)
    assert not result.successful and 'publishes /clock itself' in result.reason
    assert node.get_parameter('use_sim_time').value is False
