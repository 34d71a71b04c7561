"""
Tracking metrics and small statistics of a run: pure functions over plain lists, no numpy.

Shared by the nodes' diagnostics (latency percentiles), the in-process closed-loop simulation
(``closed_loop``), the design report and the monitor of a running system, so that every one of
them computes the RMS error, settling time and saturation time the same way.  ``LoopTiming``
is the deadline, latency and jitter accounting of the plant and of the benchmark's relay ring.
"""

import math

from dualjoint_ros.core.errors import ConfigurationError

__all__ = [
    'LoopTiming',
    'MetricsError',
    'SATURATION_FRACTION',
    'percentile',
    'rms',
    'settling_time',
    'tracking_summary',
]

SATURATION_FRACTION = 0.995
"""A force counts as saturated from this fraction of the force limit on."""


class MetricsError(ConfigurationError):
    """A metric was asked of an empty or inconsistent data set."""


def percentile(values, q):
    """Return the q-th percentile (0-100) of values by linear interpolation (numpy's default)."""
    ordered = sorted(values)
    if not ordered:
        raise MetricsError('percentile of an empty sequence')
    if isinstance(q, bool) or not isinstance(q, (int, float)) or not 0.0 <= q <= 100.0:
        raise MetricsError(f'percentile q must be a number in [0, 100], got {q!r}')
    position = (len(ordered) - 1) * q / 100.0
    low = math.floor(position)
    high = min(low + 1, len(ordered) - 1)
    return ordered[low] + (ordered[high] - ordered[low]) * (position - low)


def rms(values):
    """Return the root mean square of values (0 for none)."""
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else 0.0


def settling_time(times, errors, band):
    """Return the first time after which |error| stays within band (None if it never does)."""
    settled_since = None
    for t, error in zip(times, errors):
        if abs(error) > band:
            settled_since = None
        elif settled_since is None:
            settled_since = t
    return settled_since


def tracking_summary(times, errors, forces_1=(), forces_2=(), force_limit=math.inf,
                     settle_band=0.01):
    """
    Summarise one run: RMS and max |error| (rad), settling time, peak force, saturation time.

    times in s (evenly spaced), errors = gamma_des - gamma in rad, forces in N; the
    saturation time counts the samples at which either force is within 0.5 % of force_limit,
    times the mean sample period.  Raises MetricsError for no samples or unequal lengths.
    """
    if not errors:
        raise MetricsError('tracking_summary needs at least one sample')
    if len(times) != len(errors):
        raise MetricsError(f'times and errors must have equal lengths, got {len(times)} and '
                           f'{len(errors)}')
    if len(forces_1) != len(forces_2):
        raise MetricsError(f'forces_1 and forces_2 must have equal lengths, got '
                           f'{len(forces_1)} and {len(forces_2)}')
    peak = max((abs(f) for f in (*forces_1, *forces_2)), default=0.0)
    period = (times[-1] - times[0]) / (len(times) - 1) if len(times) > 1 else 0.0
    threshold = SATURATION_FRACTION * force_limit
    saturated = sum(1 for a, b in zip(forces_1, forces_2) if max(abs(a), abs(b)) >= threshold)
    return {
        'rms_error_rad': rms(errors),
        'max_error_rad': max(abs(e) for e in errors),
        'p99_error_rad': percentile([abs(e) for e in errors], 99),
        'settling_time_s': settling_time(times, errors, settle_band),
        'peak_force_n': peak,
        'saturation_time_s': saturated * period,
        'samples': len(errors),
    }


class LoopTiming:
    """
    Deadline, latency and timer-jitter accounting of a sampling node, in diagnostic windows.

    The node announces each new sample (``sample(stamp_ns)``, then sets ``sent_ns`` when it
    publishes it) and hands over every answer (``answer(stamp_ns, now_ns)``).  A sample is a
    hit when the answer carrying its stamp arrives before the next sample, else a miss
    (``miss()``, counted by the node when the next sample goes out unanswered).  An answer
    to the sample before the latest stays a miss, but its latency counts in the percentiles.
    ``tick(jitter_s)`` takes |actual - nominal period| of one timer tick.  Latency is answer
    arrival - the time the sample was sent.
    """

    __slots__ = ('hits', 'misses', 'latencies', 'jitters', 'stamp_ns', 'sent_ns', 'answered',
                 '_previous')

    def __init__(self):
        """Start an empty window, with no sample out."""
        self.hits = 0
        self.misses = 0
        self.latencies = []
        self.jitters = []
        self.stamp_ns = None  # the latest sample's stamp
        self.sent_ns = 0  # when it was (last) published
        self.answered = True
        self._previous = None  # (stamp, sent_ns) of the sample before it, while unanswered

    def sample(self, stamp_ns):
        """Take a new sample stamped stamp_ns; the latest one, unanswered, may answer late."""
        self._previous = None if self.answered else (self.stamp_ns, self.sent_ns)
        self.stamp_ns = stamp_ns
        self.answered = False

    def answer(self, stamp_ns, now_ns):
        """
        Account an answer carrying stamp_ns that arrived at now_ns (ns).

        Returns True for the first answer to the latest sample (a hit); an answer to the
        sample before it is recorded late; anything else (a repeat, an unknown stamp) is
        ignored.
        """
        if stamp_ns == self.stamp_ns and not self.answered:
            self.answered = True
            self.hit((now_ns - self.sent_ns) * 1e-9)
            return True
        previous = self._previous
        if previous is not None and stamp_ns == previous[0]:
            self.late((now_ns - previous[1]) * 1e-9)
            self._previous = None
        return False

    def hit(self, latency_s):
        """Count an answer in time, latency_s after its sample was sent."""
        self.hits += 1
        self.latencies.append(latency_s)

    def miss(self):
        """Count a sample the next one replaced (or that timed out) unanswered."""
        self.misses += 1

    def late(self, latency_s):
        """Record the latency of an answer to a sample already counted a miss."""
        self.latencies.append(latency_s)

    def tick(self, jitter_s):
        """Record the jitter of one timer tick (s)."""
        self.jitters.append(jitter_s)

    def window(self):
        """
        Return the diagnostic values of the window so far and start a new one.

        Keys: samples (the samples counted: answered or replaced), deadline_hit_rate (hits /
        samples, 0 for none), deadline_misses, and,
        where there was data, latency_p50_ms, latency_p99_ms, latency_max_ms and the same
        three of jitter (ms).
        """
        total = self.hits + self.misses
        values = {'samples': total, 'deadline_hit_rate': self.hits / total if total else 0.0,
                  'deadline_misses': self.misses}
        for name, data in (('latency', self.latencies), ('jitter', self.jitters)):
            if data:
                values.update({f'{name}_p50_ms': 1e3 * percentile(data, 50),
                               f'{name}_p99_ms': 1e3 * percentile(data, 99),
                               f'{name}_max_ms': 1e3 * max(data)})
        self.hits = self.misses = 0
        self.latencies, self.jitters = [], []
        return values
