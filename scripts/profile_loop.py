#!/usr/bin/env python3
"""
Where the microseconds of one loop sample go (issue 11, item 2): counters of our own.

Run from a built checkout (``source scripts/bootstrap.sh`` first):

    python3 scripts/profile_loop.py [--iterations 5000] [--rate 1000]

Prints, in microseconds of this thread's CPU time per call (``time.thread_time``: on a loaded
machine the time the thread was preempted is left out; median of --repeats batches of
--iterations calls each):

1. rclpy serialisation and deserialisation of each loop message as it is on the wire
   (``rclpy.serialization``: the same type support the publisher and the subscription use,
   Python message <-> CDR);
2. the msg_adapters conversions each node does per sample;
3. ``publish`` of each loop message with no subscriber (serialisation plus the Fast DDS write)
   and with one subscription in the same process (plus Fast DDS's intra-process delivery);
4. the handlers called directly in an in-process closed loop
   (``dualjoint_ros.tools.benchmark.compute.measure_compute``, as loop_benchmark does, but
   on the thread's CPU clock), the plant's simulation of one period and its tick;
5. the DDS deliveries per sample of the composed system and of the composed relay ring,
   counted from the ROS graph (publishers and subscriptions of each loop topic) of each, run
   as its own process.

The CPU of whole processes per sample comes from loop_benchmark (CPU % / achieved rate).
Timings on a loaded machine still swing (caches, frequency): compare figures of one run with
each other (ratios), not with another run's.
"""

import argparse
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

import rclpy
from rclpy.context import Context
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from dualjoint_ros.core.signals import (
    ActuatorReading,
    EffortCommand,
    ForceCommand,
    JointReading,
)
from dualjoint_ros.nodes.qos import LOOP_QOS
from dualjoint_ros.tools.benchmark.compute import measure_compute
from dualjoint_ros.tools.benchmark.measurement import child_environment, executable
from msg_adapters import (
    actuator_reading_from_msg,
    actuator_reading_to_msg,
    effort_from_msg,
    effort_to_msg,
    force_command_from_msg,
    force_command_to_msg,
    joint_reading_from_msg,
    joint_reading_to_msg,
    stamp_from_ns,
    stamp_to_ns,
)

STAMP = 1_765_000_000_123_456_789
LOOP_TOPICS = ('actuators/state', 'joint/state', 'joint/effort_command',
               'actuators/force_command', 'joint/reference', 'joint/true_state')
RING_TOPICS = ('ring/sample', 'ring/hop_1', 'ring/hop_2', 'ring/command')


def _messages():
    """Return the four loop messages as the nodes build them, by topic."""
    actuators = actuator_reading_to_msg(
        ActuatorReading(0.2, 0.21, 0.01, -0.01, 12.5, -3.25), STAMP)
    joint = joint_reading_to_msg(JointReading(0.785, 0.1, 1.5), STAMP)
    effort = effort_to_msg(EffortCommand(1.5, 0.785), STAMP)
    force = force_command_to_msg(ForceCommand(12.5, -3.25), STAMP)
    return {'actuators/state': actuators, 'joint/state': joint,
            'joint/effort_command': effort, 'actuators/force_command': force}


def _time_us(function, iterations, repeats):
    """Return the median over repeats of the thread CPU time of one call, in microseconds."""
    runs = []
    for _ in range(repeats):
        began = time.thread_time_ns()
        for _ in range(iterations):
            function()
        runs.append((time.thread_time_ns() - began) / iterations * 1e-3)
    return sorted(runs)[len(runs) // 2]


def micro(iterations, repeats, domain_id):
    """Return {(group, what): us per call} of serialisation, adapters and publish."""
    out = {}
    messages = _messages()
    for topic, msg in messages.items():
        wire = serialize_message(msg)
        out[('serialise (rclpy)', topic)] = _time_us(
            lambda msg=msg: serialize_message(msg), iterations, repeats)
        out[('deserialise (rclpy)', topic)] = _time_us(
            lambda wire=wire: deserialize_message(wire, JointState), iterations, repeats)
    out[('message', 'JointState() construction')] = _time_us(JointState, iterations, repeats)
    readings = {
        'actuator_reading_from_msg': (actuator_reading_from_msg, messages['actuators/state']),
        'joint_reading_from_msg': (joint_reading_from_msg, messages['joint/state']),
        'effort_from_msg': (effort_from_msg, messages['joint/effort_command']),
        'force_command_from_msg': (force_command_from_msg, messages['actuators/force_command']),
    }
    for name, (function, msg) in readings.items():
        out[('adapter read', name)] = _time_us(lambda f=function, m=msg: f(m), iterations,
                                              repeats)
    builds = {
        'actuator_reading_to_msg': lambda m=messages['actuators/state']: actuator_reading_to_msg(
            ActuatorReading(0.2, 0.21, 0.01, -0.01, 12.5, -3.25), STAMP, msg=m),
        'joint_reading_to_msg': lambda m=messages['joint/state']: joint_reading_to_msg(
            JointReading(0.785, 0.1, 1.5), STAMP, msg=m),
        'effort_to_msg': lambda m=messages['joint/effort_command']: effort_to_msg(
            EffortCommand(1.5, 0.785), STAMP, msg=m),
        'force_command_to_msg': lambda m=messages['actuators/force_command']:
            force_command_to_msg(ForceCommand(12.5, -3.25), STAMP, msg=m),
    }
    for name, function in builds.items():
        out[('adapter build (reused msg)', name)] = _time_us(function, iterations, repeats)
    stamp = messages['joint/state'].header.stamp
    out[('adapter time', 'stamp_to_ns')] = _time_us(lambda: stamp_to_ns(stamp), iterations,
                                                   repeats)
    out[('adapter time', 'stamp_from_ns')] = _time_us(lambda: stamp_from_ns(STAMP), iterations,
                                                     repeats)
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        node = rclpy.create_node('profile_loop', context=context,
                                 start_parameter_services=False)
        for topic, msg in messages.items():
            publisher = node.create_publisher(JointState, 'profile/' + topic, LOOP_QOS)
            out[('publish, no subscriber', topic)] = _time_us(
                lambda p=publisher, m=msg: p.publish(m), iterations, repeats)
        # As in the composed runner: a reader of the topic in this process (never taken here,
        # so this is the write and the delivery into its depth-1 history, not the callback).
        for topic, msg in messages.items():
            publisher = node.create_publisher(JointState, 'matched/' + topic, LOOP_QOS)
            node.create_subscription(JointState, 'matched/' + topic, lambda _: None, LOOP_QOS)
            out[('publish, one subscriber in this process', topic)] = _time_us(
                lambda p=publisher, m=msg: p.publish(m), iterations, repeats)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    return out


def _graph_deliveries(domain_id, topics, node_count):
    """Return {topic: (publishers, subscriptions)} seen on the domain (the probe excluded)."""
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        node = rclpy.create_node('profile_probe', context=context,
                                 start_parameter_services=False)
        end = time.monotonic() + 20.0
        while len(node.get_node_names()) < node_count + 1 and time.monotonic() < end:
            time.sleep(0.2)
        time.sleep(1.0)
        counts = {}
        for topic in topics:
            name = '/' + topic
            counts[topic] = (len(node.get_publishers_info_by_topic(name)),
                             len(node.get_subscriptions_info_by_topic(name)))
        node.destroy_node()
        return counts
    finally:
        rclpy.try_shutdown(context=context)


def graph_of(argv, domain_id, topics, node_count):
    """Run argv as its own process; return {topic: (publishers, subscriptions)} of its graph."""
    log = tempfile.NamedTemporaryFile('w', suffix='.log', delete=False)
    process = subprocess.Popen(argv, env=child_environment(domain_id), stdout=log,
                               stderr=subprocess.STDOUT, start_new_session=True)
    try:
        return _graph_deliveries(domain_id, topics, node_count)
    finally:
        os.killpg(process.pid, signal.SIGINT)
        process.wait(10)


def main(argv=None):
    """Measure and print every figure (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--iterations', type=int, default=5000)
    parser.add_argument('--repeats', type=int, default=7)
    parser.add_argument('--rate', type=float, default=1000.0)
    parser.add_argument('--domain-id', type=int, default=77)
    args = parser.parse_args(argv)
    os.environ.pop('ROS_PYTHON_CHECK_FIELDS', None)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    print(f'load average at start: {os.getloadavg()[0]:.2f} ({os.cpu_count()} cores)')
    print('\n## Per call (us)\n')
    for (group, what), value in micro(args.iterations, args.repeats, args.domain_id).items():
        print(f'| {group} | {what} | {value:.2f} |')
    began = time.thread_time_ns()
    for _ in range(10000):
        time.thread_time_ns()
    print(f'| clock | time.thread_time_ns() | {(time.thread_time_ns() - began) / 1e7:.2f} |')
    compute = measure_compute(args.iterations, args.rate, args.domain_id + 1,
                              clock=time.thread_time_ns)
    print('\n## Handlers in an in-process closed loop (us of thread CPU, median / mean)\n')
    for key, stats in compute.items():
        if isinstance(stats, dict):
            print(f'| {key} | {stats["median"]:.2f} | {stats["mean"]:.2f} |')
    print('\n## DDS deliveries per sample (publishers/subscriptions by topic), composed\n')
    params = Path(tempfile.mkdtemp()) / 'params.yaml'
    params.write_text(f'hydraulic_plant:\n  ros__parameters:\n    rate_hz: {args.rate}\n'
                      f'reference_generator:\n  ros__parameters:\n'
                      f'    preview_step: {1.0 / args.rate}\n')
    runs = {
        'system': ([executable('system'), '--ros-args', '--params-file', str(params)],
                   LOOP_TOPICS, 5),
        'relay_ring': ([executable('relay_ring'), '--layout', 'composed', '--rate',
                        str(args.rate)], RING_TOPICS, 4),
    }
    for offset, (name, (command, topics, nodes)) in enumerate(runs.items(), 2):
        counts = graph_of(command, args.domain_id + offset, topics, nodes)
        print(f'| {name} | ' + ', '.join(f'{topic} {pubs}/{subs}'
                                          for topic, (pubs, subs) in counts.items()) + ' |')
    print(f'\nload average at the end: {os.getloadavg()[0]:.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
