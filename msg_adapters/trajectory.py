"""
trajectory_msgs/JointTrajectory <-> the reference preview of the joint.

joint/reference holds, for joint ``joint``, waypoints at header.stamp + time_from_start, as a
planner sends them to joint_trajectory_controller: a zero stamp means "start on receipt",
positions are required, velocities and accelerations optional (an empty array: not given, read
as None).  The reference generator sends the same message with one point at time_from_start 0
(the reference now), optionally followed by a preview of the next instants.  How the waypoints
are interpolated, limited and replaced is core.reference_track's job; this module only reads
and writes the message.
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
    """Return the one value of a point's field, None for an empty optional field."""
    array = getattr(point, field)
    if field != 'positions' and len(array) == 0:
        return None
    if len(array) != 1:
        raise MessageError(f'points[{index}].{field} must have 1 value, got {len(array)}')
    if not math.isfinite(array[0]):
        raise MessageError(f'points[{index}].{field}[0] is not finite ({array[0]})')
    return array[0]


def reference_from_msg(msg):
    """
    Read joint/reference into a ReferencePreview: start_ns 0 for "now", offsets increasing.

    Velocity and acceleration are None where the point leaves them empty.
    """
    if list(msg.joint_names) != [JOINT_NAME]:
        raise MessageError(f'joint_names must be [{JOINT_NAME!r}], got {list(msg.joint_names)}')
    if not msg.points:
        raise MessageError('points is empty')
    if len(msg.points) > MAX_POINTS:
        raise MessageError(f'points has {len(msg.points)} entries, at most {MAX_POINTS}')
    stamp = msg.header.stamp
    start = 0 if stamp.sec == 0 and stamp.nanosec == 0 else stamp_to_ns(stamp)
    offsets, points = [], []
    for index, point in enumerate(msg.points):
        duration = point.time_from_start
        if duration.nanosec >= _NS:
            raise MessageError(f'points[{index}].time_from_start.nanosec must be below 1e9, '
                               f'got {duration.nanosec}')
        offset = duration.sec * _NS + duration.nanosec
        if offset < 0 or (offsets and offset <= offsets[-1]):
            raise MessageError(f'points[{index}].time_from_start must be >= 0 and increase, '
                               f'got {offset} ns')
        offsets.append(offset)
        points.append(ReferencePoint(_value(point, index, 'positions'),
                                     _value(point, index, 'velocities'),
                                     _value(point, index, 'accelerations')))
    return ReferencePreview(start, tuple(offsets), tuple(points))


def _point_values(index, field, value):
    """Return the field's array: [value] as a float, [] for None; refuses a non-finite value."""
    if value is None and field != 'positions':
        return []
    if isinstance(value, bool) or not isinstance(value, (float, int)) or not math.isfinite(
            value):
        raise MessageError(f'refusing to publish non-finite points[{index}].{field} ({value!r})')
    return [float(value)]


def reference_to_msg(preview, msg=None):
    """
    Build joint/reference from a ReferencePreview (filling msg if one is given).

    Refuses (MessageError) what reference_from_msg would refuse: a non-finite value, no points
    or more than MAX_POINTS, offsets negative, not increasing or beyond a Duration, a stamp
    that is negative or does not fit Time (0 is "start on receipt").  A refused build leaves
    msg untouched.
    """
    sec, nanosec = split_stamp(preview.start_ns, positive=False)
    offsets, values = preview.offsets_ns, preview.points
    if not 0 < len(values) <= MAX_POINTS or len(offsets) != len(values):
        raise MessageError(f'refusing to publish {len(values)} points with {len(offsets)} '
                           f'offsets: points must hold 1 to {MAX_POINTS}, one per offset')
    points, previous = [], -1
    for index, (offset, point) in enumerate(zip(offsets, values)):
        if type(offset) is not int or offset <= previous or offset > _MAX_OFFSET_NS:
            raise MessageError(f'refusing to publish points[{index}].time_from_start = '
                               f'{offset!r} ns: offsets must be >= 0 and increase (int32 '
                               'seconds)')
        previous = offset
        points.append(JointTrajectoryPoint(
            positions=_point_values(index, 'positions', point.position),
            velocities=_point_values(index, 'velocities', point.velocity),
            accelerations=_point_values(index, 'accelerations', point.acceleration),
            time_from_start=Duration(sec=offset // _NS, nanosec=offset % _NS)))
    if msg is None:
        msg = JointTrajectory(header=Header(), joint_names=[JOINT_NAME])
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    msg.points = points
    return msg
