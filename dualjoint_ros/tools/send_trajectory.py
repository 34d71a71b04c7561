"""
send_trajectory: send one JointTrajectory on joint/reference, as a planner would, and report.

    ros2 run dualjoint_ros send_trajectory 1.0:0.6 2.0:0.9:0.0 [--stamp-now] [--wait 10]

Each waypoint is ``time_from_start:position[:velocity[:acceleration]]`` (s, rad, rad/s,
rad/s^2); every waypoint must give the same fields.  The header stamp is zero ("start on
receipt", as joint_trajectory_controller takes it) unless ``--stamp-now``.  The message is
sent once the controller's subscription is matched.  With ``--wait S`` the tool then follows
the joint_controller's /diagnostics for up to S s and prints its progress until it holds at the
end (final error) or reports the trajectory refused (exit code 1, with the reason).  The
equivalent on a stock Jazzy install:

    ros2 topic pub --once /joint/reference trajectory_msgs/msg/JointTrajectory
      "{joint_names: [joint], points: [{positions: [0.6], time_from_start: {sec: 1}}]}"
"""

import argparse
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
import rclpy
from rclpy.node import Node
from trajectory_msgs.msg import JointTrajectory

from dualjoint_ros.core.signals import ReferencePoint, ReferencePreview
from dualjoint_ros.nodes.qos import LOOP_QOS
from msg_adapters import MessageError, node_statuses, reference_to_msg

_NS = 1_000_000_000


def parse_waypoint(text):
    """Return (offset ns, ReferencePoint) of 't:position[:velocity[:acceleration]]'."""
    fields = text.split(':')
    if not 2 <= len(fields) <= 4:
        raise argparse.ArgumentTypeError(
            f'waypoint {text!r}: expected time:position[:velocity[:acceleration]]')
    try:
        values = [float(field) for field in fields]
    except ValueError:
        raise argparse.ArgumentTypeError(f'waypoint {text!r}: not numbers') from None
    values += [None] * (4 - len(values))
    return int(round(values[0] * _NS)), ReferencePoint(*values[1:])


def build_message(waypoints, stamp_ns=0):
    """Return the JointTrajectory of [(offset ns, ReferencePoint)] (MessageError if refused)."""
    waypoints = sorted(waypoints, key=lambda waypoint: waypoint[0])
    return reference_to_msg(ReferencePreview(
        stamp_ns, tuple(offset for offset, _ in waypoints),
        tuple(point for _, point in waypoints)))


def _arguments(argv):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('waypoints', nargs='+', type=parse_waypoint,
                        help='time_from_start:position[:velocity[:acceleration]]')
    parser.add_argument('--stamp-now', action='store_true',
                        help='stamp the header with the current time instead of zero')
    parser.add_argument('--wait', type=float, default=0.0, metavar='S',
                        help='follow the controller diagnostics for up to S s')
    parser.add_argument('--controller', default='joint_controller',
                        help='name of the controller node whose diagnostics to follow (relative '
                        "to this node's namespace, or absolute)")
    return parser.parse_args(argv)


class _ControllerReports:
    """The latest /diagnostics status of the controller node, by name."""

    def __init__(self, node, controller):
        self.controller, self.namespace, self.latest = controller, node.get_namespace(), None
        node.create_subscription(DiagnosticArray, '/diagnostics', self._keep, 10)

    def _keep(self, msg):
        for status, _ in node_statuses(msg, self.controller, self.namespace):
            self.latest = status

    def take(self):
        """Return the key/values and message of the latest report since the last take, or None."""
        status, self.latest = self.latest, None
        if status is None:
            return None
        return {kv.key: kv.value for kv in status.values}, status.message


def _spin_until(node, predicate, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
        result = predicate()
        if result is not None:
            return result
    return None


def _follow(node, reports, refused_before, seconds):
    """Print the controller's reports until it holds at the end or refuses; return exit code."""
    end, printed = time.monotonic() + seconds, None
    while time.monotonic() < end:
        report = _spin_until(node, reports.take, end - time.monotonic())
        if report is None:
            break
        values, message = report
        if int(values.get('refused_trajectories', '0')) > refused_before:
            print(values.get('last_refused_trajectory', 'refused'), file=sys.stderr)
            return 1
        line = (f'{message}; next point {values.get("trajectory_next_point", "?")} of '
                f'{values.get("trajectory_points", "?")}, '
                f'{values.get("trajectory_time_left_s", "?")} s left')
        if line != printed:
            print(line)
            printed = line
        if 'trajectory_final_error_rad' in values:
            return 0
    print(f'no completion reported within {seconds:g} s', file=sys.stderr)
    return 1


def main(args=None):
    """Send the trajectory (ros2 run dualjoint_ros send_trajectory ...)."""
    argv = rclpy.utilities.remove_ros_args(args if args is not None else sys.argv)[1:]
    options = _arguments(argv)
    rclpy.init(args=args)
    node = Node('send_trajectory')
    try:
        msg = build_message(options.waypoints,
                            node.get_clock().now().nanoseconds if options.stamp_now else 0)
    except MessageError as error:
        print(f'send_trajectory: {error}', file=sys.stderr)
        node.destroy_node()
        rclpy.try_shutdown()
        return 2
    publisher = node.create_publisher(JointTrajectory, 'joint/reference', LOOP_QOS)
    try:
        if not _spin_until(node, lambda: publisher.get_subscription_count() or None, 10.0):
            print('send_trajectory: nothing subscribes to joint/reference', file=sys.stderr)
            return 1
        refused_before = 0
        if options.wait > 0:  # the controller's refusal count before this trajectory
            reports = _ControllerReports(node, options.controller)
            first = _spin_until(node, reports.take, 3.0)
            refused_before = int(first[0].get('refused_trajectories', '0')) if first else 0
        publisher.publish(msg)
        print(f'sent {len(msg.points)} waypoints on {publisher.topic_name}')
        if options.wait > 0:
            return _follow(node, reports, refused_before, options.wait)
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
