"""
What every dualjoint_ros node shares, put together from its parts.

A node subclasses :class:`DualJointNode`, lists its parameters in ``PARAMS`` and implements
``build(params)`` (the node's configured core objects from a full parameter set, or the core's
ConfigurationError naming what it refuses), ``configure_node(built)`` (take the built objects,
create the node's state, publishers and subscriptions), ``apply_parameters(changed, built)``
(take a validated change live) and ``diagnostic_report``.  The parts live in their own modules:
parameters (node_parameters), /diagnostics (node_diagnostics), guarded subscriptions and
checked publishing (guarded_io), QoS profiles (qos) and process start-up (process).
"""

import time

from rclpy.node import Node

from dualjoint_ros.core.errors import ConfigurationError
from dualjoint_ros.core.parameters import ParameterError
from dualjoint_ros.core.safety import CallLateness, InputWatchdog
from dualjoint_ros.nodes.guarded_io import GuardedIO
from dualjoint_ros.nodes.node_diagnostics import NodeDiagnostics
from dualjoint_ros.nodes.node_parameters import NodeParameters

__all__ = ['DualJointNode']


class DualJointNode(NodeParameters, NodeDiagnostics, GuardedIO, Node):
    """Base class: declared, validated, live parameters; drop accounting; /diagnostics at 1 Hz."""

    NODE_NAME = ''

    def __init__(self, node_name=None, **kwargs):
        """Declare the parameters and start diagnostics, then build and configure the node."""
        super().__init__(node_name or self.NODE_NAME, **kwargs)
        self.sim_time = self.get_parameter('use_sim_time').value
        self.configured = False
        self._start_accounting()
        self._declare_parameters()
        self.params = self.read_parameters()
        self._start_diagnostics()
        try:
            built = self.build(self.params)
        except ConfigurationError as error:
            raise ParameterError(str(error)) from None
        self.configure_node(built)
        self.configured = True

    # -- hooks for subclasses ---------------------------------------------------------------
    def build(self, params):
        """Return the node's core objects for this full parameter set (ConfigurationError)."""
        return None

    def configure_node(self, built):
        """Take the built core objects; create state, publishers and subscriptions."""

    def apply_parameters(self, changed, built):
        """Take the changed parameter names (already in self.params) live; built is fresh."""

    def diagnostic_report(self, now_ns):
        """Return (level, message, key/values) for /diagnostics (rates per steady second)."""
        return 'OK', 'running', {}

    # -- helpers ----------------------------------------------------------------------------
    def now_ns(self):
        """
        Return the node clock's time in ns (sim time under use_sim_time).

        Without simulated time the ROS clock is the system clock: time.time_ns() reads it at a
        twentieth of the cost of building an rclpy Time, and this runs several times a sample.
        """
        if self.sim_time:
            return self.get_clock().now().nanoseconds
        return time.time_ns()

    def simulated_time_went_back(self, stamp_ns, last_stamp_ns):
        """
        Return True when, under use_sim_time, a sample stamped stamp_ns precedes the last one.

        That is a lockstep plant restarted: a new run, which the loop nodes start afresh.
        """
        return self.sim_time and last_stamp_ns is not None and stamp_ns < last_stamp_ns

    def create_watchdog_timer(self, period, check):
        """
        Call check every period s of the node clock, timing how late each call comes.

        A watchdog's promise (a safe output within input_timeout plus one period) holds only
        while its timer runs on time: the largest lateness beyond the period since the last
        report goes to /diagnostics as watchdog_late_max_s, so a stalled process shows.
        """
        lateness = self._watchdog_lateness = CallLateness(period)

        def timed_check():
            lateness.called(self.now_ns())
            check()
        return self.create_timer(period, timed_check)

    def make_watchdog(self):
        """Return an InputWatchdog using the input_timeout parameter."""
        return InputWatchdog(self.params['input_timeout'])
