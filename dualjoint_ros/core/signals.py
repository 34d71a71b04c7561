"""
Plain values exchanged between the nodes, independent of any message type.

msg_adapters converts ROS messages to and from these; the core and the node logic see only them.
"""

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
    """Desired joint angle (rad), velocity (rad/s) and acceleration (rad/s^2; None: not given)."""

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
    One joint/reference message: waypoints at absolute times start_ns + offsets_ns[i].

    start_ns 0 means "start on receipt"; offsets are >= 0 and increasing.  A waypoint's
    velocity and acceleration are None where the message leaves them out.  How waypoints
    are interpolated is core.reference_track's job.
    """

    start_ns: int
    offsets_ns: tuple
    points: tuple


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
