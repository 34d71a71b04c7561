"""
relay_ring: the bare baseline of the loop benchmark, four plain rclpy nodes in a ring.

A plant-like source publishes a sensor_msgs/JointState on a timer at ``rate_hz`` (or, with
``lockstep``, as soon as the previous sample is answered); three relays copy the stamp into a
message of the shape the system sends on that hop and forward it; the source accounts the
answer exactly as hydraulic_plant does (a hit when the answer carrying the sample's stamp
arrives before the next sample is due, a miss otherwise; latency = arrival time - the time the
sample was sent, also of an answer to the previous sample that came too late; timer jitter:
core.metrics.LoopTiming) and reports the same /diagnostics keys once a steady second.
No computation anywhere: what it measures is rclpy, the executor and DDS alone, with the same
QoS (LOOP_QOS) and the same executor and spin loop (``dualjoint_ros.nodes.process.run``) as the
system.

    relay_ring --layout composed --rate 1000            # all four nodes in one process
    relay_ring --layout separate --role source --rate 1000
    relay_ring --layout separate --role relay_1          # and relay_2, relay_3
"""

import argparse
import sys

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Header

from dualjoint_ros.core.metrics import LoopTiming
from dualjoint_ros.core.parameters import ParameterError
from dualjoint_ros.nodes.node_diagnostics import DIAGNOSTICS_PERIOD
from dualjoint_ros.nodes.process import run
from dualjoint_ros.nodes.qos import DIAGNOSTICS_QOS, LOOP_QOS
from msg_adapters import (
    ACTUATOR_NAMES,
    diagnostic_array,
    diagnostic_status,
    JOINT_NAME,
    stamp_from_ns,
    stamp_to_ns,
)

# Hop topics around the ring, in order: source -> relay_1 -> relay_2 -> relay_3 -> source.
TOPICS = ('ring/sample', 'ring/hop_1', 'ring/hop_2', 'ring/command')
ROLES = ('source', 'relay_1', 'relay_2', 'relay_3')
LAYOUTS = ('separate', 'composed')
LOCKSTEP_RESTART = 0.1  # s (wall): in lockstep, a sample unanswered this long is a miss


def _shaped(names, position=False, velocity=False, effort=False):
    """Return a JointState with the names and arrays the system sends on the same hop."""
    zeros = [0.0] * len(names)
    return JointState(header=Header(), name=list(names), position=zeros if position else [],
                      velocity=zeros if velocity else [], effort=zeros if effort else [])


class RingSource(Node):
    """Publish stamped samples, account their answers as the plant does, report diagnostics."""

    NODE_NAME = 'ring_source'

    def __init__(self, **kwargs):
        """Declare rate_hz and lockstep, then the sample publisher, answer input and timers."""
        super().__init__(self.NODE_NAME, **kwargs)
        self.rate_hz = float(self.declare_parameter('rate_hz', 500.0).value)
        self.lockstep = bool(self.declare_parameter('lockstep', False).value)
        if not 10.0 <= self.rate_hz <= 5000.0:
            raise ParameterError(f'rate_hz must be in [10, 5000] Hz, got {self.rate_hz}')
        self.period = 1.0 / self.rate_hz
        self.sample = _shaped(ACTUATOR_NAMES, position=True, velocity=True, effort=True)
        self.last_tick_ns = None
        self.cycles = 0
        self.timing = LoopTiming()
        self.publisher = self.create_publisher(JointState, TOPICS[0], LOOP_QOS)
        self.create_subscription(JointState, TOPICS[-1], self.on_answer, LOOP_QOS)
        self._diagnostics = self.create_publisher(
            DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        # As the nodes' diagnostics: on the steady clock, rates per steady second.
        self._steady_clock = Clock(clock_type=ClockType.STEADY_TIME)
        self._cycles_at_report = 0
        self._last_report_steady_ns = self._steady_clock.now().nanoseconds
        self.create_timer(DIAGNOSTICS_PERIOD, self.publish_diagnostics,
                          clock=self._steady_clock)
        if self.lockstep:
            self.create_timer(LOCKSTEP_RESTART, self.on_lockstep_check)
            self.tick(self.now_ns())
        else:
            self.create_timer(self.period, self.on_timer)

    def now_ns(self):
        """Return the node clock's time in ns, read as the plant reads it."""
        return self.get_clock().now().nanoseconds

    def on_answer(self, msg):
        """Count a deadline hit and the latency of the sample whose stamp the answer carries."""
        if not self.timing.answer(stamp_to_ns(msg.header.stamp), self.now_ns()):
            return
        if self.lockstep:
            self.tick(self.now_ns())

    def on_timer(self):
        """Real-time mode: count an unanswered sample a miss, publish the next one."""
        now = self.now_ns()
        if self.last_tick_ns is not None:
            self.timing.tick(abs((now - self.last_tick_ns) * 1e-9 - self.period))
        self.last_tick_ns = now
        if not self.timing.answered:
            self.timing.miss()
        self.tick(now)

    def on_lockstep_check(self):
        """Lockstep: a sample unanswered for LOCKSTEP_RESTART s is a miss; send the next one."""
        timing = self.timing
        if not timing.answered and (self.now_ns() - timing.sent_ns) * 1e-9 > LOCKSTEP_RESTART:
            self.timing.miss()
            self.tick(self.now_ns())

    def tick(self, stamp_ns):
        """Publish a new sample stamped stamp_ns."""
        self.cycles += 1
        self.timing.sample(stamp_ns)
        self.sample.header.stamp = stamp_from_ns(stamp_ns)
        self.timing.sent_ns = self.now_ns()
        self.publisher.publish(self.sample)

    def publish_diagnostics(self):
        """Publish the plant's keys: rate, deadline hit rate, latency and jitter percentiles."""
        steady = self._steady_clock.now().nanoseconds
        elapsed = (steady - self._last_report_steady_ns) * 1e-9
        rate = (self.cycles - self._cycles_at_report) / elapsed if elapsed > 0 else 0.0
        self._last_report_steady_ns, self._cycles_at_report = steady, self.cycles
        values = {'achieved_rate_hz': rate, 'lockstep': self.lockstep,
                  **self.timing.window()}
        level, message = ('OK', 'relaying') if 'latency_p50_ms' in values \
            else ('ERROR', 'no answer in 1 s')
        status = diagnostic_status(
            self.get_fully_qualified_name(), 'relay_ring', level, message, values)
        self._diagnostics.publish(diagnostic_array(self.now_ns(), [status]))


class RingRelay(Node):
    """Copy the stamp of each message into the next hop's message and forward it."""

    HOP = 1
    SHAPES = {1: ((JOINT_NAME,), True, True, True),  # like joint/state
              2: ((JOINT_NAME,), True, False, True),  # like joint/effort_command
              3: (ACTUATOR_NAMES, False, False, True)}  # like actuators/force_command

    def __init__(self, **kwargs):
        """Create the forward publisher and the input subscription of this hop."""
        super().__init__(f'ring_relay_{self.HOP}', **kwargs)
        names, position, velocity, effort = self.SHAPES[self.HOP]
        self.out = _shaped(names, position, velocity, effort)
        self.publisher = self.create_publisher(JointState, TOPICS[self.HOP], LOOP_QOS)
        self.create_subscription(JointState, TOPICS[self.HOP - 1], self.on_message, LOOP_QOS)

    def on_message(self, msg):
        """Forward: the stamp of the input, nothing computed."""
        self.out.header.stamp = msg.header.stamp
        self.publisher.publish(self.out)


class RingRelay1(RingRelay):
    """Relay in the place of sensor_fusion."""

    HOP = 1


class RingRelay2(RingRelay):
    """Relay in the place of joint_controller."""

    HOP = 2


class RingRelay3(RingRelay):
    """Relay in the place of force_allocator."""

    HOP = 3


NODE_CLASSES = dict(zip(ROLES, (RingSource, RingRelay1, RingRelay2, RingRelay3), strict=True))


def parse_args(argv):
    """Return (options, ROS arguments after --ros-args) of the command line argv."""
    argv = list(argv)
    ros_args = []
    if '--ros-args' in argv:
        index = argv.index('--ros-args')
        argv, ros_args = argv[:index], argv[index + 1:]
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip(),
                                     allow_abbrev=False)
    parser.add_argument('--layout', choices=LAYOUTS, default='composed',
                        help='composed: the four nodes in this process; separate: one role')
    parser.add_argument('--role', choices=ROLES, help='the node of this process (separate)')
    parser.add_argument('--rate', type=float, default=500.0, help='source rate (Hz)')
    parser.add_argument('--lockstep', action='store_true',
                        help='send each sample as soon as the previous one is answered')
    args = parser.parse_args(argv)
    if args.layout == 'separate' and args.role is None:
        parser.error('--layout separate needs --role')
    if args.layout == 'composed' and args.role is not None:
        parser.error('--role is for --layout separate')
    if not 10.0 <= args.rate <= 5000.0:
        parser.error(f'--rate must be in [10, 5000] Hz, got {args.rate}')
    return args, ros_args


def main(argv=None):
    """Run the ring (composed) or one of its nodes (separate) until SIGINT or SIGTERM."""
    args, ros_args = parse_args(sys.argv[1:] if argv is None else argv)
    classes = list(NODE_CLASSES.values()) if args.layout == 'composed' \
        else [NODE_CLASSES[args.role]]
    lockstep = 'true' if args.lockstep else 'false'
    run(classes, ['relay_ring', '--ros-args', '-p', f'rate_hz:={args.rate}',
                  '-p', f'lockstep:={lockstep}', *ros_args])


if __name__ == '__main__':
    main()
