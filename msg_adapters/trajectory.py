"""trajectory_msgs/JointTrajectory <-> the reference point of the joint."""

import math

from std_msgs.msg import Header
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from dualjoint_ros.core.signals import ReferencePoint
from msg_adapters.errors import MessageError
from msg_adapters.joint_state import JOINT_NAME
from msg_adapters.time import stamp_from_ns


def reference_from_msg(msg):
    """Read joint/reference: the first point's position, velocity and acceleration."""
    if list(msg.joint_names) != [JOINT_NAME]:
        raise MessageError(f'joint_names must be [{JOINT_NAME!r}], got {list(msg.joint_names)}')
    if not msg.points:
        raise MessageError('points is empty')
    point = msg.points[0]
    values = []
    for field in ('positions', 'velocities', 'accelerations'):
        array = getattr(point, field)
        if field != 'positions' and len(array) == 0:
            values.append(0.0)
            continue
        if len(array) != 1:
            raise MessageError(f'points[0].{field} must have 1 value, got {len(array)}')
        if not math.isfinite(array[0]):
            raise MessageError(f'points[0].{field}[0] is not finite ({array[0]})')
        values.append(array[0])
    return ReferencePoint(*values)


def reference_to_msg(point, stamp_ns):
    """Build joint/reference holding one point for the joint."""
    values = [float(point.position), float(point.velocity), float(point.acceleration)]
    if not all(math.isfinite(v) for v in values):
        raise MessageError(f'refusing to publish a non-finite reference {values}')
    return JointTrajectory(
        header=Header(stamp=stamp_from_ns(stamp_ns)), joint_names=[JOINT_NAME],
        points=[JointTrajectoryPoint(
            positions=values[:1], velocities=values[1:2], accelerations=values[2:])])
