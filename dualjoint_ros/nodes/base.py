"""
What every dualjoint_ros node shares: parameters, QoS, guarded callbacks, diagnostics, main().

A node subclasses :class:`DualJointNode`, lists its parameters in ``PARAMS`` and implements
``validate_configuration`` (build the core objects from a full parameter set, raising
ParameterError if they refuse), ``apply_parameters`` (take a validated change live) and
``diagnostic_report``.
"""

import math
import signal
import sys
import time
import traceback

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from dualjoint_ros.core.errors import ConfigurationError, InputError
from dualjoint_ros.core.geometry import Geometry
from dualjoint_ros.core.parameters import check_value, Param, ParameterError
from dualjoint_ros.core.safety import CallLateness, InputWatchdog
from msg_adapters import diagnostic_array, diagnostic_status, MessageError

# Loop topics: reliable so that `ros2 topic echo`, the recorder and lockstep never lose a
# sample on one host; keep-last depth 1 so that a late sample is replaced, never queued.
LOOP_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE)
# The plant's sample publishers keep the last SAMPLE_HISTORY samples for resending: with a
# history of one, a sample a reader lost in transport (seen once under load) is replaced by
# the next before it can be resent.  Readers keep depth 1; a resent sample reaching a node
# after a newer one is answered with its own (old) stamp, which the plant ignores.
SAMPLE_HISTORY = 10
SAMPLE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=SAMPLE_HISTORY,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS_QOS = 10
DIAGNOSTICS_PERIOD = 1.0
LOG_THROTTLE = 2.0

GEOMETRY_PARAMS = (
    Param('geometry.psi', math.pi / 2.0, 'Separating angle psi of the two actuators [estimate]',
          'rad', low=0.01, high=math.pi - 0.01, read_only=True),
    Param('geometry.r', 0.05, 'Crank arm length r [estimate]', 'm', low=1e-3, high=10.0,
          read_only=True),
    Param('geometry.k', 0.20, 'Shortest actuator length k [estimate]', 'm', low=1e-3,
          high=10.0, read_only=True),
)
INPUT_TIMEOUT = Param(
    'input_timeout', 0.05, 'Age of the last good input after which the node goes to its safe '
    'output', 's', low=0.001, high=10.0)

_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}


def geometry_from(params):
    """Return the Geometry held in a parameter dict (GeometryError if it is invalid)."""
    return Geometry(params['geometry.psi'], params['geometry.r'], params['geometry.k'])


def _descriptor(param):
    """Return the ROS ParameterDescriptor of a Param (type, range, read-only, description)."""
    unit = f' [{param.unit}]' if param.unit else ''
    descriptor = ParameterDescriptor(
        name=param.name, type=_TYPES[param.kind], description=param.description + unit,
        read_only=param.read_only,
        additional_constraints=f'allowed: {param.allowed()}')
    if param.kind is float and param.low is not None and param.high is not None:
        descriptor.floating_point_range = [
            FloatingPointRange(from_value=float(param.low), to_value=float(param.high))]
    elif param.kind is int and param.low is not None and param.high is not None:
        descriptor.integer_range = [IntegerRange(from_value=int(param.low),
                                                 to_value=int(param.high), step=1)]
    return descriptor


class DualJointNode(Node):
    """Base class: declared, validated, live parameters; drop accounting; /diagnostics at 1 Hz."""

    NODE_NAME = ''
    PARAMS = ()

    def __init__(self, node_name=None, **kwargs):
        """Declare and validate every parameter, then start diagnostics."""
        super().__init__(node_name or self.NODE_NAME, **kwargs)
        self.sim_time = self.get_parameter('use_sim_time').value
        self._messages = {}
        self._specs = {param.name: param for param in self.PARAMS}
        for param in self.PARAMS:
            self.declare_parameter(param.name, param.default, _descriptor(param))
        params = {name: check_value(spec, self.get_parameter(name).value)
                  for name, spec in self._specs.items()}
        try:
            self.validate_configuration(params)
        except ConfigurationError as error:
            raise ParameterError(str(error)) from None
        self.params = params
        self.dropped = {}
        self.last_drop = ''
        self.defects = 0  # exceptions other than bad input raised by a handler: bugs
        self._defects_at_report = 0
        self.last_defect = ''
        self.cycles = 0
        self._cycles_at_report = 0
        self._watchdog_lateness = None  # CallLateness of the watchdog timer, if the node has one
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._post_set_parameters)
        self._diagnostics = self.create_publisher(
            DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS)
        # Diagnostics run on the steady clock: under use_sim_time they must keep coming even
        # when simulated time stands still.
        self._steady_clock = Clock(clock_type=ClockType.STEADY_TIME)
        self._last_report_steady_ns = self._steady_clock.now().nanoseconds
        self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics,
                          clock=self._steady_clock)
        ns = self.get_namespace()
        self.hardware_id = 'dualjoint' + ('' if ns == '/' else ns)

    # -- hooks for subclasses ---------------------------------------------------------------
    def validate_configuration(self, params):
        """Raise a ConfigurationError if this full parameter set cannot configure the node."""

    def apply_parameters(self, changed):
        """Take the changed parameter names (already in self.params) live."""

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

    def subscribe(self, msg_type, topic, handler, qos=LOOP_QOS):
        """
        Subscribe so that a bad message is dropped, counted and logged, never raised.

        Bad input is a message the adapters refuse (MessageError) or a sample the core refuses
        (InputError): dropped and counted under the resolved topic name
        (``subscription.topic_name``), as refused outputs are under ``publisher.topic_name``.
        Any other exception is a defect of the handler, not of the message: reported as one
        (see :meth:`defect`), never counted as a drop; the node keeps running.
        """
        subscription = None

        def guarded(msg):
            try:
                handler(msg)
            except (MessageError, InputError) as error:
                self.drop(topic if subscription is None else subscription.topic_name, error)
            except Exception as error:  # noqa: BLE001 - a defect, reported as such below
                self.defect(topic if subscription is None else subscription.topic_name, error)
        subscription = self.create_subscription(msg_type, topic, guarded, qos)
        return subscription

    def defect(self, topic, error):
        """
        Report an exception a handler raised on topic: a bug, not bad input.

        Counted apart from drops, logged with its traceback (throttled), and /diagnostics goes
        to ERROR naming it until a report period passes without one.
        """
        self.defects += 1
        self.last_defect = f'{topic}: {type(error).__name__}: {error}'
        self.get_logger().error(
            f'defect in the handler of {topic} (the message is not at fault): '
            f'{traceback.format_exc()}', throttle_duration_sec=LOG_THROTTLE)

    def drop(self, topic, error):
        """Count a dropped input or refused output on topic (resolved name), log it throttled."""
        self.dropped[topic] = self.dropped.get(topic, 0) + 1
        self.last_drop = f'{topic}: {error}'
        self.get_logger().warning(
            f'dropped message on {topic}: {error}', throttle_duration_sec=LOG_THROTTLE)

    def publish(self, publisher, build, *args):
        """
        Publish build(*args); a refused (non-finite) message is counted, never sent.

        Each publisher's message is built once and refilled afterwards (``msg=`` of the
        msg_adapters builders).
        """
        try:
            msg = build(*args, msg=self._messages.get(publisher))
        except MessageError as error:
            self.drop(publisher.topic_name, error)
            return False
        self._messages[publisher] = msg
        publisher.publish(msg)
        return True

    # -- parameters -------------------------------------------------------------------------
    def _on_set_parameters(self, parameters):
        """Refuse a change unless every value and the resulting configuration are valid."""
        candidate = dict(self.params)
        try:
            for parameter in parameters:
                spec = self._specs.get(parameter.name)
                if spec is None:
                    continue
                candidate[parameter.name] = check_value(spec, parameter.value)
            self.validate_configuration(candidate)
        except ConfigurationError as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _post_set_parameters(self, parameters):
        changed = set()
        for parameter in parameters:
            if parameter.name == 'use_sim_time':
                self.sim_time = parameter.value
            spec = self._specs.get(parameter.name)
            if spec is not None:
                self.params[parameter.name] = check_value(spec, parameter.value)
                changed.add(parameter.name)
        if changed:
            self.get_logger().info(
                'parameters changed: ' + ', '.join(
                    f'{name}={self.params[name]!r}' for name in sorted(changed)))
            self.apply_parameters(changed)

    # -- diagnostics ------------------------------------------------------------------------
    def _publish_diagnostics(self):
        steady = self._steady_clock.now().nanoseconds
        elapsed = (steady - self._last_report_steady_ns) * 1e-9
        rate = (self.cycles - self._cycles_at_report) / elapsed if elapsed > 0 else 0.0
        self._last_report_steady_ns, self._cycles_at_report = steady, self.cycles
        now = self.now_ns()
        level, message, values = self.diagnostic_report(now)
        values = {'achieved_rate_hz': rate, **values,
                  'dropped_messages': sum(self.dropped.values())}
        if self.last_drop:
            values['last_drop'] = self.last_drop
        if self._watchdog_lateness is not None:
            values['watchdog_late_max_s'] = self._watchdog_lateness.take()
        if self.defects:
            values.update(defects=self.defects, last_defect=self.last_defect)
        if self.defects > self._defects_at_report:
            level, message = 'ERROR', f'defect (a bug, not bad input): {self.last_defect}'
        self._defects_at_report = self.defects
        if level != 'OK':
            self.get_logger().warning(
                f'{level}: {message}', throttle_duration_sec=LOG_THROTTLE)
        status = diagnostic_status(
            self.get_fully_qualified_name(), self.hardware_id, level, message, values)
        self._diagnostics.publish(diagnostic_array(now or steady, [status]))


class _StopRequest:
    """Set by SIGINT or SIGTERM; the spin loop finishes its callback, then stops cleanly."""

    def __init__(self):
        self.requested = False
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, self._request)

    def _request(self, signum, frame):
        self.requested = True


def spin(nodes, stop):
    """Spin nodes on one EventsExecutor until stop is requested; always clean up."""
    executor = EventsExecutor()
    for node in nodes:
        executor.add_node(node)
    try:
        # spin_once in a loop: EventsExecutor.spin() was seen not to return after shutdown.
        while not stop.requested and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()
        rclpy.try_shutdown()


def run(node_classes, args=None):
    """
    Entry point of an executable: init, build the node(s), refusing bad parameters, and spin.

    One class per executable; several for the composed runner, all on one executor.  SIGINT
    and SIGTERM end the spin loop between callbacks (rclpy's own handlers are not installed:
    they shut the context down under a running callback), and the process exits with code 0.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = _StopRequest()
    nodes = []
    try:
        for node_class in node_classes:
            nodes.append(node_class())
    except (ConfigurationError, ParameterException) as error:
        name = node_classes[len(nodes)].__name__
        print(f'{name}: invalid parameter: {error}', file=sys.stderr)
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        sys.exit(1)
    for node in nodes:
        node.get_logger().info(f'{node.get_fully_qualified_name()} running')
    spin(nodes, stop)
