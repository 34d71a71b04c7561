"""
Reference trajectories gamma_des(t) with their first two derivatives.

The PID law (eq. 17) and the H-infinity lead with acceleration feedforward (section 5) need
gamma_des, gamma_dot_des and gamma_ddot_des.  The paper's trajectories are not published; the
profiles here follow physics.md ("Trajectories for experiments", **[estimate]**).  Every
``sample(t)`` returns (position rad, velocity rad/s, acceleration rad/s^2).
"""

from dataclasses import dataclass
import math

from dualjoint_ros.core.errors import ConfigurationError
from dualjoint_ros.core.validation import at_least, finite_number, positive_number

__all__ = ['DemoSequence', 'PROFILES', 'ReferenceProfile', 'TrajectoryError']

PROFILES = ('hold', 'step', 'sine', 'smooth_move')

_TWO_PI = 2.0 * math.pi


class TrajectoryError(ConfigurationError):
    """A trajectory parameter or sample time violates its constraint."""


def _minimum_jerk(s):
    """Return the minimum-jerk blend (b, b', b'') at normalised time s, clamped to [0, 1]."""
    if s <= 0.0:
        return 0.0, 0.0, 0.0
    if s >= 1.0:
        return 1.0, 0.0, 0.0
    s2 = s * s
    return (s2 * s * (10.0 + s * (-15.0 + 6.0 * s)),
            30.0 * s2 * (1.0 + s * (-2.0 + s)),
            60.0 * s * (1.0 + s * (-3.0 + 2.0 * s)))


@dataclass(frozen=True, slots=True)
class ReferenceProfile:
    """
    One reference profile: 'hold', 'step', 'sine' or 'smooth_move' (rad, s, Hz).

    - hold: offset at all times;
    - step: offset before start_time, offset + amplitude from it on (velocity and
      acceleration 0);
    - sine: offset before start_time, then offset + amplitude sin(2 pi f (t - start_time));
    - smooth_move: minimum-jerk quintic from offset to offset + amplitude over
      [start_time, start_time + duration], 10 s^3 - 15 s^4 + 6 s^5 with s the normalised
      time: zero velocity and acceleration at both ends.

    Defaults **[estimate]**: offset 0.785 rad (45 deg), amplitude 0.3 rad, 0.5 Hz, start 0 s,
    duration 1 s (physics.md).
    """

    profile: str = 'hold'
    offset: float = 0.785
    amplitude: float = 0.3
    frequency_hz: float = 0.5
    start_time: float = 0.0
    duration: float = 1.0

    def __post_init__(self):
        """Check the profile name and that every number is finite; f, duration > 0."""
        if self.profile not in PROFILES:
            raise TrajectoryError(f'profile must be one of {PROFILES}, got {self.profile!r}')
        finite_number('offset', self.offset, TrajectoryError)
        finite_number('amplitude', self.amplitude, TrajectoryError)
        positive_number('frequency_hz', self.frequency_hz, TrajectoryError)
        at_least('start_time', self.start_time, 0.0, TrajectoryError, ' s')
        positive_number('duration', self.duration, TrajectoryError)

    def sample(self, t):
        """Return (position, velocity, acceleration) at time t (s)."""
        t = finite_number('t', t, TrajectoryError)
        profile, offset = self.profile, self.offset
        if profile == 'hold':
            return offset, 0.0, 0.0
        elapsed = t - self.start_time
        if profile == 'step':
            return (offset + self.amplitude if elapsed >= 0.0 else offset), 0.0, 0.0
        if profile == 'sine':
            if elapsed < 0.0:
                return offset, 0.0, 0.0
            omega = _TWO_PI * self.frequency_hz
            phase = omega * elapsed
            sine = self.amplitude * math.sin(phase)
            return (offset + sine, self.amplitude * omega * math.cos(phase),
                    -omega * omega * sine)
        duration = self.duration
        blend, rate, curvature = _minimum_jerk(elapsed / duration)
        amplitude = self.amplitude
        return (offset + amplitude * blend, amplitude * rate / duration,
                amplitude * curvature / (duration * duration))


@dataclass(frozen=True, slots=True)
class DemoSequence:
    """
    The demonstration reference of the main job **[estimate]**, about 10 s, C2-continuous.

    Phases with the defaults:

    1. 0-2 s: minimum-jerk move from initial_angle 0.5 rad to target 0.785 rad (45 deg);
    2. 2-3 s: hold at the target;
    3. 3-9 s: sine of amplitude 0.2 rad at 0.5 Hz about the target (3 periods), its
       amplitude faded in over the first and out over the last fade_duration s by
       minimum-jerk blends, so that velocity and acceleration stay continuous;
    4. 9-10 s: minimum-jerk move back to initial_angle, then hold there.

    The angles stay within 28-57 deg, inside the load-sharing range (0, psi); the peak
    acceleration is 3.1 rad/s^2 (2.2 N m at 0.71 kg m^2), during the fades.
    """

    initial_angle: float = 0.5
    target: float = 0.785
    move_duration: float = 2.0
    hold_duration: float = 1.0
    sine_amplitude: float = 0.2
    sine_frequency_hz: float = 0.5
    sine_duration: float = 6.0
    fade_duration: float = 1.0
    return_duration: float = 1.0

    def __post_init__(self):
        """Check that every number is finite, durations > 0 (hold >= 0), 2 fades <= sine."""
        finite_number('initial_angle', self.initial_angle, TrajectoryError)
        finite_number('target', self.target, TrajectoryError)
        finite_number('sine_amplitude', self.sine_amplitude, TrajectoryError)
        for name in ('move_duration', 'sine_frequency_hz', 'sine_duration', 'fade_duration',
                     'return_duration'):
            positive_number(name, getattr(self, name), TrajectoryError)
        at_least('hold_duration', self.hold_duration, 0.0, TrajectoryError, ' s')
        if 2.0 * self.fade_duration > self.sine_duration:
            raise TrajectoryError(
                f'fade_duration must be <= sine_duration / 2 = {self.sine_duration / 2.0!r} s, '
                f'got {self.fade_duration!r}')

    @property
    def sine_start(self):
        """Return the time (s) at which the sine phase begins."""
        return self.move_duration + self.hold_duration

    @property
    def return_start(self):
        """Return the time (s) at which the move back to initial_angle begins."""
        return self.sine_start + self.sine_duration

    @property
    def total_duration(self):
        """Return the time (s) at which the sequence is back at rest at initial_angle."""
        return self.return_start + self.return_duration

    def sample(self, t):
        """Return (position, velocity, acceleration) at time t (s); it holds outside [0, end]."""
        t = finite_number('t', t, TrajectoryError)
        if t < self.sine_start:
            blend, rate, curvature = _minimum_jerk(t / self.move_duration)
            return self._blend(self.initial_angle, self.target, self.move_duration,
                               blend, rate, curvature)
        if t >= self.return_start:
            blend, rate, curvature = _minimum_jerk(
                (t - self.return_start) / self.return_duration)
            return self._blend(self.target, self.initial_angle, self.return_duration,
                               blend, rate, curvature)
        elapsed = t - self.sine_start
        fade = self.fade_duration
        if elapsed < fade:
            envelope, envelope_rate, envelope_curvature = _minimum_jerk(elapsed / fade)
        elif elapsed > self.sine_duration - fade:
            envelope, envelope_rate, envelope_curvature = _minimum_jerk(
                (self.sine_duration - elapsed) / fade)
            envelope_rate = -envelope_rate
        else:
            envelope, envelope_rate, envelope_curvature = 1.0, 0.0, 0.0
        envelope_rate /= fade
        envelope_curvature /= fade * fade
        omega = _TWO_PI * self.sine_frequency_hz
        phase = omega * elapsed
        sine = self.sine_amplitude * math.sin(phase)
        sine_rate = self.sine_amplitude * omega * math.cos(phase)
        sine_curvature = -omega * omega * sine
        return (self.target + envelope * sine,
                envelope_rate * sine + envelope * sine_rate,
                envelope_curvature * sine + 2.0 * envelope_rate * sine_rate
                + envelope * sine_curvature)

    @staticmethod
    def _blend(start, end, duration, blend, rate, curvature):
        """Scale a normalised minimum-jerk blend to a move from start to end over duration."""
        span = end - start
        return start + span * blend, span * rate / duration, span * curvature / (duration ** 2)
