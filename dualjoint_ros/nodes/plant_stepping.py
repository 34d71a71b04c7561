"""
How the hydraulic_plant node steps its simulation: one class per mode.

``RealTimeStepping`` (the default, like hardware): the simulated joint lives in real time and a
sample is the state at its stamp.  A timer publishes every period; the period after a sample
is simulated as soon as the force command answering it arrives, up to the timer's next
scheduled call, so the tick itself only publishes.  A tick that finds the simulation more than
a quarter period behind it (no answer in time, a late timer) first simulates up to its own
time (at most MAX_CATCH_UP s), so a late timer delays the samples but never slows the physics
down against the reference.

``LockstepStepping``: the plant owns simulated time.  It publishes /clock with every sample and
takes the next step as soon as the force command answering its latest sample arrives; it
re-sends the first sample until the loop answers, and after ``lockstep_timeout`` s of wall time
without an answer it advances without one (counted, logged: the run is then no longer
deterministic).  With ``lockstep_real_time_factor`` F > 0 it steps at most once per period / F
of wall time (at most F times real time): a reader outside the loop (a recorder, a live view)
then has to keep up with F times the plant's rate only.
"""

from rosgraph_msgs.msg import Clock

from dualjoint_ros.nodes.guarded_io import LOG_THROTTLE
from dualjoint_ros.nodes.qos import CLOCK_QOS
from msg_adapters import clock_to_msg

__all__ = ['LockstepStepping', 'RealTimeStepping']

LOCKSTEP_CHECK_PERIOD = 0.1  # s (wall): re-send / timeout check while lockstep waits
UNPACED_PERIOD = 1.0  # s (wall): the pace timer's period while lockstep is not paced
MAX_CATCH_UP = 0.25  # s: a longer stall (a debugger, a suspended process) is not replayed
TICK_SLACK = 0.25  # periods: a tick at most this far ahead of the simulation publishes it as is


class RealTimeStepping:
    """Real time: the timer publishes the sample simulated up to now; answers simulate on."""

    delays_commands = True  # link.delay applies (a wall-clock delay)

    def __init__(self, node):
        """Start the node's period timer."""
        self.node = node
        self.simulated_ns = None  # the time the simulation has reached
        self.next_tick_ns = None  # the timer's next scheduled call
        self.last_tick_ns = None
        self.timer = node.create_timer(node.period, self.on_timer)

    def activate(self):
        """Resume from now: the time spent inactive is not simulated."""
        self.simulated_ns = self.last_tick_ns = None

    def on_timer(self):
        """Publish the sample simulated up to now (catching up if behind)."""
        node = self.node
        now = node.now_ns()
        if self.last_tick_ns is not None:
            node.timing.tick(abs((now - self.last_tick_ns) * 1e-9 - node.period))
        self.last_tick_ns = now
        node.release_delayed(now)
        if not node.timing.answered:
            node.timing.miss()
        if self.simulated_ns is None:
            self.simulated_ns = now - node.period_ns
        behind = now - self.simulated_ns > TICK_SLACK * node.period_ns
        if behind or self.simulated_ns <= (node.timing.stamp_ns or 0):
            self.simulate_until(now)
        self.next_tick_ns = now + (self.timer.time_until_next_call() or node.period_ns)
        node.send_new_sample(min(self.simulated_ns, now))

    def answered(self):
        """Simulate the period up to the next tick now: the answer to the sample is known."""
        self.simulate_until(self.next_tick_ns)

    def simulate_until(self, time_ns):
        """Advance the simulation to time_ns with the command held (watchdog)."""
        elapsed = (time_ns - self.simulated_ns) * 1e-9
        if elapsed <= 0.0:
            return
        # Stale or not as of the interval's start: a plant that stood still itself (its
        # process not scheduled) could not take the commands meanwhile; that is no loss of
        # commands, so it is not simulated as one (the next interval is, if none arrives).
        self.node.advance(min(elapsed, MAX_CATCH_UP), self.simulated_ns)
        self.simulated_ns = time_ns

    def set_pace(self, factor):
        """Nothing to pace: real time runs at real time."""

    def before_sample(self, stamp_ns):
        """Nothing goes before a sample in real time."""

    def report(self, values):
        """Nothing to add to /diagnostics."""


class LockstepStepping:
    """Lockstep: /clock with every sample, the next step on the answer to the latest."""

    delays_commands = False  # a link delay in wall time means nothing in simulated time

    def __init__(self, node):
        """Create the /clock publisher and the re-send / timeout check."""
        self.node = node
        self.clock_publisher = node.create_publisher(Clock, '/clock', CLOCK_QOS)
        self.sim_ns = 0
        self.started = False
        self.timeouts = 0
        self.pending = False  # the latest sample is answered; the pace holds the next step
        self.pace_ns = 0  # wall time between two steps at the most (0: not paced)
        self.due_ns = 0  # when the next step may be taken (wall, the node's clock)
        self.pace_timer = node.create_timer(UNPACED_PERIOD, self.on_pace)
        self.set_pace(node.params['lockstep_real_time_factor'])
        node.create_timer(LOCKSTEP_CHECK_PERIOD, self.on_check)

    def set_pace(self, factor):
        """Step at most factor times real time (0: as soon as each sample is answered)."""
        self.pace_ns = int(round(self.node.period_ns / factor)) if factor > 0 else 0
        self.pace_timer.timer_period_ns = self.pace_ns or int(UNPACED_PERIOD * 1e9)
        if not self.pace_ns and self.pending:
            self.take_step()

    def activate(self):
        """Take the first step at the first activation."""
        node = self.node
        if node.timing.stamp_ns is None:
            self.step(node.period, node.period_ns)

    def answered(self):
        """Step to the next sample now (or when the pace lets it): the latest one is answered."""
        self.started = True
        self.sim_ns += self.node.period_ns
        if self.pace_ns and self.node.now_ns() < self.due_ns:
            self.pending = True
            return
        self.take_step()

    def on_pace(self):
        """Take the step the pace held: a pace has passed since the last step."""
        if self.pending:
            self.take_step()

    def take_step(self):
        """
        Step to the sample after the answered one; the next is due a pace later.

        The command is the answer to the latest sample, so it is judged as of its arrival:
        however long the pace or the machine held the step in wall time, it is not stale (the
        plant would otherwise centre its valves for the step, and the run would part from
        the one before it).
        """
        node = self.node
        self.pending = False
        if self.pace_ns:
            self.due_ns = node.now_ns() + self.pace_ns
            self.pace_timer.reset()  # it calls on_pace when the next step is due
        self.step(node.period, self.sim_ns + node.period_ns, node.command_input.last_ns)

    def step(self, elapsed, stamp_ns, as_of_ns=None):
        """Advance by elapsed s, the command judged as of as_of_ns (now if None); publish."""
        node = self.node
        node.advance(elapsed, node.now_ns() if as_of_ns is None else as_of_ns)
        node.send_new_sample(stamp_ns)

    def on_check(self):
        """Re-send the first sample until the loop answers; report a stalled loop."""
        node = self.node
        timing = node.timing
        if timing.answered:
            return
        if not self.started:
            node.publish_sample(timing.stamp_ns)
            return
        waited = (node.now_ns() - timing.sent_ns) * 1e-9
        if waited > node.params['lockstep_timeout']:
            self.timeouts += 1
            timing.miss()
            node.get_logger().warning(
                f'lockstep: no force command for sample {timing.stamp_ns} ns after '
                f'{waited:.2f} s; advancing without it (the run is no longer deterministic)',
                throttle_duration_sec=LOG_THROTTLE)
            self.sim_ns += node.period_ns
            self.step(node.period, self.sim_ns + node.period_ns)

    def before_sample(self, stamp_ns):
        """Publish /clock at the sample's stamp, before the sample itself."""
        self.node.publish(self.clock_publisher, clock_to_msg, stamp_ns)

    def report(self, values):
        """Add the lockstep timeouts to /diagnostics."""
        values['lockstep_timeouts'] = self.timeouts
