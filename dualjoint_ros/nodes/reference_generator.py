"""
reference_generator node: the desired joint trajectory on joint/reference.

Publishes at ``rate_hz`` one JointTrajectory point (position, velocity, acceleration) for the
current time.  A live change of any profile parameter restarts the profile at that moment, so
``ros2 param set /reference_generator profile demo`` starts the demonstration sequence.
"""

from trajectory_msgs.msg import JointTrajectory

from dualjoint_ros.core.parameters import Param, ParameterError
from dualjoint_ros.core.signals import ReferencePoint
from dualjoint_ros.core.trajectory import DemoSequence, PROFILES, ReferenceProfile, TrajectoryError
from dualjoint_ros.nodes.base import DualJointNode, LOOP_QOS, run
from msg_adapters import reference_to_msg

DEMO = 'demo'


def _profile(params):
    """Return the profile the parameters describe (ParameterError if refused)."""
    try:
        if params['profile'] == DEMO:
            return DemoSequence(initial_angle=params['offset'],
                                target=params['offset'] + params['amplitude'])
        return ReferenceProfile(
            params['profile'], params['offset'], params['amplitude'], params['frequency_hz'],
            0.0, params['duration'])
    except TrajectoryError as error:
        raise ParameterError(str(error)) from None


class ReferenceGeneratorNode(DualJointNode):
    """Publish the reference profile at a fixed rate."""

    NODE_NAME = 'reference_generator'
    PARAMS = (
        Param('profile', 'hold', 'hold at offset; step of amplitude; sine of amplitude about '
              'offset; smooth_move (minimum jerk) from offset to offset + amplitude; demo: '
              'the main job sequence (move offset -> offset + amplitude, hold, faded sine, back)',
              choices=PROFILES + (DEMO,)),
        Param('offset', 0.785, 'Base angle of every profile', 'rad', low=-3.2, high=3.2),
        Param('amplitude', 0.3, 'Step size, sine amplitude or move distance', 'rad',
              low=-3.2, high=3.2),
        Param('frequency_hz', 0.5, 'Sine frequency', 'Hz', low=0.001, high=50.0),
        Param('duration', 1.0, 'Duration of the smooth move', 's', low=0.01, high=1000.0),
        Param('rate_hz', 100.0, 'Publication rate of joint/reference', 'Hz', low=1.0,
              high=2000.0, read_only=True),
    )

    def __init__(self, **kwargs):
        """Declare parameters, then the publisher and the publication timer."""
        super().__init__(**kwargs)
        self.profile = _profile(self.params)
        self.start_ns = self.now_ns()
        self.last_point = None
        self.publisher = self.create_publisher(JointTrajectory, 'joint/reference', LOOP_QOS)
        self.create_timer(1.0 / self.params['rate_hz'], self.on_timer)

    def validate_configuration(self, params):
        """Refuse profile settings the trajectory core refuses."""
        _profile(params)

    def apply_parameters(self, changed):
        """Restart the (new) profile now."""
        self.profile = _profile(self.params)
        self.start_ns = self.now_ns()

    def on_timer(self):
        """Publish the reference point for the current time."""
        now = self.now_ns()
        elapsed = max((now - self.start_ns) * 1e-9, 0.0)
        self.last_point = ReferencePoint(*self.profile.sample(elapsed))
        self.cycles += 1
        self.publish(self.publisher, reference_to_msg, self.last_point, now)

    def diagnostic_report(self, now_ns):
        """Report the profile and the current reference."""
        values = {'profile': self.params['profile'],
                  'profile_time_s': (now_ns - self.start_ns) * 1e-9}
        if self.last_point is not None:
            values['position_rad'] = self.last_point.position
        return 'OK', f'publishing {self.params["profile"]}', values


def main(args=None):
    """Run the reference_generator node (ros2 run dualjoint_ros reference_generator)."""
    run([ReferenceGeneratorNode], args)


if __name__ == '__main__':
    main()
