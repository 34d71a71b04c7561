"""
/diagnostics of a node: one status at 1 Hz on the steady clock, with the shared key/values.

Every node reports its achieved rate, its drops, its defects (ERROR while they keep coming)
and, if it has a watchdog, how late the watchdog ran; in the composed runner, how each topic
it publishes to nodes of its process went (intra-process, and over DDS while a subscriber
outside listens); the node adds its own level, message and
values (``diagnostic_report``).
"""

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType

from dualjoint_ros.nodes.guarded_io import LOG_THROTTLE
from dualjoint_ros.nodes.qos import DIAGNOSTICS_QOS
from msg_adapters import diagnostic_array, diagnostic_status

__all__ = ['DIAGNOSTICS_PERIOD', 'NodeDiagnostics']

DIAGNOSTICS_PERIOD = 1.0


class NodeDiagnostics:
    """Mixin of DualJointNode: the /diagnostics publisher and its steady-clock timer."""

    def _start_diagnostics(self):
        self.cycles = 0
        self._cycles_at_report = 0
        self._defects_at_report = 0
        self._ignored_at_report = {}  # resolved topic -> its SourceLock's count at the last report
        self._watchdog_lateness = None  # CallLateness of the watchdog timer, if the node has one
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

    def node_status(self, now_ns):
        """Return (level, message, values) of the node: its own diagnostic_report."""
        return self.diagnostic_report(now_ns)

    def _report_sources(self, level, message, values):
        """
        Add the one-source inputs to a report: ERROR while samples of another source come.

        The publishers on such a topic (graph information) are listed when there is more than
        one; that alone is no fault: a node killed with SIGKILL stays in the graph until its
        DDS lease runs out (20 s by default) while its restarted successor publishes.
        """
        values['ignored_other_source'] = sum(lock.ignored for lock in self.source_locks.values())
        for topic, lock in self.source_locks.items():
            publishers = sorted({f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                                 for info in self.get_publishers_info_by_topic(topic)})
            if len(publishers) > 1:
                values[f'publishers {topic}'] = ', '.join(publishers)
            ignored = lock.ignored - self._ignored_at_report.get(topic, 0)
            self._ignored_at_report[topic] = lock.ignored
            if ignored:
                level, message = 'ERROR', (
                    f"another source on {topic}: {ignored} samples stamped before its source's "
                    f'latest ignored (publishers: {", ".join(publishers) or "none left"})')
        return level, message

    def _publish_diagnostics(self):
        steady = self._steady_clock.now().nanoseconds
        elapsed = (steady - self._last_report_steady_ns) * 1e-9
        rate = (self.cycles - self._cycles_at_report) / elapsed if elapsed > 0 else 0.0
        self._last_report_steady_ns, self._cycles_at_report = steady, self.cycles
        now = self.now_ns()
        level, message, values = self.node_status(now)
        values = {'achieved_rate_hz': rate, **values,
                  'dropped_messages': sum(self.dropped.values())}
        if self.last_drop:
            values['last_drop'] = self.last_drop
        if self._watchdog_lateness is not None:
            values['watchdog_late_max_s'] = self._watchdog_lateness.take()
        if self.defects:
            values.update(defects=self.defects, last_defect=self.last_defect)
        if self._intra_process is not None:
            for topic, (local, dds) in self._intra_process.take_counts(
                    [publisher.topic_name for publisher in self.publishers]).items():
                values[f'transport {topic}'] = f'intra-process deliveries {local}, DDS sent {dds}'
        if self.source_locks:
            level, message = self._report_sources(level, message, values)
        if self.defects > self._defects_at_report:
            level, message = 'ERROR', f'defect (a bug, not bad input): {self.last_defect}'
        self._defects_at_report = self.defects
        if level != 'OK':
            self.get_logger().warning(
                f'{level}: {message}', throttle_duration_sec=LOG_THROTTLE)
        status = diagnostic_status(
            self.get_fully_qualified_name(), self.hardware_id, level, message, values)
        self._diagnostics.publish(diagnostic_array(now or steady, [status]))
