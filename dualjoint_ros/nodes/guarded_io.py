"""
Guarded I/O of a node: bad input dropped and counted, bugs reported as defects, outputs checked.

A message the adapters refuse (MessageError) or a sample the core refuses (InputError) is bad
input: dropped, counted under the resolved topic name and logged, throttled.  Any other
exception a handler raises is a defect of the handler, not of the message: counted apart,
logged with its traceback (throttled), ERROR on /diagnostics (see node_diagnostics), and the
node keeps running.  An output the adapters refuse to build (non-finite) is counted, never
sent.  In the composed runner, messages between the process's nodes go by intra-process
delivery (intra_process).
"""

import traceback

from sensor_msgs.msg import JointState

from dualjoint_ros.core.errors import InputError
from dualjoint_ros.core.safety import SourceLock
from dualjoint_ros.nodes.qos import LOOP_QOS
from msg_adapters import is_safe_output, MessageError, stamp_to_ns

__all__ = ['GuardedIO', 'LOG_THROTTLE']

LOG_THROTTLE = 2.0  # s between repeats of one log message


class GuardedIO:
    """Mixin of DualJointNode: guarded subscriptions, checked publishing, their accounting."""

    def _start_accounting(self, intra_process=None):
        self._intra_process = intra_process  # the process's IntraProcess, or None: DDS only
        self._local = {}  # subscription -> its intra-process registration
        self._messages = {}
        self.dropped = {}
        self.last_drop = ''
        self.defects = 0  # exceptions other than bad input raised by a handler: bugs
        self.last_defect = ''
        self.source_locks = {}  # resolved topic -> SourceLock of the one-source inputs

    def subscribe(self, msg_type, topic, handler, qos=LOOP_QOS):
        """
        Subscribe so that a bad message is dropped, counted and logged, never raised.

        Drops are counted under the resolved topic name (``subscription.topic_name``), as
        refused outputs are under ``publisher.topic_name``; any exception other than bad
        input is reported as a defect (:meth:`defect`), never counted as a drop.  While the
        node is not active (lifecycle) its inputs are ignored.  With intra-process delivery
        the callback also takes the messages of the process's own publishers (see
        intra_process).
        """
        subscription = None

        def guarded(msg):
            if not self.active:  # an inactive node's loop role is stopped: inputs ignored
                return
            try:
                handler(msg)
            except (MessageError, InputError) as error:
                self.drop(topic if subscription is None else subscription.topic_name, error)
            except Exception as error:  # noqa: BLE001 - a defect, reported as such
                self.defect(topic if subscription is None else subscription.topic_name, error)
        subscription = self.create_subscription(msg_type, topic, guarded, qos)
        return subscription

    def create_subscription(self, msg_type, topic, callback, qos_profile, **kwargs):
        """
        Node.create_subscription; with intra-process delivery, also the process's own messages.

        Every subscription of the node goes through here: its guarded inputs (``subscribe``),
        the reference generator's /clock, and the /clock subscription of rclpy's TimeSource
        under use_sim_time.  In the composed runner callback then also takes what the
        process's own publishers send on the topic, without DDS (intra_process).
        """
        if self._intra_process is None:
            return super().create_subscription(msg_type, topic, callback, qos_profile, **kwargs)
        resolved = self.resolve_topic_name(topic)
        local, from_dds = self._intra_process.subscribe(resolved, callback)
        subscription = super().create_subscription(msg_type, topic, from_dds, qos_profile,
                                                   **kwargs)
        self._local[subscription] = (resolved, local)
        return subscription

    def destroy_subscription(self, subscription):
        """Node.destroy_subscription, ending its intra-process delivery first."""
        registration = self._local.pop(subscription, None)
        if registration is not None:
            self._intra_process.unsubscribe(*registration)
        return super().destroy_subscription(subscription)

    def forget_publisher(self, publisher):
        """Drop what publishing kept for a publisher being destroyed: message, route."""
        self._messages.pop(publisher, None)
        if self._intra_process is not None:
            self._intra_process.forget(publisher)

    def subscribe_one_source(self, topic, handler):
        """
        Subscribe to a loop sample topic (JointState) keeping to one source (SourceLock).

        A sample stamped before the source's latest is ignored and counted (not handled, not
        a drop); a safe output (stamped when it was sent) passes without moving the lock.
        The lock moves only with a sample the handler took as good input.  Under simulated
        time every sample passes: a stamp going back is a lockstep plant restarted, a new run.
        The publishers on the topic are checked against one per report (node_diagnostics).
        """
        lock = SourceLock()

        def locked(msg):
            if self.sim_time or is_safe_output(msg):
                handler(msg)
                return
            stamp, now = stamp_to_ns(msg.header.stamp), self.now_ns()
            if not lock.admits(stamp, now, int(self.params['input_timeout'] * 1e9)):
                lock.ignore()
                return
            handler(msg)
            lock.take(stamp, now)
        subscription = self.subscribe(JointState, topic, locked)
        self.source_locks[subscription.topic_name] = lock
        return subscription

    def drop(self, topic, error):
        """Count a dropped input or refused output on topic (resolved name), log it throttled."""
        self.dropped[topic] = self.dropped.get(topic, 0) + 1
        self.last_drop = f'{topic}: {error}'
        self.get_logger().warning(
            f'dropped message on {topic}: {error}', throttle_duration_sec=LOG_THROTTLE)

    def defect(self, topic, error):
        """Report an exception a handler raised on topic: a bug, not bad input."""
        self.defects += 1
        self.last_defect = f'{topic}: {type(error).__name__}: {error}'
        self.get_logger().error(
            f'defect in the handler of {topic} (the message is not at fault): '
            f'{traceback.format_exc()}', throttle_duration_sec=LOG_THROTTLE)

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
        if self._intra_process is None:
            publisher.publish(msg)
        elif getattr(publisher, 'is_activated', True):  # a lifecycle publisher: only if active
            self._intra_process.publish(publisher, msg)
        return True
