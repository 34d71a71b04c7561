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
from msg_adapters.time import split_stamp, stamp_to_ns

MAX_POINTS = 10000
_NS = 1_000_000_000
_MAX_OFFSET_NS = (2**31 - 1) * _NS + _NS - 1  # Duration: int32 seconds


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
        duration = point.time_from_start
        if duration.nanosec >= _NS:
            raise MessageError(f'points[{index}].time_from_start.nanosec must be below 1e9, '
                               f'got {duration.nanosec}')
        offset = duration.sec * _NS + duration.nanosec
        if offset < 0 or (offsets and offset <= offsets[-1]) or (not offsets and offset != 0):
            raise MessageError(
                f'points[{index}].time_from_start must increase from 0, got {offset} ns')
        offsets.append(offset)
        points.append(ReferencePoint(_value(point, index, 'positions'),
                                     _value(point, index, 'velocities'),
                                     _value(point, index, 'accelerations')))
    return ReferencePreview(start, tuple(offsets), tuple(points))


def _point_value(index, field, value):
    """Return value as a float, refusing a non-number or a non-finite number."""
    if isinstance(value, bool) or not isinstance(value, (float, int)) or not math.isfinite(
            value):
        raise MessageError(f'refusing to publish non-finite points[{index}].{field} ({value!r})')
    return float(value)


def reference_to_msg(preview, msg=None):
    """
    Build joint/reference from a ReferencePreview (filling msg if one is given).

    Refuses (MessageError) what reference_from_msg would refuse: a non-finite value, no points
    or more than MAX_POINTS, offsets not increasing from 0 or beyond a Duration, a stamp that
    is not positive or does not fit Time.  A refused build leaves msg untouched.
    """
    sec, nanosec = split_stamp(preview.start_ns)
    offsets, values = preview.offsets_ns, preview.points
    if not 0 < len(values) <= MAX_POINTS or len(offsets) != len(values):
        raise MessageError(f'refusing to publish {len(values)} points with {len(offsets)} '
                           f'offsets: points must hold 1 to {MAX_POINTS}, one per offset')
    points, previous = [], -1
    for index, (offset, point) in enumerate(zip(offsets, values)):
        if type(offset) is not int or offset <= previous or offset > _MAX_OFFSET_NS or (
                index == 0 and offset != 0):
            raise MessageError(f'refusing to publish points[{index}].time_from_start = '
                               f'{offset!r} ns: offsets must increase from 0 (int32 seconds)')
        previous = offset
        points.append(JointTrajectoryPoint(
            positions=[_point_value(index, 'positions', point.position)],
            velocities=[_point_value(index, 'velocities', point.velocity)],
            accelerations=[_point_value(index, 'accelerations', point.acceleration)],
            time_from_start=Duration(sec=offset // _NS, nanosec=offset % _NS)))
    if msg is None:
        msg = JointTrajectory(header=Header(), joint_names=[JOINT_NAME])
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    msg.points = points
    return msg
