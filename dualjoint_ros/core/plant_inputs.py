"""
What the simulated joint takes besides its force commands: a disturbance torque and faults.

A ``Disturbance`` torque acts on the joint; a ``SensorFault`` changes what one of the six
sensors (``SENSORS``) reads; an ``ActuatorFault`` changes what one force loop delivers.  Each is
a checked value (``PlantError`` names what was wrong), set on a ``core.plant.JointPlant`` at
construction or live (the hydraulic_plant node's ``disturbance.*`` and ``fault.*``
parameters).
"""

from dataclasses import dataclass
import math

from dualjoint_ros.core.errors import ConfigurationError
from dualjoint_ros.core.validation import at_least, finite_number, positive_number

__all__ = [
    'ACTUATOR_FAULT_MODES',
    'DISTURBANCE_KINDS',
    'ActuatorFault',
    'Disturbance',
    'PlantError',
    'SENSORS',
    'SENSOR_FAULT_MODES',
    'SensorFault',
]

DISTURBANCE_KINDS = ('none', 'constant', 'step', 'sine')
SENSORS = ('rho_1', 'rho_2', 'rho_1_dot', 'rho_2_dot', 'force_1', 'force_2')
SENSOR_FAULT_MODES = ('none', 'stuck', 'bias', 'noise', 'dropout', 'lag')
ACTUATOR_FAULT_MODES = ('none', 'stuck', 'zero', 'fraction')


class PlantError(ConfigurationError):
    """A plant parameter, input or fault setting violates its constraint."""


@dataclass(frozen=True, slots=True)
class Disturbance:
    """
    Disturbance torque w (N m) acting on the joint.

    The paper's w is an output disturbance added to the joint angle (Figure 3, eq. 15); the
    simulation applies it as a torque on the joint instead **[estimate]**, the physical
    counterpart of a load torque.  kinds: 'none'; 'constant' (magnitude at all times);
    'step' (magnitude from start_time on); 'sine' (magnitude sin(2 pi f (t - start_time))
    from start_time on, frequency_hz > 0).
    """

    kind: str = 'none'
    magnitude: float = 0.0
    start_time: float = 0.0
    frequency_hz: float = 0.0

    def __post_init__(self):
        """Check the kind and that every number is finite, start_time >= 0, f >= 0."""
        if self.kind not in DISTURBANCE_KINDS:
            raise PlantError(
                f'disturbance.kind must be one of {DISTURBANCE_KINDS}, got {self.kind!r}')
        finite_number('disturbance.magnitude', self.magnitude, PlantError)
        at_least('disturbance.start_time', self.start_time, 0.0, PlantError)
        at_least('disturbance.frequency_hz', self.frequency_hz, 0.0, PlantError,
                 strict=self.kind == 'sine')

    def torque(self, time):
        """Return the disturbance torque (N m) at time s."""
        kind = self.kind
        if kind == 'none':
            return 0.0
        if kind == 'constant':
            return self.magnitude
        if time < self.start_time:
            return 0.0
        if kind == 'step':
            return self.magnitude
        return self.magnitude * math.sin(
            2.0 * math.pi * self.frequency_hz * (time - self.start_time))


@dataclass(frozen=True, slots=True)
class SensorFault:
    """
    A sensor fault: mode in SENSOR_FAULT_MODES and magnitude in the sensor's unit.

    'stuck' holds the last valid reading; 'bias' adds magnitude (m, m/s or N); 'noise' adds
    Gaussian noise of std magnitude (>= 0); 'dropout' reads float('nan'); 'lag' passes the
    reading through a first-order lag of time constant magnitude (s, > 0).
    """

    mode: str = 'none'
    magnitude: float = 0.0

    def __post_init__(self):
        """Check the mode and the magnitude's constraint for that mode."""
        if self.mode not in SENSOR_FAULT_MODES:
            raise PlantError(
                f'sensor fault mode must be one of {SENSOR_FAULT_MODES}, got {self.mode!r}')
        if self.mode == 'noise':
            at_least('sensor fault magnitude (noise std)', self.magnitude, 0.0, PlantError)
        elif self.mode == 'lag':
            positive_number('sensor fault magnitude (lag time constant, s)', self.magnitude,
                            PlantError)
        else:
            finite_number('sensor fault magnitude', self.magnitude, PlantError)


@dataclass(frozen=True, slots=True)
class ActuatorFault:
    """
    An actuator fault: mode in ACTUATOR_FAULT_MODES and magnitude.

    'stuck' freezes the force at its value when the fault is set; 'zero' makes it collapse to
    zero at once (lost pressure); 'fraction' makes the loop reach only magnitude * command,
    with magnitude in [0, 1].
    """

    mode: str = 'none'
    magnitude: float = 0.0

    def __post_init__(self):
        """Check the mode and, for 'fraction', that magnitude lies in [0, 1]."""
        if self.mode not in ACTUATOR_FAULT_MODES:
            raise PlantError(
                f'actuator fault mode must be one of {ACTUATOR_FAULT_MODES}, '
                f'got {self.mode!r}')
        magnitude = finite_number('actuator fault magnitude', self.magnitude, PlantError)
        if self.mode == 'fraction' and not 0.0 <= magnitude <= 1.0:
            raise PlantError(
                f'actuator fault magnitude (fraction) must lie in [0, 1], got {magnitude!r}')
