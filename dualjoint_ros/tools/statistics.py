"""
Deprecated location of ``percentile`` and ``rms``: they live in ``dualjoint_ros.core.metrics``.

Kept only as a re-export for the two modules that still import from here (tools/relay_ring.py
and tools/loop_benchmark.py); delete this file once their import lines name core.metrics.
"""

from dualjoint_ros.core.metrics import percentile, rms

__all__ = ['percentile', 'rms']
