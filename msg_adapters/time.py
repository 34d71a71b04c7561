"""
builtin_interfaces/Time (and rosgraph_msgs/Clock) <-> integer nanoseconds.

Time holds int32 seconds and nanoseconds in [0, 1e9): the representable stamps run from 0 to
2038-01-19T03:14:07.999999999 (a year-2100 stamp cannot be sent).  A stamp read with nanosec
outside that range is refused rather than re-normalised: re-encoded it could overflow the
seconds of the answer a node stamps with it.
"""

from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock

from msg_adapters.errors import MessageError

_NS = 1_000_000_000
MAX_STAMP_NS = (2**31 - 1) * _NS + _NS - 1
"""The last instant builtin_interfaces/Time can hold (ns)."""


def stamp_to_ns(stamp):
    """Return a Time stamp as integer nanoseconds; zero, negative or unnormalised: refused."""
    sec, nanosec = stamp.sec, stamp.nanosec
    if nanosec >= _NS:
        raise MessageError(f'header.stamp.nanosec must be below 1e9, got {nanosec}')
    ns = sec * _NS + nanosec
    if ns <= 0:
        raise MessageError(f'header.stamp must be positive, got {sec}.{nanosec:09d}')
    return ns


def split_stamp(ns, positive=True):
    """
    Return (sec, nanosec) of a stamp of ns nanoseconds, checked representable.

    MessageError (naming header.stamp) for a non-integer, a negative (or, with ``positive``,
    zero) stamp, or one after MAX_STAMP_NS.
    """
    if type(ns) is not int:
        if isinstance(ns, bool) or not isinstance(ns, int):
            raise MessageError(f'header.stamp must be integer nanoseconds, got {ns!r}')
        ns = int(ns)
    if ns > MAX_STAMP_NS or ns < 0 or (positive and ns == 0):
        raise MessageError(
            f'header.stamp must lie in [{int(positive)}, {MAX_STAMP_NS}] ns (int32 seconds), '
            f'got {ns}')
    return divmod(ns, _NS)


def stamp_from_ns(ns):
    """Return a Time stamp for integer nanoseconds in [0, MAX_STAMP_NS] (else MessageError)."""
    sec, nanosec = split_stamp(ns, positive=False)
    return Time(sec=sec, nanosec=nanosec)


def clock_to_msg(stamp_ns, msg=None):
    """Return a /clock message (rosgraph_msgs/Clock) at stamp_ns; msg is refilled if given."""
    sec, nanosec = split_stamp(stamp_ns)
    if msg is None:
        msg = Clock()
    msg.clock.sec, msg.clock.nanosec = sec, nanosec
    return msg
