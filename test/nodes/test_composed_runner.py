"""
The composed runner (``system``) with intra-process delivery, from outside as a user sees it.

Between its nodes messages go without DDS; DDS carries a topic only while a subscriber outside
the process listens, and then every sample; a node of the loop started as its own process joins
the composed ones.  Each node reports per topic it publishes how many messages it handed over
in the process and how many it sent over DDS (``transport <topic>`` on /diagnostics): that is
the measurement of what went over DDS.
"""

import re

import pytest
from ros_helpers import executable, wait_until
from sensor_msgs.msg import JointState
from test_system import all_ok, CONFIG, diagnostics_of, RECORD_QOS, ROOT

from msg_adapters import stamp_to_ns

pytestmark = pytest.mark.ros

# The topic each node publishes into the loop (the plant's ground truth, joint/true_state, is
# not even built while nobody listens).
PUBLISHED = {'/hydraulic_plant': ('/actuators/state',),
             '/sensor_fusion': ('/joint/state',),
             '/joint_controller': ('/joint/effort_command',),
             '/force_allocator': ('/actuators/force_command',),
             '/reference_generator': ('/joint/reference',)}
TRANSPORT = re.compile(r'intra-process deliveries (\d+), DDS sent (\d+)')


def transport(diagnostics, node, topic):
    """Return (local deliveries, DDS sends) of node's latest report for topic, or None."""
    entry = diagnostics.get(node)
    value = entry and entry[2].get(f'transport {topic}')
    match = value and TRANSPORT.fullmatch(value)
    return (int(match[1]), int(match[2])) if match else None


def next_report(diagnostics, node):
    """Wait for node's next report; return its key/values."""
    first = diagnostics.get(node)
    assert wait_until(lambda: diagnostics.get(node) is not first, 5), f'{node} stopped reporting'
    return diagnostics[node][2]


def test_dds_carries_a_topic_only_while_someone_outside_listens_and_then_every_sample(
        processes, probe):
    processes.start('system', '--params-file', CONFIG)
    diagnostics = diagnostics_of(probe)
    assert wait_until(lambda: all_ok(diagnostics), 60), diagnostics
    for node in PUBLISHED:
        next_report(diagnostics, node)
    for node, topics in PUBLISHED.items():
        for topic in topics:
            local, dds = transport(diagnostics, node, topic)
            assert dds == 0, f'{node} sent {dds} messages on {topic} over DDS with nobody ' \
                'outside the process listening'
            assert local > 0, (node, topic, local)
    # Someone outside listens: the fusion's output (consumed inside by the controller), and
    # the plant's truth, which carries the same stamps.
    fused = probe.collect(JointState, 'joint/state', RECORD_QOS)
    truth = probe.collect(JointState, 'joint/true_state', RECORD_QOS)
    assert wait_until(lambda: fused and truth, 10), 'the outside subscriber got nothing'
    next_report(diagnostics, '/sensor_fusion')
    values = next_report(diagnostics, '/sensor_fusion')  # a whole window with the listener
    local, dds = TRANSPORT.fullmatch(values['transport /joint/state']).groups()
    assert int(dds) == int(local) > 100, values['transport /joint/state']
    # Every sample: the fusion answers each plant sample with its stamp; over a window well
    # inside the time both were received, every truth stamp came on joint/state too.
    start = max(stamp_to_ns(fused[0].header.stamp), stamp_to_ns(truth[0].header.stamp))
    end = min(stamp_to_ns(fused[-1].header.stamp), stamp_to_ns(truth[-1].header.stamp))
    window = (start + 100_000_000, end - 100_000_000)
    expected = {stamp_to_ns(msg.header.stamp) for msg in list(truth)
                if window[0] <= stamp_to_ns(msg.header.stamp) <= window[1]}
    seen = {stamp_to_ns(msg.header.stamp) for msg in list(fused)}
    assert len(expected) > 500, len(expected)
    missing = sorted(expected - seen)
    assert missing == [], f'{len(missing)} of {len(expected)} samples never came on joint/state'


def test_a_node_started_as_its_own_process_joins_the_composed_loop(processes, probe):
    composed = ('sensor_fusion', 'joint_controller', 'force_allocator', 'reference_generator')
    processes.start('system', '--params-file', CONFIG, label='system_without_plant',
                    command=[executable('system'), '--nodes', *composed])
    processes.start('hydraulic_plant', '--params-file', CONFIG)
    diagnostics = diagnostics_of(probe)
    assert wait_until(lambda: all_ok(diagnostics), 60), diagnostics
    plant = next_report(diagnostics, '/hydraulic_plant')
    assert float(plant['deadline_hit_rate']) > 0.5, plant
    next_report(diagnostics, '/force_allocator')
    local, dds = transport(diagnostics, '/force_allocator', '/actuators/force_command')
    assert local == 0 and dds > 100, (local, dds)  # the plant, outside, gets every command
    local, dds = transport(diagnostics, '/sensor_fusion', '/joint/state')
    assert local > 100 and dds == 0, (local, dds)  # the controller, inside, without DDS
    controller = diagnostics['/joint_controller'][2]
    assert abs(float(controller['tracking_error_rad'])) < 5e-3, controller


def test_a_composed_lockstep_plant_sets_its_neighbours_clocks_without_dds(processes, probe):
    """
    /clock goes to the TimeSources of the process's nodes by intra-process delivery.

    Four nodes run on simulated time (rclpy's TimeSource subscribes each to /clock) and the
    reference generator also takes /clock itself: five deliveries per clock message, against
    the plant's two per sample on actuators/state (fusion, allocator); with nobody outside
    subscribed to /clock, none goes over DDS.
    """
    processes.start('system', '--params-file', CONFIG,
                    '--params-file', str(ROOT / 'config' / 'lockstep.yaml'))
    diagnostics = diagnostics_of(probe)
    assert wait_until(lambda: all_ok(diagnostics), 60), diagnostics
    values = next_report(diagnostics, '/hydraulic_plant')
    clock_local, clock_dds = TRANSPORT.fullmatch(values['transport /clock']).groups()
    state_local, _ = TRANSPORT.fullmatch(values['transport /actuators/state']).groups()
    assert int(clock_dds) == 0, values['transport /clock']
    assert int(state_local) > 100, values['transport /actuators/state']
    assert 2 * int(clock_local) == 5 * int(state_local), values
    controller = next_report(diagnostics, '/joint_controller')
    assert abs(float(controller['tracking_error_rad'])) < 5e-3, controller
