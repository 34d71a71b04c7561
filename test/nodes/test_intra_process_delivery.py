"""
IntraProcess, the composed runner's delivery, on its own: order, latest wins, no nesting, DDS.

Publishers are stand-ins with the three things the delivery uses (topic_name, the matched
subscription count, publish); messages are real JointStates, since echoes are told by stamp.
"""

import time

from sensor_msgs.msg import JointState

from dualjoint_ros.nodes.intra_process import IntraProcess
from dualjoint_ros.nodes.matched_count import RECOUNT_PERIOD_NS
from msg_adapters import stamp_from_ns, stamp_to_ns


class StandInPublisher:
    """A publisher: its resolved topic, how many subscriptions DDS matched, what it sent."""

    def __init__(self, topic, matched):
        self.topic_name = topic
        self.matched = matched
        self.sent = []

    def get_subscription_count(self):
        return self.matched

    def publish(self, msg):
        self.sent.append(stamp_to_ns(msg.header.stamp))


def sample(stamp_ns):
    msg = JointState()
    msg.header.stamp = stamp_from_ns(stamp_ns)
    return msg


def received_by(log, name):
    return lambda msg: log.append((name, stamp_to_ns(msg.header.stamp)))


def test_delivered_by_the_drain_in_order_not_inside_the_publish():
    delivery, log = IntraProcess(recount_period_ns=0), []
    delivery.subscribe('/a', received_by(log, 'a'))
    delivery.subscribe('/b', received_by(log, 'b'))
    delivery.publish(StandInPublisher('/a', 1), sample(1))
    delivery.publish(StandInPublisher('/b', 1), sample(2))
    assert log == []  # nothing runs inside a publish
    delivery.drain()
    assert log == [('a', 1), ('b', 2)]


def test_the_latest_message_wins_per_subscription_keeping_its_place():
    delivery, log = IntraProcess(recount_period_ns=0), []
    delivery.subscribe('/a', received_by(log, 'a'))
    delivery.subscribe('/b', received_by(log, 'b'))
    a, b = StandInPublisher('/a', 1), StandInPublisher('/b', 1)
    delivery.publish(a, sample(1))
    delivery.publish(b, sample(2))
    delivery.publish(a, sample(3))
    delivery.drain()
    assert log == [('a', 3), ('b', 2)]


def test_a_callback_that_publishes_queues_its_message_for_the_same_drain():
    delivery, log = IntraProcess(recount_period_ns=0), []
    downstream = StandInPublisher('/b', 1)

    def relay(msg):
        log.append(('a', stamp_to_ns(msg.header.stamp)))
        delivery.publish(downstream, sample(stamp_to_ns(msg.header.stamp) + 1))
        log.append(('a done', None))  # b has not run yet: not nested
    delivery.subscribe('/a', relay)
    delivery.subscribe('/b', received_by(log, 'b'))
    delivery.publish(StandInPublisher('/a', 1), sample(10))
    delivery.drain()
    assert log == [('a', 10), ('a done', None), ('b', 11)]


def test_dds_only_while_a_subscriber_outside_the_process_is_matched():
    delivery, log = IntraProcess(recount_period_ns=0), []
    delivery.subscribe('/a', received_by(log, 'a'))
    publisher = StandInPublisher('/a', 1)  # matched with the local subscription only
    delivery.publish(publisher, sample(1))
    publisher.matched = 2  # a `ros2 topic echo` joins
    delivery.publish(publisher, sample(2))
    delivery.drain()
    assert publisher.sent == [2]
    assert log == [('a', 2)]
    lonely = StandInPublisher('/nobody', 0)
    delivery.publish(lonely, sample(3))
    assert lonely.sent == []
    lonely.matched = 1
    delivery.publish(lonely, sample(4))
    assert lonely.sent == [4]
    assert delivery.take_counts(['/a', '/nobody', '/unknown']) == {'/a': (2, 1), '/nobody': (0, 1)}
    assert delivery.take_counts(['/a']) == {'/a': (0, 0)}


def test_the_process_own_message_back_from_dds_is_dropped_others_pass():
    delivery, log = IntraProcess(recount_period_ns=0), []
    _, from_dds = delivery.subscribe('/a', received_by(log, 'a'))
    publisher = StandInPublisher('/a', 2)
    delivery.publish(publisher, sample(5))
    delivery.drain()
    from_dds(sample(5))  # the echo of our own sample
    from_dds(sample(6))  # a publisher in another process
    assert log == [('a', 5), ('a', 6)]


def test_an_unsubscribed_callback_gets_nothing_more_even_if_queued():
    delivery, log = IntraProcess(recount_period_ns=0), []
    local, _ = delivery.subscribe('/a', received_by(log, 'a'))
    publisher = StandInPublisher('/a', 1)
    delivery.publish(publisher, sample(1))
    delivery.unsubscribe('/a', local)
    delivery.drain()
    delivery.publish(publisher, sample(2))
    delivery.drain()
    assert log == []
    assert publisher.sent == [2]  # matched 1, no local subscription left: that one is outside


def test_clock_messages_are_told_apart_by_their_clock():
    from rosgraph_msgs.msg import Clock

    from msg_adapters import clock_to_msg

    delivery, log = IntraProcess(recount_period_ns=0), []
    _, from_dds = delivery.subscribe(
        '/clock', lambda msg: log.append(msg.clock.sec * 10**9 + msg.clock.nanosec))
    publisher = StandInPublisher('/clock', 2)
    publisher.publish = lambda msg: publisher.sent.append(stamp_to_ns(msg.clock))
    delivery.publish(publisher, clock_to_msg(7))
    delivery.drain()
    from_dds(clock_to_msg(7))  # our own clock, back from DDS
    from_dds(clock_to_msg(8))  # a lockstep plant in another process
    from_dds(Clock())  # zero (a bag player before it starts): passed on, not refused here
    assert publisher.sent == [7]
    assert log == [7, 8, 0]


def test_a_malformed_stamp_from_dds_reaches_the_guarded_callback_not_the_filter():
    delivery, log = IntraProcess(recount_period_ns=0), []
    _, from_dds = delivery.subscribe('/a', lambda msg: log.append(msg.header.stamp.nanosec))
    delivery.publish(StandInPublisher('/a', 2), sample(5))
    delivery.drain()
    bad = JointState()
    bad.header.stamp.nanosec = 2_000_000_000  # unnormalised: the node's adapters refuse it
    from_dds(bad)
    assert log == [5, 2_000_000_000]


def test_a_subscription_made_after_the_first_publish_is_served_and_a_forgotten_route_rebuilt():
    delivery, log = IntraProcess(recount_period_ns=0), []
    publisher = StandInPublisher('/a', 0)
    delivery.publish(publisher, sample(1))  # the route is made here, with no subscription
    delivery.subscribe('/a', received_by(log, 'a'))
    publisher.matched = 1
    delivery.publish(publisher, sample(2))
    delivery.drain()
    assert log == [('a', 2)] and publisher.sent == []  # nobody outside listened
    delivery.forget(publisher)  # destroyed; a new publisher object on the topic takes its place
    publisher.topic_name = '/b'
    delivery.publish(publisher, sample(3))
    delivery.drain()
    assert log == [('a', 2)] and publisher.sent == [3]  # /b has no local subscription


def test_the_dds_matches_are_counted_again_after_the_recount_period():
    delivery = IntraProcess(recount_period_ns=60 * 1_000_000_000)
    publisher = StandInPublisher('/a', 0)
    delivery.publish(publisher, sample(1))
    publisher.matched = 1  # a subscriber outside: not seen until the next count
    delivery.publish(publisher, sample(2))
    assert publisher.sent == []
    delivery = IntraProcess()  # the default period: 10 ms
    publisher = StandInPublisher('/a', 0)
    delivery.publish(publisher, sample(1))
    publisher.matched = 1
    time.sleep(RECOUNT_PERIOD_NS * 1e-9)
    delivery.publish(publisher, sample(2))
    assert publisher.sent == [2]
