"""
How many subscriptions DDS has matched with a publisher, read at most every RECOUNT_PERIOD_NS.

``Publisher.get_subscription_count`` is an rcl call of about 2 us.  A publisher that asks at
every sample whether anyone listens (the composed runner's route to DDS, the plant's
joint/true_state, built only while something subscribes) asks it at most every 10 ms
instead: a subscriber that matches gets every sample from at most 10 ms later.
"""

from time import monotonic_ns

__all__ = ['MatchedCount', 'RECOUNT_PERIOD_NS']

RECOUNT_PERIOD_NS = 10_000_000  # the longest a publisher goes on with its matched count


class MatchedCount:
    """A publisher's matched subscription count, counted again once period_ns has passed."""

    __slots__ = ('publisher', 'period_ns', 'count', 'recount_ns')

    def __init__(self, publisher, period_ns=RECOUNT_PERIOD_NS):
        """Count at the first ``get``."""
        self.publisher = publisher
        self.period_ns = period_ns
        self.count = 0
        self.recount_ns = 0  # when to count again (monotonic ns)

    def get(self):
        """Return the count, read from DDS if the last reading is period_ns old."""
        now = monotonic_ns()
        if now >= self.recount_ns:
            self.count = self.publisher.get_subscription_count()
            self.recount_ns = now + self.period_ns
        return self.count
