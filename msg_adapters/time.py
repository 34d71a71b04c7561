"""builtin_interfaces/Time <-> integer nanoseconds."""

from builtin_interfaces.msg import Time

from msg_adapters.errors import MessageError

_NS = 1_000_000_000


def stamp_to_ns(stamp):
    """Return a Time stamp as integer nanoseconds; a zero stamp is refused."""
    ns = stamp.sec * _NS + stamp.nanosec
    if ns <= 0:
        raise MessageError(f'header.stamp must be positive, got {stamp.sec}.{stamp.nanosec:09d}')
    return ns


def stamp_from_ns(ns):
    """Return a Time stamp for integer nanoseconds."""
    return Time(sec=ns // _NS, nanosec=ns % _NS)
