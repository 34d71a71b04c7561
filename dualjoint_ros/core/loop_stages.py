"""
The loop's per-sample stages, written once: used by the nodes and by the in-process simulation.

Each stage holds the state of one node's role and steps it on plain values, as control_toolbox's
Pid is stepped by PidROS: the sensor_fusion node, the joint_controller node and the
force_allocator node convert a message, call their stage and publish what it returns;
``closed_loop.simulate`` chains the same stages without ROS.

- ``FusionStage``: the angle of eqs. (3)-(4) with the sensor fault monitor, the velocity of
  eq. (5) (``fused_velocity``) and the joint torque J^T f of the measured forces;
- ``ControlStage``: the anti-windup check of the applied torque, then the control law
  (``JointController``), with the sample period taken from the stamps;
- ``AllocationStage``: the actuator fault monitor on the measured forces, then the allocation
  of eqs. (8)-(10) (``allocate_with_failures``); both actuators failed gives no allocation
  (the valves are to be centred).
"""

from dataclasses import dataclass

from dualjoint_ros.core.allocation import allocate_with_failures
from dualjoint_ros.core.sensing import fused_velocity
from dualjoint_ros.core.signals import ForceCommand, JointReading

__all__ = ['AllocationSettings', 'AllocationStage', 'ControlStage', 'FAILED_ACTUATOR_CHOICES',
           'FusionStage']

FAILED_ACTUATOR_CHOICES = ('none', 'actuator_1', 'actuator_2')
"""Values of the allocator's ``failed_actuator``; index - 1 is ``declared_failed``."""


class FusionStage:
    """sensor_fusion per sample: eqs. (3)-(5) with fault detection, from one ActuatorReading."""

    __slots__ = ('geometry', 'monitor', 'difference', 'velocity_method', 'last_stamp_ns',
                 'last_result')

    def __init__(self, geometry, monitor, difference, velocity_method):
        """Take the Geometry, SensorFaultMonitor, FilteredDifference and velocity method."""
        self.geometry = geometry
        self.monitor = monitor
        self.difference = difference
        self.velocity_method = velocity_method
        self.last_stamp_ns = None
        self.last_result = None  # the monitor's FusionResult of the latest sample

    def step(self, stamp_ns, reading):
        """Return the JointReading of the sample stamped stamp_ns, or None (both faulty)."""
        dt = 0.0 if self.last_stamp_ns is None else (stamp_ns - self.last_stamp_ns) * 1e-9
        self.last_stamp_ns = stamp_ns
        result = self.monitor.update(reading.rho_1, reading.rho_2, self.geometry,
                                     reading.rho_1_dot, reading.rho_2_dot, dt)
        self.last_result = result
        gamma = result.gamma
        if gamma is None:
            return None
        j_1, j_2 = self.geometry.jacobian(gamma)
        gamma_dot = fused_velocity(result, j_1, j_2, reading.rho_1_dot, reading.rho_2_dot,
                                   self.difference.update(gamma, dt), self.velocity_method)
        return JointReading(gamma, gamma_dot, j_1 * reading.force_1 + j_2 * reading.force_2)

    def reset(self):
        """Start afresh (a new run): no sensor history, no velocity filter state."""
        self.monitor.reset()
        self.difference.reset()
        self.last_stamp_ns = None


class ControlStage:
    """joint_controller per sample: the applied-torque anti-windup check, then the law."""

    __slots__ = ('controller', 'applied', 'nominal_period', 'last_stamp_ns', 'held_samples')

    def __init__(self, controller, applied, nominal_period):
        """Take the JointController, its AppliedTorqueMonitor and the first sample's dt (s)."""
        self.controller = controller
        self.applied = applied
        self.nominal_period = nominal_period
        self.last_stamp_ns = None
        self.held_samples = 0  # samples with the integral held: the torque not applied

    def step(self, stamp_ns, reference, reading):
        """Return the ControlOutput for a ReferencePoint and the JointReading at stamp_ns."""
        dt = (self.nominal_period if self.last_stamp_ns is None
              else (stamp_ns - self.last_stamp_ns) * 1e-9)
        self.last_stamp_ns = stamp_ns
        following = self.applied.update(self.controller.last_output.torque, reading.torque, dt)
        self.held_samples += not following
        return self.controller.step(reference.position, reference.velocity,
                                    reference.acceleration, reading.gamma, reading.gamma_dot,
                                    dt, not following)

    def reset(self):
        """Start bumpless from the next sample (after a safe state or a new run)."""
        self.controller.reset()
        self.applied.reset()
        self.last_stamp_ns = None


@dataclass(frozen=True, slots=True)
class AllocationSettings:
    """The allocation parameters: mode, limits, and which actuators count as failed."""

    mode: str = 'two_norm'
    force_limit: float = 510.0
    blend_weight: float = 0.5
    preload_force: float = 0.0
    declared_failed: int = -1  # 0 or 1: that actuator is known to have failed; -1: none
    auto_detect: bool = True


class AllocationStage:
    """force_allocator per sample: actuator fault detection, then the allocation."""

    __slots__ = ('geometry', 'health', 'settings', 'sent', 'saturated', 'saturations',
                 'weak_arm')

    def __init__(self, geometry, health, settings):
        """Take the Geometry, the ActuatorHealthMonitor and the AllocationSettings."""
        self.geometry = geometry
        self.health = health
        self.settings = settings
        self.sent = (0.0, 0.0)  # the last forces sent: held by the plant until its next sample
        self.saturated = False  # whether the latest allocation had to depart from its mode's
        self.saturations = 0
        self.weak_arm = 0  # allocations on one actuator near its dead centre

    def failed(self):
        """Return (failed_1, failed_2): declared, or detected when auto-detection is on."""
        settings = self.settings
        detected = self.health.failed if settings.auto_detect else (False, False)
        return (detected[0] or settings.declared_failed == 0,
                detected[1] or settings.declared_failed == 1)

    def measure(self, forces, dt):
        """Compare measured forces (N) with the commands held over the last dt s (detection)."""
        if self.settings.auto_detect:
            self.health.update(self.sent, forces, dt)

    def step(self, tau, gamma):
        """Return the ForceCommand for torque tau at angle gamma; None if both have failed."""
        settings = self.settings
        j_1, j_2 = self.geometry.jacobian(gamma)
        failed_1, failed_2 = self.failed()
        allocation, arm_ok = allocate_with_failures(
            j_1, j_2, gamma, tau, failed_1, failed_2, settings.mode, settings.force_limit,
            settings.blend_weight, settings.preload_force)
        if allocation is None:
            self.hold()
            return None
        self.saturated = allocation.saturated
        self.saturations += allocation.saturated
        self.weak_arm += not arm_ok
        self.sent = (allocation.f_1, allocation.f_2)
        return ForceCommand(allocation.f_1, allocation.f_2)

    def hold(self):
        """Record that the valves are centred: no force commanded, what detection compares."""
        self.sent = (0.0, 0.0)
        self.saturated = False
