"""
Tracking metrics and small statistics of a run: pure functions over plain lists, no numpy.

Shared by the nodes' diagnostics (latency percentiles), the in-process closed-loop simulation
(``closed_loop``), the design report and the monitor of a running system, so that every one of
them computes the RMS error, settling time and saturation time the same way.
"""

import math

__all__ = [
    'MetricsError',
    'SATURATION_FRACTION',
    'percentile',
    'rms',
    'settling_time',
    'tracking_summary',
]

SATURATION_FRACTION = 0.995
"""A force counts as saturated from this fraction of the force limit on."""


class MetricsError(ValueError):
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
