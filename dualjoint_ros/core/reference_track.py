"""
Waypoint trajectories interpreted as joint_trajectory_controller interprets them.

A trajectory message (``signals.ReferencePreview``) holds waypoints at start + time_from_start;
a start of 0 means "start on receipt".  Between waypoints the reference is a polynomial chosen
by what the waypoints give, as ros2_controllers' joint_trajectory_controller does:

- positions only: linear (velocity = the segment's slope, acceleration 0);
- positions and velocities: cubic Hermite;
- positions, velocities and accelerations: quintic Hermite.

If the first waypoint lies after the start, a segment of the same kind leads to it from the
state the reference had at the start (the trajectory in force then, or the measured state when
there was none), so a new trajectory never makes the reference jump.  After the last waypoint
the reference is extrapolated with constant acceleration for at most ``EXTRAPOLATION`` s (so a
stream of one-point messages, as the reference generator sends, is followed between messages),
then held: the position reached, zero velocity and acceleration.  A new trajectory replaces the
one before from its start time (``ReferenceTrack``).  A stream that resumes while the reference
is held (a restarted reference generator) and starts elsewhere is blended in from the held
position (``Rejoin``, minimum jerk, its own acceleration bounded), so it does not jump either.

A trajectory that would leave the joint's limits (|velocity|, |acceleration|, the angle range
where both actuators carry load) is refused with ``TrajectoryRefusedError`` naming the waypoint
and the limit, and changes nothing.  The check samples every segment at its ends and
``CHECK_SAMPLES - 1`` inner points (a planner's waypoints are dense enough that extremes
between those are within the sampling's resolution).  Linear segments have no acceleration
between waypoints; their corners (a step in velocity) are not checked against
max_acceleration: the controller's torque limit bounds what they ask.

Evaluating at a waypoint's time returns that waypoint's values exactly (a segment's polynomial
at its start is its first waypoint), so lockstep runs, where the generator sends one point per
sample, repeat sample for sample.
"""

from bisect import bisect_right
from dataclasses import dataclass
import math

from dualjoint_ros.core.errors import ConfigurationError, InputError
from dualjoint_ros.core.signals import ReferencePoint, ReferencePreview
from dualjoint_ros.core.validation import at_least, finite_number, positive_number

__all__ = ['CHECK_SAMPLES', 'EXTRAPOLATION', 'ReferenceTimeline', 'ReferenceTrack', 'Rejoin',
           'Trajectory', 'TrajectoryLimits', 'TrajectoryLimitsError', 'TrajectoryRefusedError']

EXTRAPOLATION = 0.05
"""s of constant-acceleration extrapolation after the last waypoint, before the hold."""

CHECK_SAMPLES = 8
"""Each segment is checked against the limits at CHECK_SAMPLES + 1 evenly spaced times."""

_NS = 1e-9


class TrajectoryRefusedError(InputError):
    """A trajectory message is refused: the text says which waypoint breaks which limit."""


class TrajectoryLimitsError(ConfigurationError):
    """A trajectory limit setting is outside its allowed values."""


@dataclass(frozen=True, slots=True)
class TrajectoryLimits:
    """Joint limits a trajectory must keep: rad/s, rad/s^2, and the angle range [rad, rad]."""

    max_velocity: float
    max_acceleration: float
    min_angle: float
    max_angle: float

    def __post_init__(self):
        """Check that the limits are positive and the angle range is not empty."""
        positive_number('max_velocity', self.max_velocity, TrajectoryLimitsError, ' rad/s')
        positive_number('max_acceleration', self.max_acceleration, TrajectoryLimitsError,
                        ' rad/s^2')
        finite_number('min_angle', self.min_angle, TrajectoryLimitsError, ' rad')
        at_least('max_angle', self.max_angle, self.min_angle, TrajectoryLimitsError, ' rad',
                 strict=True)

    def problem(self, position, velocity, acceleration):
        """Return what in a reference (rad, rad/s, rad/s^2) breaks a limit, or '' if nothing."""
        if not self.min_angle <= position <= self.max_angle:
            return (f'position {position:.4f} rad is outside [{self.min_angle:.4f}, '
                    f'{self.max_angle:.4f}] rad, where both actuators carry load')
        if abs(velocity) > self.max_velocity:
            return (f'|velocity| {abs(velocity):.4f} rad/s exceeds max_velocity '
                    f'{self.max_velocity:g} rad/s')
        if abs(acceleration) > self.max_acceleration:
            return (f'|acceleration| {abs(acceleration):.4f} rad/s^2 exceeds '
                    f'max_acceleration {self.max_acceleration:g} rad/s^2')
        return ''


def _hermite(kind, start, end, duration):
    """
    Return the coefficients c_0..c_5 in s of the segment from start to end (ReferencePoints).

    Linear: through both positions; cubic: positions and velocities; quintic: also the
    accelerations (the standard Hermite forms joint_trajectory_controller uses).
    """
    p0, p1, d = start.position, end.position, duration  # d: the segment's duration (s)
    if kind == 'linear':
        return (p0, (p1 - p0) / d, 0.0, 0.0, 0.0, 0.0)
    v0, v1 = start.velocity, end.velocity
    if kind == 'cubic':
        return (p0, v0, (3.0 * (p1 - p0) - (2.0 * v0 + v1) * d) / d ** 2,
                (2.0 * (p0 - p1) + (v0 + v1) * d) / d ** 3, 0.0, 0.0)
    a0, a1 = start.acceleration, end.acceleration
    return (p0, v0, 0.5 * a0,
            (20.0 * (p1 - p0) - (8.0 * v1 + 12.0 * v0) * d - (3.0 * a0 - a1) * d ** 2)
            / (2.0 * d ** 3),
            (30.0 * (p0 - p1) + (14.0 * v1 + 16.0 * v0) * d + (3.0 * a0 - 2.0 * a1) * d ** 2)
            / (2.0 * d ** 4),
            (12.0 * (p1 - p0) - 6.0 * (v1 + v0) * d - (a0 - a1) * d ** 2) / (2.0 * d ** 5))


def _derivatives(c, s):
    """Return (position, velocity, acceleration) of polynomial c at s seconds into its segment."""
    c0, c1, c2, c3, c4, c5 = c
    return (c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5)))),
            c1 + s * (2.0 * c2 + s * (3.0 * c3 + s * (4.0 * c4 + s * 5.0 * c5))),
            2.0 * c2 + s * (6.0 * c3 + s * (12.0 * c4 + s * 20.0 * c5)))


def _kind(preview):
    """Return 'linear', 'cubic' or 'quintic' from the fields every waypoint gives."""
    with_velocity = [point.velocity is not None for point in preview.points]
    with_acceleration = [point.acceleration is not None for point in preview.points]
    if any(with_acceleration) and not all(with_velocity):
        raise TrajectoryRefusedError('accelerations are given without velocities')
    if len(set(with_velocity)) > 1 or len(set(with_acceleration)) > 1:
        raise TrajectoryRefusedError(
            'every waypoint must give the same fields (velocities and accelerations on all '
            'or none)')
    if all(with_acceleration):
        return 'quintic'
    return 'cubic' if all(with_velocity) else 'linear'


class Trajectory:
    """One accepted trajectory: its waypoints at absolute times and the segments between them."""

    __slots__ = ('kind', 'start_ns', 'times_ns', 'points', 'end_ns', '_starts_ns', '_segments')

    def __init__(self, preview, start_ns, start_point, limits):
        """
        Interpolate preview's waypoints from start_ns (ns), leading from start_point to them.

        start_point (ReferencePoint) is the reference at start_ns, used only when the first
        waypoint lies after it.  Raises TrajectoryRefusedError if limits (TrajectoryLimits) are
        broken; limits None checks nothing (a hold the controller sets itself).
        """
        kind = self.kind = _kind(preview)
        self.start_ns = start_ns
        self.times_ns = tuple(start_ns + offset for offset in preview.offsets_ns)
        self.end_ns = self.times_ns[-1]
        points = [ReferencePoint(point.position, point.velocity or 0.0,
                                 point.acceleration or 0.0) for point in preview.points]
        if kind == 'linear':  # velocity: the slope of the segment that follows (0 at the end)
            points = [ReferencePoint(
                point.position, 0.0 if index + 1 == len(points) else (
                    (points[index + 1].position - point.position)
                    / ((self.times_ns[index + 1] - self.times_ns[index]) * _NS)), 0.0)
                for index, point in enumerate(points)]
        self.points = tuple(points)
        knots = list(zip(self.times_ns, points))
        if self.times_ns[0] > start_ns:
            knots.insert(0, (start_ns, start_point))
        pairs = list(zip(knots, knots[1:]))
        self._starts_ns = tuple(t0 for (t0, _), _ in pairs)
        self._segments = tuple(_hermite(kind, p0, p1, (t1 - t0) * _NS)
                               for (t0, p0), (t1, p1) in pairs)
        if limits is not None:
            self._check(limits, knots)

    def _check(self, limits, knots):
        """Raise TrajectoryRefusedError naming the first waypoint or segment over a limit."""
        for index, (_, point) in enumerate(knots):
            problem = limits.problem(point.position, point.velocity, point.acceleration)
            if problem:
                raise TrajectoryRefusedError(f'{self._name(index, knots)}: {problem}')
        linear = self.kind == 'linear'
        for index, (c, (t0, _), (t1, _)) in enumerate(zip(self._segments, knots, knots[1:])):
            duration = (t1 - t0) * _NS
            for step in range(1, CHECK_SAMPLES):
                position, velocity, acceleration = _derivatives(c, duration * step / CHECK_SAMPLES)
                problem = limits.problem(position, velocity, 0.0 if linear else acceleration)
                if problem:
                    raise TrajectoryRefusedError(
                        f'between {self._name(index, knots)} and '
                        f'{self._name(index + 1, knots)}: {problem}')

    def _name(self, index, knots):
        """Return how a refusal names knot index: a waypoint, or the start state."""
        offset = len(knots) - len(self.times_ns)
        return 'the start state' if index < offset else f'points[{index - offset}]'

    def sample(self, time_ns):
        """Return the ReferencePoint at time_ns (ns): interpolated, extrapolated or held."""
        if time_ns >= self.end_ns:
            last = self.points[-1]
            ahead = (time_ns - self.end_ns) * _NS
            if ahead == 0.0:
                return last
            if ahead <= EXTRAPOLATION:
                return last.extrapolated(ahead)
            return ReferencePoint(last.extrapolated(EXTRAPOLATION).position, 0.0, 0.0)
        if not self._segments:  # one waypoint, at the start: before it, that waypoint
            return self.points[0]
        index = max(bisect_right(self._starts_ns, time_ns) - 1, 0)
        position, velocity, acceleration = _derivatives(
            self._segments[index], max(time_ns - self._starts_ns[index], 0) * _NS)
        return ReferencePoint(position, velocity, 0.0 if self.kind == 'linear' else acceleration)

    @property
    def hold_ns(self):
        """Return the time (ns) from which the reference is held (end + extrapolation)."""
        return self.end_ns + int(EXTRAPOLATION * 1e9)

    def next_point(self, time_ns):
        """Return the index of the first waypoint after time_ns (len(points) once past all)."""
        return bisect_right(self.times_ns, time_ns)


def _sample(current, previous, rejoin, time_ns):
    """Return the reference at time_ns of trajectories current and previous, blend rejoin."""
    if current is None:
        return None
    if time_ns < current.start_ns and previous is not None:
        point = previous.sample(time_ns)
    else:
        point = current.sample(time_ns)
    return point if rejoin is None else rejoin.blend(point, time_ns)


class Rejoin:
    """
    The blend from the reference in force into a reference stream that resumed elsewhere.

    r = q + s (p - q), with q the reference before the stream resumed (a held angle, or a
    blend still under way), p the stream's and s the minimum-jerk ramp 10u^3 - 15u^4 + 6u^5 of
    u = (t - start) / T: r leaves q with q's velocity and acceleration, ends on the stream with
    its own, and never jumps.  T is the shortest time for which the blend's own acceleration,
    s''(p - q) + 2 s'(p' - q'), stays within the acceleration given while p - q changes at
    the rate it had at the start: (10 / sqrt 3) |gap| / T^2 + (10 / sqrt 3 + 3.75) |slip| / T
    at most, gap and slip the differences of position and velocity at the start (a 0.4 rad gap
    at rest at 10 rad/s^2: 0.48 s; the same, the stream at 0.63 rad/s: 0.87 s), and at most
    MAX_DURATION (an absurd held angle, such as a first measurement of 1e308 rad, would
    otherwise ask for an endless or non-finite blend).
    """

    __slots__ = ('origin', 'start_ns', 'end_ns', 'duration')

    GAP_FACTOR = 10.0 / math.sqrt(3.0)  # max |s''| T^2
    SLIP_FACTOR = GAP_FACTOR + 3.75  # max |s''| T^2 + 2 max |s'| T
    MAX_DURATION = 60.0  # s

    def __init__(self, origin, start_ns, first, acceleration):
        """
        Blend from origin from start_ns (ns) into a stream whose point there is first.

        origin: (current, previous, rejoin) of the track before the stream resumed;
        acceleration (rad/s^2, > 0) bounds the blend's own acceleration.
        """
        self.origin, self.start_ns = origin, start_ns
        before = _sample(*origin, start_ns)
        gap, slip = abs(first.position - before.position), abs(first.velocity - before.velocity)
        b = self.SLIP_FACTOR * slip
        duration = (b + math.sqrt(b * b + 4.0 * acceleration * self.GAP_FACTOR * gap)) / (
            2.0 * acceleration)
        self.duration = duration if duration < self.MAX_DURATION else self.MAX_DURATION
        self.end_ns = start_ns + int(round(self.duration * 1e9))

    def cut(self, time_ns):
        """End the blend at time_ns at the latest (a trajectory leads on from there)."""
        self.end_ns = min(self.end_ns, time_ns)

    def blend(self, point, time_ns):
        """Return the reference at time_ns: the origin before the start, then point blended in."""
        if time_ns < self.start_ns:
            return _sample(*self.origin, time_ns)
        if time_ns >= self.end_ns:
            return point
        q = _sample(*self.origin, time_ns)
        u, d = (time_ns - self.start_ns) * _NS / self.duration, self.duration
        s = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
        s_dot = 30.0 * u * u * (1.0 - u) ** 2 / d
        s_ddot = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (d * d)
        gap, slip = point.position - q.position, point.velocity - q.velocity
        return ReferencePoint(
            q.position + s * gap, q.velocity + s_dot * gap + s * slip,
            q.acceleration + s_ddot * gap + 2.0 * s_dot * slip
            + s * (point.acceleration - q.acceleration))


class ReferenceTrack:
    """
    The reference a controller follows: the latest accepted trajectory and the one before it.

    A new trajectory replaces the one before from its own start time; samples stamped before
    that start still see the earlier trajectory.  Before any trajectory, ``hold`` fixes the
    reference at a measured angle (a controller that starts without a reference holds).  A
    trajectory whose first waypoint is at its start, accepted while the reference is held,
    is blended in from the reference in force (Rejoin, its own acceleration bounded by
    rejoin_acceleration; 0: the reference jumps to the stream).
    """

    __slots__ = ('limits', 'rejoin_acceleration', 'current', 'previous', 'rejoin')

    def __init__(self, limits, rejoin_acceleration=0.0):
        """
        Start empty; limits: the TrajectoryLimits every trajectory must keep (None: none).

        rejoin_acceleration (rad/s^2): the bound on a blend's own acceleration (0: no blend).
        """
        self.limits = limits
        self.rejoin_acceleration = rejoin_acceleration
        self.current = None
        self.previous = None
        self.rejoin = None

    def accept(self, preview, receipt_ns, measured=None):
        """
        Take trajectory message preview (ReferencePreview) received at receipt_ns.

        A start_ns of 0 means receipt_ns.  measured (ReferencePoint) is the state the first
        segment leads from when no trajectory was in force.  Returns the new Trajectory;
        raises TrajectoryRefusedError (nothing changes) if it breaks the limits.
        """
        start = preview.start_ns or receipt_ns
        before = self.sample(start)
        resumed = self.holding(start)
        if before is None:
            before = measured if measured is not None else ReferencePoint(
                preview.points[0].position, 0.0, 0.0)
        trajectory = Trajectory(preview, start, before, self.limits)
        first = trajectory.points[0]
        if preview.offsets_ns[0] > 0:
            if self.rejoin is not None:
                self.rejoin.cut(start)  # it leads in from the reference itself, blend included
        elif resumed and self.rejoin_acceleration > 0.0 and (
                first.position != before.position or first.velocity != before.velocity):
            rejoin = self.rejoin
            if rejoin is not None and rejoin.end_ns <= start:
                rejoin = None  # over: no part of the origin any more
            self.rejoin = Rejoin((self.current, self.previous, rejoin), start, first,
                                 self.rejoin_acceleration)
        self.previous, self.current = self.current, trajectory
        return trajectory

    def hold(self, position, time_ns):
        """Hold position (rad) from time_ns on: a one-point trajectory with zero velocity."""
        self.previous = None
        self.rejoin = None
        self.current = Trajectory(
            ReferencePreview(time_ns, (0,), (ReferencePoint(position, 0.0, 0.0),)),
            time_ns, None, None)

    def forget_after(self, time_ns):
        """Drop trajectories (and a blend) that start after time_ns (simulated time went back)."""
        if self.current is not None and self.current.start_ns > time_ns:
            self.current, self.previous = self.previous, None
        if self.current is not None and self.current.start_ns > time_ns:
            self.current = None
        if self.current is None or (self.rejoin is not None
                                    and self.rejoin.start_ns > time_ns):
            self.rejoin = None

    def sample(self, time_ns):
        """Return the ReferencePoint at time_ns, or None before any trajectory."""
        return _sample(self.current, self.previous, self.rejoin, time_ns)

    def rejoin_left(self, time_ns):
        """Return the time (s) the blend into a resumed stream has still to run at time_ns."""
        if self.rejoin is None or time_ns >= self.rejoin.end_ns:
            return 0.0
        return (self.rejoin.end_ns - max(time_ns, self.rejoin.start_ns)) * _NS

    def covers(self, time_ns):
        """Return True when the latest trajectory reaches time_ns with a waypoint."""
        return self.current is not None and self.current.end_ns >= time_ns

    def holding(self, time_ns):
        """Return True when the reference is held at time_ns (past the end + extrapolation)."""
        return self.current is not None and time_ns > self.current.hold_ns


class ReferenceTimeline:
    """
    The reference over a recorded run, each stamped message in force until the next starts.

    This is how ReferenceTrack replaces trajectories live.  For tools that evaluate a run
    afterwards (experiments, the monitor's summary, tests); the messages must carry their
    stamp (the reference generator's do) and start with a waypoint.
    """

    __slots__ = ('_starts', '_trajectories')

    def __init__(self, previews):
        """Build from ReferencePreviews (any order); a later one replaces from its start."""
        ordered = sorted(previews, key=lambda preview: preview.start_ns)
        self._starts = [preview.start_ns for preview in ordered]
        self._trajectories = [Trajectory(preview, preview.start_ns, None, None)
                              for preview in ordered]

    def at(self, time_ns):
        """
        Return the ReferencePoint at time_ns, or None where no message covers it.

        Not covered: before the first message, or after the latest one's extrapolation (the
        controller would hold there, but the run had stopped sending references).
        """
        index = bisect_right(self._starts, time_ns) - 1
        if index < 0 or time_ns > self._trajectories[index].hold_ns:
            return None
        return self._trajectories[index].sample(time_ns)
