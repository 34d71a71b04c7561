"""Input watchdog: how old the last good input is, and whether it is stale."""

__all__ = ['InputWatchdog']


class InputWatchdog:
    """Track the arrival time (ns) of one input; stale once older than timeout (s)."""

    __slots__ = ('last_ns', 'timeout_ns', 'tripped')

    def __init__(self, timeout):
        """Start with no input yet, which counts as stale."""
        self.last_ns = None
        self.timeout_ns = int(timeout * 1e9)
        self.tripped = True

    def set_timeout(self, timeout):
        """Change the timeout (s)."""
        self.timeout_ns = int(timeout * 1e9)

    def arrived(self, now_ns):
        """Record a good input at now_ns; return True when this ends a stale period."""
        self.last_ns = now_ns
        recovered = self.tripped
        self.tripped = False
        return recovered

    def age(self, now_ns):
        """Return the input's age in s, or None before the first input."""
        return None if self.last_ns is None else (now_ns - self.last_ns) * 1e-9

    def check(self, now_ns):
        """Return True when the input is stale at now_ns (latches until the next arrival)."""
        if self.last_ns is None or now_ns - self.last_ns > self.timeout_ns:
            self.tripped = True
        return self.tripped
