"""
Simulated dual-actuator joint: inertia, friction, end stops, two force loops and sensors.

The joint obeys I gamma_ddot = J^T f + w - b gamma_dot - T_c tanh(gamma_dot / v_eps) + tau_stop
(eqs. 5-7 and 11 of the paper, with the friction and end stops of a real joint added), where
f holds the forces of two closed force loops from ``hydraulics`` whose piston velocities are
rho_dot_i = j_i gamma_dot.  Sensors return the actuator lengths, their rates and the actuator
forces with noise, quantisation and injectable faults.  Plain scalar Python, deterministic
given a seed.  The one deliberate NaN: a sensor in 'dropout' reads float('nan'), standing for
a missing reading; the true state in a PlantSample is always finite.
"""

from dataclasses import dataclass
import math
import random

from dualjoint_ros.core.geometry import Geometry
from dualjoint_ros.core.hydraulics import FORCE_MODELS, make_force_loop
from dualjoint_ros.core.plant_inputs import (
    ActuatorFault,
    Disturbance,
    PlantError,
    SENSOR_FAULT_MODES,
    SensorFault,
    SENSORS,
)
from dualjoint_ros.core.validation import at_least, finite_number, positive_number

__all__ = ['JointPlant', 'PlantSample']

_MAX_SUBSTEP_LIMIT = 1.0e-3
DEFAULT_MAX_SUBSTEP = 5.0e-4  # s, or less where the stability limit of the stops and friction is
_MODE_CODES = {mode: code for code, mode in enumerate(SENSOR_FAULT_MODES)}
_NONE, _STUCK, _BIAS, _NOISE, _DROPOUT, _LAG = range(len(SENSOR_FAULT_MODES))


def _check_seed(seed):
    """Return seed if it is an int or None (not a bool), else raise PlantError."""
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise PlantError(f'seed must be an int or None, got {seed!r}')
    return seed


@dataclass(frozen=True, slots=True)
class PlantSample:
    """True state and sensor readings at one instant (rad, rad/s, m, m/s, N)."""

    time: float
    gamma: float
    gamma_dot: float
    rho_1: float
    rho_2: float
    rho_1_dot: float
    rho_2_dot: float
    force_1: float
    force_2: float
    measured_rho_1: float
    measured_rho_2: float
    measured_rho_1_dot: float
    measured_rho_2_dot: float
    measured_force_1: float
    measured_force_2: float


class JointPlant:
    """
    Simulated joint with two hydraulic force loops, friction, end stops and sensors.

    Dynamics: I gamma_ddot = j_1 f_1 + j_2 f_2 + w(t) - b gamma_dot
    - T_c tanh(gamma_dot / v_eps) + tau_stop (eqs. 6, 7, 11).  Defaults: I = 0.71 kg m^2
    **[paper]**; b = 0.05 N m s/rad, T_c = 0.1 N m, v_eps = 0.01 rad/s **[estimate]**.
    Coulomb friction is smoothed by tanh, which never chatters; the price is a creep of
    v_eps atanh(tau / T_c) under a torque below T_c instead of true stiction.

    End stops **[estimate]**: default [-10 deg, psi + 10 deg], just beyond each actuator's
    dead centre (gamma = 0 and psi); modelled as a one-sided spring-damper (default
    2e4 N m/rad, 240 N m s/rad, about critical for 0.71 kg m^2) whose torque never pulls the
    joint into the stop.  At the attainable 41 N m it yields about 2 mrad.

    Valves centred (the safe state, ``advance(..., valves_centred=True)``): both force loops
    ``hold`` (hydraulics, "Valves centred"): the pistons are locked on their oil columns,
    stiffness k = 4 beta_e A^2 / V_t each, so the joint is held with a stiffness
    k (j_1^2 + j_2^2) (1057 N m/rad at 45 deg with the defaults) and creeps only by leakage
    under a sustained load.  The commands are ignored meanwhile; ``hold_angle`` and
    ``hold_time`` say where and when the hold began.  Zero force, by contrast, is an ordinary
    command: it leaves the joint free.

    Integration: velocity Verlet (second order) in substeps of at most ``max_substep``
    inside each ``advance`` period (default: 5e-4 s, or less where the end stops and the
    friction need it for stability: 0.5 sqrt(I / k_stop), 0.5 I / c_stop and
    0.5 I v_eps / T_c, e.g. 1.5e-4 s for I = 0.071 kg m^2).  In each substep: half a velocity step
    with the acceleration at its start, the angle step with that half-step velocity, the
    force loops over the substep with the piston velocities at its midpoint
    (rho_dot_i = j_i(gamma_mid) gamma_dot_half), then the other half velocity step with the
    acceleration from the new forces at its end.  The friction and end-stop damping read the
    half-step velocity; a disturbance torque enters with its value at the substep's midpoint
    (so a step on a substep boundary starts exactly there).  Force commands are held over the
    period (zero-order hold).  Against a reference run with 2.5e-5 s substeps, a 3 s
    closed-loop run (PID, the 0.3 rad sine at 0.5 Hz, 500 Hz) is off by at most 0.0055 mrad
    with 5e-4 s substeps (0.0026 mrad with 2.5e-4 s); the semi-implicit Euler scheme used
    before, at 1e-4 s, was off by 0.040 mrad and cost 2.3 times as much.

    Sensors, sampled at the end of each period: lengths rho_i with Gaussian noise (std
    1e-5 m) and quantisation (1e-6 m); rates rho_dot_i with noise 1e-3 m/s; forces with
    noise 0.5 N **[estimate]**.  The noise comes from ``random.Random(seed)``: one unit normal
    per sensor and sample whatever the faults, so injecting a fault in one sensor leaves the
    noise of the others unchanged; the 'noise' fault draws from a second generator seeded
    from the first.
    """

    def __init__(self, geometry=None, inertia=0.71, viscous_friction=0.05,
                 coulomb_friction=0.1, coulomb_velocity=0.01, end_stops=None,
                 stop_stiffness=2.0e4, stop_damping=240.0, force_model='valve_chamber',
                 force_loop_options=None, force_loop_factory=None, max_substep=None,
                 initial_angle=math.pi / 4.0, disturbance=None, length_noise_std=1.0e-5,
                 length_quantization=1.0e-6, velocity_noise_std=1.0e-3, force_noise_std=0.5,
                 seed=0):
        """
        Validate every parameter (SI units, angles in rad) and reset to initial_angle.

        ``force_loop_factory`` (a callable returning an object with ``advance``, ``reset``
        and ``force``, as in hydraulics) replaces ``force_model`` and ``force_loop_options``
        when given.
        """
        if geometry is None:
            geometry = Geometry()
        if not isinstance(geometry, Geometry):
            raise PlantError(f'geometry must be a Geometry, got {geometry!r}')
        self.geometry = geometry
        self.inertia = positive_number('inertia', inertia, PlantError)
        self.viscous_friction = at_least('viscous_friction', viscous_friction, 0.0, PlantError)
        self.coulomb_friction = at_least('coulomb_friction', coulomb_friction, 0.0, PlantError)
        self.coulomb_velocity = positive_number('coulomb_velocity', coulomb_velocity, PlantError)
        if end_stops is None:
            end_stops = (-math.radians(10.0), geometry.psi + math.radians(10.0))
        try:
            lower, upper = end_stops
        except (TypeError, ValueError):
            raise PlantError(
                f'end_stops must be a pair (lower, upper) in rad, got {end_stops!r}') from None
        lower = finite_number('end_stops lower', lower, PlantError)
        upper = finite_number('end_stops upper', upper, PlantError)
        if not lower < upper:
            raise PlantError(f'end_stops must satisfy lower < upper, got {end_stops!r}')
        self.end_stops = (lower, upper)
        self.stop_stiffness = positive_number('stop_stiffness', stop_stiffness, PlantError)
        self.stop_damping = at_least('stop_damping', stop_damping, 0.0, PlantError)
        stable = min(_MAX_SUBSTEP_LIMIT,
                     0.5 * math.sqrt(self.inertia / self.stop_stiffness),
                     0.5 * self.inertia / max(self.stop_damping, 1e-300),
                     0.5 * self.inertia * self.coulomb_velocity
                     / max(self.coulomb_friction, 1e-300))
        if max_substep is None:
            max_substep = min(DEFAULT_MAX_SUBSTEP, stable)
        self.max_substep = positive_number('max_substep', max_substep, PlantError)
        if self.max_substep > stable:
            raise PlantError(
                f'max_substep must be <= {stable:.3g} s for a stable integration of the '
                f'end stops and friction, got {max_substep!r}')
        self.length_noise_std = at_least('length_noise_std', length_noise_std, 0.0, PlantError)
        self.length_quantization = at_least(
            'length_quantization', length_quantization, 0.0, PlantError)
        self.velocity_noise_std = at_least(
            'velocity_noise_std', velocity_noise_std, 0.0, PlantError)
        self.force_noise_std = at_least('force_noise_std', force_noise_std, 0.0, PlantError)
        if force_loop_factory is None:
            if force_model not in FORCE_MODELS:
                raise PlantError(
                    f'force_model must be one of {FORCE_MODELS}, got {force_model!r}')
            options = dict(force_loop_options or {})

            def force_loop_factory():
                return make_force_loop(force_model, **options)
        elif not callable(force_loop_factory):
            raise PlantError(f'force_loop_factory must be callable, got {force_loop_factory!r}')
        else:
            force_model = None
        self.force_model = force_model
        self.force_loops = (force_loop_factory(), force_loop_factory())
        for loop in self.force_loops:
            if not all(hasattr(loop, name) for name in ('advance', 'reset', 'force')):
                raise PlantError('force_loop_factory must return objects with advance(), '
                                 f'reset() and force, got {loop!r}')
        self.set_disturbance(Disturbance() if disturbance is None else disturbance)
        self._seed = _check_seed(seed)
        self._noise_std = (self.length_noise_std, self.length_noise_std,
                           self.velocity_noise_std, self.velocity_noise_std,
                           self.force_noise_std, self.force_noise_std)
        self._quantization = (self.length_quantization, self.length_quantization,
                              0.0, 0.0, 0.0, 0.0)
        self.initial_angle = self._check_angle('initial_angle', initial_angle)
        self._reseed(seed)
        self.reset(self.initial_angle)

    # ----------------------------------------------------------------------------------------
    # State and configuration

    @property
    def time(self):
        """Return the simulated time (s) since the last reset."""
        return self._time

    @property
    def gamma(self):
        """Return the true joint angle (rad)."""
        return self._gamma

    @property
    def gamma_dot(self):
        """Return the true joint velocity (rad/s)."""
        return self._gamma_dot

    @property
    def valves_centred(self):
        """Return True while the plant holds (the last advance() had the valves centred)."""
        return self._hold_angle is not None

    @property
    def hold_angle(self):
        """Return the joint angle (rad) at which the present hold began, or None."""
        return self._hold_angle

    @property
    def hold_time(self):
        """Return the simulated time (s) at which the present hold began, or None."""
        return self._hold_time

    def hold_stiffness(self, gamma=None):
        """
        Return the held joint's stiffness sum k_i j_i^2 (N m/rad) at gamma (default: now).

        k_i is each loop's ``hold_stiffness`` (4 beta_e A^2 / V_t); None for loops without it.
        """
        stiffness = [getattr(loop, 'hold_stiffness', None) for loop in self.force_loops]
        if None in stiffness:
            return None
        j_1, j_2 = self.geometry.jacobian(self._gamma if gamma is None else gamma)
        return stiffness[0] * j_1 * j_1 + stiffness[1] * j_2 * j_2

    @property
    def last_sample(self):
        """Return the PlantSample of the last advance() or reset()."""
        return self._sample

    @property
    def disturbance(self):
        """Return the active Disturbance."""
        return self._disturbance

    def set_disturbance(self, disturbance):
        """Replace the disturbance torque (a Disturbance); its time is the plant's time."""
        if not isinstance(disturbance, Disturbance):
            raise PlantError(f'disturbance must be a Disturbance, got {disturbance!r}')
        self._disturbance = disturbance

    def sensor_fault(self, sensor):
        """Return the SensorFault of one sensor (a name in SENSORS)."""
        return self._sensor_faults[self._sensor_index(sensor)]

    def actuator_fault(self, actuator):
        """Return the ActuatorFault of actuator 1 or 2."""
        return self._actuator_faults[self._actuator_index(actuator)]

    def set_sensor_fault(self, sensor, mode, magnitude=0.0):
        """
        Inject (or clear, with mode 'none') a fault in one sensor from the next sample on.

        sensor: one of SENSORS; mode: one of SENSOR_FAULT_MODES; magnitude as in SensorFault.
        A 'stuck' or 'lag' fault starts from the last valid reading.
        """
        index = self._sensor_index(sensor)
        fault = SensorFault(mode, magnitude)
        self._sensor_faults[index] = fault
        self._sensor_modes[index] = _MODE_CODES[fault.mode]
        self._sensor_magnitudes[index] = float(fault.magnitude)
        self._sensor_memory[index] = self._last_valid[index]

    def set_actuator_fault(self, actuator, mode, magnitude=0.0):
        """
        Inject (or clear, with mode 'none') a fault in actuator 1 or 2.

        mode: one of ACTUATOR_FAULT_MODES; magnitude in [0, 1] for 'fraction'.  'stuck'
        freezes the force at its present value; 'zero' collapses it to zero and resets the
        loop, so that on recovery the force builds up again from zero.
        """
        index = self._actuator_index(actuator)
        fault = ActuatorFault(mode, magnitude)
        self._actuator_faults[index] = fault
        if fault.mode == 'stuck':
            self._frozen_force[index] = self._forces[index]
        elif fault.mode == 'zero':
            self._frozen_force[index] = 0.0
            self._forces[index] = 0.0
            self.force_loops[index].reset()

    def clear_faults(self):
        """Remove every sensor and actuator fault."""
        for sensor in SENSORS:
            self.set_sensor_fault(sensor, 'none')
        for actuator in (1, 2):
            self.set_actuator_fault(actuator, 'none')

    def reset(self, initial_angle=None, initial_velocity=0.0, seed=None):
        """
        Restart at rest forces, time 0, no faults, at initial_angle (rad, default the one given).

        initial_velocity in rad/s; a seed (int) restarts the noise generators, otherwise their
        streams continue.  Returns the PlantSample at time 0.
        """
        if initial_angle is None:
            initial_angle = self.initial_angle
        gamma = self._check_angle('initial_angle', initial_angle)
        gamma_dot = finite_number('initial_velocity', initial_velocity, PlantError)
        if _check_seed(seed) is not None:
            self._reseed(seed)
        for loop in self.force_loops:
            loop.reset()
        self._time = 0.0
        self._gamma = gamma
        self._gamma_dot = gamma_dot
        self._hold_angle = self._hold_time = None
        self._forces = [float(self.force_loops[0].force), float(self.force_loops[1].force)]
        self._frozen_force = [0.0, 0.0]
        self._actuator_faults = [ActuatorFault(), ActuatorFault()]
        self._sensor_faults = [SensorFault() for _ in SENSORS]
        self._sensor_modes = [_NONE] * len(SENSORS)
        self._sensor_magnitudes = [0.0] * len(SENSORS)
        self._sensor_memory = [0.0] * len(SENSORS)
        self._last_valid = [0.0] * len(SENSORS)
        self._sample = self._measure(0.0)
        return self._sample

    # ----------------------------------------------------------------------------------------
    # Simulation

    def advance(self, force_command_1, force_command_2, period, valves_centred=False):
        """
        Hold the force commands (N) for period s (> 0) and return the PlantSample at its end.

        The period is split into ceil(period / max_substep) equal substeps.  With
        ``valves_centred`` the commands are ignored and both force loops hold (class
        docstring); a hold begun in an earlier call goes on, one begun now starts at the
        present angle.
        """
        command_1 = finite_number('force_command_1', force_command_1, PlantError)
        command_2 = finite_number('force_command_2', force_command_2, PlantError)
        period = positive_number('period', period, PlantError)
        count = max(int(math.ceil(period / self.max_substep - 1e-9)), 1)
        h = period / count
        if valves_centred is not True and valves_centred is not False:
            raise PlantError(f'valves_centred must be True or False, got {valves_centred!r}')

        fault_1, fault_2 = self._actuator_faults
        active_1 = fault_1.mode in ('none', 'fraction')
        active_2 = fault_2.mode in ('none', 'fraction')
        if fault_1.mode == 'fraction':
            command_1 *= fault_1.magnitude
        if fault_2.mode == 'fraction':
            command_2 *= fault_2.magnitude
        force_1, force_2 = self._frozen_force
        if active_1:
            force_1 = self._forces[0]
        if active_2:
            force_2 = self._forces[1]
        if valves_centred:
            if self._hold_angle is None:
                self._hold_angle, self._hold_time = self._gamma, self._time
        else:
            self._hold_angle = self._hold_time = None
        # The inputs are checked above, once for the period: the substeps use the loops'
        # unchecked advance (step, or hold with the valves centred).
        advance_1, advance_2 = self.force_loops[0].advance, self.force_loops[1].advance

        geometry = self.geometry
        psi, r = geometry.psi, geometry.r
        lam = r + geometry.k
        base = lam * lam + r * r
        two_lr = 2.0 * lam * r
        lr = lam * r
        inv_inertia = 1.0 / self.inertia
        viscous = self.viscous_friction
        coulomb = self.coulomb_friction
        inv_v_eps = 1.0 / self.coulomb_velocity
        lower, upper = self.end_stops
        stiffness, damping = self.stop_stiffness, self.stop_damping
        disturbance = self._disturbance
        disturbed = disturbance.kind != 'none'
        sin, cos, sqrt, tanh = math.sin, math.cos, math.sqrt, math.tanh

        def moment_arms(angle):
            """Return (j_1, j_2) (m/rad) at angle (eqs. 5, 7; Geometry.jacobian, unchecked)."""
            return (lr * sin(angle) / sqrt(base - two_lr * cos(angle)),
                    -lr * sin(psi - angle) / sqrt(base - two_lr * cos(psi - angle)))

        def acceleration(gamma, gamma_dot, force_1, force_2):
            """Return gamma'' (rad/s^2) from the actuators' J^T f, friction and end stops."""
            j_1, j_2 = moment_arms(gamma)
            torque = j_1 * force_1 + j_2 * force_2 - viscous * gamma_dot
            if coulomb:
                torque -= coulomb * tanh(gamma_dot * inv_v_eps)
            if gamma > upper:
                stop = -stiffness * (gamma - upper) - damping * gamma_dot
                if stop < 0.0:
                    torque += stop
            elif gamma < lower:
                stop = stiffness * (lower - gamma) - damping * gamma_dot
                if stop > 0.0:
                    torque += stop
            return torque * inv_inertia

        gamma, gamma_dot, start = self._gamma, self._gamma_dot, self._time
        accel = acceleration(gamma, gamma_dot, force_1, force_2)
        half_h = 0.5 * h
        push = 0.0
        for index in range(count):
            # velocity Verlet: half a kick, the drift; the force loops over the substep with
            # the piston velocities at its midpoint; the other half kick with the new forces.
            # The disturbance kicks with its torque at the substep's midpoint.
            if disturbed:
                push = half_h * disturbance.torque(start + (index + 0.5) * h) * inv_inertia
            half = gamma_dot + half_h * accel + push
            middle = gamma + half_h * half
            gamma += h * half
            j_1, j_2 = moment_arms(middle)
            if active_1:
                force_1 = advance_1(command_1, j_1 * half, h, valves_centred)
            if active_2:
                force_2 = advance_2(command_2, j_2 * half, h, valves_centred)
            accel = acceleration(gamma, half, force_1, force_2)
            gamma_dot = half + half_h * accel + push

        self._gamma, self._gamma_dot = gamma, gamma_dot
        self._time = start + period
        self._forces[0], self._forces[1] = float(force_1), float(force_2)
        self._sample = self._measure(period)
        return self._sample

    # ----------------------------------------------------------------------------------------
    # Helpers

    def _check_angle(self, name, angle):
        """Return a finite angle inside the end stops or raise PlantError."""
        angle = finite_number(name, angle, PlantError)
        lower, upper = self.end_stops
        if not lower <= angle <= upper:
            raise PlantError(
                f'{name} must lie within the end stops [{lower:.4g}, {upper:.4g}] rad, '
                f'got {angle!r}')
        return angle

    @staticmethod
    def _sensor_index(sensor):
        """Return the index of a sensor name or raise PlantError."""
        try:
            return SENSORS.index(sensor)
        except ValueError:
            raise PlantError(f'sensor must be one of {SENSORS}, got {sensor!r}') from None

    @staticmethod
    def _actuator_index(actuator):
        """Return 0 or 1 for actuator 1 or 2 or raise PlantError."""
        if isinstance(actuator, bool) or actuator not in (1, 2):
            raise PlantError(f'actuator must be one of (1, 2), got {actuator!r}')
        return int(actuator) - 1

    def _reseed(self, seed):
        """Restart the sensor-noise generator and the fault-noise generator."""
        self._rng = random.Random(seed)
        self._fault_rng = random.Random(self._rng.getrandbits(64))

    def _measure(self, period):
        """Read every sensor at the present state and return a PlantSample."""
        geometry = self.geometry
        gamma, gamma_dot = self._gamma, self._gamma_dot
        rho_1, rho_2 = geometry.lengths(gamma)
        j_1, j_2 = geometry.jacobian(gamma)
        force_1, force_2 = self._forces
        true = (rho_1, rho_2, j_1 * gamma_dot, j_2 * gamma_dot, force_1, force_2)
        gauss = self._rng.gauss
        modes, magnitudes = self._sensor_modes, self._sensor_magnitudes
        memory, last_valid = self._sensor_memory, self._last_valid
        readings = [0.0] * len(SENSORS)
        for index, value in enumerate(true):
            value += self._noise_std[index] * gauss(0.0, 1.0)
            mode = modes[index]
            if mode == _BIAS:
                value += magnitudes[index]
            elif mode == _NOISE:
                value += magnitudes[index] * self._fault_rng.gauss(0.0, 1.0)
            elif mode == _LAG:
                alpha = -math.expm1(-period / magnitudes[index])
                memory[index] += alpha * (value - memory[index])
                value = memory[index]
            step = self._quantization[index]
            if step > 0.0:
                value = round(value / step) * step
            if mode == _STUCK:
                value = memory[index]
            elif mode == _DROPOUT:
                readings[index] = math.nan
                continue
            readings[index] = value
            last_valid[index] = value
        return PlantSample(self._time, gamma, gamma_dot, rho_1, rho_2, true[2], true[3],
                           force_1, force_2, *readings)
