"""
Observer run inside a network namespace by test_fault_crosshost.py (not a test module).

It cannot be the test's own probe: a process lives in one network namespace, and the test
runs in the host's.  It subscribes to /diagnostics, joint/true_state, joint/effort_command and
actuators/force_command on the domain of its environment and prints one line per message,
flushed, to stdout:

    D <arrival ns> <level> <name> <message>
    T <arrival ns> <stamp ns> <1 if the plant holds (valves centred) else 0> <angle (rad)>
    E <arrival ns> <stamp ns> <1 if a safe output else 0>
    F <arrival ns> <stamp ns> <1 if a safe output else 0>

Stopped by SIGINT or SIGTERM.
"""

import signal
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                 reliability=ReliabilityPolicy.RELIABLE)


def _stamp(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def main():
    """Print what arrives until SIGINT or SIGTERM."""
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.append(True))
    node = rclpy.create_node('netns_observer')
    out = sys.stdout

    def on_diagnostics(msg):
        now = time.time_ns()
        for status in msg.status:
            level = int.from_bytes(status.level, 'little') if isinstance(
                status.level, bytes) else int(status.level)
            out.write(f'D {now} {level} {status.name} {status.message}\n')
            for value in status.values:
                if value.key == 'watchdog_late_max_s':
                    out.write(f'L {now} {status.name} {value.value}\n')
        out.flush()

    def on_truth(msg):  # 1 while the plant holds with its valves centred, and the angle
        out.write(f'T {time.time_ns()} {_stamp(msg)} '
                  f'{int(msg.header.frame_id == "valves_centred")} {msg.position[0]!r}\n')
        out.flush()

    def command(kind):
        def on_command(msg):
            out.write(f'{kind} {time.time_ns()} {_stamp(msg)} '
                      f'{int(msg.header.frame_id == "safe_output")}\n')
            out.flush()
        return on_command

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 50)
    node.create_subscription(JointState, 'joint/true_state', on_truth, QOS)
    node.create_subscription(JointState, 'joint/effort_command', command('E'), QOS)
    node.create_subscription(JointState, 'actuators/force_command', command('F'), QOS)
    executor = EventsExecutor()
    executor.add_node(node)
    try:
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    finally:
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
