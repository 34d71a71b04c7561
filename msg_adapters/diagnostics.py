"""
diagnostic_msgs/DiagnosticStatus from a level name, a message and key/values, and back.

The nodes name their status by their full name (``/joint2/joint_controller``);
``node_statuses`` finds a node's statuses in a DiagnosticArray by that name, as every tool that
listens to /diagnostics does.
"""

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Header

from msg_adapters.errors import MessageError
from msg_adapters.time import stamp_from_ns

# DiagnosticStatus.level is a byte field: with field checks off a Python int is published as
# garbage, so the levels are always taken from the message class's own constants.
LEVELS = {'OK': DiagnosticStatus.OK, 'WARN': DiagnosticStatus.WARN,
          'ERROR': DiagnosticStatus.ERROR, 'STALE': DiagnosticStatus.STALE}


def _text(value):
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)


def diagnostic_status(name, hardware_id, level, message, values):
    """Build one DiagnosticStatus; level is 'OK', 'WARN', 'ERROR' or 'STALE'."""
    if level not in LEVELS:
        raise MessageError(f'diagnostic level must be one of {sorted(LEVELS)}, got {level!r}')
    return DiagnosticStatus(
        level=LEVELS[level], name=name, hardware_id=hardware_id, message=message,
        values=[KeyValue(key=key, value=_text(value)) for key, value in values.items()])


def diagnostic_array(stamp_ns, statuses):
    """Wrap statuses into the DiagnosticArray published on /diagnostics."""
    return DiagnosticArray(header=Header(stamp=stamp_from_ns(stamp_ns)), status=list(statuses))


def node_statuses(msg, name, namespace='/'):
    """
    Yield (status, key/values dict) of each status in a DiagnosticArray reported by node name.

    name resolves as a ROS node name: absolute when it starts with '/', else in namespace.
    """
    full = name if name.startswith('/') else f'{namespace.rstrip("/")}/{name}'
    for status in msg.status:
        if status.name == full:
            yield status, {kv.key: kv.value for kv in status.values}
