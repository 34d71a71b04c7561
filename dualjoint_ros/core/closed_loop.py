"""
In-process closed-loop simulation: the stages the nodes chain, sample for sample.

``simulate`` runs, in one process and without ROS, exactly what the five nodes do in a lockstep
run (``config/lockstep.yaml``), in the same order and with the same timing, with the nodes'
own per-sample stages (``loop_stages``: FusionStage, ControlStage, AllocationStage):

1. hydraulic_plant: ``JointPlant`` starts at rest at ``initial_angle`` and first advances one
   period with no command (its watchdog centres the valves until a command arrives: the
   plant's hold, ``advance(..., valves_centred=True)``), so the first sample the loop sees is
   stamped t_1 = period;
2. sensor_fusion: ``SensorFaultMonitor.update`` turns the measured lengths (and, for its
   fault isolation, rates) of sample k into gamma (eqs. 3-4), the velocity is the
   least-squares solution of eq. (5) from the measured length rates (``fused_velocity``:
   the node's choice, with its single-sensor fallbacks);
3. joint_controller: ``AppliedTorqueMonitor.update`` compares the torque J^T f of the
   measured forces with the last torque command (the integral is held while it is not
   applied), then ``JointController.step`` with the reference sampled at t_k (the
   reference generator's preview is exact at every stamp) and dt from the stamps (the
   nominal period for the first sample);
4. force_allocator: ``ActuatorHealthMonitor.update`` compares the forces measured at t_k
   with the commands held over [t_k-1, t_k] (fault auto-detection, latched), then
   ``allocate`` (eqs. 6, 8-10) splits the torque with the Jacobian at the same sample's fused
   gamma, or ``allocate_with_failures`` puts it all on the healthy actuator when one has failed
   (declared by ``failed_actuator`` or detected; both failed: no force, valves centred);
5. hydraulic_plant: the commands, clamped to +-force_limit, are held over [t_k, t_k+1]
   (``JointPlant.advance(period)``): one sample of transport delay, as in lockstep, where the
   plant takes its next step when the answer to its latest sample arrives.  A sample the
   fusion cannot answer (both sensors faulty) gets no command: the plant's watchdog centres
   the valves, so the next period is simulated holding (not at zero force).

Stamps are integer nanoseconds, k * round(period * 1e9), converted as the nodes convert them,
so the result is deterministic and, with the same seed and parameters, follows the lockstep
ROS run sample for sample (test_closed_loop.py checks it against a recorded run).

A divergent run (an unstable loop) never raises and never produces NaN: it stops at the first
sample whose true angle is outside the end stops or whose |tracking error| exceeds
``error_bound``, and is flagged (``ClosedLoopRun.diverged``, ``divergence_reason``).
Per-sample code is plain scalar Python.
"""

from dataclasses import dataclass, field
import math

from dualjoint_ros.core.actuator_health import ActuatorHealthMonitor
from dualjoint_ros.core.allocation import allocate
from dualjoint_ros.core.control_law import (
    AppliedTorqueMonitor,
    DEFAULT_OMEGA_A,
    DEFAULT_PD_POLE,
    DEFAULT_PID_POLE,
    JointController,
)
from dualjoint_ros.core.errors import ConfigurationError
from dualjoint_ros.core.geometry import Geometry
from dualjoint_ros.core.loop_stages import (
    AllocationSettings,
    AllocationStage,
    ControlStage,
    FAILED_ACTUATOR_CHOICES,
    FusionStage,
)
from dualjoint_ros.core.metrics import rms, tracking_summary
from dualjoint_ros.core.plant import JointPlant
from dualjoint_ros.core.sensing import (
    DEFAULT_VELOCITY_CUTOFF_HZ,
    DEFAULT_VELOCITY_METHOD,
    FilteredDifference,
    SensorFaultMonitor,
    VELOCITY_METHODS,
)
from dualjoint_ros.core.signals import ActuatorReading, ReferencePoint
from dualjoint_ros.core.validation import positive_number

__all__ = [
    'ClosedLoopError',
    'ClosedLoopRun',
    'DEFAULT_ERROR_BOUND',
    'simulate',
]

DEFAULT_ERROR_BOUND = 1.0
"""|gamma_des - gamma| (rad) beyond which a run counts as divergent and stops."""

"""m/rad: below it one actuator's rate says nothing about gamma_dot (as sensor_fusion)."""

# Plant settings simulate() sets itself; plant_options must not repeat them.
_OWN_PLANT_SETTINGS = ('geometry', 'inertia', 'initial_angle', 'seed')


class ClosedLoopError(ConfigurationError):
    """A closed-loop simulation setting violates its constraint."""


@dataclass
class ClosedLoopRun:
    """
    One closed-loop run as plain lists, one entry per sample t_k = k period (k >= 1).

    ``gamma`` and ``gamma_dot`` are the true state at t_k, ``gamma_measured`` and
    ``gamma_dot_measured`` what the fusion gave the controller (None where it could not
    answer: both sensors faulty), ``error`` = gamma_des - gamma (true, as the monitor and the
    lockstep test measure it), ``torque_command`` the controller's saturated torque (N m) and
    ``torque_saturated`` its flag, ``force_1``/``force_2`` the allocated commands (N) applied
    over [t_k, t_k+1] and ``force_saturated`` the allocator's flag.  ``actuator_failures``
    lists (t, actuator, reason) for each actuator the health monitor declared failed.
    ``diverged`` is True when the run stopped early; ``divergence_reason`` says why.
    """

    period: float
    force_limit: float
    settings: dict = field(default_factory=dict)
    time: list = field(default_factory=list)
    gamma_des: list = field(default_factory=list)
    gamma: list = field(default_factory=list)
    gamma_dot: list = field(default_factory=list)
    gamma_measured: list = field(default_factory=list)
    gamma_dot_measured: list = field(default_factory=list)
    error: list = field(default_factory=list)
    torque_command: list = field(default_factory=list)
    torque_saturated: list = field(default_factory=list)
    force_1: list = field(default_factory=list)
    force_2: list = field(default_factory=list)
    force_saturated: list = field(default_factory=list)
    fusion_errors: int = 0
    actuator_failures: list = field(default_factory=list)
    diverged: bool = False
    divergence_reason: str = ''

    def __len__(self):
        """Return the number of samples recorded."""
        return len(self.time)

    @property
    def end_time(self):
        """Return the time (s) of the last recorded sample (0 with none)."""
        return self.time[-1] if self.time else 0.0

    def _window(self, start_time, end_time):
        """Return the sample indices with start_time <= t <= end_time."""
        return [i for i, t in enumerate(self.time) if start_time <= t <= end_time]

    def rms_error(self, start_time=0.0, end_time=math.inf):
        """Return the RMS tracking error (rad) over start_time <= t <= end_time (0 if empty)."""
        return rms([self.error[i] for i in self._window(start_time, end_time)])

    def summary(self, start_time=0.0, end_time=math.inf, settle_band=0.01):
        """
        Return ``metrics.tracking_summary`` over the window plus the run's own figures.

        Adds 'torque_saturation_time_s' (time the controller's torque was limited),
        'force_saturation_time_s' (time the allocator had to change its mode's solution),
        'fusion_errors', 'diverged' and 'end_time_s'.  Raises MetricsError for an empty window.
        """
        indices = self._window(start_time, end_time)
        summary = tracking_summary(
            [self.time[i] for i in indices], [self.error[i] for i in indices],
            [self.force_1[i] for i in indices], [self.force_2[i] for i in indices],
            self.force_limit, settle_band)
        summary['torque_saturation_time_s'] = self.period * sum(
            self.torque_saturated[i] for i in indices)
        summary['force_saturation_time_s'] = self.period * sum(
            self.force_saturated[i] for i in indices)
        summary['fusion_errors'] = self.fusion_errors
        summary['diverged'] = self.diverged
        summary['end_time_s'] = self.end_time
        return summary


def _plant(geometry, inertia, initial_angle, seed, force_limit, plant_options):
    """Return the JointPlant of a run, as hydraulic_plant builds it."""
    options = dict(plant_options or {})
    clash = [name for name in _OWN_PLANT_SETTINGS if name in options]
    if clash:
        raise ClosedLoopError(
            f'plant_options must not set {", ".join(clash)}: they are arguments of simulate()')
    loop_options = dict(options.pop('force_loop_options', None) or {})
    loop_options.setdefault('force_limit', force_limit)
    return JointPlant(geometry=geometry, inertia=inertia, initial_angle=initial_angle,
                      seed=seed, force_loop_options=loop_options, **options)


def simulate(reference, duration, *, period=0.002, inertia=0.71, inertia_estimate=0.71,
             controller_type='pid', pd_pole=DEFAULT_PD_POLE, pid_pole=DEFAULT_PID_POLE,
             omega_a=DEFAULT_OMEGA_A, acceleration_feedforward=True, torque_limit=40.0,
             mode='two_norm', force_limit=510.0, blend_weight=0.5, preload_force=0.0,
             geometry=None, seed=1, initial_angle=None, velocity_method=DEFAULT_VELOCITY_METHOD,
             velocity_cutoff_hz=DEFAULT_VELOCITY_CUTOFF_HZ, failed_actuator='none',
             fault_auto_detect=True, health_options=None, plant_options=None,
             error_bound=DEFAULT_ERROR_BOUND, anti_windup_tolerance=2.0, mixsyn_options=None):
    """
    Run the closed loop for ``duration`` s and return the ClosedLoopRun.

    reference: an object with sample(t) -> (position rad, velocity rad/s, acceleration
    rad/s^2), e.g. ReferenceProfile or DemoSequence, sampled at the stamps t_k.  The keyword
    arguments are the node parameters of config/dualjoint.yaml: ``inertia`` is the true load
    I (plant), the controller settings are JointController's, the allocation settings
    allocate()'s, ``force_limit`` (N) also bounds the plant's force loops and its held
    command, ``seed`` the sensor noise; failed_actuator and fault_auto_detect as the
    allocator's parameters, health_options further ActuatorHealthMonitor keywords (default:
    the allocator's 25 N, 0.3, 25 samples).  initial_angle (rad) defaults to the reference's
    position at t = 0.  plant_options: further JointPlant keywords (friction, disturbance,
    force_model, max_substep, noise...).  Samples t_k = k period for k = 1 .. floor(duration /
    period); see the module docstring for the order and the divergence rule (error_bound in
    rad).  Settings are validated by the core objects, whose typed ValueErrors name the bad
    one; ClosedLoopError for simulate's own arguments.  mixsyn_options: the mixsyn_* weight
    settings of JointController (controller_type 'mixsyn'; defaults MIXSYN_DEFAULTS).
    """
    sample_reference = getattr(reference, 'sample', None)
    if not callable(sample_reference):
        raise ClosedLoopError(
            f'reference must have a sample(t) method, got {type(reference).__name__}')
    duration = positive_number('duration', duration, ClosedLoopError, ' s')
    period = positive_number('period', period, ClosedLoopError, ' s')
    error_bound = positive_number('error_bound', error_bound, ClosedLoopError, ' rad')
    period_ns = int(round(period * 1e9))
    if period_ns < 1:
        raise ClosedLoopError(f'period must be >= 1e-9 s, got {period!r}')
    if velocity_method not in VELOCITY_METHODS:
        raise ClosedLoopError(
            f'velocity_method must be one of {VELOCITY_METHODS}, got {velocity_method!r}')
    if failed_actuator not in FAILED_ACTUATOR_CHOICES:
        raise ClosedLoopError(f'failed_actuator must be one of {FAILED_ACTUATOR_CHOICES}, '
                              f'got {failed_actuator!r}')
    if not isinstance(fault_auto_detect, bool):
        raise ClosedLoopError(f'fault_auto_detect must be True or False, got '
                              f'{fault_auto_detect!r}')
    if geometry is None:
        geometry = Geometry()
    if not isinstance(geometry, Geometry):
        raise ClosedLoopError(f'geometry must be a Geometry, got {geometry!r}')
    if initial_angle is None:
        initial_angle = sample_reference(0.0)[0]
    controller = JointController(
        controller_type=controller_type, inertia_estimate=inertia_estimate, pd_pole=pd_pole,
        pid_pole=pid_pole, omega_a=omega_a, acceleration_feedforward=acceleration_feedforward,
        torque_limit=torque_limit, sample_period=period, **dict(mixsyn_options or {}))
    control = ControlStage(controller, AppliedTorqueMonitor(anti_windup_tolerance), period)
    j_mid = geometry.jacobian(0.5 * geometry.psi)
    allocate(j_mid[0], j_mid[1], 0.5 * geometry.psi, 0.0, mode, force_limit, blend_weight,
             preload_force)  # validates the allocation settings, as force_allocator does
    allocation = AllocationStage(
        geometry, ActuatorHealthMonitor(**dict(health_options or {})),
        AllocationSettings(mode, force_limit, blend_weight, preload_force,
                           FAILED_ACTUATOR_CHOICES.index(failed_actuator) - 1,
                           fault_auto_detect))
    fusion = FusionStage(geometry, SensorFaultMonitor(), FilteredDifference(velocity_cutoff_hz),
                         velocity_method)
    plant = _plant(geometry, inertia, initial_angle, seed, force_limit, plant_options)
    lower, upper = plant.end_stops
    settings = {
        'period': period, 'inertia': float(inertia), 'inertia_estimate': float(inertia_estimate),
        'controller_type': controller_type, 'mode': mode, 'force_limit': float(force_limit),
        'seed': seed, 'initial_angle': float(initial_angle), 'velocity_method': velocity_method,
        'failed_actuator': failed_actuator, 'fault_auto_detect': fault_auto_detect,
    }
    run = ClosedLoopRun(period=period, force_limit=float(force_limit), settings=settings)

    count = int(math.floor(duration / period + 1e-9))
    advance, detected = plant.advance, allocation.health.failed
    limit = float(force_limit)
    sample = advance(0.0, 0.0, period, True)  # the first period: no command, valves centred
    for k in range(1, count + 1):
        stamp = k * period_ns
        t = stamp * 1e-9
        gamma_des, gamma_dot_des, gamma_ddot_des = sample_reference(t)
        gamma_true = sample.gamma
        error = gamma_des - gamma_true
        reading = ActuatorReading(sample.measured_rho_1, sample.measured_rho_2,
                                  sample.measured_rho_1_dot, sample.measured_rho_2_dot,
                                  sample.measured_force_1, sample.measured_force_2)
        # force_allocator, on actuators/state: measured forces against the commands
        if k > 1:
            was = tuple(detected)
            allocation.measure((reading.force_1, reading.force_2), period_ns * 1e-9)
            run.actuator_failures += [(t, f'actuator_{index + 1}',
                                       allocation.health.reasons[index])
                                      for index in (0, 1) if detected[index] and not was[index]]
        # sensor_fusion
        joint = fusion.step(stamp, reading)
        if joint is None:  # no joint/state: the plant's watchdog centres the valves
            centred = True
            run.fusion_errors += 1
            gamma_m = gamma_dot_m = None
            torque, torque_saturated = 0.0, False
            force_1 = force_2 = 0.0
            force_saturated = False
        else:
            gamma_m, gamma_dot_m = joint.gamma, joint.gamma_dot
            # joint_controller
            output = control.step(
                stamp, ReferencePoint(gamma_des, gamma_dot_des, gamma_ddot_des), joint)
            torque, torque_saturated = output.torque, output.saturated
            # force_allocator, on the effort command (None: both failed, valves centred)
            command = allocation.step(torque, gamma_m)
            centred = command is None
            sent_1, sent_2 = allocation.sent
            force_saturated = allocation.saturated
            # hydraulic_plant: the command it holds, within its force limit
            force_1 = -limit if sent_1 < -limit else min(sent_1, limit)
            force_2 = -limit if sent_2 < -limit else min(sent_2, limit)
        run.time.append(t)
        run.gamma_des.append(gamma_des)
        run.gamma.append(gamma_true)
        run.gamma_dot.append(sample.gamma_dot)
        run.gamma_measured.append(gamma_m)
        run.gamma_dot_measured.append(gamma_dot_m)
        run.error.append(error)
        run.torque_command.append(torque)
        run.torque_saturated.append(torque_saturated)
        run.force_1.append(force_1)
        run.force_2.append(force_2)
        run.force_saturated.append(force_saturated)
        reason = _divergence(t, gamma_true, sample.gamma_dot, error, lower, upper, error_bound)
        if reason:
            run.diverged = True
            run.divergence_reason = reason
            break
        if k < count:
            # hydraulic_plant: hold the answer to sample k over [t_k, t_k+1]
            sample = advance(force_1, force_2, period, centred)
    return run


def _divergence(t, gamma, gamma_dot, error, lower, upper, error_bound):
    """Return why sample t counts as divergent, or '' if it does not."""
    if not (math.isfinite(gamma) and math.isfinite(gamma_dot)):
        return f'non-finite joint state at t = {t:.3f} s'
    if not lower <= gamma <= upper:
        return (f'joint angle {gamma:.4f} rad left the end stops [{lower:.4f}, {upper:.4f}] '
                f'rad at t = {t:.3f} s')
    if abs(error) > error_bound:
        return (f'tracking error {error:.4f} rad exceeded the bound {error_bound:g} rad at '
                f't = {t:.3f} s')
    return ''
