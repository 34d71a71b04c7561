"""
trajectory_msgs/JointTrajectory <-> the reference preview of the joint.

joint/reference holds, for joint ``joint``, points with positions, velocities and accelerations
at header.stamp + time_from_start.  The first point (time_from_start 0) is the reference now; the
others preview the next instants, so a consumer can evaluate the reference exactly at the stamp
of each sample however the messages interleave.
"""

import math

from builtin_interfaces.msg import Duration
from std_msgs.msg import Header
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from dualjoint_ros.core.signals import ReferencePoint, ReferencePreview
from msg_adapters.errors import MessageError
from msg_adapters.joint_state import JOINT_NAME
from msg_adapters.time import stamp_from_ns, stamp_to_ns

MAX_POINTS = 10000
_NS = 1_000_000_000


def _value(point, index, field):
    array = getattr(point, field)
    if field != 'positions' and len(array) == 0:
        return 0.0
    if len(array) != 1:
        raise MessageError(f'points[{index}].{field} must have 1 value, got {len(array)}')
    if not math.isfinite(array[0]):
        raise MessageError(f'points[{index}].{field}[0] is not finite ({array[0]})')
    return array[0]


def reference_from_msg(msg):
    """Read joint/reference into a ReferencePreview (strictly increasing times from 0)."""
    if list(msg.joint_names) != [JOINT_NAME]:
        raise MessageError(f'joint_names must be [{JOINT_NAME!r}], got {list(msg.joint_names)}')
    if not msg.points:
        raise MessageError('points is empty')
    if len(msg.points) > MAX_POINTS:
        raise MessageError(f'points has {len(msg.points)} entries, at most {MAX_POINTS}')
    start = stamp_to_ns(msg.header.stamp)
    offsets, points = [], []
    for index, point in enumerate(msg.points):
        offset = point.time_from_start.sec * _NS + point.time_from_start.nanosec
        if offset < 0 or (offsets and offset <= offsets[-1]) or (not offsets and offset != 0):
            raise MessageError(
                f'points[{index}].time_from_start must increase from 0, got {offset} ns')
        offsets.append(offset)
        points.append(ReferencePoint(_value(point, index, 'positions'),
                                     _value(point, index, 'velocities'),
                                     _value(point, index, 'accelerations')))
    return ReferencePreview(start, tuple(offsets), tuple(points))


def reference_to_msg(preview, msg=None):
    """Build joint/reference from a ReferencePreview (filling msg if one is given)."""
    points = []
    for offset, point in zip(preview.offsets_ns, preview.points):
        values = (float(point.position), float(point.velocity), float(point.acceleration))
        if not all(math.isfinite(v) for v in values):
            raise MessageError(f'refusing to publish a non-finite reference {values}')
        points.append(JointTrajectoryPoint(
            positions=values[:1], velocities=values[1:2], accelerations=values[2:],
            time_from_start=Duration(sec=offset // _NS, nanosec=offset % _NS)))
    if msg is None:
        msg = JointTrajectory(header=Header(), joint_names=[JOINT_NAME])
    msg.header.stamp = stamp_from_ns(preview.start_ns)
    msg.points = points
    return msg
