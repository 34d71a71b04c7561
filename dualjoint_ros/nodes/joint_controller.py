"""
joint_controller node: PD, robust-servomechanism PID (eq. 17) or H-infinity lead (eq. 22).

joint/state (+ the trajectory on joint/reference) -> joint/effort_command, computed on arrival of
each joint/state, stamped with that sample's stamp and carrying its joint angle (position), so
the allocator needs nothing else for the Jacobian of the same sample.  joint/reference takes
trajectories as joint_trajectory_controller does (core.reference_track): waypoints at
header.stamp + time_from_start (stamp zero: start on receipt), interpolated linear, cubic or
quintic by the fields given, led to from the current reference, held at the last point; a new
trajectory replaces the old one from its start time; one that would break the trajectory.*
limits is refused (counted, named on /diagnostics) and changes nothing.  The reference
generator's one-point messages are followed between messages by a short extrapolation.

The controller never lets go because of its reference: with none received yet it holds the
angle it measures first, and when the reference ends or stops arriving it holds the last
reference position with zero velocity (WARN on /diagnostics with the held angle).  The PID
integral is held while the torque measured in joint/state misses the command
(AppliedTorqueMonitor) and is clamped by the law's anti-windup.  Watchdog: only a stale
joint/state gives the safe output (header.frame_id ``safe_output``, stamped now, without an
angle: it answers no sample), ERROR on /diagnostics; fresh input resets the controller state
and control resumes.
"""

import math

from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from dualjoint_ros.core.control_law import (
    AppliedTorqueMonitor,
    CONTROLLER_TYPES,
    DEFAULT_OMEGA_A,
    DEFAULT_PD_POLE,
    DEFAULT_PID_POLE,
    JointController,
    MIXSYN_PARAMETERS,
)
from dualjoint_ros.core.loop_stages import ControlStage
from dualjoint_ros.core.parameters import Param
from dualjoint_ros.core.reference_track import (
    ReferenceTrack,
    TrajectoryLimits,
    TrajectoryLimitsError,
    TrajectoryRefusedError,
)
from dualjoint_ros.core.signals import EffortCommand, ReferencePoint
from dualjoint_ros.nodes.base import DualJointNode
from dualjoint_ros.nodes.node_parameters import GEOMETRY_PARAMS, INPUT_TIMEOUT
from dualjoint_ros.nodes.process import run
from dualjoint_ros.nodes.qos import LOOP_QOS
from msg_adapters import effort_to_msg, joint_reading_from_msg, reference_from_msg, stamp_to_ns

WATCHDOG_PERIOD = 0.01  # s: how often stale inputs are checked for
NOMINAL_PERIOD = 0.002  # s: sample period assumed until two samples have arrived
MIN_REJOIN_ACCELERATION = 0.1  # rad/s^2: below, a blend into a resumed stream takes minutes
SAFE_EFFORT = EffortCommand(0.0, math.nan)  # zero torque, no angle: answers no sample

# ROS parameter name -> JointController setting.
SETTINGS = {
    'controller_type': 'controller_type',
    'inertia_estimate': 'inertia_estimate',
    'pd.pole': 'pd_pole',
    'pid.pole': 'pid_pole',
    'hinf.omega_a': 'omega_a',
    'acceleration_feedforward': 'acceleration_feedforward',
    'torque_limit': 'torque_limit',
    **{'mixsyn.' + name.removeprefix('mixsyn_'): name for name in MIXSYN_PARAMETERS},
}
# The mixsyn weights, with the ranges the core accepts.
MIXSYN_PARAMS = tuple(
    Param('mixsyn.' + name.removeprefix('mixsyn_'), default,
          f'mixsyn (synthesized H-infinity): {description} [estimate]', unit, low=low, high=high)
    for name, (default, low, high, unit, description) in MIXSYN_PARAMETERS.items())


def _controller_settings(params):
    return {setting: params[name] for name, setting in SETTINGS.items()}


def _trajectory_limits(params):
    """
    Return the TrajectoryLimits of the trajectory.* parameters (TrajectoryLimitsError if none).

    Also refuses a rejoin_acceleration in (0, MIN_REJOIN_ACCELERATION).  The angle range is
    (0, psi), where both actuators carry load, less angle_margin at each
    end (each actuator is singular at its own dead centre).
    """
    rejoin = params['trajectory.rejoin_acceleration']
    if 0.0 < rejoin < MIN_REJOIN_ACCELERATION:
        raise TrajectoryLimitsError(
            f'trajectory.rejoin_acceleration = {rejoin:g} rad/s^2 would take the reference '
            f'minutes to rejoin a stream: 0 (no blend) or at least {MIN_REJOIN_ACCELERATION:g}')
    margin, psi = params['trajectory.angle_margin'], params['geometry.psi']
    if not 2.0 * margin < psi:
        raise TrajectoryLimitsError(
            f'trajectory.angle_margin = {margin:g} rad leaves no angle range within (0, '
            f'geometry.psi = {psi:g}) rad: it must be below psi / 2')
    return TrajectoryLimits(params['trajectory.max_velocity'],
                            params['trajectory.max_acceleration'], margin, psi - margin)


class JointControllerNode(DualJointNode):
    """Close the joint position loop with the selected law, live-tunable and bumpless."""

    NODE_NAME = 'joint_controller'
    INACTIVE_OUTPUT = 'zero torque sent as a safe output on deactivation, integral held'
    PARAMS = GEOMETRY_PARAMS + (
        Param('controller_type', 'pid', 'Control law: PD baseline, PID of eq. (17), '
              'H-infinity lead of eq. (22) or synthesized mixed-sensitivity H-infinity '
              '(mixsyn); switching is bumpless', choices=CONTROLLER_TYPES),
        Param('inertia_estimate', 0.71, 'Inertia estimate I_hat used by every law [paper]',
              'kg m^2', low=0.001, high=100.0),
        Param('pd.pole', DEFAULT_PD_POLE, 'PD baseline: double closed-loop pole at -p '
              '[estimate]', 'rad/s', low=0.1, high=500.0),
        Param('pid.pole', DEFAULT_PID_POLE, 'PID: triple closed-loop pole at -p (robust '
              'servomechanism pole placement)', 'rad/s', low=0.1, high=500.0),
        Param('hinf.omega_a', DEFAULT_OMEGA_A, 'H-infinity lead: weight corner omega_a of '
              'eq. (20), b = 3 omega_a [paper]', 'rad/s', low=0.1, high=500.0),
        Param('acceleration_feedforward', True, 'Add I_hat * desired acceleration (eq. 17)'),
        Param('torque_limit', 40.0, 'Saturation of the commanded torque', 'N m',
              low=0.01, high=10000.0),
        Param('anti_windup.torque_tolerance', 2.0, 'PID integral held while the measured '
              'joint torque (joint/state effort) misses the command by more than this + 30 % '
              'for 20 ms [estimate]', 'N m', low=0.01, high=10000.0),
        Param('trajectory.max_velocity', 5.0, 'Trajectories asking a faster joint are refused '
              '[estimate: the 0.3 m/s no-load piston speed over the largest moment arm, 0.06 m, '
              'is 5 rad/s]', 'rad/s', low=0.01, high=100.0),
        Param('trajectory.max_acceleration', 120.0, 'Trajectories asking more are refused '
              '[estimate: the attainable 41 N m over the lightest load of the paper, 0.36 kg m^2, '
              'is 114 rad/s^2]', 'rad/s^2', low=0.01, high=100000.0),
        Param('trajectory.angle_margin', 0.0873, 'Trajectories must keep this far inside '
              '(0, geometry.psi), where both actuators carry load (5 deg; at most psi / 2 '
              'less a little: 0.75 with the default psi)', 'rad', low=0.0, high=0.75),
        Param('trajectory.rejoin_acceleration', 10.0, 'A reference stream that resumes while '
              'the reference is held (a restarted reference generator) elsewhere or moving is '
              'blended in from the reference in force, minimum jerk, its own '
              'acceleration within this (0.4 rad from rest: 0.48 s); 0: the reference jumps '
              'to the stream; else at least 0.1', 'rad/s^2', low=0.0, high=100000.0),
        *MIXSYN_PARAMS,
        INPUT_TIMEOUT,
    )

    def build(self, params):
        """Return the controller, anti-windup monitor and trajectory limits (or the refusal)."""
        return (JointController(**_controller_settings(params), sample_period=NOMINAL_PERIOD),
                AppliedTorqueMonitor(params['anti_windup.torque_tolerance']),
                _trajectory_limits(params))

    def configure_node(self, built):
        """Take the controller, then the effort publisher, the two inputs and the watchdog."""
        self.controller, applied, limits = built
        self.stage = ControlStage(self.controller, applied, NOMINAL_PERIOD)
        self.state_input = self.make_watchdog()
        self.track = ReferenceTrack(limits, self.params['trajectory.rejoin_acceleration'])
        self.reference_received_ns = None
        self.refused = 0
        self.last_refusal = ''
        self.last_reading = None  # the last JointReading answered: a new trajectory's start
        self.final_error = None  # error at the first held sample of the latest trajectory
        self.waiting = None  # lockstep: (stamp, reading) of a sample awaiting its reference
        self.safe = True
        self.last_error = 0.0
        self.error_square_sum = 0.0
        self.error_count = 0
        self.limit_hits = 0
        self.publisher = self.create_lifecycle_publisher(
            JointState, 'joint/effort_command', LOOP_QOS)
        self.reference_topic = self.subscribe(
            JointTrajectory, 'joint/reference', self.on_reference).topic_name
        self.subscribe_one_source('joint/state', self.on_state)
        self.create_watchdog_timer(WATCHDOG_PERIOD, self.on_watchdog)

    def activate_node(self):
        """Start bumpless: the first sample resets the controller from the measured state."""
        self.safe = True
        self.waiting = None

    def deactivate_node(self):
        """Inactive: zero torque now, as a safe output; the integral is held until activation."""
        self._go_safe(self.now_ns())

    def inactive_values(self):
        """Return the held integral for /diagnostics while inactive."""
        return {'pid_integral_n_m': self.controller.integral}

    def apply_parameters(self, changed, built):
        """Reconfigure the running controller live, keeping its state; bumpless."""
        settings = {SETTINGS[name]: self.params[name] for name in changed if name in SETTINGS}
        if settings:
            self.controller.configure(**settings)
        self.stage.applied.tolerance = self.params['anti_windup.torque_tolerance']
        self.state_input.set_timeout(self.params['input_timeout'])
        self.track.limits = built[2]  # for the trajectories to come
        self.track.rejoin_acceleration = self.params['trajectory.rejoin_acceleration']

    def on_reference(self, msg):
        """Take a trajectory (refused: counted and reported); answer a sample waiting for it."""
        preview = reference_from_msg(msg)
        now = self.now_ns()
        reading = self.last_reading
        measured = None if reading is None else ReferencePoint(reading.gamma, reading.gamma_dot,
                                                               0.0)
        try:
            self.track.accept(preview, now, measured)
        except TrajectoryRefusedError as error:
            self.refused += 1
            self.last_refusal = f'refused trajectory: {error}'
            self.drop(self.reference_topic, self.last_refusal)
            return
        self.reference_received_ns = now
        self.final_error = None
        if self.waiting is not None and self.track.covers(self.waiting[0]):
            stamp, reading = self.waiting
            self.waiting = None
            self.answer(stamp, reading)

    def on_state(self, msg):
        """
        Compute and publish the torque answering one joint/state sample.

        Under use_sim_time (lockstep) a sample later than the latest reference (its last
        preview point) waits for the reference that reaches its stamp, so the answer never
        depends on which process ran first.
        """
        stamp = stamp_to_ns(msg.header.stamp)
        reading = joint_reading_from_msg(msg)
        self.state_input.arrived(self.arrival_ns(stamp, self.now_ns()))
        if self.simulated_time_went_back(stamp, self.stage.last_stamp_ns):
            self._restart_from(stamp)
        if self.sim_time and not self.track.covers(stamp):
            self.waiting = (stamp, reading)
            return
        self.answer(stamp, reading)

    def _restart_from(self, stamp):
        """
        Sim time jumped backwards (a lockstep plant restarted): start the controller afresh.

        A reference that begins after the sample belongs to the run before the jump and is
        dropped, so the sample waits for a reference of the new run.
        """
        self.safe = True
        self.waiting = None
        self.track.forget_after(stamp)

    def answer(self, stamp, reading):
        """Run the control stage for one sample and publish its torque with the sample's stamp."""
        if self.safe:  # bumpless from the measured state
            self.stage.reset()
            self.safe = False
        if self.track.current is None:  # no reference yet: hold where the joint is
            self.track.hold(reading.gamma, stamp)
        output = self.stage.step(stamp, self.track.sample(stamp), reading)
        self.cycles += 1
        self.last_error = output.error
        self.error_square_sum += output.error * output.error
        self.error_count += 1
        self.limit_hits += output.saturated
        self.last_reading = reading
        if self.final_error is None and self.track.holding(stamp):
            self.final_error = output.error
        self.publish(self.publisher, effort_to_msg, EffortCommand(output.torque, reading.gamma),
                     stamp)

    def on_watchdog(self):
        """Send the safe output while joint/state is stale (a stale reference is held instead)."""
        now = self.now_ns()
        if self.state_input.is_stale(now):
            self._go_safe(now)

    def _go_safe(self, now_ns):
        self.safe = True
        if now_ns:  # under use_sim_time and before the first /clock, there is no time to stamp
            self.publish(self.publisher, effort_to_msg, SAFE_EFFORT, now_ns, True)

    def diagnostic_report(self, now_ns):
        """Report the tracking error, the trajectory's progress or hold, and the input ages."""
        rms = math.sqrt(self.error_square_sum / self.error_count) if self.error_count else 0.0
        self.error_square_sum, self.error_count = 0.0, 0
        state_age = self.state_input.age(now_ns)
        reference_age = (None if self.reference_received_ns is None
                         else (now_ns - self.reference_received_ns) * 1e-9)
        values = {'controller_type': self.controller.controller_type,
                  'tracking_error_rad': self.last_error, 'tracking_error_rms_rad': rms,
                  'torque_limit_hits': self.limit_hits,
                  'pid_integral_n_m': self.controller.integral,
                  'integral_held_samples': self.stage.held_samples,
                  'state_input_age_s': 'never' if state_age is None else state_age,
                  'reference_input_age_s': 'never' if reference_age is None else reference_age,
                  'refused_trajectories': self.refused}
        if self.stage.last_stamp_ns is not None:
            values['reference_rejoin_left_s'] = self.track.rejoin_left(self.stage.last_stamp_ns)
        if self.last_refusal:
            values['last_refused_trajectory'] = self.last_refusal
        if self.state_input.is_stale(now_ns):
            return 'ERROR', ('safe output (valves centred): joint/state stale or never '
                             'received'), values
        trajectory, stamp = self.track.current, self.stage.last_stamp_ns
        if trajectory is None or stamp is None:
            return 'OK', 'waiting for the first joint/state', values
        held = self.track.sample(stamp).position
        if self.reference_received_ns is None:
            values['held_angle_rad'] = held
            return 'WARN', f'holding {held:.4f} rad: no reference received', values
        values['trajectory_points'] = len(trajectory.points)
        values['trajectory_next_point'] = trajectory.next_point(stamp)
        values['trajectory_time_left_s'] = max(trajectory.end_ns - stamp, 0) * 1e-9
        if self.track.holding(stamp) and self.final_error is not None:
            values['held_angle_rad'] = held
            values['trajectory_final_error_rad'] = self.final_error
            return 'WARN', (f'holding {held:.4f} rad: the reference ended (final error '
                            f'{self.final_error * 1e3:.2f} mrad)'), values
        if not self.stage.applied.following:
            return 'WARN', ('integral held: the measured joint torque misses the command '
                            '(force limits, or the allocator or the plant not actuating)'), values
        return 'OK', f'{self.controller.controller_type} tracking', values


def main(args=None):
    """Run the joint_controller node (ros2 run dualjoint_ros joint_controller)."""
    run([JointControllerNode], args)


if __name__ == '__main__':
    main()
