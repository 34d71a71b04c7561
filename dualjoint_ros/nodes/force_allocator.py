"""
force_allocator node: joint torque -> two actuator forces (eqs. 6, 8-10), saturation-aware.

joint/effort_command -> actuators/force_command, stamped with the command's stamp.  The torque
of a sample is allocated with the Jacobian at the joint angle the command carries (position:
the angle of the sample the controller answered), so no second input has to be paired with it
and the result never depends on arrival order.  With one
actuator declared failed (``failed_actuator``) all torque goes to the other, f = tau / j_healthy
within the force limit; with ``fault.auto_detect`` the allocator also watches actuators/state and
declares an actuator failed when its measured force misses what its command should give
(core.actuator_health), latched until the ``~/clear_actuator_faults`` service
(std_srvs/Trigger) is called.  Near the healthy actuator's dead centre its moment arm cannot
carry the torque: the allocator says so on /diagnostics (ERROR).  Safe state: valves centred.
A stale effort command (watchdog, ERROR; the controller's own watchdog covers joint/state) or
a safe output from the controller gives the allocator's safe output (header.frame_id
``safe_output``, forces 0 and stamped now: it answers no sample), which the plant obeys by
centring its valves: the pistons lock on their oil columns and the joint holds.  It is not a
command of zero force (that would leave the joint free); zero force stays an ordinary
command.
"""

from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from dualjoint_ros.core.actuator_health import ActuatorHealthMonitor
from dualjoint_ros.core.allocation import allocate, MODES
from dualjoint_ros.core.loop_stages import (
    AllocationSettings,
    AllocationStage,
    FAILED_ACTUATOR_CHOICES,
)
from dualjoint_ros.core.parameters import Param
from dualjoint_ros.core.signals import ForceCommand
from dualjoint_ros.nodes.base import DualJointNode
from dualjoint_ros.nodes.node_parameters import geometry_from, GEOMETRY_PARAMS, INPUT_TIMEOUT
from dualjoint_ros.nodes.process import run
from dualjoint_ros.nodes.qos import LOOP_QOS
from msg_adapters import (
    actuator_reading_from_msg,
    effort_from_msg,
    force_command_to_msg,
    is_safe_output,
    stamp_to_ns,
)

WATCHDOG_PERIOD = 0.01  # s


def _health(params):
    """Return the ActuatorHealthMonitor the fault.* parameters describe (HealthError)."""
    return ActuatorHealthMonitor(
        params['fault.force_tolerance'], params['fault.relative_tolerance'],
        params['fault.detect_samples'])


def _settings(params):
    """Return the AllocationSettings of the allocation and fault parameters."""
    return AllocationSettings(
        params['mode'], params['force_limit'], params['blend_weight'], params['preload_force'],
        FAILED_ACTUATOR_CHOICES.index(params['failed_actuator']) - 1, params['fault.auto_detect'])


def actuator_names(flags):
    """Return the names ('actuator_1', 'actuator_2') of the actuators flagged in flags."""
    return [f'actuator_{index + 1}' for index, flagged in enumerate(flags) if flagged]


class ForceAllocatorNode(DualJointNode):
    """Split the commanded joint torque between the two actuators."""

    NODE_NAME = 'force_allocator'
    INACTIVE_OUTPUT = 'valves centred (a safe output) sent on deactivation'
    PARAMS = GEOMETRY_PARAMS + (
        Param('mode', 'two_norm', 'Allocation: minimum 2-norm (eq. 8), minimum infinity-norm '
              '(eq. 9), blend of the two, or 2-norm plus null-space preload (eq. 10)',
              choices=MODES),
        Param('blend_weight', 0.5, 'Blend: share alpha of the torque allocated by the 2-norm, '
              'the rest by the infinity-norm', low=0.0, high=1.0),
        Param('preload_force', 0.0, 'Preload: magnitude F_pl of the null-space force F_pl n',
              'N', low=-10000.0, high=10000.0),
        Param('force_limit', 510.0, 'Largest force sent to either actuator [paper]', 'N',
              low=1.0, high=100000.0),
        Param('failed_actuator', 'none', 'Actuator known to have failed: all torque goes to '
              'the other', choices=FAILED_ACTUATOR_CHOICES),
        Param('refuse_torque_above', 200.0, 'An effort command beyond this is refused as '
              'implausible, not saturated: 5 times the largest attainable torque (41 N m) and '
              "the controller's default torque_limit (40 N m); commands between the attainable "
              'torque and this are saturated', 'N m', low=1.0, high=1e6),
        Param('fault.auto_detect', True, 'Declare an actuator failed when its measured force '
              'misses its command (latched until ~/clear_actuator_faults)'),
        Param('fault.force_tolerance', 25.0, 'Absolute part of the allowed force miss', 'N',
              low=0.1, high=10000.0),
        Param('fault.relative_tolerance', 0.3, 'Relative part of the allowed force miss '
              '(fraction of the expected force)', low=0.01, high=10.0),
        Param('fault.detect_samples', 25, 'Consecutive missing samples before an actuator is '
              'declared failed', 'samples', low=1, high=100000),
        INPUT_TIMEOUT,
    )

    def build(self, params):
        """Return (geometry, fault monitor), the allocation settings checked by the core."""
        health = _health(params)
        geometry = geometry_from(params)
        j_1, j_2 = geometry.jacobian(geometry.psi / 2.0)
        allocate(j_1, j_2, geometry.psi / 2.0, 0.0, params['mode'], params['force_limit'],
                 params['blend_weight'], params['preload_force'])
        return geometry, health

    def configure_node(self, built):
        """Take the geometry and monitor, then the publisher, the two inputs and the watchdog."""
        geometry, health = built
        self.stage = AllocationStage(geometry, health, _settings(self.params))
        self.command_input = self.make_watchdog()
        self.safe = True  # valves centred (watchdog or a safe effort command) until an allocation
        self.measured_stamp_ns = None
        self.publisher = self.create_lifecycle_publisher(
            JointState, 'actuators/force_command', LOOP_QOS)
        self.command_topic = self.subscribe_one_source(
            'joint/effort_command', self.on_effort).topic_name
        self.subscribe_one_source('actuators/state', self.on_actuators)
        self.create_service(Trigger, '~/clear_actuator_faults', self.on_clear_faults)
        self.create_watchdog_timer(WATCHDOG_PERIOD, self.on_watchdog)

    def deactivate_node(self):
        """Inactive: valves centred now, as a safe output."""
        self._centre_valves(self.now_ns())

    def apply_parameters(self, changed, built):
        """Allocation settings are read at every sample; a tuned fault monitor is the new one."""
        if any(name.startswith('fault.') and name != 'fault.auto_detect' for name in changed):
            self.stage.health = built[1]
        self.stage.settings = _settings(self.params)
        self.command_input.set_timeout(self.params['input_timeout'])

    def on_effort(self, msg):
        """Allocate one torque command at the angle it carries and publish the forces."""
        stamp = stamp_to_ns(msg.header.stamp)  # a malformed message is dropped, safe or not
        effort = effort_from_msg(msg)
        now = self.now_ns()
        if is_safe_output(msg):  # the controller is in its safe state: so is the allocator
            self._centre_valves(now)
            return
        if abs(effort.tau) > self.params['refuse_torque_above']:
            self.drop(self.command_topic, (
                f'refused implausible effort command {effort.tau:.6g} N m: beyond '
                f'refuse_torque_above = {self.params["refuse_torque_above"]:g} N m'))
            return
        self.command_input.arrived(self.arrival_ns(stamp, now))
        if self.safe:  # the commands restart: the force loops take a step from rest
            self.stage.health.restart()
            self.safe = False
        command = self.stage.step(effort.tau, effort.gamma)
        self.cycles += 1
        if command is None:  # both actuators failed: hold, never zero force
            self._centre_valves(now)
            return
        self.publish(self.publisher, force_command_to_msg, command, stamp)

    def on_actuators(self, msg):
        """
        Compare the measured forces with the commands that produced them.

        Under use_sim_time a sample stamped before the last one (a lockstep plant restarted,
        a new run) starts the fault monitor afresh: latched faults belong to the old run.
        Nothing is compared in the safe state: the plant then holds with its valves centred,
        and the forces are the oil columns' answer to the motion, not a commanded force.
        """
        stamp = stamp_to_ns(msg.header.stamp)
        reading = actuator_reading_from_msg(msg)
        if self.simulated_time_went_back(stamp, self.measured_stamp_ns):
            self.stage.health.clear()
            self.measured_stamp_ns = None
        if self.measured_stamp_ns is not None and not self.safe:
            self.stage.measure((reading.force_1, reading.force_2),
                               (stamp - self.measured_stamp_ns) * 1e-9)
        self.measured_stamp_ns = stamp

    def on_clear_faults(self, request, response):
        """Trust both actuators again (~/clear_actuator_faults)."""
        was = self.detected_failures()
        self.stage.health.clear()
        response.success = True
        response.message = f'cleared {", ".join(was) if was else "nothing (no latched fault)"}'
        self.get_logger().info(response.message)
        return response

    def detected_failures(self):
        """Return the names of the actuators the monitor has declared failed."""
        return actuator_names(self.stage.health.failed)

    def on_watchdog(self):
        """Send the safe output (valves centred) while the effort command is stale."""
        now = self.now_ns()
        if self.command_input.is_stale(now):
            self._centre_valves(now)

    def _centre_valves(self, now_ns):
        """Publish the safe output: the plant centres its valves and holds (no force sent)."""
        self.stage.hold()
        self.safe = True
        if now_ns:  # under use_sim_time and before the first /clock, there is no time to stamp
            self.publish(self.publisher, force_command_to_msg, ForceCommand(0.0, 0.0), now_ns,
                         True)

    def diagnostic_report(self, now_ns):
        """Report saturation counts, the moment-arm warning and the input ages."""
        values = {'mode': self.params['mode'], 'saturation_count': self.stage.saturations,
                  'failed_actuator': self.params['failed_actuator']}
        age = self.command_input.age(now_ns)
        values['command_input_age_s'] = 'never' if age is None else age
        if self.command_input.is_stale(now_ns):
            return 'ERROR', ('safe output (valves centred): joint/effort_command stale or '
                             'never received'), values
        failed_list = actuator_names(self.stage.failed())
        if failed_list:
            values['failed_actuators'] = ', '.join(failed_list)
            values.update({f'fault_{index + 1}': reason
                           for index, reason in enumerate(self.stage.health.reasons) if reason})
        if len(failed_list) == 2:
            return 'ERROR', 'both actuators failed: safe output (valves centred)', values
        if failed_list:
            failed = failed_list[0]
            if self.stage.weak_arm:
                values['weak_moment_arm_samples'] = self.stage.weak_arm
                self.stage.weak_arm = 0
                return 'ERROR', (f'{failed} failed and the healthy actuator is near its dead '
                                 'centre: torque cannot be delivered'), values
            return 'WARN', f'{failed} failed: all torque on the other actuator', values
        return 'OK', f'allocating ({self.params["mode"]})', values


def main(args=None):
    """Run the force_allocator node (ros2 run dualjoint_ros force_allocator)."""
    run([ForceAllocatorNode], args)


if __name__ == '__main__':
    main()
