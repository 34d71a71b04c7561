"""
sensor_fusion node: the joint angle from the two actuator lengths (eqs. 3-5), fault-tolerant.

actuators/state -> joint/state, computed on arrival, with the stamp of the sample it answers.
When both length sensors are faulty it publishes nothing (downstream watchdogs then go to their
safe output) and reports ERROR.  A sample repeated with the stamp already processed (the
lockstep plant re-sends its sample while it waits for the loop to start) is answered with the
same joint/state without touching the filters; a sample stamped before the last one under
use_sim_time (a lockstep plant restarted, sending simulated time back) starts the fusion
afresh, so that a restarted run repeats the first.
"""

from sensor_msgs.msg import JointState

from dualjoint_ros.core.loop_stages import FusionStage
from dualjoint_ros.core.parameters import Param
from dualjoint_ros.core.sensing import (
    DEFAULT_VELOCITY_CUTOFF_HZ,
    DEFAULT_VELOCITY_METHOD,
    FilteredDifference,
    SensorFaultMonitor,
    VELOCITY_METHODS,
)
from dualjoint_ros.nodes.base import DualJointNode
from dualjoint_ros.nodes.node_parameters import geometry_from, GEOMETRY_PARAMS, INPUT_TIMEOUT
from dualjoint_ros.nodes.process import run
from dualjoint_ros.nodes.qos import LOOP_QOS
from msg_adapters import actuator_reading_from_msg, joint_reading_to_msg, stamp_to_ns


def _monitor(params):
    """Return the SensorFaultMonitor the parameters describe (SensingError if refused)."""
    return SensorFaultMonitor(params['disagreement_threshold'], params['fault.detect_samples'],
                              params['fault.recover_samples'])


def _difference(params):
    """Return the filtered finite difference the parameters describe."""
    return FilteredDifference(params['velocity_cutoff_hz'])


class SensorFusionNode(DualJointNode):
    """Fuse the two length sensors into the joint angle, velocity and torque."""

    NODE_NAME = 'sensor_fusion'
    INACTIVE_OUTPUT = 'no joint/state (downstream watchdogs go safe)'
    PARAMS = GEOMETRY_PARAMS + (
        Param('velocity_method', DEFAULT_VELOCITY_METHOD,
              'Angular velocity from the actuator rates by least squares over eq. (5), or '
              'from a filtered finite difference of the angle', choices=VELOCITY_METHODS),
        Param('velocity_cutoff_hz', DEFAULT_VELOCITY_CUTOFF_HZ,
              'Cutoff of the first-order filter of the finite difference', 'Hz',
              low=0.1, high=1000.0),
        Param('disagreement_threshold', 0.02,
              'Disagreement of eqs. (3) and (4) above which a sensor is suspected', 'rad',
              low=1e-5, high=1.0),
        Param('fault.detect_samples', 5,
              'Consecutive disagreeing samples before a sensor is declared faulty', 'samples',
              low=1, high=10000),
        Param('fault.recover_samples', 50,
              'Consecutive agreeing samples before a faulty sensor is trusted again', 'samples',
              low=1, high=100000),
        INPUT_TIMEOUT,
    )

    def build(self, params):
        """Return (geometry, fault monitor, velocity filter); the core names a refused one."""
        return geometry_from(params), _monitor(params), _difference(params)

    def configure_node(self, built):
        """Take the built objects, then the joint/state publisher and actuators/state input."""
        geometry, monitor, difference = built
        self.stage = FusionStage(geometry, monitor, difference, self.params['velocity_method'])
        self.input = self.make_watchdog()
        self.last_output = None
        self.publisher = self.create_lifecycle_publisher(JointState, 'joint/state', LOOP_QOS)
        self.subscribe_one_source('actuators/state', self.on_actuators)

    def apply_parameters(self, changed, built):
        """Take the new monitor or filter when their settings change."""
        if changed & {'disagreement_threshold', 'fault.detect_samples', 'fault.recover_samples'}:
            self.stage.monitor = built[1]
        if 'velocity_cutoff_hz' in changed:
            self.stage.difference = built[2]
        self.stage.velocity_method = self.params['velocity_method']
        self.input.set_timeout(self.params['input_timeout'])

    def on_actuators(self, msg):
        """Fuse one sample (FusionStage) and publish joint/state with its stamp."""
        stamp = stamp_to_ns(msg.header.stamp)
        reading = actuator_reading_from_msg(msg)
        self.input.arrived(self.arrival_ns(stamp, self.now_ns()))
        stage = self.stage
        if self.simulated_time_went_back(stamp, stage.last_stamp_ns):
            stage.reset()
            self.last_output = None
        if stamp == stage.last_stamp_ns:
            if self.last_output is not None:
                self.publish(self.publisher, joint_reading_to_msg, self.last_output, stamp)
            return
        self.last_output = stage.step(stamp, reading)
        if self.last_output is None:
            return
        self.cycles += 1
        self.publish(self.publisher, joint_reading_to_msg, self.last_output, stamp)

    def diagnostic_report(self, now_ns):
        """Report sensor health, the disagreement of eqs. (3)-(4) and the input age."""
        age = self.input.age(now_ns)
        values = {'input_age_s': age if age is not None else 'never'}
        result = self.stage.last_result
        if self.input.is_stale(now_ns):
            return 'ERROR', 'no actuators/state input (stale or never received)', values
        values.update(disagreement_rad=result.disagreement, sensor_1_healthy=result.healthy_1,
                      sensor_2_healthy=result.healthy_2, source=result.source)
        return result.status_level, result.reason or 'both length sensors healthy', values


def main(args=None):
    """Run the sensor_fusion node (ros2 run dualjoint_ros sensor_fusion)."""
    run([SensorFusionNode], args)


if __name__ == '__main__':
    main()
