"""
Conversions between the ROS messages of dualjoint_ros and the core's plain values.

Every ``*_from_msg`` function validates what it reads and raises :class:`MessageError` naming
what was wrong; every ``*_to_msg`` function refuses non-finite numbers and stamps that are not
positive or do not fit builtin_interfaces/Time the same way, so a node can never publish NaN,
infinity or a message its consumer must refuse.  A refused build leaves a reused ``msg`` as it
was.
"""

from msg_adapters.diagnostics import diagnostic_array, diagnostic_status, node_statuses
from msg_adapters.errors import MessageError
from msg_adapters.joint_state import (
    ACTUATOR_NAMES,
    actuator_reading_from_msg,
    actuator_reading_to_msg,
    effort_from_msg,
    effort_to_msg,
    force_command_from_msg,
    force_command_to_msg,
    is_safe_output,
    is_valves_centred,
    JOINT_NAME,
    joint_reading_from_msg,
    joint_reading_to_msg,
    SAFE_OUTPUT,
    VALVES_CENTRED,
)
from msg_adapters.time import clock_to_msg, stamp_from_ns, stamp_to_ns
from msg_adapters.trajectory import reference_from_msg, reference_to_msg

__all__ = [
    'ACTUATOR_NAMES', 'JOINT_NAME', 'MessageError', 'SAFE_OUTPUT', 'VALVES_CENTRED',
    'actuator_reading_from_msg', 'actuator_reading_to_msg', 'clock_to_msg', 'diagnostic_array',
    'diagnostic_status', 'effort_from_msg', 'effort_to_msg', 'force_command_from_msg',
    'force_command_to_msg', 'is_safe_output', 'is_valves_centred', 'joint_reading_from_msg',
    'joint_reading_to_msg', 'node_statuses', 'reference_from_msg', 'reference_to_msg',
    'stamp_from_ns', 'stamp_to_ns',
]
