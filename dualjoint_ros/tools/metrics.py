"""Tracking metrics of a recorded run: pure functions over plain lists."""

import math

from dualjoint_ros.tools.statistics import percentile, rms

__all__ = ['settling_time', 'tracking_summary']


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

    times in s, errors = gamma_des - gamma in rad, forces in N; saturation time counts the
    samples at which either force is within 0.5 % of force_limit.
    """
    if not errors:
        raise ValueError('tracking_summary needs at least one sample')
    peak = max((abs(f) for f in (*forces_1, *forces_2)), default=0.0)
    period = (times[-1] - times[0]) / (len(times) - 1) if len(times) > 1 else 0.0
    saturated = sum(1 for a, b in zip(forces_1, forces_2)
                    if max(abs(a), abs(b)) >= 0.995 * force_limit)
    return {
        'rms_error_rad': rms(errors),
        'max_error_rad': max(abs(e) for e in errors),
        'p99_error_rad': percentile([abs(e) for e in errors], 99),
        'settling_time_s': settling_time(times, errors, settle_band),
        'peak_force_n': peak,
        'saturation_time_s': saturated * period,
        'samples': len(errors),
    }
