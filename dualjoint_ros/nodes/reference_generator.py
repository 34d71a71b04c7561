"""
reference_generator node: the desired joint trajectory on joint/reference.

Publishes at ``rate_hz`` a JointTrajectory whose first point (position, velocity, acceleration)
is the reference now, optionally followed by a preview of ``preview_horizon`` s on a grid of
``preview_step`` s aligned to multiples of the step in absolute time (off by default: rclpy
takes about 50 us to deserialize each point).  The controller evaluates the reference at each
sample's stamp (exactly at a point, extrapolated between points).  In lockstep
(config/lockstep.yaml) the generator sends every 20 ms a 20 ms preview on the plant's 2 ms
grid, so every sample has its exact point.
Profile time is measured from the node's start (sim time under use_sim_time, so a lockstep
run's reference is a function of sim time).
A live change of any profile parameter restarts the profile at that moment, so
``ros2 param set /reference_generator profile demo`` starts the demonstration sequence.
"""

from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import JointTrajectory

from dualjoint_ros.core.parameters import Param
from dualjoint_ros.core.signals import ReferencePoint, ReferencePreview
from dualjoint_ros.core.trajectory import DemoSequence, PROFILES, ReferenceProfile
from dualjoint_ros.nodes.base import DualJointNode
from dualjoint_ros.nodes.process import run
from dualjoint_ros.nodes.qos import CLOCK_QOS, LOOP_QOS
from msg_adapters import reference_to_msg

DEMO = 'demo'


def _profile(params):
    """Return the profile the parameters describe (TrajectoryError if refused)."""
    if params['profile'] == DEMO:
        return DemoSequence(initial_angle=params['offset'],
                            target=params['offset'] + params['amplitude'])
    return ReferenceProfile(
        params['profile'], params['offset'], params['amplitude'], params['frequency_hz'],
        0.0, params['duration'])


class ReferenceGeneratorNode(DualJointNode):
    """Publish the reference profile at a fixed rate."""

    NODE_NAME = 'reference_generator'
    INACTIVE_OUTPUT = 'no joint/reference'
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
        Param('preview_horizon', 0.0, 'Length of the preview after the current point (each '
              'point costs a subscriber about 50 us to deserialize)', 's', low=0.0, high=5.0),
        Param('preview_step', 0.002, 'Spacing of the preview points, aligned to its multiples '
              'in absolute time (use the plant period)', 's', low=1e-4, high=1.0),
        Param('rate_hz', 100.0, 'Publication rate of joint/reference', 'Hz', low=1.0,
              high=2000.0, read_only=True),
    )

    def build(self, params):
        """Return the reference profile (the trajectory core names a refused setting)."""
        return _profile(params)

    def configure_node(self, built):
        """Take the profile, then the publisher and the publication timer."""
        self.profile = built
        self.start_ns = self.now_ns()
        self.last_point = None
        self.publisher = self.create_lifecycle_publisher(
            JointTrajectory, 'joint/reference', LOOP_QOS)
        self.period_ns = int(round(1e9 / self.params['rate_hz']))
        self.published_ns = None
        if self.get_parameter('use_sim_time').value:
            # Driven by /clock itself: the first reference goes out with the first clock
            # message, which a lockstep plant needs before it can take its first step.
            self.create_subscription(Clock, '/clock', self.on_clock, CLOCK_QOS)
        else:
            self.create_timer(self.period_ns * 1e-9, self.on_timer)

    def apply_parameters(self, changed, built):
        """Restart the (new) profile now."""
        self.profile = built
        self.start_ns = self.now_ns()

    def preview(self, now_ns):
        """Return the ReferencePreview from now_ns over the preview horizon."""
        step = int(round(self.params['preview_step'] * 1e9))
        first = -(-now_ns // step) * step  # the first grid point at or after now
        times = [now_ns] + list(range(
            first if first > now_ns else first + step,
            now_ns + int(self.params['preview_horizon'] * 1e9) + 1, step))
        points = tuple(ReferencePoint(*self.profile.sample(max((t - self.start_ns) * 1e-9, 0.0)))
                       for t in times)
        return ReferencePreview(now_ns, tuple(t - now_ns for t in times), points)

    def on_clock(self, msg):
        """
        Under use_sim_time: publish when rate_hz's period of simulated time has passed.

        A repeated clock value (a lockstep plant re-sending its first sample until the loop
        answers) re-sends the same reference, in case the first one went out before discovery.
        """
        if not self.active:
            return
        now = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
        last = self.published_ns
        if last is None or now >= last + self.period_ns or now <= last:
            self.publish_reference(last if now == last else now)

    def on_timer(self):
        """Publish the reference preview for the current time."""
        self.publish_reference(self.now_ns())

    def publish_reference(self, now):
        """Publish the reference preview starting at now (ns); never stamped 0 ("on receipt")."""
        if now <= 0:  # under use_sim_time before the first /clock
            self.drop(self.publisher.topic_name, 'refusing to publish a reference stamped 0 '
                      '(no /clock yet): a zero stamp means "start on receipt"')
            return
        self.published_ns = now
        preview = self.preview(now)
        self.last_point = preview.points[0]
        self.cycles += 1
        self.publish(self.publisher, reference_to_msg, preview)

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
