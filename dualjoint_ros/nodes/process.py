"""
Process start-up of dualjoint_ros executables: init, build the node(s), spin, stop cleanly.

One class per executable; several for the composed runner, all on one EventsExecutor, with
intra-process delivery between them (intra_process: the spin loop dispatches it).  SIGINT
and SIGTERM end the spin loop between callbacks (rclpy's own handlers are not installed: they
shut the context down under a running callback), and the process exits with code 0.
"""

import signal
import sys

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.signals import SignalHandlerOptions

from dualjoint_ros.core.errors import ConfigurationError
from dualjoint_ros.nodes.intra_process import IntraProcess

__all__ = ['run', 'spin', 'StopRequest']


class StopRequest:
    """Set by SIGINT or SIGTERM; the spin loop finishes its callback, then stops cleanly."""

    def __init__(self):
        self.requested = False
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, self._request)

    def _request(self, signum, frame):
        self.requested = True


def spin(nodes, stop, intra_process=None):
    """
    Spin nodes on one EventsExecutor until stop is requested; always clean up.

    With intra_process, what the callback of each turn published to the process's own nodes
    is dispatched right after it (spin_once runs one callback).  A drain that stops on its
    budget with messages left (a loop closed inside the process) is followed by a whole turn
    of the executor (``_executor_turn``), then the next drain.
    """
    executor = EventsExecutor()
    for node in nodes:
        executor.add_node(node)
    drain = intra_process.drain if intra_process is not None else (lambda: False)
    try:
        left = drain()  # what the nodes published while they started
        # spin_once in a loop: EventsExecutor.spin() was seen not to return after shutdown.
        while not stop.requested and rclpy.ok():
            if left:
                _executor_turn(executor)
            else:
                executor.spin_once(timeout_sec=0.1)
            left = drain()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            executor.remove_node(node)
            _shut_down(node)
            node.destroy_node()
        rclpy.try_shutdown()


def _executor_turn(executor):
    """
    Run every event the executor has queued so far, without waiting for new ones.

    spin_once runs one event.  Under simulated time each clock step queues one event per clock
    with timers (the EventsExecutor re-evaluates them), so one spin_once between drains falls
    behind: the queue grows and the steady timers (diagnostics) never come.  A task queued
    last marks where the turn ends.
    """
    done = []
    executor.create_task(done.append, True)
    while not done:
        executor.spin_once(timeout_sec=0.0)


def _shut_down(node):
    """Take a managed node through its shutdown transition (safe output first), if it can."""
    trigger = getattr(node, 'trigger_shutdown', None)
    if trigger is None or node.lifecycle_state == 'finalized' or not rclpy.ok():
        return
    try:
        trigger()
    except Exception as error:  # noqa: BLE001 - the process is ending: report, go on
        print(f'{node.get_name()}: shutdown transition failed: {error!r}', file=sys.stderr)


def run(node_classes, args=None, intra_process=False):
    """
    Entry point of an executable: init, build the node(s), refusing bad parameters, spin.

    intra_process: deliver between the nodes without DDS (node classes taking an
    ``intra_process`` argument: DualJointNode).
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopRequest()
    delivery = IntraProcess() if intra_process else None
    extra = {'intra_process': delivery} if intra_process else {}
    nodes = []
    try:
        for node_class in node_classes:
            nodes.append(node_class(**extra))
    except (ConfigurationError, ParameterException) as error:
        name = node_classes[len(nodes)].__name__
        print(f'{name}: invalid parameter: {error}', file=sys.stderr)
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        sys.exit(1)
    for node in nodes:
        node.get_logger().info(f'{node.get_fully_qualified_name()} running')
    spin(nodes, stop, delivery)
