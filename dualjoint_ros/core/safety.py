"""Input watchdog, lateness of periodic calls, and the lock of a loop input on one source."""

__all__ = ['AHEAD_NS', 'BEHIND_NS', 'InputWatchdog', 'CallLateness', 'SourceLock']

# No sample of the loop is stamped further ahead of a node's clock (ns): beyond it, a sample
# is another source's (SourceLock); up to it, an arrival may be counted ahead (InputWatchdog).
AHEAD_NS = 1_000_000_000
# A new source's first sample, after the one taken fell silent, is stamped at most this long
# before the node's clock (ns): a restarted plant's is not older, an old run played from a
# bag is (SourceLock).
BEHIND_NS = 1_000_000_000


class InputWatchdog:
    """
    Track the arrival time (ns) of one input; stale once older than timeout (s).

    An arrival may be recorded up to AHEAD_NS ahead of the clock (under simulated time, a
    sample's stamp when the node's clock is still behind the samples).  A clock more than
    AHEAD_NS behind the last arrival has gone back (a lockstep plant restarted, a stepped
    system clock): the age then counts from the clock's new time, so the watchdog is never
    blind for longer than the timeout after such a jump.
    """

    __slots__ = ('last_ns', 'timeout_ns', 'tripped')

    def __init__(self, timeout):
        """Start with no input yet, which counts as stale."""
        self.last_ns = None
        self.timeout_ns = int(timeout * 1e9)
        self.tripped = True

    def set_timeout(self, timeout):
        """Change the timeout (s)."""
        self.timeout_ns = int(timeout * 1e9)

    def arrived(self, time_ns):
        """Record a good input as of time_ns (it ends a stale period)."""
        self.last_ns = time_ns
        self.tripped = False

    def _last(self, now_ns):
        """Return the last arrival, moved to now_ns if the clock has gone back behind it."""
        last = self.last_ns
        if last is not None and now_ns < last - AHEAD_NS:
            last = self.last_ns = now_ns
        return last

    def age(self, now_ns):
        """Return the input's age in s (>= 0), or None before the first input."""
        last = self._last(now_ns)
        return None if last is None else max(now_ns - last, 0) * 1e-9

    def is_stale(self, now_ns):
        """Return True when the input is stale at now_ns (latches until the next arrival)."""
        last = self._last(now_ns)
        if last is None or now_ns - last > self.timeout_ns:
            self.tripped = True
        return self.tripped

    def was_stale_at(self, time_ns):
        """
        Return True when the input was stale at time_ns, judged by its last arrival alone.

        For a judgement as of a time before the clock's (the start of an interval simulated
        late): the latch of is_stale holds what a later call saw, a report's included.
        """
        return self.last_ns is None or time_ns - self.last_ns > self.timeout_ns


class CallLateness:
    """The largest lateness (ns) of a periodic call beyond its period, since it was last taken."""

    __slots__ = ('period_ns', 'last_ns', 'largest_ns')

    def __init__(self, period):
        """Start with no call yet; period in s."""
        self.period_ns = int(period * 1e9)
        self.last_ns = None
        self.largest_ns = 0

    def called(self, now_ns):
        """Record a call at now_ns (a clock going back, a restarted sim time, counts as 0)."""
        if self.last_ns is not None:
            self.largest_ns = max(self.largest_ns, now_ns - self.last_ns - self.period_ns)
        self.last_ns = now_ns

    def take(self):
        """Return the largest lateness (s) so far and start again from zero."""
        largest, self.largest_ns = self.largest_ns, 0
        return largest * 1e-9


class SourceLock:
    """
    One source per loop input, told apart by the stamps: each source stamps its samples later.

    A sample stamped before the last one taken comes from another source (a bag of an old run
    played on the live graph, a stray publisher of old data): it is ignored and counted.  So is
    one stamped more than AHEAD_NS after the clock of the node (no sample of this machine's
    loop is; taken, it would lock the source out).  Once the source taken has been silent for
    longer than the timeout, the next sample stamped at most BEHIND_NS before the clock is
    taken whatever its past stamp (a restarted plant), as is any sample after the clock went
    back.  An old run's sample is not taken in a silence of the source (a stall of the plant
    on a loaded machine): in one, the loop would act on a joint angle seconds old.
    """

    __slots__ = ('last_stamp_ns', 'last_ns', 'ignored')

    def __init__(self):
        """Start with no source: the first sample is taken."""
        self.last_stamp_ns = None
        self.last_ns = None
        self.ignored = 0

    def admits(self, stamp_ns, now_ns, timeout_ns):
        """Return True when the sample stamped stamp_ns arriving at now_ns is the source's."""
        if stamp_ns > now_ns + AHEAD_NS:
            return False
        if self.last_stamp_ns is None or stamp_ns >= self.last_stamp_ns:
            return True
        silent_ns = now_ns - self.last_ns
        return silent_ns < 0 or silent_ns > timeout_ns and now_ns - stamp_ns <= BEHIND_NS

    def take(self, stamp_ns, now_ns):
        """Record an admitted sample that was good input: the source's latest."""
        self.last_stamp_ns, self.last_ns = stamp_ns, now_ns

    def ignore(self):
        """Count a sample not admitted."""
        self.ignored += 1
