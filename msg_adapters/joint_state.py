"""
sensor_msgs/JointState <-> actuator readings, joint readings, torque and force commands.

Every ``*_to_msg`` takes an optional ``msg`` to fill instead of building a new message: a node
that publishes every sample keeps one message per publisher and refills it (rclpy serialises on
publish, so reuse is safe), which costs a tenth of constructing a JointState each time.
"""

import math

from sensor_msgs.msg import JointState

from dualjoint_ros.core.signals import ActuatorReading, EffortCommand, ForceCommand, JointReading
from msg_adapters.errors import MessageError
from msg_adapters.time import split_stamp

ACTUATOR_NAMES = ('actuator_1', 'actuator_2')
JOINT_NAME = 'joint'
_ACTUATOR_NAMES = list(ACTUATOR_NAMES)  # lists: msg.name is a list and compares with lists
_JOINT_NAMES = [JOINT_NAME]
_IN_ORDER = {1: [0], 2: [0, 1]}
# header.frame_id of a watchdog's safe output: stamped with the moment it was issued, it
# answers no sample, and consumers can tell it from a real command.  On the allocator's
# actuators/force_command it means valves centred (the plant holds the joint), never 0 N.
SAFE_OUTPUT = 'safe_output'
# header.frame_id of joint/true_state while the plant holds with its valves centred.
VALVES_CENTRED = 'valves_centred'


def _order(msg, names):
    """Return the index in msg.name of each expected name (any order, no extras missing)."""
    present = list(msg.name)
    if present == names:
        return _IN_ORDER[len(names)]
    try:
        order = [present.index(name) for name in names]
    except ValueError:
        raise MessageError(f'name must hold {list(names)}, got {present}') from None
    if len(present) != len(names):
        raise MessageError(f'name must hold exactly {list(names)}, got {present}')
    return order


def _field(msg, field, order, finite=True):
    """Return the values of one JointState array in the expected order, checked finite."""
    values = getattr(msg, field)
    if len(values) != len(order):
        raise MessageError(f'{field} must have {len(order)} values, got {len(values)}')
    picked = list(values) if order is _IN_ORDER[len(order)] else [values[i] for i in order]
    if finite:
        for name_index, value in zip(order, picked):
            if not math.isfinite(value):
                raise MessageError(f'{field}[{name_index}] is not finite ({value})')
    return picked


def _numbers(values, what):
    """Return values as floats, refusing anything that is not a real number."""
    if all(type(value) is float for value in values):  # the usual case, checked fast
        return list(values)
    out = []
    for name, value in zip(what, values):
        if isinstance(value, bool) or not isinstance(value, (float, int)):
            raise MessageError(f'refusing to publish {name} = {value!r}: not a number')
        out.append(float(value))
    return out


def _finite(values, what):
    """Return values as floats, refusing non-finite ones (nothing non-finite is published)."""
    out = _numbers(values, what)
    for name, value in zip(what, out):
        if not math.isfinite(value):
            raise MessageError(f'refusing to publish non-finite {name} ({value})')
    return out


def _joint_state(msg, stamp_ns, names, position=(), velocity=(), effort=(), safe=False,
                 frame_id=''):
    """
    Fill msg (or a new JointState) with a stamp, the names and the arrays.

    The stamp is checked first (MessageError if it is not positive or does not fit Time), so a
    refused build leaves a reused msg untouched.
    """
    sec, nanosec = split_stamp(stamp_ns)
    if msg is None:
        msg = JointState(name=list(names))
    elif msg.name != names:
        msg.name = list(names)
    stamp = msg.header.stamp
    stamp.sec, stamp.nanosec = sec, nanosec
    msg.header.frame_id = SAFE_OUTPUT if safe else frame_id
    msg.position = position
    msg.velocity = velocity
    msg.effort = effort
    return msg


def is_safe_output(msg):
    """Return True for a watchdog's safe output (it answers no sample)."""
    return msg.header.frame_id == SAFE_OUTPUT


def actuator_reading_from_msg(msg):
    """
    Read actuators/state: rho (m), rho_dot (m/s), measured force (N) per actuator.

    A non-finite length is passed on, not refused: it is a sensor dropout, which the fusion's
    fault detection handles by using the other sensor.  Rates and forces must be finite.
    """
    order = _order(msg, _ACTUATOR_NAMES)
    rho = _field(msg, 'position', order, finite=False)
    rho_dot = _field(msg, 'velocity', order)
    force = _field(msg, 'effort', order)
    return ActuatorReading(rho[0], rho[1], rho_dot[0], rho_dot[1], force[0], force[1])


def actuator_reading_to_msg(reading, stamp_ns, dropout=False, msg=None):
    """
    Build actuators/state from an ActuatorReading.

    Only with ``dropout`` (a sensor dropout injected on purpose in the simulated plant) may a
    length be non-finite, the way a failed sensor reads.
    """
    rho = (_numbers if dropout else _finite)((reading.rho_1, reading.rho_2), ('rho_1', 'rho_2'))
    rho_dot = _finite((reading.rho_1_dot, reading.rho_2_dot), ('rho_1_dot', 'rho_2_dot'))
    force = _finite((reading.force_1, reading.force_2), ('force_1', 'force_2'))
    return _joint_state(msg, stamp_ns, _ACTUATOR_NAMES, rho, rho_dot, force)


def joint_reading_from_msg(msg):
    """
    Read joint/state (or joint/true_state): gamma (rad), velocity (rad/s), torque (N m).

    A message without effort reads torque NaN: not measured.
    """
    order = _order(msg, _JOINT_NAMES)
    gamma, = _field(msg, 'position', order)
    gamma_dot, = _field(msg, 'velocity', order)
    torque, = _field(msg, 'effort', order) if len(msg.effort) else (math.nan,)
    return JointReading(gamma, gamma_dot, torque)


def joint_reading_to_msg(reading, stamp_ns, valves_centred=False, msg=None):
    """
    Build joint/state (or joint/true_state) from a JointReading.

    ``valves_centred`` (the plant's truth only) marks a sample taken while the plant holds
    with its valves centred: header.frame_id ``valves_centred`` (``is_valves_centred``).
    """
    gamma, gamma_dot, torque = _finite(
        (reading.gamma, reading.gamma_dot, reading.torque), ('gamma', 'gamma_dot', 'torque'))
    return _joint_state(msg, stamp_ns, _JOINT_NAMES, [gamma], [gamma_dot], [torque],
                        frame_id=VALVES_CENTRED if valves_centred else '')


def is_valves_centred(msg):
    """Return True for a joint/true_state sample taken while the plant held (valves centred)."""
    return msg.header.frame_id == VALVES_CENTRED


def effort_from_msg(msg):
    """
    Read joint/effort_command: the torque tau (N m) and the angle gamma (rad) it was computed at.

    position holds the joint angle of the sample the torque answers, so the allocator uses the
    Jacobian of that same sample.  A safe output (zero torque from a watchdog) carries no
    angle: it reads gamma NaN.
    """
    order = _order(msg, _JOINT_NAMES)
    tau, = _field(msg, 'effort', order)
    if not len(msg.position) and is_safe_output(msg):
        return EffortCommand(tau, math.nan)
    gamma, = _field(msg, 'position', order)
    return EffortCommand(tau, gamma)


def effort_to_msg(command, stamp_ns, safe=False, msg=None):
    """
    Build joint/effort_command from an EffortCommand; safe marks a watchdog output.

    A safe output may have gamma NaN (no angle known): it is then sent without position.
    """
    if safe and isinstance(command.gamma, float) and math.isnan(command.gamma):
        values = _finite((command.tau,), ('tau',))
        return _joint_state(msg, stamp_ns, _JOINT_NAMES, effort=values, safe=True)
    tau, gamma = _finite((command.tau, command.gamma), ('tau', 'gamma'))
    return _joint_state(msg, stamp_ns, _JOINT_NAMES, position=[gamma], effort=[tau], safe=safe)


def force_command_from_msg(msg):
    """Read actuators/force_command: f_1, f_2 (N)."""
    force = _field(msg, 'effort', _order(msg, _ACTUATOR_NAMES))
    return ForceCommand(force[0], force[1])


def force_command_to_msg(command, stamp_ns, safe=False, msg=None):
    """
    Build actuators/force_command from a ForceCommand; safe marks a watchdog output.

    A safe output means valves centred: the plant holds the joint on its oil columns and
    ignores the forces.  Zero force unmarked is an ordinary command (it leaves the joint free).
    """
    force = _finite((command.force_1, command.force_2), ('force_1', 'force_2'))
    return _joint_state(msg, stamp_ns, _ACTUATOR_NAMES, effort=force, safe=safe)
