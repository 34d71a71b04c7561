"""
What every dualjoint_ros node shares: a managed (lifecycle) node put together from its parts.

A node subclasses :class:`DualJointNode`, lists its parameters in ``PARAMS`` and implements:

- ``build(params)``: the node's configured core objects from a full parameter set, or the
  core's ConfigurationError naming what it refuses (used to validate a parameter change and
  by ``on_configure``; nothing is built twice);
- ``configure_node(built)``: take the built objects, create the node's state, its loop
  publishers (lifecycle publishers: silent unless active), subscriptions, services and loop
  timers.  Timers created here are the loop role: started on activate, stopped on deactivate;
- ``activate_node()`` / ``deactivate_node()``: start the loop role / go to the safe output
  within one sample (called while the loop publishers are still enabled);
- ``apply_parameters(changed, built)`` (take a validated change live) and
  ``diagnostic_report`` (the report while active).

The lifecycle (rclpy.lifecycle, the standard services and transition_event, so
``ros2 lifecycle`` works): configure = read and check the parameters, build, configure_node;
activate = enable the loop publishers, start the loop timers, activate_node; deactivate =
deactivate_node, stop the loop timers, silence the publishers; cleanup and shutdown destroy what
configure created; an exception in a transition goes to on_error, which puts the output safe,
destroys what configure created and returns to unconfigured.  /diagnostics publishes in every
state and says which.  ``autostart`` (default true) walks the node to active in its
constructor, so an executable, the composed runner and an in-process test get a running node
as before; a refused configuration then raises ParameterError, which the executable reports
before exiting with code 1.  With ``autostart:=false`` the constructor does nothing that can
fail beyond rclpy's own declaration checks, and the node waits unconfigured for a manager.

The parts live in their own modules: parameters (node_parameters), /diagnostics
(node_diagnostics), guarded subscriptions and checked publishing (guarded_io), QoS profiles
(qos) and process start-up (process).
"""

import time

from rclpy._rclpy_pybind11 import RCLError
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.lifecycle.publisher import LifecyclePublisher
from rclpy.publisher import Publisher

from dualjoint_ros.core.errors import ConfigurationError
from dualjoint_ros.core.parameters import Param, ParameterError
from dualjoint_ros.core.safety import AHEAD_NS, CallLateness, InputWatchdog
from dualjoint_ros.nodes.guarded_io import GuardedIO
from dualjoint_ros.nodes.node_diagnostics import NodeDiagnostics
from dualjoint_ros.nodes.node_parameters import NodeParameters

__all__ = ['AUTOSTART', 'DualJointNode']

AUTOSTART = Param('autostart', True, 'Walk the node to active at start (configure, activate); '
                  'false: wait unconfigured for a lifecycle manager', read_only=True)

_SUCCESS, _FAILURE = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE


class DualJointNode(NodeParameters, NodeDiagnostics, GuardedIO, LifecycleNode):
    """Base class: a managed node with validated live parameters, drop accounting, diagnostics."""

    NODE_NAME = ''
    INACTIVE_OUTPUT = 'sends nothing'  # what the node's output is while it is not active

    def __init__(self, node_name=None, intra_process=None, **kwargs):
        """
        Declare the parameters and start diagnostics; with autostart, go to active.

        intra_process: the process's IntraProcess delivery (the composed runner), or None.
        """
        self._start_accounting(intra_process)  # before Node's: its TimeSource subscribes
        super().__init__(node_name or self.NODE_NAME, **kwargs)
        self.sim_time = self.get_parameter('use_sim_time').value
        self.configured = self.active = False
        self.refusal = ''  # why the last configure was refused
        self._configured_entities = []
        self._loop_timers = []
        self._declare_parameters(extra=(AUTOSTART,))
        self.params = self.read_parameters(check=False)  # checked by on_configure
        self._start_diagnostics()
        self._guard_change_state_service()
        if self.get_parameter(AUTOSTART.name).value is True:
            self._autostart()

    def _guard_change_state_service(self):
        """
        Answer a transition not available in the current state with success = false.

        rclpy 7.1.6's change_state service raises RCLError for it (configure on a finalized
        node, say), which ends the whole process from inside the executor.
        """
        service = getattr(self, '_service_change_state', None)
        if service is None:
            return
        answer = service.callback

        def guarded(request, response):
            try:
                return answer(request, response)
            except RCLError as error:
                self.get_logger().warning(
                    f'transition {request.transition.id} {request.transition.label!r} refused '
                    f'in state {self.lifecycle_state}: {error}')
                response.success = False
                return response
        service.callback = guarded

    def _autostart(self):
        if self.trigger_configure() != _SUCCESS:
            reason = self.refusal or 'configure failed (see the log)'
            self.destroy_node()
            raise ParameterError(reason)
        self.trigger_activate()

    # -- hooks for subclasses ---------------------------------------------------------------
    def build(self, params):
        """Return the node's core objects for this full parameter set (ConfigurationError)."""
        return None

    def configure_node(self, built):
        """Take the built core objects; create state, publishers, subscriptions, loop timers."""

    def activate_node(self):
        """Start the loop role (loop timers are already started)."""

    def deactivate_node(self):
        """Go to the safe output now (the loop publishers are still enabled)."""

    def inactive_values(self):
        """Return key/values for /diagnostics while configured but not active."""
        return {}

    def apply_parameters(self, changed, built):
        """Take the changed parameter names (already in self.params) live; built is fresh."""

    def diagnostic_report(self, now_ns):
        """Return (level, message, key/values) for /diagnostics (rates per steady second)."""
        return 'OK', 'running', {}

    # -- lifecycle transitions --------------------------------------------------------------
    @property
    def lifecycle_state(self):
        """Return the label of the current lifecycle state (unconfigured, inactive, ...)."""
        return self._state_machine.current_state[1]

    def on_configure(self, state):
        """Read and check the parameters, build, create publishers and subscriptions."""
        try:
            params = self.read_parameters()
            built = self.build(params)
        except ConfigurationError as error:
            self.refusal = str(error)
            self.get_logger().error(f'configure refused: {error}')
            return _FAILURE
        self.refusal = ''
        self.params = params
        entities = self._entities()
        self.configure_node(built)
        self._configured_entities = [e for e in self._entities() if e not in entities]
        self._loop_timers = [e for e in self._configured_entities if e in self.timers]
        for timer in self._loop_timers:
            timer.cancel()
        self.configured = True
        return super().on_configure(state)

    def on_activate(self, state):
        """Enable the loop publishers, start the loop timers and the node's loop role."""
        result = super().on_activate(state)
        self.active = True
        for timer in self._loop_timers:
            timer.reset()
        if self._watchdog_lateness is not None:
            self._watchdog_lateness.last_ns = None  # the time inactive is no lateness
        self.activate_node()
        self.get_logger().info('active')
        return result

    def on_deactivate(self, state):
        """Go to the safe output, stop the loop timers, silence the loop publishers."""
        self._stop_loop()
        self.get_logger().info('inactive')
        return super().on_deactivate(state)

    def on_cleanup(self, state):
        """Destroy what configure created; the parameters stay."""
        self._destroy_configured()
        return super().on_cleanup(state)

    def on_shutdown(self, state):
        """Safe output if active, then destroy what configure created."""
        if self.active:
            self._stop_loop()
            super().on_deactivate(state)
        self._destroy_configured()
        return super().on_shutdown(state)

    def on_error(self, state):
        """
        Handle a transition that raised: safe output if possible, destroy what configure made.

        Returns to unconfigured (a manager may configure again); if even that fails, the node
        goes to finalized.
        """
        self.get_logger().error(f'error in a transition from {state.label}: going unconfigured')
        try:
            if self.active:
                self._stop_loop()
            for entity in self._managed_entities:
                entity.on_deactivate(state)
            self._destroy_configured()
        except Exception as error:  # noqa: BLE001 - the lifecycle design: finalized
            self.get_logger().error(f'on_error could not clean up: {error!r}')
            return _FAILURE
        return _SUCCESS

    def _stop_loop(self):
        try:
            self.deactivate_node()
        finally:
            for timer in self._loop_timers:
                timer.cancel()
            self.active = False

    def _entities(self):
        return [*self.publishers, *self.subscriptions, *self.timers, *self.services,
                *self.clients]

    def _destroy_configured(self):
        for entity in self._configured_entities:
            if isinstance(entity, Publisher):
                self.forget_publisher(entity)
            if isinstance(entity, LifecyclePublisher):
                self.destroy_lifecycle_publisher(entity)
            elif entity in self.timers:
                self.destroy_timer(entity)
            elif entity in self.subscriptions:
                self.destroy_subscription(entity)
            elif entity in self.services:
                self.destroy_service(entity)
            elif entity in self.clients:
                self.destroy_client(entity)
            else:
                self.destroy_publisher(entity)
        self._configured_entities, self._loop_timers = [], []
        self._watchdog_lateness = None
        self.configured = self.active = False

    def node_status(self, now_ns):
        """Return the node's report while active, else its lifecycle state and safe output."""
        state = self.lifecycle_state
        if self.active:
            level, message, values = self.diagnostic_report(now_ns)
            return level, message, {'lifecycle_state': state, **values}
        values = {'lifecycle_state': state, **(self.inactive_values() if self.configured else {})}
        if state == 'unconfigured' and self.refusal:
            return 'ERROR', f'unconfigured: configuration refused: {self.refusal}', values
        output = self.INACTIVE_OUTPUT if self.configured else 'sends nothing'
        return 'WARN', f'{state}: loop stopped, {output}', values

    # -- helpers ----------------------------------------------------------------------------
    def now_ns(self):
        """
        Return the node clock's time in ns (sim time under use_sim_time).

        This runs several times a sample.  Without simulated time the ROS clock is the system
        clock: time.time_ns() reads it at a twentieth of the cost of building an rclpy Time.
        Under simulated time the clock's handle is read directly (what Clock.now() reads),
        a quarter of the cost of the Time object now() builds around it.
        """
        if self.sim_time:
            return self.get_clock().handle.get_now().nanoseconds
        return time.time_ns()

    def arrival_ns(self, stamp_ns, now_ns):
        """
        Return when an input stamped stamp_ns, taken at now_ns, counts as arrived (watchdogs).

        That is now_ns; under use_sim_time, the stamp if it is later, by at most
        AHEAD_NS (1 s).  The node's clock can be behind the samples it takes: its
        /clock has its own DDS reader, matched on its own (the first samples of a lockstep run
        can come before the node's first /clock).  A sample stamped s shows that simulated time
        has reached s, so the input is fresh as of s, and the watchdog does not trip when the
        clock then catches up; the bound keeps a stray sample stamped far ahead from blinding
        the watchdog.
        """
        if self.sim_time and stamp_ns > now_ns:
            return min(stamp_ns, now_ns + AHEAD_NS)
        return now_ns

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
