"""
Intra-process delivery between the nodes of one process (the composed runner), without DDS.

The counterpart of rclcpp's intra-process communication.  A message a node publishes on a
topic that nodes of the same process subscribe to is handed to their subscription callbacks by
the process's spin loop (``drain``, after the callback that published it has returned: never
nested inside a publish; taking turns with the executor), in the order of publication, the
latest message winning per subscription (depth 1, as LOOP_QOS).  The object is handed over as
it is, not copied: handlers read a message during their call and keep none of it.

DDS still carries every topic to subscribers in other processes: a publisher serialises and
sends over DDS only while it is matched with more subscriptions than the process has on its
topic (a ``ros2 topic echo``, the recorder, a node started separately); every loop topic is
volatile, so a subscriber that joins later misses nothing it would have had.  The matched
count is read from DDS at most every RECOUNT_PERIOD_NS (an rcl call of about 2 us, against
six publishes per cycle of a composed lockstep run; matched_count): a subscriber outside
gets every sample from at most 10 ms after it matched.  What DDS then also delivers to the
process's own subscriptions (its own message, back) is recognised by its stamp
(``header.stamp``, or a /clock message's ``clock``) and dropped; messages from publishers in
other processes pass as before.  The ROS graph is the same as without it: every node,
publisher and subscription exists in DDS.

Every subscription of a node of the process takes part (DualJointNode.create_subscription),
including the /clock subscription rclpy's TimeSource makes under use_sim_time: a lockstep plant
in the process sets its neighbours' clocks without DDS.
"""

from collections import deque
from time import monotonic_ns

from rosgraph_msgs.msg import Clock

from dualjoint_ros.nodes.matched_count import MatchedCount, RECOUNT_PERIOD_NS

__all__ = ['IntraProcess']

DRAIN_BUDGET_NS = 5_000_000  # the longest one drain dispatches before the executor's turn
ECHO_MEMORY = 256  # stamps sent over DDS remembered per topic (0.25 s at 1 kHz) to drop echoes


def _stamp_key(msg):
    """Return the stamp that tells the process's own messages apart (ns, unvalidated)."""
    stamp = msg.clock if type(msg) is Clock else msg.header.stamp
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class _LocalSubscription:
    """One subscription callback of the process, with its pending message (depth 1)."""

    __slots__ = ('callback', 'pending', 'queued')

    def __init__(self, callback):
        self.callback = callback
        self.pending = None
        self.queued = False


class _Topic:
    """One topic of the process: its local subscriptions, the echo stamps, the counts."""

    __slots__ = ('subscriptions', 'echoes', 'local', 'dds')

    def __init__(self):
        self.subscriptions = []  # _LocalSubscription
        self.echoes = deque(maxlen=ECHO_MEMORY)  # stamps (ns) of our messages sent over DDS
        self.local = self.dds = 0  # local deliveries and DDS sends since the last take


class _Route:
    """A publisher's topic and how many subscriptions DDS matched with it (MatchedCount)."""

    __slots__ = ('topic', 'matched')

    def __init__(self, topic, matched):
        self.topic = topic
        self.matched = matched


class IntraProcess:
    """The delivery of one process: topics with local subscriptions, the queue to dispatch."""

    def __init__(self, recount_period_ns=RECOUNT_PERIOD_NS):
        """Start with no local subscription and nothing queued."""
        self._recount_period_ns = recount_period_ns
        self._topics = {}  # resolved topic name -> _Topic
        self._routes = {}  # publisher -> _Route
        self._queue = deque()

    def subscribe(self, topic, callback):
        """
        Register callback for the messages published on topic (resolved name) in this process.

        Returns (local, from_dds): the registration, to pass to ``unsubscribe``, and the filter
        to put before callback on the DDS subscription: it drops the process's own messages.
        """
        local = _LocalSubscription(callback)
        state = self._topic(topic)
        state.subscriptions.append(local)
        echoes = state.echoes

        def from_dds(msg):
            if echoes and _stamp_key(msg) in echoes:
                return  # our own message, delivered already
            callback(msg)
        return local, from_dds

    def _topic(self, topic):
        """Return the _Topic of topic (resolved name), made on first use."""
        state = self._topics.get(topic)
        if state is None:
            state = self._topics[topic] = _Topic()
        return state

    def unsubscribe(self, topic, local):
        """Stop delivering to a registration of ``subscribe`` (its subscription destroyed)."""
        local.callback = None
        state = self._topics.get(topic)
        if state is not None and local in state.subscriptions:
            state.subscriptions.remove(local)

    def forget(self, publisher):
        """Drop the route of a publisher being destroyed."""
        self._routes.pop(publisher, None)

    def publish(self, publisher, msg):
        """
        Hand msg to the process's subscriptions of its topic; over DDS if others listen.

        The publisher's topic is looked up once (its name is fixed); the DDS matches are
        counted again after RECOUNT_PERIOD_NS.
        """
        route = self._routes.get(publisher)
        if route is None:
            route = self._routes[publisher] = _Route(
                self._topic(publisher.topic_name),
                MatchedCount(publisher, self._recount_period_ns))
        state = route.topic
        subscriptions = state.subscriptions
        for local in subscriptions:
            local.pending = msg
            if not local.queued:
                local.queued = True
                self._queue.append(local)
        state.local += len(subscriptions)
        if route.matched.get() > len(subscriptions):
            if subscriptions:
                state.echoes.append(_stamp_key(msg))
            publisher.publish(msg)
            state.dds += 1

    def drain(self):
        """
        Dispatch the queued messages in order, including those published meanwhile.

        Stops when the queue is empty or after DRAIN_BUDGET_NS, so that a loop closed inside
        the process (a composed lockstep run: every hop, /clock included, is local) still
        leaves the executor its turn: timers, services, DDS, a stop request.  Returns True if
        messages are left for the next drain.
        """
        queue = self._queue
        deadline = monotonic_ns() + DRAIN_BUDGET_NS
        while queue:
            local = queue.popleft()
            local.queued = False
            msg, local.pending = local.pending, None
            if local.callback is not None:
                local.callback(msg)
            if monotonic_ns() > deadline:
                break
        return bool(queue)

    def take_counts(self, topics):
        """Return {topic: (local deliveries, sent over DDS)} since the last take; reset them."""
        taken = {}
        for topic in topics:
            state = self._topics.get(topic)
            if state is not None:
                taken[topic] = (state.local, state.dds)
                state.local = state.dds = 0
        return taken
