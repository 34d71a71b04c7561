"""
Plain values exchanged between the nodes, independent of any message type.

msg_adapters converts ROS messages to and from these; the core and the node logic see only them.
"""

from bisect import bisect_right
from dataclasses import dataclass

__all__ = ['ActuatorReading', 'EffortCommand', 'ForceCommand', 'JointReading', 'ReferencePoint',
           'ReferencePreview']


@dataclass(frozen=True, slots=True)
class ActuatorReading:
    """Measured actuator lengths rho_i (m), their rates (m/s) and forces (N)."""

    rho_1: float
    rho_2: float
    rho_1_dot: float
    rho_2_dot: float
    force_1: float
    force_2: float


@dataclass(frozen=True, slots=True)
class JointReading:
    """Joint angle gamma (rad), angular velocity (rad/s) and torque J^T f (N m)."""

    gamma: float
    gamma_dot: float
    torque: float


@dataclass(frozen=True, slots=True)
class ReferencePoint:
    """Desired joint angle (rad), velocity (rad/s) and acceleration (rad/s^2)."""

    position: float
    velocity: float
    acceleration: float

    def extrapolated(self, dt):
        """Return the point dt seconds later under constant acceleration."""
        return ReferencePoint(
            self.position + dt * (self.velocity + 0.5 * dt * self.acceleration),
            self.velocity + dt * self.acceleration,
            self.acceleration)


@dataclass(frozen=True, slots=True)
class ReferencePreview:
    """
    The reference over a short horizon: points at absolute times start_ns + offsets_ns[i].

    Offsets are increasing and start at 0.  Evaluating at a time that is one of the points
    returns that point exactly, whichever message of an overlapping sequence it comes from:
    this is what makes lockstep runs repeat sample for sample.
    """

    start_ns: int
    offsets_ns: tuple
    points: tuple

    def at(self, time_ns, max_extrapolation):
        """
        Return the reference at time_ns: the last point not after it, extrapolated.

        Extrapolation (constant acceleration) covers at most max_extrapolation s past the
        last point; a time before the first point gets the first point.
        """
        index = bisect_right(self.offsets_ns, time_ns - self.start_ns) - 1
        if index < 0:
            return self.points[0]
        ahead = (time_ns - self.start_ns - self.offsets_ns[index]) * 1e-9
        if ahead == 0.0:
            return self.points[index]
        return self.points[index].extrapolated(min(ahead, max_extrapolation))

    @property
    def end_ns(self):
        """Return the absolute time of the last point."""
        return self.start_ns + self.offsets_ns[-1]


@dataclass(frozen=True, slots=True)
class ForceCommand:
    """Commanded actuator forces f_1, f_2 (N)."""

    force_1: float
    force_2: float


@dataclass(frozen=True, slots=True)
class EffortCommand:
    """Commanded joint torque tau (N m) and the joint angle gamma (rad) it was computed at."""

    tau: float
    gamma: float
