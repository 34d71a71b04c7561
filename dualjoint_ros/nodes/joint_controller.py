"""
joint_controller node: PD, robust-servomechanism PID (eq. 17) or H-infinity lead (eq. 22).

joint/state (+ the latest joint/reference) -> joint/effort_command, computed on arrival of each
joint/state, stamped with that sample's stamp and carrying its joint angle (position), so the
allocator needs nothing else for the Jacobian of the same sample. The reference is evaluated
at the sample's stamp from the latest joint/reference preview (exact at its grid points,
extrapolated with velocity and acceleration between them), so the reference rate adds no lag.
The PID integral is held while the torque measured in joint/state misses the command
(AppliedTorqueMonitor: force limits, a dead allocator, centred valves). Watchdog: a stale
joint/state or joint/reference gives zero torque (ERROR on /diagnostics), published as a safe
output (header.frame_id ``safe_output``, stamped now, without an angle: it answers no sample);
fresh input resets the controller state and control resumes.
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
)
from dualjoint_ros.core.parameters import Param
from dualjoint_ros.core.signals import EffortCommand
from dualjoint_ros.nodes.base import DualJointNode
from dualjoint_ros.nodes.node_parameters import INPUT_TIMEOUT
from dualjoint_ros.nodes.process import run
from dualjoint_ros.nodes.qos import LOOP_QOS
from msg_adapters import effort_to_msg, joint_reading_from_msg, reference_from_msg, stamp_to_ns

MAX_EXTRAPOLATION = 0.05  # s beyond the preview's last point; later, the reference is held
WATCHDOG_PERIOD = 0.01  # s: how often stale inputs are checked for
NOMINAL_PERIOD = 0.002  # s: sample period assumed until two samples have arrived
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
}


def _controller_settings(params):
    return {setting: params[name] for name, setting in SETTINGS.items()}


class JointControllerNode(DualJointNode):
    """Close the joint position loop with the selected law, live-tunable and bumpless."""

    NODE_NAME = 'joint_controller'
    INACTIVE_OUTPUT = 'zero torque sent as a safe output on deactivation, integral held'
    PARAMS = (
        Param('controller_type', 'pid', 'Control law: PD baseline, PID of eq. (17) or '
              'H-infinity lead of eq. (22); switching is bumpless', choices=CONTROLLER_TYPES),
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
        INPUT_TIMEOUT,
    )

    def build(self, params):
        """Return the controller and anti-windup monitor (the core names a refused setting)."""
        return (JointController(**_controller_settings(params), sample_period=NOMINAL_PERIOD),
                AppliedTorqueMonitor(params['anti_windup.torque_tolerance']))

    def configure_node(self, built):
        """Take the controller, then the effort publisher, the two inputs and the watchdog."""
        self.controller, self.applied = built
        self.held_samples = 0
        self.state_input = self.make_watchdog()
        self.reference_input = self.make_watchdog()
        self.reference = None
        self.waiting = None  # lockstep: (stamp, reading) of a sample awaiting its reference
        self.last_stamp_ns = None
        self.safe = True
        self.last_error = 0.0
        self.error_square_sum = 0.0
        self.error_count = 0
        self.limit_hits = 0
        self.publisher = self.create_lifecycle_publisher(
            JointState, 'joint/effort_command', LOOP_QOS)
        self.subscribe(JointTrajectory, 'joint/reference', self.on_reference)
        self.subscribe(JointState, 'joint/state', self.on_state)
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
        self.applied.tolerance = self.params['anti_windup.torque_tolerance']
        self.state_input.set_timeout(self.params['input_timeout'])
        self.reference_input.set_timeout(self.params['input_timeout'])

    def on_reference(self, msg):
        """Keep the latest reference preview; answer a sample that was waiting for it."""
        self.reference = reference_from_msg(msg)
        self.reference_input.arrived(self.now_ns())
        if self.waiting is not None and self.reference.end_ns >= self.waiting[0]:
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
        self.state_input.arrived(self.now_ns())
        if self.simulated_time_went_back(stamp, self.last_stamp_ns):
            self._restart_from(stamp)
        if self.sim_time and (self.reference is None or self.reference.end_ns < stamp):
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
        if self.reference is not None and self.reference.start_ns > stamp:
            self.reference = None

    def answer(self, stamp, reading):
        """Run the control law for one sample and publish its torque with the sample's stamp."""
        now = self.now_ns()
        if not self.sim_time and self.reference_input.check(now):
            self._go_safe(now)
            return
        if self.safe:
            self.controller.reset()
            self.applied.reset()
            self.safe = False
            self.last_stamp_ns = None
        dt = NOMINAL_PERIOD if self.last_stamp_ns is None else (stamp - self.last_stamp_ns) * 1e-9
        self.last_stamp_ns = stamp
        following = self.applied.update(self.controller.last_output.torque, reading.torque, dt)
        self.held_samples += not following
        reference = self.reference.at(stamp, MAX_EXTRAPOLATION)
        output = self.controller.step(
            reference.position, reference.velocity, reference.acceleration,
            reading.gamma, reading.gamma_dot, dt, not following)
        self.cycles += 1
        self.last_error = output.error
        self.error_square_sum += output.error * output.error
        self.error_count += 1
        self.limit_hits += output.saturated
        self.publish(self.publisher, effort_to_msg, EffortCommand(output.torque, reading.gamma),
                     stamp)

    def on_watchdog(self):
        """
        Command zero torque while joint/state or joint/reference is stale.

        Under use_sim_time the reference's freshness is its coverage of the sample (a sample
        beyond the preview waits for it), not its age in simulated time, which a slow
        reference process would otherwise turn into a spurious reset of the controller.
        """
        now = self.now_ns()
        if self.state_input.check(now) or (
                not self.sim_time and self.reference_input.check(now)):
            self._go_safe(now)

    def _go_safe(self, now_ns):
        self.safe = True
        if now_ns:  # under use_sim_time and before the first /clock, there is no time to stamp
            self.publish(self.publisher, effort_to_msg, SAFE_EFFORT, now_ns, True)

    def diagnostic_report(self, now_ns):
        """Report the tracking error, torque-limit hits and the input ages."""
        rms = math.sqrt(self.error_square_sum / self.error_count) if self.error_count else 0.0
        self.error_square_sum, self.error_count = 0.0, 0
        ages = {name: watch.age(now_ns) for name, watch in (
            ('state', self.state_input), ('reference', self.reference_input))}
        values = {'controller_type': self.controller.controller_type,
                  'tracking_error_rad': self.last_error, 'tracking_error_rms_rad': rms,
                  'torque_limit_hits': self.limit_hits,
                  'pid_integral_n_m': self.controller.integral,
                  'integral_held_samples': self.held_samples,
                  **{f'{name}_input_age_s': 'never' if age is None else age
                     for name, age in ages.items()}}
        stale = [name for name, watch in (
            ('joint/state', self.state_input), ('joint/reference', self.reference_input))
            if watch.check(now_ns)]
        if stale:
            return 'ERROR', f'zero torque: {" and ".join(stale)} stale or never received', values
        if not self.applied.following:
            return 'WARN', ('integral held: the measured joint torque misses the command '
                            '(force limits, or the allocator or the plant not actuating)'), values
        return 'OK', f'{self.controller.controller_type} tracking', values


def main(args=None):
    """Run the joint_controller node (ros2 run dualjoint_ros joint_controller)."""
    run([JointControllerNode], args)


if __name__ == '__main__':
    main()
