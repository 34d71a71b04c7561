"""
The guarded subscription: bad input is a counted drop, a bug in a handler is a defect.

A message the adapters refuse (MessageError) or a sample the core refuses (InputError) is
dropped and counted; any other exception a handler raises is a defect: counted apart,
logged with its traceback, ERROR on /diagnostics naming it, never counted as a drop, and
the node keeps handling later messages.
"""

import pytest
from sensor_msgs.msg import JointState

from dualjoint_ros.core.signals import ActuatorReading
from dualjoint_ros.nodes.sensor_fusion import SensorFusionNode
from msg_adapters import actuator_reading_to_msg

pytestmark = pytest.mark.ros


def _sample(node):
    from dualjoint_ros.core.geometry import Geometry
    rho_1, rho_2 = Geometry().lengths(0.6)
    return actuator_reading_to_msg(ActuatorReading(rho_1, rho_2, 0.0, 0.0, 1.0, -1.0),
                                   node.now_ns())


def _callback(node, topic):
    return next(s.callback for s in node.subscriptions if s.topic_name == topic)


def _diagnostics(node):
    sent = []
    node._diagnostics.publish = sent.append
    node._publish_diagnostics()
    return sent[-1].status[0]


def test_a_malformed_message_is_a_drop_not_a_defect(make_node):
    node = make_node(SensorFusionNode)
    _callback(node, '/actuators/state')(JointState(name=['actuator_1']))
    assert node.dropped == {'/actuators/state': 1} and node.defects == 0
    assert 'defect' not in _diagnostics(node).message


def test_a_bug_in_a_handler_is_a_defect_reported_on_diagnostics(make_node):
    node = make_node(SensorFusionNode)
    callback = _callback(node, '/actuators/state')
    callback(_sample(node))
    assert node.cycles == 1

    class Broken:
        def update(self, *args, **kwargs):
            raise ValueError('a plain bug')  # a ValueError, but not bad input
    node.stage.monitor, original = Broken(), node.stage.monitor
    callback(_sample(node))
    assert node.defects == 1 and node.dropped == {}
    assert 'ValueError: a plain bug' in node.last_defect
    status = _diagnostics(node)
    assert status.level == b'\x02' and 'defect' in status.message
    assert 'a plain bug' in status.message
    node.stage.monitor = original
    callback(_sample(node))  # the node goes on
    assert node.cycles == 2 and node.defects == 1
    assert _diagnostics(node).level != b'\x02'  # ERROR only while defects keep coming


def test_a_loop_input_keeps_to_one_source_and_names_the_publishers(make_node):
    """Samples stamped before the source's latest are ignored, counted and reported as ERROR."""
    node = make_node(SensorFusionNode)
    callback = _callback(node, '/actuators/state')
    first = _sample(node)
    callback(first)
    assert node.cycles == 1
    callback(first)  # a re-send of the latest sample is the source's
    old = _sample(node)
    old.header.stamp.sec -= 60  # a bag of a run a minute ago played on the live graph
    for _ in range(3):
        callback(old)
    assert node.cycles == 1 and node.source_locks['/actuators/state'].ignored == 3
    assert node.dropped == {}  # no bad input: another source's good samples
    status = _diagnostics(node)
    values = {kv.key: kv.value for kv in status.values}
    assert status.level == b'\x02' and 'another source on /actuators/state' in status.message
    assert '3 samples' in status.message and values['ignored_other_source'] == '3'
    callback(_sample(node))
    assert node.cycles == 2
    assert 'another source' not in _diagnostics(node).message  # ERROR while they keep coming
