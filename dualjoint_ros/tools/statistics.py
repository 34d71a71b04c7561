"""Small statistics shared by the nodes' diagnostics and the tools (no numpy needed)."""

import math


def percentile(values, q):
    """Return the q-th percentile (0-100) of values by linear interpolation (numpy's default)."""
    ordered = sorted(values)
    if not ordered:
        raise ValueError('percentile of an empty sequence')
    position = (len(ordered) - 1) * q / 100.0
    low = math.floor(position)
    high = min(low + 1, len(ordered) - 1)
    return ordered[low] + (ordered[high] - ordered[low]) * (position - low)


def rms(values):
    """Return the root mean square of values (0 for none)."""
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else 0.0
