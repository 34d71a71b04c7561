"""
hydraulic_plant node: the simulated joint, its load and two force-controlled hydraulic actuators.

Every 1 / ``rate_hz`` s it publishes the sensor readings on actuators/state and the truth on
joint/true_state (only while something subscribes to it), both stamped with the sample time;
between samples the simulation runs with the latest force command held. A force command
answers the sample whose stamp it carries: the plant counts deadline hits (answered before the
next sample) and the sensor-to-actuation latency; an
answer to the previous sample, after the next one was sent, stays a miss but its latency counts
too (core.metrics.LoopTiming). With ``lockstep`` the plant instead owns simulated time: it
publishes /clock and takes the next step as soon as the force command answering its latest
sample arrives, so the loop runs as fast as the machine allows and repeats sample for sample.
Safe state: valves centred, the plant's hold (core.plant, ``valves_centred``): the spools go
to null, the pistons are locked on their oil columns and the joint stops near where it was,
creeping only by leakage.  Entered when the force command is a safe output from the allocator
(header.frame_id ``safe_output``: obeyed, WARN, and it answers no sample) or when the force
commands go stale (input watchdog: none for ``input_timeout``, ERROR), until an ordinary
command arrives.  Zero force unmarked is an ordinary command (it leaves the joint free).
While holding, joint/true_state is marked (header.frame_id ``valves_centred``) and
/diagnostics says why, where the hold began and how far the joint is from there.

How the simulation is stepped in each mode, real time or lockstep: nodes/plant_stepping.py.
"""

from collections import deque
import math
import random

from sensor_msgs.msg import JointState

from dualjoint_ros.core.hydraulics import FORCE_MODELS
from dualjoint_ros.core.metrics import LoopTiming
from dualjoint_ros.core.parameters import Param, ParameterError
from dualjoint_ros.core.plant import JointPlant
from dualjoint_ros.core.plant_inputs import (
    ACTUATOR_FAULT_MODES,
    ActuatorFault,
    Disturbance,
    DISTURBANCE_KINDS,
    SENSOR_FAULT_MODES,
    SensorFault,
)
from dualjoint_ros.core.signals import ActuatorReading, JointReading
from dualjoint_ros.nodes.base import DualJointNode
from dualjoint_ros.nodes.matched_count import MatchedCount
from dualjoint_ros.nodes.node_parameters import geometry_from, GEOMETRY_PARAMS, INPUT_TIMEOUT
from dualjoint_ros.nodes.plant_stepping import LockstepStepping, RealTimeStepping
from dualjoint_ros.nodes.process import run
from dualjoint_ros.nodes.qos import LOCKSTEP_SAMPLE_QOS, SAMPLE_QOS
from msg_adapters import (
    actuator_reading_to_msg,
    force_command_from_msg,
    is_safe_output,
    joint_reading_to_msg,
    SAFE_OUTPUT,
    stamp_to_ns,
)

FAULT_PARAMS = tuple(
    param for index in (1, 2) for param in (
        Param(f'fault.sensor_{index}.mode', 'none',
              f'Fault injected in the length sensor of actuator {index}',
              choices=SENSOR_FAULT_MODES),
        Param(f'fault.sensor_{index}.magnitude', 0.0,
              'bias (m), extra noise std (m) or lag time constant (s) of that fault', '',
              low=-1.0, high=10.0),
        Param(f'fault.actuator_{index}.mode', 'none',
              f'Fault injected in actuator {index}: force stuck, collapsing to zero, or '
              'reaching only a fraction of its command', choices=ACTUATOR_FAULT_MODES),
        Param(f'fault.actuator_{index}.magnitude', 0.0,
              'Fraction of the command reached, for the fraction fault', '', low=0.0, high=1.0),
    ))

# Plant parameters applied live to the running simulation, which keeps its state.
LIVE_PLANT = ('inertia', 'viscous_friction', 'coulomb_friction')


def _plant(params):
    """Return a JointPlant built from the parameters (PlantError if it refuses them)."""
    return JointPlant(
        geometry=geometry_from(params), inertia=params['inertia'],
        viscous_friction=params['viscous_friction'],
        coulomb_friction=params['coulomb_friction'], force_model=params['force_model'],
        force_loop_options={'force_limit': params['force_limit']},
        initial_angle=params['initial_angle'], disturbance=_disturbance(params),
        length_noise_std=params['sensor.length_noise'],
        length_quantization=params['sensor.length_quantization'],
        velocity_noise_std=params['sensor.velocity_noise'],
        force_noise_std=params['sensor.force_noise'], seed=params['seed'])


def _disturbance(params):
    return Disturbance(
        params['disturbance.kind'], params['disturbance.magnitude'],
        params['disturbance.start_time'], params['disturbance.frequency_hz'])


class HydraulicPlantNode(DualJointNode):
    """Simulate the joint at a fixed rate and serve its sensors like hardware."""

    NODE_NAME = 'hydraulic_plant'
    INACTIVE_OUTPUT = 'valves centred (the hold), simulation paused, no samples'
    PARAMS = GEOMETRY_PARAMS + (
        Param('rate_hz', 500.0, 'Sample rate of the plant, the rate of the whole loop', 'Hz',
              low=10.0, high=5000.0, read_only=True),
        Param('inertia', 0.71, 'True load inertia I [paper] (from 0.05: a lighter load needs '
              'simulation substeps below 0.1 ms for its end stops and friction)', 'kg m^2',
              low=0.05, high=100.0),
        Param('viscous_friction', 0.05, 'Viscous friction b [estimate]', 'N m s/rad',
              low=0.0, high=1000.0),
        Param('coulomb_friction', 0.1, 'Coulomb friction T_c (tanh-smoothed) [estimate] (to 30: '
              'stronger friction on the default load needs substeps below 0.1 ms)', 'N m',
              low=0.0, high=30.0),
        Param('force_model', 'valve_chamber', 'Actuator force loop: valve and chamber '
              '(Merritt) model, or a rate-limited first-order lag [estimate]',
              choices=FORCE_MODELS, read_only=True),
        Param('refuse_force_above', 1000.0, 'A force command beyond this is refused as '
              'implausible, not saturated: twice the default force_limit (510 N) and above the '
              'stall force A P_s (800 N), so no allocator setting of this system asks for it; '
              'commands between force_limit and this are saturated', 'N', low=1.0, high=1e7),
        Param('force_limit', 510.0, 'Force saturation of each actuator [paper]', 'N',
              low=1.0, high=100000.0, read_only=True),
        Param('sensor.length_noise', 1e-5, 'Std of the length sensor noise', 'm',
              low=0.0, high=0.01, read_only=True),
        Param('sensor.length_quantization', 1e-6, 'Length sensor resolution', 'm',
              low=0.0, high=0.001, read_only=True),
        Param('sensor.velocity_noise', 1e-3, 'Std of the actuator rate sensor noise', 'm/s',
              low=0.0, high=1.0, read_only=True),
        Param('sensor.force_noise', 0.5, 'Std of the force sensor noise', 'N',
              low=0.0, high=1000.0, read_only=True),
        Param('disturbance.kind', 'none', 'Disturbance torque w on the joint',
              choices=DISTURBANCE_KINDS),
        Param('disturbance.magnitude', 0.0, 'Disturbance torque magnitude', 'N m',
              low=-1000.0, high=1000.0),
        Param('disturbance.frequency_hz', 1.0, 'Frequency of the sine disturbance', 'Hz',
              low=0.0, high=1000.0),
        Param('disturbance.start_time', 0.0, 'Simulated time at which a step or sine '
              'disturbance starts', 's', low=0.0, high=1e6),
        Param('initial_angle', 0.785, 'Joint angle at start, within the end stops '
              '(-10 deg, geometry.psi + 10 deg; the range shown is for the default psi)', 'rad',
              low=-0.17, high=1.74, read_only=True),
        Param('seed', 1, 'Seed of the sensor noise', low=0, high=2**31 - 1, read_only=True),
        Param('link.drop_fraction', 0.0, 'Injected link fault: fraction of incoming force '
              'commands lost', low=0.0, high=1.0),
        Param('link.delay', 0.0, 'Injected link fault: delay added to every incoming force '
              'command (real-time mode only)', 's', low=0.0, high=10.0),
        Param('lockstep', False, 'Simulated time: publish /clock and advance one period only '
              'when the force command answering the latest sample has arrived (other nodes '
              'then need use_sim_time)', read_only=True),
        Param('lockstep_timeout', 5.0, 'Lockstep: wall time to wait for a force command '
              'before advancing without it (counted and reported)', 's', low=0.01, high=600.0),
        Param('lockstep_real_time_factor', 0.0, 'Lockstep: at most this many simulated seconds '
              'per wall second (0: as fast as the loop answers)', low=0.0, high=1000.0),
        INPUT_TIMEOUT,
    ) + FAULT_PARAMS

    def build(self, params):
        """Return the plant, its disturbance and faults checked (the core names errors)."""
        for index in (1, 2):
            SensorFault(params[f'fault.sensor_{index}.mode'],
                        params[f'fault.sensor_{index}.magnitude'])
            ActuatorFault(params[f'fault.actuator_{index}.mode'],
                          params[f'fault.actuator_{index}.magnitude'])
        self.check_sim_time(params, self.sim_time)
        return _plant(params)

    def check_sim_time(self, params, sim_time):
        """Refuse use_sim_time on a lockstep plant, at start and live alike."""
        if params['lockstep'] and sim_time:
            raise ParameterError('lockstep: the plant publishes /clock itself; run it '
                                 'without use_sim_time (only the other nodes use it)')

    def configure_node(self, built):
        """Take the plant, then the publishers, the input and the stepping."""
        self.plant = built
        self._apply_faults()
        self.period = 1.0 / self.params['rate_hz']
        self.command = (0.0, 0.0)
        self.command_safe = False  # the last command was a safe output: valves centred
        self.command_input = self.make_watchdog()
        self.period_ns = int(round(self.period * 1e9))
        self.timing = LoopTiming()
        self.link_random = random.Random(self.params['seed'])
        self.link_dropped = 0
        self.delayed = deque()
        self.lockstep = self.params['lockstep']
        sample_qos = LOCKSTEP_SAMPLE_QOS if self.lockstep else SAMPLE_QOS
        self.state_publisher = self.create_lifecycle_publisher(
            JointState, 'actuators/state', sample_qos)
        self.truth_publisher = self.create_lifecycle_publisher(
            JointState, 'joint/true_state', sample_qos)
        self.truth_listeners = MatchedCount(self.truth_publisher)
        self.command_topic = self.subscribe(
            JointState, 'actuators/force_command', self.on_force_command).topic_name
        self.stepping = (LockstepStepping if self.lockstep else RealTimeStepping)(self)

    def activate_node(self):
        """
        Start the loop role: lockstep takes its first step, real time resumes from now.

        The time spent inactive is not simulated (valves centred, the simulation held).
        """
        self.stepping.activate()

    def deactivate_node(self):
        """Inactive: valves centred (the hold) at once, until a fresh command; samples stop."""
        self.command = (0.0, 0.0)
        self.command_safe = True

    def apply_parameters(self, changed, built):
        """Apply live changes to the running simulation, keeping its state."""
        plant, params = self.plant, self.params
        for name in LIVE_PLANT:
            setattr(plant, name, params[name])
        if any(name.startswith('disturbance.') for name in changed):
            plant.set_disturbance(built.disturbance)
        if any(name.startswith('fault.') for name in changed):
            self._apply_faults()
        self.command_input.set_timeout(params['input_timeout'])
        if 'lockstep_real_time_factor' in changed:
            self.stepping.set_pace(params['lockstep_real_time_factor'])

    def _apply_faults(self):
        for index in (1, 2):
            self.plant.set_sensor_fault(
                f'rho_{index}', self.params[f'fault.sensor_{index}.mode'],
                self.params[f'fault.sensor_{index}.magnitude'])
            self.plant.set_actuator_fault(
                index, self.params[f'fault.actuator_{index}.mode'],
                self.params[f'fault.actuator_{index}.magnitude'])

    def on_force_command(self, msg):
        """Take a force command, through the injected link faults (loss, delay) if any."""
        stamp = stamp_to_ns(msg.header.stamp)
        command = force_command_from_msg(msg)
        bound = self.params['refuse_force_above']
        if max(abs(command.force_1), abs(command.force_2)) > bound:
            self.drop(self.command_topic, (
                f'refused implausible force command ({command.force_1:.6g}, '
                f'{command.force_2:.6g}) N: beyond refuse_force_above = {bound:g} N'))
            return
        safe = is_safe_output(msg)
        if self.link_random.random() < self.params['link.drop_fraction']:
            self.link_dropped += 1
            return
        delay = self.params['link.delay']
        if delay > 0.0 and self.stepping.delays_commands:
            self.delayed.append((self.now_ns() + int(delay * 1e9), stamp, command, safe))
            return
        self.accept_command(stamp, command, safe)

    def release_delayed(self, now):
        """Take the delayed commands (link.delay) whose time has come by now."""
        while self.delayed and self.delayed[0][0] <= now:
            _, stamp, command, safe = self.delayed.popleft()
            self.accept_command(stamp, command, safe)

    def accept_command(self, stamp, command, safe):
        """Hold the new force command; account the deadline and latency of its sample."""
        now = self.now_ns()
        limit = self.params['force_limit']
        self.command = (max(-limit, min(limit, command.force_1)),
                        max(-limit, min(limit, command.force_2)))
        self.command_safe = safe
        self.command_input.arrived(self.arrival_ns(stamp, now))
        if safe or not self.timing.answer(stamp, now):
            return
        self.stepping.answered()

    def hold_reason(self, now_ns):
        """Return why the valves are centred at now_ns ('' when the command is obeyed)."""
        if self.command_input.is_stale(now_ns):
            return 'stale commands'
        return 'safe output command' if self.command_safe else ''

    def advance(self, elapsed, as_of_ns):
        """Simulate elapsed s with the command held; holding if it was stale as of as_of_ns."""
        command = self.command
        hold = self.command_safe or self.command_input.was_stale_at(as_of_ns)
        self.plant.advance(command[0], command[1], elapsed, hold)

    def send_new_sample(self, stamp_ns):
        """Publish the simulation's latest sample as the new sample stamped stamp_ns."""
        self.cycles += 1
        self.timing.sample(stamp_ns)
        self.publish_sample(stamp_ns)

    def publish_sample(self, stamp_ns):
        """Publish the simulation's latest sample stamped stamp_ns (and /clock in lockstep)."""
        sample = self.plant.last_sample
        self.stepping.before_sample(stamp_ns)
        self.timing.sent_ns = self.now_ns()
        dropout = not (math.isfinite(sample.measured_rho_1)
                       and math.isfinite(sample.measured_rho_2))
        self.publish(self.state_publisher, actuator_reading_to_msg, ActuatorReading(
            sample.measured_rho_1, sample.measured_rho_2, sample.measured_rho_1_dot,
            sample.measured_rho_2_dot, sample.measured_force_1, sample.measured_force_2),
            stamp_ns, dropout)
        if not self.truth_listeners.get():
            return  # the truth is for monitors and recorders: not built when none listens
        j_1, j_2 = self.plant.geometry.jacobian(sample.gamma)
        self.publish(self.truth_publisher, joint_reading_to_msg, JointReading(
            sample.gamma, sample.gamma_dot, j_1 * sample.force_1 + j_2 * sample.force_2),
            stamp_ns, self.plant.valves_centred)

    def diagnostic_report(self, now_ns):
        """Report deadline hit rate, latency and jitter percentiles, and the command age."""
        values = {'sim_time_s': self.plant.time, 'lockstep': self.lockstep,
                  **self.timing.window()}
        self.stepping.report(values)
        if self.params['link.drop_fraction'] or self.params['link.delay']:
            values['link_dropped_commands'] = self.link_dropped
        age = self.command_input.age(now_ns)
        values['command_age_s'] = 'never' if age is None else age
        plant = self.plant
        values['valves_centred'] = plant.valves_centred
        if plant.valves_centred:
            values['hold_reason'] = self.hold_reason(now_ns) or 'released since the last step'
            values['hold_angle_rad'] = plant.hold_angle
            values['hold_offset_mrad'] = 1e3 * (plant.gamma - plant.hold_angle)
            values['hold_duration_s'] = plant.time - plant.hold_time
        if self.command_input.is_stale(now_ns):
            return 'ERROR', ('valves centred (joint held): force command stale or never '
                             'received'), values
        if self.command_safe:
            return 'WARN', (f'valves centred (joint held): the force allocator sends its safe '
                            f'output ({SAFE_OUTPUT})'), values
        faults = [f'{name}={self.params[name]}' for name in self.params
                  if (name.startswith('fault.') and name.endswith('.mode')
                      or name.startswith('link.')) and self.params[name] not in ('none', 0.0)]
        if faults:
            return 'WARN', 'injected faults: ' + ', '.join(faults), values
        return 'OK', 'simulating', values


def main(args=None):
    """Run the hydraulic_plant node (ros2 run dualjoint_ros hydraulic_plant)."""
    run([HydraulicPlantNode], args)


if __name__ == '__main__':
    main()
