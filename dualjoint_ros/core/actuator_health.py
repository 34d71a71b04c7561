"""
Actuator fault detection: measured force against what the force loop should deliver.

Each actuator's expected force is its command passed through a first-order lag at
``bandwidth_hz`` (the closed force loop, 50-100 Hz in the paper).  An actuator whose measured
force misses the expected one by more than ``absolute_n + relative * |expected|`` for
``detect_samples`` consecutive samples is declared failed: stuck valve, force collapsing to zero
or reaching only a fraction of its command all show this way.  Both missing on the same
sample is taken for a common cause, not two failures (lost commands, the plant's watchdog
centring the valves, a plant restart): the misses are forgotten and nothing is declared, so
redundancy is trusted for one fault at a time.  For ``settle_s`` after a (re)start of the
force commands (``restart()``: the allocator leaving its safe state, or a gap of more than
MAX_GAP_S between two measurements: a stalled or restarted loop) misses are not counted:
the force loops then follow a large step from rest, which they do more slowly at large
amplitude than the linear lag expects.  A failed actuator stays failed
(latched) until ``clear()``: once the allocator stops using it, its command is zero and a
collapsed actuator would look healthy again, so recovery is an operator's decision.
"""

import math

from dualjoint_ros.core.errors import ConfigurationError
from dualjoint_ros.core.validation import integer_at_least, positive_number

__all__ = ['ActuatorHealthMonitor', 'HealthError', 'MAX_GAP_S']

MAX_GAP_S = 0.05  # s between two measurements: longer, and the commands restart


class HealthError(ConfigurationError):
    """A setting of the actuator health monitor is invalid."""


class ActuatorHealthMonitor:
    """Per-sample comparison of commanded and measured forces of the two actuators."""

    __slots__ = ('absolute_n', 'relative', 'detect_samples', 'failed', 'reasons', 'settle_s',
                 '_bandwidth', '_expected', '_misses', '_settling')

    def __init__(self, absolute_n=25.0, relative=0.3, detect_samples=25, bandwidth_hz=50.0,
                 settle_s=0.2):
        """Validate the thresholds (N, fraction, samples, Hz, s) and start with both healthy."""
        self.absolute_n = positive_number('absolute_n', absolute_n, HealthError, ' N')
        self.settle_s = positive_number('settle_s', settle_s, HealthError, ' s')
        self.relative = positive_number('relative', relative, HealthError)
        self.detect_samples = integer_at_least('detect_samples', detect_samples, 1, HealthError)
        self._bandwidth = 2.0 * math.pi * positive_number(
            'bandwidth_hz', bandwidth_hz, HealthError, ' Hz')
        self.clear()

    def clear(self):
        """Declare both actuators healthy again (operator reset)."""
        self.failed = [False, False]
        self.reasons = ['', '']
        self._expected = [0.0, 0.0]
        self.restart()

    def restart(self):
        """Start settling again: the commands restart (from the safe state); forget the misses."""
        self._misses = [0, 0]
        self._settling = self.settle_s

    def update(self, commands, measured, dt):
        """
        Take the commands in force over the last dt s and the forces measured at its end.

        Returns the list [failed_1, failed_2].  dt <= 0 or non-finite input changes nothing.
        """
        if not (dt > 0.0 and math.isfinite(dt)) or not all(
                math.isfinite(v) for v in (*commands, *measured)):
            return self.failed
        gap = dt > MAX_GAP_S
        if gap:
            self.restart()
        blend = 1.0 - math.exp(-self._bandwidth * dt)
        missing = []
        for index in (0, 1):
            expected = self._expected[index] + blend * (commands[index] - self._expected[index])
            self._expected[index] = expected
            missing.append(abs(measured[index] - expected)
                           > self.absolute_n + self.relative * abs(expected))
        if self._settling > 0.0:
            if not gap:  # the settling starts at the end of a gap
                self._settling -= dt
            return self.failed
        if all(missing) and not any(self.failed):
            missing = [False, False]  # a common cause, not two actuator faults
        for index in (0, 1):
            self._misses[index] = self._misses[index] + 1 if missing[index] else 0
            if not self.failed[index] and self._misses[index] >= self.detect_samples:
                self.failed[index] = True
                self.reasons[index] = (
                    f'actuator_{index + 1} measured {measured[index]:.1f} N against '
                    f'{self._expected[index]:.1f} N expected for {self._misses[index]} samples')
        return self.failed
